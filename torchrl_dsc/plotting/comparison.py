"""Numbers that compare methods: per seed and, over the seeds of each group, their median.

Every number is defined once, in :func:`comparison_definitions`, and computed from ``metrics.csv`` alone (the
wall time from ``summary.json`` or a record where there is one), so a run directory and a committed record give
the same numbers.

Examples:
    >>> rows = [{"episode": e, "train/success": float(e >= 3), "eval/success": float(e >= 4)} for e in range(1, 8)]
    >>> first_goal_hit(rows), episodes_to_threshold(rows, 0.5, window=4), final_eval_success(rows, last=4)
    (3, 5, 1.0)
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from torchrl_dsc.plotting._style import task_title
from torchrl_dsc.plotting.curves import series
from torchrl_dsc.plotting.groups import RunGroup, group_runs
from torchrl_dsc.plotting.runs import Run

__all__ = ["compare_runs", "comparison_definitions", "comparison_markdown", "episodes_to_threshold",
           "final_eval_success", "first_goal_hit", "seed_numbers", "success_at_budget"]


# ================================================================================================ per seed
def success_at_budget(run: Any, budget: int, window: int = 10) -> float | None:
    """Mean eval/success of the last ``window`` evaluations with episode <= ``budget``; None if the run stopped
    before ``budget`` episodes."""
    ep, v = series(run, "eval/success")
    last_episode = series(run, "episode")[1]
    if not len(last_episode) or last_episode.max() < budget:
        return None  # the run never got that far
    sel = v[ep <= budget]
    if not len(sel):
        return None
    return float(np.mean(sel[-window:]))


def episodes_to_threshold(run: Any, threshold: float = 0.8, window: int = 10) -> int | None:
    """The first episode at which the mean eval/success of the last ``window`` evaluations reaches ``threshold``;
    None if it never does (or the run has fewer than ``window`` evaluations)."""
    ep, v = series(run, "eval/success")
    if len(v) < window:
        return None
    mean = np.convolve(v, np.ones(window) / window, mode="valid")  # mean[i] = mean of v[i : i + window]
    hit = np.flatnonzero(mean >= threshold - 1e-12)
    return None if not len(hit) else int(ep[hit[0] + window - 1])


def first_goal_hit(run: Any) -> int | None:
    """The first episode whose ``train/success`` is 1 (the training episode reached the goal); None if none."""
    ep, v = series(run, "train/success")
    hit = np.flatnonzero(v >= 1.0 - 1e-9)
    return None if not len(hit) else int(ep[hit[0]])


def final_eval_success(run: Any, last: int = 20) -> float | None:
    """The mean eval/success of the run's last ``last`` evaluations; None without any."""
    _, v = series(run, "eval/success")
    return float(np.mean(v[-last:])) if len(v) else None


def _skills(run: Any) -> int | None:
    if isinstance(run, Run) and not run.learns_skills:
        return None
    _, v = series(run, "options/count")
    return int(v[-1]) if len(v) else None


def seed_numbers(run: Any, *, threshold: float = 0.8, window: int = 10, last: int = 20,
                 budgets: Sequence[int] = ()) -> dict[str, Any]:
    """One run's numbers (see :func:`comparison_definitions`): ``seed``, ``episodes``, ``first_goal_hit``,
    ``episodes_to_threshold``, ``final_eval_success``, ``skills``, ``wall_time_s``, ``success_at``."""
    ep, _ = series(run, "episode")
    is_run = isinstance(run, Run)
    return {
        "seed": run.seed if is_run else None,
        "run": str(run.path) if is_run else None,
        "episodes": int(ep.max()) if len(ep) else 0,
        "first_goal_hit": first_goal_hit(run),
        "episodes_to_threshold": episodes_to_threshold(run, threshold, window),
        "final_eval_success": final_eval_success(run, last),
        "skills": _skills(run),
        "wall_time_s": run.wall_time if is_run else None,
        "success_at": {str(int(b)): success_at_budget(run, int(b), window) for b in budgets},
    }


# ================================================================================================ over seeds
def _median(values: Sequence[float | None]) -> float | None:
    vals = [float(v) for v in values if v is not None]
    return float(np.median(vals)) if vals else None


