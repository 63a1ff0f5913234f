# Seconds: proves a configuration runs end to end (tests, CI). Learns nothing.
defaults:
  - budget_schema
name: smoke
total_steps: 600
start_steps: 200
eval_every: 200
eval_episodes: 2
final_window: 200
checkpoint_every: 300
log_every: 50
