"""Routing primitive transitions to options (appendix A.2) with each option's own reward (section 3.1, A.6),
and the SMDP rows the policy over options learns from."""

from __future__ import annotations

import math

import numpy as np
import torch
from sklearn.svm import OneClassSVM
from tensordict import TensorDict

from torchrl_dsc.data import relabel_for_option, route_to_options, smdp_for_policy
from torchrl_dsc.envs import GoalTest
from torchrl_dsc.modules import Option, OptionPhase, OptionSet

OBS_DIM, ACTION_DIM, HIDDEN = 4, 2, (32, 32)
GOAL = GoalTest(indices=(0, 1), center=(9.0, 0.0), radius=0.5)
NU, RBF = 0.05, 0.3
SUBGOAL, PENALTY = 3.0, -0.5


def _square(cx: float, cy: float) -> torch.Tensor:
    """A grid on [cx - 1, cx + 1] x [cy - 1, cy + 1]: with nu 0.05 and gamma 0.3 the one-class SVM holds every
    point within 0.5 of the centre (per axis) and no point 1.5 or more away."""
    xs = torch.arange(-1.0, 1.0 + 1e-6, 0.125)
    gx, gy = torch.meshgrid(xs + cx, xs + cy, indexing="ij")
    pts = torch.stack([gx.flatten(), gy.flatten()], -1)
    return torch.cat([pts, torch.zeros(len(pts), 2)], -1)


def _join(s: OptionSet, option: Option, centre) -> Option:
    option.add_examples(positives=_square(*centre))
    option.initiation_classifier.fit_one_class(option.positive_states)
    option.init_networks_from(s.global_option)
    s.add(option)
    option.phase = OptionPhase.DONE
    return option


def _option_set():
    """global; o1: goal option (sparse) around (8.5, 0); o2: child of o1 (dense) around (6.5, 0);
    o3: goal option (dense) around (11, 0)."""
    torch.manual_seed(0)
    g = Option(0, obs_dim=OBS_DIM, action_dim=ACTION_DIM, goal_test=GOAL, classifier_indices=(0, 1),
               is_global=True, hidden=HIDDEN)
    s = OptionSet(g, branching_factor=2, option_kwargs={"time_budget": 10, "nu": NU, "gamma": RBF,
                                                                 "separate_indicators": False})
    o1 = _join(s, s.create_child(None, subgoal_reward=SUBGOAL, step_penalty=PENALTY), (8.5, 0.0))
    o2 = _join(s, s.create_child(o1, reward_type="dense"), (6.5, 0.0))
    o3 = _join(s, s.create_child(None, reward_type="dense"), (11.0, 0.0))
    return s, o1, o2, o3


def _xy(*pts) -> torch.Tensor:
    p = torch.tensor(pts, dtype=torch.float32)
    return torch.cat([p, torch.zeros(len(p), 2)], -1)


# (s, s', env reward, env terminated, env truncated)
ROWS = [
    ((0.0, 0.0), (0.3, 0.0), -1.0, False, False),  # 0: outside every option
    ((6.5, 0.0), (8.5, 0.0), -1.0, False, False),  # 1: o2 -> lands in I_1: o2's termination
    ((6.3, 0.2), (4.0, 0.0), -1.0, False, False),  # 2: o2 -> away from I_1: dense reward < 0
    ((8.5, 0.0), (9.0, 0.1), 0.0, True, False),  # 3: o1 -> the goal (the env terminates too)
    ((8.2, -0.3), (8.0, 0.0), -1.0, False, False),  # 4: o1 -> not the goal
    ((11.0, 0.0), (9.1, 0.0), 0.0, True, False),  # 5: o3 -> the goal
    ((11.2, 0.3), (12.0, 0.0), -1.0, False, False),  # 6: o3 -> away: -distance = -3
    ((8.5, 0.2), (8.4, 0.0), -1.0, True, False),  # 7: o1 -> the env terminated elsewhere than at the goal
    ((6.5, -0.2), (3.0, 0.0), -1.0, False, True),  # 8: o2 -> truncated: done, not terminated
]
#            global o1 o2 o3   (I_o(s), known from the squares)
INIT_AT_S = [[1, 0, 0, 0], [1, 0, 1, 0], [1, 0, 1, 0], [1, 1, 0, 0], [1, 1, 0, 0], [1, 0, 0, 1], [1, 0, 0, 1],
             [1, 1, 0, 0], [1, 0, 1, 0]]


