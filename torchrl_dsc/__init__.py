"""torchrl-dsc: Deep Skill Chaining (Bagaria & Konidaris, ICLR 2020) as composable TorchRL parts.

The user-facing classes are importable from here (loaded on first use): :class:`DSCAgent`, :class:`SkillChainer`
and :class:`Trainer`.
"""

from __future__ import annotations

from typing import Any

__version__ = "0.1.0.dev0"

__all__ = ["DSCAgent", "SkillChainer", "Trainer", "__version__"]

_LAZY = {"DSCAgent": "torchrl_dsc.agent", "SkillChainer": "torchrl_dsc.chaining", "Trainer": "torchrl_dsc.trainer"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:  # torch, torchrl and the envs load only when asked for
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
