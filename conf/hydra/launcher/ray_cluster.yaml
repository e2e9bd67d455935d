# Run every job of a multirun as a task on a Ray cluster (pip install -e ".[launchers]"; `ray start` beforehand):
#   python recipes/dsc.py -m hydra/launcher=ray_cluster +task=point_maze seed=0,1,2,3,4
defaults:
  - ray

ray:
  init:
    address: auto
  remote:
    num_cpus: 2
