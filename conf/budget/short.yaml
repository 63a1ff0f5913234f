# The paper's protocol scaled by 1/5: for a workstation (hours, not days).
defaults:
  - /schemas/budget@_here_  # rdr.config.schema.BudgetConfig (rdr/commands/hydra_config.py)
name: short
total_steps: 200000
start_steps: 2000
eval_every: 2000
eval_episodes: 10
final_window: 20000
checkpoint_every: 10000
