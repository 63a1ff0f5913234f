algo:
  name: td3
  default_actors: 1
  hidden:
  - 8
  actor_lr: 0.001
  critic_lr: 0.001
  gamma: 0.99
  tau: 0.005
  batch_size: 8
  buffer_size: 1000000
  policy_freq: 2
  expl_noise: 0.1
  policy_noise: 0.2
  noise_clip: 0.5
env:
  name: nav2d_v1
  id: RDR/Nav2D-v1
  max_episode_steps: 1000
  task_mode: fixed
  kwargs: {}
budget:
  name: smoke
  total_steps: 300
  start_steps: 100
  eval_every: 100
  eval_episodes: 1
  final_window: 100
  checkpoint_every: 100
  log_every: 50
beta: 0.0
n_actors: null
seed: 0
device: cpu
jobs_per_gpu: 4
compile: false
threads: 1
sweep: legacy
run_root: /tmp/legacy
progress: false
keep_checkpoint: false
trajectory_starts: 0
trajectory_every: null
retry: null
logger:
  csv: {}
  tensorboard: null
  wandb: null
  mlflow: null
