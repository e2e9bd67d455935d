"""A native TorchRL env around one of our gymnasium task cores.

:class:`TaskEnv` is a :class:`torchrl.envs.EnvBase` that calls the core's lean ``_reset_state`` / ``_advance``
(see :mod:`torchrl_dsc.envs.core`), writes float32 tensors with no dtype transform, and counts steps itself:
``("next", "truncated")`` is set when the episode reaches ``max_episode_steps`` (as TorchRL's ``StepCounter`` does,
including on the step that also terminates), and ``"step_count"`` (int64, ``[1]``) is reported like
``StepCounter``'s.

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
"""

from __future__ import annotations

from typing import cast

import torch
from gymnasium.spaces import Box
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
        obs_space, act_space = cast(Box, core.observation_space), core.action_space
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
        false = torch.zeros(1, dtype=torch.bool)
        return TensorDict(
            {"observation": torch.from_numpy(obs), "step_count": torch.zeros(1, dtype=torch.int64),
             "done": false, "terminated": false.clone(), "truncated": false.clone()},
            batch_size=_EMPTY, device=self.device,
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs, reward, terminated = self.core._advance(tensordict.get("action").tolist())
        steps = self._steps
        t = steps[0] = steps[0] + 1
        truncated = t >= self.max_episode_steps
        return TensorDict(
            {"observation": torch.from_numpy(obs), "reward": torch.tensor([reward], dtype=torch.float32),
             "step_count": torch.tensor([t]), "done": torch.tensor([terminated or truncated]),
             "terminated": torch.tensor([terminated]), "truncated": torch.tensor([truncated])},
            batch_size=_EMPTY, device=self.device,
        )

    def maybe_reset(self, tensordict: TensorDictBase) -> TensorDictBase:
        """``EnvBase.maybe_reset``, except that the reset options in ``tensordict`` reach the reset (``EnvBase``
        hands an automatic reset only the ``"_reset"`` entries)."""
        if not self.any_done(tensordict):
            return tensordict
        options = [key for key in RESET_OPTIONS if key in tensordict]
        reset_in = tensordict.select(*self.reset_keys, *options, strict=False)
        for key in options:
            del tensordict[key]
        return self.reset(reset_in)

    def _set_seed(self, seed: int | None) -> None:
        # gymnasium's own seeding, so make_env(seed=s) draws the same starts as gymnasium's reset(seed=s)
        self.core.np_random = seeding.np_random(seed)[0]

    def __repr__(self) -> str:
        return f"{type(self).__name__}(task={self.task_info.name!r}, device={self.device})"
