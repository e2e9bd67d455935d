# Fixed Reacher: Table 1 horizon and Table 3 values.
name: reacher
max_episode_steps: 500
gestation_period: 5
initiation_period: 3
buffer_length: 20
option_timeout: 150
branching_factor: 1
# The goal: the fingertip within 0.02 of the target (target_size + the finger's 0.01), the tolerance of the
# original code's gym Reacher (goal_tolerance = 0.02); into dm_control's "easy" radius (0.05 + 0.01) an arm spun by
# a constant action sweeps by chance.
target_size: 0.01
