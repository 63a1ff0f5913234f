"""Structured configs: the schema Hydra checks every override against, at compose time.

The YAML files under conf/ hold the values; these dataclasses hold the types and the paper's shared
defaults, so a misspelt key or a wrong type fails before anything runs. `rdr.hydra_config.register()`
puts them in Hydra's ConfigStore and registers the resolvers the run-directory template uses.
"""

from __future__ import annotations

import copy
import os
from dataclasses import dataclass, field
from typing import Any, ClassVar

from omegaconf import MISSING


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
    # Keys of an algorithm whose value must be one of a few names: rdr.validation refuses any other before a run
    choices: ClassVar[dict[str, tuple[str, ...]]] = {}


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
    tracking_uri: str | None = None  # null = sqlite:///<run_root>/mlflow.db (rdr/tracking.py)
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
    algo: Any = MISSING
    env: EnvConfig = MISSING
    budget: BudgetConfig = MISSING
    beta: float = 0.001
    n_actors: int | None = None
    seed: int = 0
    device: str = "auto"
    jobs_per_gpu: int = 4  # parallel jobs sharing one GPU under device=auto (rdr/devices.py)
    compile: bool = False  # torch.compile the update (opt-in; changes the random draws, so part of the identity)
    threads: int | None = 1  # conf/config.yaml gives launched runs rdr_default_threads (2 on two cores)
    sweep: str = "default"
    run_root: str = "runs"
    progress: bool = True
    keep_checkpoint: bool = False  # keep checkpoint.pt and the replay buffer after the run completes
    trajectory_starts: int = 3  # perturbed starts recorded besides the task's own start (rdr/trajectories.py)
    trajectory_every: int | None = None  # also record at every evaluation that is a multiple; null = final only
    actor_eval_episodes: int | None = None  # each actor alone, per evaluation: null = budget.eval_episodes; 0 = off
    actor_eval_every: int | None = None  # steps: score the actors at evaluations that are multiples; null = every one
    retry: str | None = None  # diverged: resume diverged runs; restart: unfinished runs from step 0 (reliability.md)
    logger: LoggerConfig = field(default_factory=LoggerConfig)  # tracking backends besides the CSV files


# Keys (dotted paths) that change how a run executes but not what it computes; two configs that differ only
# here are the same experiment, so a rerun with another device, thread count or checkpoint cadence resumes
# instead of being refused. Exact resume makes the checkpoint cadence invisible in the results; the log
# cadence changes only which rows train.csv holds, the actor-evaluation keys only which diagnostic columns of
# eval.csv are filled, on env instances of their own (docs/fidelity.md). conf/config.yaml's
# override_dirname.exclude_keys lists them all, so none adds a run-path segment (a test checks).
RUNTIME_KEYS = ("device", "threads", "progress", "run_root", "keep_checkpoint", "trajectory_starts",
                "trajectory_every", "budget.checkpoint_every", "budget.log_every", "jobs_per_gpu", "retry",
                "logger", "actor_eval_episodes", "actor_eval_every")

# Algorithm keys added after runs were recorded, per algorithm, each with the value that reproduces those runs
# (its default): identity_of leaves such a key out while it has that value, so every earlier run keeps its
# identity, and the analysis reads its absence as that value. Each algorithm's config class declares the same
# default (a test checks).
ALGO_KEYS_ADDED_LATER: dict[str, dict[str, Any]] = {
    "teen": {"eval_rule": "mean_action", "log_n_offset": False},
    "ccep": {"eval_rule": "context0", "partner_gradient": False},
}


def without_runtime_keys(tree: dict) -> dict:
    """A copy of a nested config container without the RUNTIME_KEYS (a run's identity). Also applied to the
    identity an older run stored, which may still hold keys made runtime-only since."""
    tree = copy.deepcopy(tree)
    for key in RUNTIME_KEYS:
        *parents, leaf = key.split(".")
        node = tree
        for parent in parents:
            node = node.get(parent) if isinstance(node, dict) else None
        if isinstance(node, dict):
            node.pop(leaf, None)
    return tree


def without_later_keys_at_old_values(algo: dict) -> dict:
    """A resolved `algo` config without the ALGO_KEYS_ADDED_LATER that hold the value older runs used."""
    old = ALGO_KEYS_ADDED_LATER.get(algo.get("name"), {})
    return {key: value for key, value in algo.items() if key not in old or value != old[key]}


def actor_count(n_actors: int | None, default_actors: int) -> int:
    return default_actors if n_actors is None else n_actors


def run_path(algo: str, env: str, beta: float, n_actors: int | None, default_actors: int, seed: int,
             other_overrides: str = "") -> str:
    """The run directory below the sweep, derived from the config so a rerun finds its own runs.

    `other_overrides` is Hydra's override_dirname of every other command-line override (for example
    "algo.nu=0.2"): it becomes one more path segment, so a sweep over any key gives each value its own run."""
    extra = f"{other_overrides.replace('/', '-')}/" if other_overrides else ""
    return f"{algo}/{env}/beta{beta}-n{actor_count(n_actors, default_actors)}/{extra}seed{seed}"


def cpu_count() -> int:
    """Cores this process may use (the affinity mask, which SLURM and taskset narrow), not the machine's."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def default_threads() -> int:
    """Torch threads of a run that does not set `threads`: 2, or 1 on a one-core allocation. Measured on a
    quiet 2-core machine, 2 threads ran a TD3 update 1.57x and a 4-run serial sweep 1.25x faster than 1;
    under load the OpenMP setting of launch.py keeps them from being slower (docs/performance.md).
    Parallel launchers set 1 per job instead."""
    return min(2, cpu_count())

