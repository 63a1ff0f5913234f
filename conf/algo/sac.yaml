# SAC v2 (Haarnoja et al. 2018, arXiv 1812.05905): twin Q, automatic temperature; single actor, reference only.
defaults:
  - /schemas/algo/sac@_here_  # the structured config of rdr/algos (rdr/commands/hydra_config.py)
name: sac
