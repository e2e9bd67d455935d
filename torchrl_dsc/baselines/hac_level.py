"""One level of HAC: a goal-conditioned DDPG (TorchRL's ``DDPGLoss``) with HAC's bounded critic and its replay.

Networks as in the HAC code (``actor.py``, ``critic.py``): three hidden layers of 64 ReLU units, PyTorch's
fan-in uniform initialisation (the HAC code's ``utils.layer``) and the last layer in ``U(-3e-3, 3e-3)``. The actor
reads ``(observation, desired_goal)`` and writes ``tanh(.)`` scaled into the level's action box (primitive actions
at level 0, subgoals above). The critic reads ``(observation, desired_goal, action)`` and outputs
``Q = -H sigmoid(z + b)``, inside ``[-H, 0]``, with ``b = -ln(H / |q_init| - 1)`` so that it starts near
``q_init`` (optimistic). The TD target ``r + gamma Q(s', pi(s'), g)`` (no bootstrap where ``terminated``) is
clipped to ``[-H, 0]`` as the HAC code does (:class:`BoundedTD0Estimator`, TorchRL's TD(0) estimator plus the
clip). An update is the HAC code's order: a critic step, then an actor step against the updated critic.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.modules import MLP, ValueOperator
from torchrl.objectives import DDPGLoss, LossModule, SoftUpdate
from torchrl.objectives.value import TD0Estimator

from torchrl_dsc.checkpoint import buffer_state, load_buffer_state
from torchrl_dsc.modules.networks import init_last_layer_

__all__ = ["BoundedGoalCritic", "BoundedTD0Estimator", "GoalActor", "HACLevel"]


class GoalActor(nn.Module):
    """``(observation, goal) -> tanh(MLP) * half_range + centre``: an action inside ``[low, high]``."""

    scale: torch.Tensor
    offset: torch.Tensor

    def __init__(self, in_features: int, low: torch.Tensor, high: torch.Tensor, hidden: Sequence[int]) -> None:
        super().__init__()
        self.mlp = MLP(in_features=in_features, out_features=len(low), num_cells=list(hidden),
                       activation_class=nn.ReLU)
        init_last_layer_(self.mlp)
        self.register_buffer("scale", (high - low) / 2)
        self.register_buffer("offset", (high + low) / 2)

    def forward(self, observation: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.mlp(observation, goal)) * self.scale + self.offset


class BoundedGoalCritic(nn.Module):
    """``(observation, goal, action) -> -H sigmoid(MLP + b)`` in ``[-H, 0]``, starting near ``q_init``."""

    def __init__(self, in_features: int, horizon: int, hidden: Sequence[int], q_init: float = -0.067) -> None:
        super().__init__()
        self.mlp = MLP(in_features=in_features, out_features=1, num_cells=list(hidden), activation_class=nn.ReLU)
        init_last_layer_(self.mlp)
        self.q_limit = -float(horizon)
        self.q_offset = -math.log(self.q_limit / q_init - 1.0)

    def forward(self, observation: torch.Tensor, goal: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.mlp(observation, goal, action) + self.q_offset) * self.q_limit


class BoundedTD0Estimator(TD0Estimator):
    """TorchRL's TD(0) target clipped to ``[low, high]`` (the HAC code clips its Q targets to ``[-H, 0]``)."""

    def __init__(self, *, low: float, high: float, **kwargs) -> None:
        super().__init__(**kwargs)
        self.low, self.high = float(low), float(high)

    def value_estimate(self, tensordict, target_params=None, next_value=None, **kwargs):
        target = super().value_estimate(tensordict, target_params=target_params, next_value=next_value, **kwargs)
        return target.clamp(self.low, self.high)


