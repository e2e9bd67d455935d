"""Compare methods (dsc, ddpg, td3, or any other) from their runs or committed records: a table and Figure 1.

    python recipes/compare.py multirun/dsc/point_maze/DATE multirun/ddpg/point_maze/DATE
    python recipes/compare.py benchmarks/results --out benchmarks/results/comparison
    python recipes/compare.py outputs/ --budgets 100 200 300 --ignore-key agent.learner

Every run found under the given folders (a folder holding metrics.csv: a run directory, or a committed record
benchmarks/results/runs/<stem>/metrics.csv with benchmarks/results/<stem>.json) is grouped by task, method
(whatever method the runs name) and configuration: runs whose configs differ in a key other than seed, episode
budget, run directory, logging, checkpoint and thread keys are separate groups, named e.g. dsc,
dsc[policy_over_options.eps_annealing_decisions=1000], or dsc@original for runs named <task>@original_...
Writes into OUT (default ./comparison):

* ``comparison.md`` (also printed) and ``comparison.json``: per task, for each group and each seed the first goal
  hit (first episode with train/success 1), the episodes to --threshold eval success (first episode at which the
  mean of the last --window evaluations reaches it), the final eval success (mean of the last --last
  evaluations), the skills and the wall time, and their median over the seeds; the exact definitions are
  written above the tables (and under "definitions" in the JSON). --budgets adds success@B columns.
* ``learning_curves_<task>.png``: eval success and eval return per episode, the median over each group's seeds
  with the 25th-75th percentile band, each seed smoothed over its last --smooth evaluations;
  ``skills_over_time_<task>.png`` for the groups that chain skills.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

os.environ.setdefault("RL_LOGGING_LEVEL", "WARNING")

from torchrl_dsc.plotting import (  # noqa: E402
    compare_runs,
    comparison_definitions,
    comparison_markdown,
    find_runs,
    group_runs,
    plot_learning_curves,
    plot_skills_over_time,
    save_figure,
)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    p.add_argument("dirs", type=Path, nargs="+", help="run directories, folders of runs, or benchmarks/results")
    p.add_argument("--out", type=Path, default=Path("comparison"), help="output folder (default: ./comparison)")
    p.add_argument("--threshold", type=float, default=0.8, help="eval success threshold (default 0.8)")
    p.add_argument("--window", type=int, default=10,
                   help="evaluations averaged for the threshold and success@B (default 10)")
    p.add_argument("--last", type=int, default=20, help="evaluations averaged for the final success (default 20)")
    p.add_argument("--budgets", type=int, nargs="+", default=[], help="episode budgets for success@B columns")
    p.add_argument("--smooth", type=int, default=10,
                   help="each seed's trailing-mean window, in evaluations, in the figures (default 10)")
    p.add_argument("--ignore-key", action="append", default=[], metavar="KEY",
                   help="a config key that does not split groups (repeatable; covers the keys below it)")
    p.add_argument("--by-method", action="store_true", help="group by task and method only, not by config")
    p.add_argument("--svg", action="store_true", help="also write the figures as SVG")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    runs = []
    for d in args.dirs:
        if not d.is_dir():
            print(f"error: {d} is not a directory", file=sys.stderr)
            return 2
        found = find_runs(d)
        if not found:
            print(f"warning: no run (a folder holding metrics.csv) under {d}", file=sys.stderr)
        runs.extend(found)
    seen, unique = set(), []
    for r in runs:  # the same run given twice (a folder and its parent) counts once
        if r.path.resolve() not in seen:
            seen.add(r.path.resolve())
            unique.append(r)
    if not unique:
        print("error: no runs to compare", file=sys.stderr)
        return 2
    groups = group_runs(unique, args.ignore_key, by_config=not args.by_method)
    rows = compare_runs(groups, args.budgets, window=args.window, threshold=args.threshold, last=args.last)
    markdown = comparison_markdown(rows, args.budgets, window=args.window, threshold=args.threshold,
                                   last=args.last)

    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    figures = []
    for task in dict.fromkeys(g.task for g in groups):
        here = [g for g in groups if g.task == task]
        name = task or "unknown_task"
        fig = plot_learning_curves(here, task=task, smooth=args.smooth)
        figures.append(str(save_figure(fig, out / f"learning_curves_{name}.png", svg=args.svg)))
        chaining = [g for g in here if g.learns_skills]
        if chaining:
            fig = plot_skills_over_time(chaining, task=task)
            figures.append(str(save_figure(fig, out / f"skills_over_time_{name}.png", svg=args.svg)))
    (out / "comparison.md").write_text(markdown)
    report = {
        "threshold": args.threshold,
        "window": args.window,
        "last": args.last,
        "budgets": [int(b) for b in args.budgets],
        "smooth": args.smooth,
        "definitions": comparison_definitions(args.window, args.threshold, args.last),
        "rows": rows,
        "figures": figures,
    }
    (out / "comparison.json").write_text(json.dumps(report, indent=2))
    print(markdown)
    print(f"written: {', '.join(figures)}, {out / 'comparison.md'}, {out / 'comparison.json'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
