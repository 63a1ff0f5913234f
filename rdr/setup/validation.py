"""Checks every value a run depends on before any compute; each message names the key, the value and
what is allowed."""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import re
from typing import Any

import torch
from hydra.errors import CompactHydraException
from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf, open_dict
from omegaconf.basecontainer import BaseContainer
from omegaconf.errors import (
    InterpolationKeyError,
    MissingMandatoryValue,
    OmegaConfBaseException,
    UnsupportedInterpolationType,
)

from rdr.algos import REGISTRY
from rdr.config.identity import flatten
from rdr.config.schema import BudgetConfig, Config, actor_count
from rdr.envs import make_env, validate_env
from rdr.messages.wording import did_you_mean, plural
from rdr.recording import tracking

MAX_SEED = 2**32 - 1  # np.random.seed, which the loop calls with `seed`, takes [0, 2^32 - 1]


class ConfigError(ValueError, CompactHydraException):
    """A configuration value that no run can use (Hydra prints it as a message, without a traceback)."""


def _require(ok: bool, message: str) -> None:
    if not ok:
        raise ConfigError(message)


def resolve_device(requested: str, here: bool = True) -> torch.device:
    """The device a run asks for; `here=False` (a job that runs on another machine, e.g. a SLURM node) checks
    only the spelling, since this machine's GPUs say nothing about the node's (auto: this machine's guess)."""
    if requested == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(requested)
    except RuntimeError:
        raise ConfigError(f"device={requested!r}: use auto, cpu, cuda or cuda:N") from None
    _require(device.type in ("cpu", "cuda"), f"device={requested!r}: use auto, cpu, cuda or cuda:N")
    if device.type == "cuda" and here:
        _require(torch.cuda.is_available(), f"device={requested!r}, but this torch build sees no CUDA device "
                 f"(torch {torch.__version__}); use device=cpu or device=auto")
        count = torch.cuda.device_count()
        _require(device.index is None or device.index < count,
                 f"device={requested!r}, but only {plural(count, 'CUDA device is', 'CUDA devices are')} visible")
    return device


@functools.lru_cache(maxsize=64)
def _env_builds(env_id: str, task_mode: str | None, kwargs_json: str) -> None:
    """Build the env once: its constructor checks the option values (a goal out of reach, say). Cached, so
    a sweep's pre-check builds each distinct task once."""
    make_env(env_id, 0, None, task_mode, **json.loads(kwargs_json)).close()


def is_seed_key(key: str) -> bool:
    name = key.rsplit(".", 1)[-1]
    return name == "seed" or name.endswith("_seed")


def check_numbers(cfg: Config) -> None:
    """Every float of the whole config is finite (inf and nan pass every comparison check below, or
    fail it with a misleading message), and every seed (`seed`, `env.kwargs.task_seed`, any `*_seed`)
    lies in numpy's seed range."""
    # asdict gives the tree OmegaConf's to_container gives, without OmegaConf's cost per node (a sweep checks
    # every job this way)
    for key, value in flatten(dataclasses.asdict(cfg), index_lists=True).items():
        if isinstance(value, float):
            _require(math.isfinite(value), f"{key}={value}: must be a finite number")
        if is_seed_key(key) and value is not None:
            _require(type(value) is int and 0 <= value <= MAX_SEED,
                     f"{key}={value!r}: a seed must be an integer in [0, {MAX_SEED}] (2^32 - 1)")


def check_budget(b: BudgetConfig) -> None:
    for key in ("total_steps", "eval_every", "eval_episodes", "final_window", "checkpoint_every", "log_every"):
        _require(getattr(b, key) >= 1, f"budget.{key}={getattr(b, key)}: must be a positive integer")
    _require(b.start_steps >= 0, f"budget.start_steps={b.start_steps}: must be >= 0")
    _require(b.start_steps < b.total_steps, f"budget.start_steps={b.start_steps} must be below "
             f"budget.total_steps={b.total_steps}, or no update ever happens")
    _require(b.final_window <= b.total_steps, f"budget.final_window={b.final_window} exceeds "
             f"budget.total_steps={b.total_steps}")
    _require(b.eval_every <= b.final_window, f"budget.eval_every={b.eval_every} leaves no evaluation in the "
             f"final window budget.final_window={b.final_window}: the final return would be undefined")


