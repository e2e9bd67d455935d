"""The envs a run trains on, from its ``task`` config: one of the paper's five tasks, or a user's own env.

:func:`make_task_envs` is the one factory every trainer calls; it returns a :class:`~torchrl_dsc.envs.TaskEnvs`
(the training env, its test twin and the :class:`~torchrl_dsc.envs.TaskInfo`), so a trainer never asks which kind
of task it runs on. The five tasks are built by :func:`torchrl_dsc.envs.make_task_envs` from ``task.name`` and
their overrides. A user's env (``task.env`` set, ``conf/task/custom.yaml``) is built twice by Hydra's
``instantiate`` (a gymnasium id goes to :class:`~torchrl.envs.GymEnv`), its goal test once from ``task.goal``, and
both go through :func:`torchrl_dsc.envs.make_custom_envs`, which checks the env and casts float64 to float32. Any
piece that does not fit raises :class:`~torchrl_dsc.config.ConfigError` naming its key (``task.env``,
``task.goal``, ``task.features``, ``task.starts``, ``task.observation_key``), before any training.
"""

from __future__ import annotations

from typing import Any

from torchrl_dsc.config import ConfigError
from torchrl_dsc.envs import EnvCheckError, TaskEnvs, TaskInfo, make_custom_envs
from torchrl_dsc.envs import make_task_envs as make_builtin_envs

__all__ = ["is_custom", "make_task_envs", "task_info_from_config", "validate_goal_for"]

#: :class:`~torchrl_dsc.envs.EnvCheckError` arguments -> the config keys that set them.
_KEYS = {"env": "task.env", "goal_test": "task.goal", "features": "task.features", "starts": "task.starts",
         "observation_key": "task.observation_key", "max_episode_steps": "task.max_episode_steps"}


def is_custom(task: Any) -> bool:
    """Whether a ``task`` config section names a user's own env (``task.env`` set)."""
    return _get(task, "env") is not None


def make_task_envs(task: Any, seed: int, **kwargs: Any) -> TaskEnvs:
    """The training env, its test-rollout twin and the task's info for a ``task`` config section.

    The five tasks: :func:`torchrl_dsc.envs.make_task_envs` of ``task.name`` with ``dense_reward``,
    ``max_episode_steps``, ``layout``, ``cell_size`` and ``target_size``; ``kwargs`` go to both envs (e.g.
    ``device``). A user's env
    (``task.env``): see the module docstring; ``kwargs`` are refused there (put them in ``task.env``).

    Raises:
        ConfigError: a user's env, goal test, features or starts that do not fit, naming the key.

    Examples:
        >>> from omegaconf import OmegaConf
        >>> from torchrl_dsc.config import TaskConfig
        >>> task = OmegaConf.structured(TaskConfig(
        ...     name="mountain_car", env="MountainCarContinuous-v0", max_episode_steps=50, start_samples=2,
        ...     goal={"_target_": "torchrl_dsc.envs.GoalBox", "indices": [0], "low": [0.45]}))
        >>> envs = make_task_envs(task, seed=0)
        >>> envs.info.name, envs.info.n_starts, envs.info.selectable_starts
        ('mountain_car', 2, False)
        >>> task.features = [2]
        >>> make_task_envs(task, seed=0)
        Traceback (most recent call last):
        ...
        torchrl_dsc.config.ConfigError: invalid config value task.features=[2]: features must be distinct ...
    """
    if not is_custom(task):
        env_kwargs = {"dense_reward": task.dense_reward, "max_episode_steps": task.max_episode_steps, **kwargs}
        if task.layout is not None:
            env_kwargs.update(layout=task.layout.replace("|", "\n"), cell_size=task.cell_size)
        if task.target_size is not None:
            env_kwargs.update(target_size=task.target_size)
        return make_builtin_envs(task.name, seed=seed, **env_kwargs)
    if kwargs:
        raise ConfigError("task.env", _get(task, "env"), f"a user's env takes its arguments from task.env itself; "
                                                          f"got {sorted(kwargs)} from the trainer")
    env_cfg, goal_cfg = _get(task, "env"), _get(task, "goal")
    goal = _instantiate("task.goal", goal_cfg)
    starts = _get(task, "starts")
    try:
        return make_custom_envs(
            lambda: _instantiate("task.env", env_cfg), goal, seed=seed, max_episode_steps=int(task.max_episode_steps),
            features=_get(task, "features"), starts="reset" if starts is None else starts,
            start_samples=int(task.start_samples), observation_key=str(task.observation_key), name=str(task.name),
        )
    except EnvCheckError as err:
        key = _KEYS.get(err.argument, "task.env")
        shown = {"task.goal": goal_cfg, "task.env": env_cfg}.get(key, _get(task, key.split(".", 1)[1]))
        raise ConfigError(key, shown, str(err)) from err


def task_info_from_config(task: Any, seed: int) -> TaskInfo:
    """The :class:`~torchrl_dsc.envs.TaskInfo` of a ``task`` config section (a plain dict, as a run directory stores
    it, or a config node), for figures drawn after the run: the envs are built, their info kept, the envs closed."""
    from omegaconf import OmegaConf

    from torchrl_dsc.config import TaskConfig

    if not OmegaConf.is_config(task):
        task = OmegaConf.merge(OmegaConf.structured(TaskConfig), task)
    envs = make_task_envs(task, seed)
    for env in (envs.env, envs.eval_env):
        env.close()
    return envs.info


def validate_goal_for(cfg: Any, info: TaskInfo) -> None:
    """Refuse a dense option reward (``options.reward_type=dense``, appendix A.6) with a goal test that measures no
    distance: the reward is minus ``goal_test.distance(s')``."""
    if cfg.options.reward_type == "dense" and not callable(getattr(info.goal_test, "distance", None)):
        raise ConfigError("options.reward_type", "dense", f"sparse: the goal test {info.goal_test!r} has no "
                          "distance(obs) method, which the dense option reward needs (GoalTest, GoalBox and "
                          "ObservedGoalTest have one)")


def _get(task: Any, key: str) -> Any:
    """``task.<key>`` as plain Python (lists, dicts), None where the section lacks it (a config written before)."""
    from omegaconf import OmegaConf

    value = task.get(key) if hasattr(task, "get") else getattr(task, key, None)
    return OmegaConf.to_container(value, resolve=True) if OmegaConf.is_config(value) else value


def _instantiate(key: str, node: Any) -> Any:
    """``node`` built by Hydra's ``instantiate`` (a string: a gymnasium id, for ``task.env``), or ConfigError."""
    from hydra.utils import instantiate

    if isinstance(node, str) and key == "task.env":
        from torchrl.envs import GymEnv

        build, what = (lambda: GymEnv(node)), f"the gymnasium id {node!r}"
    elif isinstance(node, dict) and "_target_" in node:
        build, what = (lambda: instantiate(node, _convert_="all")), node["_target_"]
    else:
        raise ConfigError(key, node, "a node with _target_ (see conf/task/custom.yaml)")
    try:
        return build()
    except Exception as err:  # the user's target or id: report it on one line, keep the cause chained
        cause = err.__cause__ if err.__cause__ is not None else err
        lines = [line.strip() for line in str(cause).splitlines() if line.strip()]
        raise ConfigError(key, node, f"cannot build {what}: {type(cause).__name__}: "
                                     f"{lines[0] if lines else ''}") from err
