"""Hierarchical Actor-Critic (Levy et al., ICLR 2019): k goal-conditioned DDPG levels, each proposing the goal of
the level below, trained with hindsight action, hindsight goal and subgoal-test transitions.

:class:`HACAgent` runs one episode on a task env (:func:`torchrl_dsc.envs.make_env`) as the HAC code's
``layer.py`` ``train`` does, a recursion over levels:

- level ``i`` has H attempts (its ``horizon``) at its goal; level 0 acts in the env, a level above proposes a
  subgoal in the task's goal features and runs the level below on it;
- a level returns when its own goal or a higher one is hit, the episode ends, or its H attempts are spent;
- training explores: with ``random_action_prob`` a uniform random action or subgoal, else the actor's output plus
  Gaussian noise (``atomic_noise`` / ``subgoal_noise`` times the half-range), clipped; each subgoal is a *test*
  with probability ``subgoal_test_prob``, and under a test every level below acts greedily;
- every attempt is recorded in the level's :class:`~torchrl_dsc.baselines.hac_data.HindsightSequence`, which
  gives the transitions its buffer stores when the sequence ends;
- testing (``explore=False``) is greedy and stores nothing.

The top level's goal is the task's goal (:class:`~torchrl_dsc.baselines.hac_data.GoalSpace`). The env's own
horizon (the task's ``max_episode_steps``) bounds every episode, as for DSC and the flat baselines: the top level
keeps proposing subgoals until the episode ends, in sequences of H attempts, each finalised for hindsight goal
replay. (The HAC code ends a *training* episode after the top level's H attempts, at most H^k steps; its test
episodes run to the step budget as here. The fork chose H with H^3 close to the budget.) Learning happens
after each training episode: ``updates_per_episode`` updates per level (:meth:`HACAgent.learn`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.envs import EnvBase

from torchrl_dsc.agent import NonFiniteError
from torchrl_dsc.baselines.hac_config import resolve_horizons, resolve_subgoal_noise
from torchrl_dsc.baselines.hac_data import GoalSpace, HindsightSequence
from torchrl_dsc.baselines.hac_level import HACLevel
from torchrl_dsc.envs.base import TaskInfo

__all__ = ["HACAgent", "HACEpisode"]


@dataclass
class HACEpisode:
    """One episode: its env return, whether it reached the task's goal, its length and, when recorded, its path."""

    start_index: int
    episode_return: float
    success: bool
    steps: int
    observations: np.ndarray  # [steps + 1, obs_dim] when recorded, else [0, obs_dim]
    subgoals: np.ndarray  # [n, goal_dim] the top level's subgoals, when recorded
    stalled_steps: int = 0  # test rollouts: steps from a dead-lock's start to the horizon (torchrl_dsc.evaluation)

    @property
    def options(self) -> np.ndarray:
        """``[steps]`` zeros: the option column of :class:`~torchrl_dsc.evaluation.EvalResult` (HAC has no options,
        so its paths are drawn and compared like a flat agent's)."""
        return np.zeros(self.steps, dtype=np.int64)


@dataclass
class _Episode:
    env: EnvBase
    explore: bool
    obs: torch.Tensor
    goals: list
    maxed_out: list
    record: bool
    on_step: Callable[[int, torch.Tensor], None] | None = None
    stall_steps: int = 0
    still: int = 0
    stalled: int = 0
    done: bool = False
    terminated: bool = False
    steps: int = 0
    ret: float = 0.0
    observations: list = field(default_factory=list)
    subgoals: list = field(default_factory=list)


