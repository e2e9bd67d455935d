"""HAC's structured config: the hyperparameters of Hierarchical Actor-Critic and the run schema its recipe uses.

Each hyperparameter lives once, in :class:`HACConfig`, with its source: the HAC paper (Levy et al., ICLR 2019),
the authors' code (``andrew-j-levy/Hierarchical-Actor-Critc-HAC-``, "HAC code" below) or the DSC author's fork
of it that produced the DSC paper's HAC curves (``abagaria/Hierarchical-Actor-Critc-HAC-``, "the fork"). The DSC
paper gives none of them. Where the fork set a value per task, the config's ``null`` means "the fork's value for
this task" (:data:`TASK_DEFAULTS`).

:class:`HACRunConfig` is the recipe's schema: the run keys of :class:`~torchrl_dsc.config.RunConfig` (the task
from the same ``conf/task/*.yaml``, the logger; every recipe's names and defaults), plus ``hac``.
:func:`validate_hac` checks the shared keys with :func:`torchrl_dsc.config.validate` (same messages) and HAC's own
keys here.

Examples:
    >>> from omegaconf import OmegaConf
    >>> from torchrl_dsc.config import TaskConfig
    >>> cfg = OmegaConf.structured(HACRunConfig(task=TaskConfig(name="point_maze", max_episode_steps=1000)))
    >>> validate_hac(cfg)
    >>> resolve_horizons(cfg.hac, "point_maze"), resolve_subgoal_noise(cfg.hac, "ant_maze")
    ([10, 10], 0.1)
    >>> cfg.hac.levels = 1
    >>> validate_hac(cfg)
    Traceback (most recent call last):
    ...
    torchrl_dsc.config.ConfigError: invalid config value hac.levels=1: an integer >= 2 (2 by default, 3 as the fork)
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

from omegaconf import OmegaConf

from torchrl_dsc.config import TASK_NAMES, ConfigError, DSCConfig, RunConfig, validate

__all__ = [
    "HACConfig",
    "HACRunConfig",
    "TASK_DEFAULTS",
    "TaskDefaults",
    "register_hac_configs",
    "resolve_horizons",
    "resolve_subgoal_noise",
    "validate_hac",
    "validate_hac_section",
]


@dataclass(frozen=True)
class TaskDefaults:
    """The fork's per-task HAC settings: subgoal horizon H and subgoal exploration noise."""

    horizon: int
    subgoal_noise: float
    source: str


#: The fork's values per task (its design file and env wrapper at the commit named); 3 levels there.
TASK_DEFAULTS: dict[str, TaskDefaults] = {
    "point_maze": TaskDefaults(10, 0.03, "fork 3b8761e design_agent_and_env.py, point_maze_env.py"),
    # 7c8cd4f points the same env file at Four Rooms; its design file then built the ant, so H and noise are
    # Point-Maze's.
    "four_rooms_key": TaskDefaults(10, 0.03, "fork 7c8cd4f point_maze_env.py (H, noise as Point-Maze)"),
    "point_e_maze": TaskDefaults(11, 0.1, "fork 536c0e4 design_agent_and_env.py"),
    "reacher": TaskDefaults(8, 0.03, "fork 814e81f design_agent_and_env.py, reacher_env.py"),
    "ant_maze": TaskDefaults(13, 0.1, "fork 5e2a66f design_agent_and_env.py, ant_maze_env.py"),
}


