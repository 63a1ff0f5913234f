# @package _global_
# SLURM through submitit: one array job per sweep. Override any value on the command line, e.g.
#   python launch.py -m launcher=slurm hydra.launcher.partition=gpu hydra.launcher.gpus_per_node=1 device=cuda ...
# On preemption or at the time limit SLURM signals the job (submitit's USR2, signal_delay_s before the end):
# the run checkpoints between two steps, submitit requeues it, and the requeued job resumes exactly.
defaults:
  - override /hydra/launcher: submitit_slurm

threads: ${hydra:launcher.cpus_per_task}

hydra:
  launcher:
    timeout_min: 2880        # 48 h; a 1M-step run of a double-actor method needs roughly a day on 2 cores
    cpus_per_task: 2
    mem_gb: 16               # a 1M-transition Humanoid buffer is 2.7 GiB; the rest is headroom
    gpus_per_node: 0
    tasks_per_node: 1
    nodes: 1
    array_parallelism: 64    # jobs of the array running at once
    max_num_timeout: 20      # requeues allowed after time-outs; each resumes from its checkpoint
    signal_delay_s: 180      # time between the warning signal and the kill: enough for a checkpoint
    partition: null
    submitit_folder: ${hydra.sweep.dir}/.submitit/%j
