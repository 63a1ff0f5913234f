# @package _global_
# Fig. 3: learning curves on the four MuJoCo tasks of CAL, SER-DA, CCEP and CEPG without (beta 0) and
# with RDR (beta 0.001), 5 seeds: 160 runs. These are a subset of Table I's runs: with runs/table1 at
# hand, `python -m analysis figure 3 runs/table1 --out figures` draws the figure without this sweep.
#   python launch.py -m experiment=fig3 && python -m analysis figure 3 runs/fig3 --out figures
defaults:
  - override /budget: paper

sweep: fig3

hydra:
  sweeper:
    params:
      algo: cal,serda,ccep,cepg
      env: halfcheetah,hopper,walker2d,humanoid
      beta: 0,0.001
      seed: range(5)
