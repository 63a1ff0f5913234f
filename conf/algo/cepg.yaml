# CEPG, assumed CEM-RL-style (no public source): the CEM-RL loop (Pourchot & Sigaud, ICLR 2019;
# apourchot/CEM-RL) with its separable CEM: n_actors individuals (10), the first algo.n_grad (null =
# half) get TD3 gradient steps against the shared twin critic, one episode each; evaluation: the mean.
# algo.es: sigma_init (initial variance 1e-3), damp (1e-3) decayed by damp_tau (0.95) towards
# damp_limit (1e-5), elitism (false), antithetic (true).
defaults:
  - /schemas/algo/cepg@_here_  # the structured config of rdr/algos (rdr/commands/hydra_config.py)
name: cepg
