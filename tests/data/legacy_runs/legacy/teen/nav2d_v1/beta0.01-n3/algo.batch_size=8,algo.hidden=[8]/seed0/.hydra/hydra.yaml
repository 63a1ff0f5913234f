hydra:
  run:
    dir: ${run_root}/${sweep}/${rdr_run_path:${algo.name},${env.name},${beta},${n_actors},${algo.default_actors},${seed},${hydra.job.override_dirname}}
  sweep:
    dir: ${run_root}/${sweep}
    subdir: ${rdr_run_path:${algo.name},${env.name},${beta},${n_actors},${algo.default_actors},${seed},${hydra.job.override_dirname}}
  launcher:
    _target_: hydra._internal.core_plugins.basic_launcher.BasicLauncher
  sweeper:
    _target_: hydra_plugins.rdr_sweeper.union_sweeper.UnionSweeper
    max_batch_size: null
    params: null
    grids: []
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
  mode: RUN
  searchpath: []
  callbacks:
    validate:
      _target_: rdr.validation.ValidateBeforeLaunch
    progress:
      _target_: rdr.progress.SweepProgress
  output_subdir: .hydra_pending
  overrides:
    hydra:
    - hydra.mode=RUN
    task:
    - device=cpu
    - budget=smoke
    - algo.hidden=[8]
    - algo.batch_size=8
    - threads=1
    - trajectory_starts=0
    - progress=false
    - run_root=/tmp/legacy
    - sweep=legacy
    - algo=teen
    - n_actors=3
    - beta=0.01
  job:
    name: launch
    chdir: false
    override_dirname: algo.batch_size=8,algo.hidden=[8]
    id: ???
    num: ???
    config_name: config
    env_set: {}
    env_copy: []
    config:
      override_dirname:
        kv_sep: '='
        item_sep: ','
        exclude_keys:
        - algo
        - env
        - beta
        - n_actors
        - seed
        - budget
        - sweep
        - run_root
        - device
        - jobs_per_gpu
        - threads
        - progress
        - keep_checkpoint
        - trajectory_starts
        - trajectory_every
        - budget.checkpoint_every
        - budget.log_every
        - retry
        - experiment
        - launcher
        - logger
  runtime:
    version: 1.3.8
    version_base: '1.3'
    cwd: /work/main
    config_sources:
    - path: hydra.conf
      schema: pkg
      provider: hydra
    - path: /work/main/conf
      schema: file
      provider: main
    - path: ''
      schema: structured
      provider: schema
    output_dir: /tmp/legacy/legacy/teen/nav2d_v1/beta0.01-n3/algo.batch_size=8,algo.hidden=[8]/seed0
    choices:
      launcher: null
      experiment: null
      budget: smoke
      env: nav2d_v1
      algo: teen
      algo_env: teen_nav2d_v1
      hydra/env: default
      hydra/callbacks: null
      hydra/job_logging: default
      hydra/hydra_logging: default
      hydra/hydra_help: default
      hydra/help: default
      hydra/sweeper: union
      hydra/launcher: basic
      hydra/output: default
  verbose: false
