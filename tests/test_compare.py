"""recipes/compare.py and the comparison helpers of torchrl_dsc.plotting, on synthetic run directories.

The synthetic runs are evaluated every second episode (odd episodes hold NaN), so every number below can be
worked out by hand:

dsc, seeds 0 and 1, 30 episodes; eval/success is 1 from episode 10 (seed 0) and from episode 20 (seed 1).
    success@10 (last 10 evals <= 10, i.e. episodes 2..10): seed 0: 1/5 = 0.2, seed 1: 0    -> 0.1 +- 0.1
    success@20 (episodes 2..20): seed 0: 6/10, seed 1: 1/10                                 -> 0.35 +- 0.25
    success@30 (episodes 12..30): seed 0: 1, seed 1: 6/10                                   -> 0.8 +- 0.2
    episodes to 0.8 (mean of the last 10 evals >= 0.8): seed 0 at episode 24 (evals 6..24 hold eight 1s), seed 1
    never (it would need episode 34) -> median 24, 1 of 2; with window 2 and threshold 0.5: 10 and 20 -> 15
ddpg, seeds 0 and 1 (30 episodes, success 0.5 from episode 6) and seed 2 (15 episodes, success 1 from 12):
    success@10: 0.3, 0.3, 0 -> 0.2 +- sqrt(0.02); success@20 and @30: seed 2 never got there -> 0.4, 0.5 (n=2)
    episodes to 0.8: seeds 0 and 1 never exceed 0.5; seed 2 has only 7 evaluations (< 10) -> none, 0 of 3
"""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from torchrl_dsc import plotting as P

REPO = Path(__file__).resolve().parents[1]
COLUMNS = (  # torchrl_dsc.trainer.METRICS (not imported: it would load torchrl into this fast test file)
    "episode", "steps", "train/return", "train/success", "train/length", "eval/return", "eval/success",
    "options/count", "options/pending", "policy_over_options/epsilon", "time/steps_per_s", "time/wall",
)


