# Your own env (README "Your own environment"). Give at least task.env and task.goal, e.g. gymnasium's
# MountainCarContinuous-v0, whose goal is position >= 0.45 with velocity >= 0 (observation entries 0 and 1):
#   python recipes/dsc.py +task=custom task.name=mountain_car task.env=MountainCarContinuous-v0 \
#       'task.goal={_target_:torchrl_dsc.envs.GoalBox,indices:[0,1],low:[0.45,0.0]}' task.max_episode_steps=999
# Observations are cast to float32 and actions scaled to the env's bounds (torchrl_dsc.envs.prepare_env).
name: custom  # names the run directory and the checkpoint's task: letters, digits and '_'
# a gymnasium id, or {_target_: ...} returning a TorchRL EnvBase or a gymnasium.Env, e.g.
# {_target_: torchrl.envs.GymEnv, env_name: MountainCarContinuous-v0} or {_target_: my_package.make_env, ...}
env: null
# the goal test 1_g, obs [..., obs_dim] -> bool [...]: torchrl_dsc.envs.GoalBox (a box, sides may be open),
# torchrl_dsc.envs.GoalTest (a ball around a fixed centre), torchrl_dsc.envs.ObservedGoalTest (a ball around a goal
# the observation carries), or your own function: {_target_: my_package.reached, _partial_: true}
goal: null
features: null  # observation indices the initiation classifiers see (null: all of them)
# the start states chaining must cover: reset (the distinct observations of start_samples resets of the env) or a
# list of observations, e.g. [[-0.5, 0.0]]; test rollouts start from the env's own reset either way
starts: reset
start_samples: 10
observation_key: observation
max_episode_steps: 1000  # the horizon: episodes are truncated here (an env's own shorter time limit comes first)
# DSC's settings, Table 3's usual values
gestation_period: 5
initiation_period: 1
buffer_length: 20
option_timeout: 100
branching_factor: 1
