"""Ant-Maze: the MuJoCo quadruped ant in the U-maze (paper A.3).

The ant is the standard rllab / gym quadruped (torso sphere 0.25, four two-joint legs, gear 150, timestep 0.01
with RK4, five physics steps per action), written here as MJCF, with the maze's walls added as colliding boxes
(height 4, above any jump of the ant) from the same text layout as the point mazes; the author's ant maze is the U
at cell size 2, start ``(0, 0)`` and goal ``(0, 4)``. The legs start bent (the ``init_qpos`` of rllab's ant: hips
0, ankles +-1 rad, torso at height 0.55), so the resting ant spans about 1.5 units and fits the 2-unit corridors.

Actions in ``[-1, 1]^8`` are mapped linearly onto the motors' control ranges. Observation (float32, 29-D):
``qpos`` (x, y, z, the torso quaternion w, x, y, z, eight joint angles) then ``qvel`` (torso linear and
angular velocity, eight joint velocities). Initiation classifiers use ``(x, y)``. No "unhealthy" termination:
an ant that flips over stays flipped until the episode times out.

Reset: the start plus uniform noise of +-0.1 on every ``qpos`` entry and Gaussian noise of 0.1 on ``qvel``
(gym's ant). ``uniform_start=True`` instead puts the torso at a point drawn uniformly over the free cells,
more than ``wall_clearance + reset_noise`` (0.9) from every wall and outside the goal region (paper A.3: for
the first 30 episodes).

Reward: sparse -1 per step, 0 and terminated when the torso's ``(x, y)`` is within ``goal_radius`` (0.6) of
the goal; ``dense_reward=True``: minus that distance.
"""

from __future__ import annotations

import math

import gymnasium as gym
import mujoco
import numpy as np

from torchrl_dsc.envs.base import GoalTest, TaskInfo, TopDownMap
from torchrl_dsc.envs.core import TaskCoreEnv
from torchrl_dsc.envs.layout import MazeLayout, resolve_layout

__all__ = ["AntMazeEnv", "ant_maze_xml"]

_WALL_HEIGHT = 4.0  # the ant jumps: its torso reached z 2.7 in training, and 1-high walls let it hop over
_INIT_QPOS = (0.0, 0.0, 0.55, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, -1.0, 0.0, -1.0, 0.0, 1.0)

_LEG = """
      <body name="{name}_leg" pos="0 0 0">
        <geom name="{name}_aux_geom" fromto="0 0 0 {x1} {y1} 0" size="0.08" type="capsule"/>
        <body name="{name}_aux" pos="{x1} {y1} 0">
          <joint name="hip_{i}" type="hinge" axis="0 0 1" range="-30 30"/>
          <geom name="{name}_leg_geom" fromto="0 0 0 {x1} {y1} 0" size="0.08" type="capsule"/>
          <body name="{name}_foot" pos="{x1} {y1} 0">
            <joint name="ankle_{i}" type="hinge" axis="{ax} {ay} 0" range="{lo} {hi}"/>
            <geom name="{name}_ankle_geom" fromto="0 0 0 {x2} {y2} 0" size="0.08" type="capsule"/>
          </body>
        </body>
      </body>"""
# (name, leg direction, ankle axis, ankle range in degrees), in the order of gym's ant.xml
_LEGS = (
    ("front_left", (1, 1), (-1, 1), (30, 70)),
    ("front_right", (-1, 1), (1, 1), (-70, -30)),
    ("back_left", (-1, -1), (-1, 1), (-70, -30)),
    ("back_right", (1, -1), (1, 1), (30, 70)),
)
_MOTOR_ORDER = (
    "hip_4",
    "ankle_4",
    "hip_1",
    "ankle_1",
    "hip_2",
    "ankle_2",
    "hip_3",
    "ankle_3",
)  # gym's ant.xml


