"""SkillChainer's growth rules on hand-made collector batches: one untrained option per event, and skill-tree
branches only where a trajectory reaches an event from outside its existing children's initiation sets."""

from __future__ import annotations

import torch
from dsc_builders import join, make_set, obs
from tensordict import TensorDict

from torchrl_dsc.chaining import SkillChainer
from torchrl_dsc.modules import OptionPhase, PolicyOverOptions
from torchrl_dsc.objectives import SMDPQLearner


def _tree(branching_factor: int):
    """global (0); o1 (1): goal option on [5.5, 10] x [-1, 1]; o2 (2): its child on [3, 7] x [-1, 1], both done."""
    s = make_set(branching_factor=branching_factor)
    o1 = join(s, s.create_child(None), (5.5, 10.0, -1.0, 1.0))
    o2 = join(s, s.create_child(o1), (3.0, 7.0, -1.0, 1.0))
    policy = PolicyOverOptions(obs_dim=4, n_options=3, hidden=(16, 16))
    learner = SMDPQLearner(policy, s, batch_size=8, buffer_size=100)
    chainer = SkillChainer(s, learner, join=lambda o: None, start_observations=obs((0.0, 0.0)),
                           gestation_period=5, buffer_length=5)
    return s, o1, o2, chainer


def _batch(option_set, path: torch.Tensor, episode_ends: bool = True) -> TensorDict:
    """One env's collector batch walking ``path`` ([T + 1, 4]) with the global option: one episode, ending at its
    last step (``episode_ends=False``: still going)."""
    o, nxt = path[:-1], path[1:]
    t = len(o)
    done = torch.zeros(t, 1, dtype=torch.bool)
    done[-1] = episode_ends
    primitive = TensorDict({
        "observation": o, "initiation": option_set.initiation_mask(o), "option": torch.zeros(t, dtype=torch.long),
        "segment_observation": o,
        "next": {"observation": nxt, "initiation": option_set.initiation_mask(nxt),
                 "done": done},
    }, [t]).unsqueeze(0)
    return TensorDict({"primitive": primitive, "smdp": TensorDict({}, [0])}, [])


def _line(x0, y0, x1, y1, n=8) -> torch.Tensor:
    w = torch.linspace(0, 1, n).unsqueeze(-1)
    return obs(*((torch.tensor([x0, y0]) * (1 - w) + torch.tensor([x1, y1]) * w).tolist()))


FROM_ABOVE = _line(8.0, 6.0, 8.0, 0.5)  # enters I_1 from outside I_2
FROM_LEFT = _line(4.0, 0.0, 5.8, 0.0)  # enters I_1 through I_2 (every state before the hit is inside I_2)


def test_hit_from_a_new_side_starts_a_branch_and_counts_as_its_first():
    s, o1, o2, chainer = _tree(branching_factor=2)
    assert s.pending == []
    chainer.observe(_batch(s, FROM_LEFT))
    assert s.pending == []  # the existing child already covers this approach
    chainer.observe(_batch(s, FROM_ABOVE))
    assert len(s.pending) == 1
    branch = s.pending[0]
    assert branch.parent is o1 and branch.phase == OptionPhase.GESTATION
    assert branch.gestation_hits == 1
    assert chainer.events[-1] == {"event": "created", "parent": 1, "reason": "branch"}
    # One untrained option per event: a second hit feeds the same option instead of creating another.
    chainer.observe(_batch(s, FROM_ABOVE))
    assert len(s.pending) == 1 and branch.gestation_hits == 2
    # A hit through the sibling's set is the sibling's side: it does not count for this option.
    chainer.observe(_batch(s, FROM_LEFT))
    assert branch.gestation_hits == 2
    # Its positives are the states before the hits, none inside the sibling o2 (appendix A.1, rule 1).
    assert not o2.initiation(branch.positive_states).any()


def test_a_walk_back_from_a_parent_into_its_child_does_not_branch_the_child():
    """A hit on I_2 from inside I_1 (moving away from the goal) is no new way to reach I_2: the tree covers it."""
    s, o1, o2, chainer = _tree(branching_factor=2)
    join(s, s.create_child(o2), (0.0, 4.0, -1.0, 1.0))  # o2 has a done child, so o2 may get a branch
    chainer.observe(_batch(s, _line(9.0, 0.25, 6.5, 0.25)))  # inside I_1 all along, into I_2 at x <= 7
    assert s.pending == []
    chainer.observe(_batch(s, _line(5.0, 6.0, 5.0, 0.5)))  # into I_2 from above, where no skill applies
    assert len(s.pending) == 1 and s.pending[0].parent is o2


def test_chains_do_not_branch():
    s, o1, o2, chainer = _tree(branching_factor=1)
    chainer.observe(_batch(s, FROM_ABOVE))
    assert s.pending == []


def test_the_side_of_entry_decides_not_the_path_before():
    """A trajectory that passed through I_2 earlier but enters I_1 from above (outside I_2) starts a branch."""
    s, o1, o2, chainer = _tree(branching_factor=2)
    detour = torch.cat([_line(4.0, 0.0, 4.0, 3.0, n=4), _line(5.0, 3.0, 8.0, 3.0, n=4), _line(8.0, 2.0, 8.0, 0.5, n=4)])
    chainer.observe(_batch(s, detour))
    assert len(s.pending) == 1 and s.pending[0].parent is o1


