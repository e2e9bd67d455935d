"""Figures of DSC runs drawn from data (the paper's Figures 1, 2, 3, 5, 6, 7c, 8) and readers of run folders.

=============================  ===================================================================  ==========
function                       what it draws                                                        paper
=============================  ===================================================================  ==========
:func:`plot_initiation_sets`   each learned option's initiation classifier on a grid over the map   Fig. 2, 6
:func:`plot_trajectories`      test rollouts on the map, coloured by the option acting at each step Fig. 3
:func:`plot_learning_curves`   median over seeds per episode with a one-standard-deviation band     Fig. 1
:func:`plot_skills_over_time`  the number of learned skills against episodes, across seeds          Fig. 7c
:func:`plot_ablation`          mean training return against a swept hyperparameter (mean, std)     Fig. 5, 8
:func:`plot_run`               the four per-run figures into ``run_dir/plots`` (used by the Trainer)
=============================  ===================================================================  ==========

Every figure function takes plain data, returns the :class:`matplotlib.figure.Figure` and, given ``path``,
writes it as PNG (and as SVG next to it with ``svg=True``). Figures are built on matplotlib's object API with
an Agg canvas, never through ``pyplot``: importing this module selects no backend, leaves an interactive
session's backend alone and needs no display. A returned figure still shows in a notebook cell.

A *run*, wherever one is expected, is a :class:`Run` (see :func:`load_run` and :func:`find_runs`), a path to a
run directory, a list of ``metrics.csv`` rows (dicts), or a mapping of column name to values (a pandas
DataFrame works). Values that are NaN (e.g. ``eval/return`` in episodes without an evaluation) are skipped.

Examples:
    >>> rows = [{"episode": e, "eval/return": -100.0 + e} for e in range(1, 6)]
    >>> fig = plot_learning_curves({"dsc": [rows]}, key="eval/return", task="point_maze")
    >>> len(fig.axes), fig.axes[0].get_xlabel()
    (1, 'episode')
"""

from __future__ import annotations

import csv
import json
import logging
import math
import re
import textwrap
import warnings
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch, Rectangle

if TYPE_CHECKING:
    from torchrl_dsc.envs.base import TaskInfo

__all__ = [
    "TASK_TITLES",
    "Run",
    "ablation_table",
    "compare_runs",
    "comparison_markdown",
    "episodes_to_threshold",
    "find_runs",
    "load_run",
    "option_color",
    "plot_ablation",
    "plot_initiation_sets",
    "plot_learning_curves",
    "plot_run",
    "plot_skills_over_time",
    "plot_trajectories",
    "save_figure",
    "success_at_budget",
]

log = logging.getLogger(__name__)

#: Config task name -> the paper's name for it, used in titles.
TASK_TITLES = {
    "point_maze": "Point-Maze",
    "four_rooms_key": "Four Rooms with Lock and Key",
    "point_e_maze": "Point E-Maze",
    "reacher": "Fixed Reacher",
    "ant_maze": "Ant-Maze",
}

_METHODS = ("dsc", "ddpg", "td3")
_INSIDE, _OUTSIDE, _WALL = "#d62728", "#b9c7d6", "#3b3b3b"
# Option colours for trajectories and panel titles: tab10 without its red (the initiation sets' "inside") and
# gray; option 0 (the global option, primitive actions) is black, as in the paper's Figure 3.
# 16 colours (matplotlib's tab10 without red and gray, then their light tab20 partners): the E-Maze tree has 16 skills.
_PALETTE = ("#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#bcbd22", "#17becf",
            "#aec7e8", "#ffbb78", "#98df8a", "#c5b0d5", "#c49c94", "#f7b6d2", "#dbdb8d", "#9edae5")
_YLABELS = {
    "eval/return": "test return",
    "eval/success": "test success rate",
    "train/return": "training return",
    "train/success": "training success",
    "train/length": "episode length (steps)",
    "options/count": "learned skills",
}


def option_color(index: int) -> str:
    """The colour of option ``index`` in every figure: black for the global option 0, then a fixed palette."""
    return "black" if int(index) == 0 else _PALETTE[(int(index) - 1) % len(_PALETTE)]


def task_title(task: str | None) -> str:
    """The paper's name for a config task name (the name itself when unknown, ``"?"`` when None)."""
    return "?" if task is None else TASK_TITLES.get(task, task)


# ====================================================================================================== runs
@dataclass
class Run:
    """One run directory's files as plain data.

    Attributes:
        path: the run directory.
        metrics: the rows of ``metrics.csv`` as ``{column: float}`` (empty cells and ``nan`` read as NaN).
        summary: ``summary.json`` (empty while the run is still going).
        overrides: the job's command-line overrides from ``.hydra/overrides.yaml`` as ``{key: value}``
            (leading ``+`` / ``++`` / ``~`` dropped, values parsed as YAML scalars), empty without one.

    ``config`` (read on first use) is the checkpoint's resolved config, else the job's ``.hydra/config.yaml``,
    else ``{}``.
    """

    path: Path
    metrics: list[dict[str, float]]
    summary: dict[str, Any] = field(default_factory=dict)
    overrides: dict[str, Any] = field(default_factory=dict)

    @cached_property
    def config(self) -> dict[str, Any]:
        payload = _read_checkpoint(self.path / "checkpoint.pt")
        if payload is not None and isinstance(payload.get("config"), dict):
            return payload["config"]
        return _read_hydra_config(self.path / ".hydra" / "config.yaml")

    @property
    def name(self) -> str:
        return self.path.name

    @property
    def method(self) -> str:
        """``summary.json``'s method, else the config's, else a method name in the path, else "unknown"."""
        if self.summary.get("method"):
            return str(self.summary["method"])
        if self.config.get("method"):
            return str(self.config["method"])
        for part in reversed(self.path.parts):
            if part in _METHODS:
                return part
        return "unknown"

    @property
    def task(self) -> str | None:
        if self.summary.get("task"):
            return str(self.summary["task"])
        task = self.config.get("task")
        if isinstance(task, dict) and task.get("name"):
            return str(task["name"])
        return None

    @property
    def seed(self) -> int | None:
        for source in (self.summary, self.overrides):
            if source.get("seed") is not None:
                return int(source["seed"])
        seed = self.config.get("seed")  # read lazily: it may mean opening the checkpoint
        return None if seed is None else int(seed)

    def column(self, key: str) -> np.ndarray:
        """One metrics column as a float array (NaN where a row lacks it)."""
        return np.array([r.get(key, math.nan) for r in self.metrics], dtype=float)

    def value(self, key: str, default: Any = None) -> Any:
        """A hyperparameter: the job's override of dotted ``key``, else its config value, else ``default``."""
        if key in self.overrides:
            return self.overrides[key]
        node: Any = self.config
        for part in key.split("."):
            if not isinstance(node, dict) or part not in node:
                return default
            node = node[part]
        return node


