"""Runs as plain data: ``metrics.csv``, ``summary.json``, the config and overrides, or a committed record.

A *run* is a folder holding ``metrics.csv``: a run directory as the Trainer writes it (``summary.json``,
``checkpoint.pt``, ``.hydra/config.yaml`` and ``.hydra/overrides.yaml`` beside it), or a committed record,
``benchmarks/results/runs/<stem>/metrics.csv`` with its ``benchmarks/results/<stem>.json`` two levels up (its
``task``, ``method``, ``seed``, ``command`` and ``wall_time_s`` stand in for the run's summary and overrides).

Record stems, and run directories named like them, read ``<task>[@<preset>]_<method>_seed<S>[_<variant>]``
(:func:`parse_run_name`).

:meth:`Run.settings` gives a run's config without the keys of :data:`NON_CONFIG_KEYS` (seed, episode budget, run
directory, logging, checkpoints, threads, ...), which :func:`~torchrl_dsc.plotting.group_runs` compares.

Examples:
    >>> parse_run_name("point_maze@original_dsc_seed3")
    {'task': 'point_maze', 'preset': 'original', 'method': 'dsc', 'seed': 3, 'variant': None}
    >>> parse_run_name("point_e_maze_dsc_seed0_overlap20_3cb7c7d")["variant"]
    'overlap20_3cb7c7d'
    >>> parse_run_name("0_seed0") is None
    True
"""

from __future__ import annotations

import csv
import json
import logging
import math
import re
import shlex
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from torchrl_dsc.plotting._style import TASK_TITLES

__all__ = ["NON_CONFIG_KEYS", "Run", "find_runs", "load_run", "parse_run_name", "parse_overrides"]

log = logging.getLogger(__name__)

#: Config keys that do not make two runs different experiments; a key is left out when it is one of these or
#: lies below one (``logger`` covers ``logger.backend``). Any key whose last part names a folder, a checkpoint,
#: logging, progress or threads (``run_dir``, ``checkpoint_minutes``, ...) is left out too.
NON_CONFIG_KEYS = (
    "seed", "episodes", "resume", "overwrite", "progress", "num_threads", "plots", "plot_interval", "svg", "device",
    "save_replay_buffers", "success_window", "checkpoint_interval", "logger", "hydra", "method", "task.name",
)
_NON_CONFIG_PART = re.compile(
    r"(^|_)(dir|checkpoint\w*|logger|logging|log_(interval|every|freq\w*)|progress|threads?)($|_)")

_RUN_NAME = re.compile(
    r"^(?P<task>[A-Za-z0-9_]+?)(?:@(?P<preset>[A-Za-z0-9.\-]+(?:_[A-Za-z0-9.\-]+)*?))?"
    r"_(?P<method>[A-Za-z0-9\-]+)_seed(?P<seed>\d+)(?:_(?P<variant>.+))?$")
_PRESET = re.compile(r"@([A-Za-z0-9.\-]+)")


def parse_run_name(name: str) -> dict[str, Any] | None:
    """``{task, preset, method, seed, variant}`` of a name ``<task>[@<preset>]_<method>_seed<S>[_<variant>]``.

    None when the name does not have that form. ``preset`` and ``variant`` are None where absent.
    """
    m = _RUN_NAME.match(name)
    if m is None:
        return None
    out: dict[str, Any] = m.groupdict()
    out["seed"] = int(out["seed"])
    return out


def _to_float(value: Any) -> float:
    if value is None or value == "":
        return math.nan
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def _norm(value: Any) -> Any:
    """A hashable, comparable form of a config value (``"1e-3"`` and ``0.001`` compare equal)."""
    if isinstance(value, bool) or value is None:
        return value
    if isinstance(value, (int, float)):
        return float(value) if isinstance(value, float) else int(value)
    if isinstance(value, str):
        for kind in (int, float):
            try:
                return kind(value)
            except ValueError:
                pass
        return value
    if isinstance(value, Mapping):
        return tuple(sorted((str(k), _norm(v)) for k, v in value.items()))
    if isinstance(value, (list, tuple)):
        return tuple(_norm(v) for v in value)
    return str(value)


def _flatten(node: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in node.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping) and value:
            out.update(_flatten(value, name + "."))
        else:
            out[name] = _norm(value)
    return out


