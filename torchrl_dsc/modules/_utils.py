"""Small helpers shared by the modules."""

from __future__ import annotations

import torch
from torch import nn


def resize_buffers_for_load(module: nn.Module, state_dict: dict, prefix: str, names: tuple[str, ...]) -> None:
    """Give ``module``'s buffers ``names`` the shapes they have in ``state_dict`` before it is loaded.

    Fitted classifiers and stored example states change size as they learn; ``load_state_dict`` copies in place,
    so the receiving buffers must first take the saved shapes.
    """
    for name in names:
        key = prefix + name
        if key in state_dict:
            old = getattr(module, name)
            new = state_dict[key]
            if not isinstance(new, torch.Tensor):
                continue
            if old.shape != new.shape:
                setattr(module, name, torch.empty(new.shape, dtype=old.dtype, device=old.device))
