"""OptionSet: Eq. 2 admissibility and the skill tree's rules (section 3.4, appendix A.1), hand-built cases."""

from __future__ import annotations

import pytest
import torch
from dsc_builders import GOAL, box_grid, build_tree, join, make_global, make_set, obs
from tensordict import TensorDict

from torchrl_dsc.modules import InitiationClassifier, OptionPhase, OptionSet

T, F = True, False

# Boxes (see build_tree): I_1 = [5.5, 10] x [-1, 1] (goal option), I_2 = [3, 7] x [-1, 1] (child of o1, so
# beta_2 = I_1, which overlaps I_2 on [5.5, 7]), I_3 = [8, 12] x [-1, 1] (second goal option).
# Goal: (9, 0), radius 0.5.
POINTS = [(0.0, 0.0), (4.0, 0.0), (6.25, 0.0), (7.5, 0.0), (9.0, 0.0), (9.0, 0.4), (11.0, 0.0), (6.25, 2.5),
          (6.25, -0.5)]
#                 global  o1  o2  o3
INITIATION = [[T, F, F, F],   # (0, 0): nowhere
              [T, F, T, F],   # (4, 0): I_2 only
              [T, T, T, F],   # (6.25, 0): I_1 and I_2 overlap
              [T, T, F, F],   # (7.5, 0): I_1 only
              [T, T, F, T],   # (9, 0): the goal, inside I_1 and I_3
              [T, T, F, T],   # (9, 0.4): the goal
              [T, F, F, T],   # (11, 0): I_3 only
              [T, F, F, F],   # (6.25, 2.5): above every box
              [T, T, T, F]]   # (6.25, -0.5): overlap
GOAL_AT = [F, F, F, F, T, T, F, F, F]
TERMINATION = [[g, g, init[1], g] for g, init in zip(GOAL_AT, INITIATION)]  # beta_2 = I_1, the others 1_g
ADMISSIBLE = [[T, F, F, F],
              [T, F, T, F],
              [T, T, F, F],   # o2 initiates here but its termination (I_1) holds: not admissible
              [T, T, F, F],
              [T, F, F, F],   # at the goal only the global option remains (Eq. 2 would exclude it; kept True)
              [T, F, F, F],
              [T, F, F, T],
              [T, F, F, F],
              [T, T, F, F]]


def test_membership_of_hand_built_boxes():
    s, *_ = build_tree()
    x = obs(*POINTS)
    assert GOAL(x).tolist() == GOAL_AT
    assert s.initiation_mask(x).tolist() == INITIATION
    assert s.termination_mask(x).tolist() == TERMINATION
    # The precomputed-initiation path gives the same termination.
    assert s.termination_mask(x, s.initiation_mask(x)).tolist() == TERMINATION


def test_admissible_is_eq2_with_global_always_true():
    s, *_ = build_tree()
    x = obs(*POINTS)
    adm = s.admissible(x)
    assert adm.dtype == torch.bool
    assert adm.tolist() == ADMISSIBLE
    init, term = torch.tensor(INITIATION), torch.tensor(TERMINATION)
    eq2 = init & ~term
    assert torch.equal(adm[:, 1:], eq2[:, 1:])
    assert bool(adm[:, 0].all())
    # As a TensorDict module, with leading batch dims.
    td = TensorDict({"observation": x.reshape(3, 3, 4)}, [3, 3])
    out = s(td)
    assert out["admissible"].shape == (3, 3, 4)
    assert out["admissible"].reshape(9, 4).tolist() == ADMISSIBLE


def test_velocity_entries_do_not_matter():
    s, *_ = build_tree()
    x = obs(*POINTS)
    x[:, 2:] = torch.randn(len(POINTS), 2, generator=torch.Generator().manual_seed(4)) * 10
    assert s.admissible(x).tolist() == ADMISSIBLE