def test_a_done_option_gets_one_child_and_no_sibling():
    """Algorithm 1's create_child_option: the done option's child only; siblings come from hits (above)."""
    s = make_set(branching_factor=2)
    policy = PolicyOverOptions(obs_dim=4, n_options=1, hidden=(16, 16))
    learner = SMDPQLearner(policy, s, batch_size=8, buffer_size=100)
    chainer = SkillChainer(s, learner, join=lambda o: None, start_observations=obs((0.0, 0.0)),
                           gestation_period=5, buffer_length=5)
    (goal_option,) = s.pending
    goal_option.add_examples(positives=obs((7.0, 0.0), (8.0, 0.0), (8.0, 0.5), (7.5, -0.5)))
    goal_option.initiation_classifier.fit_one_class(goal_option.positive_states)
    goal_option.init_networks_from(s.global_option)
    s.add(goal_option)
    goal_option.phase = OptionPhase.INITIATION_PERIOD
    goal_option.add_examples(negatives=obs((0.0, 5.0)))
    chainer._end_initiation(goal_option)
    assert goal_option.phase == OptionPhase.DONE
    assert [o.parent for o in s.pending] == [goal_option]
    assert [e["event"] for e in chainer.events] == ["created", "done", "created"]


def test_a_chain_that_reaches_one_of_two_starts_gets_no_child():
    """Two starts, one inside I_2: o2's chain is complete, chaining is not (the other start is outside every set)."""
    s, o1, o2, chainer = _tree(branching_factor=2)
    chainer.start_observations = obs((4.0, 0.0), (0.0, 8.0))
    o2.phase = OptionPhase.INITIATION_PERIOD
    chainer._end_initiation(o2)
    assert o2.phase == OptionPhase.DONE and not chainer.finished
    assert s.children(o2) == []
    chainer.start_observations = obs((0.0, 8.0))  # no start in I_2: o2 gets its child as before
    o2.phase = OptionPhase.INITIATION_PERIOD
    chainer._end_initiation(o2)
    assert [o.parent for o in s.children(o2)] == [o2]


def test_a_chain_without_branches_goes_on_until_every_start_is_covered():
    s, o1, o2, chainer = _tree(branching_factor=1)
    chainer.start_observations = obs((4.0, 0.0), (0.0, 8.0))  # the first inside I_2, the second in no set
    o2.phase = OptionPhase.INITIATION_PERIOD
    chainer._end_initiation(o2)
    assert not chainer.finished and [o.parent for o in s.children(o2)] == [o2]


def test_finished_is_recorded_once():
    """Options still in their initiation period when chaining finishes end it later without a second event."""
    s, o1, o2, chainer = _tree(branching_factor=1)
    chainer.start_observations = obs((4.0, 0.0))  # inside I_2: covered
    o3 = s.create_child(o2)
    o3.add_examples(positives=obs((1.0, 0.0), (2.0, 0.0), (1.5, 0.5)))
    o3.initiation_classifier.fit_one_class(o3.positive_states)
    o3.init_networks_from(s.global_option)
    s.add(o3)
    o3.phase = OptionPhase.INITIATION_PERIOD
    o2.phase = OptionPhase.INITIATION_PERIOD
    chainer._end_initiation(o2)
    chainer._end_initiation(o3)
    assert chainer.finished
    assert [e["event"] for e in chainer.events].count("finished") == 1


def _in_and_out_twice():
    """Enters I_2 ([3, 7] x [-1, 1]) from the left, leaves it, and enters it again."""
    return torch.cat([_line(1.0, 0.0, 3.5, 0.0, n=6), _line(2.5, 0.0, 1.5, 0.0, n=3), _line(2.0, 0.0, 3.5, 0.0, n=4)])


def test_an_episode_contributes_one_gestation_hit():
    """Section 3.3's N successful trajectories: a second entry in the same episode does not count, a new one does."""
    s, o1, o2, chainer = _tree(branching_factor=1)
    child = s.create_child(o2)
    chainer.observe(_batch(s, _in_and_out_twice(), episode_ends=False))
    assert child.gestation_hits == 1
    chainer.observe(_batch(s, _in_and_out_twice()))
    assert child.gestation_hits == 1  # still the first episode
    chainer.observe(_batch(s, _in_and_out_twice()))
    assert child.gestation_hits == 2  # the next episode's first entry


def test_every_entry_counts_without_the_episode_limit():
    s, o1, o2, _ = _tree(branching_factor=1)
    policy = PolicyOverOptions(obs_dim=4, n_options=3, hidden=(16, 16))
    chainer = SkillChainer(s, SMDPQLearner(policy, s, batch_size=8, buffer_size=100), join=lambda o: None,
                           start_observations=obs((0.0, 0.0)), gestation_period=5, buffer_length=5,
                           hits_per_episode=None)
    child = s.create_child(o2)
    chainer.observe(_batch(s, _in_and_out_twice()))
    assert child.gestation_hits == 2
