"""The paper's five tasks (section 4, appendix A.3) as MuJoCo environments for gymnasium and TorchRL."""

from torchrl_dsc.envs.base import GoalTest, TaskInfo, TopDownMap

__all__ = ["GoalTest", "TaskInfo", "TopDownMap"]
