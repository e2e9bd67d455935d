"""Fixed Reacher: dm_control's two-link planar reacher with one target kept for every episode (paper A.3).

The model is dm_control.suite's ``reacher.xml`` (read through
``dm_control.suite.reacher.get_model_and_assets``), compiled with :func:`mujoco.MjModel.from_xml_string` and
stepped with ``mujoco.mj_step`` directly (timestep 0.02, one physics step per action, as dm_control). Actions
in ``[-1, 1]^2`` are the two motor controls.

The target is drawn once, when the env is built, the way dm_control draws it (angle uniform in ``[0, 2 pi)``,
radius uniform in ``[0.05, 0.20]``), from ``target_seed`` (``make_env`` passes its ``seed``); or it is given
as ``target``. Every reset then draws only the joints: the shoulder uniform in ``[-pi, pi]``, the wrist
uniform in its range (+-160 degrees), velocities 0, redrawn while the fingertip would start inside the target.

Observation (float32, 8-D):
``[finger_x, finger_y, shoulder, wrist, shoulder_vel, wrist_vel, to_target_x, to_target_y]``, where
``to_target = target - finger`` (dm_control's ``to_target``) and the shoulder angle is wrapped to
``[-pi, pi]``. Initiation classifiers use the fingertip position, indices ``(0, 1)``: the goal is a disk in
the fingertip's plane, the target never moves, and the fingertip is what the top-down map draws. (The joint
angles would split each fingertip position into two arm poses; the to-target vector is the same information
shifted.)

Goal and reward: success when the fingertip is within ``target_size + finger radius`` of the target
(dm_control's ``radii``; 0.05 + 0.01 for the "easy" size, ``target_size=0.015`` for "hard"). Sparse: -1 per
step, 0 and terminated on success. ``dense_reward=True``: minus the fingertip-to-target distance.
"""

from __future__ import annotations

import math
import os

import gymnasium as gym
import mujoco
import numpy as np

from torchrl_dsc.envs.base import GoalTest, TaskInfo, TopDownMap
from torchrl_dsc.envs.core import TaskCoreEnv

__all__ = ["FixedReacherEnv", "reacher_model"]


def reacher_model() -> mujoco.MjModel:
    """dm_control.suite's reacher model, compiled from its XML string and assets (no files written)."""
    # dm_control prints a GLFW warning on import when no display is there. Choose no rendering backend unless
    # the user picked one; we never render through dm_control.
    os.environ.setdefault("MUJOCO_GL", "disable")
    from dm_control.suite import reacher

    xml, assets = reacher.get_model_and_assets()
    return mujoco.MjModel.from_xml_string(xml, assets)


