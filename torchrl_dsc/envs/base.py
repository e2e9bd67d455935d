"""What every task exposes to the agent's machinery, in one documented way.

Each task's gymnasium env carries a :class:`TaskInfo` as ``env.unwrapped.task_info``; the TorchRL env returned
by :func:`torchrl_dsc.envs.make_env` carries the same object as ``env.task_info``; a user's own env gets one from
:func:`torchrl_dsc.envs.task_info_for_env`. Nothing in here knows about options: DSC reads the goal test (the
paper's indicator 1_g), the start states, the observation indices its initiation classifiers use (appendix A.7)
and a top-down map that plots draw on.

Goal tests are batched functions ``obs [..., obs_dim] -> bool [...]`` with a ``distance(obs)`` method (which the
dense option reward, appendix A.6, reads): :class:`GoalTest`, a ball around a fixed centre (the five tasks);
:class:`GoalBox`, a box whose sides may be open (``position >= 0.45``); :class:`ObservedGoalTest`, a ball around
a goal the observation itself carries (goal-conditioned envs). Any callable with that contract works as a goal
test; without ``distance`` only the sparse option reward is available.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from torchrl_dsc._utils import feature_columns

__all__ = ["GoalBox", "GoalTest", "ObservedGoalTest", "TaskEnvs", "TaskInfo", "TopDownMap"]



class GoalTest:
    """The task's goal indicator 1_g as a batched, picklable function of observations.

    ``goal_test(obs)`` takes a tensor ``[..., obs_dim]`` on any device and returns a bool tensor ``[...]``:
    True where the distance from ``obs[..., indices]`` to ``center`` is at most ``radius`` and, when
    ``require_index`` is set, ``obs[..., require_index] > 0.5`` (the key in Four Rooms).

    Examples:
        >>> import torch
        >>> g = GoalTest(indices=(0, 1), center=(0.0, 8.0), radius=0.6)
        >>> g(torch.tensor([[0.0, 8.5, 0, 0, 0, 0], [0.0, 0.0, 0, 0, 0, 0]])).tolist()
        [True, False]
    """

    def __init__(
        self,
        indices: tuple[int, ...],
        center: tuple[float, ...],
        radius: float,
        require_index: int | None = None,
    ) -> None:
        if len(indices) != len(center):
            raise ValueError(f"GoalTest: {len(indices)} indices but a {len(center)}-d center")
        if not radius > 0:
            raise ValueError(f"GoalTest: radius must be > 0, got {radius}")
        self.indices = tuple(int(i) for i in indices)
        self.center = tuple(float(c) for c in center)
        self.radius = float(radius)
        self.require_index = require_index
        self._init_caches()

    def _init_caches(self) -> None:
        # ``indices`` as a slice when consecutive (a view instead of a gather), and the centre per dtype / device:
        # the collector calls this at every step.
        self._columns = feature_columns(self.indices)
        self._centers: dict = {}

    def distance(self, obs: torch.Tensor) -> torch.Tensor:
        """Euclidean distance from ``obs[..., indices]`` to the goal centre, ``[...]``."""
        if not isinstance(obs, torch.Tensor):
            obs = torch.as_tensor(obs)
        key = (obs.dtype, obs.device)
        center = self._centers.get(key)
        if center is None:
            center = self._centers[key] = torch.tensor(self.center, dtype=obs.dtype, device=obs.device)
        # linalg.vector_norm: what Tensor.norm(dim=-1) calls, without torch.norm's Python dispatch
        return torch.linalg.vector_norm(obs[..., self._columns] - center, dim=-1)

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        for name in ("_centers", "_columns"):
            state.pop(name, None)
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._init_caches()

    def __call__(self, obs: torch.Tensor) -> torch.Tensor:
        if not isinstance(obs, torch.Tensor):
            obs = torch.as_tensor(obs)
        hit = self.distance(obs) <= self.radius
        if self.require_index is not None:
            hit = hit & (obs[..., self.require_index] > 0.5)
        return hit

    def __repr__(self) -> str:
        return (
            f"GoalTest(indices={self.indices}, center={self.center}, radius={self.radius}, "
            f"require_index={self.require_index})"
        )


def _as_tensor(obs) -> torch.Tensor:
    return obs if isinstance(obs, torch.Tensor) else torch.as_tensor(obs)


class GoalBox:
    """A goal region that is a box over some observation entries, each side open or closed: ``low[i] <=
    obs[..., indices[i]] <= high[i]``, a bound of None (or infinite) leaving that side open, so a threshold such
    as MountainCar's ``position >= 0.45`` is ``GoalBox(indices=[0], low=[0.45])``.

    ``distance(obs)`` is the Euclidean distance from ``obs[..., indices]`` to the box (0 inside), the dense
    option reward's measure.

    Examples:
        >>> import torch
        >>> g = GoalBox(indices=[0, 1], low=[0.45, 0.0])  # MountainCarContinuous-v0's own termination
        >>> obs = torch.tensor([[0.5, 0.01], [0.5, -0.01], [0.3, 0.0]])
        >>> g(obs).tolist(), [round(d, 3) for d in g.distance(obs).tolist()]
        ([True, False, False], [0.0, 0.01, 0.15])
    """

    def __init__(self, indices: Sequence[int], low: Sequence[float | None] | None = None,
                 high: Sequence[float | None] | None = None) -> None:
        self.indices = tuple(int(i) for i in indices)
        if not self.indices:
            raise ValueError("GoalBox: indices must name at least one observation entry")
        n = len(self.indices)

        def bounds(values, name: str, fill: float) -> tuple[float, ...]:
            if values is None:
                return (fill,) * n
            if len(values) != n:
                raise ValueError(f"GoalBox: {n} indices but {len(values)} {name} bounds")
            return tuple(fill if v is None else float(v) for v in values)

        self.low, self.high = bounds(low, "low", -math.inf), bounds(high, "high", math.inf)
        if all(math.isinf(v) for v in self.low + self.high):
            raise ValueError("GoalBox: every side is open, so every state would be the goal; give low or high")
        bad = [i for i, lo, hi in zip(self.indices, self.low, self.high) if not lo <= hi]
        if bad:
            raise ValueError(f"GoalBox: low > high for observation entries {bad}")
        self._columns = feature_columns(self.indices)

    def _bounds(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return (torch.tensor(self.low, dtype=obs.dtype, device=obs.device),
                torch.tensor(self.high, dtype=obs.dtype, device=obs.device))

    def distance(self, obs: torch.Tensor) -> torch.Tensor:
        """Euclidean distance from ``obs[..., indices]`` to the box, ``[...]`` (0 inside)."""
        obs = _as_tensor(obs)
        x = obs[..., self._columns]
        low, high = self._bounds(obs)
        gap = (low - x).clamp(min=0) + (x - high).clamp(min=0)  # (at most one of the two is non-zero)
        return torch.linalg.vector_norm(gap, dim=-1)

    def __call__(self, obs: torch.Tensor) -> torch.Tensor:
        obs = _as_tensor(obs)
        x = obs[..., self._columns]
        low, high = self._bounds(obs)
        return ((x >= low) & (x <= high)).all(-1)

    def __repr__(self) -> str:
        return f"GoalBox(indices={self.indices}, low={self.low}, high={self.high})"


class ObservedGoalTest:
    """A goal the observation carries: True where ``||obs[..., indices] - obs[..., goal_indices]|| <= radius``,
    as in goal-conditioned envs whose observation holds both where the agent is and where its goal is (e.g. a
    gymnasium-robotics maze's ``achieved_goal`` and ``desired_goal`` concatenated into one vector).

    Examples:
        >>> import torch
        >>> g = ObservedGoalTest(indices=[0, 1], goal_indices=[2, 3], radius=0.5)
        >>> obs = torch.tensor([[1.0, 1.0, 1.0, 1.3], [0.0, 0.0, 3.0, 4.0]])
        >>> g(obs).tolist(), [round(d, 3) for d in g.distance(obs).tolist()]
        ([True, False], [0.3, 5.0])
    """

    def __init__(self, indices: Sequence[int], goal_indices: Sequence[int], radius: float) -> None:
        self.indices = tuple(int(i) for i in indices)
        self.goal_indices = tuple(int(i) for i in goal_indices)
        if not self.indices or len(self.indices) != len(self.goal_indices):
            raise ValueError(f"ObservedGoalTest: indices {self.indices} and goal_indices {self.goal_indices} must "
                             "be non-empty and of the same length")
        if not radius > 0:
            raise ValueError(f"ObservedGoalTest: radius must be > 0, got {radius}")
        self.radius = float(radius)
        self._columns, self._goal_columns = feature_columns(self.indices), feature_columns(self.goal_indices)

    def distance(self, obs: torch.Tensor) -> torch.Tensor:
        """Euclidean distance from ``obs[..., indices]`` to ``obs[..., goal_indices]``, ``[...]``."""
        obs = _as_tensor(obs)
        return torch.linalg.vector_norm(obs[..., self._columns] - obs[..., self._goal_columns], dim=-1)

    def __call__(self, obs: torch.Tensor) -> torch.Tensor:
        return self.distance(obs) <= self.radius

    def __repr__(self) -> str:
        return f"ObservedGoalTest(indices={self.indices}, goal_indices={self.goal_indices}, radius={self.radius})"


@dataclass
class TopDownMap:
    """A top-down picture of a task in the plane of the classifier's first two features.

    Attributes:
        extent: ``(xmin, xmax, ymin, ymax)`` of the drawable area.
        walls: ``[n, 4]`` axis-aligned wall rectangles ``(x0, y0, x1, y1)``.
        starts: ``[n_starts, 2]`` start positions.
        goal: ``[2]`` goal position; ``goal_radius`` its success radius.
        key, lock: ``[2]`` positions where the task has them (Four Rooms), else None.
        circles: extra ``(x, y, radius)`` outlines (e.g. the reacher's arena), drawn as rings.
    """

    extent: tuple[float, float, float, float]
    walls: np.ndarray
    starts: np.ndarray
    goal: np.ndarray
    goal_radius: float
    key: np.ndarray | None = None
    lock: np.ndarray | None = None
    circles: list[tuple[float, float, float]] = field(default_factory=list)


@dataclass
class TaskInfo:
    """Everything DSC needs to know about a task.

    Attributes:
        name: the config name (``point_maze``, ...).
        obs_dim, action_dim: sizes of the observation and action vectors (actions lie in [-1, 1]).
        max_episode_steps: the paper's Table 1 horizon.
        observation_names: one name per observation entry, in order.
        classifier_indices: the observation entries initiation classifiers are fitted on (appendix A.7).
        start_observations: ``[n_starts, obs_dim]`` float32 nominal (noise-free) start observations.
        goal_test: the batched indicator 1_g.
        map: a :class:`TopDownMap`, or None where no picture makes sense.
        map_indices: the observation entries that are the map's x and y.
        selectable_starts: whether the env starts an episode at ``start_observations[i]`` when asked (the
            ``start_index`` reset option of the five tasks). False for a user's own env: its starts are what its
            own reset gives, ``start_observations`` are only the states chaining must cover, and test rollouts
            start from the env's reset.
    """

    name: str
    obs_dim: int
    action_dim: int
    max_episode_steps: int
    observation_names: tuple[str, ...]
    classifier_indices: tuple[int, ...]
    start_observations: np.ndarray
    goal_test: GoalTest | Callable[[torch.Tensor], torch.Tensor]
    map: TopDownMap | None = None
    map_indices: tuple[int, int] = (0, 1)
    selectable_starts: bool = True

    @property
    def n_starts(self) -> int:
        return int(self.start_observations.shape[0])


@dataclass
class TaskEnvs:
    """What a trainer runs on: the training env, its test-rollout twin (the same task, another stream of
    starts) and the task's :class:`TaskInfo` (:func:`torchrl_dsc.envs.make_task_envs` for the five tasks,
    :func:`torchrl_dsc.envs.make_custom_envs` for a user's own env)."""

    env: Any
    eval_env: Any
    info: TaskInfo
