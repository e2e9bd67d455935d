"""The matrix-product floor of one DDPG update (paper sizes) on this machine, and how close we get.

Counts the matmul FLOPs of one update of one option (actor ``obs -> 400 -> 300 -> act``, critic
``obs+act -> 400 -> 300 -> 1``, batch 64): forward of the target actor and target critic on s', of the
online actor on s and of the online critic on (s, a) and (s, mu(s)); backward of the critic (weight
gradients from the critic loss, input gradients down to the action for the actor loss) and of the actor.
Times each of those exact products alone (``torch.addmm`` / ``torch.mm``, same shapes and transposes),
which gives the rate this machine reaches on them and the floor ``FLOPs / rate``; then times
:class:`~torchrl_dsc.objectives.stacked.StackedDDPG` (K = 1) and TorchRL's ``OptionLearner`` on the same
update, and the fused Adam + soft target update alone (memory-bound, not in the floor).

Prints one JSON object. Usage: ``python benchmarks/flops_floor.py [--hidden 400 300] [--threads 2]``
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import time

import torch
from tensordict import TensorDict

from torchrl_dsc.modules.networks import make_ddpg_actor, make_ddpg_critic
from torchrl_dsc.objectives.stacked import StackedDDPG

#: the timer: wall clock, or this process's CPU time (``--clock cpu``, meaningful with one thread)
CLOCK = time.perf_counter
OBS, ACT = 6, 2


def products(hidden, b: int):
    """``(name, (m, k, n), transpose_a, transpose_b)`` of each matmul of one update: C = A[m, k] B[k, n]."""
    actor = [OBS, *hidden, ACT]
    critic = [OBS + ACT, *hidden, 1]
    out = []

    def forward(name, sizes, rows):
        for i in range(len(sizes) - 1):
            out.append((f"{name} fwd L{i}", (rows, sizes[i], sizes[i + 1]), False, True))

    forward("target actor", actor, b)
    forward("target critic", critic, b)
    forward("actor", actor, b)
    forward("critic (s,a)+(s,mu)", critic, 2 * b)
    for i in reversed(range(len(critic) - 1)):  # critic backward
        out.append((f"critic dW L{i}", (critic[i + 1], b, critic[i]), True, False))
        if i > 0:
            out.append((f"critic dX L{i}", (2 * b, critic[i + 1], critic[i]), False, False))
    out.append(("critic dAction L0", (b, critic[1], ACT), False, False))
    for i in reversed(range(len(actor) - 1)):  # actor backward
        out.append((f"actor dW L{i}", (actor[i + 1], b, actor[i]), True, False))
        if i > 0:
            out.append((f"actor dX L{i}", (b, actor[i + 1], actor[i]), False, False))
    return out


def best_time(f, reps: int, warmup: int = 5, clock=None) -> float:
    """The shortest of ``reps`` calls of ``f`` after ``warmup`` untimed ones, in seconds of ``clock`` (default
    :data:`CLOCK`)."""
    clock = CLOCK if clock is None else clock
    for _ in range(warmup):
        f()
    best = float("inf")
    for _ in range(reps):
        t = clock()
        f()
        best = min(best, clock() - t)
    return best


def time_product(mkn, ta: bool, tb: bool, reps: int) -> float:
    m, k, n = mkn
    a = torch.randn(k, m).t() if ta else torch.randn(m, k)
    bm = torch.randn(n, k).t() if tb else torch.randn(k, n)
    if tb:  # a forward layer: bias + x @ W^T
        bias = torch.randn(n)
        return best_time(lambda: torch.addmm(bias, a, bm), reps)
    return best_time(lambda: torch.mm(a, bm), reps)


def batch(n: int) -> TensorDict:
    return TensorDict({
        "observation": torch.randn(n, OBS), "action": torch.rand(n, ACT) * 2 - 1,
        "next": {"observation": torch.randn(n, OBS), "reward": -torch.ones(n, 1),
                 "done": torch.zeros(n, 1, dtype=torch.bool),
                 "terminated": torch.zeros(n, 1, dtype=torch.bool)},
    }, [n])


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--hidden", type=int, nargs="+", default=[400, 300])
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--clock", choices=("wall", "cpu"), default="wall",
                        help="cpu: process CPU time, robust to a busy machine with --threads 1")
    parser.add_argument("--reps", type=int, default=200)
    args = parser.parse_args(argv)
    global CLOCK
    CLOCK = time.process_time if args.clock == "cpu" else time.perf_counter
    logging.getLogger("torchrl").setLevel(logging.WARNING)  # keep stdout pure JSON
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    hidden, b = tuple(args.hidden), args.batch
    load_before = os.getloadavg()

    prods = products(hidden, b)
    per = []
    total_flops, total_time = 0, 0.0
    for name, mkn, ta, tb in prods:
        t = time_product(mkn, ta, tb, args.reps)
        flops = 2 * mkn[0] * mkn[1] * mkn[2]
        total_flops += flops
        total_time += t
        per.append({"product": name, "m,k,n": mkn, "mflop": round(flops / 1e6, 3),
                    "us": round(t * 1e6, 1), "gflops": round(flops / t / 1e9, 1)})
    big = torch.randn(1024, 1024)
    t_big = best_time(lambda: torch.mm(big, big), 20)

    learner = StackedDDPG([make_ddpg_actor(OBS, ACT, hidden)], [make_ddpg_critic(OBS, ACT, hidden)])
    td = batch(b)
    t_stacked = best_time(lambda: learner.update(td), max(20, args.reps // 4))
    # The optimizer part alone: fused Adam (actor + critic) + soft target update, memory-bound.
    t_opt = best_time(lambda: learner._optimizer_step([0]), max(20, args.reps // 4))

    from torchrl_dsc.envs import GoalTest
    from torchrl_dsc.modules import Option
    from torchrl_dsc.objectives import OptionLearner

    goal = GoalTest(indices=(0, 1), center=(0.0, 8.0), radius=0.6)
    option = Option(0, obs_dim=OBS, action_dim=ACT, goal_test=goal, classifier_indices=(0, 1),
                    is_global=True, hidden=hidden)
    torchrl = OptionLearner(option, batch_size=b, buffer_size=1000)
    t_torchrl = best_time(lambda: torchrl.update(batch=td), max(20, args.reps // 4))

    rate = total_flops / total_time
    result = {
        "setup": {"hidden": hidden, "batch": b, "threads": torch.get_num_threads(), "clock": args.clock,
                  "torch": torch.__version__, "cpus": os.cpu_count(), "loadavg_before": load_before,
                  "loadavg_after": os.getloadavg()},
        "matmul_mflop_per_update": round(total_flops / 1e6, 2),
        "gflops_on_these_shapes": round(rate / 1e9, 1),
        "gflops_1024_square": round(2 * 1024**3 / t_big / 1e9, 1),
        "floor_ms": round(total_time * 1e3, 3),
        "stacked_K1_update_ms": round(t_stacked * 1e3, 3),
        "stacked_over_floor": round(t_stacked / total_time, 2),
        "stacked_adam_and_soft_update_ms": round(t_opt * 1e3, 3),
        "torchrl_optionlearner_update_ms": round(t_torchrl * 1e3, 3),
        "torchrl_over_floor": round(t_torchrl / total_time, 2),
        "products": per,
    }
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
