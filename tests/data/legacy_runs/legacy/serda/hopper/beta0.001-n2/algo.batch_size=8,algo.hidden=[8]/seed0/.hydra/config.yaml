algo:
  name: serda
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
  clusters: 10
  refit_every: 5000
  fit_subsample: 50000
  kmeans_batch: 1024
  kmeans_iters: 100
  js_every: 1000
  js_samples: 256
  js_bins: 20
  temperature: 0.06931471805599453
  rho: 0.5
  base: darc
  base_params: {}
  base_task_params:
    darc:
      nu: 0.15
env:
  name: hopper
  id: Hopper-v5
  max_episode_steps: null
  task_mode: null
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