def _censored_median(values: Sequence[float | None]) -> float | None:
    """The median where None means "never" (later than any number): None when the median seed never got there."""
    if not values:
        return None
    ordered = sorted(math.inf if v is None else float(v) for v in values)
    n = len(ordered)
    mid = ordered[n // 2] if n % 2 else (ordered[n // 2 - 1] + ordered[n // 2]) / 2
    return None if math.isinf(mid) else mid


def comparison_definitions(window: int = 10, threshold: float = 0.8, last: int = 20) -> dict[str, str]:
    """The exact definitions of :func:`compare_runs`' numbers (written above the table and into the JSON)."""
    return {
        "group": ("runs of one task, method and configuration (torchrl_dsc.plotting.group_runs): a config key "
                  "other than seed, episode budget, run directory, logging, checkpoint and thread keys sets "
                  "groups apart; 'method@preset' names runs whose folder is named with a preset"),
        "first_goal_hit": "the first episode whose train/success is 1",
        "episodes_to_threshold": (
            f"the first episode at which the mean eval/success of the last {window} evaluations (that one "
            f"included) is >= {threshold}"),
        "final_eval_success": f"the mean eval/success of the last {last} evaluations",
        "skills": "options/count at the last episode (none for runs that chain no skills)",
        "wall_time_s": "the run's wall time: summary.json's or the record's wall_time_s, else the last time/wall",
        "success@B": (f"for a seed that ran at least B episodes: the mean eval/success of its last {window} "
                      f"evaluations with episode <= B"),
        "median": ("over the group's seeds; for first goal hit and episodes to threshold a seed that never got "
                   "there counts as later than any other, and the median is none when the median seed never did "
                   "(reached k/n says how many did); success@B over the seeds that ran B episodes"),
    }


def compare_runs(
    runs: Sequence[Run] | Sequence[RunGroup],
    budgets: Sequence[int] = (),
    *,
    window: int = 10,
    threshold: float = 0.8,
    last: int = 20,
    ignore: Sequence[str] = (),
) -> list[dict[str, Any]]:
    """One row per group of runs (task, method, config; :func:`group_runs`) with each seed's numbers and their
    median over the seeds; see :func:`comparison_definitions`.

    A row holds ``task``, ``method``, ``group`` (the group's label), ``settings``, ``seeds`` (how many runs),
    ``seed_values``, ``per_seed`` (a :func:`seed_numbers` dict per run), ``median`` (the same keys, median over
    seeds), ``reached`` (how many seeds have a first goal hit / reached the threshold) and ``runs`` (paths).
    Rows come sorted by task, then method, then label.
    """
    items: list[Any] = list(runs)
    groups: list[RunGroup] = (items if items and all(isinstance(g, RunGroup) for g in items)
                              else group_runs(items, ignore))
    rows = []
    for g in groups:
        per_seed = [seed_numbers(r, threshold=threshold, window=window, last=last, budgets=budgets)
                    for r in g.runs]
        success_at: dict[str, dict[str, Any]] = {}
        median: dict[str, Any] = {
            "first_goal_hit": _censored_median([s["first_goal_hit"] for s in per_seed]),
            "episodes_to_threshold": _censored_median([s["episodes_to_threshold"] for s in per_seed]),
            "final_eval_success": _median([s["final_eval_success"] for s in per_seed]),
            "skills": _median([s["skills"] for s in per_seed]),
            "wall_time_s": _median([s["wall_time_s"] for s in per_seed]),
            "success_at": success_at,
        }
        for b in budgets:
            vals = [s["success_at"][str(int(b))] for s in per_seed if s["success_at"][str(int(b))] is not None]
            success_at[str(int(b))] = {"median": _median(vals), "n": len(vals)}
        rows.append({
            "task": g.task,
            "method": g.method,
            "group": g.label,
            "settings": {k: list(v) if isinstance(v, tuple) else v for k, v in g.settings.items()},
            "seeds": len(g.runs),
            "seed_values": [s["seed"] for s in per_seed],
            "per_seed": per_seed,
            "median": median,
            "reached": {"first_goal_hit": sum(s["first_goal_hit"] is not None for s in per_seed),
                        "episodes_to_threshold": sum(s["episodes_to_threshold"] is not None for s in per_seed)},
            "runs": [s["run"] for s in per_seed],
        })
    return rows


# ================================================================================================ markdown
_DASH = "\u2014"


def _num(x: float | None, digits: int = 0) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return _DASH
    return f"{x:.{digits}f}" if digits else f"{x:g}"


def _seconds(x: float | None) -> str:
    if x is None:
        return _DASH
    if x < 120:
        return f"{x:.0f} s"
    return f"{x / 60:.1f} min" if x < 7200 else f"{x / 3600:.1f} h"


def comparison_markdown(rows: Sequence[Mapping[str, Any]], budgets: Sequence[int] = (), *, window: int = 10,
                        threshold: float = 0.8, last: int = 20) -> str:
    """:func:`compare_runs`' rows as markdown: the definitions, then per task a table of the groups' medians over
    seeds and a table of every seed."""
    d = comparison_definitions(window, threshold, last)
    lines = [f"- {name}: {text}." for name, text in (
        ("group", d["group"]), ("first goal hit", d["first_goal_hit"]),
        (f"episodes to {threshold}", d["episodes_to_threshold"]), ("final eval success", d["final_eval_success"]),
        ("skills", d["skills"]), ("wall time", d["wall_time_s"]), ("median", d["median"]))]
    if budgets:
        lines.append(f"- success@B: {d['success@B']}.")
    success_heads = [f"success@{int(b)}" for b in budgets]
    for task in dict.fromkeys(r["task"] for r in rows):
        group_rows = [r for r in rows if r["task"] == task]
        lines += ["", f"### {task_title(task) or 'unknown task'}" + (f" (`{task}`)" if task else ""), ""]
        head = ["group", "seeds", "first goal hit (reached)", f"episodes to {threshold} eval success (reached)",
                f"final eval success (last {last})", "skills", "wall time", *success_heads]
        lines += ["Median over seeds:", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for r in group_rows:
            m, n = r["median"], r["seeds"]
            cells = [f"`{r['group']}`", str(n), f"{_num(m['first_goal_hit'])} ({r['reached']['first_goal_hit']}/{n})",
                     f"{_num(m['episodes_to_threshold'])} ({r['reached']['episodes_to_threshold']}/{n})",
                     _num(m["final_eval_success"], 3), _num(m["skills"]), _seconds(m["wall_time_s"])]
            for b in budgets:
                s = m["success_at"][str(int(b))]
                cells.append(f"{_num(s['median'], 3)} (n={s['n']})")
            lines.append("| " + " | ".join(cells) + " |")
        head = ["group", "seed", "episodes", "first goal hit", f"episodes to {threshold}", "final eval success",
                "skills", "wall time", *success_heads]
        lines += ["", "Per seed:", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for r in group_rows:
            for s in r["per_seed"]:
                cells = [f"`{r['group']}`", _num(s["seed"]), str(s["episodes"]), _num(s["first_goal_hit"]),
                         _num(s["episodes_to_threshold"]), _num(s["final_eval_success"], 3), _num(s["skills"]),
                         _seconds(s["wall_time_s"])]
                cells += [_num(s["success_at"][str(int(b))], 3) for b in budgets]
                lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