def _to_float(value: Any) -> float:
    if value is None or value == "":
        return math.nan
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def _read_metrics(path: Path) -> list[dict[str, float]]:
    if not path.is_file():
        return []
    with open(path, newline="") as f:
        return [{k: _to_float(v) for k, v in row.items() if k is not None} for row in csv.DictReader(f)]


def _read_json(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def _read_checkpoint(path: Path) -> dict[str, Any] | None:
    """A checkpoint payload, memory-mapped (replay buffers are not read); None when absent or unreadable."""
    if not path.is_file():
        return None
    import torch

    for kwargs in ({"mmap": True}, {}):
        try:
            payload = torch.load(path, weights_only=True, map_location="cpu", **kwargs)
        except Exception as err:  # truncated, old format, not mmap-able: try plainly once, then give up
            error = err
            continue
        return payload if isinstance(payload, dict) else None
    log.warning("plotting: cannot read checkpoint %s: %s", path, error)
    return None


def _read_hydra_config(path: Path) -> dict[str, Any]:
    if not path.is_file():
        return {}
    from omegaconf import OmegaConf

    try:
        cfg = OmegaConf.load(path)
        try:
            data = OmegaConf.to_container(cfg, resolve=True)
        except Exception:  # an interpolation that only Hydra can resolve
            data = OmegaConf.to_container(cfg, resolve=False)
    except Exception as err:
        log.warning("plotting: cannot read %s: %s", path, err)
        return {}
    return data if isinstance(data, dict) else {}


def _parse_overrides(items: Iterable[Any]) -> dict[str, Any]:
    import yaml

    out: dict[str, Any] = {}
    for item in items:
        text = str(item)
        if "=" not in text:
            continue
        key, raw = text.split("=", 1)
        key = key.lstrip("+~").split("@", 1)[0].strip()
        try:
            value = yaml.safe_load(raw) if raw.strip() else raw
        except yaml.YAMLError:
            value = raw
        out[key] = value
    return out


def _read_overrides(run_dir: Path) -> dict[str, Any]:
    path = run_dir / ".hydra" / "overrides.yaml"
    if not path.is_file():
        return {}
    import yaml

    try:
        items = yaml.safe_load(path.read_text()) or []
    except (OSError, yaml.YAMLError) as err:
        log.warning("plotting: cannot read %s: %s", path, err)
        return {}
    return _parse_overrides(items if isinstance(items, list) else [])


def load_run(run_dir: str | Path) -> Run:
    """Read a run directory's ``metrics.csv``, ``summary.json`` and overrides (the config is read lazily)."""
    run_dir = Path(run_dir)
    return Run(
        path=run_dir,
        metrics=_read_metrics(run_dir / "metrics.csv"),
        summary=_read_json(run_dir / "summary.json"),
        overrides=_read_overrides(run_dir),
    )


def _natural_key(path: Path) -> list[Any]:
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", str(path))]


def find_runs(root: str | Path) -> list[Run]:
    """Every run directory (one holding ``metrics.csv``) at or under ``root``: a run, a multirun, or a tree.

    Runs come in natural order of their paths (``2_seed2`` before ``10_seed10``); ``plots`` folders are
    skipped. Each :class:`Run` carries its job's overrides (``.hydra/overrides.yaml``).
    """
    root = Path(root)
    if (root / "metrics.csv").is_file():
        return [load_run(root)]
    dirs = {p.parent for p in root.rglob("metrics.csv") if "plots" not in p.relative_to(root).parts[:-1]}
    return [load_run(d) for d in sorted(dirs, key=_natural_key)]


# ================================================================================================= helpers
def _new_figure(nrows: int = 1, ncols: int = 1, panel: tuple[float, float] = (3.4, 3.2),
                extra_h: float = 0.9, **kw) -> Figure:
    fig = Figure(figsize=(max(4.5, panel[0] * ncols), panel[1] * nrows + extra_h), layout="constrained", **kw)
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig: Figure, path: str | Path, svg: bool = False, dpi: int = 110) -> Path:
    """Write ``fig`` as PNG at ``path`` (suffix forced to ``.png``) and, with ``svg``, as SVG beside it."""
    path = Path(path).with_suffix(".png")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    if svg:
        fig.savefig(path.with_suffix(".svg"))
    return path


def _finish(fig: Figure, path: str | Path | None, svg: bool) -> Figure:
    if path is not None:
        save_figure(fig, path, svg=svg)
    return fig


def _suptitle(fig: Figure, text: str, fontsize: float = 12) -> None:
    """The figure title, each line wrapped to the figure's width."""
    width = max(20, int(fig.get_figwidth() * 72 / (0.58 * fontsize)))
    lines = [textwrap.fill(line, width) for line in text.split("\n")]
    fig.suptitle("\n".join(lines), fontsize=fontsize)


def _legend_below(fig: Figure, handles: list, max_cols: int = 6) -> None:
    """A legend under the panels with as many columns as the figure's width holds."""
    ncols = max(1, min(len(handles), max_cols, int(fig.get_figwidth() / 1.9)))
    fig.legend(handles=handles, loc="outside lower center", ncols=ncols, fontsize=8)


def _message(ax, text: str) -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, fontsize=10, color="0.3",
            wrap=True, zorder=10, bbox={"boxstyle": "round", "facecolor": "white", "edgecolor": "0.7", "alpha": 0.9})


