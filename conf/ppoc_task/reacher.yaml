# @package task
# PPOC on Fixed Reacher: the sparse reward (-1 per step, 0 at the goal), the one DSC learns from;
# the paper uses "a sparse reward function rather than the dense distance-based one
# used in the original formulation" (A.3).
# The DSC paper compares Option-Critic "in the conditions most similar to those in which [it was] originally
# evaluated" and names a dense reward for Ant-Maze only (section 4.1).
dense_reward: false