class HACAgent:
    """HAC's levels on one task, and the episode loop that acts, explores and stores their transitions.

    Args:
        cfg: a :class:`~torchrl_dsc.baselines.hac_config.HACConfig` (or an OmegaConf node of it).
        info: the task's :class:`~torchrl_dsc.envs.TaskInfo` (``info.name`` picks the fork's per-task defaults).
        goal_space: the task's goal features; :meth:`for_env` builds it from the env.
        device: where the networks and buffers live.

    Examples:
        >>> import torch
        >>> from torchrl_dsc.baselines import HACAgent, HACConfig
        >>> from torchrl_dsc.envs import make_env
        >>> env = make_env("point_maze", layout="######|#S..G#|#....#|######".replace("|", "\\n"), cell_size=1.0,
        ...                max_episode_steps=20)
        >>> agent = HACAgent.for_env(HACConfig(subgoal_horizon=4, batch_size=32, learning_starts=10,
        ...                                          updates_per_episode=2), env)
        >>> [level.horizon for level in agent.levels], agent.goal_space.end_goal.tolist()
        ([4, 4], [3.0, 0.0])
        >>> episode = agent.run_episode(env, explore=True)
        >>> episode.steps <= 20 and len(agent.levels[0].buffer) > 0
        True
        >>> sorted(agent.learn())
        ['level0/loss_actor', 'level0/loss_value', 'level1/loss_actor', 'level1/loss_value']
    """

    def __init__(self, cfg: Any, info: TaskInfo, goal_space: GoalSpace, device: torch.device | str = "cpu") -> None:
        self.cfg, self.info, self.goal_space = cfg, info, goal_space
        self.device = torch.device(device)
        horizons = resolve_horizons(cfg, info.name)
        k = len(horizons)
        self.top = k - 1
        subgoal_radius = cfg.subgoal_radius if cfg.subgoal_radius is not None else goal_space.goal_radius
        self.radii = [float(subgoal_radius)] * self.top + [goal_space.goal_radius]
        self.levels: list[HACLevel] = []
        for i, h in enumerate(horizons):
            low = -torch.ones(info.action_dim) if i == 0 else goal_space.low
            high = torch.ones(info.action_dim) if i == 0 else goal_space.high
            self.levels.append(HACLevel(
                i, info.obs_dim, goal_space.dim, low, high, h, gamma=cfg.gamma, actor_lr=cfg.actor_lr,
                critic_lr=cfg.critic_lr, hidden=tuple(cfg.hidden_sizes), q_init=cfg.q_init,
                target_tau=cfg.target_tau, batch_size=cfg.batch_size, learning_starts=cfg.learning_starts,
                buffer_size=cfg.buffer_size, device=self.device,
            ))
        noise = [float(cfg.atomic_noise)] + [resolve_subgoal_noise(cfg, info.name)] * self.top
        self.noise_std = [n * (lv.high - lv.low) / 2 for n, lv in zip(noise, self.levels)]
        self._random_action_prob = float(cfg.random_action_prob)
        self._subgoal_test_prob = float(cfg.subgoal_test_prob)
        self._num_replay_goals = int(cfg.num_replay_goals)
        self._updates = int(cfg.updates_per_episode)
        self._goal_dev = goal_space.end_goal.to(self.device)

    @classmethod
    def for_env(cls, cfg: Any, env: EnvBase, device: torch.device | str = "cpu") -> HACAgent:
        """An agent for a :func:`~torchrl_dsc.envs.make_env` env (its maze layout, where it has one, bounds the
        subgoals)."""
        info = env.task_info
        layout = getattr(getattr(env, "core", None), "layout", None)
        return cls(cfg, info, GoalSpace.from_task(info, layout), device=device)

    # ------------------------------------------------------------------ one episode
    @torch.no_grad()
    def run_episode(self, env: EnvBase, explore: bool, start_index: int | None = None, uniform_start: bool = False,
                    record: bool = False, stall_steps: int = 0,
                    on_step: Callable[[int, torch.Tensor], None] | None = None) -> HACEpisode:
        """Run one episode until the env ends it; with ``explore`` (training) the levels explore and store their
        transitions, else they act greedily and store nothing. ``record`` keeps the path and the top level's
        subgoals. ``stall_steps`` (test rollouts only; 0: off): the dead-lock rule of :mod:`torchrl_dsc.evaluation`,
        which ends a rollout whose goal features stayed unchanged that many steps as a failure, each remaining step
        of the horizon charged the last reward. ``on_step(steps, observation)`` is called after every env step (a
        progress bar)."""
        reset = TensorDict({}, [])
        if start_index is not None:
            reset.set("start_index", torch.tensor(start_index, dtype=torch.long))
        if uniform_start:
            reset.set("uniform_start", torch.tensor(True))
        obs = env.reset(reset).get("observation").to(self.device)
        ep = _Episode(env, explore, obs, goals=[None] * self.top + [self._goal_dev],
                      maxed_out=[False] * len(self.levels), record=record, on_step=on_step,
                      stall_steps=0 if explore else int(stall_steps))
        if record:
            ep.observations.append(obs.cpu())
        while not ep.done:
            self._run_level(ep, self.top, subgoal_test=False)
        dim = self.info.obs_dim
        return HACEpisode(
            start_index=-1 if start_index is None else int(start_index),
            episode_return=ep.ret,
            success=ep.terminated,
            steps=ep.steps,
            observations=torch.stack(ep.observations).numpy() if record else np.zeros((0, dim), np.float32),
            subgoals=(torch.stack(ep.subgoals).cpu().numpy() if ep.subgoals
                      else np.zeros((0, self.goal_space.dim), np.float32)),
            stalled_steps=ep.stalled,
        )

    def _run_level(self, ep: _Episode, i: int, subgoal_test: bool) -> tuple[list[bool], int | None]:
        """Level ``i``'s attempts at ``ep.goals[i]`` (HAC code ``Layer.train``); returns every level's hit at the
        final state and the highest level hit (or None)."""
        level, goal, state = self.levels[i], ep.goals[i], ep.obs
        ep.maxed_out[i] = False
        seq = HindsightSequence(self.goal_space, self.radii[i], level.horizon) if ep.explore else None
        attempts = 0
        while True:
            action, test_next = self._choose(ep, i, state, goal, subgoal_test)
            if i > 0:
                ep.goals[i - 1] = action
                if i == self.top and ep.record:
                    ep.subgoals.append(action)
                status, highest = self._run_level(ep, i - 1, test_next)
            else:
                self._env_step(ep, action)
                status, highest = self._goal_status(ep)
            attempts += 1
            if seq is not None:
                # hindsight action: the subgoal if the level below hit it, else the goal it did reach
                hindsight = action if i == 0 or status[i - 1] else self.goal_space.project(ep.obs)
                penalise = i > 0 and test_next and ep.maxed_out[i - 1]
                seq.add(state, action, hindsight, ep.obs, goal, status[i], penalise)
            state = ep.obs
            higher_hit = highest is not None and highest >= i
            if higher_hit or ep.done or attempts >= level.horizon:
                ep.maxed_out[i] = attempts >= level.horizon and not status[i]
                if seq is not None:
                    level.extend(seq.finalize(self._num_replay_goals))
                if higher_hit or ep.done or i < self.top:
                    return status, highest
                attempts = 0  # the top level goes on with a new sequence of H attempts until the episode ends

    def _choose(self, ep: _Episode, i: int, state: torch.Tensor, goal: torch.Tensor,
                subgoal_test: bool) -> tuple[torch.Tensor, bool]:
        """Level ``i``'s action and whether the subgoal it proposes is tested (HAC code ``choose_action``)."""
        level = self.levels[i]
        if not ep.explore or subgoal_test:
            return level.act(state, goal), subgoal_test
        if float(torch.rand(())) < self._random_action_prob:
            action = level.low + (level.high - level.low) * torch.rand(level.low.shape, device=self.device)
        else:
            noisy = level.act(state, goal) + self.noise_std[i] * torch.randn(level.low.shape, device=self.device)
            action = torch.maximum(torch.minimum(noisy, level.high), level.low)
        return action, i > 0 and self._test_subgoal(i)

    def _test_subgoal(self, level: int) -> bool:
        """Whether the subgoal level ``level`` just proposed is a test (probability ``subgoal_test_prob``)."""
        return float(torch.rand(())) < self._subgoal_test_prob

    def _env_step(self, ep: _Episode, action: torch.Tensor) -> None:
        nxt = ep.env.step(TensorDict({"action": action.to(ep.env.device)}, [])).get("next")
        before, ep.obs = ep.obs, nxt.get("observation").to(self.device)
        reward = float(nxt.get("reward"))
        ep.ret += reward
        ep.steps += 1
        ep.terminated = bool(nxt.get("terminated"))
        ep.done = bool(nxt.get("done"))
        if not bool(torch.isfinite(ep.obs).all()):
            raise NonFiniteError("NaN or inf in an observation returned by the env", state_is_good=True)
        if ep.record:
            ep.observations.append(ep.obs.cpu())
        if ep.stall_steps and not ep.done:  # the dead-lock rule of torchrl_dsc.evaluation
            same = torch.equal(self.goal_space.project(ep.obs), self.goal_space.project(before))
            ep.still = ep.still + 1 if same else 0
            horizon = getattr(ep.env, "max_episode_steps", None)
            if horizon is not None and ep.still >= ep.stall_steps:
                remaining = int(horizon) - ep.steps
                ep.ret += reward * remaining
                ep.stalled = ep.still + remaining
                ep.done = True
        if ep.on_step is not None:
            ep.on_step(ep.steps, ep.obs)

    def _goal_status(self, ep: _Episode) -> tuple[list[bool], int | None]:
        """Which levels' goals the current state hits, and the highest (HAC code ``check_goals``)."""
        reached = self.goal_space.project(ep.obs)
        status = [bool(self.goal_space.achieved(reached, g, r)) for g, r in zip(ep.goals, self.radii)]
        hits = [j for j, hit in enumerate(status) if hit]
        return status, (hits[-1] if hits else None)

    # ------------------------------------------------------------------ learning and state
    def learn(self) -> dict[str, float]:
        """``updates_per_episode`` updates of every level whose buffer is ready; their mean losses."""
        out: dict[str, float] = {}
        for level in self.levels:
            for name, value in level.learn(self._updates).items():
                if not math.isfinite(value):
                    raise NonFiniteError(f"HAC level {level.index}: {name} is {value}", state_is_good=False)
                out[f"level{level.index}/{name}"] = value
        return out

    def state_dict(self, save_buffers: bool = True) -> dict[str, Any]:
        """Plain tensors and numbers (``torch.load(weights_only=True)`` reads them): every level's networks, targets,
        optimisers and, with ``save_buffers``, replay."""
        return {"levels": [level.state_dict(save_buffers) for level in self.levels]}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if len(state["levels"]) != len(self.levels):
            raise ValueError(f"it has {len(state['levels'])} HAC levels, this agent {len(self.levels)} (hac.levels)")
        for level, s in zip(self.levels, state["levels"]):
            level.load_state_dict(s)
