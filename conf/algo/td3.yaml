# TD3 (Fujimoto et al., ICML 2018) with the RDR paper's shared hyperparameters; single actor, reference only.
defaults:
  - /schemas/algo/td3@_here_  # the structured config of rdr/algos (rdr/commands/hydra_config.py)
name: td3
