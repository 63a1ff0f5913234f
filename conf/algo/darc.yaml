# DARC (Lyu et al., AAAI 2022): double actors, regularised critics. nu per task comes from conf/algo_env/.
defaults:
  - darc_schema
name: darc
