"""The five tasks by name: TorchRL envs (:func:`make_env`), their :class:`TaskInfo` and the gymnasium ids."""

from __future__ import annotations

import inspect
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import torch

from torchrl_dsc.envs.ant import AntMazeEnv
from torchrl_dsc.envs.base import TaskEnvs, TaskInfo
from torchrl_dsc.envs.core import TaskCoreEnv
from torchrl_dsc.envs.point import PointMazeEnv
from torchrl_dsc.envs.reacher import FixedReacherEnv

__all__ = ["EVAL_SEED_OFFSET", "GYM_IDS", "TASKS", "make_core", "make_env", "make_eval_env", "make_task_envs",
           "register_gym_envs", "selects_starts", "task_info"]


@dataclass(frozen=True)
class _Task:
    gym_id: str
    cls: type[TaskCoreEnv]
    kwargs: dict[str, Any] = field(default_factory=dict)


_TASKS: dict[str, _Task] = {
    "point_maze": _Task(
        "torchrl_dsc/PointMaze-v0", PointMazeEnv, {"layout": "u_maze", "max_episode_steps": 1000}
    ),
    "four_rooms_key": _Task(
        "torchrl_dsc/FourRoomsKey-v0", PointMazeEnv, {"layout": "four_rooms", "max_episode_steps": 5000}
    ),
    "point_e_maze": _Task(
        "torchrl_dsc/PointEMaze-v0", PointMazeEnv, {"layout": "e_maze", "max_episode_steps": 1500}
    ),
    "reacher": _Task("torchrl_dsc/FixedReacher-v0", FixedReacherEnv, {"max_episode_steps": 500}),
    "ant_maze": _Task(
        "torchrl_dsc/AntMaze-v0", AntMazeEnv, {"layout": "ant_u_maze", "max_episode_steps": 2000}
    ),
}

#: The task names, in the paper's order of Table 1.
TASKS: tuple[str, ...] = ("point_maze", "four_rooms_key", "point_e_maze", "reacher", "ant_maze")
#: Task name -> gymnasium id (registered on ``import torchrl_dsc.envs``).
GYM_IDS: dict[str, str] = {name: _TASKS[name].gym_id for name in TASKS}


def _spec(task: str) -> _Task:
    if task not in _TASKS:
        raise ValueError(f"unknown task {task!r}; known tasks: {', '.join(TASKS)}")
    return _TASKS[task]


def _allowed_overrides(cls: type[TaskCoreEnv]) -> list[str]:
    params = inspect.signature(cls.__init__).parameters
    return [p for p in params if p not in ("self", "name", "dense_reward")]


def make_core(task: str, *, seed: int = 0, dense_reward: bool = False, **overrides: Any) -> TaskCoreEnv:
    """The task's gymnasium env (no ``TimeLimit``; see :func:`make_env` for the TorchRL one).

    ``overrides`` are constructor arguments of the task's class (e.g. ``max_episode_steps``, ``goal_radius``,
    ``layout`` and ``cell_size`` for the mazes, ``target_size`` or ``target`` for the reacher). The reacher's
    fixed target is drawn from ``seed`` unless ``target_seed`` or ``target`` is given.
    """
    spec = _spec(task)
    allowed = _allowed_overrides(spec.cls)
    unknown = sorted(set(overrides) - set(allowed))
    if unknown:
        raise ValueError(f"unknown override(s) {unknown} for task {task!r}; allowed: {', '.join(allowed)}")
    kwargs = {**spec.kwargs, **overrides, "name": task, "dense_reward": dense_reward}
    if spec.cls is FixedReacherEnv:
        kwargs.setdefault("target_seed", seed)
    return spec.cls(**kwargs)


def task_info(task: str, *, seed: int = 0, **overrides: Any) -> TaskInfo:
    """The :class:`TaskInfo` that ``make_env(task, seed=seed, **overrides).task_info`` would carry.

    Examples:
        >>> task_info("point_e_maze").start_observations[:, :2].tolist()
        [[0.0, 0.0], [0.0, 16.0]]
    """
    return make_core(task, seed=seed, **overrides).task_info


