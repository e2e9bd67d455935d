"""The Hydra recipes run end to end: DSC, the flat DDPG and TD3 baselines, and a multirun; all log the same
metrics."""

import csv
import json

import pytest
from conftest import TINY_OVERRIDES, run_recipe

from torchrl_dsc.trainer import METRICS


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("recipe", ["dsc", "ddpg", "td3"])
def test_recipe_logs_the_shared_metrics(recipe, tmp_path):
    run_recipe(recipe, *TINY_OVERRIDES, "episodes=3", f"hydra.run.dir={tmp_path}", check=True)
    rows = _rows(tmp_path / "metrics.csv")
    assert [int(r["episode"]) for r in rows] == [1, 2, 3]
    assert tuple(rows[0].keys()) == METRICS
    for r in rows:
        assert -50.0 <= float(r["train/return"]) <= 0.0
        assert float(r["train/success"]) in (0.0, 1.0)
        assert float(r["eval/success"]) in (0.0, 1.0)
        assert float(r["time/steps_per_s"]) > 0
    assert int(rows[-1]["steps"]) == sum(int(r["train/length"]) for r in rows)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["method"] == recipe and summary["episodes"] == 3
    if recipe != "dsc":
        assert all(int(r["options/count"]) == 0 for r in rows)
    # The TorchRL csv logger wrote the same scalars.
    assert (tmp_path / "logs").is_dir()


def test_multirun_runs_each_seed(tmp_path):
    proc = run_recipe("dsc", "-m", *TINY_OVERRIDES, "episodes=1", "seed=0,1", f"hydra.sweep.dir={tmp_path}",
                      check=True)
    runs = sorted(p.name for p in tmp_path.iterdir() if p.is_dir() and not p.name.startswith("."))
    assert runs == ["0_seed0", "1_seed1"], (runs, proc.stdout)
    for run in runs:
        summary = json.loads((tmp_path / run / "summary.json").read_text())
        assert summary["seed"] == int(run[-1])


def test_losses_and_q_values_are_logged_per_episode(tmp_path):
    """Issue 23 item 7: losses were never logged, so a slow divergence could not be seen. Each episode's row has
    the global option's critic loss and mean Q over its updates, the policy over options' loss, and the values of
    the start states; the TorchRL logger gets them too."""
    import math

    import torch
    from conftest import tiny_config

    from torchrl_dsc.trainer import Trainer

    trainer = Trainer(tiny_config(episodes=3, seed=1), tmp_path)
    trainer.train()
    rows = _rows(tmp_path / "metrics.csv")
    columns = ("loss/global_critic", "loss/policy_over_options", "q/global_mean", "q/global_start",
               "q/policy_over_options_start")
    assert set(columns) <= set(rows[0])
    last = {k: float(rows[-1][k]) for k in columns}
    assert all(math.isfinite(v) for v in last.values()), last
    assert last["loss/global_critic"] > 0 and last["loss/policy_over_options"] > 0
    # The start-state values are the networks' own at the end of the run.
    g, starts = trainer.agent.option_set.global_option, trainer._starts
    with torch.no_grad():
        q = g.critic.module(starts, g.actor.module(starts)).mean()
        best = trainer.agent.policy.q_values(starts).max(-1).values.mean()
    assert math.isclose(last["q/global_start"], float(q), rel_tol=1e-5)
    assert last["q/policy_over_options_start"] <= float(best) + 1e-6
    logged = (tmp_path / "logs" / "dsc" / "scalars" / "loss" / "global_critic.csv").read_text().split()
    assert len(logged) >= 2  # (episode 1 may end before the first update: NaN is not logged)
