"""Issue 26: DSC on an env nobody here wrote (gymnasium's MountainCarContinuous-v0), through the recipe and the
trainer, with validation, start selection, observation keys and exact resume (dtype casts: tests/envs/test_custom.py).
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import numpy as np
import pytest
import torch
from conftest import REPO, run_recipe
from omegaconf import OmegaConf

from torchrl_dsc.config import ConfigError
from torchrl_dsc.trainer import METRICS

#: MountainCarContinuous-v0's own termination: position >= 0.45 with velocity >= 0 (observation entries 0, 1).
GOAL = "{_target_:torchrl_dsc.envs.GoalBox,indices:[0,1],low:[0.45,0.0]}"

#: The README's custom-env command with tiny settings: seconds per episode.
MOUNTAIN_CAR = [
    "+task=custom",
    "task.name=mountain_car",
    "task.env=MountainCarContinuous-v0",
    f"task.goal={GOAL}",
    "task.max_episode_steps=50",
    "task.start_samples=3",
    "agent.hidden_sizes=[32,32]",
    "agent.buffer_size=5000",
    "agent.batch_size=16",
    "policy_over_options.hidden_sizes=[32]",
    "policy_over_options.buffer_size=5000",
    "policy_over_options.batch_size=16",
    "progress=false",
    "num_threads=1",
]


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _custom_config(**overrides):
    """The tiny MountainCar task as a validated structured config (dotted keyword overrides)."""
    from torchrl_dsc.config import AgentConfig, DSCConfig, PolicyOverOptionsConfig, TaskConfig

    cfg = OmegaConf.structured(DSCConfig(
        task=TaskConfig(name="mountain_car", env="MountainCarContinuous-v0", max_episode_steps=40, start_samples=3,
                        goal={"_target_": "torchrl_dsc.envs.GoalBox", "indices": [0, 1], "low": [0.45, 0.0]}),
        agent=AgentConfig(hidden_sizes=[32, 32], buffer_size=5000, batch_size=16),
        policy_over_options=PolicyOverOptionsConfig(hidden_sizes=[32], buffer_size=5000, batch_size=16),
        progress=False, plots=False, checkpoint_interval=0, num_threads=1,
    ))
    for key, value in overrides.items():
        OmegaConf.update(cfg, key, value, merge=False)
    return cfg


def test_the_readme_command_trains_on_mountain_car_and_resumes(tmp_path):
    """Acceptance: the recipe writes the usual run directory on an external env and resumes with resume=auto."""
    run_recipe("dsc", *MOUNTAIN_CAR, "episodes=3", f"hydra.run.dir={tmp_path}", check=True)
    rows = _rows(tmp_path / "metrics.csv")
    assert [int(r["episode"]) for r in rows] == [1, 2, 3] and tuple(rows[0]) == METRICS
    assert int(rows[-1]["steps"]) == sum(int(r["train/length"]) for r in rows)
    assert all(1 <= int(r["train/length"]) <= 50 and float(r["eval/success"]) in (0.0, 1.0) for r in rows)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["task"] == "mountain_car" and summary["episodes"] == 3
    assert json.loads((tmp_path / "events.json").read_text())[0] == {"event": "created", "parent": -1,
                                                                     "reason": "chain"}
    assert {p.name for p in (tmp_path / "plots").iterdir()} >= {"learning_curve.png", "trajectories.png",
                                                                "initiation_sets.png", "skills_over_time.png"}
    payload = torch.load(tmp_path / "checkpoint.pt", weights_only=True)
    assert payload["task"] == "mountain_car" and payload["episode"] == 3
    assert payload["env_rng"] == "saved" and all(s is not None for s in payload["rng"]["envs"])
    trajectories = torch.load(tmp_path / "eval_trajectories.pt", weights_only=True)
    assert [t["start_index"] for t in trajectories] == [-1]  # the env's own reset, not a "start 0"

    proc = run_recipe("dsc", *MOUNTAIN_CAR, "episodes=5", "resume=auto", f"hydra.run.dir={tmp_path}", check=True)
    assert "resumed from" in proc.stdout + proc.stderr
    resumed = _rows(tmp_path / "metrics.csv")
    assert [int(r["episode"]) for r in resumed] == [1, 2, 3, 4, 5] and resumed[:3] == rows
    assert json.loads((tmp_path / "summary.json").read_text())["episodes"] == 5
    # Figures drawn afterwards from the files alone rebuild the env from the stored config.
    from torchrl_dsc.plotting import plot_run

    written = plot_run(tmp_path, out_dir=tmp_path / "later", figures=["trajectories", "initiation_sets"])
    assert sorted(written) == ["initiation_sets", "trajectories"]


def _without_time(rows):
    return [{k: v for k, v in r.items() if not k.startswith("time/")} for r in rows]


def test_a_resumed_custom_run_equals_the_straight_run(tmp_path):
    """Exact resume on a gymnasium env: its np_random is checkpointed, so the resumed run draws the same starts."""
    from torchrl_dsc.trainer import Trainer

    Trainer(_custom_config(episodes=4), tmp_path / "straight").train()
    Trainer(_custom_config(episodes=2), tmp_path / "cut").train()
    resumed = Trainer(_custom_config(episodes=4, resume="auto"), tmp_path / "cut")
    assert resumed.episode == 2
    resumed.train()
    straight, cut = _rows(tmp_path / "straight" / "metrics.csv"), _rows(tmp_path / "cut" / "metrics.csv")
    assert len(cut) == 4 and _without_time(cut) == _without_time(straight)
    # What the trainer ran on: a prepared gymnasium env, its starts not selectable, evaluated from its reset.
    info = resumed.info
    assert info.selectable_starts is False and info.n_starts == 3 and info.classifier_indices == (0, 1)
    assert resumed.env.observation_spec["observation"].dtype == torch.float32


def test_the_flat_baseline_runs_on_a_custom_env(tmp_path):
    from torchrl_dsc.trainer import Trainer

    summary = Trainer(_custom_config(episodes=2, method="td3", **{"agent.algorithm": "td3",
                                                                 "options.enabled": False}), tmp_path).train()
    assert summary["method"] == "td3" and summary["steps"] == 80 and summary["options"] == 0


@pytest.mark.parametrize("override,key,says", [
    ({"task.features": [0, 2]}, "task.features", "in [0, 2)"),
    ({"task.observation_key": "state"}, "task.observation_key", "'observation'"),
    ({"task.starts": [[0.1, 0.2, 0.3]]}, "task.starts", "2 numbers each"),
    ({"task.env": "NoSuchEnv-v9"}, "task.env", "cannot build"),
    ({"task.env": "CartPole-v1"}, "task.env", "continuous, bounded action"),
    ({"task.goal": {"_target_": "torch.zeros_like", "_partial_": True}}, "task.goal", "bool tensor"),
    ({"task.goal": {"_target_": "torchrl_dsc.envs.GoalBox", "indices": [0]}}, "task.goal", "every side is open"),
    ({"task.name": "point_maze"}, "task.name", "other than the built-in tasks'"),
    ({"task.dense_reward": True}, "task.dense_reward", "built-in tasks only"),
    ({"task.target_size": 0.01}, "task.target_size", "built-in tasks only"),
    ({"task.starts": "somewhere"}, "task.starts", "reset"),
])
def test_a_custom_env_that_does_not_fit_is_refused_naming_the_key(override, key, says, tmp_path):
    from torchrl_dsc.trainer import Trainer

    with pytest.raises(ConfigError) as info:
        Trainer(_custom_config(**override), tmp_path)
    assert info.value.key == key and says in str(info.value), str(info.value)
    assert not (tmp_path / "metrics.csv").exists()


def test_a_dense_option_reward_needs_a_goal_with_a_distance(tmp_path):
    from torchrl_dsc.trainer import Trainer

    goal = {"_target_": "custom_goals.reached", "_partial_": True}  # tests/custom_goals.py
    with pytest.raises(ConfigError) as info:
        Trainer(_custom_config(**{"task.goal": goal, "options.reward_type": "dense"}), tmp_path)
    assert info.value.key == "options.reward_type" and "distance" in str(info.value)
    # With the sparse reward the same function is a goal test like any other.
    trainer = Trainer(_custom_config(**{"task.goal": goal, "episodes": 1}), tmp_path / "sparse")
    assert trainer.info.goal_test(torch.tensor([[0.5, 0.0], [0.0, 0.0]])).tolist() == [True, False]
    trainer.close()


CLI_MISTAKES = [
    (["+task=custom"], "task.env"),
    (["+task=custom", "task.env=MountainCarContinuous-v0"], "task.goal"),
    ([*MOUNTAIN_CAR, "task.observation_key=state"], "task.observation_key"),
    (["+task=point_maze", f"task.goal={GOAL}"], "task.goal"),
    (["+task=mountain_car"], "+task=custom"),
    (["+task=custom", "task.env._target_=torchrl.envs.GymEnv"], "+task.env._target_="),
]


def test_custom_env_mistakes_on_the_command_line_end_in_one_line_and_exit_code_2(tmp_path):
    procs = []
    for i, (overrides, _) in enumerate(CLI_MISTAKES):
        cmd = [sys.executable, str(REPO / "recipes" / "dsc.py"), *overrides, f"hydra.run.dir={tmp_path / str(i)}"]
        procs.append(subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
    for (overrides, expected), proc in zip(CLI_MISTAKES, procs):
        _, err = proc.communicate(timeout=300)
        lines = [line for line in err.splitlines() if line.strip() and "][INFO]" not in line]
        assert proc.returncode == 2 and len(lines) == 1 and lines[0].startswith("error: "), (overrides, err)
        assert expected in lines[0], (overrides, err)
    assert not any((tmp_path / str(i) / "metrics.csv").exists() for i in range(len(CLI_MISTAKES)))


def test_an_env_without_a_random_generator_is_said_so():
    from torchrl.envs import EnvBase

    from torchrl_dsc.checkpoint import env_random_source, env_rng_note, env_rng_state

    class Plain(EnvBase):  # a TorchRL env drawing from torch's global generator
        def _reset(self, td):
            raise NotImplementedError

        def _step(self, td):
            raise NotImplementedError

        def _set_seed(self, seed):
            return None

    env = Plain()
    assert env_random_source(env) is None and env_rng_state(env) is None
    assert env_rng_note([env]).startswith("not saved for Plain")


def test_evaluation_never_claims_a_start_it_cannot_choose():
    from torchrl_dsc.envs import make_custom_envs, make_env, selects_starts
    from torchrl_dsc.envs.base import GoalBox
    from torchrl_dsc.evaluation import evaluate
    from torchrl_dsc.modules import Option, OptionSet

    task = make_custom_envs(lambda: "MountainCarContinuous-v0", GoalBox([0], low=[0.45]), seed=0,
                            max_episode_steps=15)
    info = task.info
    flat = OptionSet(Option(0, obs_dim=info.obs_dim, action_dim=info.action_dim, goal_test=info.goal_test,
                            classifier_indices=info.classifier_indices, is_global=True, hidden=(8,)))
    results = evaluate(task.eval_env, flat, None, None, rollouts_per_start=3)
    assert [(r.start_index, r.start, r.steps) for r in results] == [(-1, "reset", 15)] * 3
    assert len({tuple(r.observations[0].tolist()) for r in results}) == 3  # three resets, three starts
    with pytest.raises(ValueError, match="cannot be given a start state"):
        evaluate(task.eval_env, flat, None, n_starts=1)
    assert selects_starts(make_env("point_maze")) and not selects_starts(task.eval_env)


def test_a_custom_observation_key_is_read_everywhere(tmp_path):
    """A dict-observation env whose vector is not named "observation": task.observation_key threads through the
    collector, agent, chainer and evaluation."""
    from torchrl_dsc.trainer import Trainer

    env = {"_target_": "torchrl.envs.TransformedEnv",
           "base_env": {"_target_": "torchrl.envs.GymEnv", "env_name": "MountainCarContinuous-v0"},
           "transform": {"_target_": "torchrl.envs.RenameTransform", "in_keys": ["observation"],
                         "out_keys": ["state"]}}
    goal = {"_target_": "torchrl_dsc.envs.GoalBox", "indices": [0], "low": [-0.5]}  # crossed now and then
    trainer = Trainer(_custom_config(**{"task.env": env, "task.observation_key": "state", "episodes": 2,
                                        "task.goal": goal, "task.gestation_period": 1}), tmp_path)
    assert trainer.agent.option_set.observation_key == trainer.agent.policy.observation_key == "state"
    trainer.train()
    rows = _rows(tmp_path / "metrics.csv")
    assert len(rows) == 2 and np.isfinite(float(rows[-1]["q/global_start"]))
    events = [e["event"] for e in json.loads((tmp_path / "events.json").read_text())]
    assert "joined" in events  # the chainer saw the goal hit in the "state" entries and fitted an option


def test_hac_and_ppoc_say_they_need_a_built_in_task():
    from torchrl_dsc.baselines.hac_config import HACRunConfig, validate_hac
    from torchrl_dsc.baselines.ppoc.config import PPOCConfig, validate_ppoc
    from torchrl_dsc.config import TaskConfig

    task = TaskConfig(name="mountain_car", env="MountainCarContinuous-v0",
                      goal={"_target_": "torchrl_dsc.envs.GoalBox", "indices": [0], "low": [0.45]})
    for schema, check in ((HACRunConfig, validate_hac), (PPOCConfig, validate_ppoc)):
        with pytest.raises(ConfigError) as info:
            check(OmegaConf.structured(schema(task=task)))
        assert info.value.key == "task.env" and "recipes/dsc.py" in str(info.value)
