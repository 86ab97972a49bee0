# Slurm through submitit: `python train.py -m hydra/launcher=slurm hydra.launcher.partition=NAME ...`
# One job per sweep point, one CPU each (the runs are single-threaded); DDPG jobs that need the
# same policy share it through the file-locked cache, so put policy_cache on a shared filesystem.
defaults:
  - submitit_slurm

timeout_min: 60          # the quick DDPG preset trains in about 4 minutes; evaluations take seconds
cpus_per_task: 1
tasks_per_node: 1
mem_gb: 4
nodes: 1
partition: null          # set your cluster's partition
array_parallelism: 64
setup:
  - export OMP_NUM_THREADS=1
