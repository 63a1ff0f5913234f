# TEEN (Li et al., NeurIPS 2023), RECONSTRUCTED: no public code, only the abstract; see
# docs/algorithms-ensemble-evolutionary.md. N TD3 members, each with its own twin critic and minibatch,
# one member per episode, evaluation by the mean action.
# algo.teen_variant: full (default) adds the discriminator bonus alpha * log D(k|s,a) (<= 0) to member
# k's reward; no_disc is the plain ensemble. algo.alpha: 0.05 (navigation, the paper's TEEN
# tasks); the spec suggests 0.2 for MuJoCo locomotion.
defaults:
  - /schemas/algo/teen@_here_  # the structured config of rdr/algos (rdr/commands/hydra_config.py)
name: teen
