"""DSC's TensorDict modules: initiation classifiers, options, the skill tree and the policy over options."""

from torchrl_dsc.modules.initiation import ClassifierBank, InitiationClassifier, NotFittedError
from torchrl_dsc.modules.networks import make_ddpg_actor, make_ddpg_critic, make_option_qnet
from torchrl_dsc.modules.option import Option, OptionPhase
from torchrl_dsc.modules.option_set import OptionSet
from torchrl_dsc.modules.policy_over_options import PolicyOverOptions

__all__ = [
    "ClassifierBank",
    "InitiationClassifier",
    "NotFittedError",
    "Option",
    "OptionPhase",
    "OptionSet",
    "PolicyOverOptions",
    "make_ddpg_actor",
    "make_ddpg_critic",
    "make_option_qnet",
]
