"""PPOC: the option-critic with continuous actions and PPO (Klissarov et al., 2017), the DSC paper's
Option-Critic baseline (section 4.1, Figure 1(a)), on TorchRL's PPO parts.

A fixed number of options (2, as the authors' code), Gaussian intra-option policies, sigmoid terminations, a
softmax policy over options and option values ``Q(s, o)``; on-policy batches of ``rollout_steps`` steps, GAE,
then ``epochs`` of minibatch updates per option with PPO's clipped objective. The parts, each readable alone:

- :mod:`~torchrl_dsc.baselines.ppoc.config`: the hyperparameters (each with its source) and the run settings;
- :mod:`~torchrl_dsc.baselines.ppoc.networks`: the networks and their TorchRL actor / value modules;
- :mod:`~torchrl_dsc.baselines.ppoc.learning`: the loss (``ClipPPOLoss`` plus the option-critic terms) and update;
- :mod:`~torchrl_dsc.baselines.ppoc.rollout`: the on-policy collector and the greedy test rollouts;
- :mod:`~torchrl_dsc.baselines.ppoc.trainer`: the loop, writing the DSC trainer's run directory.

``recipes/ppoc.py +task=<name>`` runs it with Hydra; ``train_ppoc(cfg, run_dir)`` from Python.
"""

from torchrl_dsc.baselines.ppoc.config import PPOCAgentConfig, PPOCConfig, register_ppoc_configs, validate_ppoc
from torchrl_dsc.baselines.ppoc.learning import PPOCLearner, PPOCLoss
from torchrl_dsc.baselines.ppoc.networks import PPOCNetworks, make_intra_option_actor, make_option_value
from torchrl_dsc.baselines.ppoc.rollout import OptionCriticCollector, evaluate_ppoc, greedy_rollout
from torchrl_dsc.baselines.ppoc.trainer import PPOCTrainer, train_ppoc

__all__ = [
    "OptionCriticCollector",
    "PPOCAgentConfig",
    "PPOCConfig",
    "PPOCLearner",
    "PPOCLoss",
    "PPOCNetworks",
    "PPOCTrainer",
    "evaluate_ppoc",
    "greedy_rollout",
    "make_intra_option_actor",
    "make_option_value",
    "register_ppoc_configs",
    "train_ppoc",
    "validate_ppoc",
]
