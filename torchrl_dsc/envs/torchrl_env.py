"""A native TorchRL env around one of our gymnasium task cores, built for one-step-at-a-time collection.

:class:`TaskEnv` is a :class:`torchrl.envs.EnvBase` that calls the core's lean ``_reset_state`` / ``_advance``
directly (see :mod:`torchrl_dsc.envs.core`), writes float32 tensors with no dtype transform, and counts steps
itself: ``("next", "truncated")`` is set when the episode reaches ``max_episode_steps`` (as TorchRL's
``StepCounter`` does, including on the step that also terminates), and ``"step_count"`` (int64, ``[1]``) is
reported like ``StepCounter``'s. It steps the point tasks ~3.5x faster than ``GymWrapper`` + ``StepCounter``
and within ~25 % of TorchRL's own per-step cost (``benchmarks/env_throughput.py``: ~6.7k vs ~1.9k steps/s,
floor ~8.6k, on a 2-core CPU). That floor, not MuJoCo (~350k point steps/s), bounds any TorchRL env here.

Reset options are entries of the tensordict being reset (absent: the defaults)::

    env.reset(TensorDict({"start_index": torch.tensor(1)}, []))      # E-Maze: the top start
    env.reset(TensorDict({"uniform_start": torch.tensor(True)}, []))  # Ant-Maze: uniform over the maze

``"start_index"`` (int64) picks ``task_info.start_observations[i]``; ``"uniform_start"`` (bool) draws the
start uniformly over the free cells. Automatic resets see them too: ``maybe_reset`` (and so
``step_and_maybe_reset``, ``rollout`` and TorchRL's collectors) reads them from the root tensordict of the
step that ended the episode, so a collector that writes e.g. ``uniform_start`` into its root tensordict
before each step gets uniform starts for every episode that begins meanwhile. Each reset *consumes* the
options it reads (pops them from the tensordict), so an option never silently applies to a later episode. They
are in no spec, so ``rand_step``, ``check_env_specs`` and collectors never ask for them; batched envs
(``SerialEnv``, ``ParallelEnv``) and ``TransformedEnv`` do not forward them to automatic resets.

``_step`` is ``_make_next(*_advance(action))``: ``_advance`` runs the simulation and counts the step on plain
values, ``_make_next`` makes them the ``"next"`` tensordict, and ``_stack_next`` makes many steps' values one
batch's entries. :class:`~torchrl_dsc.collectors.OptionCollector` steps a single, untransformed ``TaskEnv``
through ``_advance`` and ``_reset`` (as TorchRL's ``SerialEnv`` steps its workers through ``_step`` and
``_reset``), which skips ``EnvBase.step_and_maybe_reset``'s wrapping: on Point-Maze the bare ``_advance`` takes
~22 us a step and ``step_and_maybe_reset`` ~150 us (``benchmarks/train_speed.py``, ``collection``). A subclass,
a ``TransformedEnv``, type checks, a post-step hook or a stepping method replaced on the env object sends the
collector through the public API instead.
"""

from __future__ import annotations

import numpy as np
import torch
from gymnasium.utils import seeding
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from torchrl_dsc.envs.base import TaskInfo
from torchrl_dsc.envs.core import RESET_OPTIONS, TaskCoreEnv

__all__ = ["TaskEnv"]

_EMPTY = torch.Size([])


