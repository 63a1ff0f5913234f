# DARC (Lyu et al., AAAI 2022): double actors, regularised critics. nu per task comes from conf/algo_env/.
defaults:
  - /schemas/algo/darc@_here_  # the structured config of rdr/algos (rdr/commands/hydra_config.py)
name: darc
