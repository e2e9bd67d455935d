"""Curves over episodes: learning curves (paper Figure 1), skills over time (Figure 7c), ablations (Figures 5, 8).

Across seeds a curve is the median per episode and its band the interquartile range (25th to 75th percentile,
numpy's linear interpolation) of the seeds that have a value there: both stay inside the range of the data, so
a return band never runs above 0 and a success band never leaves [0, 1]. Before aggregating, each seed's values
may be smoothed by a trailing mean over its last ``smooth`` values (evaluations, for ``eval/*``: NaN rows are
not values); the figure's title states the window.

A *run*, wherever one is expected, is a :class:`~torchrl_dsc.plotting.Run`, a path to a run directory, a list of
``metrics.csv`` rows (dicts), or a mapping of column name to values (a pandas DataFrame works). Groups of runs
are a mapping of label to runs, or a list of :class:`~torchrl_dsc.plotting.RunGroup`.

Examples:
    >>> rows = [{"episode": e, "eval/return": -100.0 + e} for e in range(1, 6)]
    >>> fig = plot_learning_curves({"dsc": [rows]}, key="eval/return", task="point_maze")
    >>> fig.axes[0].get_xlabel(), fig.get_suptitle().splitlines()[0]
    ('episode', 'Point-Maze: learning curves')
"""

from __future__ import annotations

import math
import textwrap
import warnings
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from torchrl_dsc.plotting._style import (
    RATES,
    YLABELS,
    episode_axis,
    finish,
    group_style,
    legend_below,
    message,
    new_figure,
    suptitle,
    task_title,
    value_axis,
)
from torchrl_dsc.plotting.groups import RunGroup
from torchrl_dsc.plotting.runs import Run, _to_float, load_run

__all__ = ["CurveStats", "ablation_table", "median_iqr", "plot_ablation", "plot_learning_curves",
           "plot_skills_over_time"]


# ================================================================================================ series
def _rows_of(run: Any) -> tuple[list[dict] | None, Any]:
    if isinstance(run, Run):
        return run.metrics, None
    if isinstance(run, (str, Path)):
        return load_run(run).metrics, None
    if isinstance(run, Sequence) and not isinstance(run, (str, bytes)):
        return list(run), None
    return None, run  # a mapping of columns (dict, DataFrame)


def series(run: Any, key: str) -> tuple[np.ndarray, np.ndarray]:
    """``(episodes, values)`` of one metric of a run, NaN and inf entries dropped.

    Examples:
        >>> series([{"episode": 1, "eval/success": float("nan")}, {"episode": 2, "eval/success": 1.0}],
        ...        "eval/success")
        (array([2.]), array([1.]))
    """
    rows, columns = _rows_of(run)
    if rows is not None:
        values = np.array([_to_float(r.get(key)) for r in rows], dtype=float)
        episodes = np.array([_to_float(r.get("episode", i + 1)) for i, r in enumerate(rows)], dtype=float)
    else:
        try:
            values = np.asarray(columns[key], dtype=float).reshape(-1)
        except (KeyError, TypeError, IndexError):
            values = np.zeros(0)
        try:
            episodes = np.asarray(columns["episode"], dtype=float).reshape(-1)
        except (KeyError, TypeError, IndexError):
            episodes = np.arange(1, len(values) + 1, dtype=float)
    keep = np.isfinite(values) & np.isfinite(episodes)
    return episodes[keep], values[keep]


def trailing_mean(values: np.ndarray, window: int) -> np.ndarray:
    """``out[i]`` = the mean of ``values[max(0, i - window + 1) : i + 1]`` (fewer values at the start).

    Examples:
        >>> trailing_mean(np.array([0.0, 1.0, 1.0, 0.0]), 2).tolist()
        [0.0, 0.5, 1.0, 0.5]
    """
    values = np.asarray(values, dtype=float)
    if window <= 1 or len(values) == 0:
        return values
    c = np.cumsum(np.insert(values, 0, 0.0))
    idx = np.arange(1, len(values) + 1)
    lo = np.maximum(idx - window, 0)
    return (c[idx] - c[lo]) / (idx - lo)


@dataclass
class CurveStats:
    """A metric across seeds, per episode (arrays of equal length).

    Attributes:
        episodes: the episodes at which at least ``min_seeds`` seeds have a value.
        median, q25, q75: the median and the 25th and 75th percentiles over those seeds.
        count: how many seeds have a value at each episode.
    """

    episodes: np.ndarray
    median: np.ndarray
    q25: np.ndarray
    q75: np.ndarray
    count: np.ndarray


