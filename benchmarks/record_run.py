"""Record one run's figures as a file under benchmarks/results/, so long measurements can be finished across
sessions and anyone can see what produced them.

    python benchmarks/record_run.py RUN_DIR [--command "python recipes/dsc.py ..."] [--commit abc123]

Writes ``benchmarks/results/<task>_<method>_seed<seed>.json`` with the command, the commit, the episodes completed,
whether the run finished, and the figures the issues ask for: the episode at which eval success first reached 0.8
(the mean of the last 10 evaluations, as the trainer's summary and recipes/compare.py),
the final eval success (mean of the last 20 test rollouts), the number of skills, eval success at 100/200/300
episodes (mean of the last 10 evaluations up to that episode) and the wall time.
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


def summarise(run_dir: Path) -> dict:
    with open(run_dir / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise SystemExit(f"{run_dir}/metrics.csv has no rows yet")
    from torchrl_dsc.plotting import episodes_to_threshold, load_run, success_at_budget

    run = load_run(run_dir)
    evals = [s for s in (_float(r["eval/success"]) for r in rows) if not math.isnan(s)]
    last20 = evals[-20:]
    completed = int(rows[-1]["episode"])
    at = {f"eval_success_at_{b}": success_at_budget(run, b, window=10) for b in (100, 200, 300)}
    summary_path = run_dir / "summary.json"
    return {
        "episodes_completed": completed,
        "steps": int(rows[-1]["steps"]),
        "finished": summary_path.exists(),
        "episodes_to_0.8_eval_success": episodes_to_threshold(run, 0.8, window=10),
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
    parser.add_argument("--commit", default=None, help="the commit it ran at (default: read from git)")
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
    commit = args.commit or subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                                           text=True).stdout.strip()
    record = {"task": task, "method": method, "seed": seed, "command": command, "commit": commit,
              "machine": "2-core CPU, no GPU", **summarise(args.run_dir)}
    RESULTS.mkdir(exist_ok=True)
    out = args.output or RESULTS / f"{task}_{method}_seed{seed}.json"
    out.write_text(json.dumps(record, indent=2) + "\n")
    print(json.dumps(record, indent=2))


if __name__ == "__main__":
    main()
