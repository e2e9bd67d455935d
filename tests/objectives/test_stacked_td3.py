"""StackedTD3 equals separate TorchRL TD3 learners (TD3Loss, two Adams, SoftUpdate) started from the same weights."""

import copy
from types import SimpleNamespace

import pytest
import torch
from tensordict import TensorDict
from test_stacked import _batch  # the same random transitions as the StackedDDPG tests

from torchrl_dsc.envs import GoalTest
from torchrl_dsc.modules import Option
from torchrl_dsc.objectives import OptionLearner, StackedDDPG, StackedTD3, td3_loss

OBS, ACT = 6, 2
ATOL = 1e-5
GOAL = GoalTest(indices=(0, 1), center=(0.0, 8.0), radius=0.6)


def _reference(seed, wd=0.0, hidden=(32, 32)):
    torch.manual_seed(seed)
    option = Option(0, obs_dim=OBS, action_dim=ACT, goal_test=GOAL, classifier_indices=(0, 1), is_global=True,
                    hidden=hidden)
    return option, OptionLearner(td3_loss(option), critic_weight_decay=wd, policy_delay=2)


def _pairs(learner, k, ref):
    """(ours, TD3Loss's) online and target tensors of every network of option ``k``."""
    loss = ref.loss
    pairs = [
        (learner.online_parameters(k, "actor"), list(loss.actor_network_params.values(True, True))),
        (learner.target_parameters(k, "actor"), list(loss.target_actor_network_params.values(True, True))),
    ]
    for twin, net in ((0, "critic"), (1, "critic2")):
        online = [p[twin] for p in loss.qvalue_network_params.values(True, True)]
        target = [p[twin] for p in loss.target_qvalue_network_params.values(True, True)]
        pairs += [(learner.online_parameters(k, net), online), (learner.target_parameters(k, net), target)]
    return pairs


@torch.no_grad()
def _stacked_like(refs, wd=0.0):
    """A StackedTD3 over copies of the references' options, its weights set to TD3Loss's (twins included)."""
    learner = StackedTD3(critic_weight_decay=wd)
    for k, (option, ref) in enumerate(refs):
        learner.add(SimpleNamespace(actor=copy.deepcopy(option.actor), critic=copy.deepcopy(option.critic)))
        for ours, theirs in _pairs(learner, k, ref):
            for x, y in zip(ours, theirs):
                x.copy_(y)
    return learner


def _assert_equal_to(learner, k, ref):
    for ours, theirs in _pairs(learner, k, ref):
        assert len(ours) == len(theirs)
        for x, y in zip(ours, theirs):
            torch.testing.assert_close(x, y.detach(), atol=ATOL, rtol=0)


@pytest.mark.parametrize("wd", [0.0, 1e-2])
def test_flat_td3_matches_torchrl_td3loss(wd):
    option, ref = _reference(0, wd)
    learner = _stacked_like([(option, ref)], wd)
    _assert_equal_to(learner, 0, ref)
    gen = torch.Generator().manual_seed(1)
    for step in range(7):
        batch = _batch(16, gen=gen)
        torch.manual_seed(100 + step)
        out_ref = ref.update(batch.clone())
        torch.manual_seed(100 + step)
        out = learner.update({0: batch})
        torch.testing.assert_close(out["loss_value"][0], out_ref["loss_value"], atol=ATOL, rtol=1e-5)
        torch.testing.assert_close(out["loss_actor"][0], out_ref["loss_actor"], atol=ATOL, rtol=1e-5)
    _assert_equal_to(learner, 0, ref)
    assert learner.updates == [7] and learner.actor_updates == [4]
    # The option's own modules act with the trained weights (the first critic is the option's critic).
    td = TensorDict({"observation": torch.randn(5, OBS)}, [5])
    torch.testing.assert_close(learner.modules[0][0](td.clone())["action"], option.actor(td.clone())["action"],
                               atol=ATOL, rtol=0)


