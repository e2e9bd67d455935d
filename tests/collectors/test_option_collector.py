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


def _run(one_env: bool, flat: bool, phase: OptionPhase, explore: bool, frames: int, batches: int, seed: int,
         chain: bool = False):
    env, options, policy = _setup(phase=phase, chain=chain)
    if flat:  # the global option alone, no policy over options (the flat baselines)
        options, policy = OptionSet(options.global_option, option_kwargs={"time_budget": BUDGET}), None
    else:
        policy.egreedy.eps.fill_(0.5)  # both greedy and random choices
    torch.manual_seed(seed)
    collector = OptionCollector(env, options, policy, frames_per_batch=frames, gamma=GAMMA, explore=explore,
                                noise=GaussianNoise(0.5, 0.1, 50))
    collector._one_env = one_env
    out = [collector.rollout_batch() for _ in range(batches)]
    evaluated = [collector._step(reset=False)[0] for _ in range(3)]
    return out, evaluated, collector, torch.get_rng_state()


@pytest.mark.parametrize(("flat", "phase", "chain"), [(True, OptionPhase.DONE, False),
                                                      (False, OptionPhase.DONE, False),
                                                      (False, OptionPhase.INITIATION_PERIOD, False),
                                                      (False, OptionPhase.DONE, True),
                                                      (False, OptionPhase.INITIATION_PERIOD, True)])
@pytest.mark.parametrize("frames", [1, 4])
@pytest.mark.parametrize("explore", [True, False])
def test_single_env_fast_path_equals_the_general_path(flat, phase, chain, frames, explore):
    """The one-env path (Python scalars, direct layer calls, the choice on numpy values; with more than one frame
    a batch's masks computed at once and a parent's column alone) yields exactly the general path's batches, SMDP
    rows, random draws and state, across option ends, episode resets (50-step episodes) and steps without reset."""
    batches = 130 // frames
    fast, fast_eval, fast_col, fast_rng = _run(True, flat, phase, explore, frames, batches, seed=5, chain=chain)
    slow, slow_eval, slow_col, slow_rng = _run(False, flat, phase, explore, frames, batches, seed=5, chain=chain)
    options = torch.cat([b["primitive"]["option"].reshape(-1) for b in fast])
    assert flat or bool((options == 1).any())
    assert not (chain and explore) or bool((options == 2).any())  # o2 ran, its end read from o1's column
    assert bool((options == 0).any()) or not explore  # greedy, the policy always takes o1 (Q = 100)
    assert sum(int(b["primitive"]["next", "done"].sum()) for b in fast) >= 2  # episodes ended and reset
    for a, b in zip(fast + fast_eval, slow + slow_eval):
        assert set(a.keys(True, True)) == set(b.keys(True, True))
        assert a.batch_size == b.batch_size
        for key in a.keys(True, True):
            assert a.get(key).dtype == b.get(key).dtype, key
            assert torch.equal(a.get(key), b.get(key)), key
    assert torch.equal(fast_col.noise.steps, slow_col.noise.steps)
    assert fast_col.frames == slow_col.frames
    assert torch.equal(fast_rng, slow_rng)  # the same random draws


