# Ant-Maze: Table 1 horizon, Table 3 values; uniform starts for the first 30 episodes (appendix A.3).
name: ant_maze
max_episode_steps: 2000
gestation_period: 1
initiation_period: 0
buffer_length: 750
option_timeout: 100
branching_factor: 1
uniform_start_episodes: 30