def _rows_of(run: Any) -> tuple[list[dict] | None, Any]:
    if isinstance(run, Run):
        return run.metrics, None
    if isinstance(run, (str, Path)):
        return load_run(run).metrics, None
    if isinstance(run, Sequence) and not isinstance(run, (str, bytes)):
        return list(run), None
    return None, run  # a mapping of columns (dict, DataFrame)


def _series(run: Any, key: str) -> tuple[np.ndarray, np.ndarray]:
    """``(episodes, values)`` of one metric with NaN / inf entries dropped."""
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


def _smooth(values: np.ndarray, window: int) -> np.ndarray:
    if window <= 1 or len(values) == 0:
        return values
    c = np.cumsum(np.insert(values, 0, 0.0))
    idx = np.arange(1, len(values) + 1)
    lo = np.maximum(idx - window, 0)
    return (c[idx] - c[lo]) / (idx - lo)


def _aggregate(series: Sequence[tuple[np.ndarray, np.ndarray]], smooth: int = 1):
    """Median and (population) standard deviation over runs, per episode in the union of their episodes."""
    series = [(e, _smooth(v, smooth)) for e, v in series if len(e)]
    if not series:
        return np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0, dtype=int)
    episodes = np.unique(np.concatenate([e for e, _ in series]))
    table = np.full((len(series), len(episodes)), np.nan)
    for i, (e, v) in enumerate(series):
        table[i, np.searchsorted(episodes, e)] = v
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        median = np.nanmedian(table, axis=0)
        std = np.nanstd(table, axis=0)
    return episodes, median, std, np.isfinite(table).sum(0)


def _run_task(run: Any) -> str | None:
    if isinstance(run, Run):
        return run.task
    return None


def _infer_task(runs: Iterable[Any], task: str | None) -> str | None:
    if task is not None:
        return task
    tasks = {t for t in (_run_task(r) for r in runs) if t}
    return tasks.pop() if len(tasks) == 1 else None


# ======================================================================================== map and classifiers
def _draw_map(ax, info: TaskInfo, *, key_faded: bool = False, legend: list | None = None) -> None:
    """Walls, arena circles, start(s), goal, key and lock of ``info.map`` on ``ax`` (nothing without one)."""
    m = info.map
    if m is None:
        return
    xmin, xmax, ymin, ymax = m.extent
    for x0, y0, x1, y1 in np.asarray(m.walls, dtype=float).reshape(-1, 4):
        ax.add_patch(Rectangle((min(x0, x1), min(y0, y1)), abs(x1 - x0), abs(y1 - y0), facecolor=_WALL,
                               edgecolor="none", zorder=3))
    for cx, cy, r in m.circles:
        ax.add_patch(Circle((cx, cy), r, fill=False, edgecolor="0.35", linestyle="--", linewidth=1.0,
                            zorder=3))
    has_lock = m.lock is not None
    if not has_lock or not np.allclose(np.asarray(m.lock, float), np.asarray(m.goal, float)):
        ax.add_patch(Circle(tuple(np.asarray(m.goal, float)[:2]), m.goal_radius, facecolor="none",
                            edgecolor="darkgoldenrod", linewidth=1.5, zorder=4))
        ax.plot(*np.asarray(m.goal, float)[:2], marker="*", markersize=14, color="gold", markeredgecolor="k",
                linestyle="none", zorder=6)
    if m.key is not None:
        ax.plot(*np.asarray(m.key, float)[:2], marker="o", markersize=11, color="#1f4fd6",
                markeredgecolor="k", alpha=0.35 if key_faded else 1.0, linestyle="none", zorder=6)
    if has_lock:
        ax.plot(*np.asarray(m.lock, float)[:2], marker="o", markersize=11, color="#e0201b",
                markeredgecolor="k", linestyle="none", zorder=6)
    starts = np.asarray(m.starts, dtype=float).reshape(-1, 2)
    ax.plot(starts[:, 0], starts[:, 1], marker="X", markersize=10, color="white", markeredgecolor="k",
            linestyle="none", zorder=6)
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)
    ax.set_aspect("equal")
    if legend is not None:
        legend.extend(_map_handles(info))


def _map_handles(info: TaskInfo) -> list:
    """Legend entries for what :func:`_draw_map` draws."""
    m = info.map
    if m is None:
        return []
    out = [Line2D([], [], marker="X", color="white", markeredgecolor="k", linestyle="none", markersize=9,
                  label="start")]
    if m.lock is not None:
        out.append(Line2D([], [], marker="o", color="#e0201b", markeredgecolor="k", linestyle="none",
                          markersize=9, label="lock (goal, needs the key)"))
    if m.lock is None or not np.allclose(np.asarray(m.lock, float), np.asarray(m.goal, float)):
        out.append(Line2D([], [], marker="*", color="gold", markeredgecolor="k", linestyle="none",
                          markersize=12, label="goal"))
    if m.key is not None:
        out.append(Line2D([], [], marker="o", color="#1f4fd6", markeredgecolor="k", linestyle="none",
                          markersize=9, label="key"))
    if len(m.walls):
        out.append(Patch(facecolor=_WALL, label="wall"))
    return out


def _map_panel(info: TaskInfo, extent, width: float, title_h: float) -> tuple[float, float]:
    """A panel size that follows the map's aspect ratio (within 1:2 and 2:1)."""
    if extent is None:
        extent = info.map.extent if info.map is not None else (0.0, 1.0, 0.0, 1.0)
    xmin, xmax, ymin, ymax = extent
    aspect = min(max((ymax - ymin) / max(xmax - xmin, 1e-9), 0.5), 2.0)
    return width, width * aspect + title_h


def _axis_names(info: TaskInfo) -> tuple[str, str]:
    names = info.observation_names
    ix, iy = info.map_indices
    return (names[ix] if ix < len(names) else "x"), (names[iy] if iy < len(names) else "y")


def _classifier_of(item: Any):
    return getattr(item, "initiation_classifier", item)


def _has_key_index(info: TaskInfo, classifiers: Sequence[Any]) -> int | None:
    """The observation index of ``has_key`` when some classifier looks at it (Four Rooms), else None."""
    if "has_key" not in info.observation_names:
        return None
    idx = info.observation_names.index("has_key")
    for clf in classifiers:
        feats = getattr(clf, "feature_indices", None)
        feats = info.classifier_indices if feats is None else [int(i) for i in feats.tolist()]
        if idx in feats:
            return idx
    return None


