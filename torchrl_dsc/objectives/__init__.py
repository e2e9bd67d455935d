"""Learners. The options' DDPG / TD3 has two back ends with one interface (``add(option, copy_from)``,
``update({option: batch})``, ``state_dict``): :class:`TorchRLLearners`, any TorchRL ``LossModule`` per option, and
:class:`StackedDDPG` / :class:`StackedTD3`, every option's update in one batched pass. :class:`SMDPQLearner` is the
SMDP double DQN of the policy over options."""

from torchrl_dsc.objectives.option_learner import ALGORITHMS, OptionLearner, TorchRLLearners, ddpg_loss, td3_loss
from torchrl_dsc.objectives.smdp_dqn import DQN_LEARNERS, SMDPQLearner
from torchrl_dsc.objectives.stacked import StackedDDPG, StackedTD3

__all__ = ["ALGORITHMS", "DQN_LEARNERS", "OptionLearner", "SMDPQLearner", "StackedDDPG", "StackedTD3",
           "TorchRLLearners", "ddpg_loss", "td3_loss"]
