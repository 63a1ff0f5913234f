algo:
  name: cal
  default_actors: 2
  hidden:
  - 8
  actor_lr: 0.001
  critic_lr: 0.001
  gamma: 0.99
  tau: 0.005
  batch_size: 8
  buffer_size: 1000000
  policy_freq: 1
  expl_noise: 0.1
  policy_noise: 0.2
  noise_clip: 0.5
  cal_beta: 0.019
  pure_al: false
  orthogonal_init: false
env:
  name: nav2d_v1
  id: RDR/Nav2D-v1
  max_episode_steps: 1000
  task_mode: fixed
  kwargs: {}
budget:
  name: smoke
  total_steps: 200
  start_steps: 100
  eval_every: 100
  eval_episodes: 1
  final_window: 100
  checkpoint_every: 100
  log_every: 50
beta: 0.001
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
