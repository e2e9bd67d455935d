"""Options learned with TorchRL losses (the ``agent.learner=torchrl`` back end): any ``LossModule`` per option."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded
from torchrl.objectives import DDPGLoss, LossModule, SoftUpdate, TD3Loss, ValueEstimators

__all__ = ["ALGORITHMS", "OptionLearner", "TorchRLLearners", "ddpg_loss", "td3_loss"]

#: the algorithms :class:`~torchrl_dsc.agent.DSCAgent` builds (``agent.algorithm``)
ALGORITHMS = ("ddpg", "td3")


def ddpg_loss(option: Any, gamma: float = 0.99) -> DDPGLoss:
    """The paper's DDPG for ``option`` (Table 2): ``DDPGLoss`` with a target actor and a target critic (TorchRL's
    default has no target actor), the mean squared TD error and TD(0) (``gamma ** steps_to_next_obs`` per sample
    when the batch has that key)."""
    loss = DDPGLoss(option.actor, option.critic, delay_actor=True, delay_value=True, loss_function="l2")
    loss.make_value_estimator(ValueEstimators.TD0, gamma=gamma)
    return loss


def td3_loss(option: Any, gamma: float = 0.99, policy_noise: float = 0.2, noise_clip: float = 0.5) -> TD3Loss:
    """TD3 (Fujimoto et al., 2018) for ``option``: ``TD3Loss`` with target networks, actions in [-1, 1], and
    ``loss_function="l2"``, TD3's mean squared TD error (TorchRL's default ``smooth_l1`` clips each sample's gradient
    once ``|TD error| > 1``, i.e. nearly always with a -1 per step reward and values near -100)."""
    spec = Bounded(-1.0, 1.0, shape=(option.action_dim,), device=next(option.actor.parameters()).device)
    loss = TD3Loss(option.actor, option.critic, action_spec=spec, delay_actor=True, delay_qvalue=True,
                   loss_function="l2", policy_noise=policy_noise, noise_clip=noise_clip)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=gamma)
    return loss


class OptionLearner:
    """One option's learning with a TorchRL actor-critic loss: the loss, two Adams and its soft target update.

    Every ``loss_*`` term of the loss's output is minimised by one backward pass of their sum (TorchRL's losses
    detach what each term must not train): the actor's parameters (``loss.actor_network_params``) by an Adam at
    ``actor_lr``, every other parameter of the loss (critics, SAC's temperature, ...) by an Adam at ``critic_lr``.
    The actor learns at updates 0, ``policy_delay``, 2 ``policy_delay``, ... (its term is left out of the sum at the
    others); after each update the target networks move by ``tau`` (``SoftUpdate``).

    Args:
        loss: a TorchRL ``LossModule`` with an actor (``actor_network_params``) and a ``loss_actor`` term, e.g.
            :func:`ddpg_loss`, :func:`td3_loss`, or TorchRL's ``SACLoss``.
        actor_lr, critic_lr: Adam learning rates (Table 2: 1e-4, 1e-3).
        critic_weight_decay: L2 on the non-actor parameters (the original code: 1e-2; the paper: not said).
        tau: soft-update rate (Table 2: 0.01).
        policy_delay: the actor's update period (TD3: 2).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_dsc.envs import GoalTest
        >>> from torchrl_dsc.modules import Option
        >>> goal = GoalTest(indices=(0, 1), center=(0.0, 8.0), radius=0.6)
        >>> o_G = Option(0, obs_dim=6, action_dim=2, goal_test=goal, classifier_indices=(0, 1), is_global=True)
        >>> learner = OptionLearner(ddpg_loss(o_G))
        >>> n = 16
        >>> batch = TensorDict({
        ...     "observation": torch.randn(n, 6), "action": torch.rand(n, 2) * 2 - 1,
        ...     "next": {"observation": torch.randn(n, 6), "reward": -torch.ones(n, 1),
        ...              "done": torch.zeros(n, 1, dtype=torch.bool),
        ...              "terminated": torch.zeros(n, 1, dtype=torch.bool)},
        ... }, [n])
        >>> sorted(learner.update(batch)), learner.num_updates
        (['loss_actor', 'loss_value'], 1)
    """

    def __init__(self, loss: LossModule, actor_lr: float = 1e-4, critic_lr: float = 1e-3,
                 critic_weight_decay: float = 0.0, tau: float = 0.01, policy_delay: int = 1) -> None:
        if int(policy_delay) < 1:
            raise ValueError(f"OptionLearner: policy_delay must be >= 1, got {policy_delay}")
        actor_params = list(loss.actor_network_params.values(True, True))
        mine = {id(p) for p in actor_params}
        others = [p for p in loss.parameters() if id(p) not in mine]
        self.loss = loss
        self.policy_delay = int(policy_delay)
        self.actor_optim = torch.optim.Adam(actor_params, lr=actor_lr)
        self.critic_optim = torch.optim.Adam(others, lr=critic_lr, weight_decay=critic_weight_decay)
        self.target_updater = SoftUpdate(loss, tau=tau)
        self.num_updates = 0

    @torch.no_grad()
    def init_from(self, other: OptionLearner) -> None:
        """Start from ``other``'s networks, online and target (section 3.2: a new option copies the global DDPG).
        Adam starts afresh."""
        self.loss.load_state_dict(other.loss.state_dict())

    def update(self, batch: TensorDictBase) -> dict[str, torch.Tensor]:
        """One gradient step on ``batch``; returns ``loss_actor`` and ``loss_value`` (``loss_qvalue`` of TD3 / SAC),
        detached."""
        out = self.loss(batch)
        update_actor = self.num_updates % self.policy_delay == 0
        terms = [v for k, v in out.items() if k.startswith("loss_") and (update_actor or k != "loss_actor")]
        self.actor_optim.zero_grad(set_to_none=True)
        self.critic_optim.zero_grad(set_to_none=True)
        sum(terms).backward()  # type: ignore[union-attr]
        self.critic_optim.step()
        if update_actor:
            self.actor_optim.step()
        self.target_updater.step()
        self.num_updates += 1
        value = out.get("loss_value", None)
        value = out.get("loss_qvalue") if value is None else value
        return {"loss_actor": out.get("loss_actor").detach(), "loss_value": value.detach()}

    def state_dict(self) -> dict:
        return {"loss": self.loss.state_dict(), "actor_optim": self.actor_optim.state_dict(),
                "critic_optim": self.critic_optim.state_dict(), "num_updates": self.num_updates}

    def load_state_dict(self, state: Mapping) -> None:
        if "loss" not in state:
            raise ValueError("this checkpoint was written with agent.learner=stacked; resume it with "
                             "agent.learner=stacked")
        self.loss.load_state_dict(state["loss"])
        self.actor_optim.load_state_dict(state["actor_optim"])
        self.critic_optim.load_state_dict(state["critic_optim"])
        self.num_updates = int(state["num_updates"])


class TorchRLLearners:
    """The options' learners on TorchRL losses: an :class:`OptionLearner` per option, built by ``make_loss``.

    The interface of :class:`~torchrl_dsc.objectives.StackedDDPG`: :meth:`add` an option (optionally starting
    from another's networks), :meth:`update` any subset of them on their own batches.

    Args:
        make_loss: ``option -> LossModule`` (e.g. ``functools.partial(ddpg_loss, gamma=0.99)``, or one building
            TorchRL's ``SACLoss`` around the option's actor and critic); the option acts with ``option.actor``.
        actor_lr, critic_lr, critic_weight_decay, tau, policy_delay: each :class:`OptionLearner`'s.

    Examples:
        >>> import functools, torch
        >>> from tensordict import TensorDict
        >>> from torchrl_dsc.envs import GoalTest
        >>> from torchrl_dsc.modules import Option
        >>> goal = GoalTest(indices=(0, 1), center=(0.0, 8.0), radius=0.6)
        >>> o_G = Option(0, obs_dim=6, action_dim=2, goal_test=goal, classifier_indices=(0, 1), is_global=True)
        >>> learners = TorchRLLearners(functools.partial(td3_loss, gamma=0.99), policy_delay=2)
        >>> learners.add(o_G)
        0
        >>> batch = TensorDict({
        ...     "observation": torch.randn(8, 6), "action": torch.rand(8, 2) * 2 - 1,
        ...     "next": {"observation": torch.randn(8, 6), "reward": -torch.ones(8, 1),
        ...              "done": torch.zeros(8, 1, dtype=torch.bool),
        ...              "terminated": torch.zeros(8, 1, dtype=torch.bool)}}, [8])
        >>> learners.update({0: batch})["loss_value"].shape, learners.updates
        (torch.Size([1]), [1])
    """

    def __init__(self, make_loss: Callable[[Any], LossModule], actor_lr: float = 1e-4, critic_lr: float = 1e-3,
                 critic_weight_decay: float = 0.0, tau: float = 0.01, policy_delay: int = 1) -> None:
        self.make_loss = make_loss
        self._kwargs = {"actor_lr": actor_lr, "critic_lr": critic_lr, "critic_weight_decay": critic_weight_decay,
                        "tau": tau, "policy_delay": policy_delay}
        self.learners: list[OptionLearner] = []

    def __len__(self) -> int:
        return len(self.learners)

    def __getitem__(self, index: int) -> OptionLearner:
        return self.learners[index]

    @property
    def updates(self) -> list[int]:
        """Updates taken by each option."""
        return [learner.num_updates for learner in self.learners]

    def add(self, option: Any, copy_from: int | None = None) -> int:
        """A learner for ``option``; with ``copy_from``, starting from that option's networks, online and target.
        Returns its index (0, 1, ... as added)."""
        learner = OptionLearner(self.make_loss(option), **self._kwargs)  # type: ignore[arg-type]
        if copy_from is not None:
            learner.init_from(self.learners[copy_from])
        self.learners.append(learner)
        return len(self.learners) - 1

    def update(self, batches: Mapping[int, TensorDictBase]) -> dict[str, torch.Tensor]:
        """One step for each option in ``batches`` (``{option index: TensorDict [B]}``); returns ``{"loss_actor":
        [G], "loss_value": [G]}`` in the order of the sorted indices."""
        outs = [self.learners[k].update(batches[k]) for k in sorted(batches)]
        return {key: torch.stack([out[key] for out in outs]) for key in ("loss_actor", "loss_value")}

    def state_dict(self) -> dict:
        return {"learners": [learner.state_dict() for learner in self.learners]}

    def load_state_dict(self, state: Mapping) -> None:
        for learner, s in zip(self.learners, state["learners"], strict=True):
            learner.load_state_dict(s)
