# SER-DA (Xu et al., IEEE TNNLS 2025): two-stage selective replay over a double-actor base method.
# A RECONSTRUCTION (no public code or full text; ../shared/specs section 6): K-means clusters of replay states,
# per-actor JS divergence of stored vs behaviour actions, p_c ~ n_c exp(-JS / T), half of each batch uniform.
# Base: algo.base=darc|gd3|tddr; the base's own values go in algo.base_params, e.g. '+algo.base_params.nu=0.15'.
defaults:
  - serda_schema
name: serda