def _extent(info: TaskInfo, classifiers: Sequence[Any]) -> tuple[float, float, float, float]:
    if info.map is not None:
        return tuple(float(v) for v in info.map.extent)
    ix, iy = info.map_indices
    pts = []
    for clf in classifiers:
        if clf is None:
            continue
        feats = clf.feature_indices.tolist()
        if ix in feats and iy in feats and clf.support_vectors.numel():
            sv = clf.support_vectors.detach().cpu().numpy()
            pts.append(sv[:, [feats.index(ix), feats.index(iy)]])
    if not pts:
        return (-1.0, 1.0, -1.0, 1.0)
    p = np.concatenate(pts)
    lo, hi = p.min(0), p.max(0)
    pad = 0.25 * np.maximum(hi - lo, 1e-3)
    return (lo[0] - pad[0], hi[0] + pad[0], lo[1] - pad[1], hi[1] + pad[1])


def _grid(extent, resolution: int) -> tuple[np.ndarray, np.ndarray]:
    xmin, xmax, ymin, ymax = extent
    w, h = xmax - xmin, ymax - ymin
    nx = max(2, int(round(resolution * (w / max(w, h)))))
    ny = max(2, int(round(resolution * (h / max(w, h)))))
    # cell centres, so imshow over ``extent`` puts each value where it was evaluated
    xs = xmin + (np.arange(nx) + 0.5) * w / nx
    ys = ymin + (np.arange(ny) + 0.5) * h / ny
    return xs, ys


def _evaluate_classifier(clf, info: TaskInfo, xs: np.ndarray, ys: np.ndarray, has_key: float | None,
                         has_key_index: int | None, chunk: int = 8192):
    """``(inside [ny, nx] bool, decision [ny, nx] float)`` on grid observations: the nominal start observation
    with its map x, y (and ``has_key``) replaced."""
    import torch

    device = clf.support_vectors.device
    base = torch.as_tensor(np.asarray(info.start_observations, dtype=np.float32)[0], device=device)
    gx, gy = np.meshgrid(xs, ys)
    obs = base.expand(gx.size, -1).clone()
    ix, iy = info.map_indices
    obs[:, ix] = torch.as_tensor(gx.reshape(-1), dtype=obs.dtype, device=device)
    obs[:, iy] = torch.as_tensor(gy.reshape(-1), dtype=obs.dtype, device=device)
    if has_key is not None and has_key_index is not None:
        obs[:, has_key_index] = float(has_key)
    with torch.no_grad():
        decision = torch.cat([clf.decision_function(part).cpu() for part in obs.split(chunk)])
    # membership as InitiationClassifier.forward decides it, without evaluating the SVM twice:
    # a two-class SVM accepts decision > 0, a one-class SVM decision >= 0
    inside = decision > 0 if int(clf.kind) == 2 else decision >= 0
    shape = gx.shape
    return inside.numpy().reshape(shape), decision.double().numpy().reshape(shape)


def _option_labels(items: Sequence[Any], labels: Sequence[str] | None) -> list[tuple[str, int]]:
    out = []
    for i, item in enumerate(items):
        index = int(getattr(item, "index", i + 1))
        if labels is not None:
            out.append((str(labels[i]), index))
            continue
        parent = getattr(item, "parent_index", None)
        target = "" if parent is None else (" \u2192 goal" if parent < 0 else f" \u2192 o{parent}")
        out.append((f"option {index}{target}", index))
    return out


