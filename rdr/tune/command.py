"""`python -m rdr.tune`, past its command line: the plan checked before anything is created, the study
opened (or resumed), the trials run, the summary printed. Needs the tune extra (rdr/tune/__main__.py checks).
"""

import argparse
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path

from hydra.errors import HydraException
from joblib import Parallel, delayed
from omegaconf.errors import OmegaConfBaseException
from optuna.exceptions import ExperimentalWarning
from optuna.storages import fail_stale_trials
from optuna.trial import TrialState
from sqlalchemy.exc import SQLAlchemyError

import rdr.commands.hydra_config
from rdr.setup.validation import ConfigError
from rdr.storage.records import withhold_write_from_others
from rdr.tune import study as studies
from rdr.tune.score import REFERENCES
from rdr.tune.space import SpecError, parse_space, split_top_level


def _csv(text: str | None, name: str, cast=str) -> tuple:
    if text is None:
        return ()
    try:
        items = tuple(cast(x.strip()) for x in text.split(","))
    except ValueError:
        raise SpecError(f"--{name} {text!r}: give comma-separated {cast.__name__} values") from None
    if not all(str(x) for x in items) or len(set(items)) != len(items):
        raise SpecError(f"--{name} {text!r}: give distinct, non-empty comma-separated values")
    return items


def _references(specs: Sequence[str], envs: tuple[str, ...], raw: bool) -> dict[str, tuple[float, float]] | None:
    """The normalisation range of every task the study runs; None for a raw-return study."""
    refs = dict(REFERENCES)
    for spec in specs:
        task, _, bounds = spec.partition("=")
        try:
            low, high = (float(b) for b in bounds.split(":"))
        except ValueError:
            raise SpecError(f"--reference {spec!r}: write TASK=LOW:HIGH with two numbers") from None
        if not low < high:
            raise SpecError(f"--reference {spec!r}: LOW must be below HIGH")
        refs[task.strip()] = (low, high)
    if raw:
        if len(envs) > 1:
            raise SpecError("--raw averages raw returns, which only makes sense on one task; normalise instead")
        return None
    missing = [e for e in envs if e not in refs]
    if missing:
        raise SpecError(f"no normalisation range for {', '.join(missing)}: give --reference TASK=LOW:HIGH "
                        "(e.g. a random policy's and the best known final return), or --raw for a one-task study")
    return {env: refs[env] for env in envs}


def _check_overrides(overrides: Sequence[str], envs: tuple, seeds: tuple, searched: set[str]) -> None:
    for o in overrides:
        key, eq, value = o.partition("=")
        key = key.lstrip("+~")
        if not eq:
            raise SpecError(f"override {o!r}: write KEY=VALUE")
        if key in ("sweep", "hydra") or key.startswith("hydra."):
            raise SpecError(f"override {o!r}: {key} is set by the tuner (the study names the sweep)")
        if len(split_top_level(value)) > 1:
            raise SpecError(f"override {o!r}: fixed overrides take one value; search it with --param, "
                            "or give tasks and seeds with --envs and --seeds")
        if key in searched:
            raise SpecError(f"override {o!r}: {key} is searched; give it either fixed or as a search, not both")
        if (key == "env" and envs) or (key == "seed" and seeds):
            raise SpecError(f"override {o!r}: give {key} either as an override or with --{key}s, not both")


def _given(key: str, overrides: Sequence[str]) -> bool:
    return any(o.split("=", 1)[0].lstrip("+~") == key for o in overrides)


def make_plan(args: argparse.Namespace) -> studies.Plan:
    """Everything the study needs, checked before anything is created: specs, overrides, references, configs."""
    for name in ("trials", "n_jobs", "heartbeat"):
        if getattr(args, name) < 1:
            raise SpecError(f"--{name.replace('_', '-')} {getattr(args, name)}: must be at least 1")
    if "/" in args.study or args.study in ("", ".", ".."):
        raise SpecError(f"--study {args.study!r}: a study name is one path segment")
    space = tuple(parse_space(args.param, args.beta))
    envs, seeds = _csv(args.envs, "envs"), _csv(args.seeds, "seeds", int)
    _check_overrides(args.overrides, envs, seeds, {p.key for p in space})
    base_cfg, _ = studies.compose_run(args.overrides)
    tasks = envs or (str(base_cfg.env.name),)
    plan = studies.Plan(study=args.study, space=space, overrides=tuple(args.overrides), envs=envs, seeds=seeds,
                        references=_references(args.reference, tasks, args.raw),
                        threads_per_run=1 if args.n_jobs > 1 and not _given("threads", args.overrides) else None,
                        root=Path(str(base_cfg.run_root)) / args.study)
    studies.check_runs(plan)
    return plan


def run(args: argparse.Namespace) -> int:
    """The study of the parsed command line: check everything, open the storage, run the trials, summarise."""
    rdr.commands.hydra_config.register()
    try:
        plan = make_plan(args)
    except (SpecError, ConfigError, HydraException, OmegaConfBaseException) as err:
        print(f"error: {err}\nnothing was run or created.", file=sys.stderr)
        return 2
    engine = studies.Engine(args.sampler, args.seed, args.startup_trials, args.pruner, args.prune_after,
                            args.warmup_steps, args.heartbeat)
    withhold_write_from_others()
    try:
        plan.root.mkdir(parents=True, exist_ok=True)
        study = engine.open(plan)
    except studies.StudyMismatch as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except (SQLAlchemyError, OSError) as err:
        print(f"error: cannot open the study's storage {plan.root / studies.STORAGE_FILE}: {err}", file=sys.stderr)
        return 2
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ExperimentalWarning)
        fail_stale_trials(study)  # trials of a killed invocation: FAIL, and re-enqueued with the same values
    remaining, existing = args.trials - studies.counted_trials(study), len(study.trials)
    print(f"study {plan.study!r} in {plan.root / studies.STORAGE_FILE}: {args.trials - remaining} of "
          f"{args.trials} trials done, running {max(remaining, 0)}", file=sys.stderr)
    jobs = [(plan, engine, i, existing, n) for i, n in enumerate(studies.shares(max(remaining, 0), args.n_jobs))]
    if len(jobs) == 1:
        studies.work(*jobs[0])
    elif jobs:
        Parallel(n_jobs=len(jobs), backend="loky")(delayed(studies.work)(*job) for job in jobs)
    summarise(study)
    return 0


def summarise(study) -> None:
    trials = study.get_trials(deepcopy=False)
    counts = ", ".join(f"{sum(t.state == s for t in trials)} {s.name.lower()}" for s in TrialState)
    print(f"{len(trials)} trials: {counts}")
    if any(t.state == TrialState.COMPLETE for t in trials):
        best = study.best_trial
        print(f"best: trial {best.number}, score {best.value:.4f}, {best.params}")
        print("\n".join(f"  {d}" for d in best.user_attrs.get(studies.RUNS_ATTR, [])))

