# Run the jobs of a multirun in parallel on this machine (hydra-joblib-launcher):
#   python train.py -m hydra/launcher=joblib_local method=icp,fm_procrustes structure=FC
# Each job also uses `n_jobs` workers for shape preparation: on a small machine pass n_jobs=1
# so that n_jobs x hydra.launcher.n_jobs stays within the cores. Jobs that run at the same time
# and need the same (not yet cached) registration both compute it (the cache is written
# atomically, so the result is still correct); run one job first to fill the cache for
# sweeps over downstream parameters such as ssm.fit.reg_weight.
defaults:
  - joblib

# concurrently running jobs (-1: all cores)
n_jobs: 2
# process-based workers (loky), each job in its own Python process
prefer: processes
# print joblib progress messages
verbose: 1
