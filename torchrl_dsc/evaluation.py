"""Test rollouts as in the paper's HAC comparison (section 4.1): from each start state, exploration off, nothing
learning.

Dead-lock rule: a greedy policy in these deterministic tasks can stall, e.g. the global option pushing into a wall
(a blocked move leaves the point where it is, so the same greedy choice repeats). A stall is a run of steps over
which the classifier features (the position, and ``has_key`` in Four Rooms) do not change. It is a dead-lock once
it has lasted ``stall_steps`` steps **and** the policy over options, deciding again inside it, chose an option it
had already chosen during it: a stalled learned option ends by its time-out and the next choice may leave, so it
is never cut short. The global option decides at every step, so for it, and for flat agents, the rule is
``stall_steps`` unchanged steps. A dead-locked rollout ends there as a failure, and each remaining step of the
horizon is charged the last step's reward, which is what the rollout would have collected had it stayed.
``EvalResult.stalled_steps`` counts the steps from the start of the stall to the horizon, and
``eval/stalled_steps`` in the metrics their mean, for every method alike.

No-repeat rule (``no_repeat=True``, config ``eval_no_repeat``): inside a stall, the greedy policy over options does
not choose again an option it has already chosen during the stall while another is admissible (deterministic
options from the same features would repeat what just failed to move); once every admissible option has been
tried, it chooses among all of them as usual. Flat agents have one option, so for them the rule changes nothing.

Starts: the five tasks' envs (:class:`~torchrl_dsc.envs.TaskEnv`) start where they are told (``start_index``), so
:func:`evaluate` runs its rollouts from each start state in turn. Another env cannot be told (a ``TransformedEnv``
does not pass the entry on, and other envs ignore it), so asking one for a start index raises instead of silently
starting elsewhere; ``evaluate(..., n_starts=None)`` runs its rollouts from the env's own reset, and their results
carry ``start_index = -1`` (``EvalResult.start``: ``"reset"``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.envs import EnvBase

from torchrl_dsc.collectors.option_collector import OptionCollector
from torchrl_dsc.envs.factory import selects_starts
from torchrl_dsc.modules.option_set import OptionSet
from torchrl_dsc.modules.policy_over_options import PolicyOverOptions

__all__ = ["EvalResult", "evaluate", "rollout_episode"]


@dataclass
class EvalResult:
    """One test rollout: its return, whether it reached the goal, its length, and the path it took;
    ``start_index`` -1: from the env's own reset."""

    start_index: int
    episode_return: float
    success: bool
    steps: int
    observations: np.ndarray  # [steps + 1, obs_dim]
    options: np.ndarray  # [steps] the option that acted at each step (0: the global option, primitive actions)
    stalled_steps: int = 0  # steps from the start of a dead-lock to the horizon (0: none; see the module docstring)

    @property
    def start(self) -> str:
        """Where the rollout started: ``"start <i>"``, or ``"reset"`` (the env's own reset)."""
        return "reset" if self.start_index < 0 else f"start {self.start_index}"


@torch.no_grad()
def rollout_episode(
    env: EnvBase, option_set: OptionSet, policy: PolicyOverOptions | None, start_index: int | None = None,
    gamma: float = 0.99, stall_steps: int = 50, no_repeat: bool = True, max_episode_steps: int | None = None,
) -> EvalResult:
    """Run one greedy episode (no noise, epsilon 0, no forced executions, no learning) on a single env.

    ``policy`` None: a flat agent, whose global option acts at every step. ``start_index`` None: from the env's own
    reset; an index needs an env that selects starts (:func:`~torchrl_dsc.envs.selects_starts`). ``stall_steps``:
    the dead-lock rule of the module docstring (0 turns it off; it needs the horizon, ``max_episode_steps`` or else
    the env's attribute of that name); ``no_repeat``: its no-repeat rule. The observation entry read is
    ``option_set.observation_key``.

    Raises:
        ValueError: a ``start_index`` for an env that cannot be given a start.
    """
    reset_td = None
    if start_index is not None:
        if not selects_starts(env):
            raise ValueError(f"rollout_episode: start_index={start_index}, but {type(env).__name__} cannot be given "
                             "a start state (only a torchrl_dsc TaskEnv itself reads 'start_index'); pass "
                             "start_index=None to start from the env's own reset")
        reset_td = TensorDict({"start_index": torch.tensor(start_index, dtype=torch.long)}, [])
    features = list(option_set.global_option.classifier_indices)
    key = option_set.observation_key
    chooser = None if policy is None else _StallAwareChoice(policy, features, no_repeat)
    # (the chooser stands in for the policy: with explore=False the collector calls only its select)
    collector = OptionCollector(env, option_set, cast("PolicyOverOptions | None", chooser), frames_per_batch=1,
                                gamma=gamma, explore=False, observation_key=key, reset_td=reset_td,
                                smdp_transitions=False)
    observations = [collector.current_observation[0].clone()]
    options, total, success = [], 0.0, False
    horizon = max_episode_steps if max_episode_steps is not None else getattr(env, "max_episode_steps", None)
    still, stalled = 0, 0
    while True:
        primitive, _ = collector.step_envs(auto_reset=False)
        nxt = primitive.get("next")
        reward = float(nxt.get("reward").sum())
        total += reward
        option = int(primitive.get("option")[0])
        options.append(option)
        observations.append(nxt.get(key)[0].clone())
        if bool(nxt.get("done").any()):
            success = bool(nxt.get("terminated").any())
            break
        still = still + 1 if torch.equal(observations[-1][features], observations[-2][features]) else 0
        repeated = chooser is None or chooser.repeated  # a flat agent's one option repeats at every step
        if stall_steps and horizon is not None and still >= stall_steps and repeated:
            remaining = int(horizon) - len(options)
            total += reward * remaining
            stalled = still + remaining
            break
    return EvalResult(
        start_index=-1 if start_index is None else int(start_index),
        episode_return=total,
        success=success,
        steps=len(options),
        observations=torch.stack(observations).numpy(),
        options=np.asarray(options, dtype=np.int64),
        stalled_steps=stalled,
    )