def _primitive(option_set: OptionSet) -> TensorDict:
    s = _xy(*[r[0] for r in ROWS])
    s2 = _xy(*[r[1] for r in ROWS])
    n = len(ROWS)
    term = torch.tensor([[r[3]] for r in ROWS])
    trunc = torch.tensor([[r[4]] for r in ROWS])
    td = TensorDict(
        {
            "observation": s,
            "action": torch.linspace(-1, 1, n * ACTION_DIM).reshape(n, ACTION_DIM),
            "option": torch.zeros(n, dtype=torch.long),
            "initiation": option_set.initiation_mask(s),  # what the collector writes
            "next": {
                "observation": s2,
                "reward": torch.tensor([[r[2]] for r in ROWS]),
                "terminated": term,
                "truncated": trunc,
                "done": term | trunc,
            },
        },
        [n],
    )
    return td.reshape(3, 3)  # [n_envs, frames]: routing flattens


def test_initiation_masks_are_the_hand_known_ones():
    s, *_ = _option_set()
    prim = _primitive(s).reshape(-1)
    assert prim["initiation"].int().tolist() == INIT_AT_S


def test_route_sends_each_transition_to_exactly_the_initiating_options():
    s, o1, o2, o3 = _option_set()
    prim = _primitive(s)
    flat = prim.reshape(-1)
    out = route_to_options(prim, s)
    assert sorted(out) == [0, 1, 2, 3]
    init = torch.tensor(INIT_AT_S, dtype=torch.bool)
    for k, routed in out.items():
        rows = init[:, k].nonzero().squeeze(-1)
        assert routed.batch_size == (len(rows),)
        assert torch.equal(routed["observation"], flat["observation"][rows])
        assert torch.equal(routed["action"], flat["action"][rows])
        assert torch.equal(routed["next", "observation"], flat["next", "observation"][rows])
    # Each transition reaches the global option plus the options holding its state, and nothing else.
    reached = [[int(any(torch.equal(out[k]["observation"][j], flat["observation"][i])
                        for j in range(out[k].shape[0]))) for k in range(4)] for i in range(len(ROWS))]
    assert reached == INIT_AT_S
    assert [out[k].shape[0] for k in range(4)] == [9, 3, 3, 2]


def _decision_of_o1(o1: Option, x: torch.Tensor) -> np.ndarray:
    sk = OneClassSVM(kernel="rbf", nu=NU, gamma=RBF).fit(o1.positive_states[:, :2].double().numpy())
    return sk.decision_function(x[:, :2].double().numpy())


def test_routed_rewards_follow_each_options_termination():
    s, o1, o2, o3 = _option_set()
    prim = _primitive(s)
    out = route_to_options(prim, s)
    init = torch.tensor(INIT_AT_S, dtype=torch.bool)
    rows = {k: init[:, k].nonzero().squeeze(-1).tolist() for k in range(4)}
    assert rows == {0: list(range(9)), 1: [3, 4, 7], 2: [1, 2, 8], 3: [5, 6]}

    def col(k, key):
        return out[k]["next", key].squeeze(-1).tolist()

    # Global option: the env's reward and termination.
    assert col(0, "reward") == [r[2] for r in ROWS]
    assert col(0, "terminated") == [r[3] for r in ROWS]
    assert col(0, "done") == [r[3] or r[4] for r in ROWS]
    # o1 (sparse, goal option): subgoal reward at the goal, step penalty otherwise; the env's termination
    # ends it too.
    assert col(1, "reward") == [SUBGOAL, PENALTY, PENALTY]
    assert col(1, "terminated") == [True, False, True]
    assert col(1, "done") == [True, False, True]
    # o2 (dense, parent o1): 0 when s' is in I_1, else I_1's (negative) decision value at s'.
    s2 = _xy(*[ROWS[i][1] for i in rows[2]])
    dec = _decision_of_o1(o1, s2)
    assert dec[0] >= 0 > dec[1] and dec[2] < dec[1]  # (8.5, 0) inside; (4, 0) outside; (3, 0) farther out
    np.testing.assert_allclose(col(2, "reward"), [0.0, dec[1], dec[2]], rtol=0, atol=1e-5)
    assert col(2, "terminated") == [True, False, False]
    assert col(2, "done") == [True, False, True]  # row 8 was truncated by the env
    # o3 (dense, goal option): 0 at the goal, else minus the distance to the goal centre.
    np.testing.assert_allclose(col(3, "reward"), [0.0, -3.0], rtol=0, atol=1e-6)
    assert col(3, "terminated") == [True, False]
    for k in out:
        assert out[k]["next", "reward"].dtype == torch.float32 and out[k]["next", "reward"].shape[-1] == 1
        assert out[k]["next", "terminated"].dtype == torch.bool


