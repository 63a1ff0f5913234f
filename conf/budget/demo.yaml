# The default experiment: a few minutes on a 2-core laptop CPU, long enough to learn 2DNav-v1.
defaults:
  - /schemas/budget@_here_  # rdr.config.schema.BudgetConfig (rdr/commands/hydra_config.py)
name: demo
total_steps: 10000
start_steps: 1000
eval_every: 1000
eval_episodes: 10
final_window: 2000
checkpoint_every: 5000
log_every: 250
