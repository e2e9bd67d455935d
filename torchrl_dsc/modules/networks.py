"""The paper's networks: DDPG actor and critic (Table 2) and the DQN over options (original code's sizes)."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torch.nn.modules import module as _module
from torchrl.modules import MLP

__all__ = ["make_ddpg_actor", "make_ddpg_critic", "make_option_qnet", "init_last_layer_", "mlp_layers",
           "is_linear_relu_chain", "has_hooks", "hooks_probe"]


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


def mlp_layers(module: nn.Module) -> list[nn.Module] | None:
    """The layers of a plain MLP in call order: the ``Linear`` / ``ReLU`` / ``Tanh`` leaves of ``nn.Sequential``
    containers (TorchRL's ``MLP`` with an int ``out_features`` is one). None for any other module, whose forward may
    do more than call its children in turn.

    The hand-written passes read networks through it: ``StackedDDPG``'s stacked update, the collector's direct actor
    calls and the policy over options' fused update.
    """
    leaves: list[nn.Module] = []
    for m in module.modules():
        if type(m) is nn.Sequential or (type(m) is MLP and isinstance(m.out_features, int)):
            continue
        if type(m) not in (nn.Linear, nn.ReLU, nn.Tanh):
            return None
        leaves.append(m)
    return leaves or None


def is_linear_relu_chain(layers: Sequence[nn.Module]) -> bool:
    """Whether ``layers`` (from :func:`mlp_layers`) are ``Linear, ReLU, ..., Linear``: the networks whose
    gradients ``StackedDDPG`` and the policy over options' fused update write by hand."""
    return len(layers) % 2 == 1 and all(type(m) is (nn.Linear if i % 2 == 0 else nn.ReLU) for i, m in enumerate(layers))


def has_hooks(modules: list[nn.Module]) -> bool:
    """Whether any of ``modules``, or every module (a global hook), has a forward or backward hook: a hand-written
    pass would skip it, so the modules themselves must run."""
    return hooks_probe(modules)()


def hooks_probe(modules: list[nn.Module]) -> Callable[[], bool]:
    """:func:`has_hooks` for ``modules`` as a function to call at every step: it holds their hook dictionaries
    (registering a hook adds to them), so a call reads a few dictionaries instead of four attributes per module."""
    hook_dicts = [d for m in modules
                  for d in (m._forward_hooks, m._forward_pre_hooks, m._backward_hooks, m._backward_pre_hooks)]
    hook_dicts += [_module._global_forward_hooks, _module._global_forward_pre_hooks]

    def probe() -> bool:
        return any(hook_dicts)

    return probe
