"""Redraw the figures of a run, or of every run under a folder, from the files they wrote.

    python recipes/plot.py outputs/dsc/point_maze/seed0_2026-01-01_12-00-00
    python recipes/plot.py multirun/dsc/point_maze/2026-01-01_12-00-00 --ablation options.max_skills
    python recipes/plot.py outputs/ --svg --out figures/
    python recipes/plot.py RUN --out benchmarks/results/figures/four_rooms_key_dsc_seed0_initiation_sets.png

For each run found (a folder holding metrics.csv): initiation_sets, trajectories, learning_curve and
skills_over_time into RUN/plots (or OUT/<run's path below the given folder>); a run that chains no skills (a
flat baseline) gets neither initiation sets nor skills. --only NAME (repeatable) draws only those, --prefix
puts a text before each file name. With --out FILE.png (one run): the one figure that --only names, or whose
name ends the file name (..._initiation_sets.png), written to FILE.png.

With several runs, the runs are grouped by task, method and configuration (runs whose configs differ in a key
other than seed, episode budget, run directory, logging, checkpoint and thread keys are separate groups, named
e.g. dsc, dsc[agent.tau=0.001] or dsc@original for folders named <task>@original_...), the groups are
printed, and for each task into DIR/plots (or OUT): learning_curves_<task>.png (eval success and eval return:
median over seeds with the 25th-75th percentile band, each seed smoothed over its last --smooth evaluations)
and skills_over_time_<task>.png (groups that chain skills). With --ablation KEY, per task and method:
ablation_<KEY>_<task>_<method>.png (median training return per run against KEY's value, from each job's
overrides, else its config), its table on stdout, and learning_curves_by_<KEY>_<task>_<method>.png.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from pathlib import Path

os.environ.setdefault("RL_LOGGING_LEVEL", "WARNING")

from torchrl_dsc.plotting import (  # noqa: E402
    RUN_FIGURES,
    ablation_table,
    find_runs,
    group_runs,
    plot_ablation,
    plot_learning_curves,
    plot_run,
    plot_skills_over_time,
    run_figure,
    save_figure,
)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    p.add_argument("dir", type=Path, help="a run directory, or a folder of runs (a multirun, outputs/, records)")
    p.add_argument("--out", type=Path, default=None,
                   help="where to write: a folder (default: DIR/plots, RUN/plots), or FILE.png for one figure")
    p.add_argument("--only", action="append", default=[], choices=RUN_FIGURES, metavar="NAME",
                   help=f"per-run figures to draw (repeatable; default all: {', '.join(RUN_FIGURES)})")
    p.add_argument("--prefix", default="", help="text put before each per-run file name")
    p.add_argument("--svg", action="store_true", help="also write every figure as SVG")
    p.add_argument("--ablation", action="append", default=[], metavar="KEY",
                   help="a swept config key, e.g. options.max_skills, task.buffer_length (repeatable)")
    p.add_argument("--skip-runs", action="store_true", help="only the figures across runs")
    p.add_argument("--smooth", type=int, default=10,
                   help="each seed's trailing-mean window, in evaluations, in the figures across runs (default 10)")
    p.add_argument("--ignore-key", action="append", default=[], metavar="KEY",
                   help="a config key that does not split groups (repeatable; covers the keys below it)")
    p.add_argument("--by-method", action="store_true", help="group by task and method only, not by config")
    return p


def _error(text: str) -> int:
    print(f"error: {text}", file=sys.stderr)
    return 2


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


def _one_figure(args, runs) -> int:
    """--out FILE.png: one figure of one run."""
    if len(runs) != 1:
        return _error(f"--out {args.out} names one file, but {args.dir} holds {len(runs)} runs; give one run")
    names = args.only or [n for n in RUN_FIGURES if args.out.stem.endswith(n)]
    if len(names) != 1:
        return _error(f"--out {args.out}: say which figure with --only ({', '.join(RUN_FIGURES)}), or end the file "
                      f"name with one of them")
    fig = run_figure(runs[0], names[0])
    if fig is None:
        return _error(f"{runs[0].path} has no {names[0]} figure (see the log line above)")
    print(save_figure(fig, args.out, svg=args.svg or args.out.suffix.lower() == ".svg"))
    return 0


def _ablation(args, out: Path, groups, key: str) -> int:
    by_bucket: dict[tuple, list] = {}
    for g in groups:
        by_bucket.setdefault((g.task, g.method), []).extend(g.runs)
    for (task, method), runs in by_bucket.items():
        values: dict = {}
        missing = [r for r in runs if r.value(key) is None]
        for run in runs:
            if run.value(key) is not None:
                values.setdefault(_hashable(run.value(key)), []).append(run)
        if not values:
            continue
        if missing:
            print(f"warning: {len(missing)} {task} {method} run(s) have no value for {key}: "
                  + ", ".join(str(r.path) for r in missing), file=sys.stderr)
        others = group_runs([r for rs in values.values() for r in rs], [*args.ignore_key, key])
        if len(others) > 1:
            print(f"warning: {task} {method}: the runs differ in more than {key} ("
                  + ", ".join(g.label for g in others) + "); they are pooled by its value", file=sys.stderr)
        stem = f"{_slug(key)}_{task or 'unknown_task'}_{method}"
        fig = plot_ablation(values, xlabel=key, task=task)
        print(save_figure(fig, out / f"ablation_{stem}.png", svg=args.svg))
        curves = {f"{key}={value}": values[value] for value in _ordered(values)}
        fig = plot_learning_curves(curves, task=task, smooth=args.smooth)
        print(save_figure(fig, out / f"learning_curves_by_{stem}.png", svg=args.svg))
        print(f"\n{task} {method}\n\n| {key} | seeds | mean train/return per episode: median over seeds | "
              "25th percentile | 75th percentile |")
        print("|---|---|---|---|---|")
        for row in ablation_table(values):
            print(f"| {row['value']} | {row['n']} | {row['median']:.3f} | {row['q25']:.3f} | {row['q75']:.3f} |")
    if not by_bucket or all(all(r.value(key) is None for r in rs) for rs in by_bucket.values()):
        return _error(f"no run has a value for {key}")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    root: Path = args.dir
    if not root.is_dir():
        return _error(f"{root} is not a directory")
    runs = find_runs(root)
    if not runs:
        return _error(f"no run directory (one holding metrics.csv) under {root}")
    if args.out is not None and args.out.suffix.lower() in (".png", ".svg"):
        return _one_figure(args, runs)

    if not args.skip_runs:
        for run in runs:
            out = None
            if args.out is not None:
                out = args.out / run.path.relative_to(root) if run.path != root else args.out
            written = plot_run(run.path, svg=args.svg, out_dir=out, figures=args.only or None, prefix=args.prefix)
            print(f"{run.path}: " + (", ".join(str(p) for p in written.values()) or "nothing to draw"))

    if len(runs) > 1 or args.ablation:
        out = args.out if args.out is not None else root / "plots"
        groups = group_runs(runs, args.ignore_key, by_config=not args.by_method)
        tasks = list(dict.fromkeys(g.task for g in groups))
        for task in tasks:
            here = [g for g in groups if g.task == task]
            print(f"{task or 'unknown task'}: " + ", ".join(g.legend() for g in here))
            name = task or "unknown_task"
            fig = plot_learning_curves(here, task=task, smooth=args.smooth)
            print(save_figure(fig, out / f"learning_curves_{name}.png", svg=args.svg))
            chaining = [g for g in here if g.learns_skills]
            if chaining:
                fig = plot_skills_over_time(chaining, task=task)
                print(save_figure(fig, out / f"skills_over_time_{name}.png", svg=args.svg))
        for key in args.ablation:
            rc = _ablation(args, out, groups, key)
            if rc:
                return rc
    return 0


if __name__ == "__main__":
    sys.exit(main())