def evaluate(
    env: EnvBase, option_set: OptionSet, policy: PolicyOverOptions | None, n_starts: int | None,
    rollouts_per_start: int = 1, gamma: float = 0.99, stall_steps: int = 50, no_repeat: bool = True,
    max_episode_steps: int | None = None,
) -> list[EvalResult]:
    """Test rollouts from every start state (``rollouts_per_start`` each), or with ``n_starts=None``
    ``rollouts_per_start`` rollouts from the env's own reset; see :func:`rollout_episode`.

    Examples:
        >>> from torchrl_dsc.envs import GoalBox, make_custom_envs
        >>> from torchrl_dsc.modules import Option, OptionSet
        >>> task = make_custom_envs(lambda: "MountainCarContinuous-v0", GoalBox([0], low=[0.45]), seed=0,
        ...                         max_episode_steps=20)
        >>> info = task.info
        >>> flat = OptionSet(Option(0, obs_dim=info.obs_dim, action_dim=info.action_dim, goal_test=info.goal_test,
        ...                         classifier_indices=info.classifier_indices, is_global=True, hidden=(8,)))
        >>> [(r.start, r.steps) for r in evaluate(task.eval_env, flat, None, None, rollouts_per_start=2)]
        [('reset', 20), ('reset', 20)]
        >>> evaluate(task.eval_env, flat, None, n_starts=1)
        Traceback (most recent call last):
        ...
        ValueError: rollout_episode: start_index=0, but TransformedEnv cannot be given a start state ...
    """
    starts = [None] if n_starts is None else range(n_starts)
    return [
        rollout_episode(env, option_set, policy, start_index=i, gamma=gamma, stall_steps=stall_steps,
                        no_repeat=no_repeat, max_episode_steps=max_episode_steps)
        for i in starts
        for _ in range(rollouts_per_start)
    ]


class _StallAwareChoice:
    """The greedy choices of ``policy`` (the collector's ``select``) with the stall bookkeeping of
    the module docstring: ``repeated`` is whether the latest choice was of an option already chosen since the
    features last changed; with ``no_repeat``, such options are left out while another is admissible."""

    def __init__(self, policy: PolicyOverOptions, features: list[int], no_repeat: bool) -> None:
        self.policy, self.features, self.no_repeat = policy, features, no_repeat
        self.here: torch.Tensor | None = None
        self.tried: set[int] = set()
        self.repeated = False

    def _admissible(self, obs: torch.Tensor, admissible: torch.Tensor) -> torch.Tensor | np.ndarray:
        here = obs.reshape(-1)[self.features]
        if self.here is None or not torch.equal(here, self.here):
            self.here, self.tried = here.clone(), set()
        if self.no_repeat and self.tried:
            left = admissible.reshape(-1).to(torch.bool).cpu().numpy().copy()
            left[list(t for t in self.tried if t < left.size)] = False
            if left[: self.policy.n_options].any():  # (options not yet among the outputs cannot be chosen)
                return left
        return admissible

    def _chose(self, choice: int) -> None:
        self.repeated = choice in self.tried
        self.tried.add(choice)

    def select(self, obs: torch.Tensor, admissible: torch.Tensor, explore: bool) -> torch.Tensor:
        left = self._admissible(obs, admissible.cpu())
        if left is not admissible:
            admissible = torch.as_tensor(left, device=admissible.device).reshape(admissible.shape)
        choice = self.policy.select(obs, admissible, explore)
        self._chose(int(choice.reshape(-1)[0]))
        return choice
