"""DSCAgent.store: replay writes batched every ``agent.buffer_write_interval`` steps hold exactly what per-step
writes hold, sampling sees the staged steps, and a checkpoint includes them."""

from __future__ import annotations

import pytest
import torch
from conftest import tiny_config

from torchrl_dsc.agent import DSCAgent
from torchrl_dsc.checkpoint import agent_state
from torchrl_dsc.collectors import OptionCollector
from torchrl_dsc.envs import make_env


def _filled(interval: int, steps: int = 157):
    """Collect and store ``steps`` steps (episodes of 50 steps: resets included) without learning."""
    cfg = tiny_config(**{"agent.buffer_write_interval": interval})
    torch.manual_seed(0)
    env = make_env("point_maze", seed=0, layout=cfg.task.layout.replace("|", "\n"), cell_size=cfg.task.cell_size,
                   max_episode_steps=cfg.task.max_episode_steps)
    agent = DSCAgent(cfg, env.task_info)
    collector = OptionCollector(env, agent.option_set, agent.policy, frames_per_batch=1, noise=agent.noise)
    for _ in range(steps):
        agent.store(collector.rollout_batch())
    return agent


def _rows(buffer):
    return buffer[: len(buffer)].exclude("index")


@pytest.mark.parametrize("interval", [7, 64])
def test_batched_replay_writes_equal_per_step_writes(interval):
    every_step, batched = _filled(1), _filled(interval)
    staged = 157 % interval  # the last steps since a full stage was written
    assert len(batched.buffers[0].storage) == 157 - staged  # the last steps are staged for the next write
    assert batched.buffers[0].staged == staged
    assert len(batched.buffers[0]) == len(every_step.buffers[0]) == 157  # staged rows count (and are sampled)
    torch.manual_seed(1)
    from_batched = batched.buffers[0].sample()
    torch.manual_seed(1)
    from_every_step = every_step.buffers[0].sample()
    assert (from_batched == from_every_step).all()
    batched.write_buffers()
    assert len(batched.buffers[0].storage) == 157 and batched.buffers[0].staged == 0
    assert (_rows(batched.buffers[0]) == _rows(every_step.buffers[0])).all()
    assert len(batched.q_learner) == len(every_step.q_learner) > 0
    assert (_rows(batched.q_learner.buffer) == _rows(every_step.q_learner.buffer)).all()


def test_checkpoint_state_includes_staged_transitions():
    agent = _filled(64, steps=10)
    assert len(agent.buffers[0].storage) == 0  # every write is staged
    state = agent_state(agent, save_buffers=True)
    assert len(agent.buffers[0].storage) == 10
    assert state["buffers"]["0"]["size"] == 10


def test_store_stages_the_rows_route_to_options_gives():
    """DSCAgent.store stages each option's routed rows: every buffer then holds exactly what extending a plain
    TorchRL buffer with route_to_options' tensordicts at every step stores."""
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

    from torchrl_dsc.data import route_to_options

    torch.manual_seed(0)
    cfg = tiny_config(episodes=1)
    env = make_env(cfg.task.name, seed=0)
    agent = DSCAgent(cfg, env.task_info)
    collector = OptionCollector(env, agent.option_set, None, frames_per_batch=1, noise=agent.noise)
    plain = TensorDictReplayBuffer(storage=LazyTensorStorage(1000), batch_size=4)
    for _ in range(150):
        batch = collector.rollout_batch()
        agent.store(batch)
        plain.extend(route_to_options(batch["primitive"], agent.option_set)[0])
    buffer = agent.buffers[0]
    assert buffer.staged > 0  # some rows were still staged, not yet written to TorchRL's storage
    buffer.flush()
    stored, expected = buffer[:], plain[:]
    assert set(stored.keys(True, True)) == set(expected.keys(True, True))
    for key in expected.keys(True, True):
        assert torch.equal(stored.get(key), expected.get(key)), key
