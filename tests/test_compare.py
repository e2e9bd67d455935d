"""recipes/compare.py and the comparison helpers of torchrl_dsc.plotting, on synthetic runs and records.

The synthetic runs are evaluated every second episode (odd episodes hold NaN), so every number below can be
worked out by hand (15 evaluations in 30 episodes):

dsc, point_maze, seeds 0, 1, 2 (30 episodes; wall time 100, 200, 300 s; 1, 2, 3 skills at the end):
    first goal hit (train/success 1 from episode 3 + 5 * seed; seed 2 never): 3, 8, never -> median 8, 2/3
    eval/success 1 from episode 10, 20, never. Episodes to 0.8 (mean of the last 10 evaluations >= 0.8):
    seed 0 at episode 24 (evaluations 6..24 hold eight 1s), seeds 1 and 2 never -> median never, 1/3
    final eval success (last 20 evaluations: all 15): 11/15, 6/15, 0 -> median 0.4
ddpg, point_maze, seeds 0 and 1 (30 episodes, flat): first hit 2; eval/success 0.5 from episode 6 ->
    never 0.8; final 13 * 0.5 / 15; no skills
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
NEVER = 10**9


def write_metrics(run_dir: Path, episodes: int, success, *, first_hit: int = NEVER, skills: int = 0,
                  flat: bool = False, seed: int = 0) -> Path:
    run_dir.mkdir(parents=True, exist_ok=True)
    with open(run_dir / "metrics.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        for e in range(1, episodes + 1):
            ev = e % 2 == 0
            w.writerow({
                "episode": e, "steps": 10 * e, "train/return": -float(e), "train/success": float(e >= first_hit),
                "train/length": 10, "eval/return": -100.0 + e + seed if ev else float("nan"),
                "eval/success": success(e) if ev else float("nan"), "options/count": skills if e > 1 else 0,
                "options/pending": 0 if flat else 1, "policy_over_options/epsilon": 0.1, "time/steps_per_s": 1.0,
                "time/wall": float(e),
            })
    return run_dir


def write_run(run_dir: Path, method: str, seed: int, episodes: int, success, *, wall: float | None = None,
              **kw) -> Path:
    write_metrics(run_dir, episodes, success, seed=seed, **kw)
    summary = {"task": "point_maze", "method": method, "seed": seed, "episodes": episodes}
    if wall is not None:
        summary["wall_time_s"] = wall
    (run_dir / "summary.json").write_text(json.dumps(summary))
    return run_dir


def write_record(results: Path, stem: str, command: str, *, wall: float = 50.0, **kw) -> Path:
    """``results/runs/<stem>/metrics.csv`` and ``results/<stem>.json``, as benchmarks/results holds them."""
    info = P.parse_run_name(stem)
    write_metrics(results / "runs" / stem, 30, lambda e: float(e >= 10), seed=info["seed"], **kw)
    record = {"task": info["task"], "method": info["method"], "seed": info["seed"], "command": command,
              "commit": "abc1234", "episodes_completed": 30, "wall_time_s": wall}
    (results / f"{stem}.json").write_text(json.dumps(record))
    return results / "runs" / stem


@pytest.fixture
def multiruns(tmp_path):
    dsc = tmp_path / "multirun" / "dsc"
    for seed, (hit, solved) in enumerate(((3, 10), (8, 20), (NEVER, NEVER))):
        write_run(dsc / f"{seed}_seed{seed}", "dsc", seed, 30, lambda e, s=solved: float(e >= s), first_hit=hit,
                  skills=seed + 1, wall=100.0 * (seed + 1))
    ddpg = tmp_path / "multirun" / "ddpg"
    for seed in (0, 1):
        write_run(ddpg / f"{seed}_seed{seed}", "ddpg", seed, 30, lambda e: 0.5 * (e >= 6), first_hit=2, flat=True,
                  wall=60.0)
    return dsc, ddpg


def test_per_seed_numbers():
    rows = [{"episode": e, "train/success": float(e in (4, 5)), "eval/success": float(e >= 3)} for e in range(1, 9)]
    assert P.first_goal_hit(rows) == 4
    assert P.episodes_to_threshold(rows, 0.5, window=4) == 4  # evaluations 1..4: two of four
    assert P.final_eval_success(rows, last=5) == 1.0 and P.final_eval_success(rows, last=8) == 0.75
    assert P.first_goal_hit([{"episode": 1, "train/success": 0.0}]) is None
    assert P.final_eval_success([{"episode": 1}]) is None


def test_compare_runs_exact_numbers(multiruns):
    dsc, ddpg = multiruns
    rows = P.compare_runs(P.find_runs(dsc) + P.find_runs(ddpg), budgets=[10, 30])
    assert [(r["task"], r["group"], r["seeds"]) for r in rows] == [("point_maze", "ddpg", 2), ("point_maze", "dsc", 3)]
    ddpg_row, dsc_row = rows
    per_seed = [(s["seed"], s["episodes"], s["first_goal_hit"], s["episodes_to_threshold"], s["skills"],
                 s["wall_time_s"]) for s in dsc_row["per_seed"]]
    assert per_seed == [(0, 30, 3, 24, 1, 100.0), (1, 30, 8, None, 2, 200.0), (2, 30, None, None, 3, 300.0)]
    assert [s["final_eval_success"] for s in dsc_row["per_seed"]] == pytest.approx([11 / 15, 6 / 15, 0.0])
    assert dsc_row["median"] == {
        "first_goal_hit": 8.0, "episodes_to_threshold": None, "final_eval_success": pytest.approx(0.4),
        "skills": 2.0, "wall_time_s": 200.0,
        # success@10: evaluations 2..10 (seed 0: 1/5), success@30: the last 10 (seed 0: 1, seed 1: 6/10, seed 2: 0)
        "success_at": {"10": {"median": 0.0, "n": 3}, "30": {"median": pytest.approx(0.6), "n": 3}}}
    assert dsc_row["reached"] == {"first_goal_hit": 2, "episodes_to_threshold": 1}
    assert ddpg_row["median"]["first_goal_hit"] == 2.0 and ddpg_row["median"]["episodes_to_threshold"] is None
    assert ddpg_row["median"]["final_eval_success"] == pytest.approx(6.5 / 15)
    assert ddpg_row["median"]["skills"] is None  # a flat baseline learns no skills
    assert ddpg_row["seed_values"] == [0, 1]
    # another window and threshold: seeds 0 and 1 reach 0.5 over 2 evaluations at episodes 10 and 20
    rows = P.compare_runs(P.find_runs(dsc), window=2, threshold=0.5)
    assert [s["episodes_to_threshold"] for s in rows[0]["per_seed"]] == [10, 20, None]
    assert rows[0]["median"]["episodes_to_threshold"] == 20.0


def test_censored_median_counts_never_as_latest():
    rows = [{"episode": e, "train/success": float(e >= h)} for h in (2,) for e in range(1, 4)]
    never = [{"episode": e, "train/success": 0.0} for e in range(1, 4)]
    groups = P.group_runs([P.Run(Path(f"r{i}"), m, summary={"task": "t", "method": "m", "seed": i})
                           for i, m in enumerate((rows, rows, never))])
    assert P.compare_runs(groups)[0]["median"]["first_goal_hit"] == 2.0  # two of three hit at episode 2
    groups = P.group_runs([P.Run(Path(f"r{i}"), m, summary={"task": "t", "method": "m", "seed": i})
                           for i, m in enumerate((rows, never))])
    assert P.compare_runs(groups)[0]["median"]["first_goal_hit"] is None  # the median of 2 and never


def test_markdown_tables(multiruns):
    dsc, ddpg = multiruns
    rows = P.compare_runs(P.find_runs(dsc) + P.find_runs(ddpg))
    md = P.comparison_markdown(rows)
    lines = md.splitlines()
    assert "### Point-Maze (`point_maze`)" in lines
    assert "- first goal hit: the first episode whose train/success is 1." in lines
    assert "| `dsc` | 3 | 8 (2/3) | \u2014 (1/3) | 0.400 | 2 | 3.3 min |" in lines
    assert "| `ddpg` | 2 | 2 (2/2) | \u2014 (0/2) | 0.433 | \u2014 | 60 s |" in lines
    assert "| `dsc` | 0 | 30 | 3 | 24 | 0.733 | 1 | 100 s |" in lines
    assert "| `dsc` | 2 | 30 | \u2014 | \u2014 | 0.000 | 3 | 5.0 min |" in lines
    assert sum(ln.startswith("| `") for ln in lines) == 2 + 5  # the groups' medians, then every seed


def test_records_are_runs_grouped_by_preset_variant_and_command(tmp_path):
    results = tmp_path / "results"
    for seed in (0, 1):
        write_record(results, f"point_maze_dsc_seed{seed}",
                     f"python recipes/dsc.py +task=point_maze seed={seed} episodes=30 num_threads=1 (a note)",
                     first_hit=4, skills=2, wall=40.0 + seed)
    write_record(results, "point_maze@original_dsc_seed0", "python recipes/dsc.py +task=point_maze seed=0")
    write_record(results, "point_maze_dsc_seed0_tau1e-3_e70e097", "python recipes/dsc.py +task=point_maze seed=0")
    write_record(results, "point_maze_dsc_seed5", "python recipes/dsc.py +task=point_maze seed=5 agent.tau=1e-3")
    write_record(results, "point_maze_hac_seed0", "python recipes/hac.py +task=point_maze seed=0", flat=True)
    write_record(results, "four_rooms_key_dsc_seed0", "python recipes/dsc.py +task=four_rooms_key seed=0")
    (results / "update_speed.json").write_text("{}")  # other records beside them are not runs
    runs = P.find_runs(results)
    assert len(runs) == 7
    record = next(r for r in runs if r.name == "point_maze_dsc_seed1")
    assert (record.task, record.method, record.seed, record.wall_time) == ("point_maze", "dsc", 1, 41.0)
    assert record.overrides == {"task": "point_maze", "seed": 1, "episodes": 30, "num_threads": 1}
    rows = P.compare_runs(runs)
    assert [(r["task"], r["group"], r["seed_values"]) for r in rows] == [
        ("four_rooms_key", "dsc", [0]),
        ("point_maze", "dsc", [0, 1]),
        ("point_maze", "dsc@original", [0]),
        ("point_maze", "dsc[agent.tau=0.001]", [5]),
        ("point_maze", "dsc[variant=tau1e-3_e70e097]", [0]),
        ("point_maze", "hac", [0]),  # any method the runs name
    ]
    assert rows[1]["median"]["first_goal_hit"] == 4.0 and rows[1]["median"]["wall_time_s"] == 40.5
    assert rows[1]["median"]["episodes_to_threshold"] == 24.0 and rows[1]["median"]["skills"] == 2.0
    assert rows[-1]["median"]["skills"] is None


def test_compare_cli(multiruns, tmp_path):
    dsc, ddpg = multiruns
    out = tmp_path / "cmp"
    proc = subprocess.run(
        [sys.executable, str(REPO / "recipes" / "compare.py"), str(dsc), str(ddpg), str(dsc / "0_seed0"), "--out",
         str(out), "--budgets", "30", "--svg"], capture_output=True, text=True, timeout=120, cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    assert "| `dsc` | 3 | 8 (2/3) | \u2014 (1/3) | 0.400 | 2 | 3.3 min | 0.600 (n=3) |" in proc.stdout
    png = (out / "learning_curves_point_maze.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5_000
    assert (out / "learning_curves_point_maze.svg").is_file()
    assert (out / "skills_over_time_point_maze.png").is_file()
    assert (out / "comparison.md").read_text() in proc.stdout
    report = json.loads((out / "comparison.json").read_text())
    assert (report["threshold"], report["window"], report["last"], report["budgets"]) == (0.8, 10, 20, [30])
    assert {"first_goal_hit", "episodes_to_threshold", "final_eval_success", "skills", "wall_time_s",
            "median"} <= set(report["definitions"])
    by_group = {r["group"]: r for r in report["rows"]}
    assert set(by_group) == {"dsc", "ddpg"} and by_group["dsc"]["seeds"] == 3  # 0_seed0 given twice counts once
    assert by_group["dsc"]["median"]["first_goal_hit"] == 8.0
    assert [s["episodes_to_threshold"] for s in by_group["dsc"]["per_seed"]] == [24, None, None]
    assert by_group["ddpg"]["median"]["final_eval_success"] == pytest.approx(6.5 / 15)
    # the figure: median over seeds, each seed smoothed over its last 10 evaluations
    fig = P.plot_learning_curves(P.group_runs(P.find_runs(dsc)), smooth=10)
    ax = fig.axes[1]
    assert ax.get_title() == "eval/return, mean of last 10"
    assert list(ax.lines[0].get_xdata()) == list(range(2, 31, 2))
    assert list(ax.lines[0].get_ydata())[:2] == [-97.0, -96.0]  # seed 1: -97, then (-97 + -95) / 2
    assert not math.isnan(ax.lines[0].get_ydata()[-1])
    bad = subprocess.run([sys.executable, str(REPO / "recipes" / "compare.py"), str(tmp_path / "missing")],
                         capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert bad.returncode == 2 and "error:" in bad.stderr
