# @package hydra.launcher
# Episodes in parallel on this machine: Hydra's joblib launcher with 2 workers (one per core). On a
# cluster choose another launcher instead, e.g. hydra/launcher=submitit_slurm or hydra/launcher=ray
# (with their Hydra plugins installed); the evaluation's configs do not change.
defaults:
  - joblib
  - _self_
n_jobs: 2
