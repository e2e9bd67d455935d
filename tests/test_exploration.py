"""Exploration presets and the warm start of a new option's replay buffer (issue 22)."""

from __future__ import annotations

import torch
from conftest import tiny_config

from torchrl_dsc.agent import DSCAgent
from torchrl_dsc.collectors import OptionCollector
from torchrl_dsc.collectors.option_collector import OUNoise
from torchrl_dsc.data.routing import relabel_for_option
from torchrl_dsc.envs import make_env


def test_ou_noise_follows_the_original_process_and_schedule():
    noise = OUNoise(1.0, 0.0, annealing_steps=1000, ou_sigma=0.2, ou_theta=0.15, ou_dt=0.01)
    a = torch.full((1, 2), 0.25)
    torch.manual_seed(3)
    got = [noise.perturb(0, a) for _ in range(5)]
    torch.manual_seed(3)
    x = torch.zeros(1, 2, dtype=torch.float64)
    for t in range(5):
        x = x - 0.15 * x * 0.01 + 0.2 * 0.01**0.5 * torch.randn(1, 2, dtype=torch.float64)
        eps = 1.0 - t / 1000  # eps before this step's decay
        torch.testing.assert_close(got[t], a + (eps * x).float())
    assert noise.sigma(0) == 1.0 - 5 / 1000
    restored = OUNoise(1.0, 0.0, annealing_steps=1000)
    restored.load_state_dict(noise.state_dict())
    torch.manual_seed(4)
    nxt = noise.perturb(0, a)
    torch.manual_seed(4)
    assert torch.equal(restored.perturb(0, a), nxt)


def test_exploration_original_preset_acts_with_ou_noise():
    cfg = tiny_config(**{"agent.noise_type": "ou", "agent.noise_sigma_end": 0.0, "agent.critic_weight_decay": 0.01})
    env = make_env("point_maze", seed=0, layout=cfg.task.layout.replace("|", "\n"), cell_size=cfg.task.cell_size,
                   max_episode_steps=cfg.task.max_episode_steps)
    agent = DSCAgent(cfg, env.task_info)
    assert isinstance(agent.noise, OUNoise)
    collector = OptionCollector(env, agent.option_set, agent.policy, frames_per_batch=1, noise=agent.noise)
    batch = collector.rollout_batch()
    action = batch.get("primitive").get("action")
    assert action.shape[-1] == 2 and bool((action.abs() <= 1).all())
    assert agent.noise.state_dict()["ou_state"][0].shape == (1, 2)


def test_warm_start_copies_the_global_transitions_inside_the_new_set():
    cfg = tiny_config(**{"options.warm_start_buffer": True})
    env = make_env("point_maze", seed=0, layout=cfg.task.layout.replace("|", "\n"), cell_size=cfg.task.cell_size,
                   max_episode_steps=cfg.task.max_episode_steps)
    torch.manual_seed(0)
    agent = DSCAgent(cfg, env.task_info)
    collector = OptionCollector(env, agent.option_set, agent.policy, frames_per_batch=1, noise=agent.noise)
    for _ in range(120):
        agent.store(collector.rollout_batch())
    source = agent.buffers[0]
    rows = source[: len(source)]
    option = agent.option_set.pending[0]
    option.initiation_classifier.fit_one_class(rows.get("observation")[:40])
    option.init_networks_from(agent.option_set.global_option)  # as the chainer's gestation end does
    agent.option_set.add(option)
    agent.join(option)
    inside = option.initiation(rows.get("observation"))
    assert 0 < int(inside.sum()) < len(rows)
    target = agent.buffers[option.index]
    assert len(target) == int(inside.sum())
    expected = relabel_for_option(rows[inside], option)
    got = target[: len(target)]
    for key in ("observation", "action", ("next", "observation"), ("next", "reward"), ("next", "terminated")):
        assert torch.equal(got.get(key), expected.get(key)), key
    off = tiny_config()
    agent_off = DSCAgent(off, env.task_info)
    assert not off.options.warm_start_buffer and len(agent_off.buffers[0]) == 0
