# TD3 (Fujimoto et al., ICML 2018) with the RDR paper's shared hyperparameters; single actor, reference only.
defaults:
  - td3_schema
name: td3
