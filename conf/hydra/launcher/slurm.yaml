# Submit the jobs of a multirun to a SLURM cluster (hydra-submitit-launcher), one job each:
#   python train.py -m hydra/launcher=slurm hydra.launcher.partition=gpu method=fmnet structure=all
# Logs and submission scripts go to ${hydra.sweep.dir}/.submitit/<job id>/.
# Point paths.data_dir / paths.log_dir (KNEEFM_DATA_DIR, KNEEFM_ROOT) at a shared file system so
# that every job sees the data and the registration cache.
defaults:
  - submitit_slurm

# SLURM partition (queue); null = the cluster's default
partition: null
# wall-clock limit per job, minutes
timeout_min: 240
# CPU cores per job (set n_jobs of the run to the same number)
cpus_per_task: 8
# memory per node, GB
mem_gb: 32
# one task per job
tasks_per_node: 1
nodes: 1
# GPUs per node for learned methods (method=fmnet with trainer=gpu):
# gpus_per_node: 1
# account / QOS / constraint if the cluster needs them:
# account: null
# qos: null
# constraint: null
# at most this many jobs of the array run at once
array_parallelism: 32
# shell lines run in the job before the command, e.g. activating the environment:
# setup:
#   - source .venv/bin/activate
