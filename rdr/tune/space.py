"""The search space: `KEY=KIND:ARGS` specs parsed and checked before any trial runs.

    beta=log:1e-4:1e-1            log-uniform float in [low, high]
    algo.nu=float:0.05:0.2        uniform float in [low, high]
    algo.policy_freq=int:1:3      integer in [low, high], both included
    algo.hidden=cat:[64,64],[256,256]   one of the listed Hydra values (commas inside brackets are kept)

Every suggested value becomes the Hydra override `KEY=VALUE` of the trial's runs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import optuna

from rdr.config.identity import unsegmented_keys

KINDS = ("log", "float", "int", "cat")
# Keys a trial may not search: the tasks and seeds the objective averages over (--envs, --seeds), and every
# override that adds no run-path segment (rdr.config.identity.unsegmented_keys: the study's name, the budget every
# trial is compared on, the runtime-only keys), as two of its values would share one directory; but the keys
# the run path spells (algo, beta, n_actors), which give each value its own.
RESERVED = tuple(dict.fromkeys(key.split(".")[0] for key in ("env", "seed", *unsegmented_keys())
                               if key not in ("algo", "beta", "n_actors")))


class SpecError(ValueError):
    """A search-space spec that cannot be used; the message names the spec and what is allowed."""


@dataclass(frozen=True)
class Param:
    key: str
    kind: str
    low: float | None = None
    high: float | None = None
    choices: tuple[str, ...] = ()

    def suggest(self, trial: optuna.Trial) -> str:
        """The trial's value, as the text of a Hydra override value."""
        if self.kind == "cat":
            return trial.suggest_categorical(self.key, list(self.choices))
        if self.kind == "int":
            return str(trial.suggest_int(self.key, int(self.low), int(self.high)))
        return repr(trial.suggest_float(self.key, self.low, self.high, log=self.kind == "log"))

    def extremes(self) -> list[str]:
        """The values at the edges of the range (every choice for cat), checked against the schema up front."""
        if self.kind == "cat":
            return list(self.choices)
        if self.kind == "int":
            return [str(int(self.low)), str(int(self.high))]
        return [repr(self.low), repr(self.high)]


def split_top_level(text: str, sep: str = ",") -> list[str]:
    """Split at `sep` outside brackets and braces: "[64,64],[256,256]" -> ["[64,64]", "[256,256]"]."""
    parts, depth, start = [], 0, 0
    for i, char in enumerate(text):
        depth += char in "[{("
        depth -= char in "]})"
        if char == sep and depth == 0:
            parts.append(text[start:i])
            start = i + 1
    parts.append(text[start:])
    return parts


def _number(spec: str, text: str, integer: bool) -> float:
    try:
        value = int(text) if integer else float(text)
    except ValueError:
        kind = "an integer" if integer else "a number"
        raise SpecError(f"{spec!r}: {text!r} is not {kind}") from None
    if not math.isfinite(value):
        raise SpecError(f"{spec!r}: bounds must be finite, got {text!r}")
    return value


def parse_param(spec: str) -> Param:
    """One `KEY=KIND:ARGS` spec (module docstring); SpecError says what is wrong and what is allowed."""
    key, eq, rest = spec.partition("=")
    key = key.strip()
    kind, colon, args = rest.partition(":")
    if not eq or not key or not colon:
        raise SpecError(f"{spec!r}: write KEY=KIND:ARGS, KIND one of {', '.join(KINDS)} "
                        "(e.g. algo.nu=float:0.05:0.2, beta=log:1e-4:1e-1, algo.hidden=cat:[64,64],[256,256])")
    if key.split(".")[0] in RESERVED or key.startswith(("hydra", "+", "~")):
        raise SpecError(f"{spec!r}: {key} cannot be searched (reserved: {', '.join(RESERVED)}, hydra.*; "
                        "tasks and seeds are --envs and --seeds)")
    if kind not in KINDS:
        raise SpecError(f"{spec!r}: unknown kind {kind!r}; use one of {', '.join(KINDS)}")
    if kind == "cat":
        choices = tuple(c.strip() for c in split_top_level(args))
        if not all(choices) or len(set(choices)) != len(choices) or len(choices) < 2:
            raise SpecError(f"{spec!r}: cat needs two or more distinct, non-empty choices separated by commas")
        return Param(key, kind, choices=choices)
    bounds = args.split(":")
    if len(bounds) != 2:
        raise SpecError(f"{spec!r}: {kind} needs exactly LOW:HIGH, got {args!r}")
    low, high = (_number(spec, b.strip(), kind == "int") for b in bounds)
    if not low < high:
        raise SpecError(f"{spec!r}: LOW must be below HIGH, got {low} and {high}")
    if kind == "log" and low <= 0:
        raise SpecError(f"{spec!r}: log needs LOW > 0, got {low}")
    return Param(key, kind, low, high)


def parse_space(specs: list[str], beta: str | None) -> list[Param]:
    """The search space from --param specs and the --beta LOW:HIGH shorthand (beta=log:LOW:HIGH)."""
    params = [parse_param(f"beta=log:{beta}")] if beta is not None else []
    params += [parse_param(s) for s in specs]
    keys = [p.key for p in params]
    repeated = sorted({k for k in keys if keys.count(k) > 1})
    if repeated:
        raise SpecError(f"{', '.join(repeated)} searched twice (--beta is beta=log:LOW:HIGH)")
    if not params:
        raise SpecError("nothing to search: give --beta LOW:HIGH and/or --param KEY=KIND:ARGS")
    return params
