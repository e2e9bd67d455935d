"""The shared gymnasium base of the five tasks.

Each task is a plain :class:`gymnasium.Env` holding a MuJoCo model built with
:func:`mujoco.MjModel.from_xml_string` (no model files). Besides gymnasium's ``reset`` / ``step`` it exposes
two lean methods that the TorchRL env (:class:`torchrl_dsc.envs.torchrl_env.TaskEnv`) calls directly, skipping
gymnasium's info dicts and wrappers:

- ``_reset_state(start_index, uniform_start) -> obs`` draws a start with ``self.np_random``;
- ``_advance(action) -> (obs, reward, terminated)`` applies one action.

Both return float32 observations. Truncation is not theirs: ``gymnasium.make`` adds a ``TimeLimit`` at
``max_episode_steps`` and the TorchRL env counts steps itself.

Reset options (gymnasium ``reset(options=...)``; the TorchRL env reads the same names from the reset
tensordict):

- ``start_index`` (int): start at ``task_info.start_observations[start_index]`` (plus the usual reset noise).
  Without it, a start is drawn uniformly among the task's starts (only the E-Maze has more than one).
- ``uniform_start`` (bool): start anywhere in the maze, uniformly over free cells (paper A.3, used by Ant-Maze
  for the first 30 episodes). The reacher's joints are always drawn uniformly, so there it changes nothing.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from torchrl_dsc.envs.base import TaskInfo

__all__ = ["RESET_OPTIONS", "TaskCoreEnv"]

#: The reset options every task understands (gymnasium ``options`` keys, TorchRL reset-tensordict keys).
RESET_OPTIONS = ("start_index", "uniform_start")


class TaskCoreEnv(gym.Env):
    """Base class: option parsing, seeding and the gymnasium API on top of ``_reset_state`` / ``_advance``."""

    metadata: dict[str, Any] = {"render_modes": []}
    task_info: TaskInfo
    max_episode_steps: int
    # what _start_xy reads on a maze task
    layout: Any
    goal_radius: float
    reset_noise: float
    _gx: float
    _gy: float

    def _reset_state(self, start_index: int | None, uniform_start: bool) -> np.ndarray:
        raise NotImplementedError

    def _advance(self, action: np.ndarray) -> tuple[np.ndarray, float, bool]:
        raise NotImplementedError

    def _info(self) -> dict[str, Any]:
        return {}

    def check_start_index(self, start_index: Any) -> int | None:
        """Validate a ``start_index`` option: None, or an int in ``[0, n_starts)``."""
        if start_index is None:
            return None
        n = self.task_info.n_starts
        try:
            idx = int(start_index)
        except (TypeError, ValueError):
            raise ValueError(f"start_index must be an int in [0, {n}), got {start_index!r}") from None
        if idx != start_index or not 0 <= idx < n:
            raise ValueError(
                f"start_index must be an int in [0, {n}) for {self.task_info.name}, got {start_index!r}"
            )
        return idx

    def _draw_start_index(self, start_index: int | None) -> int:
        """``start_index``, or one drawn uniformly among the task's starts when it is None."""
        if start_index is not None:
            return start_index
        n = self.task_info.n_starts
        return int(self.np_random.integers(n)) if n > 1 else 0

    def _start_xy(self, start_index: int | None, uniform_start: bool, clearance: float) -> tuple[float, float]:
        """Where a maze task's episode starts: a free cell point at least ``clearance`` from any wall and off the
        goal when ``uniform_start``, else the chosen (or drawn) start cell. Needs ``layout``, ``_gx``, ``_gy``,
        ``goal_radius`` and ``reset_noise`` on the env."""
        if uniform_start:
            return self.layout.uniform_free_point(
                self.np_random,
                clearance,
                avoid=(self._gx, self._gy),
                avoid_radius=self.goal_radius + self.reset_noise,
            )
        return self.layout.starts[self._draw_start_index(start_index)]

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = sorted(set(options) - set(RESET_OPTIONS))
        if unknown:
            raise ValueError(f"unknown reset option(s) {unknown}; known: {list(RESET_OPTIONS)}")
        start_index = self.check_start_index(options.get("start_index"))
        obs = self._reset_state(start_index, bool(options.get("uniform_start", False)))
        return obs, self._info()

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        action = np.asarray(action)
        if action.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got {action.shape}")
        obs, reward, terminated = self._advance(action)
        return obs, reward, terminated, False, self._info()
