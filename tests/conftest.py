"""Shared pieces of the suite: a tiny corridor task on which the whole DSC loop runs in seconds."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf

os.environ.setdefault("RL_LOGGING_LEVEL", "WARNING")
os.environ.setdefault("RL_WARNINGS", "False")

REPO = Path(__file__).resolve().parents[1]

#: A two-cell-high corridor: start at (0, 0), goal at (3, 0); a point agent covers it in 3 steps.
CORRIDOR = "######|#S..G#|#....#|######"

#: Command-line overrides that make any recipe run the tiny corridor task in seconds.
TINY_OVERRIDES = [
    "+task=point_maze",
    f"task.layout='{CORRIDOR}'",
    "task.cell_size=1.0",
    "task.max_episode_steps=50",
    "task.gestation_period=2",
    "task.initiation_period=1",
    "task.buffer_length=4",
    "task.option_timeout=10",
    "agent.hidden_sizes=[32,32]",
    "agent.buffer_size=5000",
    "agent.batch_size=16",
    "agent.noise_sigma_init=1.0",
    "agent.noise_sigma_end=0.1",
    "agent.noise_annealing_steps=1500",
    "policy_over_options.hidden_sizes=[32]",
    "policy_over_options.buffer_size=5000",
    "policy_over_options.batch_size=16",
    "policy_over_options.eps_annealing_steps=800",
    "policy_over_options.eps_annealing_unit=decisions",
    "progress=false",
    "plots=false",
]


def tiny_config(**overrides):
    """The tiny corridor task as a validated structured config; keyword overrides use dotted keys."""
    from torchrl_dsc.config import AgentConfig, DSCConfig, PolicyOverOptionsConfig, TaskConfig

    cfg = OmegaConf.structured(
        DSCConfig(
            task=TaskConfig(name="point_maze", layout=CORRIDOR, cell_size=1.0, max_episode_steps=50,
                            gestation_period=2, initiation_period=1, buffer_length=4, option_timeout=10),
            agent=AgentConfig(hidden_sizes=[32, 32], buffer_size=5000, batch_size=16, noise_sigma_init=1.0,
                              noise_sigma_end=0.1, noise_annealing_steps=1500),
            policy_over_options=PolicyOverOptionsConfig(hidden_sizes=[32], buffer_size=5000, batch_size=16,
                                                        eps_annealing_steps=800,
                                                        eps_annealing_unit="decisions"),
            progress=False,
            plots=False,
            checkpoint_interval=0,
        )
    )
    for key, value in overrides.items():
        OmegaConf.update(cfg, key, value, merge=False)
    return cfg


def run_recipe(recipe: str, *overrides: str, timeout: float = 600, check: bool = False, **popen):
    """Run ``recipes/<recipe>.py`` with Hydra overrides in a subprocess; returns the CompletedProcess."""
    cmd = [sys.executable, str(REPO / "recipes" / f"{recipe}.py"), *overrides]
    env = dict(os.environ, HYDRA_FULL_ERROR="0")
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env, cwd=REPO, **popen)
    if check and proc.returncode != 0:
        raise AssertionError(f"{' '.join(cmd)} exited {proc.returncode}:\n{proc.stdout}\n{proc.stderr}")
    return proc


@pytest.fixture
def tiny_cfg():
    return tiny_config


@pytest.fixture
def torch_threads(request):
    """Run the test with ``request.param`` torch threads (parametrize it with ``indirect=True``), then restore."""
    before = torch.get_num_threads()
    torch.set_num_threads(request.param)
    yield request.param
    torch.set_num_threads(before)