def ant_maze_xml(layout: MazeLayout) -> str:
    """MJCF of the ant in ``layout`` with colliding wall boxes."""
    xmin, xmax, ymin, ymax = layout.extent
    legs = "".join(
        _LEG.format(
            name=name, i=i + 1, x1=0.2 * dx, y1=0.2 * dy, x2=0.4 * dx, y2=0.4 * dy, ax=ax, ay=ay, lo=lo, hi=hi
        )
        for i, (name, (dx, dy), (ax, ay), (lo, hi)) in enumerate(_LEGS)
    )
    walls = "\n".join(
        f'    <geom name="wall{i}" type="box" pos="{(x0 + x1) / 2} {(y0 + y1) / 2} {_WALL_HEIGHT / 2}" '
        f'size="{(x1 - x0) / 2} {(y1 - y0) / 2} {_WALL_HEIGHT / 2}" conaffinity="1" rgba="0.4 0.4 0.4 1"/>'
        for i, (x0, y0, x1, y1) in enumerate(layout.wall_rects())
    )
    motors = "\n".join(
        f'    <motor joint="{j}" ctrlrange="-1 1" ctrllimited="true" gear="150"/>' for j in _MOTOR_ORDER
    )
    gx, gy = layout.goal
    return f"""
<mujoco model="ant_maze">
  <compiler angle="degree" inertiafromgeom="true"/>
  <option integrator="RK4" timestep="0.01"/>
  <default>
    <joint armature="1" damping="1" limited="true"/>
    <geom conaffinity="0" condim="3" density="5.0" friction="1 0.5 0.5" margin="0.01" rgba="0.8 0.6 0.4 1"/>
  </default>
  <worldbody>
    <light directional="true" pos="0 0 10" dir="0 0 -1"/>
    <geom name="floor" type="plane" conaffinity="1" pos="{(xmin + xmax) / 2} {(ymin + ymax) / 2} 0"
          size="{(xmax - xmin) / 2} {(ymax - ymin) / 2} 0.1" rgba="0.8 0.9 0.8 1"/>
{walls}
    <site name="goal" pos="{gx} {gy} 0.05" size="0.6" rgba="0.9 0.1 0.1 0.4"/>
    <body name="torso" pos="0 0 0.75">
      <geom name="torso_geom" pos="0 0 0" size="0.25" type="sphere"/>
      <joint name="root" type="free" armature="0" damping="0" limited="false" margin="0.01"/>{legs}
    </body>
  </worldbody>
  <actuator>
{motors}
  </actuator>
</mujoco>
"""