def plot_initiation_sets(
    info: TaskInfo,
    classifiers: Sequence[Any] | Mapping[str, Any],
    *,
    labels: Sequence[str] | None = None,
    resolution: int = 120,
    max_cols: int = 6,
    examples: Sequence[tuple[Any, Any]] | None = None,
    title: str | None = None,
    path: str | Path | None = None,
    svg: bool = False,
) -> Figure:
    """Each learned option's initiation set on the task's map, one panel per option (paper Figures 2 and 6).

    Every classifier is evaluated on a ``resolution``-point grid over the map's extent; each grid point is
    the task's nominal start observation with its map x, y replaced. Red is inside the initiation set,
    blue-gray outside; a dark red line marks the decision boundary. Walls, start(s), goal, key and lock are
    drawn on top.
    When a classifier looks at ``has_key`` (Four Rooms: features ``(x, y, has_key)``) there are two rows, the
    first with ``has_key = 0`` and the second with ``has_key = 1``. More than ``max_cols`` options wrap into
    further rows (in blocks of two rows with ``has_key``).

    Args:
        info: the task's :class:`~torchrl_dsc.envs.TaskInfo` (its map may be None: then the grid covers the
            classifiers' support vectors and no map is drawn).
        classifiers: fitted :class:`~torchrl_dsc.modules.InitiationClassifier` objects, options that carry one
            as ``.initiation_classifier`` (their ``index`` and ``parent_index`` make the panel titles), or
            a mapping of panel title to either. Unfitted ones get a panel that says so. None at all gives one
            map panel saying that no option has been learned yet.
        labels: panel titles (default: ``option i -> parent``).
        examples: optional ``(positives, negatives)`` state arrays per classifier, drawn as small dots.
        title: the figure title (default: the task's name).
        path, svg: where to write the PNG (and the SVG beside it).
    """
    if isinstance(classifiers, Mapping):
        labels = list(classifiers.keys()) if labels is None else labels
        classifiers = list(classifiers.values())
    items = list(classifiers)
    clfs = [_classifier_of(c) for c in items]
    title = title or f"Initiation sets of learned options: {task_title(info.name)}"
    legend: list = []

    if not clfs:
        fig = _new_figure(1, 1, panel=_map_panel(info, None, 4.6, 0.5))
        ax = fig.add_subplot(1, 1, 1)
        _draw_map(ax, info, legend=legend)
        xl, yl = _axis_names(info)
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
        ax.set_title("no learned options yet (only the global option)", fontsize=10)
        _suptitle(fig, title)
        if legend:
            _legend_below(fig, legend)
        return _finish(fig, path, svg)

    key_idx = _has_key_index(info, clfs)
    key_rows = (0.0, 1.0) if key_idx is not None else (None,)
    ncols = max(1, min(len(clfs), max_cols))
    nblocks = math.ceil(len(clfs) / ncols)
    nrows = nblocks * len(key_rows)
    extent = _extent(info, clfs)
    fig = _new_figure(nrows, ncols, panel=_map_panel(info, extent, 3.0, 0.55), extra_h=1.1)
    xs, ys = _grid(extent, resolution)
    cmap = ListedColormap([_OUTSIDE, _INSIDE])
    xl, yl = _axis_names(info)
    names = _option_labels(items, labels)
    phases = [getattr(item, "phase", None) for item in items]
    for i, clf in enumerate(clfs):
        block, col = divmod(i, ncols)
        for r, has_key in enumerate(key_rows):
            row = block * len(key_rows) + r
            ax = fig.add_subplot(nrows, ncols, row * ncols + col + 1)
            name, index = names[i]
            sub = name if has_key is None else f"{name}\nhas_key = {int(has_key)}"
            phase = phases[i]
            if phase is not None and getattr(phase, "name", "DONE") != "DONE":
                sub += f" ({phase.name.lower().replace('_', ' ')})"
            ax.set_title(sub, fontsize=9, color=option_color(index))
            if clf is None or not getattr(clf, "is_fitted", False):
                _draw_map(ax, info, key_faded=bool(has_key))
                ax.set_xlim(extent[0], extent[1])
                ax.set_ylim(extent[2], extent[3])
                _message(ax, "classifier not fitted yet")
            else:
                inside, decision = _evaluate_classifier(clf, info, xs, ys, has_key, key_idx)
                ax.imshow(inside.astype(float), extent=extent, origin="lower", cmap=cmap, vmin=0, vmax=1,
                          interpolation="nearest", aspect="equal", zorder=1)
                if decision.min() < 0 < decision.max():
                    ax.contour(xs, ys, decision, levels=[0.0], colors="#7a0c0c", linewidths=0.8, zorder=2)
                _draw_map(ax, info, key_faded=bool(has_key))
                if examples is not None and i < len(examples) and examples[i] is not None:
                    _draw_examples(ax, info, examples[i], has_key, key_idx)
            ax.set_xlim(extent[0], extent[1])
            ax.set_ylim(extent[2], extent[3])
            if row == nrows - 1 or (block == nblocks - 1 and r == len(key_rows) - 1):
                ax.set_xlabel(xl)
            if col == 0:
                ax.set_ylabel(yl)
            ax.tick_params(labelsize=7)
    legend = [Patch(facecolor=_INSIDE, label="inside initiation set"),
              Patch(facecolor=_OUTSIDE, label="outside"), *_map_handles(info)]
    _suptitle(fig, title)
    _legend_below(fig, legend)
    return _finish(fig, path, svg)


def _draw_examples(ax, info: TaskInfo, pair, has_key, key_idx) -> None:
    ix, iy = info.map_indices
    for states, colour in zip(pair, ("#5a0000", "#0b2a6b")):
        if states is None:
            continue
        s = _as_numpy(states).astype(float)
        s = s.reshape(-1, info.obs_dim) if s.size else np.zeros((0, info.obs_dim))
        if len(s) and key_idx is not None and has_key is not None and s.shape[1] > key_idx:
            s = s[np.abs(s[:, key_idx] - has_key) < 0.5]
        if len(s):
            ax.plot(s[:, ix], s[:, iy], ".", markersize=2.5, color=colour, alpha=0.6, zorder=5)


# ============================================================================================ trajectories
def _traj_field(t: Any, *names: str, default: Any = None) -> Any:
    for n in names:
        if isinstance(t, Mapping) and n in t:
            return t[n]
        if hasattr(t, n):
            return getattr(t, n)
    return default


def _as_numpy(x: Any) -> np.ndarray:
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x)


def plot_trajectories(
    info: TaskInfo,
    trajectories: Sequence[Any],
    *,
    title: str | None = None,
    path: str | Path | None = None,
    svg: bool = False,
) -> Figure:
    """Test rollouts on the task's map, each point coloured by the option acting there (paper Figure 3).

    Black points are states where the policy over options chose the global option (primitive actions); every
    learned option has its own colour (:func:`option_color`, shared with the initiation-set panel titles).

    Args:
        info: the task's :class:`~torchrl_dsc.envs.TaskInfo`.
        trajectories: rollouts as written to ``eval_trajectories.pt`` (dicts with ``observations`` ``[T+1,
            obs_dim]``, ``options`` ``[T]``, ``start_index``, ``success``, ``return``) or
            :class:`~torchrl_dsc.evaluation.EvalResult` objects. An empty list gives the map with a note.
    """
    fig = _new_figure(1, 1, panel=_map_panel(info, None, 5.8, 0.4), extra_h=1.0)
    ax = fig.add_subplot(1, 1, 1)
    legend: list = []
    _draw_map(ax, info, legend=legend)
    ix, iy = info.map_indices
    seen: set[int] = set()
    n_success = 0
    all_xy = []
    for t in trajectories:
        obs = _as_numpy(_traj_field(t, "observations"))
        opts = _traj_field(t, "options", default=np.zeros(max(len(obs) - 1, 0)))
        opts = _as_numpy(opts).astype(int).reshape(-1)
        if obs.ndim != 2 or len(obs) == 0:
            continue
        n_success += bool(_traj_field(t, "success", default=False))
        xy = obs[:, [ix, iy]].astype(float)
        all_xy.append(xy)
        ax.plot(xy[:, 0], xy[:, 1], color="0.55", linewidth=0.7, alpha=0.8, zorder=4)
        n = min(len(opts), len(xy))
        for o in np.unique(opts[:n]):
            sel = np.flatnonzero(opts[:n] == o)
            ax.scatter(xy[sel, 0], xy[sel, 1], s=7, color=option_color(o), zorder=5, linewidths=0)
            seen.add(int(o))
        ax.plot(xy[-1, 0], xy[-1, 1], marker="s", markersize=5, color="white", markeredgecolor="k",
                linestyle="none", zorder=6)
    ax.set_xlabel(_axis_names(info)[0])
    ax.set_ylabel(_axis_names(info)[1])
    if info.map is None and all_xy:
        ax.set_aspect("equal", adjustable="datalim")
    n = len(all_xy)
    if n == 0:
        _message(ax, "no test rollouts yet")
        ax.set_title("test rollouts: none")
    else:
        ax.set_title(f"{n} test rollout{'s' if n != 1 else ''} from {info.n_starts} start"
                     f"{'s' if info.n_starts != 1 else ''}: {n_success}/{n} reached the goal", fontsize=10)
    handles = [Line2D([], [], marker="o", linestyle="none", color=option_color(o), markersize=6,
                      label="global option (primitive actions)" if o == 0 else f"option {o}")
               for o in sorted(seen)]
    if n:
        handles.append(Line2D([], [], marker="s", linestyle="none", color="white", markeredgecolor="k",
                              markersize=6, label="end of rollout"))
    handles += legend
    _suptitle(fig, title or f"Test trajectories: {task_title(info.name)}")
    if handles:
        _legend_below(fig, handles, max_cols=3)
    return _finish(fig, path, svg)