def value_at(node: Any, dotted: str) -> Any:
    """The value of a dotted key below a config object, through nested dataclasses and dicts."""
    for part in dotted.split("."):
        node = node[part] if isinstance(node, dict) else getattr(node, part)
    return node


def check_algo(cfg: Config, n_actors: int) -> None:
    """The algorithm and its actor counts (the registry's), then every key through its config's `checks` hook."""
    a = cfg.algo
    owner = next((name for name, agent in REGISTRY.items() if agent.config_class is type(a)), None)
    _require(a.name in REGISTRY and REGISTRY[a.name].config_class is type(a),
             f"algo.name={a.name!r}: this config is {owner}'s schema; choose the algorithm with algo=NAME "
             f"({', '.join(sorted(REGISTRY))}), not algo.name")
    cls = REGISTRY[a.name]
    _require(cls.accepts(a.default_actors),
             f"algo.default_actors={a.default_actors}: {cls.name} takes {cls.accepted_actors()} actors")
    _require(n_actors >= 1, f"n_actors={n_actors}: must be at least 1")
    _require(cls.accepts(n_actors), f"n_actors={n_actors}: {cls.name} takes {cls.accepted_actors()} actors")
    for key, (ok, allowed) in a.checks(n_actors).items():
        _require(ok, f"algo.{key}={value_at(a, key)!r}: {allowed}")
    compilable = sorted(name for name, agent in REGISTRY.items() if agent.compilable)
    _require(not cfg.compile or cls.compilable,
             f"compile=true: algo={a.name} does not support it; it is available for {', '.join(compilable)}")


RETRY = {"diverged": "resume diverged runs from their last good checkpoint",
         "restart": "start unfinished runs again from step 0"}


def check_paths(cfg: Config) -> None:
    """Values that name a directory of the run path must name exactly one directory inside run_root."""
    for key, value in (("sweep", cfg.sweep), ("budget.name", cfg.budget.name), ("env.name", cfg.env.name),
                       ("algo.name", cfg.algo.name)):
        _require(value not in ("", ".", "..") and not {"/", "\\", "\0"} & set(value),
                 f"{key}={value!r}: must be one directory name inside run_root (not empty, '.' or '..', "
                 "no '/' or '\\')")


def validate(cfg: Config, device_here: bool = True) -> tuple[int, torch.device]:
    """Raise ConfigError on the first bad value; return the actor count and the device to use (device_here=False:
    the run trains on another machine, whose devices are checked there; see resolve_device)."""
    check_numbers(cfg)
    n_actors = actor_count(cfg.n_actors, cfg.algo.default_actors)
    check_paths(cfg)
    check_algo(cfg, n_actors)
    _require(cfg.beta >= 0, f"beta={cfg.beta}: must be >= 0 (0 = the base algorithm without RDR)")
    _require(cfg.beta == 0 or n_actors >= 2, f"beta={cfg.beta} with {n_actors} actor: RDR compares an actor "
             f"with the others, so it needs n_actors >= 2; use beta=0 for algo={cfg.algo.name}")
    _require(cfg.threads is None or cfg.threads >= 1, f"threads={cfg.threads}: must be >= 1 or null")
    _require(cfg.jobs_per_gpu >= 1, f"jobs_per_gpu={cfg.jobs_per_gpu}: must be >= 1")
    _require(cfg.trajectory_starts >= 0, f"trajectory_starts={cfg.trajectory_starts}: must be >= 0")
    _require(cfg.trajectory_every is None or cfg.trajectory_every >= 1,
             f"trajectory_every={cfg.trajectory_every}: must be >= 1 or null")
    _require(cfg.actor_eval_episodes is None or 0 <= cfg.actor_eval_episodes <= cfg.budget.eval_episodes,
             f"actor_eval_episodes={cfg.actor_eval_episodes}: must lie in [0, budget.eval_episodes="
             f"{cfg.budget.eval_episodes}] (the actors replay the rule's first episodes; 0 = off) or be null (all)")
    _require(cfg.actor_eval_every is None or cfg.actor_eval_every >= 1,
             f"actor_eval_every={cfg.actor_eval_every}: must be >= 1 or null (every evaluation)")
    _require(cfg.retry is None or cfg.retry in RETRY, f"retry={cfg.retry!r}: use null, "
             + ", ".join(f"{name} ({what})" for name, what in RETRY.items()))
    check_budget(cfg.budget)
    try:
        validate_env(cfg.env.id, cfg.env.task_mode, dict(cfg.env.kwargs))
        _env_builds(cfg.env.id, cfg.env.task_mode, json.dumps(dict(cfg.env.kwargs), sort_keys=True))
    except ValueError as err:
        raise ConfigError(f"env={cfg.env.name}: {err}") from None
    _require(cfg.env.max_episode_steps is None or cfg.env.max_episode_steps >= 1,
             f"env.max_episode_steps={cfg.env.max_episode_steps}: must be >= 1 or null")
    problems = tracking.problems(cfg)
    _require(not problems, "; ".join(problems))
    return n_actors, resolve_device(cfg.device, device_here)