class AntMazeEnv(TaskCoreEnv):
    """The ant in a maze given by a text layout (default: the U-maze at cell size 2).

    Args:
        layout: a layout name, a layout text or a :class:`~torchrl_dsc.envs.layout.MazeLayout`.
        cell_size: overrides the named layout's cell size; required with a layout text.
        max_episode_steps: the episode horizon (2000 in the paper).
        goal_radius: success radius around the goal, in the plane.
        dense_reward: minus the planar distance to the goal instead of -1 / 0.
        frame_skip: physics steps per action.
        reset_noise: half-width of the uniform noise on ``qpos`` (and std of the noise on ``qvel``).
        wall_clearance: how far from the walls a uniform start keeps the torso.
        name: the task name written into ``task_info``.
    """

    def __init__(
        self,
        layout: str | MazeLayout = "ant_u_maze",
        cell_size: float | None = None,
        max_episode_steps: int = 2000,
        goal_radius: float = 0.6,
        dense_reward: bool = False,
        frame_skip: int = 5,
        reset_noise: float = 0.1,
        wall_clearance: float = 0.8,
        name: str = "ant_maze",
    ) -> None:
        self.layout = resolve_layout(layout, cell_size)
        if not goal_radius > 0:
            raise ValueError(f"goal_radius must be > 0, got {goal_radius}")
        if int(max_episode_steps) < 1 or int(frame_skip) < 1:
            raise ValueError(
                f"max_episode_steps and frame_skip must be >= 1, got {max_episode_steps}, {frame_skip}"
            )
        if not 0 <= wall_clearance < self.layout.cell_size / 2:
            raise ValueError(f"wall_clearance must be in [0, cell_size / 2), got {wall_clearance}")
        self.max_episode_steps, self.frame_skip = int(max_episode_steps), int(frame_skip)
        self.goal_radius, self.dense_reward = float(goal_radius), bool(dense_reward)
        self.reset_noise, self.wall_clearance = float(reset_noise), float(wall_clearance)
        self.model = mujoco.MjModel.from_xml_string(ant_maze_xml(self.layout))
        self.data = mujoco.MjData(self.model)
        self._gx, self._gy = (float(v) for v in self.layout.goal)
        self._ctrl_mid = self.model.actuator_ctrlrange.mean(axis=1)
        self._ctrl_half = 0.5 * (self.model.actuator_ctrlrange[:, 1] - self.model.actuator_ctrlrange[:, 0])
        self._init_qpos = np.array(_INIT_QPOS)
        nq, nv, nu = self.model.nq, self.model.nv, self.model.nu
        joints = [
            mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(1, self.model.njnt)
        ]
        names = (
            ("x", "y", "z", "qw", "qx", "qy", "qz")
            + tuple(joints)
            + ("vx", "vy", "vz", "wx", "wy", "wz")
            + tuple(f"{j}_vel" for j in joints)
        )
        assert len(names) == nq + nv
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(nq + nv,), dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(nu,), dtype=np.float32)
        starts = []
        for sx, sy in self.layout.starts:
            qpos = self._init_qpos.copy()
            qpos[:2] = (sx, sy)
            starts.append(np.concatenate([qpos, np.zeros(nv)]))
        self.task_info = TaskInfo(
            name=name,
            obs_dim=nq + nv,
            action_dim=nu,
            max_episode_steps=self.max_episode_steps,
            observation_names=names,
            classifier_indices=(0, 1),
            start_observations=np.stack(starts).astype(np.float32),
            goal_test=GoalTest(indices=(0, 1), center=(self._gx, self._gy), radius=self.goal_radius),
            map=TopDownMap(
                extent=self.layout.extent,
                walls=self.layout.wall_rects(),
                starts=self.layout.starts.copy(),
                goal=self.layout.goal.copy(),
                goal_radius=self.goal_radius,
            ),
        )

    def _observation(self) -> np.ndarray:
        return np.concatenate((self.data.qpos, self.data.qvel)).astype(np.float32)

    def _reset_state(self, start_index: int | None, uniform_start: bool) -> np.ndarray:
        rng, data, noise = self.np_random, self.data, self.reset_noise
        x, y = self._start_xy(start_index, uniform_start, self.wall_clearance + self.reset_noise)
        mujoco.mj_resetData(self.model, data)
        qpos = self._init_qpos + rng.uniform(-noise, noise, size=self.model.nq)
        qpos[:2] = (x + qpos[0], y + qpos[1])
        data.qpos[:] = qpos
        data.qvel[:] = noise * rng.standard_normal(self.model.nv)
        mujoco.mj_forward(
            self.model, data
        )  # normalises the quaternion's use; derived quantities for the state
        return self._observation()

    def _advance(self, action) -> tuple[np.ndarray, float, bool]:
        a = np.asarray(action, dtype=np.float64)
        if a.shape != self._ctrl_mid.shape:
            raise ValueError(f"action must have shape {self._ctrl_mid.shape}, got {a.shape}")
        if not math.isfinite(float(a.sum())):
            raise ValueError(f"action must be finite, got {a.tolist()}")
        np.clip(a, -1.0, 1.0, out=a)
        self.data.ctrl[:] = self._ctrl_mid + self._ctrl_half * a
        mujoco.mj_step(self.model, self.data, nstep=self.frame_skip)
        obs = self._observation()
        dist = math.hypot(float(self.data.qpos[0]) - self._gx, float(self.data.qpos[1]) - self._gy)
        done = dist <= self.goal_radius
        if self.dense_reward:
            return obs, -dist, done
        return obs, (0.0 if done else -1.0), done
