# @package _global_
# The reference reproduction published in results/reference/: the user's example sweep on 2DNav-v2, the task
# whose scale the demo budget shares with the paper's. DARC and CAL at four betas (0 = the base method), TD3
# and SAC as single-actor references, 5 seeds, the demo budget (10k steps, 1% of the paper's 1M): 50 runs.
#   python launch.py -m experiment=reference launcher=local
#   python -m analysis report runs/reference --out results/reference
# launcher=local runs one job per core, one torch thread each. The references come first and the seed
# varies slowest within the DARC/CAL grid, so a partly finished sweep holds whole seeds of every cell.
defaults:
  - override /budget: demo
  - override /env: nav2d_v2

sweep: reference

hydra:
  sweeper:
    grids:
      - algo: td3,sac
        beta: 0
        seed: range(5)
      - seed: range(5)
        algo: darc,cal
        beta: 0,0.0001,0.001,0.01