@dataclasses.dataclass
class Keys:
    """The keys of a composed config, dotted: the values its schema has (not the nodes that hold others), those it
    lacks (added with + or ++), and the free-form entries (dict-typed keys such as env.kwargs, whose entries what
    reads them checks)."""

    known: list[str] = dataclasses.field(default_factory=list)
    unknown: list[str] = dataclasses.field(default_factory=list)
    free: list[str] = dataclasses.field(default_factory=list)


def keys_of(node: DictConfig, prefix: str = "", keys: Keys | None = None) -> Keys:
    """Every key below `node`, sorted by whether the structured schema has it; nothing is resolved."""
    keys = keys if keys is not None else Keys()
    schema = OmegaConf.get_type(node)
    fields = {f.name for f in dataclasses.fields(schema)} if dataclasses.is_dataclass(schema) else None
    for key in node:
        name = f"{prefix}{key}"
        if fields is not None and key not in fields:
            keys.unknown.append(name)
            continue
        child = node._get_node(key)
        holds_keys = isinstance(child, DictConfig) and not child._is_missing() and not child._is_none()
        if holds_keys and dataclasses.is_dataclass(OmegaConf.get_type(child)):
            keys_of(child, f"{name}.", keys)
            continue
        keys.known.append(name)
        if holds_keys:
            keys.free.append(name)
    return keys


def unknown_keys(found: list[tuple[str, Any]], keys: Keys) -> str:
    """The refusal of keys the schema lacks (name, value), each with the closest known keys, then once what + is
    for. Under a free-form key (env.kwargs) the fix is the + that adds an entry; anywhere else + adds nothing a run
    would read."""
    lines, misspelt = [], False
    for name, value in found:
        parent, _, leaf = name.rpartition(".")
        if parent in keys.free:
            lines.append(f"{name}={value}: {parent} has no entry {leaf} yet; add one with +{name}={value} (what reads "
                         "it checks the name: a task its options)")
        else:
            lines.append(f"{name}={value}: no such key{did_you_mean(name, keys.known)}")
            misspelt = True
    if misspelt:
        free = " and ".join(sorted(keys.free)) or "no key"
        lines.append(f"  (keys are checked against the schema with or without + or ++; only {free} "
                     f"{'takes' if len(keys.free) == 1 else 'take'} new entries, each checked where it is read: a "
                     "task checks its options)")
    return "\n".join(lines)


def check_keys(cfg: DictConfig) -> None:
    """Every key of a composed config (without its hydra node) is one its schema has (+ and ++ let Hydra add any
    key; a run would ignore it, and a misspelt key would silently be a run without it)."""
    keys = keys_of(cfg)
    if keys.unknown:
        raise ConfigError(unknown_keys([(name, OmegaConf.select(cfg, name, throw_on_resolution_failure=False))
                                        for name in keys.unknown], keys))