def _ignored(key: str, ignore: Iterable[str]) -> bool:
    if key == "task":  # the config group override ``+task=...``: runs are grouped by task anyway
        return True
    if any(key == k or key.startswith(k + ".") for k in ignore):
        return True
    return "/" in key or bool(_NON_CONFIG_PART.search(key.rsplit(".", 1)[-1]))


# ====================================================================================================== runs
@dataclass
class Run:
    """One run's files as plain data.

    Attributes:
        path: the run's folder.
        metrics: the rows of ``metrics.csv`` as ``{column: float}`` (empty cells and ``nan`` read as NaN).
        summary: ``summary.json`` (empty while the run is still going).
        overrides: the job's command-line overrides as ``{key: value}`` (leading ``+`` / ``++`` / ``~``
            dropped, values parsed as YAML scalars), from ``.hydra/overrides.yaml`` or a record's ``command``.
        record: the committed record ``<stem>.json`` of a ``benchmarks/results/runs/<stem>`` folder, else ``{}``.

    ``config`` (read on first use) is the checkpoint's resolved config, else the job's ``.hydra/config.yaml``,
    else ``{}``.
    """

    path: Path
    metrics: list[dict[str, float]]
    summary: dict[str, Any] = field(default_factory=dict)
    overrides: dict[str, Any] = field(default_factory=dict)
    record: dict[str, Any] = field(default_factory=dict)

    @cached_property
    def config(self) -> dict[str, Any]:
        payload = read_checkpoint(self.path / "checkpoint.pt")
        if payload is not None and isinstance(payload.get("config"), dict):
            return payload["config"]
        return _read_hydra_config(self.path / ".hydra" / "config.yaml")

    @property
    def name(self) -> str:
        return self.path.name

    @cached_property
    def _named(self) -> dict[str, Any]:
        """What the folder's name (or, failing that, its path) says: task, preset, method, seed, variant."""
        parsed = parse_run_name(self.name) or {}
        if parsed.get("task") not in TASK_TITLES and parsed.get("task") != self.record.get("task"):
            parsed = {}
        out = {k: parsed.get(k) for k in ("task", "preset", "method", "seed", "variant")}
        if out["preset"] is None and "@" in self.name:
            m = _PRESET.search(self.name)
            out["preset"] = m.group(1) if m else None
        if out["task"] is None:  # Hydra's own layout: outputs/<method>/<task>/<run>
            parts = self.path.parts
            for i in range(len(parts) - 1, 0, -1):
                if parts[i] in TASK_TITLES:
                    out["task"], out["method"] = parts[i], out["method"] or parts[i - 1]
                    break
        return out

    def _first(self, key: str, config_key: str | None = None) -> Any:
        for source in (self.summary, self.record):
            if source.get(key) not in (None, ""):
                return source[key]
        if config_key is not None:
            value = self.value(config_key)
            if value not in (None, ""):
                return value
        return self._named.get(key)

    @property
    def method(self) -> str:
        """``summary.json``'s method, else the record's, else the config's, else the folder's name, else "unknown"."""
        return str(self._first("method", "method") or "unknown")

    @property
    def task(self) -> str | None:
        """The task's config name (summary, record, config, folder name or path), None when nothing says."""
        task = self._first("task", "task.name")
        if task is None and isinstance(self.overrides.get("task"), str):
            task = self.overrides["task"]
        return None if task is None else str(task)

    @property
    def seed(self) -> int | None:
        for source in (self.summary, self.record, self.overrides):
            if source.get("seed") is not None:
                return int(source["seed"])
        seed = self.config.get("seed")  # read lazily: it may mean opening the checkpoint
        if seed is not None:
            return int(seed)
        return self._named.get("seed")

    @property
    def preset(self) -> str | None:
        """The ``@<preset>`` of the folder's name, None without one."""
        return self._named.get("preset")

    @property
    def variant(self) -> str | None:
        """What a record stem carries after ``seed<S>_`` (e.g. ``tau1e-3_e70e097``), None without one."""
        return self._named.get("variant")

    @property
    def learns_skills(self) -> bool:
        """Whether the run chains skills: its config's ``options.enabled``, else whether its metrics ever count
        a learned or pending option."""
        enabled = self.value("options.enabled")
        if isinstance(enabled, bool):
            return enabled
        return any(r.get("options/count", 0.0) > 0 or r.get("options/pending", 0.0) > 0 for r in self.metrics)

    @property
    def wall_time(self) -> float | None:
        """Seconds the run took: ``summary.json``'s ``wall_time_s``, else the record's, else the last
        ``time/wall`` of ``metrics.csv``."""
        for source in (self.summary, self.record):
            if source.get("wall_time_s") is not None:
                return float(source["wall_time_s"])
        wall = self.column("time/wall")
        wall = wall[np.isfinite(wall)]
        return float(wall[-1]) if len(wall) else None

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

    def settings(self, ignore: Iterable[str] = NON_CONFIG_KEYS) -> tuple[dict[str, Any], dict[str, Any]]:
        """``(config, overrides)``: the run's config and its command-line overrides as flat ``{dotted key:
        value}`` dicts of comparable values, without the keys ``ignore`` names."""
        ignore = tuple(ignore)
        config = {k: v for k, v in _flatten(self.config).items() if not _ignored(k, ignore)}
        overrides = {k: _norm(v) for k, v in self.overrides.items() if not _ignored(k, ignore)}
        return config, overrides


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