# ============================================================================================ curves
def _method_label(method: str, runs: Sequence[Any]) -> str:
    n = len(runs)
    return f"{method} ({n} seed{'s' if n != 1 else ''})"


def plot_learning_curves(
    runs_by_method: Mapping[str, Sequence[Any]],
    key: str | Sequence[str] = "eval/return",
    *,
    task: str | None = None,
    smooth: int = 1,
    title: str | None = None,
    path: str | Path | None = None,
    svg: bool = False,
) -> Figure:
    """Median per episode over each method's runs with a one-standard-deviation band (paper Figure 1).

    Episodes where a run has no value (NaN: no evaluation that episode) are skipped for that run; the median
    and the (population) standard deviation at an episode are over the runs that have a value there. One run
    gives its own curve and no band.

    Args:
        runs_by_method: method name -> its runs (one per seed).
        key: the metrics column, or several: one panel each, side by side.
        task: the task's config name for the title (default: inferred from :class:`Run` objects).
        smooth: trailing moving average over this many of a run's points before aggregating (1: none).
    """
    keys = [key] if isinstance(key, str) else list(key)
    all_runs = [r for runs in runs_by_method.values() for r in runs]
    task = _infer_task(all_runs, task)
    fig = _new_figure(1, len(keys), panel=(4.8, 3.6), extra_h=0.5)
    for k_i, k in enumerate(keys):
        ax = fig.add_subplot(1, len(keys), k_i + 1)
        drawn = False
        for m_i, (method, runs) in enumerate(runs_by_method.items()):
            ep, med, std, count = _aggregate([_series(r, k) for r in runs], smooth=smooth)
            if not len(ep):
                continue
            colour = f"C{m_i % 10}"
            ax.plot(ep, med, color=colour, linewidth=1.4, label=_method_label(method, runs))
            if len(runs) > 1:
                ax.fill_between(ep, med - std, med + std, color=colour, alpha=0.22, linewidth=0)
            drawn = True
        ax.set_xlabel("episode")
        ylabel = _YLABELS.get(k, k)
        ax.set_ylabel(f"{ylabel} (median)" if any(len(r) > 1 for r in runs_by_method.values()) else ylabel)
        ax.set_title(k, fontsize=10)
        ax.grid(alpha=0.3)
        if drawn:
            ax.legend(fontsize=8, loc="best")
        else:
            _message(ax, f"no {k} values yet")
    several = any(len(r) > 1 for r in runs_by_method.values())
    band = "\nmedian over seeds, band: \u00b11 std" if several else ""
    _suptitle(fig, title or f"Learning curves: {task_title(task)}{band}", fontsize=11)
    return _finish(fig, path, svg)


def plot_skills_over_time(
    runs: Sequence[Any] | Mapping[str, Sequence[Any]],
    *,
    task: str | None = None,
    per_seed: bool = True,
    title: str | None = None,
    path: str | Path | None = None,
    svg: bool = False,
) -> Figure:
    """The number of learned skills (``options/count``) against episodes across seeds (paper Figure 7c).

    Each group (a mapping's entries, or the one list) gets its median over seeds with a one-standard-deviation
    band; with ``per_seed`` every seed is also drawn as a thin line.
    """
    groups = dict(runs) if isinstance(runs, Mapping) else {None: list(runs)}
    all_runs = [r for rs in groups.values() for r in rs]
    task = _infer_task(all_runs, task)
    fig = _new_figure(1, 1, panel=(5.2, 3.6), extra_h=0.5)
    ax = fig.add_subplot(1, 1, 1)
    drawn = False
    for g_i, (label, rs) in enumerate(groups.items()):
        colour = f"C{g_i % 10}"
        series = [_series(r, "options/count") for r in rs]
        if per_seed and len(rs) > 1:
            for e, v in series:
                ax.step(e, v, where="post", color=colour, linewidth=0.6, alpha=0.35)
        ep, med, std, _ = _aggregate(series)
        if not len(ep):
            continue
        name = "median" if label is None else str(label)
        ax.step(ep, med, where="post", color=colour, linewidth=1.6, label=_method_label(name, rs))
        if len(rs) > 1:
            ax.fill_between(ep, med - std, med + std, step="post", color=colour, alpha=0.2, linewidth=0)
        drawn = True
    ax.set_xlabel("episode")
    ax.set_ylabel("learned skills (options/count)")
    ax.grid(alpha=0.3)
    ax.yaxis.get_major_locator().set_params(integer=True)
    if drawn:
        ax.legend(fontsize=8, loc="lower right")
    else:
        _message(ax, "no options/count values yet")
    _suptitle(fig, title or f"Skills over time: {task_title(task)}", fontsize=11)
    return _finish(fig, path, svg)


def _run_performance(run: Any, key: str) -> float:
    _, v = _series(run, key)
    return float(np.mean(v)) if len(v) else math.nan


