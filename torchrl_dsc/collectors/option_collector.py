"""OptionCollector: executes options in a TorchRL env and emits primitive and SMDP transitions."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import NamedTuple

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.collectors import BaseCollector
from torchrl.envs import EnvBase

from torchrl_dsc.envs.base import GoalTest
from torchrl_dsc.envs.torchrl_env import TaskEnv
from torchrl_dsc.modules.initiation import InitiationClassifier
from torchrl_dsc.modules.networks import has_hooks, hooks_probe, mlp_layers
from torchrl_dsc.modules.option import Option, OptionPhase
from torchrl_dsc.modules.option_set import OptionSet
from torchrl_dsc.modules.policy_over_options import PolicyOverOptions

__all__ = ["GaussianNoise", "OUNoise", "OptionCollector"]


class GaussianNoise:
    """Per-option additive Gaussian exploration noise ``a = pi_o(s) + N(0, sigma_t)`` (paper section 4.1).

    The global option's ``sigma_t`` anneals linearly from ``sigma_init`` to ``sigma_end`` over ``annealing_steps`` of
    its own steps. A learned option starts at the global option's sigma of the moment it joins
    (:meth:`start_option`, as the original code started each option's epsilon at the global agent's) and anneals at
    twice the global rate towards ``sigma_end`` (the original decays the global epsilon by 1e-5 per step and the
    options' by 2e-5).

    Examples:
        >>> noise = GaussianNoise(1.0, 0.1, annealing_steps=100)
        >>> noise.step(0, 50)
        >>> noise.start_option(1)  # joins at the global option's current sigma
        >>> round(noise.sigma(0), 3), round(noise.sigma(1), 3)
        (0.55, 0.55)
        >>> noise.step(1, 10)
        >>> round(noise.sigma(1), 3)  # twice the global rate: 0.018 per step
        0.37
    """

    def __init__(self, sigma_init: float = 1.0, sigma_end: float = 0.1, annealing_steps: int = 100_000) -> None:
        if sigma_init < 0 or sigma_end < 0:
            raise ValueError(f"GaussianNoise: sigmas must be >= 0, got {sigma_init}, {sigma_end}")
        if annealing_steps < 1:
            raise ValueError(f"GaussianNoise: annealing_steps must be >= 1, got {annealing_steps}")
        self.sigma_init, self.sigma_end = float(sigma_init), float(sigma_end)
        self.annealing_steps = int(annealing_steps)
        self._steps = [0]  # per option (Python ints: read at every step)
        self._start = [self.sigma_init]  # each option's sigma at its first step

    @property
    def steps(self) -> torch.Tensor:
        """Steps taken by each option so far, ``[n_options]`` int64 (a new tensor: assign ``steps`` to change
        them)."""
        return torch.tensor(self._steps, dtype=torch.long)

    @steps.setter
    def steps(self, value: torch.Tensor) -> None:
        self._steps = [int(v) for v in torch.as_tensor(value).reshape(-1).tolist()]
        self._grow(len(self._steps))

    def _grow(self, n: int) -> None:
        if len(self._steps) < n:
            self._steps.extend([0] * (n - len(self._steps)))
        if len(self._start) < n:
            self._start.extend([self.sigma_init] * (n - len(self._start)))

    def start_option(self, option: int, sigma: float | None = None) -> None:
        """Make ``option`` start from ``sigma`` (default: the global option's current sigma), with no steps taken."""
        self._grow(option + 1)
        self._start[option] = self.sigma(0) if sigma is None else float(sigma)
        self._steps[option] = 0

    def sigma(self, option: int) -> float:
        self._grow(option + 1)
        return self._sigma_at(option, self._steps[option])

    def _sigma_at(self, option: int, steps: int) -> float:
        horizon = self.annealing_steps if option == 0 else max(1, self.annealing_steps // 2)
        start, end = self._start[option], self.sigma_end
        value = start + (end - self.sigma_init) * (steps / horizon)  # the global option's rate, from its start
        return max(value, end) if start >= end else min(value, end)

    def step(self, option: int, n: int = 1) -> None:
        self._grow(option + 1)
        self._steps[option] += int(n)

    def _sigma_and_step(self, option: int, n: int) -> float:
        """``sigma(option)`` then ``step(option, n)`` (the collector's call at every step), in one call; where a
        subclass or the object itself overrides either, they are called."""
        if (type(self).sigma is not GaussianNoise.sigma or type(self).step is not GaussianNoise.step
                or "sigma" in self.__dict__ or "step" in self.__dict__):
            return _sigma_then_step(self, option, n)
        self._grow(option + 1)
        steps = self._steps
        done = steps[option]
        steps[option] = done + n
        return self._sigma_at(option, done)

    def __setstate__(self, state: dict) -> None:
        if "steps" in state:  # pickled before the counts were Python ints
            state = dict(state)
            state["_steps"] = [int(v) for v in state.pop("steps").reshape(-1).tolist()]
        self.__dict__.update(state)
        if "_start" not in self.__dict__:
            self._start = [self.sigma_init] * len(self._steps)

    def state_dict(self) -> dict:
        return {"steps": self.steps, "start": torch.tensor(self._start, dtype=torch.float64)}

    def load_state_dict(self, state: dict) -> None:
        self.steps = state["steps"]
        start = state.get("start")  # absent in checkpoints written before options inherited the global sigma
        self._start = ([self.sigma_init] * len(self._steps) if start is None
                       else [float(v) for v in torch.as_tensor(start).reshape(-1).tolist()])
        self._grow(len(self._steps))


class OUNoise(GaussianNoise):
    """The original code's exploration: ``a = pi_o(s) + eps_t * x_t`` with ``x_t`` an Ornstein-Uhlenbeck process per
    option, ``x <- x + theta (0 - x) dt + ou_sigma sqrt(dt) N(0, 1)`` (sigma 0.2, theta 0.15, dt 0.01, never
    reset), and ``eps_t`` the :class:`GaussianNoise` schedule (the original: 1.0 decaying linearly to 0 by 1e-5 per
    step for the global agent, 2e-5 for options, a new option starting at the global agent's epsilon).

    Examples:
        >>> import torch
        >>> noise = OUNoise(1.0, 0.0, annealing_steps=100_000)
        >>> _ = torch.manual_seed(0)
        >>> a = noise.perturb(0, torch.zeros(1, 2))
        >>> a.shape, bool((a.abs() < 0.1).all())  # a process starting at 0 moves by about ou_sigma sqrt(dt)
        (torch.Size([1, 2]), True)
    """

    def __init__(self, sigma_init: float = 1.0, sigma_end: float = 0.0, annealing_steps: int = 100_000,
                 ou_sigma: float = 0.2, ou_theta: float = 0.15, ou_dt: float = 0.01) -> None:
        super().__init__(sigma_init, sigma_end, annealing_steps)
        if ou_sigma < 0 or ou_theta < 0 or ou_dt <= 0:
            raise ValueError(f"OUNoise: ou_sigma, ou_theta must be >= 0 and ou_dt > 0, got {ou_sigma}, {ou_theta}, "
                             f"{ou_dt}")
        self.ou_sigma, self.ou_theta, self.ou_dt = float(ou_sigma), float(ou_theta), float(ou_dt)
        self._x: dict[int, torch.Tensor] = {}  # each option's process, [n, action_dim]

    def perturb(self, option: int, a: torch.Tensor) -> torch.Tensor:
        """``a + eps_option * x_option`` for actions ``a`` ``[n, action_dim]`` (unclamped); advances the process one
        step and the option's schedule by ``n`` steps."""
        eps = self._sigma_and_step(option, a.shape[0])
        x = self._x.get(option)
        if x is None or x.shape != a.shape:
            x = torch.zeros(a.shape, dtype=torch.float64)
        x = x - self.ou_theta * x * self.ou_dt + self.ou_sigma * self.ou_dt**0.5 * torch.randn(a.shape,
                                                                                            dtype=torch.float64)
        self._x[option] = x
        return a + (eps * x).to(a)

    def state_dict(self) -> dict:
        state = super().state_dict()
        state["ou_options"] = torch.tensor(sorted(self._x), dtype=torch.long)
        state["ou_state"] = [self._x[k] for k in sorted(self._x)]
        return state

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        keys = state.get("ou_options", torch.zeros(0, dtype=torch.long)).tolist()
        self._x = {int(k): torch.as_tensor(x, dtype=torch.float64) for k, x in zip(keys, state.get("ou_state", []))}


# What a plain TaskEnv's stepping goes through; one of them set on the env object itself (a patch, a compiled step,
# TorchRL's post-step hook) sends the collector through the public API, which calls it.
_STEP_ATTRIBUTES = frozenset({"_step", "step", "_reset", "reset", "maybe_reset", "step_and_maybe_reset", "_step_mdp",
                              "_step_proc_data", "_reset_proc_data", "_advance", "_make_next", "_stack_next",
                              "_compiled_step_and_maybe_reset", "_post_step_mdp_hooks"})


def _steps_directly(env) -> bool:
    """Whether the collector steps this single env through ``TaskEnv._advance`` / ``_reset``: a ``TaskEnv`` itself
    (not a subclass, not transformed), on the CPU, without type checks, with none of its stepping methods replaced
    on the object and no post-step hook."""
    return (type(env) is TaskEnv and not env.run_type_checks and env.device.type == "cpu"
            and env._post_step_mdp_hooks is None and not (env.__dict__.keys() & _STEP_ATTRIBUTES))


def _sigma_then_step(noise, option: int, n: int) -> float:
    """A noise object's sigma for ``option``'s next ``n`` actions, then its counts advanced."""
    sigma = noise.sigma(option)
    noise.step(option, n)
    return sigma


def _run_actor(option, obs: torch.Tensor, observation_key: str) -> torch.Tensor:
    """The option actor's action for ``obs``; a one-key ``TensorDictModule`` runs its network directly (the
    TensorDict wrapper costs more than a 400-300 forward pass on a CPU)."""
    actor = option.actor
    param = next(actor.parameters(), None)
    if param is not None and param.device != obs.device:  # networks on a GPU, env on the CPU
        obs = obs.to(param.device)
    if isinstance(actor, TensorDictModule) and list(actor.in_keys) == [observation_key] and len(actor.out_keys) == 1:
        return actor.module(obs)
    return actor(TensorDict({observation_key: obs}, [len(obs)])).get(option.action_key)


def _layers_fn(actor, observation_key: str):
    """``obs -> action`` calling the layers of a one-key ``TensorDictModule`` over a plain MLP
    (:func:`~torchrl_dsc.modules.networks.mlp_layers`) directly, or None for any other actor or one with hooks. The
    same operations as the modules' forward, so the same numbers; hooks added later make it run the modules."""
    if not isinstance(actor, TensorDictModule) or list(actor.in_keys) != [observation_key] or len(actor.out_keys) != 1:
        return None
    leaves = mlp_layers(actor.module)
    modules = list(actor.module.modules())
    if leaves is None or type(leaves[0]) is not nn.Linear or has_hooks(modules) or any(
            "weight" not in m._parameters for m in leaves if type(m) is nn.Linear):  # e.g. a parametrized weight
        return None
    hooked = hooks_probe(modules)
    # A Linear as its parameter dict, read at each call (StackedDDPG rebinds ``weight`` / ``bias`` in place of the
    # module's own), an activation as its function.
    layers = [(m._parameters, None) if type(m) is nn.Linear
              else (None, torch.relu if type(m) is nn.ReLU else torch.tanh) for m in leaves]
    first = leaves[0]._parameters
    linear = F.linear

    def forward(obs: torch.Tensor) -> torch.Tensor:
        weight = first.get("weight")
        if weight is None or hooked():  # (a parametrization registered later moves the weight out of the dict)
            return actor.module(obs if weight is None else obs.to(weight.device))
        x = obs if obs.device == weight.device else obs.to(weight.device)
        for params, act in layers:
            if act is not None:
                x = act(x)
                continue
            weight = params.get("weight")
            if weight is None:
                return actor.module(obs.to(x.device))
            x = linear(x, weight, params["bias"])
        return x

    return forward


def _goal(goal_test, row: torch.Tensor) -> bool:
    """The goal test of one observation ``[obs_dim]``: :meth:`GoalTest.hit` for a :class:`GoalTest`, else the test
    called on the tensor."""
    if isinstance(goal_test, GoalTest):
        return goal_test.hit(row.tolist(), row.dtype)
    return bool(goal_test(row))


def _unsqueeze(td: TensorDictBase, dim: int) -> TensorDict:
    """``td.unsqueeze(dim)`` as a new TensorDict of views, for the collector's plain TensorDicts (no lazy stacks,
    no names): it skips the per-entry checks that make ``TensorDict.unsqueeze`` cost ~4x more per step."""
    source = {key: _unsqueeze(value, dim) if isinstance(value, TensorDictBase) else value.unsqueeze(dim)
              for key, value in td.items()}
    batch_size = list(td.batch_size)
    batch_size.insert(dim, 1)
    return TensorDict._new_unsafe(source, batch_size=torch.Size(batch_size), device=td.device)


class _Execution(NamedTuple):
    """What a single env's steps of one option execution read (:meth:`OptionCollector._execution_of`)."""

    key: tuple  # (option index, whether the batch defers its masks)
    option: Option
    actor: nn.Module | None  # the option's actor module when looked up (a replaced one is seen)
    act: Callable  # the actor as a function of obs [1, obs_dim]
    parent: int | None
    member: tuple | None  # (bank, position) of the parent's classifier, for a numpy observation; or None


_NO_ROWS = torch.Size([0])
_SCALAR = torch.Size([])
_ONE = torch.Size([1])
_ONE_ONE = torch.Size([1, 1])


def _unsqueeze0(t: torch.Tensor) -> torch.Tensor:
    return t[None]


def _identity(t: torch.Tensor) -> torch.Tensor:
    return t


class OptionCollector(BaseCollector):
    """Runs Algorithm 1's option control loop in a (possibly batched) TorchRL env.

    At every step and for every env: if no option is executing, the policy over options picks one among the
    admissible options (Eq. 2, 3); while exploring, an option still in its initiation period is executed whenever
    it is admissible, so that its executions label successes and time-outs (section 3.3). The executing option's
    actor gives the action, plus :class:`GaussianNoise` while exploring. The option ends when its termination holds
    at the next state, after ``T`` steps, or when the episode ends. Each env runs its own option.

    Each yielded batch is a TensorDict with batch size ``[]`` holding:

    * ``"primitive"``, ``[n_envs, frames_per_batch]``: ``observation``, ``action``, ``option``, ``option_steps``
      (steps the option had run before this action), ``initiation`` (I_o(s) for every option, used to route the
      transition to every option whose initiation set holds s, appendix A.2), ``segment_observation`` (where the
      executing option started) and ``next`` with the env's entries plus ``initiation`` at s' and ``option_end``.
    * ``"smdp"``, ``[n_rows]``: for each option execution that ended in the batch, one row per visited state
      s_{t+i} (i = 0 .. tau-1): ``observation`` = s_{t+i}, ``option``, ``segment_offset`` = i,
      ``steps_to_next_obs`` = tau - i, ``("next", "reward")`` = sum_j gamma^j r_{t+i+j}, ``("next", "observation")``
      = s_{t+tau}, ``("next", "terminated")`` / ``"done"`` from the env, ``in_initiation`` = I_o(s_{t+i}),
      ``success`` (beta_o(s_{t+tau})), ``timed_out`` and ``segment_id``. Rows with offset 0 are the SMDP
      transitions of Eq. 4; rows with ``in_initiation`` are intra-option ones (appendix A.2).

    A single :class:`~torchrl_dsc.envs.TaskEnv` (itself, not a subclass or a ``TransformedEnv``; on the CPU; without
    type checks; with none of its stepping methods replaced on the object and no post-step hook) is stepped through
    its own ``_advance`` and ``_reset``, as TorchRL's ``SerialEnv`` steps its workers through ``_step`` and
    ``_reset``: the transitions of ``step_and_maybe_reset`` without its per-step wrapping, which costs several
    times the simulation. Any other env goes through ``step_and_maybe_reset``, so its transforms and hooks apply.

    Args:
        env: a TorchRL env with ``batch_size`` ``[]`` or ``[n_envs]``, an ``observation_key`` entry of the options'
            dtype (float32; a float64 one is refused at once, naming ``DoubleToFloat``), ``"reward"``, ``"done"``
            and ``"terminated"``; :func:`torchrl_dsc.envs.prepare_env` readies a gymnasium or TorchRL env.
        option_set, policy: the repertoire and the policy over options.
        frames_per_batch: primitive steps per env in each batch.
        total_frames: stop after this many frames over all envs (-1: never).
        gamma: discount used for the SMDP returns.
        noise: the exploration noise; ``explore=False`` turns off noise, epsilon and forced executions.
        smdp_transitions: whether batches carry the SMDP transitions (``"smdp"``); ``False`` skips their
            bookkeeping and ``"smdp"`` is then an empty TensorDict. Default: only when there is a ``policy`` (a
            flat agent, ``policy=None``, has no policy over options to learn from them). Test rollouts, which read
            the primitive steps only, pass ``False``.
        actor_stack: optional; an object whose ``act(observation, option)`` runs each row's option actor, such as
            the agent's :class:`~torchrl_dsc.objectives.StackedDDPG` (``DSCAgent.stacked``), which holds every
            option's actor as stacked weights. Batched envs (``[n_envs]``) then act in one batched call over the
            stacked weights, whatever options they run, instead of one call per option present; it is used while
            it holds as many options as ``option_set``. Its exploration noise is one draw for all rows, so the
            random stream differs from the per-option calls', and, like the stack's own updates, it runs the
            stacked weights, not the modules (module hooks are not called). A single env always calls its
            option's layers directly.

    Examples:
        >>> from torchrl_dsc.envs import make_env
        >>> from torchrl_dsc.modules import Option, OptionSet, PolicyOverOptions
        >>> env = make_env("point_maze", seed=0)
        >>> info = env.task_info
        >>> o_G = Option(0, obs_dim=info.obs_dim, action_dim=info.action_dim, goal_test=info.goal_test,
        ...              classifier_indices=info.classifier_indices, is_global=True)
        >>> options = OptionSet(o_G, option_kwargs={"time_budget": 100})
        >>> collector = OptionCollector(env, options, PolicyOverOptions(info.obs_dim), frames_per_batch=5,
        ...                             total_frames=10)
        >>> [tuple(b["primitive"].batch_size) for b in collector]
        [(1, 5), (1, 5)]
    """

    def __init__(
        self,
        env: EnvBase,
        option_set: OptionSet,
        policy: PolicyOverOptions | None,
        frames_per_batch: int,
        total_frames: int = -1,
        gamma: float = 0.99,
        noise: GaussianNoise | None = None,
        explore: bool = True,
        observation_key: str = "observation",
        reset_td: TensorDictBase | None = None,
        smdp_transitions: bool | None = None,
        actor_stack=None,
    ) -> None:
        super().__init__()
        if actor_stack is not None and not callable(getattr(actor_stack, "act", None)):
            raise TypeError(f"OptionCollector: actor_stack must have an act(observation, option) method (a "
                            f"StackedDDPG), got {type(actor_stack).__name__}")
        self.actor_stack = actor_stack
        if frames_per_batch < 1:
            raise ValueError(f"OptionCollector: frames_per_batch must be >= 1, got {frames_per_batch}")
        if env.batch_size.numel() > 1 and len(env.batch_size) != 1:
            raise ValueError(f"OptionCollector: env batch_size must be [] or [n_envs], got {env.batch_size}")
        self.env = env
        self.option_set = option_set
        self.policy = policy
        self.frames_per_batch = int(frames_per_batch)
        self.requested_frames_per_batch = self.frames_per_batch
        self.total_frames = int(total_frames)
        self.gamma = float(gamma)
        self.noise = noise if noise is not None else GaussianNoise()
        self.explore = bool(explore)
        self.observation_key = observation_key
        self.smdp_transitions = policy is not None if smdp_transitions is None else bool(smdp_transitions)
        self.n_envs = int(env.batch_size.numel()) if len(env.batch_size) else 1
        self._batched = len(env.batch_size) == 1
        self.frames = 0
        self._segment_counter = 0
        self._td: TensorDictBase | None = None
        self.reset_options: dict[str, torch.Tensor] = {}
        self._actor_fns: dict[int, tuple] = {}
        self._need_one = torch.ones(1, dtype=torch.bool)
        # a single env runs on Python scalars (_step_one_env); False forces the general path (tests compare them)
        self._one_env = not self._batched
        # A single plain TaskEnv is stepped through its own ``_advance`` / ``_reset`` (_env_step_one, decided again
        # at each batch: _steps_directly): EnvBase.step_and_maybe_reset's wrapping (shape checks, the "next" nesting,
        # step_mdp, the done check) costs ~6x the simulation step. _allow_direct = False: always the public API.
        self._allow_direct = True
        self._direct = False
        self._execution: _Execution | None = None  # (_execution_of)
        self._execution_key: tuple | None = None
        self.reset(reset_td)

    # ------------------------------------------------------------------ state
    def reset(self, reset_td: TensorDictBase | None = None) -> None:
        """Reset the envs and forget any executing option (starts new episodes)."""
        td = self.env.reset(reset_td.clone()) if reset_td is not None else self.env.reset()
        self._td = td  # the env's own root (batch size [] for a single env)
        self._root_obs = None  # (_advance_one_env's copy of the root's observation)
        n = self.n_envs
        obs = self._observation(td)
        self._check_observation(obs)
        self._option = torch.full((n,), -1, dtype=torch.long)
        self._option_steps = torch.zeros(n, dtype=torch.long)
        self._k, self._k_steps = -1, 0  # the single env's option and its steps (_step_one_env)
        self._segment_obs = obs.clone()
        self._segment: list[list[tuple[torch.Tensor, float]]] = [[] for _ in range(n)]
        self._init = self.option_set.initiation_mask(obs)
        self._term = self.option_set.termination_mask(obs, self._init)

    def _check_observation(self, obs: torch.Tensor) -> None:
        """Refuse observations the options' networks cannot read, naming the fix (rather than failing in a matmul
        at the first action)."""
        g = self.option_set.global_option
        param = next(g.actor.parameters(), None) if g.actor is not None else None
        if param is not None and obs.dtype != param.dtype:
            raise TypeError(
                f"OptionCollector: the env's {self.observation_key!r} is {obs.dtype} and the options' networks are "
                f"{param.dtype}: cast the observations, e.g. TransformedEnv(env, DoubleToFloat()) from torchrl.envs "
                "(gymnasium's observations are float64 by default; torchrl_dsc.envs.prepare_env does this)")
        if obs.ndim != 2 or obs.shape[-1] != g.obs_dim:
            raise ValueError(f"OptionCollector: the env's {self.observation_key!r} has shape {list(obs.shape[1:])} "
                             f"per env, the options expect a vector of obs_dim={g.obs_dim}")

    @property
    def current_observation(self) -> torch.Tensor:
        """The observation the next step acts on, ``[n_envs, obs_dim]``."""
        if self._root_obs is not None:
            return self._root_obs[1]
        return self._observation(self._td)

    def _observation(self, td: TensorDictBase) -> torch.Tensor:
        obs = td.get(self.observation_key)
        return obs if self._batched else obs.unsqueeze(0)

    def set_reset_options(self, **options: torch.Tensor | bool | int) -> None:
        """Entries written into the root tensordict so that the env's automatic resets see them.

        E.g. ``set_reset_options(uniform_start=True)`` for Ant-Maze's first episodes (appendix A.3); call with
        ``uniform_start=False`` to turn it off.
        """
        for key, value in options.items():
            self.reset_options[key] = torch.as_tensor(value)

    def _refresh_masks(self) -> None:
        # Options may have joined (or changed their classifier) since the last step; None: a batch that deferred
        # its masks did not finish.
        if self._init is None or self._init.shape[-1] != len(self.option_set) or self._stale:
            obs = self.current_observation
            self._init = self.option_set.initiation_mask(obs)
            self._term = self.option_set.termination_mask(obs, self._init)
            self._stale = False

    _stale = False

    def invalidate_masks(self) -> None:
        """Recompute the cached I_o / beta_o masks before the next step (call after a classifier changed)."""
        self._stale = True

    # ------------------------------------------------------------------ one step
    def _choose_options(self, obs: torch.Tensor, need: torch.Tensor) -> None:
        idx = need.nonzero().squeeze(-1)
        if self.policy is None:
            # A flat agent: the global option is the only option; there is nothing to choose (and no epsilon).
            if len(self.option_set) != 1:
                raise RuntimeError(f"OptionCollector: {len(self.option_set)} options but no policy over options")
            choice = torch.zeros(len(idx), dtype=torch.long)
        else:
            admissible = self._init[idx] & ~self._term[idx]
            admissible[:, 0] = True
            choice = self.policy.select(obs[idx], admissible, explore=self.explore).to(self._option.device)
            if self.explore:
                self.policy.step_exploration(len(idx))
                # Options in their initiation period run whenever admissible, to label successes and time-outs.
                for option in self.option_set.learned_options:
                    if option.phase == OptionPhase.INITIATION_PERIOD:
                        forced = admissible[:, option.index]
                        choice = torch.where(forced, option.index, choice)
        self._option[idx] = choice
        self._option_steps[idx] = 0
        self._segment_obs[idx] = obs[idx]
        for e in idx.tolist():
            self._segment[e] = []

    def _choose_one(self, obs: torch.Tensor) -> int | None:
        """:meth:`_choose_options` for the single env on Python values (:meth:`PolicyOverOptions.select_row`): the
        same choice, random draws, epsilon and forced options in their initiation period. None where it does not
        apply (masks or the policy's network off the CPU): use :meth:`_choose_options`."""
        init, term = self._init, self._term
        if not (init.is_cpu and term.is_cpu):
            return None
        admissible = init.numpy()[0] & ~term.numpy()[0]
        admissible[0] = True
        choice = self.policy.select_row(obs, admissible, explore=self.explore)
        if choice is None:
            return None
        if self.explore:
            self.policy.step_exploration(1)
            # Options in their initiation period run whenever admissible, to label successes and time-outs.
            for option in self.option_set.learned_options:
                if option.phase == OptionPhase.INITIATION_PERIOD and admissible[option.index]:
                    choice = option.index
        self._option[0] = choice
        self._option_steps[0] = 0
        return choice

    def _option_action(self, k: int, obs: torch.Tensor) -> torch.Tensor:
        """Option ``k``'s action for ``obs`` ``[n, obs_dim]``, with its exploration noise while exploring."""
        return self._noisy_action(k, _run_actor(self.option_set[k], obs, self.observation_key), obs)

    @torch.no_grad()
    def _act(self, obs: torch.Tensor) -> torch.Tensor:
        if self.n_envs == 1:  # one env, one option: no grouping
            return self._option_action(int(self._option[0]), obs)
        if self.actor_stack is not None and len(self.actor_stack) == len(self.option_set):
            return self._stacked_action(obs)
        action = torch.empty(self.n_envs, self.option_set.global_option.action_dim, dtype=obs.dtype)
        for k in self._option.unique().tolist():
            rows = (self._option == k).nonzero().squeeze(-1)
            action[rows] = self._option_action(k, obs[rows])
        return action

    def _stacked_action(self, obs: torch.Tensor) -> torch.Tensor:
        """Every env's action in one ``actor_stack.act`` call, then one noise draw for all rows (each row with its
        option's sigma; the counts advance as in :meth:`_option_action`)."""
        option = self._option
        a = self.actor_stack.act(obs, option)
        if self.explore and isinstance(self.noise, OUNoise):
            out = a.clone()
            for k in sorted(set(option.tolist())):
                rows = option == k
                out[rows] = self.noise.perturb(k, a[rows])
            a = out
        elif self.explore:
            ks = option.tolist()
            sigmas = [self.noise.sigma(k) for k in ks]
            for k in sorted(set(ks)):
                self.noise.step(k, ks.count(k))
            if any(sigma > 0 for sigma in sigmas):
                a = a + torch.tensor(sigmas, dtype=a.dtype, device=a.device).unsqueeze(-1) * torch.randn_like(a)
        return a.clamp(-1.0, 1.0).to(obs)

    def _step(self, reset: bool = True) -> tuple[TensorDictBase, list[TensorDictBase]]:
        """One step of every env: the primitive transitions ``[n_envs]`` and the SMDP rows of the executions that
        ended (``reset=False``: no automatic reset, for test rollouts that stop at the episode's end)."""
        if self._one_env:
            self._begin_batch()
            return self._step_one_env(1, reset)
        return self._step_envs(reset)

    def _env_step(self, td: TensorDictBase, reset: bool) -> tuple[TensorDictBase, TensorDictBase]:
        """The env's step of ``td``: ``(out, root of the next step)``, with automatic resets unless ``reset=False``."""
        if reset:
            return self.env.step_and_maybe_reset(td)
        out = self.env.step(td)
        return out, self.env._step_mdp(out) if hasattr(self.env, "_step_mdp") else out.get("next").clone()

    def _step_envs(self, reset: bool = True) -> tuple[TensorDictBase, list[TensorDictBase]]:
        self._refresh_masks()
        td = self._td
        if self._root_obs is not None:  # the one-env path ran before and keeps the observation itself
            td.set(self.observation_key, self._root_obs[0])
        for key, value in self.reset_options.items():
            td.set(key, value.expand(td.batch_size).clone())
        obs = self._observation(td)
        need = self._option < 0
        if need.any():
            self._choose_options(obs, need)
        action = self._act(obs)
        td.set(self.option_set.global_option.action_key, action if self._batched else action[0])
        out, next_root = self._env_step(td, reset)
        nxt = out.get("next")
        # A single env's tensors get their env dimension here, once (TensorDict.unsqueeze costs ~4x more).
        nxt = _unsqueeze(nxt, 0) if not self._batched else nxt.clone(False)
        next_obs = nxt.get(self.observation_key)
        next_init = self.option_set.initiation_mask(next_obs)
        next_term = self.option_set.termination_mask(next_obs, next_init)
        rows = torch.arange(self.n_envs)
        option = self._option.clone()
        option_steps = self._option_steps.clone()
        beta = next_term[rows, option]
        done = nxt.get("done").reshape(self.n_envs)
        terminated = nxt.get("terminated").reshape(self.n_envs)
        reward = nxt.get("reward").reshape(self.n_envs)
        budgets = torch.tensor([self.option_set[k].time_budget for k in option.tolist()])
        steps_after = option_steps + 1
        end = beta | (steps_after >= budgets) | done

        primitive = TensorDict._new_unsafe(  # every entry is the collector's own, [n_envs, ...]: no checks needed
            {
                self.observation_key: obs,
                "action": action,
                "option": option,
                "option_steps": option_steps,
                "initiation": self._init,
                "segment_observation": self._segment_obs.clone(),
                "next": nxt.update({"initiation": next_init, "option_end": end}),
            },
            batch_size=torch.Size([self.n_envs]),
            device=nxt.device,
        )
        # SMDP bookkeeping.
        smdp_rows: list[TensorDictBase] = []
        if self.smdp_transitions:
            for e in range(self.n_envs):
                self._segment[e].append((obs[e], float(reward[e])))
            for e in end.nonzero().squeeze(-1).tolist():
                smdp_rows.append(
                    self._segment_rows(e, int(option[e]), next_obs[e], bool(terminated[e]), bool(done[e]),
                                       bool(beta[e]), bool(not beta[e] and steps_after[e] >= budgets[e]))
                )
        self._option[end] = -1
        self._option_steps = torch.where(end, 0, steps_after)
        # Advance: the root of the next step (reset where an episode ended).
        self._td = next_root
        self._root_obs = None
        reset_rows = done.nonzero().squeeze(-1) if reset else done.new_zeros(0).long()
        if len(reset_rows):
            fresh = self._observation(next_root)[reset_rows]
            next_init = next_init.clone()
            next_term = next_term.clone()
            next_init[reset_rows] = self.option_set.initiation_mask(fresh)
            next_term[reset_rows] = self.option_set.termination_mask(fresh, next_init[reset_rows])
        self._init, self._term = next_init, next_term
        self.frames += self.n_envs
        return primitive, smdp_rows

    # ------------------------------------------------------------------ one step of one env (the trainer's case)
    def _execution_of(self, k: int, hierarchical: bool, defer: bool) -> _Execution:
        """What each step of the single env's execution of option ``k`` reads, looked up at its first step
        (``self._execution``; :meth:`_begin_batch` drops it when the option set is replaced, options join, a
        classifier changes or the stepping changes, and a step when the option's actor was replaced), as an
        :class:`_Execution`. For a batch whose masks are deferred and a directly stepped
        :class:`~torchrl_dsc.envs.TaskEnv`, ``member`` is where the parent's column lies in the option set's bank
        (:meth:`OptionSet._column`), tested on the simulation's numpy observation as
        :meth:`OptionSet.in_initiation` tests it, bit for bit; None: ask :meth:`OptionSet.in_initiation`, or (not
        deferred) read the step's full mask."""
        option_set = self.option_set
        option = option_set[k]
        parent = option_set.parent_indices()[k] if hierarchical else None
        member = None
        if parent is not None and defer and self._direct:  # (without defer, the full mask is computed anyway)
            found = option_set._column(parent)
            if isinstance(found, tuple) and found[0]._row is not None:
                member = found
        return _Execution((k, defer), option, option.actor, self._actor_fn(k), parent, member)

    def _begin_batch(self) -> None:
        # A single env's batch: how its env is stepped (decided at each batch); what _execution_of looked up is
        # kept while the options, their classifiers and the stepping stay (an actor is compared at each step).
        direct = self._direct = self._allow_direct and _steps_directly(self.env)
        key = (self.option_set, direct, len(self.option_set), InitiationClassifier.changes)
        if key != self._execution_key:
            self._execution, self._execution_key = None, key

    def _actor_fn(self, k: int):
        """Option ``k``'s actor as a function of ``obs [n, obs_dim]``: its ``Linear, ReLU, ..., Linear[, Tanh]``
        layers called directly (``F.linear``: the numbers of ``nn.Sequential``, without its per-module call cost,
        ~70 us of a 400-300 forward on a CPU), else the module itself. Cached per option; the layers are read at
        each call, so rebinding their parameters (a :class:`~torchrl_dsc.objectives.StackedDDPG` growing) is seen."""
        option = self.option_set[k]
        cached = self._actor_fns.get(k)
        if cached is not None and cached[0] is option.actor:
            return cached[1]
        fn = _layers_fn(option.actor, self.observation_key)
        if fn is None:
            def fn(obs, option=option):
                return _run_actor(option, obs, self.observation_key)
        self._actor_fns[k] = (option.actor, fn)
        return fn

    def _advance_one_env(self, reset: bool = True, defer: bool = False) -> tuple:
        """One step of a single env (batch size ``[]``) on Python scalars: :meth:`_step_envs`'s transitions, random
        draws and state (``tests/collectors/test_option_collector.py`` checks it against the general path), at a
        fraction of the per-step cost. Returns the step's pieces, which :meth:`_step_one_env` and
        :meth:`_rollout_one_env` assemble into the primitive batch: ``(obs [1, obs_dim], action [1, act_dim],
        option, option_steps, initiation [1, n], segment_observation [1, obs_dim], next, next initiation [1, n],
        option_end, SMDP rows)``, where ``next`` is the env's "next" tensordict, or for a directly stepped
        :class:`~torchrl_dsc.envs.TaskEnv` its ``_advance`` values (the tensors are made once per batch).

        The termination mask is only needed where a new option is chosen, so it is computed only when an execution
        ends (``self._term`` is None in between); the executing option's own termination comes from the goal test
        (:meth:`GoalTest.hit <torchrl_dsc.envs.GoalTest.hit>`, the same decision on Python floats) or its parent's
        column of the initiation mask. A flat agent, which keeps no SMDP rows, skips the goal test at the steps
        where its execution ends anyway (the global option's budget is one step).

        Run it without gradient (``torch.no_grad()``): its callers open one context per batch.

        ``defer``: the initiation masks of s and s' are left to the caller (None in the returned tuple) wherever
        nothing in the step reads them: the parent's column is then evaluated alone
        (:meth:`OptionSet.in_initiation`), and the full mask only where an option is chosen next. The caller
        computes the others for the whole batch in one :meth:`OptionSet.initiation_rows` call, which gives the
        same values as a mask per step, bit for bit (:meth:`_rollout_one_env`).
        """
        option_set = self.option_set
        if not defer:  # (a deferring caller refreshed them before its first step)
            self._refresh_masks()
        key = self.observation_key
        cached = self._root_obs  # the root's observation as (row, [1, obs_dim]) when the last step left it
        if cached is None:
            obs_row = self._td.get(key)
            obs = obs_row[None]
        else:
            obs_row, obs = cached
        hierarchical = self.policy is not None
        if self._k < 0:
            # A new tensor, never written in place afterwards: the steps already yielded keep their segment's start.
            self._segment_obs = obs.clone()
            if not hierarchical:  # a flat agent: the global option, nothing to choose
                if len(option_set) != 1:
                    raise RuntimeError(f"OptionCollector: {len(option_set)} options but no policy over options")
                self._k = 0
            else:
                choice = self._choose_one(obs)
                if choice is None:
                    self._choose_options(obs, self._need_one)
                    choice = int(self._option[0])
                self._k = choice
            self._k_steps = 0
            self._segment[0] = []
        k, steps = self._k, self._k_steps
        execution = self._execution
        if execution is None or execution.key != (k, defer) or execution.option.actor is not execution.actor:
            execution = self._execution = self._execution_of(k, hierarchical, defer)
        _, option, _, act, parent, member = execution
        budget = option.time_budget
        a = act(obs)  # (the callers run the steps without gradient)
        action = self._noisy_action(k, a, obs)
        nxt, next_row, reward, terminated, done, next_root = self._env_step_one(action[0], reset)
        next_obs = next_row[None]
        next_init = None if defer else option_set.initiation_mask(next_obs)
        steps_after = steps + 1
        timed_out = steps_after >= budget
        keeps_rows = self.smdp_transitions
        goal = None  # the goal test of s', taken where something reads it
        if parent is not None:
            if next_init is None:
                if member is not None:  # a directly stepped TaskEnv: its numpy observation
                    beta = member[0]._member64(nxt[0], member[1])
                else:
                    beta = option_set.in_initiation(next_row, parent)
                    if beta is None:  # no one-row path for this set: the full mask
                        next_init = option_set.initiation_mask(next_obs)
            if next_init is not None:
                beta = bool(next_init.numpy()[0, parent]) if next_init.is_cpu else bool(next_init[0, parent])
        elif hierarchical or keeps_rows or not (timed_out or done):
            beta = goal = _goal(option_set.global_option.goal_test, next_row)
        else:  # a flat agent's execution ends here whatever beta is, and nothing reads it
            beta = False
        end = beta or timed_out or done
        smdp_rows: list[TensorDictBase] = []
        if keeps_rows:
            self._segment[0].append((obs_row, reward))
            if end:
                smdp_rows.append(self._segment_rows(0, k, next_row, terminated, done, beta, not beta and timed_out))
        init, segment_obs = self._init, self._segment_obs
        if end:
            self._k = -1
        else:
            self._k_steps = steps_after
        if next_root is not None:
            self._td = next_root
        if done and reset:
            fresh = next_root.get(key)
            self._root_obs = fresh, fresh[None]
            self._init = option_set.initiation_mask(self._root_obs[1])
        else:
            fresh = None
            self._root_obs = next_row, next_obs
            if next_init is None and end and hierarchical:  # the next choice reads it
                next_init = option_set.initiation_mask(next_obs)
            self._init = next_init  # (None: deferred to the caller, which sets it at the end of the batch)
        # the next choice of an option reads beta_o of its state; no choice before this execution ends
        if end and hierarchical:
            if fresh is not None or goal is None:  # the goal test of the state the next choice is made at
                goal = _goal(option_set.global_option.goal_test, next_row if fresh is None else fresh)
            self._term = option_set.termination_mask(None, self._init, goal)
        else:
            self._term = None
        self.frames += 1
        return obs, action, k, steps, init, segment_obs, nxt, next_init, end, smdp_rows

    def _env_step_one(self, action: torch.Tensor, reset: bool) -> tuple:
        """The single env's step of ``action``: ``(next, next observation [obs_dim], reward, terminated, done, root
        of the next step)``, with an automatic reset (reading :attr:`reset_options`) unless ``reset=False``.

        A plain :class:`~torchrl_dsc.envs.TaskEnv` (``self._direct``) is stepped through its ``_advance`` and
        ``_reset``, as TorchRL's ``SerialEnv`` steps its workers through ``_step`` and ``_reset``: ``next`` is then
        the step's values (``TaskEnv._stack_next`` makes the batch's tensors of them) and the root is the reset's
        output, or None where the episode goes on. Its ``maybe_reset`` hands the reset options to ``_reset`` the
        same way, so the outputs are those of ``step_and_maybe_reset`` (``tests/collectors`` checks the two paths
        against each other). Any other env goes through ``step_and_maybe_reset``: ``next`` is its "next"
        tensordict."""
        env = self.env
        if self._direct:
            values = env._advance(action)
            obs, reward, _, terminated, truncated = values
            done = terminated or truncated
            root = None
            if reset and done:
                options = {name: value.clone() for name, value in self.reset_options.items()}
                root = env._reset(TensorDict._new_unsafe(options, batch_size=_SCALAR, device=env.device) if options
                                  else None)
            return values, torch.from_numpy(obs), reward, terminated, done, root
        td = self._td
        for name, value in self.reset_options.items():
            td.set(name, value.clone())
        td.set(self.option_set.global_option.action_key, action)
        out, next_root = self._env_step(td, reset)
        nxt = out.get("next")
        return (nxt, nxt.get(self.observation_key), nxt.get("reward").item(), nxt.get("terminated").item(),
                nxt.get("done").item(), next_root)

    def _noisy_action(self, k: int, a: torch.Tensor, obs: torch.Tensor) -> torch.Tensor:
        """Option ``k``'s actions ``a`` ``[n, act_dim]`` as executed: ``clamp(a + sigma_k * N(0, 1), -1, 1)`` while
        exploring (one ``randn_like(a)`` draw; the option's noise counts advance by ``n``), on ``obs``'s device.
        In place on the fresh draw: four torch calls cost less inside the collector's step than the same arithmetic
        in numpy or on Python floats (measured on one row: 44 against 56 us)."""
        sigma = 0.0
        if self.explore:
            noise = self.noise
            if isinstance(noise, OUNoise):
                a = noise.perturb(k, a).clamp_(-1.0, 1.0)
                return a if a.dtype == obs.dtype and a.device == obs.device else a.to(obs)
            n = a.shape[0]
            sigma = noise._sigma_and_step(k, n) if isinstance(noise, GaussianNoise) else _sigma_then_step(noise, k, n)
        a = torch.randn_like(a).mul_(sigma).add_(a).clamp_(-1.0, 1.0) if sigma > 0 else a.clamp(-1.0, 1.0)
        return a if a.dtype == obs.dtype and a.device == obs.device else a.to(obs)

    def _step_one_env(self, dims: int, reset: bool = True) -> tuple[TensorDictBase, list[TensorDictBase]]:
        """:meth:`_advance_one_env` as a primitive step with ``dims`` leading dimensions of 1 (1: ``[1]``, as
        :meth:`_step_envs`; 2: ``[1, 1]``, what :meth:`rollout_batch` yields for one frame), made of views."""
        with torch.no_grad():
            obs, action, k, steps, init, segment_obs, nxt, next_init, end, smdp_rows = self._advance_one_env(reset)
        direct = self._direct
        if dims == 2:
            entries = (self.env._stack_next([nxt], (1,)) if direct
                       else {name: value[None, None] for name, value in nxt.items()})
            entries["initiation"] = next_init[None]
            size, lead = _ONE_ONE, _unsqueeze0
        else:
            entries = self.env._stack_next([nxt]) if direct else {name: value[None] for name, value in nxt.items()}
            entries["initiation"] = next_init
            size, lead = _ONE, _identity
        entries["option_end"] = torch.full(size, end)
        device = self.env.device if direct else nxt.device
        primitive = TensorDict._new_unsafe(
            {
                self.observation_key: lead(obs),
                "action": lead(action),
                "option": torch.full(size, k, dtype=torch.long),
                "option_steps": torch.full(size, steps, dtype=torch.long),
                "initiation": lead(init),
                "segment_observation": lead(segment_obs),
                "next": TensorDict._new_unsafe(entries, batch_size=size, device=device),
            },
            batch_size=size,
            device=device,
        )
        return primitive, smdp_rows

    def _rollout_one_env(self, frames: int) -> tuple[TensorDictBase, list[TensorDictBase]]:
        """``frames`` steps of a single env as one primitive batch ``[1, frames]``: each step keeps its pieces and
        every entry is stacked once at the end (no per-step tensordict). The initiation masks that no step read
        are computed here for the whole batch at once (``defer`` of :meth:`_advance_one_env`)."""
        self._refresh_masks()  # (the steps of the batch do not: nothing changes within it)
        with torch.no_grad():
            steps = [self._advance_one_env(defer=True) for _ in range(frames)]
        obs, action, k, n, init, segment_obs, nxt, next_init, end, smdp = zip(*steps)
        size = torch.Size([1, frames])
        if self._direct:
            device = self.env.device
            entries = self.env._stack_next(nxt, (1,))
        else:
            device = nxt[0].device
            names = list(nxt[0].keys())  # (iterating a TensorDict walks its batch dimension, not its keys)
            entries = {name: torch.stack([step.get(name) for step in nxt])[None] for name in names}
        init, next_init = self._deferred_masks(init, next_init, entries[self.observation_key][0])
        entries["initiation"] = next_init[None]
        entries["option_end"] = torch.tensor([end])
        primitive = TensorDict._new_unsafe(
            {
                self.observation_key: torch.cat(obs)[None],
                "action": torch.cat(action)[None],
                "option": torch.tensor([k]),
                "option_steps": torch.tensor([n]),
                "initiation": init[None],
                "segment_observation": torch.cat(segment_obs)[None],
                "next": TensorDict._new_unsafe(entries, batch_size=size, device=device),
            },
            batch_size=size,
            device=device,
        )
        return primitive, [row for rows in smdp for row in rows]

    def _deferred_masks(self, init: tuple, next_init: tuple, rows: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The batch's masks of s and of s', ``[frames, n_options]`` each, where :meth:`_advance_one_env` deferred
        them (None): those of s' (the steps' next observations ``rows``, ``[frames, obs_dim]``) in one
        :meth:`OptionSet.initiation_rows` call (else one mask per row); the s of a step is its predecessor's s'
        unless its mask was computed (the first step, after a reset, where an option was chosen). Leaves
        ``self._init``, the mask of the next step's state."""
        if all(m is not None for m in next_init):
            return torch.cat(init), torch.cat(next_init)
        masks = self.option_set.initiation_rows(rows)
        if masks is None:
            masks = torch.cat([self.option_set.initiation_mask(row[None]) for row in rows])
        given = [i for i, m in enumerate(init) if m is not None]  # (always the first step's)
        computed = torch.cat([init[i] for i in given])
        before = torch.cat((computed[:1], masks[:-1]))  # every other s is the s' before it
        before[given] = computed
        if self._init is None:
            self._init = masks[-1:].clone()
        return before, masks

    def _segment_rows(self, e: int, option: int, next_obs: torch.Tensor, terminated: bool, done: bool,
                      success: bool, timed_out: bool) -> TensorDictBase:
        segment = self._segment[e]
        states = torch.stack([s for s, _ in segment])
        rewards = torch.tensor([r for _, r in segment], dtype=torch.float32).tolist()  # float32, as stored
        n = len(rewards)
        # Discounted suffix sums R_i = sum_{j >= i} gamma^(j - i) r_j, in double precision, stored as float32.
        returns = [0.0] * n
        acc = 0.0
        for i in range(n - 1, -1, -1):
            acc = rewards[i] + self.gamma * acc
            returns[i] = acc
        in_init = self.option_set[option].initiation(states)
        seg_id = self._segment_counter
        self._segment_counter += 1
        self._segment[e] = []
        size, device = torch.Size([n]), states.device
        offsets = torch.arange(n, device=device)  # (the rows' tensordicts keep device None, as TensorDict(...) gave)
        entries = {
            self.observation_key: next_obs.expand(n, -1).clone(),
            "reward": torch.tensor(returns, dtype=torch.float32, device=device).unsqueeze(-1),
            "terminated": torch.full((n, 1), terminated, device=device),
            "done": torch.full((n, 1), done, device=device),
        }
        return TensorDict._new_unsafe(  # every entry is made here with batch size [n]: no checks needed
            {
                self.observation_key: states,
                "option": torch.full(size, option, dtype=torch.long, device=device),
                "segment_offset": offsets,
                "segment_id": torch.full(size, seg_id, dtype=torch.long, device=device),
                "steps_to_next_obs": (n - offsets).unsqueeze(-1),
                "in_initiation": in_init.to(device),
                "success": torch.full(size, success, device=device),
                "timed_out": torch.full(size, timed_out, device=device),
                "next": TensorDict._new_unsafe(entries, batch_size=size),
            },
            batch_size=size,
        )

    # ------------------------------------------------------------------ iteration
    def rollout_batch(self) -> TensorDictBase:
        """Collect one batch of ``frames_per_batch`` steps per env."""
        one = self.frames_per_batch == 1
        if self.explore and self.policy is not None:  # epsilon in primitive steps, where that is its unit
            self.policy.step_frames(self.frames_per_batch * self.n_envs)
        if self._one_env:  # one frame (the trainer's case): views; more: every entry stacked once
            self._begin_batch()
            primitive, smdps = self._step_one_env(2) if one else self._rollout_one_env(self.frames_per_batch)
        else:
            prims, smdps = [], []
            for _ in range(self.frames_per_batch):
                p, s = self._step_envs()
                prims.append(p)
                smdps.extend(s)
            primitive = _unsqueeze(prims[0], 1) if one else torch.stack(prims, dim=1)
        if len(smdps) == 1:
            smdp = smdps[0]
        elif smdps:
            smdp = torch.cat(smdps)
        else:
            smdp = TensorDict._new_unsafe({}, batch_size=_NO_ROWS)
        return TensorDict._new_unsafe({"primitive": primitive, "smdp": smdp}, batch_size=_SCALAR)

    def iterator(self) -> Iterator[TensorDictBase]:
        while self.total_frames < 0 or self.frames < self.total_frames:
            yield self.rollout_batch()

    def set_seed(self, seed: int, static_seed: bool = False) -> int:
        return self.env.set_seed(seed, static_seed=static_seed)

    def shutdown(self, *args, **kwargs) -> None:
        if not self.env.is_closed:
            self.env.close()

    def update_policy_weights_(self, *args, **kwargs) -> None:
        """The collector runs the learner's own modules in-process: there are no weights to send."""

    def _maybe_fallback_update(self, *args, **kwargs) -> None:
        return None

    def state_dict(self) -> dict:
        return {"frames": self.frames, "noise": self.noise.state_dict(), "segment_counter": self._segment_counter}

    def load_state_dict(self, state_dict: dict) -> None:
        self.frames = int(state_dict["frames"])
        self.noise.load_state_dict(state_dict["noise"])
        self._segment_counter = int(state_dict["segment_counter"])