@pytest.mark.parametrize("frames", [1, 7])
@pytest.mark.parametrize("chain", [False, True])
def test_direct_taskenv_stepping_equals_step_and_maybe_reset(frames, chain):
    """A single TaskEnv is stepped through its _advance / _reset, not step_and_maybe_reset: the same batches, random
    draws and starts, with reset options (uniform starts) reaching the automatic resets as they do through the env's
    maybe_reset, and the same batches as the general path."""
    def run(direct: bool, one_env: bool):
        env, options, policy = _setup(chain=chain)
        policy.egreedy.eps.fill_(0.5)
        torch.manual_seed(3)
        collector = OptionCollector(env, options, policy, frames_per_batch=frames, gamma=GAMMA,
                                    noise=GaussianNoise(0.5, 0.1, 50))
        collector._allow_direct, collector._one_env = direct, one_env
        collector.set_reset_options(uniform_start=True)
        out = [collector.rollout_batch() for _ in range(140 // frames)]
        return out, collector.current_observation.clone(), torch.get_rng_state()

    direct, direct_obs, direct_rng = run(True, True)
    assert sum(int(b["primitive"]["next", "done"].sum()) for b in direct) >= 2
    for other in (run(False, True), run(False, False)):
        batches, obs, rng = other
        for a, b in zip(direct, batches):
            assert a.batch_size == b.batch_size
            assert set(a.keys(True, True)) == set(b.keys(True, True))
            for key in a.keys(True, True):
                assert a.get(key).dtype == b.get(key).dtype, key
                assert torch.equal(a.get(key), b.get(key)), key
        assert torch.equal(direct_obs, obs)
        assert torch.equal(direct_rng, rng)
    prim = [b["primitive"] for b in direct]
    done = torch.cat([p["next", "done"].reshape(-1) for p in prim])
    first = torch.cat([p["observation"].reshape(-1, p["observation"].shape[-1]) for p in prim])[1:][done[:-1]]
    assert len(first) >= 2  # episodes ended and were reset
    # uniform starts: the default start is the start cell's centre +- reset_noise (0.1) in each coordinate
    assert bool((first[:, :2].norm(dim=-1) > 0.2).all())


def test_fast_actor_calls_give_the_modules_numbers():
    from torchrl_dsc.collectors.option_collector import _layers_fn
    from torchrl_dsc.modules.networks import make_ddpg_actor

    actor = make_ddpg_actor(6, 2, (400, 300))
    obs = torch.randn(3, 6)
    fn = _layers_fn(actor, "observation")
    assert fn is not None
    with torch.no_grad():
        assert torch.equal(fn(obs), actor.module(obs))
    hook = actor.module.register_forward_hook(lambda module, args, out: torch.full_like(out, 0.5))
    with torch.no_grad():
        assert torch.equal(fn(obs), torch.full((3, 2), 0.5))  # a hook added after: the modules run, with it
    assert _layers_fn(actor, "observation") is None  # hooks at construction: the module itself runs
    hook.remove()
    with torch.no_grad():
        assert torch.equal(fn(obs), actor.module(obs))
    # a parametrized weight (registered after, or before) is not in the Linear's parameter dict: the modules run
    from torch.nn.utils import parametrize

    class Half(torch.nn.Module):
        def forward(self, w):
            return w * 0.5

    parametrize.register_parametrization(actor.module[0][2], "weight", Half())
    with torch.no_grad():
        assert torch.equal(fn(obs), actor.module(obs))
    assert _layers_fn(actor, "observation") is None


def test_gaussian_noise_loads_a_pickle_of_its_tensor_steps():
    import pickle

    old = object.__new__(GaussianNoise)
    old.__dict__.update(sigma_init=1.0, sigma_end=0.1, annealing_steps=100, steps=torch.tensor([7, 3]))
    noise = pickle.loads(pickle.dumps(old))
    assert noise.steps.tolist() == [7, 3]
    assert noise.sigma(0) == pytest.approx(1.0 + 0.07 * (0.1 - 1.0))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("rows", [1, 3])
def test_noisy_action_equals_the_torch_formula(dtype, rows):
    """The executed action is clamp(a + sigma * randn_like(a), -1, 1) exactly (float32 or float64, any sigma, NaN
    kept), on obs's dtype, and the actor's output is left as it was. The reference is numpy's arithmetic in the
    action's dtype on the same draw (sigma in that dtype, then a product, a sum and the clamp, each rounded once)."""
    env, options, _ = _setup()
    col = OptionCollector(env, options, None, frames_per_batch=1, noise=GaussianNoise(annealing_steps=10))
    g = torch.Generator().manual_seed(3)
    for i in range(400):
        col.noise = GaussianNoise(sigma_init=float(torch.rand((), generator=g)) * 2, annealing_steps=10)
        a = (torch.randn(rows, 2, generator=g) * 1.5).to(dtype)
        if i % 40 == 0:
            a[0, 0] = float("nan")
        before = a.clone()
        torch.manual_seed(i)
        got = col._noisy_action(0, a, torch.zeros(rows, 6))
        torch.manual_seed(i)
        z = torch.randn_like(a).numpy()
        np_dtype = np.float32 if dtype == torch.float32 else np.float64
        x = z * np_dtype(col.noise.sigma_init) + a.numpy()
        expected = torch.from_numpy(np.minimum(np.maximum(x, -1.0), 1.0)).float()
        assert got.dtype == torch.float32 and got.shape == (rows, 2)
        assert torch.equal(got.nan_to_num(7.0), expected.nan_to_num(7.0))
        assert torch.equal(a.nan_to_num(7.0), before.nan_to_num(7.0))
        assert col.noise.steps.tolist() == [rows]
    col.explore = False
    a = torch.tensor([[1.5, -0.25]] * rows, dtype=dtype)
    assert col._noisy_action(0, a, torch.zeros(rows, 6)).tolist() == [[1.0, -0.25]] * rows
    assert a.tolist() == [[1.5, -0.25]] * rows


def test_one_env_lookups_follow_replaced_sets_actors_and_budgets():
    """What an execution reads is looked up once while nothing changes; between batches the collector must see a
    replaced option set, a replaced actor, a changed time budget and a refitted classifier, as the general path
    does (frames per batch 1 and 3)."""
    def run(one_env: bool, frames: int):
        env, options, policy = _setup(chain=True)
        policy.egreedy.eps.fill_(0.5)
        other = copy.deepcopy(options)  # (made first: nothing but the swap itself changes below)
        with torch.no_grad():
            for option in other:
                for p in option.actor.parameters():
                    p.add_(0.5)
        torch.manual_seed(11)
        collector = OptionCollector(env, options, policy, frames_per_batch=frames, gamma=GAMMA,
                                    noise=GaussianNoise(0.5, 0.1, 50))
        collector._one_env = one_env
        out = [collector.rollout_batch() for _ in range(12)]
        collector.option_set = other  # the same number of options, other actors
        out += [collector.rollout_batch() for _ in range(12)]
        other[1].init_networks_from(other[2])  # an option's actor replaced (by one with other weights)
        with torch.no_grad():
            for p in other[1].actor.parameters():
                p.mul_(-1.0)
        other[1].time_budget = 2
        out += [collector.rollout_batch() for _ in range(12)]
        box = torch.tensor([[2.0, 0.0], [2.2, 0.1], [1.8, -0.1], [2.1, -0.2]])
        other[2].initiation_classifier.fit_one_class(torch.cat([box, torch.zeros(4, 4)], -1))
        collector.invalidate_masks()
        out += [collector.rollout_batch() for _ in range(12)]
        return out, torch.get_rng_state()

    for frames in (1, 3):
        fast, fast_rng = run(True, frames)
        slow, slow_rng = run(False, frames)
        for a, b in zip(fast, slow):
            for key in a.keys(True, True):
                assert torch.equal(a.get(key), b.get(key)), (frames, key)
        assert torch.equal(fast_rng, slow_rng)
        steps = torch.cat([b["primitive"]["option_steps"].reshape(-1) for b in fast[24:36]])
        options = torch.cat([b["primitive"]["option"].reshape(-1) for b in fast[24:36]])
        assert bool((options == 1).any()) and int(steps[options == 1].max()) <= 1  # the new budget of 2 steps
        before = torch.cat([b["primitive"]["option_steps"].reshape(-1)[b["primitive"]["option"].reshape(-1) == 1]
                            for b in fast[:24]])
        assert int(before.max()) == BUDGET - 1


def test_batched_envs_act_in_one_stacked_call():
    """With ``actor_stack`` (the options' actors as one StackedDDPG), a batch of envs running different options acts
    in one batched call: the same actions (to float rounding) and executions as one actor call per option."""
    from torchrl.envs import SerialEnv

    from torchrl_dsc.objectives import StackedDDPG

    _, options, policy = _setup()
    stack = StackedDDPG([o.actor for o in options], [o.critic for o in options])  # rebinds the modules to the stack
    policy.egreedy.eps.fill_(1.0)  # uniform over admissible options at each decision
    policy.step_exploration = lambda n: None

    def run(actor_stack, sigma):
        env = SerialEnv(3, lambda: make_env("point_maze", seed=0, layout=CORRIDOR, cell_size=1.0, max_episode_steps=50))
        torch.manual_seed(4)
        collector = OptionCollector(env, options, policy, frames_per_batch=10, gamma=GAMMA,
                                    noise=GaussianNoise(sigma, sigma, 1), actor_stack=actor_stack)
        calls = []
        if actor_stack is not None:
            act = actor_stack.act
            def counted(obs, option):
                if isinstance(option, torch.Tensor):  # (a single option present recurses with an int)
                    calls.append(option.tolist())
                return act(obs, option)

            actor_stack.act = counted
        batch = collector.rollout_batch()["primitive"]
        if actor_stack is not None:
            del actor_stack.act
        return batch, collector, calls

    looped, _, _ = run(None, 0.0)
    stacked, _, calls = run(stack, 0.0)
    assert len(calls) == 10 and any(len(set(c)) > 1 for c in calls)  # one call a step, mixing options
    assert torch.equal(stacked["option"], looped["option"])
    torch.testing.assert_close(stacked["action"], looped["action"], atol=1e-6, rtol=0)
    noisy, collector, _ = run(stack, 0.3)
    assert not torch.allclose(noisy["action"].clamp(-0.99, 0.99), looped["action"].clamp(-0.99, 0.99))
    assert int(collector.noise.steps.sum()) == 30  # every env's step counted once, per its option
    with pytest.raises(TypeError, match="actor_stack"):
        OptionCollector(make_env("point_maze", seed=0), options, policy, frames_per_batch=1, actor_stack=object())


@pytest.mark.parametrize("kind", ["callable", "subclass"])
def test_one_env_path_calls_other_goal_tests_on_the_tensor(kind):
    """GoalTest.hit is GoalTest's own Euclidean test: any other goal test (a plain callable with ``distance``, or a
    subclass measuring distance otherwise) is called on the tensor, and the fast path still equals the general one."""
    from torchrl_dsc.envs.base import GoalTest

    def run(one_env):
        env, options, policy = _setup()
        base = options.global_option.goal_test
        if kind == "callable":
            class Goal:
                def __call__(self, obs):
                    return base(obs)

                def distance(self, obs):
                    return base.distance(obs)
            goal = Goal()
        else:
            class L1Goal(GoalTest):  # a diamond around the start: hit() would test the disc around it
                def distance(self, obs):
                    return (obs[..., list(self.indices)] - torch.tensor(self.center, dtype=obs.dtype)).abs().sum(-1)
            goal = L1Goal(base.indices, (0.0, 0.0), 1.0)
        for option in options:
            option.goal_test = goal
        if kind == "callable":  # a flat agent: the global option alone
            options, policy = OptionSet(options.global_option, option_kwargs={"time_budget": BUDGET}), None
        torch.manual_seed(2)
        collector = OptionCollector(env, options, policy, frames_per_batch=1, gamma=GAMMA,
                                    noise=GaussianNoise(0.5, 0.1, 50))
        collector._one_env = one_env
        return [collector.rollout_batch() for _ in range(60)]

    fast, slow = run(True), run(False)
    for a, b in zip(fast, slow):
        for key in a.keys(True, True):
            assert torch.equal(a.get(key), b.get(key)), key
    if kind == "subclass":  # some state lay inside the disc but outside the diamond
        xy = torch.cat([b["primitive"]["next", "observation"][0, :, :2] for b in fast])
        assert bool(((xy.norm(dim=-1) <= 1.0) & (xy.abs().sum(-1) > 1.0)).any())


def test_noise_sigma_and_step_equals_sigma_then_step():
    """The collector's one call per step gives sigma(option) then step(option, n), over the annealing and for new
    options; a subclass overriding sigma is still called through it."""
    a, b = GaussianNoise(1.0, 0.1, 10), GaussianNoise(1.0, 0.1, 10)
    for option, n in [(0, 1), (2, 1), (0, 3), (5, 2)] * 6:
        expected = a.sigma(option)
        a.step(option, n)
        assert b._sigma_and_step(option, n) == expected
    assert torch.equal(a.steps, b.steps)

    class Constant(GaussianNoise):
        def sigma(self, option):
            return 0.25

    c = Constant(1.0, 0.1, 10)
    assert c._sigma_and_step(1, 4) == 0.25 and c.steps.tolist() == [0, 4]
    d = GaussianNoise(1.0, 0.1, 10)
    d.sigma = lambda option: 0.5  # on the object itself
    assert d._sigma_and_step(0, 1) == 0.5 and d.steps.tolist() == [1]


def test_direct_stepping_only_for_a_plain_taskenv():
    """The collector steps a TaskEnv directly only while nothing it would skip is in play: a subclass, type checks,
    a method replaced on the env object, a post-step hook or a transform send it through the public API."""
    from torchrl.envs import StepCounter, TransformedEnv

    from torchrl_dsc.collectors.option_collector import _steps_directly
    from torchrl_dsc.envs import TaskEnv

    env = _setup()[0]
    assert type(env) is TaskEnv and _steps_directly(env)
    assert not _steps_directly(TransformedEnv(env, StepCounter()))

    class Sub(TaskEnv):
        pass

    assert not _steps_directly(Sub(env.core))
    env.run_type_checks = True
    assert not _steps_directly(env)
    env.run_type_checks = False
    original = env._step
    calls = []
    env._step = lambda td: calls.append(1) or original(td)
    assert not _steps_directly(env)
    env, options, policy = _setup()
    collector = OptionCollector(env, options, policy, frames_per_batch=2, gamma=GAMMA)
    collector.rollout_batch()
    assert collector._direct
    original = env._step
    env._step = lambda td: calls.append(1) or original(td)  # patched after the collector was built: seen
    collector.rollout_batch()
    assert not collector._direct and len(calls) == 2
