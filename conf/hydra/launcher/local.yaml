# Seeds in parallel on this machine (joblib, one process per job):
#   python recipes/dsc.py -m hydra/launcher=local +task=point_maze seed=0,1,2,3,4
defaults:
  - joblib

n_jobs: 2
