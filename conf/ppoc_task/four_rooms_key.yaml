# @package task
# PPOC on Four Rooms with Lock and Key: the sparse reward (-1 per step, 0 at the goal), the one DSC learns from;
# the paper: a distance-based dense reward "would be infeasible" if the key's
# importance is to be discovered (section 4).
# The DSC paper compares Option-Critic "in the conditions most similar to those in which [it was] originally
# evaluated" and names a dense reward for Ant-Maze only (section 4.1).
dense_reward: false
