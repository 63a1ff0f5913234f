# @package _global_
# Table III: sensitivity to beta. CAL and DARC with RDR at beta 0.01, 0.001 and 0.0001 on 2DNav-v1 and
# AntNav, 5 seeds: 60 runs.
#   python launch.py -m experiment=table3 && python -m analysis table 3 runs/table3
defaults:
  - override /budget: paper

sweep: table3

hydra:
  sweeper:
    params:
      algo: cal,darc
      env: nav2d_v1,ant_nav
      beta: 0.01,0.001,0.0001
      seed: range(5)
