"""Figures on the task's map: initiation sets (paper Figures 2 and 6) and test trajectories (Figure 3).

Both take the task's :class:`~torchrl_dsc.envs.TaskInfo` (its top-down map: walls, starts, goal, key, lock) and
plain data: fitted :class:`~torchrl_dsc.modules.InitiationClassifier` objects, or rollouts as the Trainer writes
them to ``eval_trajectories.pt``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch, Rectangle

from torchrl_dsc.plotting._style import (
    INSIDE,
    OUTSIDE,
    WALL,
    finish,
    legend_below,
    message,
    new_figure,
    option_color,
    suptitle,
    task_title,
)

if TYPE_CHECKING:
    from torchrl_dsc.envs.base import TaskInfo

__all__ = ["has_key_index", "plot_initiation_sets", "plot_trajectories"]

def _draw_map(ax, info: TaskInfo, *, key_faded: bool = False, legend: list | None = None) -> None:
    """Walls, arena circles, start(s), goal, key and lock of ``info.map`` on ``ax`` (nothing without one)."""
    m = info.map
    if m is None:
        return
    xmin, xmax, ymin, ymax = m.extent
    for x0, y0, x1, y1 in np.asarray(m.walls, dtype=float).reshape(-1, 4):
        ax.add_patch(Rectangle((min(x0, x1), min(y0, y1)), abs(x1 - x0), abs(y1 - y0), facecolor=WALL,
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
    out: list[Any] = [Line2D([], [], marker="X", color="white", markeredgecolor="k", linestyle="none", markersize=9,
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
        out.append(Patch(facecolor=WALL, label="wall"))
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


def has_key_index(info: TaskInfo, classifiers: Sequence[Any] | None = None) -> int | None:
    """The observation index of ``has_key`` when the classifiers look at it, else None.

    A classifier looks at what its ``feature_indices`` name; without classifiers (or for one without
    ``feature_indices``) the task's :attr:`~torchrl_dsc.envs.TaskInfo.classifier_indices` decide.

    Examples:
        >>> from torchrl_dsc.envs import task_info
        >>> has_key_index(task_info("four_rooms_key")), has_key_index(task_info("point_maze"))
        (2, None)
    """
    if "has_key" not in info.observation_names:
        return None
    idx = info.observation_names.index("has_key")
    feature_sets = []
    for clf in classifiers or ():
        feats = getattr(_classifier_of(clf), "feature_indices", None)
        feature_sets.append(info.classifier_indices if feats is None else [int(i) for i in feats.tolist()])
    if not feature_sets:
        feature_sets = [info.classifier_indices]
    return idx if any(idx in feats for feats in feature_sets) else None


def _extent(info: TaskInfo, classifiers: Sequence[Any]) -> tuple[float, float, float, float]:
    if info.map is not None:
        xmin, xmax, ymin, ymax = (float(v) for v in info.map.extent)
        return xmin, xmax, ymin, ymax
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
    """Each learned option's initiation set on the task's map, one column per option (paper Figures 2 and 6).

    Every classifier is evaluated on a ``resolution``-point grid over the map's extent; each grid point is
    the task's nominal start observation with its map x, y replaced. Red is inside the initiation set,
    blue-gray outside; a dark red line marks the decision boundary. Walls, start(s), goal, key and lock are
    drawn on top. When the classifiers look at ``has_key`` (:func:`has_key_index`; Four Rooms: features
    ``(x, y, has_key)``) each option gets two rows, as in the paper's Figure 2: ``has_key = 0`` on top,
    ``has_key = 1`` below (the key drawn faded there: it is held). More than ``max_cols`` options wrap into
    further rows (blocks of two rows with ``has_key``).

    Args:
        info: the task's :class:`~torchrl_dsc.envs.TaskInfo` (its map may be None: then the grid covers the
            classifiers' support vectors and no map is drawn).
        classifiers: fitted :class:`~torchrl_dsc.modules.InitiationClassifier` objects, options that carry one
            as ``.initiation_classifier`` (their ``index`` and ``parent_index`` make the column titles), or
            a mapping of column title to either. Unfitted ones get a panel that says so. None at all gives one
            map panel saying that no option has been learned yet.
        labels: column titles (default: ``option i -> parent``).
        examples: optional ``(positives, negatives)`` state arrays per classifier, drawn as small dots.
        title: the figure title (default: the task's name).
        path, svg: where to write the PNG (and the SVG beside it).
    """
    if isinstance(classifiers, Mapping):
        labels = list(classifiers.keys()) if labels is None else labels
        classifiers = list(classifiers.values())
    items = list(classifiers)
    clfs = [_classifier_of(c) for c in items]
    head = f"Initiation sets: {task_title(info.name)}"

    if not clfs:
        fig = new_figure(1, 1, panel=_map_panel(info, None, 4.6, 0.5))
        ax = fig.add_subplot(1, 1, 1)
        legend: list = []
        _draw_map(ax, info, legend=legend)
        xl, yl = _axis_names(info)
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
        ax.set_title("no learned options yet (only the global option)", fontsize=10)
        suptitle(fig, title or head)
        if legend:
            legend_below(fig, legend)
        return finish(fig, path, svg)

    key_idx = has_key_index(info, clfs)
    key_rows = (0.0, 1.0) if key_idx is not None else (None,)
    ncols = max(1, min(len(clfs), max_cols))
    nblocks = math.ceil(len(clfs) / ncols)
    nrows = nblocks * len(key_rows)
    extent = _extent(info, clfs)
    fig = new_figure(nrows, ncols, panel=_map_panel(info, extent, 3.0, 0.1), extra_h=1.2 + 0.35 * nblocks)
    xs, ys = _grid(extent, resolution)
    cmap = ListedColormap([OUTSIDE, INSIDE])
    xl, yl = _axis_names(info)
    names = _option_labels(items, labels)
    phases = [getattr(item, "phase", None) for item in items]
    for i, clf in enumerate(clfs):
        block, col = divmod(i, ncols)
        for r, has_key in enumerate(key_rows):
            row = block * len(key_rows) + r
            ax = fig.add_subplot(nrows, ncols, row * ncols + col + 1)
            name, index = names[i]
            phase = phases[i]
            if phase is not None and getattr(phase, "name", "DONE") != "DONE":
                name += f" ({phase.name.lower().replace('_', ' ')})"
            if r == 0:
                ax.set_title(name, fontsize=9, color=option_color(index))
            if clf is None or not getattr(clf, "is_fitted", False):
                _draw_map(ax, info, key_faded=bool(has_key))
                message(ax, "classifier not fitted yet")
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
                row_name = "" if has_key is None else f"has_key = {int(has_key)}\n"
                ax.set_ylabel(row_name + yl)
            ax.tick_params(labelsize=7)
    legend = [Patch(facecolor=INSIDE, label="inside initiation set"),
              Patch(facecolor=OUTSIDE, label="outside"), *_map_handles(info)]
    note = "\ncolumns: options; rows: has_key = 0 (no key), has_key = 1 (key held)" if key_idx is not None else ""
    suptitle(fig, (title or head) + note)
    legend_below(fig, legend)
    return finish(fig, path, svg)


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
    """Test rollouts on the task's map, each step coloured by the option acting there (paper Figure 3).

    Each step is a segment from its state to the next, with a dot at its state, in the colour of the option
    that acted (:func:`~torchrl_dsc.plotting.option_color`, shared with the initiation-set titles): black where
    the policy over options chose the global option (primitive actions). A white square marks each rollout's
    last state, where its last segment ends.

    Args:
        info: the task's :class:`~torchrl_dsc.envs.TaskInfo`.
        trajectories: rollouts as written to ``eval_trajectories.pt`` (dicts with ``observations`` ``[T+1,
            obs_dim]``, ``options`` ``[T]``, ``start_index``, ``success``, ``return``) or
            :class:`~torchrl_dsc.evaluation.EvalResult` objects. An empty list gives the map with a note.
    """
    fig = new_figure(1, 1, panel=_map_panel(info, None, 5.8, 0.4), extra_h=1.0)
    ax = fig.add_subplot(1, 1, 1)
    legend: list = []
    _draw_map(ax, info, legend=legend)
    ix, iy = info.map_indices
    seen: set[int] = set()
    n_success = 0
    all_xy = []
    for t in trajectories:
        obs = _as_numpy(_traj_field(t, "observations"))
        if obs.ndim != 2 or len(obs) == 0:
            continue
        opts = _traj_field(t, "options", default=np.zeros(max(len(obs) - 1, 0)))
        opts = _as_numpy(opts).astype(int).reshape(-1)
        n_success += bool(_traj_field(t, "success", default=False))
        xy = obs[:, [ix, iy]].astype(float)
        all_xy.append(xy)
        n = min(len(opts), len(xy) - 1)  # steps: a segment from xy[i] to xy[i + 1] by option opts[i]
        if n > 0:
            segments = np.stack([xy[:n], xy[1:n + 1]], axis=1)
            ax.add_collection(LineCollection(list(segments), colors=[option_color(o) for o in opts[:n]],
                                             linewidths=1.2, zorder=4, capstyle="round"))
        for o in np.unique(opts[:n]):
            sel = np.flatnonzero(opts[:n] == o)
            ax.scatter(xy[sel, 0], xy[sel, 1], s=7, color=option_color(o), zorder=5, linewidths=0)
            seen.add(int(o))
        ax.plot(xy[-1, 0], xy[-1, 1], marker="s", markersize=5, color="white", markeredgecolor="k",
                linestyle="none", zorder=6)
    ax.set_xlabel(_axis_names(info)[0])
    ax.set_ylabel(_axis_names(info)[1])
    if info.map is None and all_xy:
        ax.autoscale_view()
        ax.set_aspect("equal", adjustable="datalim")
    n = len(all_xy)
    if n == 0:
        message(ax, "no test rollouts yet")
        ax.set_title("test rollouts: none")
    else:
        where = (f"{info.n_starts} start{'s' if info.n_starts != 1 else ''}" if info.selectable_starts
                 else "the env's own reset")
        ax.set_title(f"{n} test rollout{'s' if n != 1 else ''} from {where}: {n_success}/{n} reached the goal",
                     fontsize=10)
    handles = [Line2D([], [], marker="o", color=option_color(o), markersize=5,
                      label="global option (primitive actions)" if o == 0 else f"option {o}")
               for o in sorted(seen)]
    if n:
        handles.append(Line2D([], [], marker="s", linestyle="none", color="white", markeredgecolor="k",
                              markersize=6, label="end of rollout"))
    handles += legend
    suptitle(fig, title or f"Test trajectories: {task_title(info.name)}")
    if handles:
        legend_below(fig, handles, max_cols=3)
    return finish(fig, path, svg)
