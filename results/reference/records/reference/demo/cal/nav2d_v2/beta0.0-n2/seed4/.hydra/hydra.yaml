hydra:
  run:
    dir: ${run_root}/${sweep}/${rdr_run_path:${budget.name},${algo.name},${env.name},${beta},${n_actors},${algo.default_actors},${seed},${hydra.job.override_dirname}}
  sweep:
    dir: ${run_root}/${sweep}
    subdir: ${rdr_run_path:${budget.name},${algo.name},${env.name},${beta},${n_actors},${algo.default_actors},${seed},${hydra.job.override_dirname}}
  launcher:
    _target_: hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher
    n_jobs: ${rdr_local_jobs:${device},${jobs_per_gpu}}
    backend: null
    prefer: processes
    require: null
    verbose: 0
    timeout: null
    pre_dispatch: 2*n_jobs
    batch_size: auto
    temp_folder: null
    max_nbytes: null
    mmap_mode: r
  sweeper:
    _target_: hydra_plugins.rdr_sweeper.union_sweeper.UnionSweeper
    max_batch_size: null
    params: null
    grids:
    - algo: td3,sac
      beta: 0
      seed: range(5)
    - seed: range(5)
      algo: darc,cal
      beta: 0,0.0001,0.001,0.01
    dry_run: false
  help:
    app_name: rdr-train
    header: '${hydra.help.app_name} is powered by Hydra.

      '
    footer: 'Powered by Hydra (https://hydra.cc)

      Use --hydra-help to view Hydra specific help

      '
    template: "rdr-train (or python launch.py in the clone): train one run, or with\
      \ -m a sweep, of the RDR platform.\n\n  rdr-train algo=cal env=ant_nav beta=0.01\
      \ seed=3 budget=short\n  rdr-train -m algo=darc,cal beta=0,0.001 seed=0,1,2\
      \ launcher=local\n  rdr-train -m experiment=table1 hydra.sweeper.dry_run=true\
      \   # each job's state and cost; runs nothing\n\n== Config groups (pick one:\
      \ GROUP=OPTION) ==\n\n${rdr_config_groups:}\n\n== Config (the defaults; override\
      \ any key: KEY=VALUE) ==\n\n$CONFIG\nHydra's own options: --hydra-help. Results:\
      \ rdr-analysis --help. Videos: rdr-render --help."
  hydra_help:
    template: 'Hydra (${hydra.runtime.version})

      See https://hydra.cc for more info.


      == Flags ==

      $FLAGS_HELP


      == Configuration groups ==

      Compose your configuration from those groups (For example, append hydra/job_logging=disabled
      to command line)


      $HYDRA_CONFIG_GROUPS


      Use ''--cfg hydra'' to Show the Hydra config.

      '
    hydra_help: ???
  hydra_logging:
    version: 1
    formatters:
      simple:
        format: '[%(asctime)s][HYDRA] %(message)s'
    handlers:
      console:
        class: logging.StreamHandler
        formatter: simple
        stream: ext://sys.stdout
    root:
      level: INFO
      handlers:
      - console
    loggers:
      logging_example:
        level: DEBUG
    disable_existing_loggers: false
  job_logging:
    version: 1
    formatters:
      simple:
        format: '[%(asctime)s][%(name)s][%(levelname)s] - %(message)s'
    handlers:
      console:
        class: logging.StreamHandler
        formatter: simple
        stream: ext://sys.stdout
      file:
        class: logging.FileHandler
        formatter: simple
        filename: ${hydra.runtime.output_dir}/${hydra.job.name}.log
    root:
      level: INFO
      handlers:
      - console
      - file
    disable_existing_loggers: false
  env: {}
  mode: MULTIRUN
  searchpath: []
  callbacks:
    validate:
      _target_: rdr.validation.ValidateBeforeLaunch
    progress:
      _target_: rdr.progress.SweepProgress
  output_subdir: .hydra_pending
  overrides:
    hydra:
    - hydra.mode=MULTIRUN
    task:
    - seed=4
    - algo=cal
    - beta=0
    - experiment=reference
    - launcher=local
    - progress=False
  job:
    name: launch
    chdir: false
    override_dirname: ''
    id: launch_46
    num: 46
    config_name: config
    env_set: {}
    env_copy: []
    config:
      override_dirname:
        kv_sep: '='
        item_sep: ','
        exclude_keys: ${rdr_unsegmented_keys:}
  runtime:
    version: 1.3.8
    version_base: '1.3'
    cwd: /work/ref
    config_sources:
    - path: hydra.conf
      schema: pkg
      provider: hydra
    - path: /work/ref/conf
      schema: file
      provider: main
    - path: ''
      schema: structured
      provider: schema
    output_dir: /work/ref/runs/reference/demo/cal/nav2d_v2/beta0.0-n2/seed4
    choices:
      launcher: local
      experiment: reference
      budget: demo
      env: nav2d_v2
      algo: cal
      algo_env: cal_nav2d_v2
      hydra/env: default
      hydra/callbacks: null
      hydra/job_logging: default
      hydra/hydra_logging: default
      hydra/hydra_help: default
      hydra/help: default
      hydra/sweeper: union
      hydra/launcher: joblib
      hydra/output: default
  verbose: false
