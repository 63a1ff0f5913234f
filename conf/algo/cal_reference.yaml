# CAL with SDQ-CAL's own values (the spec's cal_reference_defaults ablation): gamma 0.98, lr 3e-4 for every
# network, orthogonal init with zero biases. Its 25e3 random steps are a budget value: add budget.start_steps=25000.
defaults:
  - cal_reference_schema
name: cal_reference
