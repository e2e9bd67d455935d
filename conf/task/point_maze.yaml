# Point-Maze (U-maze): Table 1 horizon and Table 3 values.
name: point_maze
max_episode_steps: 1000
gestation_period: 5
initiation_period: 1
buffer_length: 20
option_timeout: 100
branching_factor: 1
