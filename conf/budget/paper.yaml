# The paper's protocol: 1M steps, 10k uniform random steps, 10 deterministic evaluation episodes every 10k
# steps, final return = mean evaluation return over the last 100k steps.
defaults:
  - /schemas/budget@_here_  # rdr.config.schema.BudgetConfig (rdr/commands/hydra_config.py)
name: paper
total_steps: 1000000
start_steps: 10000
eval_every: 10000
eval_episodes: 10
final_window: 100000
checkpoint_every: 50000