def make_env(
    task: str,
    seed: int = 0,
    device: str | torch.device = "cpu",
    dense_reward: bool = False,
    **overrides: Any,
):
    """A seeded TorchRL env for one of the paper's tasks.

    The env is a native :class:`~torchrl_dsc.envs.torchrl_env.TaskEnv` (faster than ``GymWrapper`` for
    one-step-at-a-time collection): float32 ``"observation"``, ``"action"`` in ``[-1, 1]``, ``"reward"``,
    ``"done"`` / ``"terminated"`` / ``"truncated"``, a ``"step_count"`` and truncation at the task's
    ``max_episode_steps``. Its ``.task_info`` is the task's :class:`TaskInfo`. Reset options go in the reset
    tensordict: ``"start_index"`` (int64) and ``"uniform_start"`` (bool).

    Args:
        task: one of :data:`TASKS`.
        seed: seeds the start-state draws (and picks the reacher's fixed target).
        device: device of the output tensors (the simulation runs on the CPU).
        dense_reward: minus the distance to the goal instead of the sparse -1 / 0.
        **overrides: constructor arguments of the task's gymnasium class (see :func:`make_core`).

    Raises:
        ValueError: an unknown task (the message lists the known ones) or override.

    Examples:
        >>> env = make_env("point_maze", seed=0)
        >>> env.rollout(5)["next", "observation"].shape
        torch.Size([5, 6])
    """
    from torchrl_dsc.envs.torchrl_env import TaskEnv

    core = make_core(task, seed=seed, dense_reward=dense_reward, **overrides)
    env = TaskEnv(core, device=device)
    env.set_seed(seed)
    return env


#: Test rollouts draw their start states from ``seed + EVAL_SEED_OFFSET``, apart from the training env's stream.
EVAL_SEED_OFFSET = 100_003


def make_eval_env(task: str, seed: int = 0, device: str | torch.device = "cpu", dense_reward: bool = False,
                  **overrides: Any):
    """The test-rollout twin of ``make_env(task, seed, ...)``: the same task instance (the reacher's fixed target is
    the training env's, drawn from ``seed``), with start states drawn from ``seed + EVAL_SEED_OFFSET``.

    Examples:
        >>> train, test = make_env("reacher", seed=3), make_eval_env("reacher", seed=3)
        >>> train.task_info.goal_test.center == test.task_info.goal_test.center
        True
    """
    if _spec(task).cls is FixedReacherEnv:
        overrides.setdefault("target_seed", seed)
    return make_env(task, seed=seed + EVAL_SEED_OFFSET, device=device, dense_reward=dense_reward, **overrides)


def make_task_envs(task: str, seed: int = 0, device: str | torch.device = "cpu", dense_reward: bool = False,
                   **overrides: Any) -> TaskEnvs:
    """:func:`make_env` and :func:`make_eval_env` of the same arguments, with their :class:`TaskInfo`.

    Examples:
        >>> task = make_task_envs("point_e_maze", seed=1)
        >>> task.info.n_starts, task.info.selectable_starts, selects_starts(task.eval_env)
        (2, True, True)
    """
    env = make_env(task, seed=seed, device=device, dense_reward=dense_reward, **overrides)
    eval_env = make_eval_env(task, seed=seed, device=device, dense_reward=dense_reward, **overrides)
    return TaskEnvs(env, eval_env, env.task_info)


def selects_starts(env) -> bool:
    """Whether ``env`` starts at ``task_info.start_observations[i]`` when its reset tensordict holds
    ``"start_index"``: a :class:`~torchrl_dsc.envs.TaskEnv` itself does; a ``TransformedEnv`` does not hand the
    entry to it, and other envs ignore it, so for them a start cannot be chosen."""
    from torchrl_dsc.envs.torchrl_env import TaskEnv

    return isinstance(env, TaskEnv)


def register_gym_envs() -> None:
    """Register the five gymnasium ids (done on ``import torchrl_dsc.envs``; a second call does nothing)."""
    for name in TASKS:
        spec = _TASKS[name]
        if spec.gym_id in gym.registry:
            continue
        gym.register(
            id=spec.gym_id,
            entry_point=f"{spec.cls.__module__}:{spec.cls.__name__}",
            max_episode_steps=spec.kwargs["max_episode_steps"],
            kwargs={**spec.kwargs, "name": name},
        )
