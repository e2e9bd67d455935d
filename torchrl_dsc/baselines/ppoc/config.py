"""PPOC's structured config: each hyperparameter once, with the value the PPOC authors' code runs and its source.

Sources: ``mklissa/PPOC`` (the code the DSC paper cites, footnote 4): ``run_mujoco.py`` (the arguments it passes
to ``learn``), ``pposgd_simple.py`` (rollout and update) and ``mlp_policy.py`` (networks). The DSC paper gives
no PPOC hyperparameters (section 4.1). The run settings (task, seed, episodes, evaluation, checkpoints, logger)
are :class:`torchrl_dsc.config.RunConfig`'s, as for DSC, so the run directory, ``resume=auto``
and ``recipes/compare.py`` treat a PPOC run like a DSC one.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from torchrl_dsc.config import TASK_NAMES, ConfigError, RunConfig, validate_run_keys

__all__ = [
    "PPOCAgentConfig", "PPOCConfig", "minibatch_size", "register_ppoc_configs", "reward_scale", "validate_ppoc",
]


@dataclass
class PPOCAgentConfig:
    """Option-critic with PPO (Klissarov et al., 2017), as ``mklissa/PPOC`` runs it."""

    n_options: int = 2  # run_mujoco.py --opt (its code supports 1 or 2; any number works here)
    hidden_sizes: list[int] = field(default_factory=lambda: [64, 64])  # mlp_policy.py: hid_size=64, 2 tanh layers
    rollout_steps: int = 2048  # run_mujoco.py timesteps_per_batch: N steps per on-policy batch
    epochs: int = 10  # run_mujoco.py optim_epochs: K passes over each option's steps
    minibatch_size: int | None = None  # run_mujoco.py optimsize; None: 32 with several options, 64 with one
    lr: float = 3e-4  # run_mujoco.py optim_stepsize
    adam_eps: float = 1e-5  # pposgd_simple.py adam_epsilon
    termination_lr: float = 5e-7  # pposgd_simple.py: the termination step's size, through the same Adam
    clip_epsilon: float = 0.2  # run_mujoco.py clip_param
    entropy_coeff: float = 0.0  # run_mujoco.py entcoeff: no entropy bonus on the intra-option policies
    option_entropy_coeff: float = 0.1  # pposgd_simple.py op_loss: entropy bonus of the policy over options
    gamma: float = 0.99  # run_mujoco.py
    gae_lambda: float = 0.95  # run_mujoco.py lam
    deliberation_cost: float = 0.0  # run_mujoco.py --dc: xi, charged at each termination, added to its advantage
    reward_scale: float | None = None  # pposgd_simple.py: rew / 10 with several options; None: 0.1 there, else 1
    obs_clip: float = 5.0  # mlp_policy.py: normalised observations clipped to +-5
    # TorchRL's GAE bootstraps at a time-out (truncated, not terminated); pposgd_simple.py treats every episode end
    # as terminal. true: TorchRL's (the Markov target); false: the PPOC code's.
    bootstrap_truncated: bool = True


@dataclass
class PPOCConfig(RunConfig):
    """One PPOC run: the run keys of :class:`torchrl_dsc.config.RunConfig` (the task from ``conf/task/*.yaml`` plus
    ``conf/ppoc_task/*.yaml``, the logger; every recipe's names and defaults) and the agent."""

    agent: PPOCAgentConfig = field(default_factory=PPOCAgentConfig)
    method: str = "ppoc"  # a name for logs and comparisons


def minibatch_size(agent: Any) -> int:
    """``agent.minibatch_size``, or PPOC's choice for its number of options (32 with several, 64 with one)."""
    if agent.minibatch_size is not None:
        return int(agent.minibatch_size)
    return 64 if agent.n_options == 1 else 32


def reward_scale(agent: Any) -> float:
    """``agent.reward_scale``, or PPOC's (0.1 with several options, "to stabilize learning"; 1 with one)."""
    if agent.reward_scale is not None:
        return float(agent.reward_scale)
    return 1.0 if agent.n_options == 1 else 0.1


def register_ppoc_configs() -> None:
    """Register the schema in Hydra's ConfigStore as ``ppoc_schema`` (``conf/ppoc.yaml`` builds on it)."""
    from hydra.core.config_store import ConfigStore

    ConfigStore.instance().store(name="ppoc_schema", node=PPOCConfig)


def _check(cond: bool, key: str, value: Any, allowed: str) -> None:
    if not cond:
        raise ConfigError(key, value, allowed)


def validate_ppoc(cfg: Any) -> None:
    """Check every value PPOC reads; raises :class:`~torchrl_dsc.config.ConfigError` naming the first bad key.

    Examples:
        >>> from omegaconf import OmegaConf
        >>> from torchrl_dsc.config import TaskConfig
        >>> cfg = OmegaConf.structured(PPOCConfig(task=TaskConfig(name="point_maze")))
        >>> validate_ppoc(cfg)
        >>> cfg.agent.clip_epsilon = 0.0
        >>> validate_ppoc(cfg)
        Traceback (most recent call last):
        ...
        torchrl_dsc.config.ConfigError: invalid config value agent.clip_epsilon=0.0: a number in (0, 1)
    """
    from omegaconf import OmegaConf

    if OmegaConf.is_config(cfg) and (OmegaConf.is_missing(cfg, "task") or OmegaConf.is_missing(cfg.task, "name")):
        raise ConfigError("task", "???", f"choose a task with +task=<name>, one of {', '.join(TASK_NAMES)}")
    t = cfg.task
    _check(getattr(t, "env", None) is None, "task.env", getattr(t, "env", None),
           f"null: the PPOC recipe runs on the built-in tasks ({', '.join(TASK_NAMES)}); your own env runs with "
           "recipes/dsc.py, ddpg.py and td3.py")
    _check(t.name in TASK_NAMES, "task.name", t.name, f"one of {', '.join(TASK_NAMES)}")
    _check(t.max_episode_steps >= 1, "task.max_episode_steps", t.max_episode_steps, "an integer >= 1")
    _check(t.uniform_start_episodes >= 0, "task.uniform_start_episodes", t.uniform_start_episodes, "an integer >= 0")
    _check(t.cell_size is None or t.cell_size > 0, "task.cell_size", t.cell_size, "null or a number > 0")
    _check(t.layout is None or t.cell_size is not None, "task.cell_size", t.cell_size,
           "a number > 0 when task.layout is given")
    a = cfg.agent
    _check(a.n_options >= 1, "agent.n_options", a.n_options, "an integer >= 1")
    _check(len(a.hidden_sizes) >= 1 and all(h >= 1 for h in a.hidden_sizes), "agent.hidden_sizes",
           list(a.hidden_sizes), "a non-empty list of integers >= 1")
    _check(a.rollout_steps >= 2, "agent.rollout_steps", a.rollout_steps, "an integer >= 2")
    _check(a.epochs >= 1, "agent.epochs", a.epochs, "an integer >= 1")
    _check(a.minibatch_size is None or a.minibatch_size >= 1, "agent.minibatch_size", a.minibatch_size,
           "null (PPOC's choice) or an integer >= 1")
    for key in ("lr", "adam_eps", "obs_clip"):
        _check(getattr(a, key) > 0, f"agent.{key}", getattr(a, key), "a number > 0")
    _check(a.termination_lr >= 0, "agent.termination_lr", a.termination_lr, "a number >= 0")
    _check(0.0 < a.clip_epsilon < 1.0, "agent.clip_epsilon", a.clip_epsilon, "a number in (0, 1)")
    _check(a.entropy_coeff >= 0, "agent.entropy_coeff", a.entropy_coeff, "a number >= 0")
    _check(a.option_entropy_coeff >= 0, "agent.option_entropy_coeff", a.option_entropy_coeff, "a number >= 0")
    _check(0.0 <= a.gamma <= 1.0, "agent.gamma", a.gamma, "a number in [0, 1]")
    _check(0.0 <= a.gae_lambda <= 1.0, "agent.gae_lambda", a.gae_lambda, "a number in [0, 1]")
    _check(a.reward_scale is None or a.reward_scale > 0, "agent.reward_scale", a.reward_scale,
           "null (PPOC's choice) or a number > 0")
    _check(cfg.method == "ppoc" or (isinstance(cfg.method, str) and cfg.method.startswith("ppoc")), "method",
           cfg.method, "ppoc, or a name starting with ppoc (e.g. ppoc_4options)")
    validate_run_keys(cfg)