class FixedReacherEnv(TaskCoreEnv):
    """Two-link reacher with a fixed target and a sparse reward.

    Args:
        target_seed: seed of the one target draw (ignored when ``target`` is given).
        target: an explicit ``(x, y)`` target instead of a drawn one.
        target_size: target radius; 0.05 is dm_control's "easy", 0.015 its "hard".
        max_episode_steps: the episode horizon (500 in the paper).
        dense_reward: minus the fingertip-to-target distance instead of -1 / 0.
        name: the task name written into ``task_info``.

    Examples:
        >>> env = FixedReacherEnv(target_seed=0)
        >>> obs, _ = env.reset(seed=0)
        >>> obs.shape, env.task_info.classifier_indices
        ((8,), (0, 1))
    """

    def __init__(
        self,
        target_seed: int = 0,
        target: tuple[float, float] | None = None,
        target_size: float = 0.05,
        max_episode_steps: int = 500,
        dense_reward: bool = False,
        name: str = "reacher",
    ) -> None:
        if not target_size > 0:
            raise ValueError(f"target_size must be > 0, got {target_size}")
        if int(max_episode_steps) < 1:
            raise ValueError(f"max_episode_steps must be >= 1, got {max_episode_steps}")
        self.max_episode_steps = int(max_episode_steps)
        self.dense_reward = bool(dense_reward)
        self.model = model = reacher_model()
        self.data = mujoco.MjData(model)
        geom = {n: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, n) for n in ("target", "finger")}
        self._finger_geom = geom["finger"]
        model.geom_size[geom["target"], 0] = target_size
        if target is None:
            rng = np.random.default_rng(target_seed)
            angle, radius = rng.uniform(0, 2 * np.pi), rng.uniform(0.05, 0.20)
            target = (radius * np.sin(angle), radius * np.cos(angle))  # dm_control's convention
        tx, ty = (float(v) for v in target)
        if not (math.isfinite(tx) and math.isfinite(ty)):
            raise ValueError(f"target must be finite, got {target}")
        model.geom_pos[geom["target"], :2] = (tx, ty)
        self.target = (tx, ty)
        self.goal_radius = float(target_size + model.geom_size[geom["finger"], 0])
        wrist = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "wrist")
        self._wrist_range = tuple(float(v) for v in model.jnt_range[wrist])
        self._ctrl_low = model.actuator_ctrlrange[:, 0].copy()
        self._ctrl_high = model.actuator_ctrlrange[:, 1].copy()
        self._finger_xpos = self.data.geom_xpos[self._finger_geom]

        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(8,), dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self._set_joints(0.0, 0.0)
        nominal = self._observation()
        reach = float(np.hypot(*nominal[:2]))  # shoulder to fingertip, arm straight
        self.task_info = TaskInfo(
            name=name,
            obs_dim=8,
            action_dim=2,
            max_episode_steps=self.max_episode_steps,
            observation_names=(
                "finger_x",
                "finger_y",
                "shoulder",
                "wrist",
                "shoulder_vel",
                "wrist_vel",
                "to_target_x",
                "to_target_y",
            ),
            classifier_indices=(0, 1),
            start_observations=nominal[None],
            goal_test=GoalTest(indices=(0, 1), center=(tx, ty), radius=self.goal_radius),
            map=TopDownMap(
                extent=(-0.3, 0.3, -0.3, 0.3),  # the arena
                walls=np.zeros((0, 4)),
                starts=nominal[None, :2].astype(np.float64),
                goal=np.array([tx, ty]),
                goal_radius=self.goal_radius,
                circles=[(0.0, 0.0, reach)],  # the fingertip's reach
            ),
        )

    def _set_joints(self, shoulder: float, wrist: float) -> None:
        self.data.qpos[:] = (shoulder, wrist)
        self.data.qvel[:] = 0.0
        self.data.ctrl[:] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def _observation(self) -> np.ndarray:
        fx, fy = self._finger_xpos[:2].tolist()
        shoulder, wrist = self.data.qpos.tolist()
        vs, vw = self.data.qvel.tolist()
        if shoulder > math.pi or shoulder < -math.pi:
            shoulder = math.remainder(shoulder, 2.0 * math.pi)
        tx, ty = self.target
        return np.array((fx, fy, shoulder, wrist, vs, vw, tx - fx, ty - fy), dtype=np.float32)

    def _reset_state(self, start_index: int | None, uniform_start: bool) -> np.ndarray:
        # One nominal start; the joints are drawn uniformly anyway, so uniform_start changes nothing here.
        rng, (lo, hi) = self.np_random, self._wrist_range
        tx, ty = self.target
        for _ in range(10_000):
            self._set_joints(rng.uniform(-np.pi, np.pi), rng.uniform(lo, hi))
            fx, fy = self._finger_xpos[:2].tolist()
            if math.hypot(fx - tx, fy - ty) > self.goal_radius:
                return self._observation()
        raise ValueError(f"the target (radius {self.goal_radius}) covers the whole reach of the arm")

    def _advance(self, action) -> tuple[np.ndarray, float, bool]:
        try:
            a0, a1 = action
            a0, a1 = float(a0), float(a1)
        except (TypeError, ValueError):
            raise ValueError(f"action must be 2 numbers (shoulder, wrist), got {action!r}") from None
        if not (math.isfinite(a0) and math.isfinite(a1)):
            raise ValueError(f"action must be finite, got {[a0, a1]}")
        self.data.ctrl[:] = (a0, a1)  # ctrlrange is [-1, 1]; MuJoCo clamps
        mujoco.mj_step(self.model, self.data)
        mujoco.mj_kinematics(
            self.model, self.data
        )  # mj_step leaves positions of the state before integrating
        obs = self._observation()
        dist = math.hypot(float(obs[6]), float(obs[7]))
        done = dist <= self.goal_radius
        if self.dense_reward:
            return obs, -dist, done
        return obs, (0.0 if done else -1.0), done
