# CAL = SDQ-CAL (Li et al., arXiv 2205.03819): no target actors, crossed critic targets, conservative
# advantage term (beta_CAL 0.019), acting by the sum of all critics, one shared batch. The RDR paper's shared
# gamma 0.99 / lr 1e-3 / 256-256 / default init; the reference's own values are algo=cal_reference.
defaults:
  - /schemas/algo/cal@_here_  # the structured config of rdr/algos (rdr/commands/hydra_config.py)
name: cal
