# CMAES: the CEM-RL loop (Pourchot & Sigaud, ICLR 2019; apourchot/CEM-RL) with separable CMA-ES as the
# search distribution: n_actors individuals (10), the first algo.n_grad (null = half) get TD3 gradient
# steps against the shared twin critic, one episode each, fitness = return; evaluation: the mean.
# algo.es: sigma_init (C_init, a per-parameter variance, 1e-3), step_size_init (1), antithetic (true).
defaults:
  - /schemas/algo/cmaes@_here_  # the structured config of rdr/algos (rdr/commands/hydra_config.py)
name: cmaes
