"""Redraw the figures of a run, or of every run of a Hydra multirun, from the files they wrote.

    python recipes/plot.py outputs/dsc/point_maze/seed0_2026-01-01_12-00-00
    python recipes/plot.py multirun/dsc/point_maze/2026-01-01_12-00-00 --ablation options.max_skills
    python recipes/plot.py multirun/dsc/point_maze/2026-01-01_12-00-00 --svg --out figures/point_maze

For each run found (a folder holding metrics.csv): initiation_sets, trajectories, learning_curve and
skills_over_time into RUN/plots (or OUT/<run's path below the given folder>). With several runs, also, into
DIR/plots (or OUT): learning_curves.png (median test return and success over seeds, one line per method) and
skills_over_time.png across seeds; with --ablation KEY, ablation_<KEY>.png (mean training return against the
value of KEY read from each job's .hydra/overrides.yaml, else its config), its table on stdout, and
learning_curves_by_<KEY>.png (one line per value of KEY).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from pathlib import Path

os.environ.setdefault("RL_LOGGING_LEVEL", "WARNING")

from torchrl_dsc.plotting import (  # noqa: E402
    ablation_table,
    find_runs,
    plot_ablation,
    plot_learning_curves,
    plot_run,
    plot_skills_over_time,
    save_figure,
)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    p.add_argument("dir", type=Path, help="a run directory or a Hydra multirun directory")
    p.add_argument("--svg", action="store_true", help="also write every figure as SVG")
    p.add_argument("--out", type=Path, default=None, help="where to write (default: DIR/plots, RUN/plots)")
    p.add_argument("--ablation", action="append", default=[], metavar="KEY",
                   help="a swept config key, e.g. options.max_skills, task.buffer_length (repeatable)")
    p.add_argument("--skip-runs", action="store_true", help="only the figures across runs")
    p.add_argument("--smooth", type=int, default=1, help="moving-average window of the learning curves")
    return p


def _hashable(value):
    try:
        hash(value)
    except TypeError:  # a list value such as agent.hidden_sizes=[64,64]
        return str(value)
    return value


def _ordered(groups: dict) -> list:
    values = list(groups)
    numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)
    return sorted(values) if numeric else values


def _slug(key: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in key)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    root: Path = args.dir
    if not root.is_dir():
        print(f"error: {root} is not a directory", file=sys.stderr)
        return 2
    runs = find_runs(root)
    if not runs:
        print(f"error: no run directory (one holding metrics.csv) under {root}", file=sys.stderr)
        return 2

    if not args.skip_runs:
        for run in runs:
            out = None
            if args.out is not None:
                out = args.out / run.path.relative_to(root) if run.path != root else args.out
            written = plot_run(run.path, svg=args.svg, out_dir=out)
            print(f"{run.path}: " + (", ".join(str(p) for p in written.values()) or "nothing to draw"))

    if len(runs) > 1 or args.ablation:
        out = args.out if args.out is not None else root / "plots"
        by_method: dict[str, list] = {}
        for run in runs:
            by_method.setdefault(run.method, []).append(run)
        tasks = sorted({r.task for r in runs if r.task})
        task = tasks[0] if len(tasks) == 1 else None
        if len(tasks) > 1:
            print(f"warning: runs of several tasks ({', '.join(tasks)}) are drawn together", file=sys.stderr)
        fig = plot_learning_curves(by_method, key=("eval/return", "eval/success"), task=task, smooth=args.smooth)
        print(save_figure(fig, out / "learning_curves.png", svg=args.svg))
        fig = plot_skills_over_time(by_method, task=task)
        print(save_figure(fig, out / "skills_over_time.png", svg=args.svg))
        for key in args.ablation:
            groups: dict = {}
            missing = [r for r in runs if r.value(key) is None]
            for run in runs:
                if run.value(key) is not None:
                    groups.setdefault(_hashable(run.value(key)), []).append(run)
            if missing:
                print(f"warning: {len(missing)} run(s) have no value for {key}: "
                      + ", ".join(str(r.path) for r in missing), file=sys.stderr)
            if not groups:
                print(f"error: no run has a value for {key}", file=sys.stderr)
                return 2
            fig = plot_ablation(groups, xlabel=key, task=task)
            print(save_figure(fig, out / f"ablation_{_slug(key)}.png", svg=args.svg))
            curves = {f"{key}={value}": groups[value] for value in _ordered(groups)}
            fig = plot_learning_curves(curves, key=("eval/return", "eval/success"), task=task, smooth=args.smooth)
            print(save_figure(fig, out / f"learning_curves_by_{_slug(key)}.png", svg=args.svg))
            print(f"\n| {key} | seeds | mean train/return per episode (mean over seeds) | std over seeds |")
            print("|---|---|---|---|")
            for row in ablation_table(groups):
                print(f"| {row['value']} | {row['n']} | {row['mean']:.3f} | {row['std']:.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
