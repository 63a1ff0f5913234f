algo:
  name: darc
  default_actors: 2
  hidden:
  - 256
  - 256
  actor_lr: 0.001
  critic_lr: 0.001
  gamma: 0.99
  tau: 0.005
  batch_size: 256
  buffer_size: 1000000
  policy_freq: 1
  expl_noise: 0.1
  policy_noise: 0.2
  noise_clip: 0.5
  nu: 0.1
  reg: 0.005
env:
  name: nav2d_v2
  id: RDR/Nav2D-v2
  max_episode_steps: 1000
  task_mode: fixed
  kwargs: {}
budget:
  name: demo
  total_steps: 10000
  start_steps: 1000
  eval_every: 1000
  eval_episodes: 10
  final_window: 2000
  checkpoint_every: 5000
  log_every: 250
beta: 0.0
n_actors: null
seed: 3
device: auto
jobs_per_gpu: 4
compile: false
threads: 1
sweep: reference
run_root: runs
progress: false
keep_checkpoint: false
trajectory_starts: 3
trajectory_every: null
actor_eval_episodes: null
actor_eval_every: null
retry: null
logger:
  csv: {}
  tensorboard: null
  wandb: null
  mlflow: null
