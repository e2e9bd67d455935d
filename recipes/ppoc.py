"""PPOC, the paper's Option-Critic baseline, on one of the paper's tasks (same metrics as recipes/dsc.py).

    python recipes/ppoc.py +task=point_maze
    python recipes/ppoc.py +task=point_e_maze seed=3 agent.n_options=4
    python recipes/ppoc.py -m +task=point_maze seed=0,1,2           # a Hydra multirun
    python recipes/ppoc.py +task=point_maze resume=auto hydra.run.dir=outputs/my_run   # continue a run

The reward setting per task is in conf/ppoc_task/<task>.yaml (dense on Ant-Maze, sparse elsewhere, as the DSC
paper compared). Writes metrics.csv, summary.json, checkpoint.pt and plots/ into the run directory. Mistakes end in
one ``error: ...`` line and exit code 2, a stop request (SIGTERM, Ctrl-C) in a checkpoint at the episode's end, as
for recipes/dsc.py (recipes/_common.py).
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import fail, launch, run  # noqa: E402

from torchrl_dsc.baselines.ppoc.config import PPOCConfig, register_ppoc_configs, validate_ppoc  # noqa: E402
from torchrl_dsc.config import TASK_NAMES, ConfigError  # noqa: E402

log = logging.getLogger("torchrl_dsc")


@hydra.main(config_path="../conf", config_name="ppoc", version_base=None)
def main(cfg: DictConfig) -> None:
    from torchrl_dsc.baselines.ppoc import PPOCTrainer

    run(cfg, HydraConfig.get().runtime.output_dir, trainer_class=PPOCTrainer, schema=PPOCConfig, check=validate_ppoc)


def _task_given(argv: list[str]) -> bool:
    """Whether the command line selects a task (``conf/ppoc.yaml`` looks the reward setting up by its name)."""
    help_flags = ("-h", "--help", "--hydra-help", "--info")
    return any(a.split("=", 1)[0].lstrip("+~") == "task" for a in argv) or any(a in help_flags for a in argv)


if __name__ == "__main__":
    if not _task_given(sys.argv[1:]):
        fail(ConfigError("task", "???", f"choose a task with +task=<name>, one of {', '.join(TASK_NAMES)}"))
    register_ppoc_configs()
    launch(main, schema=PPOCConfig)
