"""The HAC baseline (Levy et al., ICLR 2019) on one of the paper's tasks, with the metrics of recipes/dsc.py.

    python recipes/hac.py +task=point_maze
    python recipes/hac.py +task=four_rooms_key hac.levels=3 seed=2
    python recipes/hac.py -m +task=point_maze seed=0,1,2,3,4            # a Hydra multirun
    python recipes/hac.py +task=point_maze resume=auto hydra.run.dir=outputs/my_run   # continue a run

Writes metrics.csv, summary.json, checkpoint.pt, eval_trajectories.pt and plots/ into the run directory, as the
DSC trainer does, so recipes/compare.py puts HAC runs beside DSC and the flat baselines. Mistakes end in one
``error: ...`` line and exit code 2, a stop request (SIGTERM, Ctrl-C) in a checkpoint at the episode's end, as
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
from _common import launch, run  # noqa: E402

from torchrl_dsc.baselines.hac_config import HACRunConfig, register_hac_configs, validate_hac  # noqa: E402

register_hac_configs()
log = logging.getLogger("torchrl_dsc")


@hydra.main(config_path="../conf", config_name="hac", version_base=None)
def main(cfg: DictConfig) -> None:
    from torchrl_dsc.baselines.hac_trainer import HACTrainer

    run(cfg, HydraConfig.get().runtime.output_dir, trainer_class=HACTrainer, schema=HACRunConfig, check=validate_hac)


if __name__ == "__main__":
    launch(main, schema=HACRunConfig)
