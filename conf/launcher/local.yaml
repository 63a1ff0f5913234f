# @package _global_
# Parallel runs on one machine: joblib (loky) with one job per CPU core and one torch thread per job; on
# CUDA (device=auto) at most jobs_per_gpu jobs per GPU, each on its own GPU slot (rdr/setup/devices.py).
# loky reuses worker processes across jobs, so the thread count is set inside each task (threads=1).
#   python launch.py -m launcher=local algo=darc,cal seed=0,1,2,3
defaults:
  - override /hydra/launcher: joblib

threads: 1

hydra:
  launcher:
    n_jobs: ${rdr_local_jobs:${device},${jobs_per_gpu}}