def median_iqr(runs: Sequence[Any], key: str, *, smooth: int = 1, min_seeds: int | None = None) -> CurveStats:
    """The median and interquartile range over ``runs`` of metric ``key``, per episode.

    Args:
        runs: the runs (one per seed).
        key: the metrics column.
        smooth: each run's values are first replaced by their trailing mean over this many of its values.
        min_seeds: episodes where fewer runs have a value are left out (default: half the runs, rounded up),
            so a curve does not end on the one seed that ran longest.

    Examples:
        >>> runs = [[{"episode": 1, "x": v}] for v in (0.0, 1.0, 2.0, 10.0)]
        >>> s = median_iqr(runs, "x")
        >>> s.median.tolist(), s.q25.tolist(), s.q75.tolist(), s.count.tolist()
        ([1.5], [0.75], [4.0], [4])
    """
    data = [(e, trailing_mean(v, smooth)) for e, v in (series(r, key) for r in runs) if len(e)]
    empty = np.zeros(0)
    if not data:
        return CurveStats(empty, empty, empty, empty, np.zeros(0, dtype=int))
    episodes = np.unique(np.concatenate([e for e, _ in data]))
    table = np.full((len(data), len(episodes)), np.nan)
    for i, (e, v) in enumerate(data):
        table[i, np.searchsorted(episodes, e)] = v
    count = np.isfinite(table).sum(0)
    need = max(1, math.ceil(len(runs) / 2)) if min_seeds is None else max(1, int(min_seeds))
    keep = count >= min(need, len(data))
    table, episodes, count = table[:, keep], episodes[keep], count[keep]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        q25, median, q75 = np.nanpercentile(table, [25, 50, 75], axis=0) if table.size else (empty,) * 3
    return CurveStats(episodes, np.asarray(median), np.asarray(q25), np.asarray(q75), count)


# ================================================================================================ helpers
def _groups_of(runs: Any) -> list[tuple[str, list[Any]]]:
    """``[(legend label, runs)]`` of a mapping label -> runs, a list of RunGroup, or one list of runs."""
    if isinstance(runs, Mapping):
        return [(str(k) if k is not None else "", list(v)) for k, v in runs.items()]
    items = list(runs)
    if items and all(isinstance(g, RunGroup) for g in items):
        return [(g.legend(), list(g.runs)) for g in items]
    return [("", items)]


def _legend_label(label: str, runs: Sequence[Any]) -> str:
    if label.endswith((" seeds)", " seed)", " runs)", " run)")):
        return label
    n = len(runs)
    text = f"{n} seed{'s' if n != 1 else ''}"
    return f"{label} ({text})" if label else text


def _infer_task(groups: Iterable[tuple[str, Sequence[Any]]], task: str | None) -> str | None:
    if task is not None:
        return task
    tasks = {r.task for _, rs in groups for r in rs if isinstance(r, Run) and r.task}
    return tasks.pop() if len(tasks) == 1 else None


def _window_of(smooth: int | Mapping[str, int], key: str) -> int:
    return int(smooth.get(key, 1)) if isinstance(smooth, Mapping) else int(smooth)


def _same(a: CurveStats, b: CurveStats) -> bool:
    return (len(a.episodes) > 0 and np.array_equal(a.episodes, b.episodes)
            and np.allclose(a.median, b.median, equal_nan=True))


def _smoothing_note(keys: Sequence[str], smooth: int | Mapping[str, int]) -> str:
    windows = {k: _window_of(smooth, k) for k in keys}
    smoothed = {k: w for k, w in windows.items() if w > 1}
    if not smoothed:
        return "no smoothing"
    parts = [f"{k}: mean of each seed's last {w} {'evaluations' if k.startswith('eval/') else 'episodes'}"
             for k, w in smoothed.items()]
    return "; ".join(parts)


