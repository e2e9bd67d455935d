# @package task
# PPOC on Ant-Maze: the dense reward (minus the planar distance to the goal, the env's dense_reward). The DSC paper
# compares Option-Critic on Ant-Maze "under a dense-reward formulation of the problem", HAC under the sparse one
# (section 4.1). The author's dense ant reward (abagaria/skill-chaining AntMazeMDPClass.py) adds -0.1 x the
# distance. Returns on this reward are not comparable with sparse-reward runs; eval/success is.
dense_reward: true
