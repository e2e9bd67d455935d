"""Small helpers shared across the package."""

from __future__ import annotations

from collections.abc import Sequence


def feature_columns(indices: Sequence[int]) -> slice | list[int]:
    """``obs[..., feature_columns(indices)]`` selects ``indices``: a slice (a view) when they are consecutive and
    non-negative, else the list (a gather). The goal test and the classifiers read features at every step."""
    idx = [int(i) for i in indices]
    if idx and idx[0] >= 0 and idx == list(range(idx[0], idx[0] + len(idx))):
        return slice(idx[0], idx[0] + len(idx))
    return idx