# ================================================================================================ figures
def plot_learning_curves(
    runs_by_method: Mapping[str, Sequence[Any]] | Sequence[RunGroup],
    key: str | Sequence[str] = ("eval/success", "eval/return"),
    *,
    task: str | None = None,
    smooth: int | Mapping[str, int] = 1,
    raw: bool = False,
    title: str | None = None,
    path: str | Path | None = None,
    svg: bool = False,
) -> Figure:
    """Median per episode over each group's runs with an interquartile band (paper Figure 1).

    Each group is drawn in its own colour, dash pattern and width (later groups thinner, on top), so groups
    with the same curve stay visible; a panel notes which groups have the same curve. Success axes run from 0
    to 1. Episodes where a run has no value (NaN: no evaluation that episode) are skipped for that run.

    Args:
        runs_by_method: label -> its runs (one per seed), or :class:`RunGroup` objects.
        key: the metrics column, or several: one panel each.
        task: the task's config name for the title (default: the runs' task when they share one).
        smooth: the trailing-mean window of each run's values, one for all keys or ``{key: window}``.
        raw: also draw each single-run group's unsmoothed values as dots.
        title, path, svg: the figure title (default: the task and what the lines are), where to write it.
    """
    keys = [key] if isinstance(key, str) else list(key)
    groups = _groups_of(runs_by_method)
    task = _infer_task(groups, task)
    ncols = 2 if len(keys) == 4 else min(len(keys), 3)
    nrows = math.ceil(len(keys) / ncols)
    fig = new_figure(nrows, ncols, panel=(4.8, 3.4), extra_h=1.0)
    handles: dict[str, Any] = {}
    several = any(len(rs) > 1 for _, rs in groups)
    for k_i, k in enumerate(keys):
        ax = fig.add_subplot(nrows, ncols, k_i + 1)
        window = _window_of(smooth, k)
        drawn: list[tuple[str, CurveStats]] = []
        same: list[str] = []
        top = 0.0
        for g_i, (label, runs) in enumerate(groups):
            stats = median_iqr(runs, k, smooth=window)
            if not len(stats.episodes):
                continue
            style = group_style(g_i, len(groups))
            name = _legend_label(label, runs)
            for other, other_stats in drawn:
                if _same(stats, other_stats):
                    same.append(f"{name.split(' (')[0]} = {other.split(' (')[0]}")
                    break
            if raw and len(runs) == 1 and window > 1:
                e, v = series(runs[0], k)
                ax.plot(e, v, linestyle="none", marker=".", markersize=3, color=style["color"], alpha=0.35,
                        zorder=2, clip_on=False)
            ax.plot(stats.episodes, stats.median, clip_on=k not in RATES, **style)
            if len(runs) > 1:
                ax.fill_between(stats.episodes, stats.q25, stats.q75, color=style["color"], alpha=0.18,
                                linewidth=0, zorder=1)
            handles.setdefault(name, Line2D([], [], **{s: v for s, v in style.items() if s != "zorder"},
                                            label=name))
            drawn.append((name, stats))
            top = max(top, float(np.nanmax(stats.q75)))
        episode_axis(ax)
        ylabel = YLABELS.get(k, k)
        ax.set_ylabel(f"{ylabel} (median)" if several else ylabel)
        panel_title = k + (f", mean of last {window}" if window > 1 else "")
        if same:  # drawn one inside the other: say so
            panel_title += "\n" + textwrap.fill("same curve: " + "; ".join(same), 52)
        ax.set_title(panel_title, fontsize=10 if not same else 9)
        ax.grid(alpha=0.3)
        value_axis(ax, k, top)
        if not drawn:
            message(ax, f"no {k} values yet")
    if several:
        handles["band"] = Patch(facecolor="0.6", alpha=0.4, label="25th-75th percentile over seeds")
    if handles:
        legend_below(fig, list(handles.values()), max_cols=4)
    what = "median over seeds" if several else "one line per seed"
    if raw and not several and any(_window_of(smooth, k) > 1 for k in keys):
        what += ", dots: each value"
    head = f"{task_title(task)}: learning curves" if task else "Learning curves"
    suptitle(fig, title or f"{head}\n{what}; {_smoothing_note(keys, smooth)}", fontsize=11)
    return finish(fig, path, svg)


def plot_skills_over_time(
    runs: Sequence[Any] | Mapping[str, Sequence[Any]] | Sequence[RunGroup],
    *,
    task: str | None = None,
    per_seed: bool = True,
    title: str | None = None,
    path: str | Path | None = None,
    svg: bool = False,
) -> Figure:
    """The number of learned skills (``options/count``) against episodes (paper Figure 7c).

    Each group gets its median over seeds as a step line with an interquartile band; with ``per_seed`` every
    seed is also drawn as a thin line. The axis starts at 0 with integer ticks. Groups of :class:`Run` objects
    that learn no skills (flat baselines, :attr:`Run.learns_skills`) are left out.
    """
    groups = [(label, rs) for label, rs in _groups_of(runs)
              if not rs or not all(isinstance(r, Run) and not r.learns_skills for r in rs)]
    task = _infer_task(groups, task)
    fig = new_figure(1, 1, panel=(5.4, 3.6), extra_h=0.6)
    ax = fig.add_subplot(1, 1, 1)
    drawn, top = False, 0.0
    for g_i, (label, rs) in enumerate(groups):
        style = group_style(g_i, len(groups))
        data = [series(r, "options/count") for r in rs]
        if per_seed and len(rs) > 1:
            for e, v in data:
                ax.step(e, v, where="post", color=style["color"], linewidth=0.6, alpha=0.35)
        stats = median_iqr(rs, "options/count")
        if not len(stats.episodes):
            continue
        ax.step(stats.episodes, stats.median, where="post", label=_legend_label(label or "median", rs),
                clip_on=False, **style)
        if len(rs) > 1:
            ax.fill_between(stats.episodes, stats.q25, stats.q75, step="post", color=style["color"], alpha=0.18,
                            linewidth=0)
        top = max([top] + [float(v.max()) for _, v in data if len(v)])
        drawn = True
    episode_axis(ax)
    ax.set_ylabel("learned skills (options/count)")
    ax.grid(alpha=0.3)
    value_axis(ax, "options/count", top)
    if drawn:
        ax.legend(fontsize=8, loc="lower right")
    else:
        message(ax, "no skill-chaining run with options/count values")
    several = any(len(rs) > 1 for _, rs in groups)
    head = f"{task_title(task)}: skills over time" if task else "Skills over time"
    note = "\nmedian over seeds, band: 25th-75th percentile" if several else ""
    suptitle(fig, title or head + note, fontsize=11)
    return finish(fig, path, svg)


