"""Option: rewards (section 3.1, appendix A.6), termination, the global option, network copies, state dict."""

from __future__ import annotations

import io

import numpy as np
import pytest
import torch
from dsc_builders import (
    ACTION_DIM,
    GOAL,
    HIDDEN,
    OBS_DIM,
    box_grid,
    build_tree,
    join,
    make_global,
    make_set,
    obs,
)
from sklearn.svm import OneClassSVM
from tensordict import TensorDict

from torchrl_dsc.modules import Option, OptionPhase
from torchrl_dsc.modules.option import COUNTERS


def _random_obs(n: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(n, OBS_DIM, generator=g)
    x[:, 0] = x[:, 0] * 14 - 1  # x in [-1, 13]
    x[:, 1] = x[:, 1] * 4 - 2  # y in [-2, 2]
    return x


def _with_goal_hits(x: torch.Tensor) -> torch.Tensor:
    return torch.cat([x, obs((9.0, 0.0), (9.3, 0.3), (8.6, -0.1))])


# ----------------------------------------------------------------------------- rewards
def test_sparse_reward_values():
    s = make_set()
    o1 = s.create_child(None, subgoal_reward=5.0, step_penalty=-2.0)
    x = _with_goal_hits(_random_obs(200, 0))
    r, done = o1.reward(x)
    goal = GOAL(x)
    assert done.dtype == torch.bool and torch.equal(done, goal)
    assert 0 < int(goal.sum()) < len(x)
    expected = torch.where(goal, 5.0, -2.0)
    assert r.dtype == torch.float32
    torch.testing.assert_close(r, expected, rtol=0, atol=0)
    # A child's sparse reward: subgoal reward where the parent initiates.
    _, t1, t2, _ = build_tree()
    r2, done2 = t2.reward(x)
    i1 = t1.initiation(x)
    assert torch.equal(done2, i1)
    torch.testing.assert_close(r2, torch.where(i1, 0.0, -1.0), rtol=0, atol=0)


def test_dense_reward_of_goal_option_is_negative_distance():
    s = make_set()
    o1 = s.create_child(None, reward_type="dense")
    x = _with_goal_hits(_random_obs(200, 1))
    r, done = o1.reward(x)
    xy = x[:, :2].double().numpy()
    dist = np.linalg.norm(xy - np.array([9.0, 0.0]), axis=-1)
    expected = np.where(dist <= 0.5, 0.0, -dist)
    np.testing.assert_allclose(r.double().numpy(), expected, rtol=0, atol=1e-5)
    assert done.tolist() == (dist <= 0.5).tolist()
    assert bool((r[~done] < -0.5 + 1e-6).all())


def test_dense_reward_of_child_is_parent_decision_value():
    s = make_set()
    o1 = join(s, s.create_child(None), (5.5, 10.0, -1.0, 1.0))
    o2 = s.create_child(o1, reward_type="dense")
    x = _random_obs(300, 2)
    r, done = o2.reward(x)
    # The parent's decision value from a scikit-learn refit on the same data and settings.
    sk = OneClassSVM(kernel="rbf", nu=0.05, gamma=1.0).fit(o1.positive_states[:, :2].double().numpy())
    dec = sk.decision_function(x[:, :2].double().numpy())
    inside = dec >= 0
    assert 0 < inside.sum() < len(x)
    assert done.tolist() == inside.tolist()
    expected = np.where(inside, 0.0, dec)  # dec < 0 outside: minus the distance to the boundary
    np.testing.assert_allclose(r.double().numpy(), expected, rtol=0, atol=1e-5)
    assert bool((r <= 0).all())
    # Farther from the parent's set is worse.
    far, near = o2.reward(obs((0.0, 0.0), (4.5, 0.0)))[0].tolist()
    assert far < near < 0


def test_invalid_option_settings():
    with pytest.raises(ValueError):
        make_set().create_child(None, reward_type="shaped")
    with pytest.raises(ValueError):
        make_set().create_child(None, time_budget=0)
    s, o1, *_ = build_tree()
    with pytest.raises(ValueError):
        Option(0, obs_dim=OBS_DIM, action_dim=ACTION_DIM, goal_test=GOAL, classifier_indices=(0, 1),
               is_global=True, parent=o1)


# ----------------------------------------------------------------------------- termination
def test_termination_is_parent_initiation_or_goal():
    s, o1, o2, o3 = build_tree()
    x = _with_goal_hits(_random_obs(400, 3))
    assert torch.equal(o1.termination(x), GOAL(x))
    assert torch.equal(o3.termination(x), GOAL(x))
    assert torch.equal(o2.termination(x), o1.initiation(x))
    i1 = o1.initiation(x)
    assert 0 < int(i1.sum()) < len(x)
    # With leading batch dims.
    assert torch.equal(o2.termination(x[:400].reshape(20, 20, OBS_DIM)), i1[:400].reshape(20, 20))


def test_global_option():
    g = Option(0, obs_dim=OBS_DIM, action_dim=ACTION_DIM, goal_test=GOAL, classifier_indices=(0, 1),
               is_global=True, time_budget=50, hidden=HIDDEN)
    assert g.time_budget == 1
    assert g.phase == OptionPhase.DONE and g.name == "global" and g.parent is None
    assert g.initiation_classifier is None
    x = _with_goal_hits(_random_obs(300, 4)) * 100  # anywhere at all
    assert bool(g.initiation(x).all()) and g.initiation(x).shape == (303,)
    assert g.initiation(x.reshape(3, 101, OBS_DIM)).shape == (3, 101)
    y = _with_goal_hits(_random_obs(300, 4))
    assert torch.equal(g.termination(y), GOAL(y))
    td = g(TensorDict({"observation": y}, [len(y)]))
    assert td["action"].shape == (len(y), ACTION_DIM)
    assert bool((td["action"].abs() <= 1).all())


def test_gestating_option_initiates_nowhere_and_has_no_policy():
    o = make_set().create_child(None)
    x = _random_obs(50, 5)
    assert o.phase == OptionPhase.GESTATION
    assert not bool(o.initiation(x).any())
    with pytest.raises(RuntimeError):
        o(TensorDict({"observation": x}, [50]))


# ----------------------------------------------------------------------------- networks
def test_init_networks_from_copies_exactly_and_independently():
    g = make_global()
    o = make_set().create_child(None)
    o.init_networks_from(g)
    for mine, theirs in ((o.actor, g.actor), (o.critic, g.critic)):
        pm, pt = dict(mine.named_parameters()), dict(theirs.named_parameters())
        assert pm.keys() == pt.keys() and len(pm) > 0
        for k in pm:
            assert torch.equal(pm[k], pt[k])
            assert pm[k].data_ptr() != pt[k].data_ptr()
    x = _random_obs(20, 6)
    td = TensorDict({"observation": x, "action": torch.rand(20, ACTION_DIM) * 2 - 1}, [20])
    torch.testing.assert_close(o(td.clone())["action"], g(td.clone())["action"], rtol=0, atol=0)
    torch.testing.assert_close(o.critic(td.clone())["state_action_value"],
                               g.critic(td.clone())["state_action_value"], rtol=0, atol=0)
    # Independent afterwards: changing one leaves the other as it was.
    before = {k: v.clone() for k, v in g.actor.named_parameters()}
    with torch.no_grad():
        for p in o.actor.parameters():
            p.add_(1.0)
        for p in o.critic.parameters():
            p.mul_(0.5)
    for k, v in g.actor.named_parameters():
        assert torch.equal(v, before[k])
    assert not torch.equal(o(td.clone())["action"], g(td.clone())["action"])
    with pytest.raises(RuntimeError):
        o.init_networks_from(make_set().create_child(None))


# ----------------------------------------------------------------------------- state dict
def _save_load(state: dict) -> dict:
    buf = io.BytesIO()
    torch.save(state, buf)
    buf.seek(0)
    return torch.load(buf, weights_only=True)


def test_state_dict_roundtrip_of_fitted_option():
    s = make_set()
    o1 = join(s, s.create_child(None), (5.5, 10.0, -1.0, 1.0))
    o = s.create_child(o1, reward_type="dense")
    o.add_examples(positives=box_grid(3.0, 7.0, -1.0, 1.0),
                   negatives=obs((0.0, 0.0), (1.0, 1.0), (0.5, -2.0)))
    o.initiation_classifier.fit_two_class(o.positive_states, o.negative_states)
    o.add_triggers(obs((6.0, 0.0), (6.5, 0.5)), torch.tensor([0, 1]))
    o.init_networks_from(s.global_option)
    s.add(o)
    o.phase = OptionPhase.INITIATION_PERIOD
    for name, value in zip(COUNTERS, (5, 2, 7, 3)):
        setattr(o, name, torch.tensor(value))
    state = _save_load(o.state_dict())

    fresh = Option(9, obs_dim=OBS_DIM, action_dim=ACTION_DIM, goal_test=GOAL, classifier_indices=(0, 1),
                   parent=o1, reward_type="dense", hidden=HIDDEN)
    fresh.build_networks()
    assert fresh.positive_states.shape == (0, OBS_DIM) and not fresh.initiation_classifier.is_fitted
    fresh.load_state_dict(state)
    for name in ("positive_states", "negative_states", "trigger_states", "trigger_options", *COUNTERS):
        assert torch.equal(getattr(fresh, name), getattr(o, name)), name
    assert fresh.positive_states.shape == (len(box_grid(3.0, 7.0, -1.0, 1.0)), OBS_DIM)
    assert fresh.trigger_options.dtype == torch.long
    assert fresh.phase == OptionPhase.INITIATION_PERIOD
    counts = (fresh.executions, fresh.successes, fresh.gestation_hits, fresh.initiation_episodes)
    assert counts == (7, 3, 5, 2)
    assert fresh.initiation_classifier.kind_name == "two-class"
    x = _random_obs(200, 7)
    dec = o.initiation_classifier.decision_function(x)
    assert torch.equal(fresh.initiation_classifier.decision_function(x), dec)
    assert torch.equal(fresh.initiation(x), o.initiation(x))
    assert torch.equal(fresh.reward(x)[0], o.reward(x)[0])
    td = TensorDict({"observation": x}, [200])
    assert torch.equal(fresh(td.clone())["action"], o(td.clone())["action"])


def test_state_dict_roundtrip_of_gestating_option():
    s = make_set()
    o = s.create_child(None)
    o.add_examples(positives=box_grid(5.5, 10.0, -1.0, 1.0))
    o.add_triggers(obs((8.0, 0.0)), torch.tensor([0]))
    o.gestation_hits += 2
    state = _save_load(o.state_dict())
    fresh = make_set().create_child(None)
    fresh.load_state_dict(state)
    assert torch.equal(fresh.positive_states, o.positive_states)
    assert torch.equal(fresh.trigger_states, o.trigger_states)
    assert fresh.gestation_hits == 2 and fresh.phase == OptionPhase.GESTATION
    assert not fresh.initiation_classifier.is_fitted


def test_a_state_with_the_counters_in_one_tensor_loads():
    """States written before the counters had names hold them as ``counters`` [4]."""
    o = make_set().create_child(None)
    state = {k: v for k, v in o.state_dict().items() if k not in COUNTERS}
    state["counters"] = torch.tensor([5, 2, 7, 3])
    o.load_state_dict(state)
    assert [int(getattr(o, name)) for name in COUNTERS] == [5, 2, 7, 3]
