"""Steps per second of each task: the MuJoCo physics limit, our gymnasium env, and our TorchRL env.

Prints one JSON object per task (one line each), then a JSON summary line of the environment. Per task:

- ``raw_mujoco_steps_per_s``: ``mujoco.mj_step`` alone on the task's own model, ``frame_skip`` physics steps
  per iteration, so it counts env steps at the physics limit; ``mj_step_calls_per_s`` counts single steps.
- ``gym_steps_per_s``: ``gymnasium.make(id)`` (with its checker, order and time-limit wrappers), random
  actions, reset when an episode ends; ``gym_unwrapped_steps_per_s``: the bare env.
- ``torchrl_steps_per_s``: ``make_env(task)`` (what the library uses), ``step_and_maybe_reset`` in a loop
  with pre-drawn random actions, the way a one-step-at-a-time collector drives it.
- for the point tasks also ``gymwrapper_steps_per_s`` (TorchRL's ``GymWrapper`` + ``StepCounter`` around the
  same env, the alternative to our native ``TaskEnv``) and ``native_over_gymwrapper``.
- ``torchrl_floor_steps_per_s``: the same ``TaskEnv`` over a core that simulates nothing: the cost of
  TorchRL's step / step_mdp / maybe_reset machinery plus our output tensors, the best this design can do.
- ratios: ``gym_over_raw``, ``torchrl_over_raw``, ``torchrl_over_gym``, ``torchrl_over_floor``.

Each figure is the median of ``--repeats`` runs of ``--steps`` steps, timed by default in this process's CPU
time (``--clock cpu``: steps per CPU-second, robust to other work on a shared machine; every loop here is
single-threaded) or in wall-clock time (``--clock wall``). Usage::

    python benchmarks/env_throughput.py                 # all tasks
    python benchmarks/env_throughput.py --steps 5000 --tasks point_maze ant_maze
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

os.environ.setdefault("RL_LOGGING_LEVEL", "WARNING")

import gymnasium as gym  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import tensordict  # noqa: E402
import torch  # noqa: E402
import torchrl  # noqa: E402
from torchrl.envs import EnvBase, GymWrapper, StepCounter, TransformedEnv  # noqa: E402

from torchrl_dsc.envs import GYM_IDS, TASKS, TaskCoreEnv, make_core, make_env  # noqa: E402
from torchrl_dsc.envs.torchrl_env import TaskEnv  # noqa: E402

POINT_TASKS = ("point_maze", "four_rooms_key", "point_e_maze")
DEFAULT_STEPS = {"ant_maze": 2000}  # the ant's physics is ~50x the point's; others: 10000


CLOCKS = {"cpu": time.process_time, "wall": time.perf_counter}


def _rate(run, steps: int, repeats: int, clock) -> float:
    """Median steps per second of ``run(steps)`` over ``repeats`` runs."""
    rates = []
    for _ in range(repeats):
        t0 = clock()
        run(steps)
        rates.append(steps / (clock() - t0))
    return statistics.median(rates)


def raw_mujoco_loop(task: str):
    core = make_core(task)
    core.reset(seed=0)
    model, data = core.model, core.data
    nstep = getattr(core, "frame_skip", 1)
    step = mujoco.mj_step

    def run(n):
        for _ in range(n):
            step(model, data, nstep)

    return run


def gym_loop(task: str, steps: int, unwrapped: bool = False):
    env = gym.make(GYM_IDS[task])
    if unwrapped:
        env = env.unwrapped
    env.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-1, 1, (steps, *env.action_space.shape)).astype(np.float32)

    def run(n):
        for i in range(n):
            _, _, terminated, truncated, _ = env.step(actions[i])
            if terminated or truncated:
                env.reset()

    return run


def torchrl_loop(env: EnvBase, steps: int):
    actions = torch.rand(steps, *env.action_spec.shape) * 2 - 1
    state = {"td": env.reset()}

    def run(n):
        td = state["td"]
        for i in range(n):
            td.set("action", actions[i])
            _, td = env.step_and_maybe_reset(td)
        state["td"] = td

    return run


class _NullCore(TaskCoreEnv):
    """A core that simulates nothing: ``TaskEnv`` over it costs only TorchRL's machinery and our tensors."""

    def __init__(self, like: TaskCoreEnv):
        self.observation_space, self.action_space = like.observation_space, like.action_space
        self.task_info, self.max_episode_steps = like.task_info, like.max_episode_steps
        self._obs = like.task_info.start_observations[0].copy()

    def _reset_state(self, start_index, uniform_start):
        return self._obs.copy()

    def _advance(self, action):
        return self._obs.copy(), -1.0, False


def bench_task(task: str, steps: int, repeats: int, clock) -> dict:
    def rate(run):
        return _rate(run, steps, repeats, clock)

    core = make_core(task)
    frame_skip = getattr(core, "frame_skip", 1)
    raw = rate(raw_mujoco_loop(task))
    out = {
        "task": task,
        "steps": steps,
        "frame_skip": frame_skip,
        "raw_mujoco_steps_per_s": round(raw),
        "mj_step_calls_per_s": round(raw * frame_skip),
        "gym_steps_per_s": round(rate(gym_loop(task, steps))),
        "gym_unwrapped_steps_per_s": round(rate(gym_loop(task, steps, unwrapped=True))),
    }
    env = make_env(task, seed=0)
    out["torchrl_env"] = type(env).__name__
    out["torchrl_steps_per_s"] = round(rate(torchrl_loop(env, steps)))
    if task in POINT_TASKS:
        wrapped = TransformedEnv(GymWrapper(make_core(task)), StepCounter(core.max_episode_steps))
        out["gymwrapper_steps_per_s"] = round(rate(torchrl_loop(wrapped, steps)))
        out["native_over_gymwrapper"] = round(out["torchrl_steps_per_s"] / out["gymwrapper_steps_per_s"], 2)
    out["torchrl_floor_steps_per_s"] = round(rate(torchrl_loop(TaskEnv(_NullCore(core)), steps)))
    out["gym_over_raw"] = round(out["gym_steps_per_s"] / raw, 3)
    out["torchrl_over_raw"] = round(out["torchrl_steps_per_s"] / raw, 3)
    out["torchrl_over_gym"] = round(out["torchrl_steps_per_s"] / out["gym_steps_per_s"], 3)
    out["torchrl_over_floor"] = round(out["torchrl_steps_per_s"] / out["torchrl_floor_steps_per_s"], 3)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=None, help="steps per run (10000; ant_maze 2000)")
    parser.add_argument("--repeats", type=int, default=3, help="runs per figure; the median is reported")
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), choices=TASKS)
    parser.add_argument("--clock", default="cpu", choices=sorted(CLOCKS), help="process or wall-clock time")
    args = parser.parse_args()
    if args.steps is not None and args.steps < 1:
        parser.error("--steps must be >= 1")
    for task in args.tasks:
        steps = args.steps if args.steps is not None else DEFAULT_STEPS.get(task, 10000)
        print(json.dumps(bench_task(task, steps, args.repeats, CLOCKS[args.clock])), flush=True)
    env_info = {
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
        "load_average_1m": round(os.getloadavg()[0], 2),  # other work on the machine skews every figure
        "python": platform.python_version(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "clock": args.clock,
        "torchrl": torchrl.__version__,
        "tensordict": tensordict.__version__,
        "gymnasium": gym.__version__,
        "mujoco": mujoco.__version__,
    }
    print(json.dumps({"environment": env_info}), flush=True)


if __name__ == "__main__":
    main()
