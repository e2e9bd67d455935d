"""Record one run's figures as a file under benchmarks/results/, so long measurements can be finished across
sessions and anyone can see what produced them.

    python benchmarks/record_run.py RUN_DIR [--command "python recipes/dsc.py ..."] [--commit abc123 ...]
        [--preset original] [--episodes 100]

Writes ``benchmarks/results/<stem>.json`` and copies the run's ``metrics.csv`` to
``benchmarks/results/runs/<stem>/metrics.csv``, where the stem is ``<task>_<method>_seed<seed>`` (with a preset,
``<task>@<preset>_<method>_seed<seed>``). The record holds the command, the commits the run ran at (several when it
was resumed at another; read from the run's ``launches.log`` lines ``commit=...`` unless given), the episodes
completed, whether the run finished, and the figures the issues ask for: the first episode with a training success
(first goal hit), the first with a key pickup (tasks with a key: from ``train/key_pickups`` or, for runs without that
column, the global option's replay buffer in the checkpoint), the episode at which eval success first reached 0.8 (the
mean of the last 10 evaluations, as the trainer's summary and recipes/compare.py), the final eval success (mean of
the last 20 test rollouts), the number of skills, eval success at 100/200/300 episodes and the wall time.
``--episodes N`` records the figures of the first N episodes only (a budget chosen after the run went further).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import subprocess
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"


def _float(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        return math.nan


def _first(rows: list[dict], column: str) -> int | None:
    for r in rows:
        if _float(r.get(column, "nan")) > 0:
            return int(r["episode"])
    return None


def first_key_pickup(run_dir: Path, rows: list[dict]) -> int | None:
    """The first episode in which the key was picked up; None without a key (or before any pickup)."""
    if rows and "train/key_pickups" in rows[0]:
        return _first(rows, "train/key_pickups")
    checkpoint = run_dir / "checkpoint.pt"
    if not checkpoint.exists():
        return None
    import torch

    state = torch.load(checkpoint, map_location="cpu", weights_only=True)
    names = state["config"]["task"]["name"]
    buffers = state["agent"].get("buffers", {})
    if names != "four_rooms_key" or "0" not in buffers or buffers["0"]["size"] == 0:
        return None
    # the global option's buffer holds every step in order (it never wraps before 1e6 steps); has_key is entry 2
    has_key = buffers["0"]["data"]["next"]["observation"][:, 2] > 0.5
    if not bool(has_key.any()):
        return None
    step = int(has_key.nonzero()[0, 0]) + 1  # the step (1-based) that picked the key up
    for r in rows:
        if int(r["steps"]) >= step:
            return int(r["episode"])
    return None


def summarise(run_dir: Path, episodes: int | None = None) -> dict:
    with open(run_dir / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    if episodes is not None:
        rows = [r for r in rows if int(r["episode"]) <= episodes]
    if not rows:
        raise SystemExit(f"{run_dir}/metrics.csv has no rows yet")
    from torchrl_dsc.plotting import episodes_to_threshold, load_run, success_at_budget

    run = load_run(run_dir)
    if episodes is not None:
        run.metrics = run.metrics[: len(rows)]
    evals = [s for s in (_float(r["eval/success"]) for r in rows) if not math.isnan(s)]
    last20 = evals[-20:]
    completed = int(rows[-1]["episode"])
    at = {f"eval_success_at_{b}": success_at_budget(run, b, window=10) for b in (100, 200, 300)}
    summary_path = run_dir / "summary.json"
    to08 = episodes_to_threshold(run, 0.8, window=10)
    first_skill = next((int(r["episode"]) for r in rows if _float(r["options/count"]) >= 1), None)
    chain_done = None
    events = run_dir / "events.json"
    if first_skill is not None and events.exists() and any(e.get("event") == "finished"
                                                           for e in json.loads(events.read_text())):
        # the episode from which no option is pending any more (chaining stopped: every start covered)
        for r in reversed(rows):
            if _float(r["options/pending"]) > 0:
                break
            chain_done = int(r["episode"])

    def wall_at(episode: int | None) -> float | None:
        return None if episode is None else _float(rows[episode - 1]["time/wall"])

    return {
        "episodes_completed": completed,
        "steps": int(rows[-1]["steps"]),
        "finished": summary_path.exists() if episodes is None else completed >= episodes,
        "first_goal_hit_episode": _first(rows, "train/success"),
        "first_key_pickup_episode": first_key_pickup(run_dir, rows),
        "episodes_to_0.8_eval_success": to08,
        "wall_s_to_0.8_eval_success": wall_at(to08),
        "first_skill_episode": first_skill,
        "first_skill_wall_s": wall_at(first_skill),
        "chain_finished_episode": chain_done,
        "chain_finished_wall_s": wall_at(chain_done),
        "final_eval_success_last20": sum(last20) / len(last20) if last20 else None,
        "train_success_last20": sum(_float(r["train/success"]) for r in rows[-20:]) / len(rows[-20:]),
        "skills": int(rows[-1]["options/count"]),
        **at,
        "wall_time_s": _float(rows[-1]["time/wall"]),
        "steps_per_s_last_episode": _float(rows[-1]["time/steps_per_s"]),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--command", default=None, help="the command that produced the run")
    parser.add_argument("--commit", nargs="+", default=None,
                        help="the commit(s) it ran at (default: launches.log in the run dir, else git HEAD)")
    parser.add_argument("--preset", default=None, help="a config preset the run used (named in the record's stem)")
    parser.add_argument("--episodes", type=int, default=None, help="record the first N episodes only")
    parser.add_argument("--note", default=None, help="anything a reader of the record should know (e.g. load)")
    parser.add_argument("--task", default=None)
    parser.add_argument("--method", default=None)
    parser.add_argument("--seed", type=int, default=None)
    parser.add_argument("--output", type=Path, default=None,
                        help="where to write (default: benchmarks/results/TASK_METHOD_seedSEED.json)")
    args = parser.parse_args()
    cfg_path = args.run_dir / ".hydra" / "config.yaml"
    task, method, seed = args.task, args.method, args.seed
    if cfg_path.exists():
        from omegaconf import OmegaConf

        cfg = OmegaConf.load(cfg_path)
        task, method, seed = task or cfg.task.name, method or cfg.method, cfg.seed if seed is None else seed
    command = args.command
    overrides = args.run_dir / ".hydra" / "overrides.yaml"
    if command is None and overrides.exists():
        from omegaconf import OmegaConf

        command = f"python recipes/{method}.py " + " ".join(OmegaConf.load(overrides))
    commits = args.commit or _launch_commits(args.run_dir) or [
        subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()]
    stem = f"{task}@{args.preset}_{method}_seed{seed}" if args.preset else f"{task}_{method}_seed{seed}"
    record = {"task": task, "method": method, "seed": seed, "preset": args.preset, "command": command,
              "commits": commits, "machine": "2-core CPU (AMD EPYC), no GPU, 1 torch thread",
              **summarise(args.run_dir, args.episodes)}
    if args.episodes is not None:
        record["budget_episodes"] = args.episodes
    if args.note:
        record["note"] = args.note
    RESULTS.mkdir(exist_ok=True)
    out = args.output or RESULTS / f"{stem}.json"
    out.write_text(json.dumps(record, indent=2) + "\n")
    runs = RESULTS / "runs" / stem
    runs.mkdir(parents=True, exist_ok=True)
    with open(args.run_dir / "metrics.csv", newline="") as f:
        lines = f.read().splitlines(keepends=True)
    keep = lines if args.episodes is None else lines[: 1 + args.episodes]
    (runs / "metrics.csv").write_text("".join(keep))
    print(json.dumps(record, indent=2))


def _launch_commits(run_dir: Path) -> list[str]:
    """The commits named in ``launches.log`` (``commit=<sha>``), in order, each once."""
    log = run_dir / "launches.log"
    if not log.exists():
        return []
    seen: list[str] = []
    for line in log.read_text().splitlines():
        for word in line.split():
            if word.startswith("commit=") and word[7:] not in seen:
                seen.append(word[7:])
    return seen


if __name__ == "__main__":
    main()
