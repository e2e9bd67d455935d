"""PPOC, the paper's Option-Critic baseline, on one of the paper's tasks (same metrics as recipes/dsc.py).

    python recipes/ppoc.py +task=point_maze
    python recipes/ppoc.py +task=point_e_maze seed=3 agent.n_options=4
    python recipes/ppoc.py -m +task=point_maze seed=0,1,2           # a Hydra multirun
    python recipes/ppoc.py +task=point_maze resume=auto hydra.run.dir=outputs/my_run   # continue a run

The reward setting per task is in conf/ppoc_task/<task>.yaml (dense on Ant-Maze, sparse elsewhere, as the DSC
paper compared). Writes metrics.csv, summary.json, checkpoint.pt and plots/ into the run directory.
"""

from __future__ import annotations

import json
import logging
import os
import sys

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

os.environ.setdefault("RL_LOGGING_LEVEL", "WARNING")

from torchrl_dsc.config import TASK_NAMES, ConfigError  # noqa: E402 (light: no torch)

log = logging.getLogger("torchrl_dsc")


@hydra.main(config_path="../conf", config_name="ppoc", version_base=None)
def main(cfg: DictConfig) -> None:
    from torchrl_dsc.baselines.ppoc import train_ppoc, validate_ppoc
    from torchrl_dsc.checkpoint import CheckpointError
    from torchrl_dsc.trainer import RunDirectoryInUse, RunDirectoryLocked

    run_dir = HydraConfig.get().runtime.output_dir
    try:
        validate_ppoc(cfg)
        summary = train_ppoc(cfg, run_dir)
    except (ConfigError, CheckpointError, RunDirectoryLocked, RunDirectoryInUse) as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    log.info("run directory: %s", run_dir)
    print(json.dumps(summary, indent=2))


def _task_given(argv: list[str]) -> bool:
    """Whether the command line selects a task (``conf/ppoc.yaml`` looks the reward setting up by its name)."""
    help_flags = ("-h", "--help", "--hydra-help", "--info")
    return any(a.split("=", 1)[0].lstrip("+~") == "task" for a in argv) or any(a in help_flags for a in argv)


if __name__ == "__main__":
    if not _task_given(sys.argv[1:]):
        missing = ConfigError("task", "???", f"choose a task with +task=<name>, one of {', '.join(TASK_NAMES)}")
        print(f"error: {missing}", file=sys.stderr)
        sys.exit(2)
    from torchrl_dsc.baselines.ppoc import register_ppoc_configs

    register_ppoc_configs()
    main()