def test_pending_and_gestating_options_add_no_column():
    s, o1, o2, o3 = build_tree()
    pending = s.create_child(o2)
    assert pending in s.pending and pending.phase == OptionPhase.GESTATION
    assert len(s) == 4
    x = obs(*POINTS)
    assert s.admissible(x).tolist() == ADMISSIBLE
    # A gestating option initiates nowhere.
    assert not bool(pending.initiation(x).any())


def test_goal_only_set():
    s = make_set()
    x = obs(*POINTS)
    assert s.admissible(x).tolist() == [[T]] * len(POINTS)
    assert s.termination_mask(x)[:, 0].tolist() == GOAL_AT


def test_indices_follow_join_order_and_covers():
    s, o1, o2, o3 = build_tree()
    assert [o.index for o in s] == [0, 1, 2, 3]
    assert s.global_option.is_global and s.learned_options == [o1, o2, o3]
    assert [o.parent_index for o in s] == [-1, -1, 1, -1]
    covered = s.covers(obs(*POINTS)).tolist()
    assert covered == [any(row[1:]) for row in INITIATION]


# ----------------------------------------------------------------------------- appendix A.1
def _two_branch():
    """o1 is the goal option; o2 (joined, [3, 7] x [-1, 1]) and o3 (pending) both target I_1 (B = 2)."""
    s = make_set(branching_factor=2)
    o1 = join(s, s.create_child(None), (5.5, 10.0, -1.0, 1.0))
    o2 = join(s, s.create_child(o1), (3.0, 7.0, -1.0, 1.0))
    o3 = s.create_child(o1)
    return s, o1, o2, o3


def test_filter_positives_drops_states_inside_existing_sibling():
    s, o1, o2, o3 = _two_branch()
    states = obs((4.0, 0.0), (6.0, 0.5), (5.0, 3.0), (4.0, -3.0), (1.0, 0.0), (3.5, -0.5), (5.0, 2.5))
    inside_i2 = [T, T, F, F, F, T, F]
    assert o2.initiation(states).tolist() == inside_i2
    kept = s.filter_positives(o3, states)
    assert torch.equal(kept, states[~torch.tensor(inside_i2)])
    assert kept.shape == (4, 4)
    # The rule concerns siblings only: the goal option (o3's parent) holds (6, 0.5) but does not filter it,
    # and an option without siblings keeps everything.
    assert s.filter_positives(o1, states).shape == states.shape
    assert torch.equal(s.filter_positives(o2, states), states)  # o3 is still pending: no joined sibling


def test_sibling_negatives_are_siblings_positives():
    s, o1, o2, o3 = _two_branch()
    neg3 = s.sibling_negatives(o3)
    assert torch.equal(neg3, o2.positive_states)
    assert neg3.shape == (len(box_grid(3.0, 7.0, -1.0, 1.0)), 4)
    # Pending siblings are not used; an option with no sibling gets an empty [0, obs_dim] tensor.
    assert s.sibling_negatives(o2).shape == (0, 4)
    assert s.sibling_negatives(o1).shape == (0, 4)
    # Once o3 joins, each branch gets the other's positives and filters by the other's initiation set.
    join(s, o3, (3.0, 7.0, 2.0, 5.0))
    assert torch.equal(s.sibling_negatives(o3), o2.positive_states)
    assert torch.equal(s.sibling_negatives(o2), o3.positive_states)
    states = obs((4.0, 0.0), (4.0, 3.5), (4.0, -4.0))
    assert o3.initiation(states).tolist() == [F, T, F]
    assert torch.equal(s.filter_positives(o2, states), states[[0, 2]])
    assert torch.equal(s.filter_positives(o3, states), states[[1, 2]])


def test_sibling_negatives_of_three_siblings_concatenate():
    s = make_set(branching_factor=3)
    o1 = join(s, s.create_child(None), (5.5, 10.0, -1.0, 1.0))
    o2 = join(s, s.create_child(None), (5.5, 10.0, 2.0, 4.0))
    o3 = join(s, s.create_child(None), (5.5, 10.0, -4.0, -2.0))
    assert torch.equal(s.sibling_negatives(o1), torch.cat([o2.positive_states, o3.positive_states]))
    assert torch.equal(s.sibling_negatives(o3), torch.cat([o1.positive_states, o2.positive_states]))


