"""Structured configs: the schema Hydra checks every override against, at compose time.

The YAML files under conf/ hold the values; these dataclasses hold the types and the paper's shared
defaults, so a misspelt key or a wrong type fails before anything runs. `rdr.commands.hydra_config.register()`
puts them in Hydra's ConfigStore and registers the resolvers the run-directory template uses.
"""

from __future__ import annotations

import os
from collections.abc import Collection
from dataclasses import dataclass, field
from typing import Any, NamedTuple

from omegaconf import MISSING


class Check(NamedTuple):
    """One key's check: whether its value is allowed, and what is (a refusal reads `algo.KEY=VALUE: allowed`)."""

    ok: bool
    allowed: str


def positive(value: float) -> Check:
    return Check(value > 0, "must be positive")


def at_least(value: float, low: float) -> Check:
    return Check(value >= low, f"must be >= {low}")


def within(value: float, low: float, high: float, low_open: bool = False) -> Check:
    above = low < value if low_open else low <= value
    return Check(above and value <= high, f"must lie in {'(' if low_open else '['}{low}, {high}]")


def one_of(value: str, choices: Collection[str]) -> Check:
    return Check(value in choices, f"choose one of {sorted(choices)}")


@dataclass
class AlgoConfig:
    """Hyperparameters shared by every algorithm; the paper's values (section IV.A.4) as defaults."""

    name: str = MISSING
    default_actors: int = 1
    hidden: list[int] = field(default_factory=lambda: [256, 256])
    actor_lr: float = 1e-3
    critic_lr: float = 1e-3
    gamma: float = 0.99
    tau: float = 0.005
    batch_size: int = 256
    buffer_size: int = 1_000_000
    policy_freq: int = 2
    expl_noise: float = 0.1  # std of the exploration noise, in units of the action bound
    policy_noise: float = 0.2  # target policy smoothing noise std, in units of the action bound
    noise_clip: float = 0.5  # clip of the smoothing noise, in units of the action bound

    def checks(self, n_actors: int) -> dict[str, Check]:
        """The check of each of this config's keys (below `algo.`, dotted for nested settings: es.sigma_init),
        for a run with `n_actors` actors. A method's config returns {**super().checks(n_actors), ...} with one
        entry per key it adds; rdr.setup.validation applies them all before any directory exists, and constructors
        assume they passed. Keys typed bool need none (the schema checks their type), and every number is finite
        by then (rdr.setup.validation checks every float of the config first). `name` and `default_actors` are the
        registry's (rdr.setup.validation.check_algo)."""
        return {"hidden": Check(len(self.hidden) >= 1 and all(h >= 1 for h in self.hidden),
                                "needs at least one positive layer width"),
                "actor_lr": positive(self.actor_lr), "critic_lr": positive(self.critic_lr),
                "gamma": within(self.gamma, 0, 1, low_open=True), "tau": within(self.tau, 0, 1, low_open=True),
                "batch_size": positive(self.batch_size), "buffer_size": positive(self.buffer_size),
                "policy_freq": positive(self.policy_freq), "expl_noise": at_least(self.expl_noise, 0),
                "policy_noise": at_least(self.policy_noise, 0), "noise_clip": at_least(self.noise_clip, 0)}


@dataclass
class EnvConfig:
    name: str = MISSING
    id: str = MISSING
    max_episode_steps: int | None = None
    task_mode: str | None = None
    kwargs: dict[str, Any] = field(default_factory=dict)


@dataclass
class BudgetConfig:
    name: str = MISSING
    total_steps: int = MISSING
    start_steps: int = MISSING
    eval_every: int = MISSING
    eval_episodes: int = MISSING
    final_window: int = MISSING
    checkpoint_every: int = MISSING
    log_every: int = 1000  # updates between two rows of train.csv


@dataclass
class CsvLoggerConfig:
    """train.csv and eval.csv: always written (the source of truth that resume trims and analysis reads)."""


@dataclass
class TensorBoardConfig:
    """Event files in the run directory (`tensorboard --logdir runs`)."""


@dataclass
class WandbConfig:
    mode: str = "offline"  # offline (upload later with `wandb sync`), online, disabled
    project: str | None = None  # null = the sweep name
    entity: str | None = None  # null = your default W&B entity
    group: str | None = None  # null = the run's cell: its path below the sweep without the seed
    dir: str | None = None  # where wandb/ goes; null = the run directory


