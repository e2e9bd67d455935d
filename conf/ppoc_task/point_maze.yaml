# @package task
# PPOC on Point-Maze (U-maze): the sparse reward (-1 per step, 0 at the goal), the one DSC learns from;
# the paper: "a dense distance-based reward formulation of this problem would only
# serve to deceive non-hierarchical agents" (A.3).
# The DSC paper compares Option-Critic "in the conditions most similar to those in which [it was] originally
# evaluated" and names a dense reward for Ant-Maze only (section 4.1).
dense_reward: false