def test_relabel_matches_option_reward_on_random_transitions():
    s, o1, o2, o3 = _option_set()
    g = torch.Generator().manual_seed(0)
    n = 200
    scale, shift = torch.tensor([14.0, 4.0, 1.0, 1.0]), torch.tensor([1.0, 2.0, 0, 0])
    x = torch.rand(n, OBS_DIM, generator=g) * scale - shift
    x2 = x + torch.randn(n, OBS_DIM, generator=g) * 0.5
    env_term = torch.rand(n, 1, generator=g) < 0.1
    td = TensorDict({"observation": x, "action": torch.zeros(n, ACTION_DIM),
                     "next": {"observation": x2, "reward": -torch.ones(n, 1), "terminated": env_term,
                              "done": env_term.clone()}}, [n])
    for option in (o1, o2, o3):
        rel = relabel_for_option(td, option)
        r, beta = option.reward(x2)
        assert torch.equal(rel["next", "reward"].squeeze(-1), r)
        assert torch.equal(rel["next", "terminated"].squeeze(-1), beta | env_term.squeeze(-1))
    # Dense rewards are never positive; o2's equal I_1's decision value outside I_1.
    r2 = relabel_for_option(td, o2)["next", "reward"].squeeze(-1).double().numpy()
    dec = _decision_of_o1(o1, x2)
    np.testing.assert_allclose(r2, np.where(dec >= 0, 0.0, dec), rtol=0, atol=1e-5)
    assert 0 < (dec >= 0).sum() < n


def test_route_skips_options_without_policy_or_column():
    s, o1, o2, o3 = _option_set()
    prim = _primitive(s)  # masks computed with four options
    late = s.create_child(o1)
    late.add_examples(positives=_square(0.0, 0.0))
    late.initiation_classifier.fit_one_class(late.positive_states)
    s.add(late)  # joined without networks, and the stored masks have no column for it
    out = route_to_options(prim, s)
    assert sorted(out) == [0, 1, 2, 3]
    # With a mask column but still without a policy, it is skipped too.
    flat = prim.reshape(-1)
    flat.set("initiation", s.initiation_mask(flat["observation"]))
    assert bool(flat["initiation"][0, 4])  # (0, 0) lies in its square
    assert sorted(route_to_options(flat, s)) == [0, 1, 2, 3]
    late.init_networks_from(s.global_option)
    out = route_to_options(flat, s)
    assert sorted(out) == [0, 1, 2, 3, 4] and out[4].shape[0] == 1


def test_route_drops_options_without_any_transition():
    s, o1, o2, o3 = _option_set()
    prim = _primitive(s).reshape(-1)[:1]  # only the row outside every option
    out = route_to_options(prim, s)
    assert sorted(out) == [0]


# ----------------------------------------------------------------------------- SMDP rows for pi_O
def _smdp() -> TensorDict:
    # Segment A: option 1 for tau = 3 (offsets 0, 1, 2); segment B: option 2 for tau = 2 (offsets 0, 1).
    n = 5
    gamma = 0.9
    rewards = [[-1 - gamma - gamma**2], [-1 - gamma], [-1.0], [-1 - gamma], [-1.0]]
    return TensorDict(
        {
            "observation": torch.arange(n * OBS_DIM, dtype=torch.float32).reshape(n, OBS_DIM),
            "option": torch.tensor([1, 1, 1, 2, 2]),
            "segment_offset": torch.tensor([0, 1, 2, 0, 1]),
            "segment_id": torch.tensor([0, 0, 0, 1, 1]),
            "steps_to_next_obs": torch.tensor([[3], [2], [1], [2], [1]]),
            "in_initiation": torch.tensor([True, False, True, False, False]),
            "success": torch.tensor([True, True, True, False, False]),
            "timed_out": torch.tensor([False, False, False, True, True]),
            "next": {
                "observation": torch.tensor([[9.0, 0, 0, 0]] * 3 + [[4.0, 0, 0, 0]] * 2),
                "reward": torch.tensor(rewards),
                "terminated": torch.tensor([[True]] * 3 + [[False]] * 2),
                "done": torch.tensor([[True]] * 3 + [[False]] * 2),
                "initiation": torch.ones(n, 4, dtype=torch.bool),
            },
        },
        [n],
    )


