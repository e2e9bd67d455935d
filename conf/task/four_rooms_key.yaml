# Four Rooms with Lock and Key: Table 1 horizon and Table 3 values.
name: four_rooms_key
max_episode_steps: 5000
gestation_period: 10
initiation_period: 10
buffer_length: 20
option_timeout: 150
branching_factor: 1
