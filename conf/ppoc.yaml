# PPOC, the DSC paper's Option-Critic baseline (section 4.1, Figure 1(a)). Choose a task: python recipes/ppoc.py +task=point_maze
# The task's settings come from conf/task/<name>.yaml (the horizon; the DSC-only keys are unused here) and PPOC's
# reward setting for the task from conf/ppoc_task/<name>.yaml. Every value below and in the schema
# (torchrl_dsc/baselines/ppoc/config.py, each hyperparameter with its source) can be overridden:
# seed=3 agent.n_options=4 agent.rollout_steps=1024 ...
defaults:
  - ppoc_schema
  - optional ppoc_task: ${task}
  - _self_

method: ppoc

hydra:
  run:
    dir: outputs/${method}/${oc.select:task.name,no_task}/seed${seed}_${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/${method}/${oc.select:task.name,no_task}/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}_seed${seed}
  job:
    chdir: false
  # Hydra's record of a launch: .hydra in a new run directory, .hydra/relaunch_<time> in one that has a record (a
  # resume), so .hydra/overrides.yaml keeps the first command line (recipes/_common.py: launch_record)
  output_subdir: ${dsc_launch_record:${hydra.runtime.output_dir}}