@pytest.mark.parametrize("b", [1, 2, 3])
def test_branching_factor_enforced(b):
    s = make_set(branching_factor=b)
    children = []
    for _ in range(b):
        assert s.can_create_child(None)
        children.append(s.create_child(None))  # pending children count
    assert not s.can_create_child(None)
    with pytest.raises(ValueError, match="branching_factor"):
        s.create_child(None)
    assert len(s.pending) == b
    # Joining one changes nothing: it is still a child of the goal.
    join(s, children[0], (5.5, 10.0, -1.0, 1.0))
    assert not s.can_create_child(None)
    with pytest.raises(ValueError):
        s.create_child(None)
    # Its own children: B of them, not more.
    for _ in range(b):
        assert s.can_create_child(children[0])
        s.create_child(children[0])
    assert not s.can_create_child(children[0])
    with pytest.raises(ValueError, match="branching_factor"):
        s.create_child(children[0])
    assert len(s.children(children[0])) == b
    assert len(s.children(None)) == b


def test_child_of_unfinished_target_refused():
    s = make_set(branching_factor=2)
    o1 = join(s, s.create_child(None), (5.5, 10.0, -1.0, 1.0))
    o1.phase = OptionPhase.INITIATION_PERIOD
    assert not s.can_create_child(o1)
    with pytest.raises(ValueError, match="not done"):
        s.create_child(o1)


def test_create_child_uses_template_and_overrides():
    s = make_set()
    child = s.create_child(None, time_budget=33)
    assert child.time_budget == 33 and child.parent is None and child.index == -1
    assert child.classifier_indices == (0, 1) and child.obs_dim == 4 and child.hidden == (32, 32)
    assert child.initiation_classifier.nu == 0.05 and child.initiation_classifier.gamma == 1.0


def test_global_option_required():
    g = make_global()
    with pytest.raises(ValueError):
        OptionSet(make_set().create_child(None))
    with pytest.raises(ValueError):
        OptionSet(g, branching_factor=0)


def test_batched_masks_equal_per_option_classifiers_and_follow_refits():
    """initiation_mask evaluates every classifier in one ClassifierBank call; it must equal stacking each option's
    own classifier. After a refit or a load_state_dict the masks refuse to run until refresh() rebuilds the bank."""
    options = build_tree()[0]
    g = torch.Generator().manual_seed(0)
    states = torch.cat([torch.rand(500, 2, generator=g) * torch.tensor([16.0, 6.0]) - torch.tensor([2.0, 3.0]),
                        torch.zeros(500, 4)], -1)
    separate = torch.stack([o.initiation(states) for o in options], -1)
    assert torch.equal(options.initiation_mask(states), separate)
    assert separate[:, 1:].any(0).all() and (~separate[:, 1:]).any(0).all()  # every set both holds and excludes
    o2 = options[2]
    o2.initiation_classifier.fit_one_class(torch.tensor([[-1.0, 0.0], [0.0, 0.5], [1.0, -0.5], [0.0, 0.0]]))
    refit = torch.stack([o.initiation(states) for o in options], -1)
    assert not torch.equal(refit[:, 2], separate[:, 2])
    with pytest.raises(RuntimeError, match="refresh"):
        options.initiation_mask(states)
    options.refresh()
    assert torch.equal(options.initiation_mask(states), refit)
    state = {k: v.clone() for k, v in options[3].initiation_classifier.state_dict().items()}
    options[3].initiation_classifier.fit_one_class(torch.tensor([[0.0, 2.0], [0.5, 2.5], [1.0, 2.0]]))
    options.refresh()
    assert not torch.equal(options.initiation_mask(states)[:, 3], refit[:, 3])
    options[3].initiation_classifier.load_state_dict(state)
    with pytest.raises(RuntimeError, match="refresh"):
        options.admissible(states)
    options.refresh()
    assert torch.equal(options.initiation_mask(states), refit)


