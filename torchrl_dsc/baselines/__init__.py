"""Baselines of the DSC paper's comparisons (section 4.1), trained and recorded like DSC itself (same env,
evaluation, metrics and run directories).

- :mod:`torchrl_dsc.baselines.ppoc`: PPOC, the option-critic with continuous actions and PPO (Klissarov et al.,
  2017), Figure 1(a).
- HAC, Hierarchical Actor-Critic (Levy et al., ICLR 2019), Figure 1(b): :class:`HACAgent` (the levels and the
  episode loop, :mod:`~torchrl_dsc.baselines.hac`), its transitions (:mod:`~torchrl_dsc.baselines.hac_data`), one
  level's DDPG (:mod:`~torchrl_dsc.baselines.hac_level`), its config (:mod:`~torchrl_dsc.baselines.hac_config`) and
  :func:`train_hac` / :class:`HACTrainer` (:mod:`~torchrl_dsc.baselines.hac_trainer`). Recipe:
  ``python recipes/hac.py +task=point_maze``.
"""

from torchrl_dsc.baselines.hac import HACAgent, HACEpisode
from torchrl_dsc.baselines.hac_config import HACConfig, HACRunConfig, register_hac_configs, validate_hac
from torchrl_dsc.baselines.hac_data import GoalSpace, HindsightSequence
from torchrl_dsc.baselines.hac_level import HACLevel
from torchrl_dsc.baselines.hac_trainer import HACTrainer, train_hac
from torchrl_dsc.baselines.ppoc import PPOCConfig, PPOCTrainer, train_ppoc

__all__ = [
    "GoalSpace",
    "HACAgent",
    "HACConfig",
    "HACEpisode",
    "HACLevel",
    "HACRunConfig",
    "HACTrainer",
    "HindsightSequence",
    "PPOCConfig",
    "PPOCTrainer",
    "register_hac_configs",
    "train_hac",
    "train_ppoc",
    "validate_hac",
]
