"""The point agent in a text-layout maze: Point-Maze, Point E-Maze and Four Rooms with Lock and Key.

One class, :class:`PointMazeEnv`, serves all three; they differ only in their layout (see
:mod:`torchrl_dsc.envs.layout`).

Dynamics (the point robot of the HIRO / rllab mazes, as in the original DSC code): an action ``a`` in
``[-1, 1]^2`` turns the heading by ``a[1]`` radians and then steps ``a[0]`` units forward,
``xy += a[0] * (cos theta, sin theta)``. A MuJoCo model (a sphere of radius 0.5 with an arrow showing the
heading, on slide joints ``x``, ``y`` and a hinge ``rot``; timestep 0.02) holds the state and integrates it:
each step sets the joint velocities to the move divided by the timestep and calls ``mj_step`` once (contacts
and gravity off, Euler, no forces, so the integration is exact up to rounding). Walls are in the model for
pictures only; whether a move is allowed is decided geometrically, on the whole path: if the segment from the
old to the new position touches a wall, the position stays put (the heading still turns). That is the
original's rule ("xy stays at the old value") with the path checked instead of the end point, so a full-size
step cannot tunnel through a wall. By default the agent is a point for this test (as in the original);
``agent_radius`` keeps the centre that far from every wall.

Observation (float32): ``[x, y, theta, vx, vy, vtheta]``, or ``[x, y, has_key, theta, vx, vy, vtheta]`` when
the layout has a key. ``theta`` is wrapped to ``[-pi, pi]``. The velocities are real finite differences of the
MuJoCo state over one environment step, in units (radians) per step, so they share the action's scale:
``vx = x_t - x_{t-1}``, and ``vtheta`` is the heading change before wrapping (all 0 after a reset; vx = vy = 0
after a blocked move).

Reset: the chosen start plus uniform noise of +-``reset_noise`` (0.1) on x, y and the heading; velocities 0;
``has_key`` 0.

Reward: -1 per step; 0 and ``terminated`` when the goal event holds at the new state: within ``goal_radius``
(0.6) of the goal or, in Four Rooms, of the lock while holding the key (picked up within ``key_radius``, 0.6,
of the key). With ``dense_reward=True`` the reward is minus the distance to the goal instead; in Four Rooms,
minus the length of the remaining straight legs: ``|s - key| + |key - lock|`` without the key and
``|s - lock|`` with it (so picking up the key never lowers the reward by more than 2 ``key_radius``).
"""

from __future__ import annotations

import math

import gymnasium as gym
import mujoco
import numpy as np

from torchrl_dsc.envs.base import GoalTest, TaskInfo, TopDownMap
from torchrl_dsc.envs.core import TaskCoreEnv
from torchrl_dsc.envs.layout import MazeLayout, resolve_layout

__all__ = ["PointMazeEnv", "point_maze_xml"]

_TIMESTEP = 0.02
_SPHERE_RADIUS = 0.5
_WALL_HEIGHT = 1.0


def point_maze_xml(layout: MazeLayout, goal_radius: float, key_radius: float) -> str:
    """MJCF of the point agent in ``layout`` (walls, goal, key and lock are visual only)."""
    xmin, xmax, ymin, ymax = layout.extent
    walls = "\n".join(
        f'    <geom name="wall{i}" type="box" pos="{(x0 + x1) / 2} {(y0 + y1) / 2} {_WALL_HEIGHT / 2}" '
        f'size="{(x1 - x0) / 2} {(y1 - y0) / 2} {_WALL_HEIGHT / 2}" rgba="0.4 0.4 0.4 1"/>'
        for i, (x0, y0, x1, y1) in enumerate(layout.wall_rects())
    )
    gx, gy = layout.goal
    marks = [
        f'    <site name="{"lock" if layout.needs_key else "goal"}" pos="{gx} {gy} 0.1" size="{goal_radius}" '
        f'rgba="0.9 0.1 0.1 0.5"/>'
    ]
    if layout.key is not None:
        kx, ky = layout.key
        marks.append(f'    <site name="key" pos="{kx} {ky} 0.1" size="{key_radius}" rgba="0.1 0.2 0.9 0.5"/>')
    marks_xml = "\n".join(marks)
    return f"""
<mujoco model="point_maze">
  <compiler angle="radian"/>
  <option timestep="{_TIMESTEP}" integrator="Euler">
    <flag contact="disable" gravity="disable"/>
  </option>
  <worldbody>
    <geom name="floor" type="plane" pos="{(xmin + xmax) / 2} {(ymin + ymax) / 2} 0"
          size="{(xmax - xmin) / 2} {(ymax - ymin) / 2} 0.1" rgba="0.9 0.9 0.9 1"/>
{walls}
{marks_xml}
    <body name="point" pos="0 0 {_SPHERE_RADIUS}">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0"/>
      <joint name="rot" type="hinge" axis="0 0 1"/>
      <geom name="sphere" type="sphere" size="{_SPHERE_RADIUS}" mass="1" rgba="1 0.6 0.1 1"/>
      <geom name="arrow" type="box" pos="{_SPHERE_RADIUS + 0.1} 0 0" size="0.15 0.05 0.05" mass="0"
            rgba="0.1 0.1 0.1 1"/>
    </body>
  </worldbody>
</mujoco>
"""