@pytest.mark.parametrize("torch_threads", [1, 2], indirect=True)
def test_batched_options_with_different_delays_match_separate_learners(torch_threads):
    refs = [_reference(s, wd=1e-2) for s in range(3)]
    learner = _stacked_like(refs[:1], wd=1e-2)  # capacity 1: the next adds grow the stacks
    for k, (option, ref) in enumerate(refs[1:], start=1):
        learner.add(SimpleNamespace(actor=copy.deepcopy(option.actor), critic=copy.deepcopy(option.critic)))
        with torch.no_grad():
            for ours, theirs in _pairs(learner, k, ref):
                for x, y in zip(ours, theirs):
                    x.copy_(y)
    gen = torch.Generator().manual_seed(2)
    schedule = ([1], [0, 1, 2], [0, 2], [1], [2, 1, 0], [0, 1])  # option 1 is ahead: its actor learns at other steps
    for active in schedule:
        batches = {k: _batch(16, gen=gen) for k in active}
        torch.manual_seed(7)
        for k in sorted(active):  # the stacked update draws one noise tensor, options in index order
            refs[k][1].update(batches[k].clone())
        torch.manual_seed(7)
        learner.update(batches)
    for k in range(3):
        _assert_equal_to(learner, k, refs[k][1])
    assert learner.updates == [r.num_updates for _, r in refs]
    assert learner.actor_updates == [(r.num_updates + 1) // 2 for _, r in refs]


def test_add_copies_twin_and_fresh_twin_differs():
    option, ref = _reference(0)
    learner = _stacked_like([(option, ref)])
    learner.update({0: _batch(16, gen=torch.Generator().manual_seed(3))})
    k = learner.add(SimpleNamespace(actor=copy.deepcopy(option.actor), critic=copy.deepcopy(option.critic)),
                    copy_from=0)
    for net in ("actor", "critic", "critic2"):
        for x, y in zip(learner.online_parameters(k, net), learner.online_parameters(0, net)):
            assert torch.equal(x, y)
        for x, y in zip(learner.target_parameters(k, net), learner.target_parameters(0, net)):
            assert torch.equal(x, y)
    assert learner.updates == [1, 0] and learner.actor_updates == [1, 0]
    gen = torch.Generator().manual_seed(8)
    learner.update({0: _batch(16, gen=gen), 1: _batch(16, gen=gen)})  # after the stacks grew: both rows step
    assert learner.updates == [2, 1] and learner.actor_updates == [1, 1]
    assert not torch.equal(learner.online_parameters(1, "actor")[0], learner.online_parameters(0, "actor")[0])
    fresh = StackedTD3([SimpleNamespace(actor=copy.deepcopy(option.actor), critic=copy.deepcopy(option.critic))])
    w1, w2 = fresh.online_parameters(0, "critic")[0], fresh.online_parameters(0, "critic2")[0]
    assert w1.shape == w2.shape and not torch.equal(w1, w2)  # an independently initialised twin


def test_state_dict_round_trip_and_wrong_states():
    option, ref = _reference(0)
    gen = torch.Generator().manual_seed(4)
    learner = _stacked_like([(option, ref)])
    for _ in range(3):
        learner.update({0: _batch(16, gen=gen)})
    other = _stacked_like([_reference(5)])
    other.load_state_dict(learner.state_dict())
    for net in ("actor", "critic", "critic2"):
        for x, y in zip(other.online_parameters(0, net), learner.online_parameters(0, net)):
            assert torch.equal(x, y)
    assert other.actor_updates == [2] and other.updates == [3]
    ddpg = StackedDDPG([SimpleNamespace(actor=copy.deepcopy(option.actor), critic=copy.deepcopy(option.critic))])
    with pytest.raises(KeyError, match="not a StackedTD3 state"):
        other.load_state_dict(ddpg.state_dict())
    with pytest.raises(KeyError, match="not a StackedDDPG state"):
        ddpg.load_state_dict(other.state_dict())
    with pytest.raises(ValueError, match="policy_delay"):
        StackedTD3(policy_delay=0)
