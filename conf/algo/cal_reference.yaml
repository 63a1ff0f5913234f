# CAL with SDQ-CAL's own values (the spec's cal_reference_defaults ablation): gamma 0.98, lr 3e-4 for every
# network, orthogonal init with zero biases. Its 25e3 random steps are a budget value: add budget.start_steps=25000.
defaults:
  - /schemas/algo/cal_reference@_here_  # the structured config of rdr/algos (rdr/commands/hydra_config.py)
name: cal_reference
