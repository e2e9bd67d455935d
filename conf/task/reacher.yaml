# Fixed Reacher: Table 1 horizon and Table 3 values.
name: reacher
max_episode_steps: 500
gestation_period: 5
initiation_period: 3
buffer_length: 20
option_timeout: 150
branching_factor: 1
