"""One-row ``extend`` and a 64-row ``sample`` of TorchRL's ``TensorDictReplayBuffer`` against ``StagedReplayBuffer``.

Both over a ``LazyTensorStorage`` of 1e6 rows holding Point-Maze-shaped transitions (``observation`` [6], ``action``
[2], ``next`` = ``observation``, ``reward``, ``terminated``, ``done``), pre-filled with ``--prefill`` rows; one row
per ``extend`` as DSC writes at every step. Prints JSON: microseconds per call, minimum over ``--reps``
interleaved repetitions of ``--calls`` calls, on this process's CPU clock, and the ratios. Usage::

    python benchmarks/replay_speed.py --threads 1
"""

from __future__ import annotations

import argparse
import json
import os
import time

os.environ.setdefault("RL_LOGGING_LEVEL", "WARNING")

import torch  # noqa: E402
from tensordict import TensorDict  # noqa: E402
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer  # noqa: E402

from torchrl_dsc.data import StagedReplayBuffer  # noqa: E402


def rows(n: int) -> TensorDict:
    return TensorDict(
        {"observation": torch.randn(n, 6), "action": torch.rand(n, 2) * 2 - 1,
         "next": {"observation": torch.randn(n, 6), "reward": -torch.ones(n, 1),
                  "terminated": torch.zeros(n, 1, dtype=torch.bool), "done": torch.zeros(n, 1, dtype=torch.bool)}},
        [n],
    )


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--capacity", type=int, default=1_000_000)
    p.add_argument("--prefill", type=int, default=10_000)
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--write-interval", type=int, default=64)
    p.add_argument("--calls", type=int, default=1000)
    p.add_argument("--reps", type=int, default=5)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    buffers = {
        "torchrl": TensorDictReplayBuffer(storage=LazyTensorStorage(args.capacity), batch_size=args.batch),
        "staged": StagedReplayBuffer(args.capacity, args.batch, write_interval=args.write_interval),
    }
    for rb in buffers.values():
        rb.extend(rows(args.prefill))
    row = rows(1)
    ops = {f"{name}_{op}": (rb, op) for name, rb in buffers.items() for op in ("extend", "sample")}
    best = {k: float("inf") for k in ops}
    for _ in range(args.reps):
        for key, (rb, op) in ops.items():
            f = (lambda rb=rb: rb.extend(row.clone(False))) if op == "extend" else rb.sample
            t = time.process_time()
            for _ in range(args.calls):
                f()
            best[key] = min(best[key], 1e6 * (time.process_time() - t) / args.calls)
    out = {
        "benchmark": "replay_speed", "torch_threads": args.threads, "clock": "process_time (CPU)",
        "capacity": args.capacity, "prefill": args.prefill, "batch": args.batch,
        "write_interval": args.write_interval, "calls": args.calls, "reps": args.reps,
        "us_per_call": {k: round(v, 1) for k, v in best.items()},
        "extend_speedup": round(best["torchrl_extend"] / best["staged_extend"], 2),
        "sample_speedup": round(best["torchrl_sample"] / best["staged_sample"], 2),
    }
    print(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
