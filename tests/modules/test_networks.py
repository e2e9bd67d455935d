"""mlp_layers reads a plain MLP's layers (what the hand-written passes rely on) and refuses anything whose forward
could do more; has_hooks sees module and global hooks."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from torchrl_dsc.modules.networks import has_hooks, make_ddpg_actor, make_ddpg_critic, make_option_qnet, mlp_layers
from torchrl_dsc.objectives.stacked import StackedDDPG


class _Residual(nn.Sequential):
    def forward(self, x):  # not "call the children in turn"
        return x + super().forward(x)


def test_mlp_layers_of_our_networks_are_their_leaves_in_order():
    for net in (make_ddpg_actor(6, 2, (8, 4)).module, make_ddpg_critic(6, 2, (8, 4)).module, make_option_qnet(6, 3)):
        leaves = [m for m in net.modules() if not list(m.children())]
        assert mlp_layers(net) == leaves


@pytest.mark.parametrize("net", [
    _Residual(nn.Linear(4, 4), nn.ReLU()),
    nn.Sequential(nn.Linear(4, 4), nn.Dropout(0.1), nn.Linear(4, 1)),
    nn.Sequential(nn.Linear(4, 4), nn.Sequential(nn.LayerNorm(4)), nn.Linear(4, 1)),
])
def test_mlp_layers_refuses_other_networks(net):
    assert mlp_layers(net) is None


def test_stacked_ddpg_refuses_a_container_with_its_own_forward():
    from tensordict.nn import TensorDictModule

    actor = TensorDictModule(_Residual(nn.Linear(6, 6), nn.ReLU(), nn.Linear(6, 6)), in_keys=["observation"],
                             out_keys=["action"])
    with pytest.raises(ValueError, match="the actor must be Linear"):
        StackedDDPG([actor], [make_ddpg_critic(6, 6, (8, 4))])


def test_has_hooks_sees_module_and_global_hooks():
    net = make_option_qnet(6, 3)
    modules = list(net.modules())
    assert not has_hooks(modules)
    handle = net[2].register_forward_pre_hook(lambda module, args: None)
    assert has_hooks(modules)
    handle.remove()
    handle = torch.nn.modules.module.register_module_forward_hook(lambda module, args, out: None)
    try:
        assert has_hooks(modules)
    finally:
        handle.remove()
    assert not has_hooks(modules)
