# @package _global_
# SLURM through submitit: one array job per sweep, with a watchdog (hydra_plugins/rdr_slurm). Set what your
# cluster needs on the command line, e.g.
#   python launch.py -m launcher=slurm hydra.launcher.partition=gpu hydra.launcher.account=proj \
#       hydra.launcher.gpus_per_node=1 device=cuda hydra.launcher.cluster_parallelism=40 ...
# Signals (docs/reliability.md, "SLURM"): at the time limit SLURM sends USR2 signal_delay_s before the end; the
# run checkpoints between two steps and submitit requeues the job (at most max_num_timeout times). On
# `scontrol requeue`, on a preemption and on `scancel` SLURM sends SIGTERM: the run checkpoints and exits; a
# preemption under PreemptMode=REQUEUE and `scontrol requeue` are requeued by SLURM itself, a cancelled job
# (or PreemptMode=CANCEL) is not. Every requeued job resumes exactly; a rerun of the sweep resumes the rest.
defaults:
  - override /hydra/launcher: rdr_slurm

threads: ${hydra:launcher.cpus_per_task}  # torch threads = the CPUs each job gets

hydra:
  launcher:
    timeout_min: 2880        # 48 h; a 1M-step run of a double-actor method needs roughly a day on 2 cores
    cpus_per_task: 2
    mem_gb: 16               # a 1M-transition Humanoid buffer is 2.7 GiB; the rest is headroom
    gpus_per_node: 0         # 1 with device=cuda (and a GPU partition)
    tasks_per_node: 1
    nodes: 1
    array_parallelism: 64    # jobs of the array SLURM may run at once (sbatch --array=0-N%64)
    cluster_parallelism: null  # jobs your cluster actually runs for you at once (QOS / account limits): the
                             # dry run's wall-clock uses the smaller of the two; null = array_parallelism
    max_num_timeout: 20      # requeues allowed after time limits; each resumes from its checkpoint
    signal_delay_s: 180      # USR2 this long before the time limit: enough for a checkpoint (slurmctld checks
                             # limits every 30 s, so it may come up to 30 s earlier)
    partition: null          # and account, qos: null = the cluster's defaults
    account: null
    qos: null
    poll_s: 30               # the watchdog: one squeue call this often
    result_wait_s: 60        # a job SLURM says ended, without its result file this much later, is given up
    submitit_folder: ${hydra.sweep.dir}/.submitit/%j
