"""A goal test written as a plain function, as a user's own module would hold it (``tests/test_custom_env.py``)."""

import torch


def reached(obs: torch.Tensor) -> torch.Tensor:
    """MountainCar's goal position, without a ``distance`` method."""
    return obs[..., 0] >= 0.45
