"""Acting for a batch of envs that run different options: one batched call over stacked weights against one
actor call per option present.

Prints one JSON object (microseconds per call, the minimum over interleaved repetitions; CPU clock by default,
meaningful with one torch thread):

* ``act``: for ``N`` envs (rows) whose options are spread over ``P`` of ``K = 8`` options,
  ``StackedDDPG.act(obs, option)`` (rows grouped by option, padded, one ``baddbmm`` per layer: what
  ``OptionCollector(actor_stack=...)`` calls) against ``loop`` (for each option present, its rows through its
  actor module: the collector without ``actor_stack``). Networks 400-300 (the paper's) and 32-32.
* ``collection``: ``OptionCollector.rollout_batch`` steps per second (env steps, all envs counted) on a
  ``SerialEnv`` of ``N`` Point-Maze envs with 8 options chosen uniformly at random at each decision, with and
  without ``actor_stack``.

Usage: ``python benchmarks/act_speed.py [--threads 1] [--reps 30] [--output benchmarks/results/act_speed.json]``
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time

os.environ.setdefault("RL_LOGGING_LEVEL", "WARNING")

import torch  # noqa: E402
import torchrl  # noqa: E402
from train_speed import CLOCKS, commit  # noqa: E402  (benchmarks/ is this script's directory)

from torchrl_dsc.collectors import GaussianNoise, OptionCollector  # noqa: E402
from torchrl_dsc.envs import make_env  # noqa: E402
from torchrl_dsc.modules import Option, OptionSet, PolicyOverOptions  # noqa: E402
from torchrl_dsc.modules.networks import make_ddpg_actor, make_ddpg_critic  # noqa: E402
from torchrl_dsc.objectives import StackedDDPG  # noqa: E402

OBS, ACT, K = 6, 2, 8
def timed(fns: dict, reps: int, number: int, clock) -> dict:
    """Minimum (and median) microseconds per call of each function, interleaved over ``reps`` rounds."""
    times: dict[str, list[float]] = {k: [] for k in fns}
    for f in fns.values():
        f()
    for _ in range(reps):
        for k, f in fns.items():
            t = clock()
            for _ in range(number):
                f()
            times[k].append((clock() - t) / number * 1e6)
    return {k: {"min_us": round(min(v), 1), "median_us": round(statistics.median(v), 1)} for k, v in times.items()}


def loop_act(actors: list, obs: torch.Tensor, which: torch.Tensor) -> torch.Tensor:
    """One actor call per option present (the collector's path without ``actor_stack``)."""
    out = torch.empty(len(obs), ACT)
    for k in which.unique().tolist():
        rows = (which == k).nonzero().squeeze(-1)
        out[rows] = actors[k].module(obs[rows])
    return out


def bench_act(args, clock) -> dict:
    result = {}
    for hidden in ((400, 300), (32, 32)):
        torch.manual_seed(0)
        actors = [make_ddpg_actor(OBS, ACT, hidden) for _ in range(K)]
        stack = StackedDDPG(actors, [make_ddpg_critic(OBS, ACT, hidden) for _ in range(K)])
        rows = {}
        for n in (8, 32):
            for p in (1, 2, 4, 8):
                obs = torch.randn(n, OBS)
                which = torch.arange(n) % p * (K // p)  # p options present, spread over the K
                with torch.no_grad():
                    torch.testing.assert_close(stack.act(obs, which), loop_act(actors, obs, which), atol=1e-5, rtol=0)
                fns = {"stacked": lambda obs=obs, which=which, stack=stack: stack.act(obs, which),
                       "loop": torch.no_grad()(lambda obs=obs, which=which, actors=actors:
                                               loop_act(actors, obs, which))}
                t = timed(fns, args.reps, args.number, clock)
                rows[f"N{n}_P{p}"] = {**t, "loop_over_stacked": round(t["loop"]["min_us"] / t["stacked"]["min_us"], 2)}
        result["x".join(map(str, hidden))] = rows
    return result


def bench_collection(args, clock) -> dict:
    from torchrl.envs import SerialEnv

    torch.manual_seed(0)
    base = make_env("point_maze", seed=0)
    info = base.task_info
    g = Option(0, obs_dim=info.obs_dim, action_dim=info.action_dim, goal_test=info.goal_test,
               classifier_indices=info.classifier_indices, is_global=True)
    options = OptionSet(g, branching_factor=K, option_kwargs={"time_budget": 100})
    box = torch.cat([torch.rand(200, 2) * 10 - 1, torch.zeros(200, info.obs_dim - 2)], -1)  # sets over the maze
    for _ in range(K - 1):
        o = options.create_child(None)
        o.initiation_classifier.fit_one_class(box)
        o.init_networks_from(g)
        options.add(o)
    stack = StackedDDPG([o.actor for o in options], [o.critic for o in options])
    policy = PolicyOverOptions(info.obs_dim, n_options=1)
    for _ in range(K - 1):
        policy.add_option(0.0)
    policy.egreedy.eps.fill_(1.0)  # uniform over the admissible options at each decision
    policy.step_exploration = lambda n: None
    out = {}
    steps = args.collect_steps
    for n in (8,):
        runs = {}
        for name, actor_stack in (("loop", None), ("stacked", stack)):
            env = SerialEnv(n, lambda: make_env("point_maze", seed=0))
            col = OptionCollector(env, options, policy, frames_per_batch=1, noise=GaussianNoise(0.3, 0.3, 1),
                                  actor_stack=actor_stack)

            def run(col=col):
                for _ in range(steps):
                    col.rollout_batch()

            runs[name] = run
        for f in runs.values():
            f()
        rates: dict[str, list[float]] = {k: [] for k in runs}
        for _ in range(args.collect_rounds):
            for k, f in runs.items():
                t = clock()
                f()
                rates[k].append(n * steps / (clock() - t))
        med = {k: round(statistics.median(v), 1) for k, v in rates.items()}
        out[f"serial_env_{n}"] = {"env_steps_per_s": med, "stacked_over_loop": round(med["stacked"] / med["loop"], 3)}
    return out


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--clock", choices=sorted(CLOCKS), default="cpu")
    p.add_argument("--reps", type=int, default=30)
    p.add_argument("--number", type=int, default=20, help="calls per timed repetition")
    p.add_argument("--collect-steps", type=int, default=300)
    p.add_argument("--collect-rounds", type=int, default=3)
    p.add_argument("--output", default=None, help="also write the JSON here")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    clock = CLOCKS[args.clock]
    t0 = time.perf_counter()
    result = {
        "benchmark": "act_speed",
        "commit": commit(),
        "command": "python benchmarks/act_speed.py " + " ".join(sys.argv[1:] if argv is None else argv),
        "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "torch": torch.__version__,
                    "torchrl": torchrl.__version__, "torch_threads": torch.get_num_threads(), "clock": args.clock,
                    "device": "cpu"},
        "act": bench_act(args, clock),
        "collection": bench_collection(args, clock),
    }
    result["elapsed_s"] = round(time.perf_counter() - t0, 1)
    text = json.dumps(result, indent=1)
    print(text)
    if args.output:
        with open(args.output, "w") as f:
            f.write(text + "\n")
    return result


if __name__ == "__main__":
    main()