class PointMazeEnv(TaskCoreEnv):
    """The point agent in a maze given by a text layout.

    Args:
        layout: a layout name (``"u_maze"``, ``"e_maze"``, ``"four_rooms"``), a layout text, or a
            :class:`~torchrl_dsc.envs.layout.MazeLayout`.
        cell_size: overrides the named layout's cell size; required with a layout text.
        max_episode_steps: the episode horizon (``gymnasium.make`` and ``make_env`` truncate there).
        goal_radius: success radius around the goal (or lock).
        key_radius: pick-up radius around the key (layouts with a key).
        dense_reward: minus the distance to the goal instead of the sparse -1 / 0 (see the module docstring).
        reset_noise: half-width of the uniform noise on the start's x, y and heading.
        agent_radius: how far the agent's centre is kept from the walls (0: a point, as in the original).
        name: the task name written into ``task_info``.

    Examples:
        >>> env = PointMazeEnv("u_maze")
        >>> obs, _ = env.reset(seed=0)
        >>> obs.shape, env.task_info.goal_test.center
        ((6,), (0.0, 8.0))
    """

    def __init__(
        self,
        layout: str | MazeLayout = "u_maze",
        cell_size: float | None = None,
        max_episode_steps: int = 1000,
        goal_radius: float = 0.6,
        key_radius: float = 0.6,
        dense_reward: bool = False,
        reset_noise: float = 0.1,
        agent_radius: float = 0.0,
        name: str = "point_maze",
    ) -> None:
        self.layout = resolve_layout(layout, cell_size)
        for arg, val in (("goal_radius", goal_radius), ("key_radius", key_radius)):
            if not val > 0:
                raise ValueError(f"{arg} must be > 0, got {val}")
        if not 0 <= agent_radius < self.layout.cell_size / 2:
            raise ValueError(f"agent_radius must be in [0, cell_size / 2), got {agent_radius}")
        if not 0 <= reset_noise < self.layout.cell_size / 2:
            raise ValueError(f"reset_noise must be in [0, cell_size / 2), got {reset_noise}")
        if int(max_episode_steps) < 1:
            raise ValueError(f"max_episode_steps must be >= 1, got {max_episode_steps}")
        self.max_episode_steps = int(max_episode_steps)
        self.goal_radius, self.key_radius = float(goal_radius), float(key_radius)
        self.dense_reward = bool(dense_reward)
        self.reset_noise, self.agent_radius = float(reset_noise), float(agent_radius)
        self.has_key_slot = self.layout.key is not None

        self.model = mujoco.MjModel.from_xml_string(
            point_maze_xml(self.layout, self.goal_radius, self.key_radius)
        )
        self.data = mujoco.MjData(self.model)
        self._qpos, self._qvel = self.data.qpos, self.data.qvel
        self._dt = float(self.model.opt.timestep)
        self._gx, self._gy = (float(v) for v in self.layout.goal)
        self._key = None if self.layout.key is None else tuple(float(v) for v in self.layout.key)
        self._key_to_lock = 0.0 if self._key is None else math.dist(self._key, (self._gx, self._gy))
        self._has_key = 0.0

        xmin, xmax, ymin, ymax = self.layout.extent
        if self.has_key_slot:
            names: tuple[str, ...] = ("x", "y", "has_key", "theta", "vx", "vy", "vtheta")
            low = [xmin, ymin, 0.0, -np.pi, -1.0, -1.0, -1.0]
            high = [xmax, ymax, 1.0, np.pi, 1.0, 1.0, 1.0]
            classifier_indices: tuple[int, ...] = (0, 1, 2)
        else:
            names = ("x", "y", "theta", "vx", "vy", "vtheta")
            low = [xmin, ymin, -np.pi, -1.0, -1.0, -1.0]
            high = [xmax, ymax, np.pi, 1.0, 1.0, 1.0]
            classifier_indices = (0, 1)
        self.observation_space = gym.spaces.Box(
            np.array(low, np.float32), np.array(high, np.float32), dtype=np.float32
        )
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)

        starts = [self._observation(x, y, 0.0, 0.0, 0.0, 0.0, 0.0) for x, y in self.layout.starts]
        self.task_info = TaskInfo(
            name=name,
            obs_dim=len(names),
            action_dim=2,
            max_episode_steps=self.max_episode_steps,
            observation_names=names,
            classifier_indices=classifier_indices,
            start_observations=np.stack(starts).astype(np.float32),
            goal_test=GoalTest(
                indices=(0, 1),
                center=(self._gx, self._gy),
                radius=self.goal_radius,
                require_index=2 if self.has_key_slot else None,
            ),
            map=TopDownMap(
                extent=self.layout.extent,
                walls=self.layout.wall_rects(),
                starts=self.layout.starts.copy(),
                goal=self.layout.goal.copy(),
                goal_radius=self.goal_radius,
                key=None if self.layout.key is None else self.layout.key.copy(),
                lock=self.layout.goal.copy() if self.layout.needs_key else None,
            ),
        )

    # -- state -----------------------------------------------------------------------------------------------
    def _observation(self, x: float, y: float, theta: float, vx: float, vy: float, vth: float, key: float):
        if self.has_key_slot:
            return np.array((x, y, key, theta, vx, vy, vth), dtype=np.float32)
        return np.array((x, y, theta, vx, vy, vth), dtype=np.float32)

    def _set_state(self, x: float, y: float, theta: float) -> None:
        self.data.qpos[:] = (x, y, theta)
        self.data.qvel[:] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def _reset_state(self, start_index: int | None, uniform_start: bool) -> np.ndarray:
        rng = self.np_random
        x, y = self._start_xy(start_index, uniform_start, self.reset_noise + self.agent_radius)
        n = self.reset_noise
        dx, dy, dth = rng.uniform(-n, n, size=3) if n > 0 else (0.0, 0.0, 0.0)
        self._has_key = 0.0
        self._set_state(float(x + dx), float(y + dy), float(dth))
        return self._observation(float(x + dx), float(y + dy), float(dth), 0.0, 0.0, 0.0, 0.0)

    # -- dynamics --------------------------------------------------------------------------------------------
    def _advance(self, action) -> tuple[np.ndarray, float, bool]:
        # action: a length-2 sequence of floats (numpy array or list); the hot path of every point task.
        try:
            a0, a1 = action
            a0, a1 = float(a0), float(a1)
        except (TypeError, ValueError):
            raise ValueError(
                f"action must be 2 numbers (forward step, heading change), got {action!r}"
            ) from None
        if not (math.isfinite(a0) and math.isfinite(a1)):
            raise ValueError(f"action must be finite, got {[a0, a1]}")
        a0 = -1.0 if a0 < -1.0 else (1.0 if a0 > 1.0 else a0)
        a1 = -1.0 if a1 < -1.0 else (1.0 if a1 > 1.0 else a1)
        qpos, qvel, dt = self._qpos, self._qvel, self._dt
        x, y, th = qpos.tolist()
        th_new = th + a1
        nx, ny = x + a0 * math.cos(th_new), y + a0 * math.sin(th_new)
        if self.layout.segment_blocked(x, y, nx, ny, self.agent_radius):
            nx, ny = x, y
        qvel[:] = ((nx - x) / dt, (ny - y) / dt, a1 / dt)
        mujoco.mj_step(self.model, self.data)
        x1, y1, th1 = qpos.tolist()
        if th1 > math.pi or th1 < -math.pi:
            th1 = math.remainder(th1, 2.0 * math.pi)
            qpos[2] = th1
        dist = math.hypot(x1 - self._gx, y1 - self._gy)
        key = self._key
        if key is None:
            done = dist <= self.goal_radius
            obs = np.array((x1, y1, th1, x1 - x, y1 - y, a1), dtype=np.float32)
            if self.dense_reward:
                return obs, -dist, done
            return obs, (0.0 if done else -1.0), done
        if self._has_key == 0.0:
            to_key = math.hypot(x1 - key[0], y1 - key[1])
            if to_key <= self.key_radius:
                self._has_key = 1.0
        has_key = self._has_key
        done = has_key == 1.0 and dist <= self.goal_radius
        obs = np.array((x1, y1, has_key, th1, x1 - x, y1 - y, a1), dtype=np.float32)
        if self.dense_reward:
            return obs, (-dist if has_key == 1.0 else -(to_key + self._key_to_lock)), done
        return obs, (0.0 if done else -1.0), done
