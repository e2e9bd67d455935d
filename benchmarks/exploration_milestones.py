"""How far exploration got, and when: read from the global option's replay buffer in each run's checkpoint.

    python benchmarks/exploration_milestones.py RUN_DIR [RUN_DIR ...] [--milestone x 6] [--milestone y 4] ...

The global option's buffer holds every primitive step of a run, in order (its capacity, 1e6, is never reached in
the paper's budgets), so row ``i`` is step ``i``. For each run directory this prints, as JSON, the first step at
which the agent's position passed each milestone (``x > 6``: the end of Point-Maze's bottom rung; ``y > 4``: its
right column; ``y > 6``: its top rung, the defaults), the share of steps past each milestone and the largest x and
y reached. It needs a checkpoint written with buffers (``save_replay_buffers=true``, the default).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from torchrl_dsc.checkpoint import load_checkpoint

AXES = {"x": 0, "y": 1}


def _observations(payload: dict, path: Path) -> torch.Tensor:
    buffers = payload["agent"].get("buffers")
    if not buffers or "0" not in buffers:
        raise SystemExit(f"{path}: no replay buffer of the global option (checkpoint written without buffers)")

    def leaves(d, prefix=()):
        for k, v in d.items():
            if isinstance(v, dict):
                yield from leaves(v, (*prefix, k))
            else:
                yield (*prefix, k), v

    found = [v for k, v in leaves(buffers["0"]) if k[-1] == "observation" and "next" not in k]
    if len(found) != 1:
        raise SystemExit(f"{path}: expected one observation tensor in the global option's buffer, found {len(found)}")
    return found[0]


def milestones(run_dir: Path, marks: list[tuple[str, float]]) -> dict:
    path = run_dir / "checkpoint.pt"
    payload = load_checkpoint(path)
    obs = _observations(payload, path)
    steps = min(int(payload["total_steps"]), obs.shape[0])
    xy = obs[:steps, :2].float()
    out: dict = {"run_dir": str(run_dir), "episode": int(payload["episode"]), "steps": steps}
    for axis, value in marks:
        past = xy[:, AXES[axis]] > value
        idx = past.nonzero()
        out[f"first_step_{axis}_gt_{value:g}"] = int(idx[0]) if len(idx) else None
        out[f"share_{axis}_gt_{value:g}"] = round(float(past.float().mean()), 4)
    out["max_x"], out["max_y"] = round(float(xy[:, 0].max()), 2), round(float(xy[:, 1].max()), 2)
    return out


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("run_dirs", type=Path, nargs="+")
    p.add_argument("--milestone", nargs=2, action="append", metavar=("AXIS", "VALUE"),
                   help="x or y and a threshold; repeatable (default: x 6, y 4, y 6)")
    args = p.parse_args(argv)
    marks = [("x", 6.0), ("y", 4.0), ("y", 6.0)]
    if args.milestone:
        marks = []
        for axis, value in args.milestone:
            if axis not in AXES:
                p.error(f"--milestone: axis must be x or y, got {axis!r}")
            marks.append((axis, float(value)))
    print(json.dumps([milestones(d, marks) for d in args.run_dirs], indent=1))


if __name__ == "__main__":
    main()