# ================================================================================================ ablations
def _run_performance(run: Any, key: str) -> float:
    _, v = series(run, key)
    return float(np.mean(v)) if len(v) else math.nan


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)


def _sorted_values(groups: Mapping[Any, Any]) -> list[Any]:
    values = list(groups.keys())
    return sorted(values) if all(_is_number(v) for v in values) else values


def ablation_table(groups: Mapping[Any, Sequence[Any]], key: str = "train/return") -> list[dict[str, Any]]:
    """Per swept value: each run's mean of ``key`` over its episodes, and over the runs their median, 25th and
    75th percentiles, mean and (population) standard deviation.

    Examples:
        >>> run = [{"episode": 1, "train/return": -10.0}, {"episode": 2, "train/return": -6.0}]
        >>> ablation_table({2: [run]})
        [{'value': 2, 'n': 1, 'median': -8.0, 'q25': -8.0, 'q75': -8.0, 'mean': -8.0, 'std': 0.0, 'per_run': [-8.0]}]
    """
    out = []
    for value in _sorted_values(groups):
        perf = [p for p in (_run_performance(r, key) for r in groups[value]) if math.isfinite(p)]
        q25, median, q75 = (float(q) for q in np.percentile(perf, [25, 50, 75])) if perf else (math.nan,) * 3
        out.append({"value": value, "n": len(perf), "median": median, "q25": q25, "q75": q75,
                    "mean": float(np.mean(perf)) if perf else math.nan,
                    "std": float(np.std(perf)) if perf else math.nan, "per_run": perf})
    return out


def plot_ablation(
    groups: Mapping[Any, Sequence[Any]],
    xlabel: str,
    *,
    key: str = "train/return",
    task: str | None = None,
    title: str | None = None,
    path: str | Path | None = None,
    svg: bool = False,
) -> Figure:
    """Performance against a swept hyperparameter (paper Figure 5: max skills; Figure 8: K and N).

    Performance is each run's mean of ``key`` over its episodes (mean cumulative training reward by default);
    the points are the median over the runs (seeds) of each value, the error bars their interquartile range,
    and the small dots the runs themselves. Numeric values share a numeric axis; others are categories.
    """
    table = ablation_table(groups, key)
    task = _infer_task([("", rs) for rs in groups.values()], task)
    fig = new_figure(1, 1, panel=(5.0, 3.6), extra_h=0.6)
    ax = fig.add_subplot(1, 1, 1)
    numeric = all(_is_number(row["value"]) for row in table)
    xs = [float(row["value"]) if numeric else i for i, row in enumerate(table)]
    rows = [(x, row) for x, row in zip(xs, table) if row["n"]]
    if rows:
        med = np.array([r["median"] for _, r in rows])
        err = np.array([[r["median"] - r["q25"] for _, r in rows], [r["q75"] - r["median"] for _, r in rows]])
        ax.errorbar([x for x, _ in rows], med, yerr=err, marker="o", capsize=4, color="C0",
                    label="median, 25th-75th percentile over seeds")
        for x, r in rows:
            ax.scatter([x] * len(r["per_run"]), r["per_run"], s=10, color="0.4", alpha=0.6, zorder=3)
        ax.legend(fontsize=8, loc="best")
    else:
        message(ax, f"no {key} values")
    ax.set_xticks(xs)
    ax.set_xticklabels([str(row["value"]) for row in table])
    ax.set_xlabel(xlabel)
    ax.set_ylabel(f"mean {YLABELS.get(key, key)} per episode")
    value_axis(ax, key)
    ax.grid(alpha=0.3)
    n = sorted({row["n"] for row in table})
    seeds = "/".join(str(v) for v in n)
    head = f"{task_title(task)}: " if task else ""
    suptitle(fig, title or f"{head}performance against {xlabel}\n(median and interquartile range over "
                 f"{seeds} seed{'s' if n != [1] else ''} per value)", fontsize=11)
    return finish(fig, path, svg)
