"""Acting with PPOC's options: the on-policy collector (``traj_segment_generator`` of ``pposgd_simple.py``) and the
greedy test rollouts of the DSC paper's protocol (section 4.1).

Call-and-return execution: at an episode start ``pi_O`` samples an option; the option's Gaussian samples each
action; after each step the option's termination is sampled at the new state and, if it fires, ``pi_O``
samples the next option (possibly the same one) and the deliberation cost is charged on that step's reward. Test
rollouts take the intra-option means, the most likely option and terminate where ``beta > 0.5``.

Both step a TorchRL env through its public ``reset`` / ``step``; the action sent to the env is clipped to the
action spec, the unclipped sample is what the log-probability scores (the PPOC code sends the raw sample and
MuJoCo clips it). Acting draws from :func:`~torchrl_dsc.baselines.ppoc.networks.action_distribution`, the
distribution of the ``ProbabilisticActor`` that ``ClipPPOLoss`` scores, without the actor's tensordict wrapping
(most of a step's cost when called one state at a time).
"""

from __future__ import annotations

from typing import Any, cast

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import EnvBase

from torchrl_dsc.baselines.ppoc.networks import PPOCNetworks, action_distribution
from torchrl_dsc.evaluation import EvalResult

__all__ = ["OptionCriticCollector", "evaluate_ppoc", "greedy_rollout"]


