# Hierarchical Actor-Critic (Levy et al., ICLR 2019), the paper's hierarchical baseline (Figure 1(b)).
# Choose a task: python recipes/hac.py +task=point_maze
# HAC's keys, each with its source, are in the schema torchrl_dsc/baselines/hac_config.py (HACConfig); the task
# files, the logger and the run keys are DSC's. Override any of them: seed=3 hac.levels=3 hac.subgoal_horizon=10 ...
defaults:
  - hac_schema
  - _self_

method: hac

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