@dataclass
class HACConfig:
    """Hierarchical Actor-Critic (Levy et al., ICLR 2019): one goal-conditioned DDPG per level."""

    levels: int = 2  # k; issue 27's default (the HAC code takes any k; the fork ran 3)
    subgoal_horizon: int | None = None  # H, attempts per level; null: the fork's value for the task (TASK_DEFAULTS)
    horizons: list[int] | None = None  # one H per level, bottom first; overrides subgoal_horizon
    subgoal_radius: float | None = None  # a subgoal is hit within this distance; null: the task goal radius (fork 0.6)
    gamma: float = 0.98  # HAC code critic.py
    actor_lr: float = 1e-3  # HAC code actor.py
    critic_lr: float = 1e-3  # HAC code critic.py
    hidden_sizes: list[int] = field(default_factory=lambda: [64, 64, 64])  # HAC code actor.py / critic.py create_nn
    q_init: float = -0.067  # HAC code critic.py: Q = -H sigmoid(z + b) starts near q_init (optimistic)
    # HAC code layer.py learn: the TD target uses the online actor and critic (its target-network code is commented
    # out). tau = 1 copies them into DDPGLoss's target networks after every update, which is exactly that; its
    # commented-out target networks used tau = 0.05.
    target_tau: float = 1.0
    batch_size: int = 1024  # HAC code layer.py; a batch is min(batch_size, stored transitions)
    learning_starts: int = 250  # fork a31c85d agent.py: learn once more than this many are stored (HAC code: 1024)
    updates_per_episode: int = 40  # HAC code agent.py num_updates: per level, after each training episode
    buffer_size: int = 1_000_000  # per level (HAC code: min(transitions per episode x episodes_to_store, 1e7))
    num_replay_goals: int = 2  # hindsight goals per H-attempt sequence; fork a31c85d (HAC code: 3)
    subgoal_test_prob: float = 0.3  # lambda, HAC paper section 4 and HAC code design_agent_and_env.py
    random_action_prob: float = 0.2  # HAC code layer.py choose_action: uniform random action or subgoal
    atomic_noise: float = 0.1  # std of N(0, .) on primitive actions, a fraction of the half-range (fork, all tasks)
    subgoal_noise: float | None = None  # the same for subgoals; null: the fork's value for the task (TASK_DEFAULTS)


@dataclass
class HACRunConfig(RunConfig):
    """One HAC run: the run keys of :class:`~torchrl_dsc.config.RunConfig` (the task, the logger, seeding, test
    rollouts, checkpoints; the names, defaults and meaning of every recipe) and HAC's settings."""

    hac: HACConfig = field(default_factory=HACConfig)
    method: str = "hac"  # the name logs and comparisons group runs by
    # a test rollout whose goal features stay unchanged this many steps is a dead-lock and ends as a failure, its
    # remaining steps charged the last reward (torchrl_dsc.evaluation, as for DSC); 0: never
    eval_stall_steps: int = 50
    save_replay_buffers: bool = True


#: Keys of HACRunConfig that DSCConfig has too, checked by torchrl_dsc.config.validate.
_SHARED_KEYS = (*(f.name for f in fields(RunConfig) if f.name != "method"), "eval_stall_steps", "save_replay_buffers")


def register_hac_configs() -> None:
    """Register :class:`HACRunConfig` in Hydra's ConfigStore as ``hac_schema`` (``conf/hac.yaml`` builds on it)."""
    from hydra.core.config_store import ConfigStore

    ConfigStore.instance().store(name="hac_schema", node=HACRunConfig)


def resolve_horizons(hac: Any, task: str) -> list[int]:
    """H of every level, bottom first: ``hac.horizons``, else ``hac.subgoal_horizon`` at every level, else the fork's
    H for ``task``."""
    if hac.horizons is not None:
        return [int(h) for h in hac.horizons]
    h = hac.subgoal_horizon if hac.subgoal_horizon is not None else TASK_DEFAULTS[task].horizon
    return [int(h)] * int(hac.levels)


def resolve_subgoal_noise(hac: Any, task: str) -> float:
    """``hac.subgoal_noise``, else the fork's subgoal noise for ``task``."""
    return float(hac.subgoal_noise if hac.subgoal_noise is not None else TASK_DEFAULTS[task].subgoal_noise)


def _check(cond: bool, key: str, value: Any, allowed: str) -> None:
    if not cond:
        raise ConfigError(key, value, allowed)


