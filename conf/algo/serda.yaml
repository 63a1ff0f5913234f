# SER-DA (Xu et al., IEEE TNNLS 2025): two-stage selective replay over a double-actor base method.
# A RECONSTRUCTION (no public code or full text; docs/algorithms-double-actor.md): K-means clusters of replay states,
# per-actor JS divergence of stored vs behaviour actions, p_c ~ n_c exp(-JS / T), half of each batch uniform.
# Base: algo.base=darc|gd3|tddr; the base's own values go in algo.base_params, e.g. '+algo.base_params.nu=0.15'.
# Each base keeps its per-task values (conf/algo_env/<base>_<env>.yaml, e.g. DARC's nu 0.15 on Hopper): they
# land in algo.base_task_params.<base>, and algo.base_params win over them.
defaults:
  - /schemas/algo/serda@_here_  # the structured config of rdr/algos (rdr/commands/hydra_config.py)
  - optional /algo_env@base_task_params.darc: darc_${env}
  - optional /algo_env@base_task_params.gd3: gd3_${env}
  - optional /algo_env@base_task_params.tddr: tddr_${env}
  - _self_
name: serda
