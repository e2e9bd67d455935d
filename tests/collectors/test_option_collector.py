"""OptionCollector on a real env: option execution until beta or the time budget, the SMDP rows of Eq. 4 with their
discounted returns and gamma^tau exponents, forced executions during an initiation period, and masks."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from torchrl_dsc.collectors import GaussianNoise, OptionCollector
from torchrl_dsc.envs import make_env
from torchrl_dsc.modules import Option, OptionPhase, OptionSet, PolicyOverOptions

CORRIDOR = "######\n#S..G#\n#....#\n######"  # start (0, 0), goal 3 cells to the right
GAMMA = 0.9
BUDGET = 3


def _setup(phase: OptionPhase = OptionPhase.DONE, prefer_option: bool = True, chain: bool = False):
    """A corridor, the global option and o1 (targets the goal; its set: a box around the start); with ``chain``,
    also o2, whose set is a box further right and whose termination is o1's set (a parent's column decides it)."""
    env = make_env("point_maze", seed=0, layout=CORRIDOR, cell_size=1.0, max_episode_steps=50)
    info = env.task_info
    torch.manual_seed(0)
    g = Option(0, obs_dim=info.obs_dim, action_dim=info.action_dim, goal_test=info.goal_test,
               classifier_indices=info.classifier_indices, is_global=True, hidden=(16, 16))
    options = OptionSet(g, option_kwargs={"time_budget": BUDGET, "nu": 0.05, "gamma": 1.0})
    o1 = options.create_child(None)
    xs, ys = torch.meshgrid(torch.arange(-1.0, 1.01, 0.1), torch.arange(-1.0, 1.01, 0.1), indexing="ij")
    box = torch.stack([xs.flatten(), ys.flatten()], -1)
    o1.initiation_classifier.fit_one_class(torch.cat([box, torch.zeros(len(box), info.obs_dim - 2)], -1))
    o1.init_networks_from(g)
    options.add(o1)
    policy = PolicyOverOptions(info.obs_dim, n_options=1, hidden=(16,))
    policy.add_option(100.0 if prefer_option else -100.0)  # zero weights: Q(s, o1) = +-100 everywhere
    if chain:
        o1.phase = OptionPhase.DONE  # (a child targets a fixed set)
        o2 = options.create_child(o1)
        right = box * 0.8 + torch.tensor([1.4, 0.0])
        o2.initiation_classifier.fit_one_class(torch.cat([right, torch.zeros(len(right), info.obs_dim - 2)], -1))
        o2.init_networks_from(g)
        options.add(o2)
        policy.add_option(50.0 if prefer_option else -100.0)
    o1.phase = phase
    return env, options, policy


def test_an_option_runs_until_its_budget_and_yields_its_smdp_rows():
    env, options, policy = _setup()
    collector = OptionCollector(env, options, policy, frames_per_batch=BUDGET, gamma=GAMMA, explore=False)
    start = collector.current_observation.clone()
    assert bool(options[1].initiation(start).all())  # the start lies in I_1, so o1 is admissible there
    batch = collector.rollout_batch()
    prim, smdp = batch["primitive"], batch["smdp"]
    assert prim.batch_size == (1, BUDGET)
    # The greedy policy chose o1 (Q = 100) and it ran for its whole budget: an untrained actor does not reach
    # the goal 3 cells away in 3 steps.
    assert prim["option"].tolist() == [[1, 1, 1]]
    assert prim["option_steps"].tolist() == [[0, 1, 2]]
    assert prim["next", "option_end"].tolist() == [[False, False, True]]
    assert not bool(prim["next", "terminated"].any())
    torch.testing.assert_close(prim["observation"][0, 0], start[0])
    torch.testing.assert_close(prim["segment_observation"][0], start.expand(BUDGET, -1))
    # The transitions chain: s_{t+1} of one step is s_t of the next.
    torch.testing.assert_close(prim["observation"][0, 1:], prim["next", "observation"][0, :-1])
    # One SMDP row per visited state: offsets 0..2, tau - i steps to s_{t+tau}, discounted suffix sums of -1.
    assert smdp.batch_size == (BUDGET,)
    assert smdp["option"].tolist() == [1, 1, 1]
    assert smdp["segment_offset"].tolist() == [0, 1, 2]
    assert smdp["steps_to_next_obs"].squeeze(-1).tolist() == [3, 2, 1]
    expected = torch.tensor([-(1 + GAMMA + GAMMA**2), -(1 + GAMMA), -1.0])
    torch.testing.assert_close(smdp["next", "reward"].squeeze(-1), expected)
    end = prim["next", "observation"][0, -1]
    torch.testing.assert_close(smdp["next", "observation"], end.expand(BUDGET, -1))
    torch.testing.assert_close(smdp["observation"], prim["observation"][0])
    assert smdp["timed_out"].all() and not smdp["success"].any()
    assert smdp["in_initiation"].tolist() == options[1].initiation(prim["observation"][0]).tolist()
    # The initiation masks written with each step are I_o of that step's state.
    torch.testing.assert_close(prim["initiation"][0], options.initiation_mask(prim["observation"][0]))
    # The next decision comes from a fresh choice: the next batch starts a new execution of o1.
    nxt = collector.rollout_batch()["primitive"]
    assert nxt["option_steps"].tolist() == [[0, 1, 2]]


def test_global_option_runs_one_step():
    env, options, policy = _setup(prefer_option=False)
    collector = OptionCollector(env, options, policy, frames_per_batch=4, gamma=GAMMA, explore=False)
    batch = collector.rollout_batch()
    prim, smdp = batch["primitive"], batch["smdp"]
    assert prim["option"].tolist() == [[0, 0, 0, 0]]
    assert prim["next", "option_end"].all()  # T = 1
    assert smdp.batch_size == (4,) and smdp["steps_to_next_obs"].squeeze(-1).tolist() == [1, 1, 1, 1]
    torch.testing.assert_close(smdp["next", "reward"], prim["next", "reward"][0])


def test_initiation_period_options_are_forced_when_admissible():
    """While exploring, an option in its initiation period runs whenever it is admissible, whatever pi_O says."""
    env, options, policy = _setup(phase=OptionPhase.INITIATION_PERIOD, prefer_option=False)
    policy.egreedy.eps.fill_(0.0)
    collector = OptionCollector(env, options, policy, frames_per_batch=BUDGET, gamma=GAMMA,
                                noise=GaussianNoise(0.0, 0.0, 1))
    assert collector.rollout_batch()["primitive"]["option"].tolist() == [[1, 1, 1]]
    greedy = OptionCollector(env, options, policy, frames_per_batch=BUDGET, gamma=GAMMA, explore=False)
    assert greedy.rollout_batch()["primitive"]["option"].tolist() == [[0, 0, 0]]


@pytest.mark.parametrize("sigma", [0.0, 0.5])
def test_noise_only_while_exploring(sigma):
    env, options, policy = _setup()
    policy.egreedy.eps.fill_(0.0)
    noisy = OptionCollector(env, options, policy, frames_per_batch=1, noise=GaussianNoise(sigma, sigma, 1))
    obs = noisy.current_observation.clone()
    action = noisy.rollout_batch()["primitive"]["action"][0, 0]
    clean = options[1].actor.module(obs)[0].clamp(-1, 1)
    assert torch.allclose(action, clean) == (sigma == 0.0)


def test_a_batch_of_envs_runs_one_option_per_env():
    """SerialEnv of 2: with epsilon 1 each env draws its own option (global or o1) at each decision; every env's
    steps form consistent executions, the envs differ at some step, and the SMDP rows add up per env."""
    from torchrl.envs import SerialEnv

    _, options, policy = _setup()
    policy.egreedy.eps.fill_(1.0)  # uniform over admissible options at each decision
    policy.step_exploration = lambda n: None  # keep epsilon at 1 (no annealing)
    env = SerialEnv(2, lambda: make_env("point_maze", seed=0, layout=CORRIDOR, cell_size=1.0, max_episode_steps=50))
    torch.manual_seed(3)
    collector = OptionCollector(env, options, policy, frames_per_batch=12, gamma=GAMMA,
                                noise=GaussianNoise(0.0, 0.0, 1))
    batch = collector.rollout_batch()
    prim, smdp = batch["primitive"], batch["smdp"]
    assert prim.batch_size == (2, 12)
    option, steps, end = prim["option"], prim["option_steps"], prim["next", "option_end"]
    assert bool((option[0] != option[1]).any())  # the two envs ran different options at some step
    for e in range(2):
        for t in range(12):
            if t == 0 or bool(end[e, t - 1]):
                assert int(steps[e, t]) == 0  # a new execution starts after each end
            else:
                assert int(option[e, t]) == int(option[e, t - 1]) and int(steps[e, t]) == int(steps[e, t - 1]) + 1
            if int(option[e, t]) == 0:
                assert bool(end[e, t])  # the global option lasts one step
            elif int(steps[e, t]) == BUDGET - 1:
                assert bool(end[e, t])
        # Each env's transitions chain on its own.
        torch.testing.assert_close(prim["observation"][e, 1:], prim["next", "observation"][e, :-1])
    # One SMDP row per step of every finished execution.
    finished = sum(int(steps[e, t]) + 1 for e in range(2) for t in range(12) if bool(end[e, t]))
    assert smdp.batch_size == (finished,)


def _run(flat: bool, phase: OptionPhase, explore: bool, frames: int, steps: int, seed: int, chain: bool = False):
    env, options, policy = _setup(phase=phase, chain=chain)
    if flat:  # the global option alone, no policy over options (the flat baselines)
        options, policy = OptionSet(options.global_option, option_kwargs={"time_budget": BUDGET}), None
    else:
        policy.egreedy.eps.fill_(0.5)  # both greedy and random choices
    torch.manual_seed(seed)
    collector = OptionCollector(env, options, policy, frames_per_batch=frames, gamma=GAMMA, explore=explore,
                                noise=GaussianNoise(0.5, 0.1, 50))
    out = [collector.rollout_batch() for _ in range(steps // frames)]
    evaluated = [collector.step_envs(auto_reset=False)[0] for _ in range(3)]
    return out, evaluated, collector, torch.get_rng_state()


@pytest.mark.parametrize(("flat", "phase", "chain"), [(True, OptionPhase.DONE, False),
                                                      (False, OptionPhase.DONE, False),
                                                      (False, OptionPhase.INITIATION_PERIOD, False),
                                                      (False, OptionPhase.DONE, True),
                                                      (False, OptionPhase.INITIATION_PERIOD, True)])
@pytest.mark.parametrize("explore", [True, False])
def test_batches_of_one_frame_and_of_four_hold_the_same_steps(flat, phase, chain, explore):
    """Batching changes nothing but the layout: 4-frame batches hold the steps of four 1-frame batches, with the same
    SMDP rows, random draws and state, across option ends, episode resets (50-step episodes) and steps without
    reset."""
    one, one_eval, one_col, one_rng = _run(flat, phase, explore, 1, 132, seed=5, chain=chain)
    four, four_eval, four_col, four_rng = _run(flat, phase, explore, 4, 132, seed=5, chain=chain)
    options = torch.cat([b["primitive"]["option"].reshape(-1) for b in one])
    assert flat or bool((options == 1).any())
    assert not (chain and explore) or bool((options == 2).any())  # o2 ran, its end read from o1's column
    assert bool((options == 0).any()) or not explore  # greedy, the policy always takes o1 (Q = 100)
    assert sum(int(b["primitive"]["next", "done"].sum()) for b in one) >= 2  # episodes ended and reset
    stacked = [torch.cat([b["primitive"] for b in one[i:i + 4]], 1) for i in range(0, len(one), 4)]
    for a, b in zip(stacked, [b["primitive"] for b in four]):
        assert a.batch_size == b.batch_size and set(a.keys(True, True)) == set(b.keys(True, True))
        for key in a.keys(True, True):
            assert torch.equal(a.get(key), b.get(key)), key
    smdp_one = torch.cat([b["smdp"] for b in one if b["smdp"].batch_size[0]]) if not flat else None
    smdp_four = torch.cat([b["smdp"] for b in four if b["smdp"].batch_size[0]]) if not flat else None
    if smdp_one is not None:
        for key in smdp_one.keys(True, True):
            assert torch.equal(smdp_one.get(key), smdp_four.get(key)), key
    for a, b in zip(one_eval, four_eval):
        for key in a.keys(True, True):
            assert torch.equal(a.get(key), b.get(key)), key
    assert torch.equal(one_col.noise.steps, four_col.noise.steps)
    assert one_col.frames == four_col.frames
    assert torch.equal(one_rng, four_rng)  # the same random draws


@pytest.mark.parametrize("frames", [1, 7])
def test_reset_options_reach_the_automatic_resets(frames):
    """Reset options written with set_reset_options (uniform starts) reach every automatic reset."""
    env, options, policy = _setup(chain=True)
    policy.egreedy.eps.fill_(0.5)
    torch.manual_seed(3)
    collector = OptionCollector(env, options, policy, frames_per_batch=frames, gamma=GAMMA,
                                noise=GaussianNoise(0.5, 0.1, 50))
    collector.set_reset_options(uniform_start=True)
    prim = [collector.rollout_batch()["primitive"] for _ in range(140 // frames)]
    done = torch.cat([p["next", "done"].reshape(-1) for p in prim])
    first = torch.cat([p["observation"].reshape(-1, p["observation"].shape[-1]) for p in prim])[1:][done[:-1]]
    assert len(first) >= 2  # episodes ended and were reset
    # uniform starts: the default start is the start cell's centre +- reset_noise (0.1) in each coordinate
    assert bool((first[:, :2].norm(dim=-1) > 0.2).all())


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("rows", [1, 3])
def test_noisy_action_equals_the_torch_formula(dtype, rows):
    """The executed action is clamp(a + sigma * randn_like(a), -1, 1) exactly (float32 or float64, any sigma, NaN
    kept), and the actor's output is left as it was. The reference is numpy's arithmetic in the action's dtype on the
    same draw (sigma in that dtype, then a product, a sum and the clamp, each rounded once)."""
    g = torch.Generator().manual_seed(3)
    for i in range(400):
        noise = GaussianNoise(sigma_init=float(torch.rand((), generator=g)) * 2, annealing_steps=10)
        a = (torch.randn(rows, 2, generator=g) * 1.5).to(dtype)
        if i % 40 == 0:
            a[0, 0] = float("nan")
        before = a.clone()
        torch.manual_seed(i)
        got = noise.perturb(0, a).clamp(-1.0, 1.0)
        torch.manual_seed(i)
        z = torch.randn_like(a).numpy()
        np_dtype = np.float32 if dtype == torch.float32 else np.float64
        x = z * np_dtype(noise.sigma_init) + a.numpy()
        expected = torch.from_numpy(np.minimum(np.maximum(x, -1.0), 1.0))
        assert got.dtype == dtype and got.shape == (rows, 2)
        assert torch.equal(got.nan_to_num(7.0), expected.nan_to_num(7.0))
        assert torch.equal(a.nan_to_num(7.0), before.nan_to_num(7.0))
        assert noise.steps.tolist() == [rows]


def test_executions_follow_replaced_sets_actors_budgets_and_refits():
    """Between batches the collector sees a replaced option set, a replaced actor, a changed time budget and (after
    invalidate_masks) a refitted classifier."""
    env, options, policy = _setup(chain=True)
    policy.egreedy.eps.fill_(0.5)
    other = copy.deepcopy(options)
    torch.manual_seed(11)
    collector = OptionCollector(env, options, policy, frames_per_batch=3, gamma=GAMMA,
                                noise=GaussianNoise(0.0, 0.0, 50))
    out = [collector.rollout_batch() for _ in range(12)]
    collector.option_set = other
    other[1].init_networks_from(other[2])  # an option's actor replaced
    with torch.no_grad():
        for p in other[1].actor.parameters():
            p.mul_(-1.0)
    other[1].time_budget = 2
    out += [collector.rollout_batch() for _ in range(12)]
    prim = [b["primitive"] for b in out]
    steps = torch.cat([p["option_steps"].reshape(-1) for p in prim[12:]])
    ran = torch.cat([p["option"].reshape(-1) for p in prim[12:]])
    assert bool((ran == 1).any()) and int(steps[ran == 1].max()) <= 1  # the new budget of 2 steps
    before = torch.cat([p["option_steps"].reshape(-1)[p["option"].reshape(-1) == 1] for p in prim[:12]])
    assert int(before.max()) == BUDGET - 1
    for p in prim[12:]:  # the replaced actor acted (no noise: its action exactly)
        rows = p["option"][0] == 1
        if rows.any():
            with torch.no_grad():
                expected = other[1].actor.module(p["observation"][0][rows]).clamp(-1, 1)
            torch.testing.assert_close(p["action"][0][rows], expected, atol=1e-6, rtol=0)
    box = torch.tensor([[2.0, 0.0], [2.2, 0.1], [1.8, -0.1], [2.1, -0.2]])
    other[2].initiation_classifier.fit_one_class(torch.cat([box, torch.zeros(4, 4)], -1))
    with pytest.raises(RuntimeError, match="refresh"):
        collector.rollout_batch()
    collector.invalidate_masks()
    nxt = collector.rollout_batch()["primitive"]
    assert torch.equal(nxt["next", "initiation"][0], other.initiation_mask(nxt["next", "observation"][0]))


def test_the_env_is_stepped_through_its_public_step():
    """Transforms and a replaced step method apply: the collector steps through step_and_maybe_reset."""
    from torchrl.envs import StepCounter, TransformedEnv

    env, options, policy = _setup()
    calls = []
    original = env._step
    env._step = lambda td: calls.append(1) or original(td)
    collector = OptionCollector(TransformedEnv(env, StepCounter(step_count_key="counted")), options, policy,
                                frames_per_batch=2, gamma=GAMMA)
    prim = collector.rollout_batch()["primitive"]
    assert len(calls) == 2 and prim["next", "counted"].reshape(-1).tolist() == [1, 2]
