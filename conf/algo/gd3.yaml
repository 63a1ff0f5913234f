# GD3 (Lyu et al., arXiv 2112.11216): double actors; actor i's target is the activation-weighted mean over
# K = 50 noisy copies of its own target action. Defaults: the authors' scripts (poly, beta 2, alpha 0.05).
# Other activations: algo.activation=exponential|relu|tanh (exponential + algo.act_beta from SD3's table).
defaults:
  - /schemas/algo/gd3@_here_  # the structured config of rdr/algos (rdr/commands/hydra_config.py)
name: gd3