def validate_hac(cfg: Any) -> None:
    """Check every value's range; raises :class:`~torchrl_dsc.config.ConfigError` naming the first bad key.

    The keys shared with DSC go through :func:`torchrl_dsc.config.validate` on a :class:`DSCConfig` holding them
    (its own keys at their defaults), so both recipes reject the same values with the same messages."""
    if not OmegaConf.is_config(cfg):
        cfg = OmegaConf.structured(cfg)
    if OmegaConf.is_missing(cfg, "task") or OmegaConf.is_missing(cfg.task, "name"):
        raise ConfigError("task", "???", f"choose a task with +task=<name>, one of {', '.join(TASK_NAMES)}")
    _check(getattr(cfg.task, "env", None) is None, "task.env", getattr(cfg.task, "env", None),
           f"null: HAC runs on the built-in tasks ({', '.join(TASK_NAMES)}), whose maze bounds its subgoals; your "
           "own env runs with recipes/dsc.py, ddpg.py and td3.py")
    view = OmegaConf.structured(DSCConfig)
    for key in _SHARED_KEYS:
        view[key] = cfg[key]
    validate(view)
    _check(isinstance(cfg.method, str) and cfg.method.strip() != "" and "/" not in cfg.method, "method", cfg.method,
           "a non-empty name without '/' (default hac)")
    validate_hac_section(cfg.hac, cfg.task.name)


def validate_hac_section(h: Any, task: str) -> None:
    """Check the ``hac`` keys alone (``task``: the task's name, for the per-task defaults); raises
    :class:`~torchrl_dsc.config.ConfigError` naming the first bad key as ``hac.<key>``."""
    _check(h.levels >= 2, "hac.levels", h.levels, "an integer >= 2 (2 by default, 3 as the fork)")
    _check(h.subgoal_horizon is None or h.subgoal_horizon >= 1, "hac.subgoal_horizon", h.subgoal_horizon,
           "null (the fork's value for the task) or an integer >= 1")
    if h.horizons is not None:
        _check(len(h.horizons) == h.levels and all(x >= 1 for x in h.horizons), "hac.horizons", list(h.horizons),
               f"null or one integer >= 1 per level, bottom first ({h.levels} values for hac.levels={h.levels})")
    _check(h.subgoal_radius is None or h.subgoal_radius > 0, "hac.subgoal_radius", h.subgoal_radius,
           "null (the task's goal radius) or a number > 0")
    _check(0.0 <= h.gamma <= 1.0, "hac.gamma", h.gamma, "a number in [0, 1]")
    _check(h.actor_lr > 0, "hac.actor_lr", h.actor_lr, "a number > 0")
    _check(h.critic_lr > 0, "hac.critic_lr", h.critic_lr, "a number > 0")
    _check(len(h.hidden_sizes) >= 1 and all(x >= 1 for x in h.hidden_sizes), "hac.hidden_sizes",
           list(h.hidden_sizes), "a non-empty list of integers >= 1")
    shortest = min(resolve_horizons(h, task))
    _check(-shortest < h.q_init < 0, "hac.q_init", h.q_init,
           f"a number in (-H, 0) for every level's H (the shortest here is {shortest})")
    _check(0.0 < h.target_tau <= 1.0, "hac.target_tau", h.target_tau, "a number in (0, 1] (1: the online networks)")
    _check(h.batch_size >= 1, "hac.batch_size", h.batch_size, "an integer >= 1")
    _check(h.learning_starts >= 0, "hac.learning_starts", h.learning_starts, "an integer >= 0")
    _check(h.updates_per_episode >= 0, "hac.updates_per_episode", h.updates_per_episode, "an integer >= 0")
    _check(h.buffer_size >= 1, "hac.buffer_size", h.buffer_size, "an integer >= 1")
    _check(h.num_replay_goals >= 1, "hac.num_replay_goals", h.num_replay_goals, "an integer >= 1")
    _check(0.0 <= h.subgoal_test_prob <= 1.0, "hac.subgoal_test_prob", h.subgoal_test_prob, "a probability in [0, 1]")
    _check(0.0 <= h.random_action_prob <= 1.0, "hac.random_action_prob", h.random_action_prob,
           "a probability in [0, 1]")
    _check(h.atomic_noise >= 0, "hac.atomic_noise", h.atomic_noise, "a number >= 0")
    _check(h.subgoal_noise is None or h.subgoal_noise >= 0, "hac.subgoal_noise", h.subgoal_noise,
           "null (the fork's value for the task) or a number >= 0")
