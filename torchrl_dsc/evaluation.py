"""Test rollouts as in the paper's HAC comparison (section 4.1): from each start state, exploration off, nothing
learning.

Dead-lock rule: a greedy policy in these deterministic tasks can stall, e.g. the global option pushing into a wall
(a blocked move leaves the point where it is, so the same greedy choice repeats). A test rollout whose classifier
features (the position, and ``has_key`` in Four Rooms) have not changed for ``stall_steps`` consecutive steps is a
dead-lock: it ends there as a failure, and each remaining step of the horizon is charged the last step's reward,
which is what the rollout would have collected had it stayed (the return is that of a rollout that never leaves;
only one that would have escaped later is cut short). ``EvalResult.stalled_steps`` counts the steps from the
start of the stall to the horizon, and ``eval/stalled_steps`` in the metrics their mean, for every method alike.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.envs import EnvBase

from torchrl_dsc.collectors.option_collector import OptionCollector
from torchrl_dsc.modules.option_set import OptionSet
from torchrl_dsc.modules.policy_over_options import PolicyOverOptions

__all__ = ["EvalResult", "evaluate", "rollout_episode"]


@dataclass
class EvalResult:
    """One test rollout: its return, whether it reached the goal, its length, and the path it took."""

    start_index: int
    episode_return: float
    success: bool
    steps: int
    observations: np.ndarray  # [steps + 1, obs_dim]
    options: np.ndarray  # [steps] the option that acted at each step (0: the global option, primitive actions)
    stalled_steps: int = 0  # steps from the start of a dead-lock to the horizon (0: none; see the module docstring)


@torch.no_grad()
def rollout_episode(
    env: EnvBase, option_set: OptionSet, policy: PolicyOverOptions | None, start_index: int | None = None,
    gamma: float = 0.99, stall_steps: int = 50,
) -> EvalResult:
    """Run one greedy episode (no noise, epsilon 0, no forced executions, no learning) on a single env.

    ``policy`` None: a flat agent, whose global option acts at every step. ``stall_steps``: the dead-lock rule of
    the module docstring (0 turns it off; it needs the env's ``max_episode_steps``)."""
    reset_td = None
    if start_index is not None:
        reset_td = TensorDict({"start_index": torch.tensor(start_index, dtype=torch.long)}, [])
    collector = OptionCollector(env, option_set, policy, frames_per_batch=1, gamma=gamma, explore=False,
                                reset_td=reset_td, smdp_transitions=False)
    observations = [collector.current_observation[0].clone()]
    options, total, success = [], 0.0, False
    horizon = getattr(env, "max_episode_steps", None)
    features = list(option_set.global_option.classifier_indices)
    still, stalled = 0, 0
    while True:
        primitive, _ = collector.step_envs(auto_reset=False)
        nxt = primitive.get("next")
        reward = float(nxt.get("reward").sum())
        total += reward
        options.append(int(primitive.get("option")[0]))
        observations.append(nxt.get("observation")[0].clone())
        if bool(nxt.get("done").any()):
            success = bool(nxt.get("terminated").any())
            break
        still = still + 1 if torch.equal(observations[-1][features], observations[-2][features]) else 0
        if stall_steps and horizon is not None and still >= stall_steps:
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
    env: EnvBase, option_set: OptionSet, policy: PolicyOverOptions | None, n_starts: int, rollouts_per_start: int = 1,
    gamma: float = 0.99, stall_steps: int = 50,
) -> list[EvalResult]:
    """Test rollouts from every start state (``rollouts_per_start`` each)."""
    return [
        rollout_episode(env, option_set, policy, start_index=i, gamma=gamma, stall_steps=stall_steps)
        for i in range(n_starts)
        for _ in range(rollouts_per_start)
    ]