def ablation_table(groups: Mapping[Any, Sequence[Any]], key: str = "train/return") -> list[dict[str, Any]]:
    """Per swept value: each run's mean of ``key`` over its episodes, and their mean and (population) std.

    Examples:
        >>> run = [{"episode": 1, "train/return": -10.0}, {"episode": 2, "train/return": -6.0}]
        >>> ablation_table({2: [run]})
        [{'value': 2, 'n': 1, 'mean': -8.0, 'std': 0.0, 'per_run': [-8.0]}]
    """
    out = []
    for value in _sorted_values(groups):
        perf = [_run_performance(r, key) for r in groups[value]]
        perf = [p for p in perf if math.isfinite(p)]
        out.append({"value": value, "n": len(perf), "mean": float(np.mean(perf)) if perf else math.nan,
                    "std": float(np.std(perf)) if perf else math.nan, "per_run": perf})
    return out


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)


def _sorted_values(groups: Mapping[Any, Any]) -> list[Any]:
    values = list(groups.keys())
    if all(_is_number(v) for v in values):
        return sorted(values)
    return values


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

    Performance is each run's mean cumulative training reward (the mean of ``key`` over its episodes); the
    points are the mean over the runs (seeds) of each value, the error bars one (population) standard
    deviation, and the small dots the runs themselves. Numeric values share a numeric axis; others are
    categories.
    """
    table = ablation_table(groups, key)
    all_runs = [r for rs in groups.values() for r in rs]
    task = _infer_task(all_runs, task)
    fig = _new_figure(1, 1, panel=(5.0, 3.6), extra_h=0.5)
    ax = fig.add_subplot(1, 1, 1)
    numeric = all(_is_number(row["value"]) for row in table)
    xs = [float(row["value"]) if numeric else i for i, row in enumerate(table)]
    rows = [(x, row) for x, row in zip(xs, table) if row["n"]]
    if rows:
        ax.errorbar([x for x, _ in rows], [r["mean"] for _, r in rows], yerr=[r["std"] for _, r in rows],
                    marker="o", capsize=4, color="C0", label="mean \u00b1 1 std over seeds")
        for x, r in rows:
            ax.scatter([x] * len(r["per_run"]), r["per_run"], s=10, color="0.4", alpha=0.6, zorder=3)
        ax.legend(fontsize=8, loc="best")
    else:
        _message(ax, f"no {key} values")
    ax.set_xticks(xs)
    ax.set_xticklabels([str(row["value"]) for row in table])
    ax.set_xlabel(xlabel)
    ax.set_ylabel(f"mean {_YLABELS.get(key, key)} per episode")
    ax.grid(alpha=0.3)
    n = sorted({row["n"] for row in table})
    seeds = "/".join(str(v) for v in n)
    _suptitle(fig, title or f"{task_title(task)}: performance against {xlabel}\n(mean \u00b1 1 std over "
                 f"{seeds} seed{'s' if n != [1] else ''} per value)", fontsize=11)
    return _finish(fig, path, svg)


# ============================================================================================ comparison
def success_at_budget(run: Any, budget: int, window: int = 10) -> float | None:
    """Mean eval/success of the last ``window`` evaluations with episode <= ``budget``; None if the run stopped
    before ``budget`` episodes."""
    ep, v = _series(run, "eval/success")
    last_episode = _series(run, "episode")[1]
    if not len(last_episode) or last_episode.max() < budget:
        return None  # the run never got that far
    sel = v[ep <= budget]
    if not len(sel):
        return None
    return float(np.mean(sel[-window:]))


def episodes_to_threshold(run: Any, threshold: float = 0.8, window: int = 10) -> int | None:
    """The first episode at which the mean eval/success of the last ``window`` evaluations reaches ``threshold``."""
    ep, v = _series(run, "eval/success")
    if len(v) < window:
        return None
    mean = np.convolve(v, np.ones(window) / window, mode="valid")  # mean[i] = mean of v[i : i + window]
    hit = np.flatnonzero(mean >= threshold - 1e-12)
    return None if not len(hit) else int(ep[hit[0] + window - 1])


def _round(x: float | None, digits: int = 12) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), digits)


def comparison_definitions(window: int = 10, threshold: float = 0.8) -> dict[str, str]:
    """The exact definitions of :func:`compare_runs`' numbers (written above the table and into the JSON)."""
    return {
        "success@B": (
            f"for each seed that ran at least B episodes: the mean eval/success over its last {window} "
            f"evaluated episodes with episode <= B (NaN rows skipped); then the mean and population std over "
            f"those seeds (n = how many)"),
        "episodes_to_threshold": (
            f"for each seed: the first episode at which the mean eval/success of the last {window} evaluated "
            f"episodes (that one included) is >= {threshold}; the median over the seeds "
            f"that reached it, and how many of the seeds did"),
        "seeds": "number of runs of the method (one per seed)",
    }


def compare_runs(
    runs: Sequence[Run],
    budgets: Sequence[int],
    *,
    window: int = 10,
    threshold: float = 0.8,
) -> list[dict[str, Any]]:
    """One row per (task, method): eval success at each episode budget, episodes to ``threshold``, seeds.

    See :func:`comparison_definitions` for the exact definitions. Rows come sorted by task then method.
    """
    groups: dict[tuple[str, str], list[Run]] = {}
    for r in runs:
        groups.setdefault((r.task or "?", r.method), []).append(r)
    rows = []
    for (task, method), rs in sorted(groups.items()):
        success = {}
        for b in budgets:
            vals = [s for s in (success_at_budget(r, int(b), window) for r in rs) if s is not None]
            success[str(int(b))] = {"mean": _round(float(np.mean(vals))) if vals else None,
                                    "std": _round(float(np.std(vals))) if vals else None, "n": len(vals)}
        firsts = [e for e in (episodes_to_threshold(r, threshold, window) for r in rs) if e is not None]
        rows.append({
            "task": task,
            "method": method,
            "seeds": len(rs),
            "seed_values": [r.seed for r in rs],
            "success_at": success,
            "episodes_to_threshold": {"median": float(np.median(firsts)) if firsts else None,
                                      "reached": len(firsts), "of": len(rs)},
            "runs": [str(r.path) for r in rs],
        })
    return rows


