# TDDR (Chen et al., Neural Networks 2025): double actors; per sample, the target actor whose bootstrap has
# the smaller |TD error| against min_m Q'_m(s, a) gives the critic target. No extra hyperparameters.
defaults:
  - /schemas/algo/tddr@_here_  # the structured config of rdr/algos (rdr/commands/hydra_config.py)
name: tddr
