"""The whole DSC loop on the tiny corridor: options are created, chained towards the start, and the agent then
reaches the goal from the start with exploration off."""

import csv

import torch
from conftest import tiny_config

from torchrl_dsc.evaluation import rollout_episode
from torchrl_dsc.modules import OptionPhase
from torchrl_dsc.trainer import Trainer


def test_dsc_learns_a_chain_on_the_corridor(tmp_path):
    torch.set_num_threads(1)
    # One fixed seed (the RNG stream changes with the code). With seed 0 the goal option alone covered the start
    # (a legal end of chaining, but no chain to check); seed 1 chains two options.
    trainer = Trainer(tiny_config(episodes=45, seed=1), tmp_path)
    summary = trainer.train()
    options = trainer.agent.option_set
    events = trainer.agent.chainer.events

    # Options were created, and each later one targets the previous one's initiation set.
    assert summary["options"] >= 2, events
    assert options[1].parent is None  # the goal option targets the task goal
    assert options[2].parent is options[1]
    assert options[1].phase == OptionPhase.DONE
    # Chained towards the start: the second option's positives lie further from the goal (x = 4) than the first's.
    x1 = options[1].positive_states[:, 0].mean()
    x2 = options[2].positive_states[:, 0].mean()
    assert x2 < x1, (float(x1), float(x2))
    # The goal option's initiation set holds most of the states it was fitted on, and not the start.
    positives = options[1].positive_states
    assert float(options[1].initiation(positives).float().mean()) >= 0.5
    start = torch.tensor([[0.0, 0.0, 0, 0, 0, 0]])
    assert not bool(options[1].initiation(start))

    # After the chain formed, test rollouts (exploration off, nothing learning) reach the goal from the start.
    with open(tmp_path / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 45  # one row per episode
    after_chain = [r for r in rows if int(r["options/count"]) >= 2]
    assert after_chain and max(float(r["eval/success"]) for r in after_chain) == 1.0
    result = rollout_episode(trainer.eval_env, options, trainer.agent.policy, start_index=0)
    assert result.steps <= 50 and len(result.options) == result.steps


def test_dsc_with_td3_options_learn_on_stacked_td3(tmp_path):
    """agent.algorithm=td3 in the DSC loop: every option that joins gets a StackedTD3 row copied from the global
    option (twin critic included) and learns there."""
    from torchrl_dsc.objectives.stacked import StackedTD3

    torch.set_num_threads(1)
    trainer = Trainer(tiny_config(episodes=12, seed=1, **{"agent.algorithm": "td3"}), tmp_path)
    summary = trainer.train()
    stacked, options = trainer.agent.stacked, trainer.agent.option_set
    assert isinstance(stacked, StackedTD3)
    assert summary["options"] >= 1 and len(stacked) == len(options)
    steps, actor_steps = stacked.updates, stacked.actor_updates
    assert steps[0] > 0 and steps[1] > 0, steps  # the global option and the goal option learned (a newest may not yet)
    assert all(a == (s + 1) // 2 for a, s in zip(actor_steps, steps)), (steps, actor_steps)
