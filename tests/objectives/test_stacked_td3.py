"""StackedTD3 equals separate OptionLearner(algorithm="td3") learners (TorchRL's TD3Loss, two Adams, SoftUpdate),
including when it starts from such a learner's state (a checkpoint of the TorchRL implementation)."""

import copy

import pytest
import torch
from tensordict import TensorDict
from test_stacked import _batch  # the same random transitions as the StackedDDPG tests

from torchrl_dsc.envs import GoalTest
from torchrl_dsc.modules import Option
from torchrl_dsc.objectives.option_learner import OptionLearner
from torchrl_dsc.objectives.stacked import StackedDDPG, StackedTD3

OBS, ACT = 6, 2
ATOL = 1e-5
GOAL = GoalTest(indices=(0, 1), center=(0.0, 8.0), radius=0.6)


def _reference(seed, wd=0.0, hidden=(32, 32)):
    torch.manual_seed(seed)
    option = Option(0, obs_dim=OBS, action_dim=ACT, goal_test=GOAL, classifier_indices=(0, 1), is_global=True,
                    hidden=hidden)
    return OptionLearner(option, algorithm="td3", batch_size=16, buffer_size=100, critic_weight_decay=wd)


def _stacked_from(refs, wd=0.0):
    """A StackedTD3 over copies of the references' modules, loaded from their learner states."""
    actors = [copy.deepcopy(r.option.actor) for r in refs]
    critics = [copy.deepcopy(r.option.critic) for r in refs]
    learner = StackedTD3(actors, critics, critic_weight_decay=wd)
    for k, r in enumerate(refs):
        learner.load_learner_state(k, r.state_dict())
    return learner


def _assert_equal_to(learner, k, ref):
    loss = ref.loss
    pairs = [
        (learner.online_parameters(k, "actor"), list(loss.actor_network_params.values(True, True))),
        (learner.target_parameters(k, "actor"), list(loss.target_actor_network_params.values(True, True))),
    ]
    for twin, net in ((0, "critic"), (1, "critic2")):
        online = [p[twin] for p in loss.qvalue_network_params.values(True, True)]
        target = [p[twin] for p in loss.target_qvalue_network_params.values(True, True)]
        pairs += [(learner.online_parameters(k, net), online), (learner.target_parameters(k, net), target)]
    for ours, theirs in pairs:
        assert len(ours) == len(theirs)
        for x, y in zip(ours, theirs):
            torch.testing.assert_close(x, y.detach(), atol=ATOL, rtol=0)


@pytest.mark.parametrize("wd", [0.0, 1e-2])
def test_flat_td3_matches_torchrl_td3loss(wd):
    ref = _reference(0, wd)
    gen = torch.Generator().manual_seed(1)
    for _ in range(3):  # the reference learns first: Adam moments, an odd update count, moved targets
        ref.update(_batch(16, gen=gen))
    learner = _stacked_from([ref], wd)
    _assert_equal_to(learner, 0, ref)
    assert learner.steps.tolist() == [3] and learner.actor_steps.tolist() == [2]
    for step in range(5):
        batch = _batch(16, gen=gen)
        torch.manual_seed(100 + step)
        out_ref = ref.update(batch.clone())
        torch.manual_seed(100 + step)
        out = learner.update(batch)
        assert out["loss_value"][0].item() == pytest.approx(out_ref["loss_value"], rel=1e-5, abs=ATOL)
        assert out["loss_actor"][0].item() == pytest.approx(out_ref["loss_actor"], rel=1e-5, abs=ATOL)
    _assert_equal_to(learner, 0, ref)
    assert learner.steps.tolist() == [8] and learner.actor_steps.tolist() == [4]
    # The option's own modules act with the trained weights (the first critic is the option's critic).
    obs = torch.randn(5, OBS)
    td = TensorDict({"observation": obs}, [5])
    torch.testing.assert_close(learner.actors[0](td.clone())["action"], ref.option.actor(td.clone())["action"],
                               atol=ATOL, rtol=0)


@pytest.mark.parametrize("torch_threads", [1, 2], indirect=True)
def test_batched_options_with_different_delays_match_separate_learners(torch_threads):
    # At 2 threads the 3-option updates run in two passes; the noise is still one draw for all options.
    refs = [_reference(s) for s in range(3)]
    gen = torch.Generator().manual_seed(2)
    refs[1].update(_batch(16, gen=gen))  # option 1 is one update ahead: its actor learns on the other steps
    learner = _stacked_from(refs)
    for active in ([0, 1, 2], [0, 2], [1], [2, 1, 0], [0, 1]):
        batches = {k: _batch(16, gen=gen) for k in active}
        torch.manual_seed(7)
        for k in sorted(active):  # the stacked update draws one noise tensor, options in index order
            refs[k].update(batches[k].clone())
        torch.manual_seed(7)
        learner.update(batches)
    for k in range(3):
        _assert_equal_to(learner, k, refs[k])
    assert learner.steps.tolist() == [r.num_updates for r in refs]