def test_termination_mask_is_each_parents_initiation_and_the_goal_for_roots():
    """beta_o = I_parent(o), and 1_g for options without a parent (the global one and the goal's children): the
    cached gather over parent columns equals building each column."""
    options = build_tree()[0]
    g = torch.Generator().manual_seed(1)
    states = torch.cat([torch.rand(400, 2, generator=g) * torch.tensor([16.0, 6.0]) - torch.tensor([2.0, 3.0]),
                        torch.zeros(400, 4)], -1)
    init = options.initiation_mask(states)
    goal = options.global_option.goal_test(states)
    expected = torch.stack([goal if o.parent is None else init[:, o.parent.index] for o in options], -1)
    assert any(o.parent is not None for o in options) and sum(o.parent is None for o in options) >= 2
    assert torch.equal(options.termination_mask(states), expected)
    assert torch.equal(options.termination_mask(states, init), expected)
    assert options.termination_mask(states[0]).shape == (len(options),)  # one state: no batch dimension


def test_termination_mask_takes_a_precomputed_goal():
    """The one-env collector passes the goal test of one state as a Python bool; a bool tensor works alike."""
    options = build_tree()[0]
    states = obs(*POINTS)
    init = options.initiation_mask(states)
    for i, s in enumerate(states):
        goal = bool(options.global_option.goal_test(s))
        assert goal == GOAL_AT[i]
        assert options.termination_mask(None, init[i], goal).tolist() == TERMINATION[i]
    goal = options.global_option.goal_test(states)
    assert torch.equal(options.termination_mask(None, init, goal), torch.tensor(TERMINATION))
    assert options.parent_indices() == [None if o.parent is None else o.parent.index for o in options]


def test_masks_follow_a_replaced_classifier_and_copies_keep_their_bank():
    """Replacing an option's classifier object is seen (the masks refuse to run until refresh()); a deep copy or a
    pickle of the set evaluates its own classifiers."""
    import copy
    import pickle

    options = build_tree()[0]
    states = obs(*POINTS)
    new = copy.deepcopy(options[3].initiation_classifier)
    new.fit_one_class(torch.tensor([[0.0, 0.0], [0.3, 0.2], [-0.2, 0.1]]))  # a set around the origin
    assert options.initiation_mask(states).tolist() == INITIATION
    options[1].initiation_classifier = new
    with pytest.raises(RuntimeError, match="refresh"):
        options.initiation_mask(states)
    options.refresh()
    expected = torch.stack([o.initiation(states) for o in options], -1)
    assert expected[0, 1] and not expected[3, 1]  # (0, 0) now inside I_1, (7.5, 0) no longer
    assert torch.equal(options.initiation_mask(states), expected)
    for other in (copy.deepcopy(options), pickle.loads(pickle.dumps(options))):
        assert torch.equal(other.initiation_mask(states), expected)
        assert [o.index for o in other] == [0, 1, 2, 3] and other.global_option is other[0]
        other[2].initiation_classifier.fit_one_class(torch.tensor([[9.0, 0.0], [9.2, 0.1], [8.8, -0.1]]))
        with pytest.raises(RuntimeError, match="refresh"):
            other.initiation_mask(states)
    assert torch.equal(options.initiation_mask(states), expected)  # the copies' refits are theirs alone


def test_an_unfitted_option_has_a_false_column():
    options = build_tree()[0]
    states = obs(*POINTS)
    options[2].initiation_classifier = InitiationClassifier((0, 1))
    options.refresh()
    mask = options.initiation_mask(states)
    assert not mask[:, 2].any()
    assert mask[:, [0, 1, 3]].tolist() == [[row[0], row[1], row[3]] for row in INITIATION]
