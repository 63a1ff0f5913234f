# Seconds: proves a configuration runs end to end (tests, CI). Learns nothing.
defaults:
  - /schemas/budget@_here_  # rdr.config.schema.BudgetConfig (rdr/commands/hydra_config.py)
name: smoke
total_steps: 300
start_steps: 100
eval_every: 100
eval_episodes: 1
final_window: 100
checkpoint_every: 100
log_every: 50