def test_add_copies_twin_and_fresh_twin_differs():
    ref = _reference(0)
    learner = _stacked_from([ref])
    learner.update(_batch(16, gen=torch.Generator().manual_seed(3)))
    actor, critic = copy.deepcopy(ref.option.actor), copy.deepcopy(ref.option.critic)
    k = learner.add(actor, critic, copy_from=0)
    for net in ("actor", "critic", "critic2"):
        for x, y in zip(learner.online_parameters(k, net), learner.online_parameters(0, net)):
            assert torch.equal(x, y)
        for x, y in zip(learner.target_parameters(k, net), learner.target_parameters(0, net)):
            assert torch.equal(x, y)
    assert learner.steps.tolist() == [1, 0] and learner.actor_steps.tolist() == [1, 0]
    gen = torch.Generator().manual_seed(8)
    learner.update({0: _batch(16, gen=gen), 1: _batch(16, gen=gen)})  # after the stacks grew: both rows step
    assert learner.steps.tolist() == [2, 1] and learner.actor_steps.tolist() == [1, 1]
    assert not torch.equal(learner.online_parameters(1, "actor")[0], learner.online_parameters(0, "actor")[0])
    fresh = StackedTD3([copy.deepcopy(ref.option.actor)], [copy.deepcopy(ref.option.critic)])
    w1, w2 = fresh.online_parameters(0, "critic")[0], fresh.online_parameters(0, "critic2")[0]
    assert w1.shape == w2.shape and not torch.equal(w1, w2)  # an independently initialised twin


def test_state_dict_round_trip_and_wrong_states():
    ref = _reference(0)
    gen = torch.Generator().manual_seed(4)
    learner = _stacked_from([ref])
    for _ in range(3):
        learner.update(_batch(16, gen=gen))
    state = learner.state_dict()
    other = _stacked_from([_reference(5)])
    other.load_state_dict(state)
    for net in ("actor", "critic", "critic2"):
        for x, y in zip(other.online_parameters(0, net), learner.online_parameters(0, net)):
            assert torch.equal(x, y)
    assert other.actor_steps.tolist() == [2] and other.steps.tolist() == [3]
    ddpg = StackedDDPG([copy.deepcopy(ref.option.actor)], [copy.deepcopy(ref.option.critic)])
    with pytest.raises(KeyError, match="actor_steps"):
        other.load_state_dict(ddpg.state_dict())
    with pytest.raises(KeyError, match="not a TorchRL learner state"):
        other.load_learner_state(0, {"num_updates": 3})
    with pytest.raises(ValueError, match="policy_delay"):
        StackedTD3([copy.deepcopy(ref.option.actor)], [copy.deepcopy(ref.option.critic)], policy_delay=0)


@pytest.mark.parametrize("fused", [True, False])
def test_unsorted_stacked_batch_after_growth_matches(fused):
    """[K_active, B] batches in any option order, after the stacks grew, with the fused Adam or the fallback."""
    refs = [_reference(s, wd=1e-2) for s in range(3)]
    gen = torch.Generator().manual_seed(5)
    refs[0].update(_batch(16, gen=gen))
    learner = _stacked_from(refs[:1], wd=1e-2)  # capacity 1: the next adds grow the stacks
    learner.fused_adam = fused and learner.fused_adam
    for r in refs[1:]:
        k = learner.add(copy.deepcopy(r.option.actor), copy.deepcopy(r.option.critic))
        learner.load_learner_state(k, r.state_dict())
    for active in ([2, 0], [1, 2, 0], [0], [2, 1]):
        batch = torch.stack([_batch(16, gen=gen) for _ in active])  # row j is option active[j]'s batch
        torch.manual_seed(11)
        for j, k in enumerate(active):  # one noise tensor [K_active, B, A]: rows in the given order
            refs[k].update(batch[j].clone())
        torch.manual_seed(11)
        learner.update(batch, active=active)
    for k in range(3):
        _assert_equal_to(learner, k, refs[k])
    assert learner.steps.tolist() == [r.num_updates for r in refs]
    assert learner.actor_steps.tolist() == [(r.num_updates + 1) // 2 for r in refs]


def test_stacked_states_of_the_other_algorithm_and_bad_learner_states_are_refused():
    ref = _reference(0)
    td3 = _stacked_from([ref])
    ddpg = StackedDDPG([copy.deepcopy(ref.option.actor)], [copy.deepcopy(ref.option.critic)])
    with pytest.raises(KeyError, match="not a StackedDDPG state"):
        ddpg.load_state_dict(td3.state_dict())
    with pytest.raises(KeyError, match="not a StackedTD3 state"):
        td3.load_state_dict(ddpg.state_dict())
    # A learner state whose optimizer disagrees with its update count is refused before anything is written.
    ref.update(_batch(16, gen=torch.Generator().manual_seed(6)))
    state = ref.state_dict()
    state["num_updates"] = 5
    before = [t.clone() for t in td3.online_parameters(0, "actor")]
    with pytest.raises(ValueError, match="critic optimizer at step 1"):
        td3.load_learner_state(0, state)
    assert all(torch.equal(x, y) for x, y in zip(td3.online_parameters(0, "actor"), before))
    # Networks of another size are refused, naming the shapes.
    small = _reference(1, hidden=(8, 8))
    with pytest.raises(ValueError, match="another size"):
        td3.load_learner_state(0, small.state_dict())