class OptionCriticCollector:
    """Steps one env with PPOC's options and keeps every step since the last :meth:`take`.

    Args:
        env: a TorchRL env with ``"observation"`` and a bounded ``"action"`` (e.g. :func:`torchrl_dsc.envs.make_env`).
        nets: the :class:`~torchrl_dsc.baselines.ppoc.networks.PPOCNetworks` that act.
        reward_scale: the learning reward is ``reward_scale * reward`` (PPOC: 0.1 with several options).
        deliberation_cost: ``xi``, subtracted from the learning reward of a step after which the option terminated.

    :meth:`step` returns the step's row: ``observation``, ``option``, ``decision``, ``action``,
    ``action_log_prob`` and ``("next", ...)`` with ``observation``, ``option`` (the option acting at the next state),
    ``reward`` (the learning reward), ``env_reward`` (the env's), ``done``, ``terminated``, ``truncated``. The
    episode in progress continues across :meth:`take`; an episode end resets the env at the next :meth:`step`,
    with the options given to :meth:`set_reset_options`.

    Examples:
        >>> from torchrl_dsc.envs import make_env
        >>> env = make_env("point_maze", max_episode_steps=5)
        >>> collector = OptionCriticCollector(env, PPOCNetworks(6, 2, 2))
        >>> rows = [collector.step() for _ in range(7)]
        >>> batch = collector.take()
        >>> batch.shape, batch["next", "done"].squeeze(-1).tolist()
        (torch.Size([7]), [False, False, False, False, True, False, False])
        >>> bool(batch["decision"][0]) and bool(batch["decision"][5])  # options chosen at each episode start
        True
    """

    def __init__(
        self, env: EnvBase, nets: PPOCNetworks, reward_scale: float = 1.0, deliberation_cost: float = 0.0
    ) -> None:
        self.env, self.nets = env, nets
        self.reward_scale, self.deliberation_cost = float(reward_scale), float(deliberation_cost)
        space = env.action_spec.space
        self._low, self._high = space.low, space.high
        self._rows: list[TensorDictBase] = []
        self._obs: torch.Tensor | None = None  # None: the env must be reset before the next step
        self._option = torch.zeros((), dtype=torch.int64)
        self._decision = True
        self._reset_options: dict[str, Any] = {}

    def __len__(self) -> int:
        return len(self._rows)

    def set_reset_options(self, **options: Any) -> None:
        """Reset options for every later episode start, e.g. ``uniform_start=True`` (a False drops it)."""
        for key, value in options.items():
            if value is False or value is None:
                self._reset_options.pop(key, None)
            else:
                self._reset_options[key] = value

    def _choose(self, obs: torch.Tensor) -> torch.Tensor:
        logits = self.nets.option_logits(obs)
        return torch.distributions.Categorical(logits=logits).sample()

    @torch.no_grad()
    def step(self) -> TensorDictBase:
        """Act for one env step (resetting first after an episode end) and keep the step's row."""
        if self._obs is None:
            reset_td = TensorDict({k: torch.tensor(v) for k, v in self._reset_options.items()}, [])
            self._obs = self.env.reset(reset_td).get("observation")
            self._option, self._decision = self._choose(self._obs), True
        obs, option = self._obs, self._option
        dist = action_distribution(self.nets, obs, option)
        action = dist.sample()
        env_in = TensorDict({"action": action.clamp(self._low, self._high)}, [])
        nxt = self.env.step(env_in).get("next")
        next_obs, env_reward, done = nxt.get("observation"), nxt.get("reward"), nxt.get("done")
        terminate = bool(torch.rand(()) < self.nets.terminations(next_obs)[option])
        next_option = self._choose(next_obs) if terminate else option
        reward = env_reward * self.reward_scale - (self.deliberation_cost if terminate else 0.0)
        next_td = TensorDict({  # (a TensorDict, not a dict: a nested dict costs an import lookup per step)
            "observation": next_obs, "option": next_option, "reward": reward, "env_reward": env_reward,
            "done": done, "terminated": nxt.get("terminated"), "truncated": nxt.get("truncated"),
        }, [])
        row = TensorDict({
            "observation": obs, "option": option, "decision": torch.tensor(self._decision), "action": action,
            "action_log_prob": dist.log_prob(action), "next": next_td,
        }, [])
        self._rows.append(row)
        if bool(done.any()):
            self._obs = None
        else:
            self._obs, self._option, self._decision = next_obs, next_option, terminate
        return row

    def take(self) -> TensorDictBase:
        """The kept steps as one ``[N]`` tensordict, in order; the collector starts a new batch."""
        batch = torch.stack(self._rows) if self._rows else None
        self._rows = []
        return batch

    def state_dict(self) -> dict[str, Any]:
        """The kept steps (tensors only). Saved at an episode end, the env needs no state: the next step resets."""
        if self._obs is not None:
            raise RuntimeError("OptionCriticCollector.state_dict: call it between episodes (after a done step)")
        rows = cast(TensorDictBase, torch.stack(self._rows)).to_dict() if self._rows else None
        return {"rows": rows, "size": len(self._rows)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self._obs, self._rows = None, []
        if state["size"]:
            self._rows = list(TensorDict(state["rows"], [state["size"]]).unbind(0))


@torch.no_grad()
def greedy_rollout(env: EnvBase, nets: PPOCNetworks, start_index: int | None = None) -> EvalResult:
    """One test episode: intra-option means, ``argmax pi_O`` at each decision, termination where ``beta > 0.5``;
    nothing is stored or learned. ``EvalResult.options`` holds ``1 +`` the PPOC option acting at each step: in
    :class:`~torchrl_dsc.evaluation.EvalResult` (and the plots that draw it) 0 is DSC's global option, which PPOC
    does not have.

    Examples:
        >>> from torchrl_dsc.envs import make_env
        >>> result = greedy_rollout(make_env("point_maze", max_episode_steps=4), PPOCNetworks(6, 2, 2), 0)
        >>> result.steps, result.observations.shape, result.success
        (4, (5, 6), False)
    """
    reset_td = None
    if start_index is not None:
        reset_td = TensorDict({"start_index": torch.tensor(start_index, dtype=torch.long)}, [])
    space = env.action_spec.space
    obs = env.reset(reset_td).get("observation")
    option = nets.option_logits(obs).argmax(-1)
    observations, options, total, success = [obs.clone()], [], 0.0, False
    while True:
        action = action_distribution(nets, obs, option).deterministic_sample  # the mean
        nxt = env.step(TensorDict({"action": action.clamp(space.low, space.high)}, [])).get("next")
        obs = nxt.get("observation")
        total += float(nxt.get("reward").sum())
        options.append(int(option) + 1)
        observations.append(obs.clone())
        if bool(nxt.get("done").any()):
            success = bool(nxt.get("terminated").any())
            break
        if float(nets.terminations(obs)[option]) > 0.5:
            option = nets.option_logits(obs).argmax(-1)
    return EvalResult(
        start_index=-1 if start_index is None else int(start_index),
        episode_return=total,
        success=success,
        steps=len(options),
        observations=torch.stack(observations).cpu().numpy(),
        options=np.asarray(options, dtype=np.int64),
    )


def evaluate_ppoc(env: EnvBase, nets: PPOCNetworks, n_starts: int, rollouts_per_start: int = 1) -> list[EvalResult]:
    """Greedy test rollouts from every start state (``rollouts_per_start`` each), as
    :func:`torchrl_dsc.evaluation.evaluate`."""
    return [greedy_rollout(env, nets, start_index=i) for i in range(n_starts) for _ in range(rollouts_per_start)]