class TaskEnv(EnvBase):
    """TorchRL env over a :class:`~torchrl_dsc.envs.core.TaskCoreEnv`, with step counting and truncation.

    Args:
        core: the gymnasium task env to drive (its ``_reset_state`` / ``_advance`` are called directly).
        device: where the output tensors live; the simulation itself runs on the CPU.

    The truncation horizon is ``core.max_episode_steps`` (the same as ``task_info.max_episode_steps``).

    Attributes:
        task_info: the core's :class:`~torchrl_dsc.envs.base.TaskInfo`.
        core: the wrapped gymnasium env.

    Examples:
        >>> from torchrl_dsc.envs.point import PointMazeEnv
        >>> env = TaskEnv(PointMazeEnv("u_maze"))
        >>> td = env.rollout(3)
        >>> td["next", "observation"].shape, td["next", "reward"][:, 0].tolist()
        (torch.Size([3, 6]), [-1.0, -1.0, -1.0])
    """

    def __init__(self, core: TaskCoreEnv, device: str | torch.device = "cpu"):
        super().__init__(device=device, batch_size=torch.Size([]))
        self.core = core
        self.task_info: TaskInfo = core.task_info
        self.max_episode_steps = int(core.max_episode_steps)
        obs_space, act_space = core.observation_space, core.action_space
        obs_spec = (
            Bounded(
                low=torch.as_tensor(obs_space.low), high=torch.as_tensor(obs_space.high), dtype=torch.float32
            )
            if obs_space.is_bounded()
            else Unbounded(shape=obs_space.shape, dtype=torch.float32)
        )
        self.observation_spec = Composite(
            observation=obs_spec,
            step_count=Bounded(0, self.max_episode_steps, shape=(1,), dtype=torch.int64),
        )
        self.action_spec = Bounded(-1.0, 1.0, shape=act_space.shape, dtype=torch.float32)
        self.reward_spec = Unbounded(shape=(1,), dtype=torch.float32)
        self.done_spec = Composite(
            done=Categorical(2, shape=(1,), dtype=torch.bool),
            terminated=Categorical(2, shape=(1,), dtype=torch.bool),
            truncated=Categorical(2, shape=(1,), dtype=torch.bool),
        )
        # Outputs are made on the CPU and moved to self.device if that differs.
        self._sim_device = torch.device("cpu")
        self._steps = [0]  # steps in this episode (a list: EnvBase's __setattr__ is slow on the hot path)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        start_index, uniform = None, False
        if tensordict is not None:
            value = tensordict.pop("start_index", None)
            if value is not None:
                if value.is_floating_point() or value.dtype == torch.bool or value.numel() != 1:
                    raise ValueError(f"'start_index' must be a single int64, got {value!r}")
                start_index = self.core.check_start_index(int(value))
            value = tensordict.pop("uniform_start", None)
            if value is not None:
                if value.numel() != 1:
                    raise ValueError(f"'uniform_start' must be a single bool, got {value!r}")
                uniform = bool(value.reshape(-1)[0])
        obs = self.core._reset_state(start_index, uniform)
        self._steps[0] = 0
        out = TensorDict._new_unsafe(
            {
                "observation": torch.from_numpy(obs),
                "step_count": torch.zeros(1, dtype=torch.int64),
                "done": torch.zeros(1, dtype=torch.bool),
                "terminated": torch.zeros(1, dtype=torch.bool),
                "truncated": torch.zeros(1, dtype=torch.bool),
            },
            batch_size=_EMPTY,
            device=self._sim_device,
        )
        return out if self._sim_device == self.device else out.to(self.device)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self._make_next(*self._advance(tensordict.get("action")))

    def _advance(self, action: torch.Tensor) -> tuple[np.ndarray, float, int, bool, bool]:
        """One step of the simulation on ``action`` as plain values: ``(observation [obs_dim] float32 array, reward,
        step_count, terminated, truncated)``, ``done`` being ``terminated or truncated``.

        What :meth:`step` computes, without a tensordict: :meth:`_make_next` makes ``step``'s ``"next"`` entries
        of it, :meth:`_stack_next` those of many steps at once. For collectors that keep a step's values and
        write a batch's tensors once (:class:`~torchrl_dsc.collectors.OptionCollector`); it counts the step, as
        ``step`` does, and resets nothing (call :meth:`reset` or ``_reset`` after ``done``).
        """
        obs, reward, terminated = self.core._advance(action.tolist())
        steps = self._steps
        t = steps[0] = steps[0] + 1
        return obs, reward, t, terminated, t >= self.max_episode_steps

    def _make_next(self, obs: np.ndarray, reward: float, step_count: int, terminated: bool,
                        truncated: bool) -> TensorDictBase:
        """The ``"next"`` tensordict of one step's :meth:`_advance` values, on :attr:`device`."""
        # Each output is a fresh tensor (never a shared constant that someone could modify in place); numpy +
        # from_numpy is ~3x cheaper than torch.tensor for these one-element values.
        out = TensorDict._new_unsafe(
            {
                "observation": torch.from_numpy(obs),
                "reward": torch.from_numpy(np.array((reward,), dtype=np.float32)),
                "step_count": torch.from_numpy(np.array((step_count,), dtype=np.int64)),
                "done": torch.from_numpy(np.array((terminated or truncated,))),
                "terminated": torch.from_numpy(np.array((terminated,))),
                "truncated": torch.from_numpy(np.array((truncated,))),
            },
            batch_size=_EMPTY,
            device=self._sim_device,
        )
        return out if self._sim_device == self.device else out.to(self.device)

    def _stack_next(self, steps: list[tuple], lead: tuple[int, ...] = ()) -> dict[str, torch.Tensor]:
        """The ``"next"`` entries of many steps' :meth:`_advance` values, stacked: each entry ``[*lead, len(steps),
        ...]`` on :attr:`device`, equal to stacking their :meth:`_make_next` entries."""
        obs, reward, step_count, terminated, truncated = zip(*steps)
        n = len(steps)
        shape = (*lead, n, 1)
        terminated, truncated = np.array(terminated), np.array(truncated)
        # (shaped in numpy, then wrapped: a torch reshape costs more than numpy's; one step's observation is a view)
        entries = {
            "observation": torch.from_numpy((np.stack(obs) if n > 1 else obs[0][None]).reshape(*lead, n, -1)),
            "reward": torch.from_numpy(np.array(reward, dtype=np.float32).reshape(shape)),
            "step_count": torch.from_numpy(np.array(step_count, dtype=np.int64).reshape(shape)),
            "done": torch.from_numpy((terminated | truncated).reshape(shape)),
            "terminated": torch.from_numpy(terminated.reshape(shape)),
            "truncated": torch.from_numpy(truncated.reshape(shape)),
        }
        if self._sim_device != self.device:
            entries = {key: value.to(self.device) for key, value in entries.items()}
        return entries

    def _step_proc_data(self, next_tensordict_out: TensorDictBase) -> TensorDictBase:
        # _step writes every reward and done key with its spec's shape and dtype, so EnvBase's completion and
        # reshaping pass has nothing to do; keep it only when type checks are asked for.
        if self.run_type_checks:
            return super()._step_proc_data(next_tensordict_out)
        return next_tensordict_out

    def maybe_reset(self, tensordict: TensorDictBase) -> TensorDictBase:
        """``EnvBase.maybe_reset``, except that the reset options in ``tensordict`` reach the reset.

        (``EnvBase`` hands an automatic reset only the ``"_reset"`` entry.)
        """
        if not self.any_done(tensordict):
            return tensordict
        options = [key for key in RESET_OPTIONS if key in tensordict]
        reset_in = tensordict.select(*self.reset_keys, *options, strict=False)
        for key in options:
            del tensordict[key]
        return self._reset_proc_data(tensordict, self._reset(reset_in))

    def _set_seed(self, seed: int | None) -> None:
        # gymnasium's own seeding, so make_env(seed=s) draws the same starts as gymnasium's reset(seed=s)
        self.core._np_random, self.core._np_random_seed = seeding.np_random(seed)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(task={self.task_info.name!r}, device={self.device})"