def comparison_markdown(rows: Sequence[Mapping[str, Any]], budgets: Sequence[int], *, window: int = 10,
                        threshold: float = 0.8) -> str:
    """:func:`compare_runs`' rows as a markdown table, its definitions written above it."""
    d = comparison_definitions(window, threshold)
    lines = [
        f"success@B = {d['success@B']}.",
        "",
        f"episodes to {threshold} = {d['episodes_to_threshold']}.",
        "",
    ]
    head = ["task", "method", "seeds"] + [f"success@{int(b)} (mean \u00b1 std, n)" for b in budgets]
    head += [f"episodes to {threshold} eval success (median)", f"seeds reaching {threshold}"]
    lines.append("| " + " | ".join(head) + " |")
    lines.append("|" + "|".join("---" for _ in head) + "|")
    for row in rows:
        cells = [str(row["task"]), str(row["method"]), str(row["seeds"])]
        for b in budgets:
            s = row["success_at"][str(int(b))]
            if s["mean"] is None:
                cells.append("\u2014")
            else:
                cells.append(f"{s['mean']:.3f} \u00b1 {s['std']:.3f} (n={s['n']})")
        e = row["episodes_to_threshold"]
        cells.append("\u2014" if e["median"] is None else f"{e['median']:g}")
        cells.append(f"{e['reached']}/{e['of']}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


# ============================================================================================ one run
def _info_for_run(run: Run) -> TaskInfo | None:
    cfg = run.config
    t = cfg.get("task") if isinstance(cfg.get("task"), dict) else {}
    name = t.get("name") or run.task
    if not name:
        return None
    overrides: dict[str, Any] = {}
    if t.get("layout"):
        overrides["layout"] = str(t["layout"]).replace("|", "\n")
        if t.get("cell_size") is not None:
            overrides["cell_size"] = float(t["cell_size"])
    try:
        from torchrl_dsc.envs import task_info

        # the seed picks the reacher's fixed target, as in the Trainer's env
        return task_info(name, seed=int(cfg.get("seed", run.seed or 0)), **overrides)
    except Exception as err:
        log.warning("plotting: cannot rebuild the task of %s (%s): %s", run.path, name, err)
        return None


@dataclass
class _StoredOption:
    """An option rebuilt from a checkpoint entry, as much of it as the figures need."""

    index: int
    parent_index: int
    phase: Any
    initiation_classifier: Any
    positive_states: Any = None
    negative_states: Any = None


def _options_from_checkpoint(payload: Mapping[str, Any]) -> list[_StoredOption]:
    from torchrl_dsc.modules.initiation import InitiationClassifier
    from torchrl_dsc.modules.option import OptionPhase

    out = []
    prefix = "initiation_classifier."
    for i, entry in enumerate(payload.get("agent", {}).get("options", [])):
        state = entry.get("state", {})
        sub = {k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)}
        if i == 0 or "feature_indices" not in sub:
            continue  # the global option has no classifier
        clf = InitiationClassifier(sub["feature_indices"].tolist())
        clf.load_state_dict(sub)
        try:
            phase = OptionPhase(int(entry.get("phase", 2)))
        except ValueError:
            phase = None
        out.append(_StoredOption(i, int(entry.get("parent", -1)), phase, clf, state.get("positive_states"),
                                 state.get("negative_states")))
    return out


def _options_from_agent(agent: Any) -> list[Any]:
    option_set = getattr(agent, "option_set", None)
    if option_set is None:
        return []
    return [o for o in option_set if not getattr(o, "is_global", False)
            and getattr(o, "initiation_classifier", None) is not None]


def plot_run(
    run_dir: str | Path,
    agent: Any = None,
    info: TaskInfo | None = None,
    svg: bool = False,
    out_dir: str | Path | None = None,
) -> dict[str, Path]:
    """Write a run's four figures into ``run_dir/plots`` (or ``out_dir``); returns ``{name: png path}``.

    ``initiation_sets.png`` (from ``agent.option_set`` when an agent is given, else from ``checkpoint.pt``),
    ``trajectories.png`` (``eval_trajectories.pt``), ``learning_curve.png`` (test return, test success and
    training return from ``metrics.csv``) and ``skills_over_time.png``. The task is ``info`` or is rebuilt
    from the checkpoint's config (task name, layout, cell size, seed). A run with no learned option gets an
    initiation figure that says so; a missing file skips what needs it (logged). A figure that fails is logged
    and skipped, never raised: the Trainer calls this during training.
    """
    run_dir = Path(run_dir)
    out = Path(out_dir) if out_dir is not None else run_dir / "plots"
    run = load_run(run_dir)
    cfg = getattr(agent, "cfg", None)
    method = str(getattr(cfg, "method", None) or run.method) if cfg is not None else run.method
    if info is None:
        info = _info_for_run(run)
    task = info.name if info is not None else run.task
    written: dict[str, Path] = {}

    def attempt(name: str, draw) -> None:
        try:
            fig = draw()
        except Exception:
            log.warning("plotting: %s for %s failed", name, run_dir, exc_info=True)
            return
        if fig is not None:
            written[name] = save_figure(fig, out / f"{name}.png", svg=svg)

    def initiation():
        if info is None:
            log.info("plotting: no task for %s; initiation sets skipped", run_dir)
            return None
        if agent is not None:
            options = _options_from_agent(agent)
        else:
            payload = _read_checkpoint(run_dir / "checkpoint.pt")
            if payload is None:
                log.info("plotting: no checkpoint.pt in %s; initiation sets skipped", run_dir)
                return None
            options = _options_from_checkpoint(payload)
        return plot_initiation_sets(info, options)

    def trajectories():
        path = run_dir / "eval_trajectories.pt"
        if info is None:
            return None
        if not path.is_file():
            log.info("plotting: no eval_trajectories.pt in %s; drawing an empty map", run_dir)
            return plot_trajectories(info, [])
        import torch

        return plot_trajectories(info, torch.load(path, weights_only=True, map_location="cpu"))

    attempt("initiation_sets", initiation)
    attempt("trajectories", trajectories)
    if run.metrics:
        attempt("learning_curve", lambda: plot_learning_curves(
            {method: [run]}, key=("eval/return", "eval/success", "train/return"), task=task))
        attempt("skills_over_time", lambda: plot_skills_over_time({method: [run]}, task=task))
    else:
        log.info("plotting: no metrics.csv rows in %s; curves skipped", run_dir)
    return written