def write_run(run_dir: Path, method: str, seed: int, episodes: int, success, summary: bool = True) -> Path:
    run_dir.mkdir(parents=True, exist_ok=True)
    with open(run_dir / "metrics.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        for e in range(1, episodes + 1):
            ev = e % 2 == 0
            w.writerow({
                "episode": e, "steps": 10 * e, "train/return": -float(e), "train/success": 0.0, "train/length": 10,
                "eval/return": -100.0 + e + seed if ev else float("nan"),
                "eval/success": success(e) if ev else float("nan"), "options/count": 0, "options/pending": 0,
                "policy_over_options/epsilon": 0.1, "time/steps_per_s": 1.0, "time/wall": float(e),
            })
    if summary:
        (run_dir / "summary.json").write_text(json.dumps({"task": "point_maze", "method": method, "seed": seed,
                                                          "episodes": episodes}))
    return run_dir


@pytest.fixture
def multiruns(tmp_path):
    dsc = tmp_path / "multirun" / "dsc"
    write_run(dsc / "0_seed0", "dsc", 0, 30, lambda e: float(e >= 10))
    write_run(dsc / "1_seed1", "dsc", 1, 30, lambda e: float(e >= 20))
    ddpg = tmp_path / "multirun" / "ddpg"
    write_run(ddpg / "0_seed0", "ddpg", 0, 30, lambda e: 0.5 * (e >= 6))
    write_run(ddpg / "1_seed1", "ddpg", 1, 30, lambda e: 0.5 * (e >= 6))
    write_run(ddpg / "2_seed2", "ddpg", 2, 15, lambda e: float(e >= 12))
    return dsc, ddpg


def test_compare_runs_exact_numbers(multiruns):
    dsc, ddpg = multiruns
    rows = P.compare_runs(P.find_runs(dsc) + P.find_runs(ddpg), budgets=[10, 20, 30])
    assert [(r["task"], r["method"], r["seeds"]) for r in rows] == [("point_maze", "ddpg", 3), ("point_maze", "dsc", 2)]
    ddpg_row, dsc_row = rows
    assert dsc_row["success_at"] == {
        "10": {"mean": pytest.approx(0.1), "std": pytest.approx(0.1), "n": 2},
        "20": {"mean": pytest.approx(0.35), "std": pytest.approx(0.25), "n": 2},
        "30": {"mean": pytest.approx(0.8), "std": pytest.approx(0.2), "n": 2},
    }
    assert dsc_row["episodes_to_threshold"] == {"median": 24.0, "reached": 1, "of": 2}
    assert ddpg_row["success_at"]["10"] == {"mean": pytest.approx(0.2), "std": pytest.approx(math.sqrt(0.02)),
                                            "n": 3}
    assert ddpg_row["success_at"]["20"] == {"mean": pytest.approx(0.4), "std": 0.0, "n": 2}
    assert ddpg_row["success_at"]["30"] == {"mean": pytest.approx(0.5), "std": 0.0, "n": 2}
    assert ddpg_row["episodes_to_threshold"] == {"median": None, "reached": 0, "of": 3}
    assert ddpg_row["seed_values"] == [0, 1, 2]
    # a shorter window and another threshold
    rows = P.compare_runs(P.find_runs(dsc), budgets=[20], window=2, threshold=0.5)
    assert rows[0]["success_at"]["20"]["mean"] == pytest.approx(0.75)  # seed 0: (1 + 1) / 2, seed 1: (0 + 1) / 2
    assert rows[0]["episodes_to_threshold"]["median"] == 15.0


def test_markdown_table(multiruns):
    dsc, ddpg = multiruns
    rows = P.compare_runs(P.find_runs(dsc) + P.find_runs(ddpg), budgets=[10, 30])
    md = P.comparison_markdown(rows, [10, 30])
    lines = md.splitlines()
    table = [ln for ln in lines if ln.startswith("|")]
    assert len(table) == 4  # header, rule, two methods
    assert "last 10 evaluated episodes with episode <= B" in md  # the definition above the table
    assert "| point_maze | ddpg | 3 | 0.200 \u00b1 0.141 (n=3) | 0.500 \u00b1 0.000 (n=2) | \u2014 | 0/3 |" in table
    assert "| point_maze | dsc | 2 | 0.100 \u00b1 0.100 (n=2) | 0.800 \u00b1 0.200 (n=2) | 24 | 1/2 |" in table
    none = P.comparison_markdown(P.compare_runs(P.find_runs(dsc), budgets=[99]), [99])
    assert "| \u2014 | 24 | 1/2 |" in none  # no seed ran 99 episodes


def test_method_from_config_or_path(tmp_path):
    cfg_run = write_run(tmp_path / "a" / "run", "x", 0, 4, lambda e: 0.0, summary=False)
    (cfg_run / ".hydra").mkdir()
    (cfg_run / ".hydra" / "config.yaml").write_text("method: td3\nseed: 3\ntask:\n  name: reacher\n")
    path_run = write_run(tmp_path / "outputs" / "ddpg" / "point_maze" / "seed0", "x", 0, 4, lambda e: 0.0,
                         summary=False)
    a, b = P.load_run(cfg_run), P.load_run(path_run)
    assert (a.method, a.task, a.seed) == ("td3", "reacher", 3)
    assert b.method == "ddpg"


def test_compare_cli(multiruns, tmp_path):
    dsc, ddpg = multiruns
    out = tmp_path / "cmp"
    proc = subprocess.run(
        [sys.executable, str(REPO / "recipes" / "compare.py"), str(dsc), str(ddpg), "--out", str(out),
         "--budgets", "10", "20", "30", "--svg"], capture_output=True, text=True, timeout=120, cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    assert "| point_maze | dsc | 2 | 0.100 \u00b1 0.100 (n=2) | 0.350 \u00b1 0.250 (n=2) | 0.800" in proc.stdout
    png = (out / "learning_curves_point_maze.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5_000
    assert (out / "learning_curves_point_maze.svg").is_file()
    assert (out / "comparison.md").read_text() in proc.stdout
    report = json.loads((out / "comparison.json").read_text())
    assert report["budgets"] == [10, 20, 30] and report["window"] == 10 and report["threshold"] == 0.8
    assert set(report["definitions"]) == {"success@B", "episodes_to_threshold", "seeds"}
    by_method = {r["method"]: r for r in report["rows"]}
    assert set(by_method) == {"dsc", "ddpg"}
    assert by_method["dsc"]["success_at"]["30"] == {"mean": 0.8, "std": 0.2, "n": 2}
    assert by_method["ddpg"]["success_at"]["10"] == {"mean": 0.2, "std": pytest.approx(math.sqrt(0.02)), "n": 3}
    assert by_method["ddpg"]["episodes_to_threshold"] == {"median": None, "reached": 0, "of": 3}
    # the figure: one median line per method, over the evaluated (even) episodes only
    fig = P.plot_learning_curves({m: P.find_runs(d) for m, d in (("ddpg", ddpg), ("dsc", dsc))})
    ax = fig.axes[0]
    assert len(ax.lines) == 2
    assert list(ax.lines[1].get_xdata()) == list(range(2, 31, 2))
    assert list(ax.lines[1].get_ydata())[:2] == [-97.5, -95.5]  # median of -100 + e + seed over seeds 0, 1
    bad = subprocess.run([sys.executable, str(REPO / "recipes" / "compare.py"), str(tmp_path / "missing")],
                         capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert bad.returncode == 2 and "error:" in bad.stderr
