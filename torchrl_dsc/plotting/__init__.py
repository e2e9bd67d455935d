"""Figures of DSC runs drawn from data (the paper's Figures 1, 2, 3, 5, 6, 7c, 8), and readers of run folders.

=============================  ======================================================================  ==========
function                       what it draws or computes                                               paper
=============================  ======================================================================  ==========
:func:`plot_initiation_sets`   each option's initiation set on the map; rows ``has_key`` = 0 and 1     Fig. 2, 6
                               where the classifiers see it
:func:`plot_trajectories`      test rollouts on the map, each step in the colour of its option         Fig. 3
:func:`plot_learning_curves`   median over seeds per episode with an interquartile band                Fig. 1
:func:`plot_skills_over_time`  the number of learned skills against episodes, across seeds             Fig. 7c
:func:`plot_ablation`          performance against a swept hyperparameter (median, IQR)                Fig. 5, 8
:func:`plot_run`               a run's figures into ``run_dir/plots`` (used by the Trainer)
:func:`run_figure`             one of a run's figures, to write wherever you like
:func:`find_runs`              every run (folder with ``metrics.csv``) under a folder, records included
:func:`group_runs`             runs split by task, method and configuration
:func:`compare_runs`           per group and seed: first goal hit, episodes to 0.8, final success, ...
=============================  ======================================================================  ==========

Every figure function takes plain data, returns the :class:`matplotlib.figure.Figure` and, given ``path``,
writes it as PNG (and as SVG next to it with ``svg=True``). Figures are built on matplotlib's object API with
an Agg canvas, never through ``pyplot``: importing this package selects no backend, leaves an interactive
session's backend alone and needs no display. A returned figure still shows in a notebook cell.

The figures cannot overstate: bands are interquartile ranges (never outside the data), success axes run from 0
to 1, counts from 0 with integer ticks, episodes have integer ticks, every smoothing window is in the title,
groups with the same curve stay visible, and runs of different tasks or configurations are never pooled.

Modules: :mod:`~torchrl_dsc.plotting.runs` (runs, records), :mod:`~torchrl_dsc.plotting.groups`,
:mod:`~torchrl_dsc.plotting.curves`, :mod:`~torchrl_dsc.plotting.maps`, :mod:`~torchrl_dsc.plotting.comparison`,
:mod:`~torchrl_dsc.plotting.per_run`.

Examples:
    >>> rows = [{"episode": e, "eval/success": float(e > 2)} for e in range(1, 6)]
    >>> fig = plot_learning_curves({"dsc": [rows]}, key="eval/success", task="point_maze")
    >>> float(fig.axes[0].get_ylim()[0]), fig.axes[0].get_xlabel()
    (0.0, 'episode')
"""

from torchrl_dsc.plotting._style import TASK_TITLES, option_color, save_figure, task_title
from torchrl_dsc.plotting.comparison import (
    compare_runs,
    comparison_definitions,
    comparison_markdown,
    episodes_to_threshold,
    final_eval_success,
    first_goal_hit,
    seed_numbers,
    success_at_budget,
)
from torchrl_dsc.plotting.curves import (
    CurveStats,
    ablation_table,
    median_iqr,
    plot_ablation,
    plot_learning_curves,
    plot_skills_over_time,
)
from torchrl_dsc.plotting.groups import RunGroup, group_runs
from torchrl_dsc.plotting.maps import has_key_index, plot_initiation_sets, plot_trajectories
from torchrl_dsc.plotting.per_run import RUN_FIGURES, plot_run, run_figure
from torchrl_dsc.plotting.runs import NON_CONFIG_KEYS, Run, find_runs, load_run, parse_run_name

__all__ = [
    "NON_CONFIG_KEYS",
    "RUN_FIGURES",
    "TASK_TITLES",
    "CurveStats",
    "Run",
    "RunGroup",
    "ablation_table",
    "compare_runs",
    "comparison_definitions",
    "comparison_markdown",
    "episodes_to_threshold",
    "final_eval_success",
    "find_runs",
    "first_goal_hit",
    "group_runs",
    "has_key_index",
    "load_run",
    "median_iqr",
    "option_color",
    "parse_run_name",
    "plot_ablation",
    "plot_initiation_sets",
    "plot_learning_curves",
    "plot_run",
    "plot_skills_over_time",
    "plot_trajectories",
    "run_figure",
    "save_figure",
    "seed_numbers",
    "success_at_budget",
    "task_title",
]
