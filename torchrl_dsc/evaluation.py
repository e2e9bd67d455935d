"""Test rollouts as in the paper's HAC comparison (section 4.1): from each start state, exploration off, nothing
learning."""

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


@torch.no_grad()
def rollout_episode(
    env: EnvBase, option_set: OptionSet, policy: PolicyOverOptions | None, start_index: int | None = None,
    gamma: float = 0.99,
) -> EvalResult:
    """Run one greedy episode (no noise, epsilon 0, no forced executions, no learning) on a single env.

    ``policy`` None: a flat agent, whose global option acts at every step."""
    reset_td = None
    if start_index is not None:
        reset_td = TensorDict({"start_index": torch.tensor(start_index, dtype=torch.long)}, [])
    collector = OptionCollector(env, option_set, policy, frames_per_batch=1, gamma=gamma, explore=False,
                                reset_td=reset_td, smdp_transitions=False)
    observations = [collector.current_observation[0].clone()]
    options, total, success = [], 0.0, False
    while True:
        primitive, _ = collector._step(reset=False)
        nxt = primitive.get("next")
        total += float(nxt.get("reward").sum())
        options.append(int(primitive.get("option")[0]))
        observations.append(nxt.get("observation")[0].clone())
        if bool(nxt.get("done").any()):
            success = bool(nxt.get("terminated").any())
            break
    return EvalResult(
        start_index=-1 if start_index is None else int(start_index),
        episode_return=total,
        success=success,
        steps=len(options),
        observations=torch.stack(observations).numpy(),
        options=np.asarray(options, dtype=np.int64),
    )


def evaluate(
    env: EnvBase, option_set: OptionSet, policy: PolicyOverOptions | None, n_starts: int, rollouts_per_start: int = 1,
    gamma: float = 0.99,
) -> list[EvalResult]:
    """Test rollouts from every start state (``rollouts_per_start`` each)."""
    return [
        rollout_episode(env, option_set, policy, start_index=i, gamma=gamma)
        for i in range(n_starts)
        for _ in range(rollouts_per_start)
    ]
