"""The HAC baseline (Levy et al., ICLR 2019) on one of the paper's tasks, with the metrics of recipes/dsc.py.

    python recipes/hac.py +task=point_maze
    python recipes/hac.py +task=four_rooms_key hac.levels=3 seed=2
    python recipes/hac.py -m +task=point_maze seed=0,1,2,3,4            # a Hydra multirun
    python recipes/hac.py +task=point_maze resume=auto hydra.run.dir=outputs/my_run   # continue a run

Writes metrics.csv, summary.json, checkpoint.pt, eval_trajectories.pt and plots/ into the run directory, as the
DSC trainer does, so recipes/compare.py puts HAC runs beside DSC and the flat baselines.
"""

from __future__ import annotations

import json
import logging
import os
import sys

os.environ.setdefault("RL_LOGGING_LEVEL", "WARNING")

import hydra  # noqa: E402
from hydra.core.hydra_config import HydraConfig  # noqa: E402
from omegaconf import DictConfig  # noqa: E402

from torchrl_dsc.baselines.hac_config import register_hac_configs  # noqa: E402
from torchrl_dsc.checkpoint import CheckpointError  # noqa: E402
from torchrl_dsc.config import ConfigError  # noqa: E402
from torchrl_dsc.run_dir import RunDirectoryLocked  # noqa: E402
from torchrl_dsc.stopping import TrainingInterrupted  # noqa: E402

register_hac_configs()
log = logging.getLogger("torchrl_dsc")


@hydra.main(config_path="../conf", config_name="hac", version_base=None)
def main(cfg: DictConfig) -> None:
    run_dir = HydraConfig.get().runtime.output_dir
    try:
        from torchrl_dsc.baselines.hac_trainer import train_hac

        summary = train_hac(cfg, run_dir)
    except (ConfigError, CheckpointError, RunDirectoryLocked) as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    except TrainingInterrupted as stop:  # SIGTERM / Ctrl-C: a checkpoint was written at the episode's end
        print(stop, file=sys.stderr)
        sys.exit(stop.exit_code)
    log.info("run directory: %s", run_dir)
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