class HACLevel:
    """A level's actor, bounded critic, ``DDPGLoss`` (target actor and critic, ``delay_actor=True``), Adam and
    replay buffer.

    Args:
        index: the level (0 acts in the env).
        obs_dim, goal_dim: sizes of the observation and of this level's goal.
        action_low, action_high: the level's action box (``[-1, 1]`` at level 0, the subgoal bounds above).
        horizon: H, this level's attempts per goal; its critic lies in ``[-H, 0]``.
        gamma, actor_lr, critic_lr, hidden, q_init: see :class:`~torchrl_dsc.baselines.hac_config.HACConfig`.
        target_tau: soft update of the target networks after every update; 1 makes them the online networks.
        batch_size: transitions per update (fewer while the buffer holds fewer); learning starts once more than
            ``learning_starts`` are stored.
        buffer_size: the replay capacity (oldest overwritten first).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> level = HACLevel(0, obs_dim=6, goal_dim=2, action_low=-torch.ones(2), action_high=torch.ones(2),
        ...                  horizon=10, batch_size=8, learning_starts=4, buffer_size=100)
        >>> q = level.critic(TensorDict({"observation": torch.zeros(1, 6), "desired_goal": torch.zeros(1, 2),
        ...                              "action": torch.zeros(1, 2)}, [1]))["state_action_value"]
        >>> round(float(q.detach()), 2)  # the optimistic start
        -0.07
        >>> n = 16
        >>> level.extend(TensorDict({
        ...     "observation": torch.randn(n, 6), "desired_goal": torch.randn(n, 2), "action": torch.rand(n, 2),
        ...     "next": {"observation": torch.randn(n, 6), "desired_goal": torch.randn(n, 2),
        ...              "reward": -torch.ones(n, 1), "terminated": torch.zeros(n, 1, dtype=torch.bool),
        ...              "done": torch.zeros(n, 1, dtype=torch.bool)}}, [n]))
        >>> sorted(level.learn(3))
        ['loss_actor', 'loss_value']
    """

    def __init__(
        self,
        index: int,
        obs_dim: int,
        goal_dim: int,
        action_low: torch.Tensor,
        action_high: torch.Tensor,
        horizon: int,
        *,
        gamma: float = 0.98,
        actor_lr: float = 1e-3,
        critic_lr: float = 1e-3,
        hidden: Sequence[int] = (64, 64, 64),
        q_init: float = -0.067,
        target_tau: float = 1.0,
        batch_size: int = 1024,
        learning_starts: int = 250,
        buffer_size: int = 1_000_000,
        device: torch.device | str = "cpu",
    ) -> None:
        self.index, self.horizon = int(index), int(horizon)
        self.device = torch.device(device)
        self.low = torch.as_tensor(action_low, dtype=torch.float32, device=self.device)
        self.high = torch.as_tensor(action_high, dtype=torch.float32, device=self.device)
        action_dim = len(self.low)
        self.actor = TensorDictModule(
            GoalActor(obs_dim + goal_dim, self.low, self.high, hidden).to(self.device),
            in_keys=["observation", "desired_goal"], out_keys=["action"],
        )
        self.critic = ValueOperator(
            BoundedGoalCritic(obs_dim + goal_dim + action_dim, horizon, hidden, q_init).to(self.device),
            in_keys=["observation", "desired_goal", "action"],
        )
        self.loss = DDPGLoss(self.actor, self.critic, delay_actor=True, delay_value=True, loss_function="l2")
        # Through LossModule's value_estimator setter: `loss.value_estimator = ...` would only register a submodule
        # (nn.Module.__setattr__ does so for every module value) and leave TorchRL's default estimator in use.
        LossModule.value_estimator.fset(self.loss, BoundedTD0Estimator(
            gamma=gamma, value_network=self.loss.actor_critic, low=-float(horizon), high=0.0,
        ))
        self.loss.value_estimator.set_keys(value="state_action_value", reward="reward", done="done",
                                           terminated="terminated")
        self.actor_optim = torch.optim.Adam(self.loss.actor_network_params.values(True, True), lr=actor_lr)
        self.critic_optim = torch.optim.Adam(self.loss.value_network_params.values(True, True), lr=critic_lr)
        with warnings.catch_warnings():  # tau = 1 (eps = 0) is meant: the targets become the online networks
            warnings.filterwarnings("ignore", message="Found an eps value")
            self.target_updater = SoftUpdate(self.loss, tau=target_tau)
        self.batch_size, self.learning_starts = int(batch_size), int(learning_starts)
        self.buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(int(buffer_size), device=self.device))
        self.num_updates = 0

    @torch.no_grad()
    def act(self, observation: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """The greedy action (or subgoal) for one observation and goal."""
        return self.actor.module(observation, goal)

    def extend(self, transitions: TensorDictBase) -> None:
        """Store transitions (see :mod:`torchrl_dsc.baselines.hac_data` for their keys)."""
        if transitions.batch_size.numel():
            self.buffer.extend(transitions.to(self.device))

    @property
    def ready(self) -> bool:
        return len(self.buffer) > self.learning_starts

    def update(self, batch: TensorDictBase) -> dict[str, float]:
        """One critic step, then one actor step on ``batch``, then the target update; returns both losses."""
        loss_value, _ = self.loss.loss_value(batch)
        self.critic_optim.zero_grad(set_to_none=True)
        loss_value.backward()
        self.critic_optim.step()
        loss_actor, _ = self.loss.loss_actor(batch)
        self.actor_optim.zero_grad(set_to_none=True)
        loss_actor.backward()
        self.actor_optim.step()
        self.target_updater.step()
        self.num_updates += 1
        return {"loss_value": float(loss_value.detach()), "loss_actor": float(loss_actor.detach())}

    def learn(self, n_updates: int) -> dict[str, float]:
        """``n_updates`` updates on batches of ``min(batch_size, stored)`` once the buffer is :attr:`ready`; the mean
        losses (empty when it is not ready)."""
        if not self.ready or n_updates <= 0:
            return {}
        total: dict[str, float] = {}
        for _ in range(n_updates):
            batch = self.buffer.sample(min(self.batch_size, len(self.buffer)))
            for k, v in self.update(batch).items():
                total[k] = total.get(k, 0.0) + v
        return {k: v / n_updates for k, v in total.items()}

    def state_dict(self, save_buffer: bool = True) -> dict:
        state = {
            "loss": self.loss.state_dict(),
            "actor_optim": self.actor_optim.state_dict(),
            "critic_optim": self.critic_optim.state_dict(),
            "num_updates": self.num_updates,
        }
        if save_buffer:
            state["buffer"] = buffer_state(self.buffer)
        return state

    def load_state_dict(self, state: dict) -> None:
        self.loss.load_state_dict(state["loss"])
        self.actor_optim.load_state_dict(state["actor_optim"])
        self.critic_optim.load_state_dict(state["critic_optim"])
        self.num_updates = int(state["num_updates"])
        if "buffer" in state:
            load_buffer_state(self.buffer, state["buffer"])
