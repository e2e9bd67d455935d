"""What every recipe does once Hydra has composed its config: validate, train, report; user mistakes exit
with a one-line message naming the key or file (exit code 2) and no traceback."""

from __future__ import annotations

import json
import logging
import os
import sys

os.environ.setdefault("RL_LOGGING_LEVEL", "WARNING")

from torchrl_dsc.checkpoint import CheckpointError  # noqa: E402
from torchrl_dsc.config import ConfigError, validate  # noqa: E402
from torchrl_dsc.trainer import RunDirectoryLocked  # noqa: E402

log = logging.getLogger("torchrl_dsc")


def run(cfg, run_dir: str) -> dict:
    try:
        validate(cfg)
        from torchrl_dsc.trainer import Trainer

        trainer = Trainer(cfg, run_dir)
        summary = trainer.train()
    except (ConfigError, CheckpointError, RunDirectoryLocked) as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    log.info("run directory: %s", run_dir)
    print(json.dumps(summary, indent=2))
    return summary
