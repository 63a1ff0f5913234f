# CCEP (Li et al., AAMAS 2023; Jincate/CCEP): one centralized actor on (state, one-hot context), a
# fresh uniform context every env step, one twin critic with its second head negated, and styles
# min/max/Q1/Q2/mean for contexts 0..4 (cycled for other actor counts); evaluation: context 0.
defaults:
  - /schemas/algo/ccep@_here_  # the structured config of rdr/algos (rdr/commands/hydra_config.py)
name: ccep
