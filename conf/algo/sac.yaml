# SAC v2 (Haarnoja et al. 2018, arXiv 1812.05905): twin Q, automatic temperature; single actor, reference only.
defaults:
  - sac_schema
name: sac