def read_checkpoint(path: Path) -> dict[str, Any] | None:
    """A checkpoint payload, memory-mapped (replay buffers are not read); None when absent or unreadable."""
    if not path.is_file():
        return None
    import torch

    error: Exception | None = None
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
    return {str(k): v for k, v in data.items()} if isinstance(data, dict) else {}


def parse_overrides(items: Iterable[Any]) -> dict[str, Any]:
    """Hydra override strings as ``{key: value}``: ``+``, ``++``, ``~`` and ``@package`` dropped, values parsed
    as YAML scalars; items without ``=`` are skipped.

    Examples:
        >>> parse_overrides(["+task=point_maze", "agent.tau=1e-3", "agent.hidden_sizes=[64,64]", "-m"])
        {'task': 'point_maze', 'agent.tau': '1e-3', 'agent.hidden_sizes': [64, 64]}
    """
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
    return parse_overrides(items if isinstance(items, list) else [])


def _command_overrides(command: Any) -> dict[str, Any]:
    """The overrides of a record's ``command`` (``python recipes/dsc.py a=1 b=2 (a note)``)."""
    if not isinstance(command, str):
        return {}
    text = command.split(" (", 1)[0]
    try:
        words = shlex.split(text)
    except ValueError:
        words = text.split()
    return parse_overrides(w for w in words if "=" in w and not w.startswith("-"))


def _read_record(run_dir: Path) -> dict[str, Any]:
    """``<results>/<stem>.json`` for ``<results>/runs/<stem>/``, else ``{}``."""
    if run_dir.parent.name != "runs":
        return {}
    path = run_dir.parent.parent / f"{run_dir.name}.json"
    return _read_json(path) if path.is_file() else {}


def load_run(run_dir: str | Path) -> Run:
    """Read a run's ``metrics.csv``, ``summary.json``, overrides and record (the config is read lazily)."""
    run_dir = Path(run_dir)
    record = _read_record(run_dir)
    overrides = _read_overrides(run_dir) or _command_overrides(record.get("command"))
    return Run(path=run_dir, metrics=_read_metrics(run_dir / "metrics.csv"),
               summary=_read_json(run_dir / "summary.json"), overrides=overrides, record=record)


def _natural_key(path: Path) -> list[Any]:
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", str(path))]


def find_runs(root: str | Path) -> list[Run]:
    """Every run (a folder holding ``metrics.csv``) at or under ``root``: a run, a multirun, a tree of them or
    ``benchmarks/results`` with its committed records.

    Runs come in natural order of their paths (``2_seed2`` before ``10_seed10``); ``plots`` folders are
    skipped.
    """
    root = Path(root)
    if (root / "metrics.csv").is_file():
        return [load_run(root)]
    dirs = {p.parent for p in root.rglob("metrics.csv") if "plots" not in p.relative_to(root).parts[:-1]}
    return [load_run(d) for d in sorted(dirs, key=_natural_key)]
