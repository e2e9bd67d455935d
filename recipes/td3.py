"""The flat TD3 baseline on one of the paper's tasks (same metrics as recipes/dsc.py).

    python recipes/td3.py +task=four_rooms_key
    python recipes/td3.py +task=point_maze seed=3 episodes=500 agent.actor_lr=3e-4
    python recipes/td3.py -m +task=point_maze seed=0,1,2,3,4           # a Hydra multirun
    python recipes/td3.py +task=point_maze resume=auto hydra.run.dir=outputs/my_run   # continue that run
    python recipes/td3.py +task=custom task.env=MountainCarContinuous-v0 \
        'task.goal={_target_:torchrl_dsc.envs.GoalBox,indices:[0,1],low:[0.45,0.0]}'   # your own env (README)

Writes metrics.csv, summary.json, checkpoint.pt and plots/ into the run directory.
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import launch, run  # noqa: E402

from torchrl_dsc.config import register_configs  # noqa: E402

register_configs()
log = logging.getLogger("torchrl_dsc")


@hydra.main(config_path="../conf", config_name="td3", version_base=None)
def main(cfg: DictConfig) -> None:
    run(cfg, HydraConfig.get().runtime.output_dir)


if __name__ == "__main__":
    launch(main)
