"""The training entry point, shared by `python launch.py` (the clone's conf/) and the `rdr-train` console
script (the same configs, installed as the package rdr_conf).

    rdr-train                                            # DARC + RDR on 2DNav-v1, demo budget
    rdr-train -m algo=darc,cal beta=0.01,0.001 seed=0,1,2
    rdr-train -m experiment=table1 hydra.sweeper.dry_run=true   # what the sweep would run and cost
"""

import os

# Read by OpenMP once, when torch loads, so it must be set before the import. Threads that finish a parallel
# region sleep instead of spinning: with threads > 1 on a machine that runs anything else, spinning threads take
# the cores the others need (docs/performance.md measures it). Launcher workers inherit it. A user's own
# OMP_WAIT_POLICY or GOMP_SPINCOUNT (which libgomp prefers over the policy) is left alone.
if not {"OMP_WAIT_POLICY", "GOMP_SPINCOUNT"} & set(os.environ):
    os.environ["OMP_WAIT_POLICY"] = "PASSIVE"
# Read by cuBLAS when CUDA starts: reproducible CUDA matmuls (rdr/setup/devices.py; docs/reliability.md, GPU).
os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")

import sys  # noqa: E402
from collections.abc import Sequence  # noqa: E402

import hydra  # noqa: E402

import rdr.commands.hydra_config  # noqa: E402
import rdr.run.lifecycle  # noqa: E402
import rdr.run.signals  # noqa: E402
from rdr.commands import hydra_compat, hydra_errors  # noqa: E402
from rdr.storage.records import withhold_write_from_others  # noqa: E402

PACKAGED_CONFIGS = "pkg://rdr_conf"  # conf/, installed as a package (pyproject.toml: package-dir)

rdr.commands.hydra_config.register()


def task(cfg) -> float:
    """One job: what Hydra calls for every run (module level, so the launchers can pickle it)."""
    return rdr.run.lifecycle.run(cfg)


def dry_run_without_multirun(argv: Sequence[str]) -> bool:
    """A dry run asked for without -m: Hydra would create the run directory before any check could stop it."""
    flat = [arg.replace(" ", "").lower() for arg in argv]
    dry = any(arg in ("hydra.sweeper.dry_run=true", "hydra.sweeper.dry_run=1") for arg in flat)
    return dry and not {"-m", "--multirun", "hydra.mode=multirun"} & set(flat)


def train(config_path: str = PACKAGED_CONFIGS) -> None:
    """`rdr-train ARGS` = `python launch.py ARGS`: compose the config with Hydra and train."""
    if dry_run_without_multirun(sys.argv[1:]):
        sys.exit("hydra.sweeper.dry_run=true plans a sweep: add -m (e.g. rdr-train -m ... hydra.sweeper.dry_run=true)")
    hydra_compat.allow_lazy_help()
    hydra_errors.report_explained()
    withhold_write_from_others()  # before Hydra, submitit or a worker creates anything
    try:
        hydra.main(version_base="1.3", config_path=config_path, config_name="config")(task)()
    except KeyboardInterrupt as err:  # a run that handled it said where it stopped and how to resume
        if not isinstance(err, rdr.run.signals.RunInterrupted):
            print("\ninterrupted (Ctrl-C)", file=sys.stderr)
        sys.exit(130)
