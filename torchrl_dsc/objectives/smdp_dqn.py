"""SMDP Q-learning of the policy over options with TorchRL's DQNLoss (paper Eq. 4, section 3.2)."""

from __future__ import annotations

import copy
from typing import Any

import torch
import torch.nn.functional as F
from tensordict import TensorDictBase
from torch import nn
from torchrl.objectives import DQNLoss, SoftUpdate, ValueEstimators

from torchrl_dsc.data.replay import StagedReplayBuffer
from torchrl_dsc.modules.option_set import OptionSet
from torchrl_dsc.modules.policy_over_options import PolicyOverOptions

__all__ = ["DQN_LEARNERS", "SMDPQLearner"]

#: the back ends of :class:`SMDPQLearner` (``policy_over_options.learner``)
DQN_LEARNERS = ("plain", "torchrl")
_LOSSES = {"smooth_l1": F.smooth_l1_loss, "l2": F.mse_loss, "l1": F.l1_loss}


class SMDPQLearner:
    """Double DQN on SMDP transitions ``(s_t, o, sum_i gamma^i r_{t+i}, s_{t+tau}, tau)``.

    TorchRL's ``DQNLoss`` (``double_dqn=True``) with the TD(0) estimator discounts each sample by
    ``gamma ** steps_to_next_obs`` when that root key is present, which is Eq. 4's ``gamma^tau``; the next-state
    target is taken over admissible options only (the ``("next", "admissible")`` mask). The buffer stores no mask:
    masks are recomputed from the :class:`OptionSet` when a batch is sampled, so stored transitions stay valid as
    the repertoire grows, and the mask at ``s_t`` is all-True so the taken option's prediction is never masked.

    When an option joins, :meth:`on_option_added` rebuilds the loss, the optimiser and the target updater around the
    grown network, keeping the target network and Adam's statistics of every unchanged parameter.

    Two back ends give the same update (``tests/objectives/test_smdp_dqn.py`` checks them against each other):
    ``"torchrl"`` runs TorchRL's ``DQNLoss`` and ``SoftUpdate``; ``"plain"`` computes the same double-DQN target and
    loss on plain tensors (no TensorDict), with one forward of the online network over ``s`` and ``s'`` together, one
    ``torch.optim.Adam`` step and its own target network moved by ``tau``.

    Args:
        policy: the :class:`PolicyOverOptions` to train.
        option_set: gives the ``admissible`` masks of sampled next states.
        gamma: discount (0.99); lr, tau: Adam rate and soft target rate (original code: 1e-4, 1e-3).
        batch_size, buffer_size: replay settings (64, 1e6).
        loss_function: ``"smooth_l1"`` (Huber, original code), ``"l2"`` or ``"l1"``.
        learner: ``"plain"`` (default) or ``"torchrl"`` (``DQNLoss``), see above.
        write_interval: the buffer's :class:`~torchrl_dsc.data.StagedReplayBuffer` ``write_interval``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_dsc.envs import GoalTest
        >>> from torchrl_dsc.modules import Option, OptionSet, PolicyOverOptions
        >>> goal = GoalTest(indices=(0, 1), center=(0.0, 8.0), radius=0.6)
        >>> options = OptionSet(Option(0, obs_dim=6, action_dim=2, goal_test=goal, classifier_indices=(0, 1),
        ...                            is_global=True))
        >>> learner = SMDPQLearner(PolicyOverOptions(obs_dim=6), options, batch_size=4, buffer_size=100)
        >>> n = 8
        >>> learner.extend(TensorDict({
        ...     "observation": torch.randn(n, 6), "option": torch.zeros(n, dtype=torch.long),
        ...     "steps_to_next_obs": torch.randint(1, 10, (n, 1)),
        ...     "next": {"observation": torch.randn(n, 6), "reward": -torch.ones(n, 1),
        ...              "done": torch.zeros(n, 1, dtype=torch.bool),
        ...              "terminated": torch.zeros(n, 1, dtype=torch.bool)},
        ... }, [n]))
        >>> loss = learner.update()
        >>> loss >= 0
        True
    """

    def __init__(
        self,
        policy: PolicyOverOptions,
        option_set: OptionSet,
        gamma: float = 0.99,
        lr: float = 1e-4,
        tau: float = 1e-3,
        batch_size: int = 64,
        buffer_size: int = 1_000_000,
        loss_function: str = "smooth_l1",
        device: torch.device | str | None = None,
        learner: str = "plain",
        write_interval: int = 64,
    ) -> None:
        if learner not in DQN_LEARNERS:
            raise ValueError(f"SMDPQLearner: learner must be one of {DQN_LEARNERS}, got {learner!r}")
        if loss_function not in _LOSSES:
            raise ValueError(f"SMDPQLearner: loss_function must be one of {tuple(_LOSSES)}, got {loss_function!r}")
        self.learner = learner
        self.policy = policy
        self.option_set = option_set
        self.gamma, self.lr, self.tau = float(gamma), float(lr), float(tau)
        self.loss_function = loss_function
        self.batch_size = int(batch_size)
        self.device = torch.device(device) if device is not None else next(policy.qnet.parameters()).device
        self.buffer = StagedReplayBuffer(int(buffer_size), self.batch_size, write_interval, device=self.device)
        self.num_updates = 0
        self.optim: torch.optim.Optimizer | None = None
        self.target_qnet: nn.Module | None = None
        self.loss: Any = None  # the torchrl learner's DQNLoss
        self.target_updater: Any = None
        self._build()

    def _build(self) -> None:
        """(Re)build the loss, the optimiser and the target network around the policy's current network, keeping the
        target values and Adam's statistics of every parameter that did not change shape (a growth replaces only the
        last layer; its new output's target starts at its online value)."""
        params = list(self.policy.qnet.parameters())
        if self.learner == "torchrl":
            old_target = self.loss.target_value_network_params.detach().clone() if self.optim is not None else None
            loss = DQNLoss(self.policy.value_network, loss_function=self.loss_function, delay_value=True,
                           double_dqn=True, action_space="categorical")
            loss.set_keys(action=self.policy.option_key, action_value="option_value", value="chosen_option_value")
            loss.make_value_estimator(ValueEstimators.TD0, gamma=self.gamma)
            self.loss = loss
            params = list(loss.value_network_params.values(True, True))
            optim = torch.optim.Adam(params, lr=self.lr)
            self.target_updater = SoftUpdate(loss, tau=self.tau)  # (it copies the online values into the targets)
            if old_target is not None:
                with torch.no_grad():
                    for key, value in loss.target_value_network_params.items(True, True):
                        if key in old_target.keys(True, True):
                            prev = old_target.get(key)
                            value.data[tuple(slice(0, s) for s in prev.shape)] = prev
        else:
            try:  # one fused kernel for every parameter (torch's fused Adam runs on the CPU and CUDA)
                optim = torch.optim.Adam(params, lr=self.lr, fused=True)
            except (RuntimeError, TypeError):
                optim = torch.optim.Adam(params, lr=self.lr)
            target = copy.deepcopy(self.policy.qnet).requires_grad_(False)
            if self.target_qnet is not None:
                with torch.no_grad():
                    for new, old in zip(target.parameters(), self.target_qnet.parameters()):
                        new[tuple(slice(0, s) for s in old.shape)] = old
            self.target_qnet = target
        if self.optim is not None:
            for p in params:
                if p in self.optim.state:
                    optim.state[p] = self.optim.state[p]
        self.optim = optim

    def on_option_added(self, initial_value: float) -> int:
        """Grow the policy by one option with the optimistic ``initial_value``; returns its index."""
        index = self.policy.add_option(initial_value)
        self._build()
        return index

    def __len__(self) -> int:
        return len(self.buffer)

    @property
    def ready(self) -> bool:
        return len(self.buffer) >= self.batch_size

    def extend(self, transitions: TensorDictBase) -> None:
        """Store SMDP transitions: ``observation``, ``option``, ``steps_to_next_obs`` and ``next`` entries."""
        if transitions.batch_size.numel():
            self.buffer.extend(transitions.to(self.device))

    def with_masks(self, batch: TensorDictBase) -> TensorDictBase:
        """Add the ``admissible`` masks: all-True at ``s_t``, Eq. 2 at ``s_{t+tau}``."""
        n = self.policy.n_options
        batch.set("admissible", torch.ones(*batch.batch_size, n, dtype=torch.bool, device=batch.device))
        next_obs = batch.get(("next", self.policy.observation_key))
        batch.set(("next", "admissible"), self.option_set.admissible(next_obs)[..., :n])
        return batch

    def update(self, batch: TensorDictBase | None = None) -> float:
        """One gradient step on a sampled batch (or on ``batch``); returns the loss."""
        if batch is None:
            batch = self.buffer.sample()
        optim = self.optim
        if self.learner == "torchrl":
            loss = self.loss(self.with_masks(batch))["loss"]
        else:
            loss = self._plain_loss(batch)
        optim.zero_grad(set_to_none=True)  # type: ignore[union-attr]
        loss.backward()
        optim.step()  # type: ignore[union-attr]
        if self.learner == "torchrl":
            self.target_updater.step()
        else:
            with torch.no_grad():
                for target, online in zip(self.target_qnet.parameters(), self.policy.qnet.parameters()):  # type: ignore
                    target.lerp_(online, self.tau)
        self.num_updates += 1
        return float(loss.detach())

    def _plain_loss(self, batch: TensorDictBase) -> torch.Tensor:
        """``DQNLoss(double_dqn=True, delay_value=True)`` with the TD(0) estimator, on plain tensors:
        ``y = r + gamma^tau (1 - terminated) Q_target(s', argmax_{o admissible at s'} Q(s', o))`` and
        ``loss = mean(loss_function(Q(s, o), y))``."""
        key = self.policy.observation_key
        obs, next_obs = batch.get(key), batch.get(("next", key))
        option = batch.get(self.policy.option_key).reshape(-1, 1)
        b = obs.shape[0]
        q_both = self.policy.qnet(torch.cat([obs, next_obs]))
        q = q_both[:b].gather(1, option).squeeze(1)
        with torch.no_grad():
            mask = self.option_set.admissible(next_obs)[..., : q_both.shape[-1]]
            greedy = q_both[b:].masked_fill(~mask, float("-inf")).argmax(-1, keepdim=True)
            q_next = self.target_qnet(next_obs).gather(1, greedy).squeeze(1)  # type: ignore[misc]
            discount = torch.pow(self.gamma, batch.get("steps_to_next_obs").reshape(-1).to(q_next.dtype))
            not_terminated = (~batch.get(("next", "terminated")).reshape(-1)).to(q_next)
            target = batch.get(("next", "reward")).reshape(-1).to(q_next) + discount * not_terminated * q_next
        return _LOSSES[self.loss_function](q, target)

    def state_dict(self) -> dict:
        target = self.loss.state_dict() if self.learner == "torchrl" else self.target_qnet.state_dict()  # type: ignore
        return {"learner": self.learner, "target": target, "optim": self.optim.state_dict(),  # type: ignore
                "num_updates": self.num_updates}

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict`'s output, also one written before 0.2 (``"implementation"``: ``"fused"`` is
        the ``"plain"`` learner) or before 0.1's plain path (``"loss"``: ``DQNLoss``'s state)."""
        if "learner" not in state:
            if "loss" in state:
                state = {"learner": "torchrl", "target": state["loss"], "optim": state["optim"],
                         "num_updates": state["num_updates"]}
            else:
                state = {**state, "learner": {"fused": "plain"}.get(state["implementation"], state["implementation"])}
        if state["learner"] != self.learner:
            raise ValueError(f"SMDPQLearner: the state is of the {state['learner']!r} learner; resume it with "
                             f"policy_over_options.learner={state['learner']}")
        if self.learner == "torchrl":
            self.loss.load_state_dict(state["target"])
        else:
            self.target_qnet.load_state_dict(state["target"])  # type: ignore[union-attr]
        self.optim.load_state_dict(state["optim"])  # type: ignore[union-attr]
        self.num_updates = int(state["num_updates"])