def raw_value(cfg: DictConfig, dotted: str) -> Any:
    """A key's value as written, interpolations unresolved (None where the key cannot be found)."""
    node: Any = cfg
    for part in dotted.split("."):
        node = node._get_node(part) if isinstance(node, DictConfig) else None
        if node is None:
            return None
    return node._value()


def unresolvable(err: OmegaConfBaseException, cfg: DictConfig) -> ConfigError:
    """The refusal of a value that does not resolve (an interpolation that fails, a value left ???, a resolved value
    of the wrong type), naming the key, what went wrong and the fix."""
    key, text = err.full_key or "", str(err.msg if hasattr(err, "msg") else err).splitlines()[0]
    if isinstance(err, MissingMandatoryValue) or "missing value" in text.lower():
        return ConfigError(f"{key}: has no value (???); give it one on the command line, {key}=VALUE")
    written = f"{key}={raw_value(cfg, key)!r}" if key else "a value"
    if found := re.search(r"Environment variable '([^']+)' not found", text):
        name = found.group(1)
        return ConfigError(f"{written}: the environment variable {name} is not set; set it, or give a default: "
                           f"${{oc.env:{name},DEFAULT}}")
    if isinstance(err, UnsupportedInterpolationType) and (found := re.search(r"type (\S+)", text)):
        name = found.group(1)
        # OmegaConf's registry (no public listing), less the platform's own, which conf/config.yaml uses
        known = [r for r in BaseContainer._resolvers if not r.startswith("rdr_")]
        return ConfigError(f"{written}: no resolver is named {name}{did_you_mean(name, known)} (resolvers: "
                           f"{', '.join(sorted(known))})")
    if "Recursive interpolation" in text:
        return ConfigError(f"{written}: the value refers to itself (directly or through other keys); give the value "
                           "itself")
    if isinstance(err, InterpolationKeyError) and (found := re.search(r"key '([^']+)'", text)):
        name = found.group(1)
        return ConfigError(f"{written}: it refers to {name}, which is no key of the config"
                           f"{did_you_mean(name, keys_of(cfg).known)}")
    return ConfigError(f"{written}: {text}")


def task_config(cfg: DictConfig, own: bool = False) -> Config:
    """The run's config from a config as Hydra composes it for one job (without its hydra node), after checking
    that every key is the schema's and that every value resolves (ConfigError otherwise). `own`: cfg is a copy the
    caller made for this and reads no more, so its hydra node is removed in place rather than the whole copied (a
    sweep's check of every job, where that copy would cost as much as the rest)."""
    task = cfg if own else cfg.copy()
    with open_dict(task):
        task.pop("hydra", None)
    check_keys(task)
    try:
        return OmegaConf.to_object(task)
    except OmegaConfBaseException as err:
        raise unresolvable(err, task) from None


def check_composed(cfg: DictConfig, device_here: bool = True) -> None:
    """Validate a config as Hydra composes it for one job (the sweeper checks every job this way)."""
    validate(task_config(cfg), device_here)


def check_resolves(cfg: DictConfig, key: str) -> None:
    """A key of the hydra node (the run or sweep directory) resolves; Hydra would fail on it with a traceback."""
    try:
        OmegaConf.select(cfg, key)
    except OmegaConfBaseException as err:
        raise unresolvable(err, cfg) from None


class ValidateBeforeLaunch(Callback):
    """Validates a single run before Hydra creates its run directory (conf/config.yaml, hydra.callbacks), so a
    refused launch leaves nothing behind; a sweep's jobs are checked by the sweeper before any starts."""

    def on_run_start(self, config: DictConfig, **kwargs: Any) -> None:
        try:
            check_composed(config)
            check_resolves(config, "hydra.run.dir")
        except ConfigError as err:
            # Hydra turns an exception in a callback into a warning and goes on to create the directory, so the
            # refusal ends the process as Hydra ends it on a config error: the message on stderr, exit status 1.
            raise SystemExit(str(err)) from None
