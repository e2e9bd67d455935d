"""Baselines of the DSC paper's comparisons (section 4.1), trained and recorded like DSC itself.

- :mod:`torchrl_dsc.baselines.ppoc`: PPOC, the option-critic with continuous actions and PPO (Klissarov et al.,
  2017), Figure 1(a).
"""

from torchrl_dsc.baselines.ppoc import PPOCConfig, PPOCTrainer, train_ppoc

__all__ = ["PPOCConfig", "PPOCTrainer", "train_ppoc"]
