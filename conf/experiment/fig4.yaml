# @package _global_
# Fig. 4: learning curves on the four navigation tasks of CAL and TDDR without (beta 0) and with RDR
# (beta 0.001), 5 seeds: 80 runs. A subset of Table II's runs (`python -m analysis figure 4 runs/table2`).
#   python launch.py -m experiment=fig4 && python -m analysis figure 4 runs/fig4 --out figures
defaults:
  - override /budget: paper

sweep: fig4

hydra:
  sweeper:
    params:
      algo: cal,tddr
      env: nav2d_v1,nav2d_v2,reacher_nav,ant_nav
      beta: 0,0.001
      seed: range(5)
