# @package _global_
# The submitit code path (pickled task, one process per job) on this machine: what SLURM runs, without
# SLURM. It starts every job of a batch at once, so batches are capped at the number of cores.
defaults:
  - override /hydra/launcher: submitit_local

threads: 1

hydra:
  sweeper:
    max_batch_size: ${rdr_cpu_count:}
  launcher:
    timeout_min: 600
    cpus_per_task: 1
    mem_gb: 4
    submitit_folder: ${hydra.sweep.dir}/.submitit/%j
