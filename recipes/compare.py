"""Compare methods (DSC, DDPG, TD3, ...) from their run or multirun directories: Figure 1 and a table.

    python recipes/compare.py multirun/dsc/point_maze/DATE multirun/ddpg/point_maze/DATE --budgets 100 200 300

Every run found under the given folders (a folder holding metrics.csv) is grouped by task and by method (from
its summary.json, else its config, else the path). Writes into OUT (default ./comparison):

* ``learning_curves_<task>.png``: median test return per episode over seeds with a one-std band, one line per
  method (episodes without an evaluation, NaN in eval/return, are skipped);
* ``comparison.md`` and ``comparison.json``: per task and method, the eval success at each episode budget, the
  episodes to first reach the success threshold and the number of seeds, with the exact definitions written
  above the table (and under "definitions" in the JSON).

The markdown table is also printed to stdout.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from torchrl_dsc.plotting import (
    compare_runs,
    comparison_definitions,
    comparison_markdown,
    find_runs,
    plot_learning_curves,
    save_figure,
)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    p.add_argument("dirs", type=Path, nargs="+", help="run or multirun directories, of one or more methods")
    p.add_argument("--out", type=Path, default=Path("comparison"), help="output folder (default: ./comparison)")
    p.add_argument("--budgets", type=int, nargs="+", default=None,
                   help="episode budgets for the success columns (default: a third, two thirds and all of "
                        "the shortest run)")
    p.add_argument("--window", type=int, default=10, help="evaluated episodes averaged per budget (default 10)")
    p.add_argument("--threshold", type=float, default=0.8, help="success threshold (default 0.8)")
    p.add_argument("--key", default="eval/return", help="metric of the learning curves (default eval/return)")
    p.add_argument("--smooth", type=int, default=1, help="moving-average window of the learning curves")
    p.add_argument("--svg", action="store_true", help="also write the figures as SVG")
    return p


def _default_budgets(runs) -> list[int]:
    lengths = [int(max(r.column("episode"))) for r in runs if r.metrics]
    n = min(lengths) if lengths else 0
    return sorted({b for b in (n // 3, 2 * n // 3, n) if b > 0}) or [1]


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    runs = []
    for d in args.dirs:
        if not d.is_dir():
            print(f"error: {d} is not a directory", file=sys.stderr)
            return 2
        found = find_runs(d)
        if not found:
            print(f"warning: no run directory (one holding metrics.csv) under {d}", file=sys.stderr)
        runs.extend(found)
    seen, unique = set(), []
    for r in runs:  # the same run given twice (a folder and its parent) counts once
        if r.path.resolve() not in seen:
            seen.add(r.path.resolve())
            unique.append(r)
    runs = unique
    if not runs:
        print("error: no runs to compare", file=sys.stderr)
        return 2
    budgets = args.budgets or _default_budgets(runs)
    rows = compare_runs(runs, budgets, window=args.window, threshold=args.threshold)
    markdown = comparison_markdown(rows, budgets, window=args.window, threshold=args.threshold)

    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    figures = []
    for task in sorted({r.task or "?" for r in runs}):
        by_method: dict[str, list] = {}
        for r in runs:
            if (r.task or "?") == task:
                by_method.setdefault(r.method, []).append(r)
        fig = plot_learning_curves(dict(sorted(by_method.items())), key=args.key,
                                   task=None if task == "?" else task, smooth=args.smooth)
        figures.append(str(save_figure(fig, out / f"learning_curves_{task}.png", svg=args.svg)))
    (out / "comparison.md").write_text(markdown)
    report = {
        "budgets": [int(b) for b in budgets],
        "window": args.window,
        "threshold": args.threshold,
        "definitions": comparison_definitions(args.window, args.threshold),
        "rows": rows,
        "figures": figures,
    }
    (out / "comparison.json").write_text(json.dumps(report, indent=2))
    print(markdown)
    print(f"written: {', '.join(figures)}, {out / 'comparison.md'}, {out / 'comparison.json'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