@dataclass
class MlflowConfig:
    tracking_uri: str | None = None  # null = sqlite:///<run_root>/mlflow.db (rdr/recording/tracking.py)
    experiment: str | None = None  # null = the sweep name


@dataclass
class LoggerConfig:
    """The backends selected in the `logger` group (conf/logger/); a backend left out is None."""

    csv: CsvLoggerConfig | None = None
    tensorboard: TensorBoardConfig | None = None
    wandb: WandbConfig | None = None
    mlflow: MlflowConfig | None = None


@dataclass
class Config:
    """A run's config, and the defaults of its top-level knobs (conf/config.yaml sets only what differs)."""

    algo: Any = MISSING
    env: EnvConfig = MISSING
    budget: BudgetConfig = MISSING
    beta: float = 0.001  # weight of the RDR term; 0 = the base algorithm, untouched
    n_actors: int | None = None  # null = the algorithm's default (2 for double-actor methods, 1 for TD3/SAC)
    seed: int = 0
    device: str = "auto"  # auto (cuda if available), cpu, cuda, cuda:N; auto and cuda take a free GPU slot
    # parallel jobs sharing one GPU under device=auto/cuda (rdr/setup/devices.py; caps launcher=local)
    jobs_per_gpu: int = 4
    compile: bool = False  # torch.compile the update (opt-in; changes the random draws, so part of the identity)
    threads: int | None = 1  # conf/config.yaml gives launched runs rdr_default_threads (2 on two cores)
    sweep: str = "default"  # names the directory runs/<sweep>/ that groups a sweep's runs
    run_root: str = "runs"
    progress: bool = True  # progress bar on stderr
    keep_checkpoint: bool = False  # keep checkpoint.pt and the replay buffer after completion (agent.pt always stays)
    # perturbed starts recorded besides the task's own start (rdr/recording/trajectory_log.py)
    trajectory_starts: int = 3
    trajectory_every: int | None = None  # also record at every evaluation that is a multiple; null = final only
    # each actor alone, at evaluations, on the rule's first episodes: null = all budget.eval_episodes, 0 = off. Not
    # part of the identity (docs/fidelity.md)
    actor_eval_episodes: int | None = None
    actor_eval_every: int | None = None  # steps: score the actors at evaluations that are multiples; null = every one
    # diverged: resume diverged runs from their last good checkpoint; restart: start unfinished runs again from step 0
    # (docs/reliability.md). Not part of the identity
    retry: str | None = None
    logger: LoggerConfig = field(default_factory=LoggerConfig)  # tracking backends besides the CSV files


def actor_count(n_actors: int | None, default_actors: int) -> int:
    return default_actors if n_actors is None else n_actors


def run_path(budget: str, algo: str, env: str, beta: float, n_actors: int | None, default_actors: int, seed: int,
             other_overrides: str = "") -> str:
    """The run directory below the sweep, derived from the config so a rerun finds its own runs:
    `<budget>/<algo>/<env>/beta<beta>-n<actors>/[<other overrides>/]seed<seed>`.

    The budget comes first, so runs of one sweep at two budgets (the quick start's smoke and demo runs, a paper
    grid and its short version) never meet, and each budget's runs are one folder to analyse. `other_overrides`
    is Hydra's override_dirname of every other command-line override (for example "algo.nu=0.2"): it becomes one
    more path segment, so a sweep over any key gives each value its own run."""
    extra = f"{other_overrides.replace('/', '-')}/" if other_overrides else ""
    return f"{budget}/{algo}/{env}/beta{beta}-n{actor_count(n_actors, default_actors)}/{extra}seed{seed}"


def cpu_count() -> int:
    """Cores this process may use (the affinity mask, which SLURM and taskset narrow), not the machine's."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def default_threads() -> int:
    """Torch threads of a run that does not set `threads`: 2, or 1 on a one-core allocation. Two threads run an
    update and a serial sweep faster than one, and the OpenMP setting of rdr/commands/launch.py keeps them from being
    slower under load (docs/performance.md, threads). Parallel launchers set 1 per job instead."""
    return min(2, cpu_count())

