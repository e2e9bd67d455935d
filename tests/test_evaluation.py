"""Test rollouts: the dead-lock rule (torchrl_dsc.evaluation) and exploration noise of new options."""

from __future__ import annotations

import torch

from torchrl_dsc.collectors.option_collector import GaussianNoise
from torchrl_dsc.envs import make_env
from torchrl_dsc.evaluation import rollout_episode
from torchrl_dsc.modules import Option, OptionPhase, OptionSet, PolicyOverOptions


def _flat_set(env, forward: float):
    """A flat option set whose global actor always outputs (forward, 0)."""
    info = env.task_info
    g = Option(0, obs_dim=info.obs_dim, action_dim=info.action_dim, goal_test=info.goal_test,
               classifier_indices=info.classifier_indices, is_global=True, hidden=(8,))
    last = [m for m in g.actor.modules() if isinstance(m, torch.nn.Linear)][-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.copy_(torch.tensor([forward, 0.0]))
    return OptionSet(g)


def test_a_stalled_rollout_ends_as_a_failure_charged_to_the_horizon():
    env = make_env("point_maze", seed=0, max_episode_steps=400)
    # zero action: the point never moves; the rollout stalls from its first step
    out = rollout_episode(env, _flat_set(env, 0.0), None, start_index=0, stall_steps=30)
    assert not out.success and out.steps == 30
    assert out.stalled_steps == 400
    assert out.episode_return == -400.0  # what the full rollout would have collected
    full = rollout_episode(env, _flat_set(env, 0.0), None, start_index=0, stall_steps=0)
    assert full.steps == 400 and full.stalled_steps == 0 and full.episode_return == out.episode_return


def test_a_moving_rollout_is_not_a_dead_lock():
    env = make_env("point_maze", seed=0, max_episode_steps=200)
    # full speed forward: the point runs into the wall after a few steps, then stays (blocked)
    out = rollout_episode(env, _flat_set(env, 0.9), None, start_index=0, stall_steps=20)
    assert not out.success
    moved = int((abs(out.observations[1:, 0] - out.observations[:-1, 0]) > 0).sum())
    assert moved >= 1
    assert out.stalled_steps == 200 - (out.steps - 20)  # the stall began 20 steps before the end


def _zero_actor(option: Option) -> None:
    last = [m for m in option.actor.modules() if isinstance(m, torch.nn.Linear)][-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.zero_()


def _two_options(env, global_forward: float, option_moves: bool, prefer_option: bool):
    """The global option (actor output (global_forward, 0)) and one learned option admissible around the start,
    whose actor outputs (0.9, 0) or nothing; the policy over options prefers one of them everywhere."""
    option_set = _flat_set(env, global_forward)
    start = env.reset().get("observation")
    option = option_set.create_child(None, time_budget=30)
    near = start.expand(64, -1).clone()
    near[:, :2] += 0.3 * torch.randn(64, 2, generator=torch.Generator().manual_seed(0))
    option.add_examples(positives=near)
    option.initiation_classifier.fit_one_class(option.positive_states)
    option.init_networks_from(option_set.global_option)
    _zero_actor(option)
    if option_moves:
        last = [m for m in option.actor.modules() if isinstance(m, torch.nn.Linear)][-1]
        with torch.no_grad():
            last.bias.copy_(torch.tensor([0.9, 0.0]))
    option_set.add(option)
    option.phase = OptionPhase.DONE
    policy = PolicyOverOptions(env.task_info.obs_dim, n_options=1, hidden=(8,))
    policy.add_option(1e6 if prefer_option else -1e6)
    return option_set, policy


def test_a_stalled_learned_option_runs_to_its_time_out_before_a_dead_lock():
    env = make_env("point_maze", seed=0, max_episode_steps=400)
    # a learned option that does not move, chosen wherever admissible: it stalls until its time-out (30 steps)
    option_set, policy = _two_options(env, 0.9, option_moves=False, prefer_option=True)
    out = rollout_episode(env, option_set, policy, start_index=0, stall_steps=20, no_repeat=False)
    # not cut at 20 steps inside the option: the dead-lock is the same choice again at the time-out
    assert out.options[:30].tolist() == [1] * 30 and out.steps == 31
    assert not out.success and out.stalled_steps == 400 and out.episode_return == -400.0


def test_no_repeat_tries_another_option_inside_a_stall():
    env = make_env("point_maze", seed=0, max_episode_steps=400)
    # the preferred global option does not move; the learned option would
    option_set, policy = _two_options(env, 0.0, option_moves=True, prefer_option=False)
    stuck = rollout_episode(env, option_set, policy, start_index=0, stall_steps=20, no_repeat=False)
    assert set(stuck.options.tolist()) == {0} and stuck.steps == 20 and stuck.stalled_steps == 400
    out = rollout_episode(env, option_set, policy, start_index=0, stall_steps=20, no_repeat=True)
    assert out.options[:2].tolist() == [0, 1]  # the second choice at the same position is the other option
    assert abs(out.observations[-1, 0] - out.observations[0, 0]) > 0.1


def test_a_new_option_starts_at_the_global_sigma():
    noise = GaussianNoise(1.0, 0.1, annealing_steps=1000)
    noise.step(0, 600)
    noise.start_option(3)
    assert noise.sigma(3) == noise.sigma(0) == 1.0 - 0.9 * 0.6
    noise.step(3, 100)  # options anneal at twice the global rate
    assert abs(noise.sigma(3) - (0.46 - 0.18)) < 1e-12
    noise.step(3, 10_000)
    assert noise.sigma(3) == 0.1
    restored = GaussianNoise(1.0, 0.1, annealing_steps=1000)
    restored.load_state_dict(noise.state_dict())
    assert restored.sigma(3) == noise.sigma(3) and restored.sigma(0) == noise.sigma(0)
    old = {"steps": noise.state_dict()["steps"]}  # a checkpoint from before: options start at sigma_init
    restored.load_state_dict(old)
    assert restored.sigma(2) == 1.0
