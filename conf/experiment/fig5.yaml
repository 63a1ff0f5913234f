# @package _global_
# Fig. 5: final return against the number of actors. CAL and DARC with 2, 5, 15 and 25 actors, without
# (beta 0) and with RDR (beta 0.001), on 2DNav-v1 and AntNav, 5 seeds: 160 runs.
#   python launch.py -m experiment=fig5 && python -m analysis figure 5 runs/fig5 --out figures
defaults:
  - override /budget: paper

sweep: fig5

hydra:
  sweeper:
    params:
      algo: cal,darc
      env: nav2d_v1,ant_nav
      n_actors: 2,5,15,25
      beta: 0,0.001
      seed: range(5)
