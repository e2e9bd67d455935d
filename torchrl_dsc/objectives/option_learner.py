"""Learning an option's policy with TorchRL's DDPGLoss (paper section 3.1, Table 2) or TD3Loss."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded
from torchrl.objectives import DDPGLoss, SoftUpdate, TD3Loss, ValueEstimators

from torchrl_dsc.data.replay import StagedReplayBuffer
from torchrl_dsc.data.routing import _as_tensordict, row_keys
from torchrl_dsc.modules.option import Option

__all__ = ["OptionLearner", "ALGORITHMS"]

ALGORITHMS = ("ddpg", "td3")


class OptionLearner:
    """One option's learner: a replay buffer, TorchRL's ``DDPGLoss`` (or ``TD3Loss``), Adam and soft target updates.

    With DDPG the option's own actor and critic are the loss's online networks, so each :meth:`update` trains the
    option in place. ``TD3Loss`` trains twin copies of the critic that live in the loss (the option's ``actor`` is
    still trained in place); :meth:`init_from` and checkpoints carry the loss's state, so nothing is lost. DDPG
    uses a target actor and a target critic (``delay_actor=True, delay_value=True``, the paper's Table 2 setting;
    TorchRL's default has no target actor). TD3 (``algorithm="td3"``) has twin critics, target policy
    smoothing and updates the actor every ``policy_delay`` steps.

    With ``build_loss=False`` it is the option's replay buffer only (a
    :class:`~torchrl_dsc.objectives.stacked.StackedDDPG` does the updates, as in :class:`~torchrl_dsc.agent.DSCAgent`).

    The buffer holds primitive transitions labelled with *this option's* reward and termination
    (``("next", "reward")``, ``("next", "terminated")``, ``("next", "done")``), see
    :func:`torchrl_dsc.data.relabel_for_option`.

    Args:
        option: the option whose ``actor`` and ``critic`` are trained.
        algorithm: ``"ddpg"`` or ``"td3"``.
        gamma, tau: discount and soft-update rate (Table 2: 0.99, 0.01).
        actor_lr, critic_lr: Adam learning rates (Table 2: 1e-4, 1e-3).
        critic_weight_decay: L2 on the critic (the original code: 1e-2; the paper does not say; default 0).
        batch_size, buffer_size: replay settings (Table 2: 64, 1e6).
        policy_delay: TD3's actor update period.
        policy_noise, noise_clip: TD3's target policy smoothing (TorchRL's defaults, 0.2 and 0.5).
        device: where buffer and networks live.
        build_loss: whether to build the TorchRL loss (``False``: the replay buffer only).
        write_interval: the buffer's :class:`~torchrl_dsc.data.StagedReplayBuffer` ``write_interval`` (rows staged
            between TorchRL ``extend`` calls; sampling sees staged rows, so it only changes the cost).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_dsc.envs import GoalTest
        >>> from torchrl_dsc.modules import Option
        >>> goal = GoalTest(indices=(0, 1), center=(0.0, 8.0), radius=0.6)
        >>> o_G = Option(0, obs_dim=6, action_dim=2, goal_test=goal, classifier_indices=(0, 1), is_global=True)
        >>> learner = OptionLearner(o_G, batch_size=8, buffer_size=100)
        >>> n = 16
        >>> batch = TensorDict({
        ...     "observation": torch.randn(n, 6), "action": torch.rand(n, 2) * 2 - 1,
        ...     "next": {"observation": torch.randn(n, 6), "reward": -torch.ones(n, 1),
        ...              "done": torch.zeros(n, 1, dtype=torch.bool),
        ...              "terminated": torch.zeros(n, 1, dtype=torch.bool)},
        ... }, [n])
        >>> learner.extend(batch)
        >>> sorted(learner.update().keys())
        ['loss_actor', 'loss_value']
    """

    def __init__(
        self,
        option: Option,
        algorithm: str = "ddpg",
        gamma: float = 0.99,
        tau: float = 0.01,
        actor_lr: float = 1e-4,
        critic_lr: float = 1e-3,
        critic_weight_decay: float = 0.0,
        batch_size: int = 64,
        buffer_size: int = 1_000_000,
        policy_delay: int = 2,
        policy_noise: float = 0.2,
        noise_clip: float = 0.5,
        device: torch.device | str | None = None,
        build_loss: bool = True,
        write_interval: int = 64,
    ) -> None:
        if algorithm not in ALGORITHMS:
            raise ValueError(f"OptionLearner: algorithm must be one of {ALGORITHMS}, got {algorithm!r}")
        if option.actor is None or option.critic is None:
            raise ValueError(f"OptionLearner: {option.name} has no networks yet (phase {option.phase.name})")
        self.option = option
        self.algorithm = algorithm
        self.batch_size = int(batch_size)
        self.policy_delay = int(policy_delay)
        self.device = torch.device(device) if device is not None else option.positive_states.device
        self.buffer = StagedReplayBuffer(int(buffer_size), self.batch_size, write_interval, device=self.device)
        self.num_updates = 0
        self.loss = None
        if not build_loss:  # the buffer only: a StackedDDPG does this option's updates
            return
        if algorithm == "ddpg":
            self.loss = DDPGLoss(option.actor, option.critic, delay_actor=True, delay_value=True, loss_function="l2")
            actor_params = list(self.loss.actor_network_params.values(True, True))
            critic_params = list(self.loss.value_network_params.values(True, True))
        else:
            spec = Bounded(-1.0, 1.0, shape=(option.action_dim,), device=self.device)
            # loss_function="l2": TD3's mean squared TD error (Fujimoto et al., 2018) and the same as DDPGLoss's.
            # TorchRL's TD3Loss defaults to smooth_l1, which clips each sample's gradient to 1 once |TD error| > 1,
            # i.e. nearly always with a -1 per step reward and values near -100.
            self.loss = TD3Loss(option.actor, option.critic, action_spec=spec, delay_actor=True, delay_qvalue=True,
                                loss_function="l2", policy_noise=policy_noise, noise_clip=noise_clip)
            actor_params = list(self.loss.actor_network_params.values(True, True))
            critic_params = list(self.loss.qvalue_network_params.values(True, True))
        self.loss.make_value_estimator(ValueEstimators.TD0, gamma=gamma)
        self.actor_optim = torch.optim.Adam(actor_params, lr=actor_lr)
        self.critic_optim = torch.optim.Adam(critic_params, lr=critic_lr, weight_decay=critic_weight_decay)
        self.target_updater = SoftUpdate(self.loss, tau=tau)

    @torch.no_grad()
    def init_from(self, other: OptionLearner) -> None:
        """Start from ``other``'s networks, online and target (section 3.2: a new option copies the global DDPG).

        Optimiser statistics and the replay buffer start empty: the option then learns on its own.
        """
        if self.loss is None or other.loss is None:
            raise RuntimeError("OptionLearner.init_from: needs learners built with their loss")
        if other.algorithm != self.algorithm:
            raise ValueError(f"OptionLearner.init_from: {other.algorithm} learner into a {self.algorithm} learner")
        self.loss.load_state_dict(other.loss.state_dict())

    def __len__(self) -> int:
        return len(self.buffer)

    def extend(self, transitions: TensorDictBase) -> None:
        """Store primitive transitions already labelled with this option's reward and termination."""
        if transitions.batch_size.numel():
            if transitions.device != self.device:
                transitions = transitions.to(self.device)
            self.buffer.extend(transitions)

    def extend_rows(self, rows: tuple[torch.Tensor, ...], observation_key: str = "observation") -> None:
        """:meth:`extend` with the transitions as :func:`torchrl_dsc.data.routing.route_rows` gives them (``obs,
        action, next_obs, reward, terminated, done``): staged into the buffer without a tensordict where it can be
        (:meth:`StagedReplayBuffer.stage_rows <torchrl_dsc.data.StagedReplayBuffer.stage_rows>`), else extended as
        one. The same rows are stored either way."""
        if not rows[0].shape[0]:
            return
        keys = row_keys(self.option.action_key, observation_key)
        if rows[0].device == self.device and self.buffer.stage_rows(keys, list(rows)) is not None:
            return
        self.extend(_as_tensordict(rows, self.option.action_key, observation_key))

    @property
    def ready(self) -> bool:
        return len(self.buffer) >= self.batch_size

    def update(self, batch: TensorDictBase | None = None) -> dict[str, float]:
        """One gradient step on a sampled batch (or on ``batch``); returns the losses."""
        if self.loss is None:
            raise RuntimeError("OptionLearner.update: built with build_loss=False (a StackedDDPG updates it)")
        if batch is None:
            batch = self.buffer.sample()
        out = self.loss(batch)
        value_key = "loss_value" if self.algorithm == "ddpg" else "loss_qvalue"
        self.critic_optim.zero_grad(set_to_none=True)
        self.actor_optim.zero_grad(set_to_none=True)
        update_actor = self.algorithm == "ddpg" or self.num_updates % self.policy_delay == 0
        total = out[value_key] + (out["loss_actor"] if update_actor else 0.0)
        total.backward()
        self.critic_optim.step()
        if update_actor:
            self.actor_optim.step()
        self.target_updater.step()
        self.num_updates += 1
        losses = {"loss_actor": out["loss_actor"].detach(), "loss_value": out[value_key].detach()}
        return {k: float(v) for k, v in losses.items()}

    def state_dict(self) -> dict:
        if self.loss is None:
            return {"num_updates": self.num_updates}
        return {
            "loss": self.loss.state_dict(),
            "actor_optim": self.actor_optim.state_dict(),
            "critic_optim": self.critic_optim.state_dict(),
            "num_updates": self.num_updates,
        }

    def load_state_dict(self, state: dict) -> None:
        if self.loss is None:
            self.num_updates = int(state["num_updates"])
            return
        self.loss.load_state_dict(state["loss"])
        self.actor_optim.load_state_dict(state["actor_optim"])
        self.critic_optim.load_state_dict(state["critic_optim"])
        self.num_updates = int(state["num_updates"])
