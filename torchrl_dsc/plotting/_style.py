"""What every figure shares: task titles, option colours, group line styles, figure creation and writing.

Figures are built on matplotlib's object API with an Agg canvas, never through ``pyplot``: importing the
plotting package selects no backend, leaves an interactive session's backend alone and needs no display.
"""

from __future__ import annotations

import textwrap
from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

#: Config task name -> the paper's name for it, used in titles.
TASK_TITLES = {
    "point_maze": "Point-Maze",
    "four_rooms_key": "Four Rooms with Lock and Key",
    "point_e_maze": "Point E-Maze",
    "reacher": "Fixed Reacher",
    "ant_maze": "Ant-Maze",
}

INSIDE, OUTSIDE, WALL = "#d62728", "#b9c7d6", "#3b3b3b"
# 16 option colours (matplotlib's tab10 without red, the initiation sets' "inside", and gray, then their light
# tab20 partners): the E-Maze tree has 16 skills. Option 0, the global option, is black as in the paper's Figure 3.
_PALETTE = ("#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#bcbd22", "#17becf",
            "#aec7e8", "#ffbb78", "#98df8a", "#c5b0d5", "#c49c94", "#f7b6d2", "#dbdb8d", "#9edae5")
# Groups of runs in one panel: a colour, a dash pattern and a width each. Later groups are drawn thinner and on
# top, so two groups with the same curve show as a wide line with a narrow dashed one inside it.
_GROUP_COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf")
_GROUP_DASHES = ("-", "--", "-.", ":")

#: Panel y labels of the metrics columns.
YLABELS = {
    "eval/return": "test return",
    "eval/success": "test success rate",
    "train/return": "training return",
    "train/success": "training success",
    "train/length": "episode length (steps)",
    "options/count": "learned skills",
}

#: Metrics that are rates in [0, 1]: their axes run from 0 to 1.
RATES = frozenset({"eval/success", "train/success"})
#: Metrics that count things: their axes start at 0 and carry integer ticks.
COUNTS = frozenset({"options/count", "options/pending", "train/length"})


def option_color(index: int) -> str:
    """The colour of option ``index`` in every figure: black for the global option 0, then a fixed palette.

    Examples:
        >>> option_color(0), option_color(1), option_color(17) == option_color(1)
        ('black', '#1f77b4', True)
    """
    return "black" if int(index) == 0 else _PALETTE[(int(index) - 1) % len(_PALETTE)]


def task_title(task: str | None) -> str:
    """The paper's name for a config task name; the name itself when unknown, ``""`` when None.

    Examples:
        >>> task_title("four_rooms_key"), task_title("my_maze"), task_title(None)
        ('Four Rooms with Lock and Key', 'my_maze', '')
    """
    return "" if task is None else TASK_TITLES.get(task, task)


def group_style(i: int, n: int = 2) -> dict:
    """Line keyword arguments of the ``i``-th of ``n`` groups in a panel (colour, dashes, width, z-order).

    Examples:
        >>> [(s["linestyle"], s["linewidth"]) for s in (group_style(0, 2), group_style(1, 2))]
        [('-', 3.0), ('--', 2.4)]
    """
    width = 1.6 if n == 1 else max(1.0, 3.0 - 0.6 * i)
    return {"color": _GROUP_COLOURS[i % len(_GROUP_COLOURS)], "linestyle": _GROUP_DASHES[i % len(_GROUP_DASHES)],
            "linewidth": width, "zorder": 3 + i}


def new_figure(nrows: int = 1, ncols: int = 1, panel: tuple[float, float] = (3.4, 3.2), extra_h: float = 0.9,
               **kw) -> Figure:
    fig = Figure(figsize=(max(4.5, panel[0] * ncols), panel[1] * nrows + extra_h), layout="constrained", **kw)
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig: Figure, path: str | Path, svg: bool = False, dpi: int = 110) -> Path:
    """Write ``fig`` as PNG at ``path`` (suffix forced to ``.png``) and, with ``svg``, as SVG beside it.

    Returns the PNG's path; missing folders are created.
    """
    path = Path(path).with_suffix(".png")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    if svg:
        fig.savefig(path.with_suffix(".svg"))
    return path


def finish(fig: Figure, path: str | Path | None, svg: bool) -> Figure:
    if path is not None:
        save_figure(fig, path, svg=svg)
    return fig


def suptitle(fig: Figure, text: str, fontsize: float = 12) -> None:
    """The figure title, each line wrapped to the figure's width."""
    width = max(20, int(fig.get_figwidth() * 72 / (0.58 * fontsize)))
    lines = [textwrap.fill(line, width) for line in text.split("\n")]
    fig.suptitle("\n".join(lines), fontsize=fontsize)


def legend_below(fig: Figure, handles: list, max_cols: int = 6) -> None:
    """A legend under the panels with as many columns as the figure's width holds."""
    ncols = max(1, min(len(handles), max_cols, int(fig.get_figwidth() / 1.9)))
    fig.legend(handles=handles, loc="outside lower center", ncols=ncols, fontsize=8)


def message(ax, text: str) -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, fontsize=10, color="0.3",
            wrap=True, zorder=10, bbox={"boxstyle": "round", "facecolor": "white", "edgecolor": "0.7", "alpha": 0.9})


def episode_axis(ax) -> None:
    """Label the x axis "episode" with integer ticks only."""
    ax.set_xlabel("episode")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))


def value_axis(ax, key: str, top: float | None = None) -> None:
    """Bound the y axis of metric ``key``: rates on [0, 1], counts from 0 with integer ticks."""
    if key in RATES:
        ax.set_ylim(0.0, 1.04)
    elif key in COUNTS:
        ax.set_ylim(0.0, max(1.0, float(top or 0.0)) * 1.08 + 0.1)
        ax.yaxis.set_major_locator(MaxNLocator(integer=True))
