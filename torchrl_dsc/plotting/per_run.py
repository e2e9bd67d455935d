"""The figures of one run, drawn from its folder (or, during training, from the live agent).

``plots/initiation_sets.png`` (paper Figures 2 and 6: from ``checkpoint.pt``'s classifiers, two rows per option
when the classifiers see ``has_key``), ``plots/trajectories.png`` (Figure 3: ``eval_trajectories.pt``),
``plots/learning_curve.png`` (``metrics.csv``) and ``plots/skills_over_time.png``. A run that chains no skills
(:attr:`~torchrl_dsc.plotting.Run.learns_skills`: a flat baseline) gets neither initiation sets nor skills.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from matplotlib.figure import Figure

from torchrl_dsc.plotting._style import save_figure
from torchrl_dsc.plotting.curves import plot_learning_curves, plot_skills_over_time
from torchrl_dsc.plotting.maps import plot_initiation_sets, plot_trajectories
from torchrl_dsc.plotting.runs import Run, load_run, read_checkpoint

if TYPE_CHECKING:
    from torchrl_dsc.envs.base import TaskInfo

__all__ = ["RUN_FIGURES", "plot_run", "run_figure"]

log = logging.getLogger(__name__)

#: The per-run figures, by name (the PNG's file name without ``.png``).
RUN_FIGURES = ("initiation_sets", "trajectories", "learning_curve", "skills_over_time")


def _info_for_run(run: Run) -> TaskInfo | None:
    cfg = run.config
    task_cfg = cfg.get("task")
    t: dict[str, Any] = task_cfg if isinstance(task_cfg, dict) else {}
    name = t.get("name") or run.task
    if not name:
        return None
    seed = int(cfg.get("seed", run.seed or 0))
    if t.get("env") is not None:  # a user's env: built from the stored config, as the Trainer built it
        try:
            from torchrl_dsc.tasks import task_info_from_config

            return task_info_from_config(t, seed)
        except Exception as err:
            log.warning("plotting: cannot rebuild the env of %s (%s): %s", run.path, name, err)
            return None
    overrides: dict[str, Any] = {}
    if t.get("layout"):
        overrides["layout"] = str(t["layout"]).replace("|", "\n")
        if t.get("cell_size") is not None:
            overrides["cell_size"] = float(t["cell_size"])
    if t.get("target_size") is not None:  # the reacher's goal tolerance, as the Trainer's env had it
        overrides["target_size"] = float(t["target_size"])
    try:
        from torchrl_dsc.envs import task_info

        # the seed picks the reacher's fixed target, as in the Trainer's env
        return task_info(name, seed=seed, **overrides)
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
        try:
            clf.load_state_dict(sub)
        except (RuntimeError, KeyError, ValueError) as err:  # a checkpoint of another classifier version
            log.warning("plotting: option %d's classifier cannot be loaded (%s); its panel is left out", i, err)
            continue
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


def _learns_skills(run: Run, agent: Any) -> bool:
    enabled = getattr(getattr(getattr(agent, "cfg", None), "options", None), "enabled", None)
    return bool(enabled) if isinstance(enabled, bool) else run.learns_skills


def _map_figure(run: Run, name: str, info: TaskInfo, agent: Any, skills: bool) -> Figure | None:
    """``initiation_sets`` (from the agent, else the checkpoint) or ``trajectories`` of one run."""
    if name == "initiation_sets":
        if not skills:
            log.info("plotting: %s chains no skills; initiation sets skipped", run.path)
            return None
        if agent is not None:
            options = _options_from_agent(agent)
        else:
            payload = read_checkpoint(run.path / "checkpoint.pt")
            if payload is None:
                log.info("plotting: no checkpoint.pt in %s; initiation sets skipped", run.path)
                return None
            options = _options_from_checkpoint(payload)
        return plot_initiation_sets(info, options)
    path = run.path / "eval_trajectories.pt"
    if not path.is_file():
        log.info("plotting: no eval_trajectories.pt in %s; trajectories skipped", run.path)
        return None
    import torch

    return plot_trajectories(info, torch.load(path, weights_only=True, map_location="cpu"))


def run_figure(
    run_dir: str | Path | Run, name: str, *, agent: Any = None, info: TaskInfo | None = None
) -> Figure | None:
    """One of a run's figures (:data:`RUN_FIGURES`), or None where it has nothing to show.

    None for ``initiation_sets`` and ``skills_over_time`` of a run that chains no skills, for the map figures
    without a task or without their file (``checkpoint.pt``, ``eval_trajectories.pt``) and for the curves
    without ``metrics.csv`` rows (each logged). ``agent`` (the live agent: its option set and config) and
    ``info`` (the task) stand in for what the files would give.

    Raises:
        ValueError: ``name`` is not one of :data:`RUN_FIGURES`.
    """
    if name not in RUN_FIGURES:
        raise ValueError(f"unknown run figure {name!r}; choose one of {', '.join(RUN_FIGURES)}")
    run = run_dir if isinstance(run_dir, Run) else load_run(run_dir)
    cfg = getattr(agent, "cfg", None)
    method = str(getattr(cfg, "method", None) or run.method)
    skills = _learns_skills(run, agent)
    if name in ("initiation_sets", "trajectories"):
        info = info if info is not None else _info_for_run(run)
        if info is None:
            log.info("plotting: no task for %s; %s skipped", run.path, name)
            return None
        return _map_figure(run, name, info, agent, skills)
    if not run.metrics:
        log.info("plotting: no metrics.csv rows in %s; %s skipped", run.path, name)
        return None
    task = info.name if info is not None else run.task
    if name == "skills_over_time":
        if not skills:
            log.info("plotting: %s chains no skills; skills over time skipped", run.path)
            return None
        return plot_skills_over_time({method: [run]}, task=task)
    window = int(getattr(cfg, "success_window", 0) or run.value("success_window", 10) or 10)
    keys = ("eval/success", "eval/return", "train/success", "train/return")
    return plot_learning_curves({method: [run]}, key=keys, task=task, raw=True,
                                smooth={"eval/success": window, "train/success": window})


def plot_run(
    run_dir: str | Path,
    agent: Any = None,
    info: TaskInfo | None = None,
    svg: bool = False,
    out_dir: str | Path | None = None,
    *,
    figures: Iterable[str] | None = None,
    prefix: str = "",
) -> dict[str, Path]:
    """Write a run's figures into ``run_dir/plots`` (or ``out_dir``); returns ``{name: png path}``.

    Each of ``figures`` (default: all of :data:`RUN_FIGURES`) that :func:`run_figure` draws is written as
    ``<prefix><name>.png``. The task is ``info`` or is rebuilt from the run's config (task name, layout, cell
    size, seed; for a user's env, ``task.env`` and the keys beside it, which builds the env). A figure that
    fails is logged and skipped, never raised: the Trainer calls this during training.

    Raises:
        ValueError: a name in ``figures`` is not one of :data:`RUN_FIGURES`.
    """
    names = list(RUN_FIGURES if figures is None else figures)
    unknown = [n for n in names if n not in RUN_FIGURES]
    if unknown:
        raise ValueError(f"unknown run figure(s) {', '.join(unknown)}; choose from {', '.join(RUN_FIGURES)}")
    run_dir = Path(run_dir)
    out = Path(out_dir) if out_dir is not None else run_dir / "plots"
    run = load_run(run_dir)
    if info is None and {"initiation_sets", "trajectories"} & set(names):
        info = _info_for_run(run)  # built once: it constructs the task's simulation
    written: dict[str, Path] = {}
    for name in names:
        try:
            fig = run_figure(run, name, agent=agent, info=info)
        except Exception:
            log.warning("plotting: %s for %s failed", name, run_dir, exc_info=True)
            continue
        if fig is not None:
            written[name] = save_figure(fig, out / f"{prefix}{name}.png", svg=svg)
    return written
