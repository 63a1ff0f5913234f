# Compose: python launch.py algo=cal env=ant_nav beta=0.01 seed=3 budget=short
# The run's top-level knobs (beta, n_actors, seed, device, sweep, ...) and their defaults are the schema's,
# rdr/config/schema.py Config, with a comment on each that needs one (`python launch.py --help` lists them); this file sets only what differs.
defaults:
  - schema
  - algo: darc
  - env: nav2d_v1
  - budget: demo
  - optional algo_env: ${algo}_${env}
  - logger: [csv]     # tracking backends, several at once: logger=[csv,tensorboard,wandb,mlflow]
  - _self_
  - experiment: null  # a paper grid, e.g. experiment=table3; after _self_ so it can set the sweep name
  - launcher: null    # local (joblib, one job per core), slurm, submitit_local; null = one job after another
  - override hydra/sweeper: union  # checks every job before any runs; unions of grids (hydra_plugins/)

threads: ${rdr_default_threads:}  # torch threads per run: 2, or 1 on one core (rdr/config/schema.py; the parallel
                                   # launchers set 1 per job; null = torch's default, all cores)

hydra:
  job:
    name: launch  # the run's log file, launch.log, whether launch.py or rdr-train started it
    chdir: false
    config:
      override_dirname:
        # The overrides that add no run-path segment: those the path spells already, config-group choices, and
        # the keys that do not change what a run computes (rdr/config/identity.py, unsegmented_keys). Any other
        # override (algo.nu=0.2, budget.total_steps=3000) becomes a path segment, so sweeping it gives each
        # value its own run directory.
        exclude_keys: ${rdr_unsegmented_keys:}
  help:  # --help; the groups and their descriptions come from the yaml files (rdr/config/confhelp.py)
    app_name: rdr-train
    template: |-
      rdr-train (or python launch.py in the clone): train one run, or with -m a sweep, of the RDR platform.

        rdr-train algo=cal env=ant_nav beta=0.01 seed=3 budget=short
        rdr-train -m algo=darc,cal beta=0,0.001 seed=0,1,2 launcher=local
        rdr-train -m experiment=table1 hydra.sweeper.dry_run=true   # each job's state and cost; runs nothing

      == Config groups (pick one: GROUP=OPTION) ==

      ${rdr_config_groups:}

      == Config (the defaults; override any key: KEY=VALUE) ==

      $CONFIG
      Hydra's own options: --hydra-help. Results: rdr-analysis --help. Videos: rdr-render --help.
  # A single run is validated before Hydra creates its directory (a sweep: by the sweeper, before any job).
  callbacks:
    validate:
      _target_: rdr.setup.validation.ValidateBeforeLaunch
    progress:  # a sweep prints one line per finished job and the count done/total (rdr/commands/sweep_progress.py)
      _target_: rdr.commands.sweep_progress.SweepProgress
  # Hydra writes its .hydra files here first; the run moves them to .hydra only once it has checked that
  # the directory holds no other experiment, so a refused rerun never overwrites a record.
  output_subdir: .hydra_pending
  run:
    dir: ${run_root}/${sweep}/${rdr_run_path:${budget.name},${algo.name},${env.name},${beta},${n_actors},${algo.default_actors},${seed},${hydra.job.override_dirname}}
  sweep:
    dir: ${run_root}/${sweep}
    subdir: ${rdr_run_path:${budget.name},${algo.name},${env.name},${beta},${n_actors},${algo.default_actors},${seed},${hydra.job.override_dirname}}
