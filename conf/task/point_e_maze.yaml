# Point E-Maze: two start states, a skill tree with branching factor 2 (section 3.4, Figure 6).
name: point_e_maze
max_episode_steps: 1500
gestation_period: 5
initiation_period: 1
buffer_length: 20
option_timeout: 100
branching_factor: 2
