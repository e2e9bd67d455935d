# Send every job of a multirun to Slurm through the submitit launcher (pip install -e ".[launchers]"):
#   python recipes/dsc.py -m hydra/launcher=slurm +task=point_maze seed=0,1,2,3,4 hydra.launcher.partition=<name>
# Each job trains one seed with 2 CPU threads; resume=auto lets a requeued (preempted) job continue its run.
defaults:
  - submitit_slurm

timeout_min: 2880
cpus_per_task: 2
tasks_per_node: 1
mem_gb: 16
nodes: 1
array_parallelism: 32
name: ${hydra.job.name}
