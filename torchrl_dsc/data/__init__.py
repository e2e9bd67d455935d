"""Replay for one transition per step, routing transitions to options (intra-option learning, appendix A.2) and SMDP
data for the policy over options."""

from torchrl_dsc.data.replay import StagedReplayBuffer
from torchrl_dsc.data.routing import relabel_for_option, route_to_options, smdp_for_policy

__all__ = ["StagedReplayBuffer", "relabel_for_option", "route_to_options", "smdp_for_policy"]
