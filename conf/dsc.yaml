# Deep skill chaining. Choose a task: python recipes/dsc.py +task=point_maze
# Every value below (and in the schema torchrl_dsc/config.py) can be overridden: seed=3 agent.actor_lr=3e-4 ...
defaults:
  - dsc_schema
  - _self_
  - exploration: paper  # or exploration=original: the original code's OU noise and critic weight decay

method: dsc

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
