"""A user's own TorchRL or gymnasium env, made ready for DSC: what the paper's five tasks give by construction.

DSC reads from an env one float32 observation vector, a continuous ``"action"`` in ``[-1, 1]``, ``"reward"``,
``"done"`` and ``"terminated"``, with truncation at a horizon; and from its user the goal test 1_g (a function of
the observation), the observation entries the initiation classifiers see, and the start states chaining must cover.

:func:`prepare_env` checks an env against that contract and appends TorchRL transforms where the fix is
mechanical, refusing anything else with an :class:`EnvCheckError` that names the fix:

- float64 entries (gymnasium's default ``Box`` dtype, dm_control's only one; our networks are float32) are cast
  with :class:`~torchrl.envs.DoubleToFloat`: the observation and the reward on the way out, the action on the way
  in. Other dtypes are refused.
- an action range other than ``[-1, 1]`` is mapped onto it with :class:`~torchrl.envs.ActionScaling` (the
  options' actors end in tanh); an unbounded or discrete action is refused.
- a :class:`~torchrl.envs.StepCounter` truncates episodes at ``max_episode_steps`` (an env's own shorter time
  limit, such as gymnasium's registered ``max_episode_steps``, still ends them first).

Start states: the env's own reset decides where an episode begins, and DSC cannot ask it for another start (the
five tasks' ``start_index`` reset option means nothing to other envs), so :attr:`TaskInfo.selectable_starts
<torchrl_dsc.envs.TaskInfo.selectable_starts>` is False and test rollouts start from the env's reset. The start
states chaining must cover (and whose values the metrics report) are given, or are the distinct observations of
``start_samples`` resets (:func:`reset_observations`) of the test env, seeded apart from the training and test
streams and then seeded for its tests.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch

from torchrl_dsc.envs.base import TaskEnvs, TaskInfo

__all__ = ["START_SEED_OFFSET", "EnvCheckError", "as_torchrl_env", "check_goal_test", "make_custom_envs",
           "prepare_env", "reset_observations", "task_info_for_env"]

log = logging.getLogger(__name__)

#: The start states of a ``starts="reset"`` task are drawn from ``seed + START_SEED_OFFSET``.
START_SEED_OFFSET = 200_009


class EnvCheckError(ValueError):
    """An env, goal test, feature list or start list that DSC cannot use; ``argument`` names which
    (``env``, ``observation_key``, ``goal_test``, ``features``, ``starts``, ``max_episode_steps``)."""

    def __init__(self, argument: str, message: str) -> None:
        super().__init__(message)
        self.argument = argument


def as_torchrl_env(env: Any):
    """``env`` as a TorchRL env: an :class:`~torchrl.envs.EnvBase` as it is, a :class:`gymnasium.Env` wrapped by
    :class:`~torchrl.envs.GymWrapper`, a string made by :class:`~torchrl.envs.GymEnv` (a gymnasium id)."""
    import gymnasium as gym
    from torchrl.envs import EnvBase, GymEnv, GymWrapper

    if isinstance(env, EnvBase):
        return env
    if isinstance(env, gym.Env):
        return GymWrapper(env)
    if isinstance(env, str):
        return GymEnv(env)
    raise EnvCheckError("env", f"a TorchRL EnvBase, a gymnasium.Env or a gymnasium id is needed, got "
                               f"{type(env).__name__}")


def prepare_env(env: Any, max_episode_steps: int, observation_key: str = "observation"):
    """``env`` (see :func:`as_torchrl_env`) checked and transformed into what DSC runs on (module docstring).

    Returns a :class:`~torchrl.envs.TransformedEnv` whose ``observation_key`` entry is a float32 vector, whose
    ``"action"`` lies in ``[-1, 1]`` and whose episodes end at ``max_episode_steps`` at the latest.

    Raises:
        EnvCheckError: what the env lacks, and how to give it that.

    Examples:
        >>> env = prepare_env("MountainCarContinuous-v0", max_episode_steps=50)
        >>> td = env.rollout(60, break_when_any_done=False)
        >>> td["next", "observation"].dtype, int(td["next", "truncated"].sum())
        (torch.float32, 1)
    """
    from torchrl.data import Bounded
    from torchrl.envs import ActionScaling, DoubleToFloat, StepCounter, TransformedEnv

    if not (isinstance(max_episode_steps, int) and max_episode_steps >= 1):
        raise EnvCheckError("max_episode_steps", f"an integer >= 1 is needed, got {max_episode_steps!r}")
    env = as_torchrl_env(env)
    if len(env.batch_size):
        raise EnvCheckError("env", f"a single env (batch_size []) is needed; this one has batch_size "
                                   f"{list(env.batch_size)} (the trainer steps one env)")
    spec = env.observation_spec
    keys = [k for k in spec.keys(True, True) if isinstance(k, str)]
    if observation_key not in keys:
        raise EnvCheckError("observation_key", f"the env has no observation {observation_key!r}; it has "
                            f"{', '.join(map(repr, keys)) or 'none'} (name one, or join several into one vector with "
                            "torchrl.envs.CatTensors)")
    obs_spec = spec[observation_key]
    if len(obs_spec.shape) != 1:
        raise EnvCheckError("observation_key", f"{observation_key!r} must be a vector [obs_dim], it has shape "
                            f"{list(obs_spec.shape)} (flatten it, e.g. with torchrl.envs.FlattenObservation)")
    if obs_spec.dtype not in (torch.float32, torch.float64):
        raise EnvCheckError("observation_key", f"{observation_key!r} must be float32 (float64 is cast), it is "
                            f"{obs_spec.dtype}")
    if list(env.action_keys) != ["action"]:
        raise EnvCheckError("env", f"the env's action must be one entry named 'action', it has {env.action_keys} "
                                   "(rename it with torchrl.envs.RenameTransform)")
    act = env.action_spec
    if not isinstance(act, Bounded) or act.dtype not in (torch.float32, torch.float64) or len(act.shape) != 1:
        raise EnvCheckError("env", f"DSC's options act with a continuous, bounded action vector; this env's is "
                                   f"{type(act).__name__} of shape {list(act.shape)} and dtype {act.dtype}")
    low, high = act.space.low, act.space.high
    if not (torch.isfinite(low).all() and torch.isfinite(high).all()):
        raise EnvCheckError("env", "the env's action bounds must be finite (the options' actors act in [-1, 1], "
                                   "scaled to the bounds)")
    if list(env.reward_keys) != ["reward"]:
        raise EnvCheckError("env", f"the env's reward must be one entry named 'reward', it has {env.reward_keys}")
    missing = [k for k in ("done", "terminated") if k not in env.done_keys]
    if missing:
        raise EnvCheckError("env", f"the env reports no {' or '.join(map(repr, missing))}; DSC reads 'done' and "
                                   "'terminated' (the goal's end of an episode)")
    if "step_count" in keys:
        raise EnvCheckError("env", "the env already counts steps ('step_count', a StepCounter): leave it out, DSC "
                                   "adds one at max_episode_steps")
    to_float = [observation_key] if obs_spec.dtype == torch.float64 else []
    if env.reward_spec.dtype == torch.float64:
        to_float.append("reward")
    to_float_inv = ["action"] if act.dtype == torch.float64 else []
    env = TransformedEnv(env, auto_unwrap=True)  # (a user's TransformedEnv: its base env, its transforms, then ours)
    if to_float or to_float_inv:
        env.append_transform(DoubleToFloat(in_keys=to_float, in_keys_inv=to_float_inv))
    if not (torch.equal(low, -torch.ones_like(low)) and torch.equal(high, torch.ones_like(high))):
        env.append_transform(ActionScaling())
    env.append_transform(StepCounter(max_steps=max_episode_steps))
    return env


def reset_observations(env, n: int, observation_key: str = "observation") -> torch.Tensor:
    """The distinct ``observation_key`` vectors of ``n`` resets of ``env``, ``[k, obs_dim]`` float32 (``k <= n``), in
    the order they first came.

    Examples:
        >>> env = prepare_env("MountainCarContinuous-v0", max_episode_steps=10)
        >>> _ = env.set_seed(0)
        >>> starts = reset_observations(env, 5)
        >>> starts.shape, bool((starts[:, 1] == 0).all())  # positions in [-0.6, -0.4], at rest
        (torch.Size([5, 2]), True)
    """
    rows: list[torch.Tensor] = []
    for _ in range(int(n)):
        obs = env.reset().get(observation_key).to(torch.float32).reshape(-1)
        if not any(torch.equal(obs, r) for r in rows):
            rows.append(obs)
    return torch.stack(rows)


def check_goal_test(goal_test: Any, observations: torch.Tensor) -> None:
    """Raise :class:`EnvCheckError` unless ``goal_test(observations)`` (``[n, obs_dim]``) is a bool tensor ``[n]``,
    the contract of a goal test; logs a warning when it holds at every one of ``observations`` (start states)."""
    if not callable(goal_test):
        raise EnvCheckError("goal_test", f"the goal test must be callable (obs [..., obs_dim] -> bool [...]), got "
                                         f"{type(goal_test).__name__}")
    try:
        out = goal_test(observations)
    except Exception as err:  # the user's function: report what it raised, with the cause chained
        raise EnvCheckError("goal_test", f"the goal test {goal_test!r} fails on a batch of observations "
                                         f"{list(observations.shape)}: {type(err).__name__}: {err}") from err
    if not isinstance(out, torch.Tensor) or out.dtype != torch.bool or out.shape != observations.shape[:-1]:
        got = f"{out.dtype} tensor {list(out.shape)}" if isinstance(out, torch.Tensor) else type(out).__name__
        raise EnvCheckError("goal_test", f"the goal test must return a bool tensor {list(observations.shape[:-1])} "
                                         f"for observations {list(observations.shape)}, got {got}")
    if bool(out.all()):
        log.warning("the goal test %r holds at every start state: every episode would begin at the goal", goal_test)


def task_info_for_env(
    env,
    goal_test: Callable[[torch.Tensor], torch.Tensor],
    start_observations: torch.Tensor | np.ndarray | Sequence[Sequence[float]],
    *,
    features: Sequence[int] | None = None,
    name: str = "custom",
    observation_key: str = "observation",
    max_episode_steps: int | None = None,
) -> TaskInfo:
    """The :class:`~torchrl_dsc.envs.TaskInfo` of a prepared env (:func:`prepare_env`), from its specs and what DSC
    needs to be told: the goal test, the start states chaining must cover and the classifier ``features``
    (observation indices; None: all of them). Starts are not selectable (``selectable_starts=False``).

    Raises:
        EnvCheckError: a start or feature that does not fit the observation, or a goal test that breaks its
            contract (:func:`check_goal_test`).

    Examples:
        >>> from torchrl_dsc.envs import GoalBox
        >>> env = prepare_env("MountainCarContinuous-v0", max_episode_steps=200)
        >>> info = task_info_for_env(env, GoalBox([0], low=[0.45]), [[-0.5, 0.0]], name="mountain_car")
        >>> info.obs_dim, info.action_dim, info.classifier_indices, info.max_episode_steps, info.selectable_starts
        (2, 1, (0, 1), 200, False)
    """
    obs_dim = int(env.observation_spec[observation_key].shape[-1])
    starts = torch.as_tensor(np.asarray(start_observations, dtype=np.float32))
    if starts.ndim != 2 or starts.shape[0] < 1 or starts.shape[1] != obs_dim:
        raise EnvCheckError("starts", f"start states must be a non-empty list of observations of {obs_dim} numbers "
                                      f"each, got shape {list(starts.shape)}")
    if features is None:
        features = range(obs_dim)
    features = tuple(int(i) for i in features)
    if not features or len(set(features)) != len(features) or not all(0 <= i < obs_dim for i in features):
        raise EnvCheckError("features", f"features must be distinct observation indices in [0, {obs_dim}), got "
                                        f"{list(features)}")
    check_goal_test(goal_test, starts)
    horizon = max_episode_steps
    if horizon is None:  # the StepCounter's, which prepare_env appended
        from torchrl.envs import StepCounter

        counters = [t for t in getattr(env, "transform", ()) if isinstance(t, StepCounter)]
        horizon = counters[-1].max_steps if counters else None
        if horizon is None:
            raise EnvCheckError("max_episode_steps", "the env has no StepCounter with max_steps: pass "
                                                     "max_episode_steps (or prepare the env with prepare_env)")
    return TaskInfo(
        name=name,
        obs_dim=obs_dim,
        action_dim=int(env.action_spec.shape[-1]),
        max_episode_steps=int(horizon),
        observation_names=tuple(f"{observation_key}[{i}]" for i in range(obs_dim)),
        classifier_indices=features,
        start_observations=starts.numpy(),
        goal_test=goal_test,
        map=None,
        map_indices=(features[0], features[1 % len(features)]),
        selectable_starts=False,
    )


def make_custom_envs(
    make_env: Callable[[], Any],
    goal_test: Callable[[torch.Tensor], torch.Tensor],
    *,
    seed: int,
    max_episode_steps: int,
    features: Sequence[int] | None = None,
    starts: str | Sequence[Sequence[float]] = "reset",
    start_samples: int = 10,
    observation_key: str = "observation",
    name: str = "custom",
) -> TaskEnvs:
    """A user's env for a trainer: two prepared instances of ``make_env()`` (:func:`prepare_env`), the training
    env seeded with ``seed`` and the test env with ``seed + EVAL_SEED_OFFSET``, and their
    :func:`task_info_for_env`. ``starts``: ``"reset"`` (the distinct observations of ``start_samples`` resets of the
    test env seeded with ``seed + START_SEED_OFFSET``, before it is seeded for its tests) or the start observations.

    Examples:
        >>> from torchrl_dsc.envs import GoalBox
        >>> task = make_custom_envs(lambda: "MountainCarContinuous-v0", GoalBox([0], low=[0.45]), seed=0,
        ...                         max_episode_steps=100, start_samples=3)
        >>> task.info.n_starts, task.env.rollout(5)["next", "observation"].shape
        (3, torch.Size([5, 2]))
    """
    from torchrl_dsc.envs.factory import EVAL_SEED_OFFSET

    env = prepare_env(make_env(), max_episode_steps, observation_key)
    eval_env = prepare_env(make_env(), max_episode_steps, observation_key)
    if isinstance(starts, str):
        if starts != "reset":
            raise EnvCheckError("starts", f"'reset' or a list of start observations, got {starts!r}")
        if int(start_samples) < 1:
            raise EnvCheckError("starts", f"start_samples must be >= 1, got {start_samples}")
        eval_env.set_seed(seed + START_SEED_OFFSET)
        start_observations: torch.Tensor | Sequence[Sequence[float]] = reset_observations(eval_env, start_samples,
                                                                                           observation_key)
    else:
        start_observations = starts
    info = task_info_for_env(env, goal_test, start_observations, features=features, name=name,
                             observation_key=observation_key, max_episode_steps=max_episode_steps)
    env.set_seed(seed)
    eval_env.set_seed(seed + EVAL_SEED_OFFSET)
    return TaskEnvs(env, eval_env, info)
