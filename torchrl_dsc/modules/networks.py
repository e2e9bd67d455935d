"""The paper's networks: DDPG actor and critic (Table 2) and the DQN over options (original code's sizes)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import MLP

__all__ = ["make_ddpg_actor", "make_ddpg_critic", "make_option_qnet", "init_last_layer_"]


def init_last_layer_(mlp: nn.Module, bound: float = 3e-3) -> None:
    """Initialise the last linear layer of ``mlp`` uniformly in ``[-bound, bound]`` (DDPG paper, original code)."""
    last = [m for m in mlp.modules() if isinstance(m, nn.Linear)][-1]
    nn.init.uniform_(last.weight, -bound, bound)
    nn.init.uniform_(last.bias, -bound, bound)


def make_ddpg_actor(
    obs_dim: int,
    action_dim: int,
    hidden: Sequence[int] = (400, 300),
    observation_key: str = "observation",
    action_key: str = "action",
    device: torch.device | str | None = None,
) -> TensorDictModule:
    """Deterministic actor ``observation -> tanh(MLP) = action`` in [-1, 1] (Table 2: two hidden layers 400, 300)."""
    mlp = MLP(
        in_features=obs_dim, out_features=action_dim, num_cells=list(hidden), activation_class=nn.ReLU, device=device
    )
    init_last_layer_(mlp)
    return TensorDictModule(nn.Sequential(mlp, nn.Tanh()), in_keys=[observation_key], out_keys=[action_key])


def make_ddpg_critic(
    obs_dim: int,
    action_dim: int,
    hidden: Sequence[int] = (400, 300),
    observation_key: str = "observation",
    action_key: str = "action",
    device: torch.device | str | None = None,
) -> TensorDictModule:
    """Critic ``(observation, action) -> state_action_value`` (Table 2: two hidden layers 400, 300)."""
    mlp = MLP(in_features=obs_dim + action_dim, out_features=1, num_cells=list(hidden), activation_class=nn.ReLU,
              device=device)
    init_last_layer_(mlp)
    return TensorDictModule(mlp, in_keys=[observation_key, action_key], out_keys=["state_action_value"])


def make_option_qnet(
    obs_dim: int, n_options: int, hidden: Sequence[int] = (256, 128), device: torch.device | str | None = None
) -> nn.Sequential:
    """The DQN of the policy over options: ``obs -> hidden -> n_options`` (original code: 256, 128)."""
    layers: list[nn.Module] = []
    last = obs_dim
    for h in hidden:
        layers += [nn.Linear(last, h, device=device), nn.ReLU()]
        last = h
    layers.append(nn.Linear(last, n_options, device=device))
    return nn.Sequential(*layers)
