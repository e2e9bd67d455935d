"""Structured configs (dataclasses) for the recipes, with range checks that run before any work.

Each hyperparameter lives once, here, with the paper's value as its default (Table 2 for DDPG, Table 3 per task
in ``conf/task/*.yaml``). Hydra rejects wrong types and unknown keys; :func:`validate` rejects values out of range,
naming the key, the value and what is allowed.

A task is one of the paper's five (:data:`TASK_NAMES`, ``task.env`` null) or a user's own env (``task.env`` set,
``conf/task/custom.yaml``): a gymnasium id or a node with ``_target_`` that Hydra instantiates into a TorchRL
``EnvBase`` or a ``gymnasium.Env``, with ``task.goal`` (a node with ``_target_`` giving the goal test), and
optionally ``task.features``, ``task.starts``, ``task.start_samples`` and ``task.observation_key``.
:func:`validate` checks their form; what needs the env itself (the observation's size and dtype, the goal test's
output, the action's bounds) is checked when the env is built, before any training
(:func:`torchrl_dsc.tasks.make_task_envs`), with the same kind of message.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from omegaconf import MISSING

__all__ = [
    "AgentConfig",
    "ConfigError",
    "DSCConfig",
    "LoggerConfig",
    "OptionsConfig",
    "PolicyOverOptionsConfig",
    "RunConfig",
    "TASK_NAMES",
    "TaskConfig",
    "register_configs",
    "validate",
    "validate_run_keys",
]


class ConfigError(ValueError):
    """A config value out of range: ``key``, ``value`` and what is allowed."""

    def __init__(self, key: str, value: Any, allowed: str) -> None:
        self.key, self.value, self.allowed = key, value, allowed
        super().__init__(f"invalid config value {key}={value!r}: {allowed}")


@dataclass
class TaskConfig:
    """One task and its DSC settings (paper Table 1 and Table 3)."""

    name: str = MISSING  # point_maze | four_rooms_key | point_e_maze | reacher | ant_maze
    max_episode_steps: int = 1000  # Table 1
    gestation_period: int = 5  # N, Table 3
    initiation_period: int = 1  # Table 3 (episodes)
    buffer_length: int = 20  # K, Table 3
    option_timeout: int = 100  # T, Table 3
    branching_factor: int = 1  # B, section 3.4 (E-Maze: 2)
    dense_reward: bool = False  # appendix A.6
    uniform_start_episodes: int = 0  # appendix A.3: Ant-Maze samples its start uniformly for 30 episodes
    # maze tasks: a layout name (four_rooms_large, ...: torchrl_dsc.envs.layout.LAYOUTS) or a maze as text, rows
    # joined by "|" or newlines
    layout: str | None = None
    cell_size: float | None = None  # the size of one cell: required with a layout text, overrides a name's default
    # reacher: target radius; the goal is the fingertip within target_size + 0.01 (the finger) of it. null: 0.05
    target_size: float | None = None
    # Your own env (conf/task/custom.yaml, README "Your own environment"); null for the five tasks.
    # A gymnasium id, or a node with _target_ returning a TorchRL EnvBase or a gymnasium.Env (Hydra instantiate)
    env: Any = None
    # the goal test 1_g: a node with _target_ returning obs [..., obs_dim] -> bool [...] (torchrl_dsc.envs.GoalBox,
    # GoalTest, ObservedGoalTest, or your function with _partial_: true)
    goal: Any = None
    features: list[int] | None = None  # observation indices the initiation classifiers see (null: all of them)
    # the start states chaining must cover: "reset" (null means it too) = observations of start_samples resets of
    # the env, or a list of observations; test rollouts start from the env's own reset either way
    starts: Any = None
    start_samples: int = 10
    observation_key: str = "observation"  # the env's observation entry (a vector; float64 is cast to float32)


@dataclass
class AgentConfig:
    """The DDPG of the global option and of every option (paper Table 2)."""

    algorithm: str = "ddpg"  # ddpg | td3
    buffer_size: int = 1_000_000
    batch_size: int = 64
    gamma: float = 0.99
    tau: float = 0.01
    hidden_sizes: list[int] = field(default_factory=lambda: [400, 300])
    actor_lr: float = 1e-4
    critic_lr: float = 1e-3
    critic_weight_decay: float = 0.0  # the original code used 1e-2; the paper does not list it
    # gaussian: a + N(0, eps_t) (section 4.1); ou: a + eps_t * OU process (the original code; exploration=original)
    noise_type: str = "gaussian"
    noise_sigma_init: float = 1.0  # eps_0 = 1 as the original's epsilon
    noise_sigma_end: float = 0.1
    noise_annealing_steps: int = 100_000  # linear, 1e-5 per step as the original; options anneal twice as fast
    ou_sigma: float = 0.2  # noise_type=ou: the original code's Ornstein-Uhlenbeck sigma, theta and dt
    ou_theta: float = 0.15
    ou_dt: float = 0.01
    policy_delay: int = 2  # TD3 only
    policy_noise: float = 0.2  # TD3 only: target policy smoothing noise (std)
    noise_clip: float = 0.5  # TD3 only: the smoothing noise is clipped to +-noise_clip
    # stacked: every option's update in one batched pass (StackedDDPG / StackedTD3); torchrl: TorchRL's DDPGLoss /
    # TD3Loss per option. Equal updates (TD3: TD3Loss draws both twin critics afresh, StackedTD3 keeps the critic)
    learner: str = "stacked"
    # rows each replay buffer stages before one TorchRL extend; sampling sees staged rows (StagedReplayBuffer), so
    # every value samples as the paper's per-step writes do: it only sets the cost
    buffer_write_interval: int = 64


@dataclass
class PolicyOverOptionsConfig:
    """The DQN over options (original code's settings; the paper gives none)."""

    hidden_sizes: list[int] = field(default_factory=lambda: [256, 128])
    lr: float = 1e-4
    tau: float = 0.01  # original code 1e-3: too slow for the values to propagate, see CHANGELOG 0.1
    batch_size: int = 64
    buffer_size: int = 1_000_000
    eps_init: float = 1.0
    eps_end: float = 0.05
    # epsilon anneals linearly over eps_annealing_steps units of eps_annealing_unit: "steps" (primitive steps,
    # whichever option runs) or "decisions" (option choices, the original code: there, with options of tens of steps,
    # epsilon was still 0.73 at Point-Maze episode 40)
    eps_annealing_steps: int = 50_000
    eps_annealing_unit: str = "steps"
    loss_function: str = "smooth_l1"
    learner: str = "plain"  # plain (the double DQN on plain tensors) | torchrl (DQNLoss); equal updates


@dataclass
class OptionsConfig:
    """Learned options: their rewards and initiation classifiers."""

    enabled: bool = True  # False: a flat agent (the global option only), the paper's DDPG baseline
    reward_type: str = "sparse"  # sparse | dense (appendix A.6)
    subgoal_reward: float = 0.0
    step_penalty: float = -1.0
    nu: float = 0.1  # OneClassSVM nu (original code)
    svm_gamma: str = "scale"  # "scale" or a positive number
    # 0/1 indicator features (has_key) are made decisive in the initiation classifiers, so the sets differ with and
    # without the key (paper Figure 2); the other features stay raw, as the original code. false: all raw
    separate_indicators: bool = True
    max_skills: int | None = None  # Figure 5 ablation only; None = as many as needed
    # gestation hits one episode (a trajectory, section 3.3's "N successful trajectories") may contribute, over all
    # pending options, as the original code's uo_episode_terminated; null: every hit counts (0.2.0 and before)
    hits_per_episode: int | None = 1
    intra_option_learning: bool = True  # appendix A.2, both levels
    # a new option's replay buffer starts with the global buffer's transitions inside its initiation set, relabelled
    # with its own reward (appendix A.2's intra-option learning applied at creation)
    warm_start_buffer: bool = False


@dataclass
class LoggerConfig:
    backend: str = "csv"  # csv | tensorboard | wandb | mlflow
    project: str = "torchrl-dsc"


@dataclass
class RunConfig:
    """The keys of a run that every recipe shares, with one name, default and meaning: the task, the logger, and how
    a run is seeded, tested, checkpointed and shown. :class:`DSCConfig` and the HAC and PPOC configs extend it, and
    :func:`validate_run_keys` checks these keys for all of them.

    Examples:
        >>> from torchrl_dsc.baselines import HACRunConfig
        >>> from torchrl_dsc.baselines.ppoc import PPOCConfig
        >>> all(issubclass(c, RunConfig) for c in (DSCConfig, HACRunConfig, PPOCConfig))
        True
    """

    task: TaskConfig = field(default_factory=TaskConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    method: str = "dsc"  # the name logs and comparisons group runs by
    seed: int = 0
    device: str = "cpu"
    episodes: int = 300  # training episodes
    eval_interval: int = 1  # test rollouts after every this many training episodes (0: never)
    eval_rollouts: int = 1  # test rollouts per start state
    success_window: int = 10  # episodes-to-0.8 uses the mean eval success of the last this many evaluations
    checkpoint_interval: int = 25  # episodes (0: only at the end)
    checkpoint_minutes: float = 10.0  # also a checkpoint at the first episode end this long after the last (0: never)
    resume: str = "none"  # none | auto | <path to a checkpoint>
    overwrite: bool = False  # true: a used run directory is emptied and started afresh (else it is refused)
    plots: bool = True  # the run's figures into run_dir/plots at the end
    svg: bool = False
    progress: bool = True
    num_threads: int = 0  # torch threads (0: torch's default)


@dataclass
class DSCConfig(RunConfig):
    agent: AgentConfig = field(default_factory=AgentConfig)
    policy_over_options: PolicyOverOptionsConfig = field(default_factory=PolicyOverOptionsConfig)
    options: OptionsConfig = field(default_factory=OptionsConfig)
    method: str = "dsc"  # a name for logs and comparisons: dsc | ddpg | td3
    # a test rollout whose classifier features stay unchanged this many steps, over a repeated option choice, is a
    # dead-lock and ends as a failure, its remaining steps charged the last reward (torchrl_dsc.evaluation); 0: never
    eval_stall_steps: int = 50
    # inside a stall, test rollouts do not choose an option already tried there while another is admissible
    eval_no_repeat: bool = True
    save_replay_buffers: bool = True
    plot_interval: int = 0  # episodes between figure updates (0: only at the end)


#: The paper's five tasks (``+task=<name>``); ``+task=custom`` is a user's own env (``task.env``).
TASK_NAMES = ("point_maze", "four_rooms_key", "point_e_maze", "reacher", "ant_maze")

#: Keys that only a task.env of one's own reads, with their defaults (the five tasks define their own).
CUSTOM_ENV_KEYS = {"goal": None, "features": None, "starts": None, "start_samples": 10,
                   "observation_key": "observation"}
#: Keys that only the five tasks read, with their defaults (a user's env has its own reward and starts).
BUILTIN_TASK_KEYS = {"dense_reward": False, "uniform_start_episodes": 0, "layout": None, "cell_size": None,
                     "target_size": None}
_CHOOSE_TASK = f"choose a task with +task=<name>, one of {', '.join(TASK_NAMES)}, or +task=custom for your own env"


def register_configs() -> None:
    """Register the schema in Hydra's ConfigStore as ``dsc_schema``."""
    from hydra.core.config_store import ConfigStore

    cs = ConfigStore.instance()
    cs.store(name="dsc_schema", node=DSCConfig)


def _check(cond: bool, key: str, value: Any, allowed: str) -> None:
    if not cond:
        raise ConfigError(key, value, allowed)


def validate(cfg: Any) -> None:
    """Check every value's range; raises :class:`ConfigError` naming the first bad key."""
    from omegaconf import OmegaConf

    if OmegaConf.is_config(cfg) and (OmegaConf.is_missing(cfg, "task") or OmegaConf.is_missing(cfg.task, "name")):
        raise ConfigError("task", "???", _CHOOSE_TASK)
    t = cfg.task
    validate_task_kind(t)
    _check(t.max_episode_steps >= 1, "task.max_episode_steps", t.max_episode_steps, "an integer >= 1")
    _check(t.gestation_period >= 1, "task.gestation_period", t.gestation_period, "an integer >= 1")
    _check(t.initiation_period >= 0, "task.initiation_period", t.initiation_period, "an integer >= 0")
    _check(t.buffer_length >= 1, "task.buffer_length", t.buffer_length, "an integer >= 1")
    _check(t.option_timeout >= 1, "task.option_timeout", t.option_timeout, "an integer >= 1")
    _check(t.branching_factor >= 1, "task.branching_factor", t.branching_factor, "an integer >= 1")
    _check(t.uniform_start_episodes >= 0, "task.uniform_start_episodes", t.uniform_start_episodes, "an integer >= 0")
    _check(t.cell_size is None or t.cell_size > 0, "task.cell_size", t.cell_size, "null or a number > 0")
    _check(t.target_size is None or t.target_size > 0, "task.target_size", t.target_size, "null or a number > 0")
    _check(t.target_size is None or t.name == "reacher", "task.target_size", t.target_size,
           "null unless task.name=reacher (only the reacher has a target size)")
    if t.layout is not None:
        from torchrl_dsc.envs.layout import LAYOUTS

        is_text = "|" in t.layout or "\n" in t.layout.strip()
        _check(is_text or t.layout in LAYOUTS, "task.layout", t.layout,
               f"a layout name ({', '.join(sorted(LAYOUTS))}) or a maze as text with rows joined by '|'")
        _check(not is_text or t.cell_size is not None, "task.cell_size", t.cell_size,
               "a number > 0 when task.layout is a maze text")
    a = cfg.agent
    _check(a.algorithm in ("ddpg", "td3"), "agent.algorithm", a.algorithm, "ddpg or td3")
    _check(a.learner in ("stacked", "torchrl"), "agent.learner", a.learner, "stacked or torchrl")
    _check(a.buffer_size >= 1, "agent.buffer_size", a.buffer_size, "an integer >= 1")
    _check(a.batch_size >= 1, "agent.batch_size", a.batch_size, "an integer >= 1")
    _check(a.buffer_write_interval >= 1, "agent.buffer_write_interval", a.buffer_write_interval, "an integer >= 1")
    _check(0.0 <= a.gamma <= 1.0, "agent.gamma", a.gamma, "a number in [0, 1]")
    _check(0.0 < a.tau <= 1.0, "agent.tau", a.tau, "a number in (0, 1]")
    _check(len(a.hidden_sizes) >= 1 and all(h >= 1 for h in a.hidden_sizes), "agent.hidden_sizes",
           list(a.hidden_sizes), "a non-empty list of integers >= 1")
    _check(a.actor_lr > 0, "agent.actor_lr", a.actor_lr, "a number > 0")
    _check(a.critic_lr > 0, "agent.critic_lr", a.critic_lr, "a number > 0")
    _check(a.critic_weight_decay >= 0, "agent.critic_weight_decay", a.critic_weight_decay, "a number >= 0")
    _check(a.noise_type in ("gaussian", "ou"), "agent.noise_type", a.noise_type, "gaussian or ou")
    _check(a.ou_sigma >= 0, "agent.ou_sigma", a.ou_sigma, "a number >= 0")
    _check(a.ou_theta >= 0, "agent.ou_theta", a.ou_theta, "a number >= 0")
    _check(a.ou_dt > 0, "agent.ou_dt", a.ou_dt, "a number > 0")
    _check(a.noise_sigma_init >= 0, "agent.noise_sigma_init", a.noise_sigma_init, "a number >= 0")
    _check(a.noise_sigma_end >= 0, "agent.noise_sigma_end", a.noise_sigma_end, "a number >= 0")
    _check(a.noise_annealing_steps >= 1, "agent.noise_annealing_steps", a.noise_annealing_steps, "an integer >= 1")
    _check(a.policy_delay >= 1, "agent.policy_delay", a.policy_delay, "an integer >= 1")
    _check(a.policy_noise >= 0, "agent.policy_noise", a.policy_noise, "a number >= 0")
    _check(a.noise_clip >= 0, "agent.noise_clip", a.noise_clip, "a number >= 0")
    p = cfg.policy_over_options
    _check(len(p.hidden_sizes) >= 1 and all(h >= 1 for h in p.hidden_sizes), "policy_over_options.hidden_sizes",
           list(p.hidden_sizes), "a non-empty list of integers >= 1")
    _check(p.lr > 0, "policy_over_options.lr", p.lr, "a number > 0")
    _check(0.0 < p.tau <= 1.0, "policy_over_options.tau", p.tau, "a number in (0, 1]")
    _check(p.batch_size >= 1, "policy_over_options.batch_size", p.batch_size, "an integer >= 1")
    _check(p.buffer_size >= 1, "policy_over_options.buffer_size", p.buffer_size, "an integer >= 1")
    _check(0.0 <= p.eps_init <= 1.0, "policy_over_options.eps_init", p.eps_init, "a probability in [0, 1]")
    _check(0.0 <= p.eps_end <= 1.0, "policy_over_options.eps_end", p.eps_end, "a probability in [0, 1]")
    _check(p.eps_annealing_steps >= 1, "policy_over_options.eps_annealing_steps", p.eps_annealing_steps,
           "an integer >= 1")
    _check(p.eps_annealing_unit in ("steps", "decisions"), "policy_over_options.eps_annealing_unit",
           p.eps_annealing_unit, "steps or decisions")
    _check(p.loss_function in ("smooth_l1", "l2", "l1"), "policy_over_options.loss_function", p.loss_function,
           "smooth_l1, l2 or l1")
    _check(p.learner in ("plain", "torchrl"), "policy_over_options.learner", p.learner, "plain or torchrl")
    o = cfg.options
    _check(o.reward_type in ("sparse", "dense"), "options.reward_type", o.reward_type, "sparse or dense")
    _check(0.0 < o.nu <= 1.0, "options.nu", o.nu, "a number in (0, 1]")
    _check(o.svm_gamma == "scale" or _positive_float(o.svm_gamma), "options.svm_gamma", o.svm_gamma,
           "'scale' or a positive number")
    _check(o.max_skills is None or o.max_skills >= 0, "options.max_skills", o.max_skills, "null or an integer >= 0")
    _check(o.hits_per_episode is None or o.hits_per_episode >= 1, "options.hits_per_episode", o.hits_per_episode,
           "null or an integer >= 1")
    _check(cfg.method in ("dsc", "ddpg", "td3"), "method", cfg.method, "dsc, ddpg or td3")
    validate_run_keys(cfg)
    _check(cfg.eval_stall_steps >= 0, "eval_stall_steps", cfg.eval_stall_steps, "an integer >= 0 (0: no rule)")
    _check(cfg.plot_interval >= 0, "plot_interval", cfg.plot_interval, "an integer >= 0")


def validate_run_keys(cfg: Any) -> None:
    """Check the :class:`RunConfig` keys outside ``task`` and ``method`` (each recipe checks those its own way);
    raises :class:`ConfigError` naming the first bad key.

    Examples:
        >>> from omegaconf import OmegaConf
        >>> cfg = OmegaConf.structured(RunConfig(task=TaskConfig(name="point_maze")))
        >>> validate_run_keys(cfg)
        >>> cfg.episodes = 0
        >>> validate_run_keys(cfg)
        Traceback (most recent call last):
        ...
        torchrl_dsc.config.ConfigError: invalid config value episodes=0: an integer >= 1
    """
    import torch

    _check(cfg.episodes >= 1, "episodes", cfg.episodes, "an integer >= 1")
    _check(cfg.eval_interval >= 0, "eval_interval", cfg.eval_interval, "an integer >= 0")
    _check(cfg.eval_rollouts >= 1, "eval_rollouts", cfg.eval_rollouts, "an integer >= 1")
    _check(cfg.success_window >= 1, "success_window", cfg.success_window, "an integer >= 1")
    _check(cfg.checkpoint_interval >= 0, "checkpoint_interval", cfg.checkpoint_interval, "an integer >= 0")
    _check(cfg.checkpoint_minutes >= 0, "checkpoint_minutes", cfg.checkpoint_minutes,
           "a number >= 0 (0: no checkpoints by time)")
    _check(cfg.num_threads >= 0, "num_threads", cfg.num_threads, "an integer >= 0")
    _check(cfg.logger.backend in ("csv", "tensorboard", "wandb", "mlflow"), "logger.backend", cfg.logger.backend,
           "csv, tensorboard, wandb or mlflow")
    _check(isinstance(cfg.resume, str) and len(cfg.resume) > 0, "resume", cfg.resume,
           "none, auto or the path of a checkpoint file")
    _check_device(cfg.device, torch)


def validate_task_kind(t: Any) -> None:
    """The checks that tell the five tasks from a user's own env (``task.env``) and the form of the latter's keys;
    raises :class:`ConfigError` naming the key.

    Examples:
        >>> from omegaconf import OmegaConf
        >>> t = OmegaConf.structured(TaskConfig(name="mountain_car", env="MountainCarContinuous-v0"))
        >>> validate_task_kind(t)
        Traceback (most recent call last):
        ...
        torchrl_dsc.config.ConfigError: invalid config value task.goal=None: the goal test of your env: a node ...
        >>> t.goal = {"_target_": "torchrl_dsc.envs.GoalBox", "indices": [0], "low": [0.45]}
        >>> validate_task_kind(t)
    """
    from omegaconf import OmegaConf

    def value(key: str) -> Any:
        node = t.get(key, None)
        return OmegaConf.to_container(node) if OmegaConf.is_config(node) else node

    env = value("env")
    if env is None:
        _check(t.name in TASK_NAMES, "task.name", t.name,
               f"one of {', '.join(TASK_NAMES)}, or set task.env to train on your own env (+task=custom)")
        for key, default in CUSTOM_ENV_KEYS.items():
            _check(value(key) == default, f"task.{key}", value(key),
                   f"{default!r} (the default) for the built-in task {t.name}: task.{key} is read only with task.env, "
                   "your own env (+task=custom)")
        return
    _check(isinstance(t.name, str) and t.name.replace("_", "").isalnum() and t.name not in TASK_NAMES, "task.name",
           t.name, f"a name for your env made of letters, digits and '_' (it names the run directory), other than the "
           f"built-in tasks' ({', '.join(TASK_NAMES)})")
    _check((isinstance(env, str) and env.strip() != "") or (isinstance(env, dict) and "_target_" in env), "task.env",
           env, "a gymnasium id (task.env=MountainCarContinuous-v0) or a node with _target_ returning a TorchRL "
           "EnvBase or a gymnasium.Env (task.env={_target_:torchrl.envs.GymEnv,env_name:...})")
    goal = value("goal")
    _check(isinstance(goal, dict) and "_target_" in goal, "task.goal", goal,
           "the goal test of your env: a node with _target_ returning obs -> bool, e.g. "
           "task.goal={_target_:torchrl_dsc.envs.GoalBox,indices:[0],low:[0.45]}")
    features = value("features")
    _check(features is None or (len(features) >= 1 and len(set(features)) == len(features)
                                and all(isinstance(i, int) and i >= 0 for i in features)),
           "task.features", features, "null (every observation entry) or a non-empty list of distinct indices >= 0")
    starts = value("starts")
    _check(starts is None or starts == "reset" or _is_observation_list(starts), "task.starts", starts,
           "reset (the observations of task.start_samples resets of your env) or a non-empty list of start "
           "observations, e.g. [[-0.5,0.0]]")
    _check(t.start_samples >= 1, "task.start_samples", t.start_samples, "an integer >= 1")
    _check(isinstance(t.observation_key, str) and t.observation_key != "", "task.observation_key",
           t.observation_key, "the name of your env's observation entry (default observation)")
    for key, default in BUILTIN_TASK_KEYS.items():
        _check(value(key) == default, f"task.{key}", value(key),
               f"{default!r} (the default) with task.env: it applies to the built-in tasks only (your env defines "
               "its own reward and starts)")


def _is_observation_list(value: Any) -> bool:
    return (isinstance(value, list) and len(value) >= 1 and all(
        isinstance(row, list) and len(row) >= 1 and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                        for v in row) for row in value))


def _positive_float(text: str) -> bool:
    try:
        return float(text) > 0
    except (TypeError, ValueError):
        return False


def _check_device(device: str, torch) -> None:
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as err:
        raise ConfigError("device", device, "a torch device such as cpu, cuda or cuda:0") from err
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise ConfigError("device", device, "cpu (no CUDA device is available on this machine)")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise ConfigError("device", device, f"cuda:0 .. cuda:{torch.cuda.device_count() - 1}")
    elif dev.type == "mps":
        if not (getattr(torch.backends, "mps", None) and torch.backends.mps.is_available()):
            raise ConfigError("device", device, "cpu (MPS is not available on this machine)")
    elif dev.type != "cpu":
        raise ConfigError("device", device, "cpu, cuda[:N] or mps")
