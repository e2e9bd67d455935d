"""What every task exposes to the agent's machinery, in one documented way.

Each task's gymnasium env carries a :class:`TaskInfo` as ``env.unwrapped.task_info``; the TorchRL env returned
by :func:`torchrl_dsc.envs.make_env` carries the same object as ``env.task_info``. Nothing in here knows about
options: DSC reads the goal test (the paper's indicator 1_g), the start states, the observation indices its
initiation classifiers use (appendix A.7) and a top-down map that plots draw on.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from torchrl_dsc._utils import feature_columns

__all__ = ["GoalTest", "TaskInfo", "TopDownMap"]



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
    """

    name: str
    obs_dim: int
    action_dim: int
    max_episode_steps: int
    observation_names: tuple[str, ...]
    classifier_indices: tuple[int, ...]
    start_observations: np.ndarray
    goal_test: GoalTest
    map: TopDownMap | None = None
    map_indices: tuple[int, int] = (0, 1)

    @property
    def n_starts(self) -> int:
        return int(self.start_observations.shape[0])
