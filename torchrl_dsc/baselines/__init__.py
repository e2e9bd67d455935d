"""Baselines the paper compares DSC against, in the same harness (env, evaluation, metrics, run directories).

- HAC, Hierarchical Actor-Critic (Levy et al., ICLR 2019): :class:`HACAgent` (the levels and the episode loop,
  :mod:`~torchrl_dsc.baselines.hac`), its transitions (:mod:`~torchrl_dsc.baselines.hac_data`), one level's
  DDPG (:mod:`~torchrl_dsc.baselines.hac_level`), its config (:mod:`~torchrl_dsc.baselines.hac_config`) and
  :func:`train_hac` / :class:`HACTrainer`, which write a run directory as :class:`torchrl_dsc.trainer.Trainer`
  does (:mod:`~torchrl_dsc.baselines.hac_trainer`). Recipe: ``python recipes/hac.py +task=point_maze``.
"""

from torchrl_dsc.baselines.hac import HACAgent, HACEpisode
from torchrl_dsc.baselines.hac_config import HACConfig, HACRunConfig, register_hac_configs, validate_hac
from torchrl_dsc.baselines.hac_data import GoalSpace, HindsightSequence
from torchrl_dsc.baselines.hac_level import HACLevel
from torchrl_dsc.baselines.hac_trainer import HACTrainer, train_hac

__all__ = [
    "GoalSpace",
    "HACAgent",
    "HACConfig",
    "HACEpisode",
    "HACLevel",
    "HACRunConfig",
    "HACTrainer",
    "HindsightSequence",
    "register_hac_configs",
    "train_hac",
    "validate_hac",
]