def test_smdp_for_policy_keeps_offset_zero_and_in_initiation_rows():
    smdp = _smdp()
    out = smdp_for_policy(smdp)
    keep = [0, 2, 3]  # A's start, A's offset-2 state (inside I_1), B's start (kept although outside I_2)
    assert out.batch_size == (3,)
    assert set(out.keys()) == {"observation", "option", "steps_to_next_obs", "next"}
    assert set(out["next"].keys()) == {"observation", "reward", "terminated", "done"}
    assert torch.equal(out["observation"], smdp["observation"][keep])
    assert out["option"].tolist() == [1, 1, 2]
    assert out["steps_to_next_obs"].squeeze(-1).tolist() == [3, 1, 2]
    assert torch.equal(out["next", "observation"], smdp["next", "observation"][keep])
    assert all(math.isclose(a, b, abs_tol=1e-6) for a, b in
               zip(out["next", "reward"].squeeze(-1).tolist(), [-1 - 0.9 - 0.81, -1.0, -1.9]))
    assert out["next", "terminated"].squeeze(-1).tolist() == [True, True, False]


def test_smdp_for_policy_empty():
    out = smdp_for_policy(TensorDict({}, [0]))
    assert out.batch_size == (0,)


def test_route_reads_a_parent_termination_from_the_next_initiation_mask():
    """With ``("next", "initiation")`` (the collector's mask at s'), an option whose termination is its parent's set
    takes it from the parent's column, the decision the collector ended the execution on; without it, from the
    parent's classifier. Goal options still test the goal."""
    s, o1, o2, o3 = _option_set()
    prim = _primitive(s).reshape(-1)
    without = route_to_options(prim, s)
    next_init = s.initiation_mask(prim["next", "observation"])
    prim.set(("next", "initiation"), next_init)
    same = route_to_options(prim, s)
    for k in without:  # the mask agrees with the classifiers here: the same labels
        for key in ("reward", "terminated", "done"):
            assert torch.equal(same[k]["next", key], without[k]["next", key]), (k, key)
    # o2's rows are 1, 2, 8; row 2 lands outside I_1. Mark it inside and row 1 (inside) outside in the mask.
    flipped = next_init.clone()
    flipped[1, o1.index], flipped[2, o1.index] = False, True
    flipped[5, :] = True  # o3's row 5: o3 is a goal option, which ignores the mask
    prim.set(("next", "initiation"), flipped)
    out = route_to_options(prim, s)
    assert out[2]["next", "terminated"].squeeze(-1).tolist() == [False, True, False]
    assert out[2]["next", "done"].squeeze(-1).tolist() == [False, True, True]
    # Dense: 0 where it terminates (row 2, which was I_1's negative decision value), the clamped decision elsewhere
    # (row 1 lies inside I_1: 0; row 8 outside: negative).
    r, r_before = out[2]["next", "reward"].squeeze(-1), without[2]["next", "reward"].squeeze(-1)
    assert r_before[1] < 0 and r[1] == 0.0
    assert r[0] == 0.0 and r[2] == r_before[2] < 0
    for k in (0, 1, 3):
        for key in ("reward", "terminated", "done"):
            assert torch.equal(out[k]["next", key], without[k]["next", key]), (k, key)


def test_option_reward_with_a_known_termination():
    s, o1, o2, o3 = _option_set()
    x2 = _xy((8.5, 0.0), (4.0, 0.0))
    r, beta = o2.reward(x2)
    assert beta.tolist() == [True, False]
    r_known, beta_known = o2.reward(x2, termination=beta)
    assert torch.equal(r_known, r) and torch.equal(beta_known, beta)
    assert r[0] == 0.0 and r[1] < 0  # dense: 0 on termination, I_1's decision value outside it
    r_forced, beta_forced = o2.reward(x2, termination=torch.tensor([False, True]))
    assert beta_forced.tolist() == [False, True]
    assert r_forced.tolist() == [0.0, 0.0]  # (8.5, 0) lies in I_1 (decision >= 0, clamped); (4, 0) now terminates
