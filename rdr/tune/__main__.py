"""python -m rdr.tune: search beta (and any other config key) with Optuna; every trial's runs are normal runs.

    python -m rdr.tune --study beta_nav --trials 20 --beta 1e-4:1e-1 env=nav2d_v1 budget=demo algo=darc
    python -m rdr.tune --study beta_nu --trials 40 --beta 1e-4:1e-1 --param algo.nu=float:0.05:0.2 \\
        --seeds 0,1,2 --n-jobs 2 algo=darc env=nav2d_v1 budget=demo

Several tasks (--envs a,b) are averaged on normalised returns: every task needs a range (--reference TASK=LOW:HIGH;
2DNav-v1's is built in).

The study lives in RUN_ROOT/STUDY/study.db (SQLite) beside its runs; rerunning the same command resumes it.
See docs/analysis.md ("Tuning beta") for the spec syntax, the objective, pruning and resuming.
"""

import os

# As in launch.py (see there): set before torch is imported; OpenMP threads sleep instead of spinning.
if not {"OMP_WAIT_POLICY", "GOMP_SPINCOUNT"} & set(os.environ):
    os.environ["OMP_WAIT_POLICY"] = "PASSIVE"

import argparse  # noqa: E402
import sys  # noqa: E402
from collections.abc import Sequence  # noqa: E402

from rdr.messages import extras  # noqa: E402
from rdr.tune.score import REFERENCES  # noqa: E402


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m rdr.tune", description=__doc__,
                                epilog='Needs the tune extra: pip install -e ".[tune]"',
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("overrides", nargs="*", help="fixed Hydra overrides of every run, e.g. env=nav2d_v1 budget=demo")
    p.add_argument("--study", required=True, help="the study's name; also the sweep name of its runs")
    p.add_argument("--trials", type=int, default=20, help="trials the study should hold when done (default 20)")
    p.add_argument("--beta", metavar="LOW:HIGH", help="search beta log-uniformly in [LOW, HIGH]")
    p.add_argument("--param", action="append", default=[], metavar="KEY=KIND:ARGS",
                   help="search another key: KIND float:LOW:HIGH, log:LOW:HIGH, int:LOW:HIGH or cat:V1,V2,...")
    p.add_argument("--envs", help="tasks each trial runs (env config names, comma-separated); default: the config's")
    p.add_argument("--seeds", help="seeds each trial runs on every task (comma-separated); default: the config's")
    p.add_argument("--reference", action="append", default=[], metavar="TASK=LOW:HIGH",
                   help="normalise TASK's final return as (R - LOW) / (HIGH - LOW); built in: "
                        + ", ".join(f"{k}={lo}:{hi}" for k, (lo, hi) in REFERENCES.items()))
    p.add_argument("--raw", action="store_true", help="score a one-task study by its raw final return")
    p.add_argument("--n-jobs", type=int, default=1, help="trials in parallel, one process and one torch thread each")
    p.add_argument("--sampler", choices=("tpe", "random"), default="tpe")
    p.add_argument("--seed", type=int, default=0, help="the sampler's seed")
    p.add_argument("--startup-trials", type=int, default=10, help="random trials before TPE models the results")
    p.add_argument("--pruner", choices=("median", "halving", "none"), default="median")
    p.add_argument("--prune-after", type=int, default=3, help="finished trials before the median pruner prunes")
    p.add_argument("--warmup-steps", type=int, default=0,
                   help="env steps of a trial before it may be pruned (halving: its minimum resource)")
    p.add_argument("--heartbeat", type=int, default=60,
                   help="seconds between a trial's heartbeats; a trial silent for two is taken as killed and retried")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = parser().parse_intermixed_args(argv)  # options and overrides in any order
    missing = extras.missing("python -m rdr.tune", "optuna", "sqlalchemy")
    if missing:
        print(f"error: {missing}\nnothing was run or created.", file=sys.stderr)
        return 2
    from rdr.tune import command  # imports optuna

    try:
        return command.run(args)
    except KeyboardInterrupt:  # the trial's run saved a checkpoint at this step (or said why not)
        print("\ninterrupted (Ctrl-C): rerun the same command to resume the study and its interrupted trial",
              file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
