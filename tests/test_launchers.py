"""Sweeps beyond one process: the joblib launcher really runs seeds in parallel; the Slurm (submitit) and Ray
presets compose into valid launcher configs."""

import json

import pytest
from conftest import REPO, TINY_OVERRIDES, run_recipe
from hydra import compose, initialize_config_dir

from torchrl_dsc.config import register_configs


def _compose(launcher):
    register_configs()
    with initialize_config_dir(config_dir=str(REPO / "conf"), version_base=None):
        return compose(config_name="dsc", overrides=[f"hydra/launcher={launcher}", "+task=point_maze"],
                       return_hydra_config=True)


def test_joblib_launcher_runs_the_seeds(tmp_path):
    run_recipe("dsc", "-m", "hydra/launcher=local", *TINY_OVERRIDES, "episodes=1", "seed=0,1",
               f"hydra.sweep.dir={tmp_path}", check=True)
    for job, seed in (("0_seed0", 0), ("1_seed1", 1)):
        summary = json.loads((tmp_path / job / "summary.json").read_text())
        assert summary["seed"] == seed and summary["episodes"] == 1


def test_slurm_preset_composes():
    cfg = _compose("slurm")
    launcher = cfg.hydra.launcher
    assert launcher._target_.endswith("SlurmLauncher")
    assert launcher.cpus_per_task == 2 and launcher.timeout_min > 0 and launcher.array_parallelism >= 1


def test_ray_preset_composes():
    pytest.importorskip("hydra_plugins.hydra_ray_launcher", reason='pip install -e ".[ray]" to check the Ray preset')
    cfg = _compose("ray_cluster")
    assert cfg.hydra.launcher._target_.endswith("RayLauncher")
    assert cfg.hydra.launcher.ray.remote.num_cpus == 2
