"""Learners: each option's DDPG / TD3 (TorchRL losses) and the SMDP DQN of the policy over options."""

from torchrl_dsc.objectives.option_learner import ALGORITHMS, OptionLearner
from torchrl_dsc.objectives.smdp_dqn import SMDPQLearner

__all__ = ["ALGORITHMS", "OptionLearner", "SMDPQLearner"]
