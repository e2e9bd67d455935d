"""The paper's five tasks (section 4, appendix A.3) as MuJoCo environments for gymnasium and TorchRL.

=================  ==================  ===============================  =====
task               config name         gymnasium id                     steps
=================  ==================  ===============================  =====
Point-Maze         ``point_maze``      ``torchrl_dsc/PointMaze-v0``     1000
Four Rooms + key   ``four_rooms_key``  ``torchrl_dsc/FourRoomsKey-v0``  5000
Point E-Maze       ``point_e_maze``    ``torchrl_dsc/PointEMaze-v0``    1500
Fixed Reacher      ``reacher``         ``torchrl_dsc/FixedReacher-v0``  500
Ant-Maze           ``ant_maze``        ``torchrl_dsc/AntMaze-v0``       2000
=================  ==================  ===============================  =====

``make_env(task, seed=0, device="cpu", dense_reward=False, **overrides)`` returns a TorchRL env, and
``make_eval_env`` (same arguments) its test-rollout twin (the same task instance, another start-state stream);
``task_info(task)`` its :class:`TaskInfo`; ``gymnasium.make(id)`` the gymnasium env, whose
``env.unwrapped.task_info`` is the same; ``make_task_envs`` both envs and the info at once. Importing this package
registers the gymnasium ids; torchrl itself is imported only by the functions that build TorchRL envs and by
``TaskEnv``. Mazes are text layouts (:mod:`torchrl_dsc.envs.layout`): pass ``layout=...`` and ``cell_size=...`` as
overrides to build another one.

A user's own TorchRL or gymnasium env runs through :mod:`torchrl_dsc.envs.custom`: ``prepare_env`` checks it and
casts or rescales what needs it, ``task_info_for_env`` makes its :class:`TaskInfo` from a goal test
(:class:`GoalTest`, :class:`GoalBox`, :class:`ObservedGoalTest` or any ``obs -> bool`` function), and
``make_custom_envs`` builds the training and test envs with their info, as ``make_task_envs`` does for a task.
"""

from torchrl_dsc.envs.ant import AntMazeEnv
from torchrl_dsc.envs.base import GoalBox, GoalTest, ObservedGoalTest, TaskEnvs, TaskInfo, TopDownMap
from torchrl_dsc.envs.core import RESET_OPTIONS, TaskCoreEnv
from torchrl_dsc.envs.custom import (
    EnvCheckError,
    make_custom_envs,
    prepare_env,
    reset_observations,
    task_info_for_env,
)
from torchrl_dsc.envs.factory import (
    GYM_IDS,
    TASKS,
    make_core,
    make_env,
    make_eval_env,
    make_task_envs,
    register_gym_envs,
    selects_starts,
    task_info,
)
from torchrl_dsc.envs.layout import LAYOUTS, MazeLayout, parse_layout
from torchrl_dsc.envs.point import PointMazeEnv
from torchrl_dsc.envs.reacher import FixedReacherEnv

__all__ = [
    "GYM_IDS",
    "LAYOUTS",
    "RESET_OPTIONS",
    "TASKS",
    "AntMazeEnv",
    "EnvCheckError",
    "FixedReacherEnv",
    "GoalBox",
    "GoalTest",
    "MazeLayout",
    "ObservedGoalTest",
    "PointMazeEnv",
    "TaskCoreEnv",
    "TaskEnv",
    "TaskEnvs",
    "TaskInfo",
    "TopDownMap",
    "make_core",
    "make_custom_envs",
    "make_env",
    "make_eval_env",
    "make_task_envs",
    "parse_layout",
    "prepare_env",
    "register_gym_envs",
    "reset_observations",
    "selects_starts",
    "task_info",
    "task_info_for_env",
]


def __getattr__(name: str):
    if name == "TaskEnv":  # imports torchrl, so only on demand
        from torchrl_dsc.envs.torchrl_env import TaskEnv

        return TaskEnv
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


register_gym_envs()
