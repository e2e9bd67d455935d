"""Learners: each option's DDPG / TD3 (TorchRL losses, or the equal stacked versions) and the SMDP DQN of the
policy over options."""

from torchrl_dsc.objectives.option_learner import ALGORITHMS, OptionLearner
from torchrl_dsc.objectives.smdp_dqn import SMDPQLearner
from torchrl_dsc.objectives.stacked import StackedDDPG, StackedTD3

__all__ = ["ALGORITHMS", "OptionLearner", "SMDPQLearner", "StackedDDPG", "StackedTD3"]
