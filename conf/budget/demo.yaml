# The default experiment: minutes on a laptop CPU, long enough to learn 2DNav-v1.
defaults:
  - budget_schema
name: demo
total_steps: 20000
start_steps: 2000
eval_every: 2000
eval_episodes: 10
final_window: 4000
checkpoint_every: 5000
log_every: 250
