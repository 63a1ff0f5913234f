"""Which runs are the same experiment: the one owner of that rule, for training, the dry run, the trackers and
the analysis.

A run's identity is its resolved config without the RUNTIME_KEYS, with the actor count it ran with and its
device type. Two runs with equal identities computed the same thing, so a rerun skips or resumes the stored
run, and the analysis puts the two in one cell. Keys added to the identity after runs were recorded without
them are listed in ADDED_LATER with the value those runs had, so the old runs keep their identity.

The run path (conf/config.yaml's hydra.run.dir) gets one segment for every command-line override but the
keys of `unsegmented_keys()`, which conf/config.yaml reads through the `rdr_unsegmented_keys` resolver.
"""

from __future__ import annotations

import copy
import hashlib
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from hydra.errors import CompactHydraException
from omegaconf import OmegaConf

from rdr.config.schema import Config

RUNTIME_KEYS = ("device", "threads", "progress", "run_root", "keep_checkpoint", "trajectory_starts",
                "trajectory_every", "budget.checkpoint_every", "budget.log_every", "jobs_per_gpu", "retry",
                "logger", "actor_eval_episodes", "actor_eval_every")
"""Keys (dotted paths) that change how a run executes but not what it computes: two configs that differ only
here are the same experiment, so a rerun with another device, thread count or checkpoint cadence resumes
instead of being refused. Exact resume makes the checkpoint cadence invisible in the results; the log
cadence changes only which rows train.csv holds, the actor-evaluation keys only which diagnostic columns of
eval.csv are filled, on env instances of their own (docs/fidelity.md, "runtime-only keys"). An identity an
older run stored may still hold keys made runtime-only since: every comparison leaves them out."""

PATH_KEYS = ("budget", "algo", "env", "beta", "n_actors", "seed", "sweep")
"""Overrides the run path spells already: runs/<sweep>/<budget>/<algo>/<env>/beta<beta>-n<n_actors>/seed<seed>
(rdr.config.schema.run_path). A budget's values are keys of their own: budget.total_steps=... adds a segment."""

CHOICE_KEYS = ("experiment", "launcher")
"""Config-group choices that add no segment: an experiment is a grid of other overrides, a launcher changes how
jobs run."""


@dataclass(frozen=True)
class AddedKey:
    """An identity key that runs recorded before it existed do not hold. An identity leaves it out while it has
    `absent_means`, the value every such run had, so their identities stay what they were. With `per_algo`,
    a key of some algorithms' configs only: `absent_means` maps each of those algorithms to its value."""

    absent_means: Any
    reason: str
    per_algo: bool = False


ADDED_LATER: dict[str, AddedKey] = {
    "compile": AddedKey(False, "every run recorded before compile=true existed ran eagerly"),
    "device_type": AddedKey("cpu", "every run recorded before the device type entered the identity ran on the "
                                   "CPU; CPU and CUDA draw different random streams, which GPU does not matter"),
    "algo.eval_rule": AddedKey({"teen": "mean_action", "ccep": "context0"},
                               "TEEN and CCEP evaluated by these rules before the rule became a choice", per_algo=True),
    "algo.log_n_offset": AddedKey({"teen": False}, "TEEN's bonus had lost its + log N before the switch "
                                                   "existed (CHANGELOG.md)", per_algo=True),
    "algo.partner_gradient": AddedKey({"ccep": False}, "CCEP's partners were stop-gradient before the literal "
                                                       "reading became an option", per_algo=True),
}
"""The rules for keys added to the identity later, by dotted key. A new identity key goes here with the value
the runs recorded before it had; the analysis reads an absent key as that value."""


class RunDirectoryConflict(RuntimeError, CompactHydraException):
    """A run directory, or a checkpoint in it, holds a run of another experiment; `differing` names each key
    that differs, one line each (for reports that list them without the message around them)."""

    def __init__(self, message: str, differing: Sequence[str] = ()) -> None:
        super().__init__(message)
        self.differing = list(differing)


def unsegmented_keys() -> list[str]:
    """The overrides that add no run-path segment (conf/config.yaml's override_dirname.exclude_keys)."""
    return [*PATH_KEYS, *CHOICE_KEYS, *RUNTIME_KEYS]


def is_runtime_key(dotted: str) -> bool:
    """Whether a dotted key is a runtime key or lies below one (logger.wandb.mode)."""
    return any(dotted == key or dotted.startswith(f"{key}.") for key in RUNTIME_KEYS)


def absent_means(algo: str | None = None) -> dict[str, Any]:
    """What an identity (of algorithm `algo`: its per-algorithm keys too) that lacks an ADDED_LATER key had for
    it."""
    means = {}
    for key, added in ADDED_LATER.items():
        if not added.per_algo:
            means[key] = added.absent_means
        elif algo in added.absent_means:
            means[key] = added.absent_means[algo]
    return means


