"""Runs grouped by task, method and configuration (:func:`group_runs`).

Two runs of one task and method are different experiments when a config key other than those of
:data:`~torchrl_dsc.plotting.runs.NON_CONFIG_KEYS` (seed, episode budget, run directory, logging, checkpoints,
threads, ...) has another value in them, when their folder names carry different ``@presets``, or, for runs
without a config (committed records), when their names carry different variants.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

from torchrl_dsc.plotting.runs import NON_CONFIG_KEYS, Run

__all__ = ["RunGroup", "group_runs"]

_UNKNOWN = "?"


@dataclass
class RunGroup:
    """The runs of one task, method and configuration (one per seed, as a rule).

    Attributes:
        task: the task's config name, None when the runs do not say.
        method: the runs' method.
        label: the group's name in legends and tables: the method, ``method@preset`` for runs named with a preset,
            and ``method[key=value, ...]`` listing the keys that set this group apart and that its runs set on the
            command line (all keys that set it apart where that does not tell the groups apart).
        runs: the runs.
        settings: ``{key: value}`` of the keys in which the method's groups on this task differ (the preset as
            ``"@preset"``, a record's variant as ``"variant"``); empty when they do not.
    """

    task: str | None
    method: str
    label: str
    runs: list[Run]
    settings: dict[str, Any] = field(default_factory=dict)

    @property
    def seeds(self) -> list[int | None]:
        return [r.seed for r in self.runs]

    @property
    def learns_skills(self) -> bool:
        return any(r.learns_skills for r in self.runs)

    def legend(self) -> str:
        """``label (n seeds)``; ``(n runs)`` when seeds repeat or are unknown."""
        n = len(self.runs)
        seeds = {s for s in self.seeds if s is not None}
        unit = "seed" if len(seeds) == n else "run"
        return f"{self.label} ({n} {unit}{'s' if n != 1 else ''})"


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, tuple):
        return "[" + ",".join(_fmt(v) for v in value) + "]"
    return "unset" if value is None else str(value)


def group_runs(runs: Iterable[Run], ignore: Iterable[str] = (), *, by_config: bool = True) -> list[RunGroup]:
    """Split ``runs`` into groups of one task, method and configuration; sorted by task, method, label.

    Two runs of a task and method fall into different groups when a config key (other than those of
    :data:`NON_CONFIG_KEYS` and ``ignore``) has different values in them, when their folder names carry
    different ``@presets``, or, for runs without a config (records), different variants. A key that a run's
    config lacks takes the value of the runs that have it without overriding it (the default of those runs'
    code), so runs of code that added a key still group with older runs that used its default.

    Args:
        runs: the runs.
        ignore: further keys (dotted; a key covers the keys below it) that do not split groups.
        by_config: False groups by task and method only.

    Examples:
        >>> from pathlib import Path
        >>> a = Run(Path("a"), [], summary={"task": "point_maze", "method": "dsc", "seed": 0})
        >>> b = Run(Path("b"), [], summary={"task": "point_maze", "method": "dsc", "seed": 1},
        ...         overrides={"policy_over_options.eps_annealing_steps": 1000})
        >>> c = Run(Path("c"), [], summary={"task": "four_rooms_key", "method": "dsc", "seed": 0})
        >>> for g in group_runs([a, b, c]):
        ...     print(g.task, g.legend())
        four_rooms_key dsc (1 seed)
        point_maze dsc (1 seed)
        point_maze dsc[policy_over_options.eps_annealing_steps=1000] (1 seed)
    """
    ignore = tuple(NON_CONFIG_KEYS) + tuple(ignore)
    buckets: dict[tuple[str, str], list[Run]] = {}
    for r in runs:
        buckets.setdefault((r.task or "", r.method), []).append(r)
    groups: list[RunGroup] = []
    for (task, method), rs in sorted(buckets.items()):
        if not by_config:
            groups.append(RunGroup(task or None, method, method, list(rs)))
            continue
        groups.extend(_split(task or None, method, rs, ignore))
    return groups


def _split(task: str | None, method: str, runs: Sequence[Run], ignore: tuple[str, ...]) -> list[RunGroup]:
    settings = [r.settings(ignore) for r in runs]
    config_keys = {k for cfg, _ in settings for k in cfg}
    keys = sorted(config_keys | {k for _, ov in settings for k in ov})
    values: list[dict[str, Any]] = [{} for _ in runs]
    for key in keys:
        # the default: the value of the runs whose config has the key and whose command line does not set it
        defaults = {cfg[key] for cfg, ov in settings if key in cfg and key not in ov}
        default = defaults.pop() if len(defaults) == 1 else _UNKNOWN
        for i, (cfg, ov) in enumerate(settings):
            if key in cfg:
                values[i][key] = cfg[key]
            elif key in ov:
                values[i][key] = ov[key]
            else:  # a key only command lines name (a preset group such as exploration=original): unset
                values[i][key] = default if key in config_keys else None
    for i, r in enumerate(runs):
        values[i]["@preset"] = r.preset
        values[i]["variant"] = r.variant if not settings[i][0] else None
    varying = [k for k in ["@preset", "variant", *keys] if len({v[k] for v in values}) > 1]
    by_signature: dict[tuple, list[int]] = {}
    for i, v in enumerate(values):
        by_signature.setdefault(tuple(v[k] for k in varying), []).append(i)

    labels: dict[tuple, str] = {}
    for sig, members in by_signature.items():
        own = dict(zip(varying, sig))
        preset = runs[members[0]].preset
        set_here = [k for k in varying if k not in ("@preset",)
                    and all(k in settings[i][1] or (k == "variant" and own[k]) for i in members)]
        label = f"{method}@{preset}" if preset else method
        if set_here and not preset:
            label += "[" + ", ".join(f"{k}={_fmt(own[k])}" for k in set_here) + "]"
        labels[sig] = label
    counts: dict[str, int] = {}
    for label in labels.values():
        counts[label] = counts.get(label, 0) + 1
    for sig, label in labels.items():  # labels that do not tell groups apart list every key that does
        if counts[label] > 1:
            keys_here = [k for k in varying if k != "@preset"]
            labels[sig] = label.split("[", 1)[0] + "[" + ", ".join(
                f"{k}={_fmt(v)}" for k, v in zip(varying, sig) if k in keys_here) + "]"
    groups = [RunGroup(task, method, labels[sig], [runs[i] for i in members],
                       {k: v for k, v in zip(varying, sig)})
              for sig, members in by_signature.items()]
    return sorted(groups, key=lambda g: (g.label != method, g.label))
