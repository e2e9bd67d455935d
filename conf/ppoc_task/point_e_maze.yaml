# @package task
# PPOC on Point E-Maze: the sparse reward (-1 per step, 0 at the goal), the one DSC learns from;
# it extends the U-maze (section 4), whose dense reward the paper calls deceptive (A.3).
# The DSC paper compares Option-Critic "in the conditions most similar to those in which [it was] originally
# evaluated" and names a dense reward for Ant-Maze only (section 4.1).
dense_reward: false