def _pop(tree: dict, dotted: str) -> Any:
    *parents, leaf = dotted.split(".")
    node = tree
    for parent in parents:
        node = node.get(parent) if isinstance(node, dict) else None
    return node.pop(leaf, None) if isinstance(node, dict) else None


def _get(tree: Mapping, dotted: str, default: Any) -> Any:
    node: Any = tree
    for part in dotted.split("."):
        if not isinstance(node, Mapping) or part not in node:
            return default
        node = node[part]
    return node


def comparable(identity: dict) -> dict:
    """A copy of an identity in the form every comparison uses: without the RUNTIME_KEYS (an older run's
    stored identity may hold some) and without the ADDED_LATER keys that hold their `absent_means`."""
    tree = copy.deepcopy(identity)
    for key in RUNTIME_KEYS:
        _pop(tree, key)
    for key, value in absent_means(_get(tree, "algo.name", None)).items():
        if _get(tree, key, None) == value:
            _pop(tree, key)
    return tree


def identity_of(cfg: Config, n_actors: int, device_type: str = "cpu") -> dict:
    """What makes two runs the same experiment: the resolved config without runtime-only keys, the actor count
    and the device type (only its type: which GPU index does not matter)."""
    resolved = OmegaConf.to_container(OmegaConf.structured(cfg), resolve=True)
    return comparable({**resolved, "n_actors": n_actors, "device_type": device_type})


def identity_sha256(identity: dict) -> str:
    return hashlib.sha256(json.dumps(identity, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def flatten(tree: Mapping[str, Any], index_lists: bool = False, prefix: str = "") -> dict[str, Any]:
    """Nested mappings to dotted keys: {"algo": {"nu": 0.1}} -> {"algo.nu": 0.1}. An empty mapping is a value
    like any other ("env.kwargs": {}), so no key disappears. Lists are values too, or, with `index_lists`,
    split into one key per item ("algo.hidden[0]")."""
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        _flatten_into(flat, f"{prefix}{key}", value, index_lists)
    return flat


def _flatten_into(flat: dict[str, Any], name: str, value: Any, index_lists: bool) -> None:
    if isinstance(value, Mapping) and value:
        for key, item in value.items():
            _flatten_into(flat, f"{name}.{key}", item, index_lists)
    elif index_lists and isinstance(value, list):
        for i, item in enumerate(value):
            _flatten_into(flat, f"{name}[{i}]", item, index_lists)
    else:
        flat[name] = value


def difference(stored: dict, requested: dict, prefix: str = "") -> list[str]:
    """Human-readable lines naming every key whose value differs between two nested identities."""
    lines = []
    for key in sorted(set(stored) | set(requested)):
        name = f"{prefix}{key}"
        a, b = stored.get(key, "<absent>"), requested.get(key, "<absent>")
        if isinstance(a, dict) and isinstance(b, dict):
            lines += difference(a, b, prefix=f"{name}.")
        elif a != b:
            lines.append(f"{name}: stored {a!r}, requested {b!r}")
    return lines


def conflict(what: str, stored: dict, requested: dict, remedy: str) -> RunDirectoryConflict:
    """The refusal of a file that belongs to another experiment, naming every key that differs."""
    lines = difference(stored, requested)
    return RunDirectoryConflict(f"{what} another configuration; nothing was changed.\n  " + "\n  ".join(lines[:20])
                                + f"\n{remedy}", lines)


def check_same_experiment(where: str, stored: dict, requested: dict) -> None:
    """Raise RunDirectoryConflict unless the identity a run directory's result.json holds (`stored`, as written)
    is the experiment `requested` (from identity_of). A different device type is named as such, with the way
    out: CPU and CUDA draw different random streams, so continuing or counting the run would mix two."""
    default = ADDED_LATER["device_type"].absent_means
    before, now = stored.get("device_type", default), requested.get("device_type", default)
    if before != now:
        raise RunDirectoryConflict(
            f"{where} holds a run trained on {before}; this launch would continue it on {now}. CPU and CUDA draw "
            f"different random streams, so resuming it there, or counting it as done, would mix two experiments; "
            f"nothing was changed. Rerun with device={before}, or give the {now} runs their own directory "
            f"(sweep=NAME).", [f"device_type: stored {before!r}, requested {now!r}"])
    recorded = comparable(stored)
    if recorded != requested:
        raise conflict(f"{where} already holds a run of", recorded, requested,
                       "Give this experiment its own directory (e.g. sweep=NAME) or move the old run away.")
