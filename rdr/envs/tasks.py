"""Task modes shared by the navigation envs: which goal (or obstacle layout) an episode gets."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

TASK_MODES: tuple[str, ...] = ("fixed", "per_seed", "per_episode")

Sampler = Callable[[np.random.Generator], np.ndarray]


def check_choice(key: str, value: Any, allowed: Sequence[Any]) -> None:
    """Raise ValueError naming the key, the value and the allowed values."""
    if value not in allowed:
        raise ValueError(f"{key}={value!r} is not allowed; choose one of {list(allowed)}")


def check_choices(choices: Mapping[str, Sequence[Any]], values: Mapping[str, Any]) -> None:
    """check_choice for every key of `choices` present in `values`; None stands for the default."""
    for key, allowed in choices.items():
        if values.get(key) is not None:
            check_choice(key, values[key], allowed)


def as_point(key: str, value: Sequence[float], bound: float | None = None, where: str = "") -> np.ndarray:
    """Validate a user-given (x, y), inside [-bound, bound]^2 if a bound is given (`where` says what the square is),
    and return it as a float64 array."""
    try:
        point = np.asarray(list(value), dtype=np.float64)  # list() also unwraps OmegaConf ListConfig
    except (TypeError, ValueError):
        point = np.full(0, np.nan)
    if point.shape != (2,) or not np.isfinite(point).all():
        raise ValueError(f"{key}={value!r} is not allowed; give two finite numbers (x, y)")
    if bound is not None and np.abs(point).max() > bound:
        raise ValueError(f"{key}={value!r} is not allowed; it must lie in [-{bound:g}, {bound:g}]^2{where}")
    return point


def check_task_options(mode: str, task_seed: int | None, **fixed_only: Any) -> None:
    """Validate the task mode and the options that only make sense with it.

    `fixed_only` are options that define the fixed task (a goal, a layout); with a random task
    they would be silently ignored, so they must be left at None.
    """
    check_choice("task_mode", mode, TASK_MODES)
    if task_seed is not None and mode != "per_seed":
        raise ValueError(f"task_seed={task_seed!r} is only allowed with task_mode='per_seed' (got {mode!r})")
    for key, value in fixed_only.items():
        if value is not None and mode != "fixed":
            raise ValueError(f"{key}={value!r} is only allowed with task_mode='fixed' (got {mode!r})")


class TaskSource:
    """Holds an env's current task vector and redraws it according to the task mode.

    fixed: always `fixed`. per_seed: drawn once, from `task_seed` if given, else from the env's
    np_random at the first reset (gymnasium seeds it with the reset seed, so reset(seed=s) and
    task_seed=s give the same task). per_episode: redrawn from np_random at every reset.
    Arguments are expected to have passed check_task_options.
    """

    def __init__(self, mode: str, fixed: np.ndarray, sample: Sampler, task_seed: int | None = None):
        self.mode = mode
        self._sample = sample
        self._current: np.ndarray | None = None
        if mode == "fixed":
            self._current = np.asarray(fixed, dtype=np.float64)
        elif task_seed is not None:
            self._current = sample(np.random.default_rng(task_seed))

    @property
    def current(self) -> np.ndarray:
        if self._current is None:
            raise RuntimeError("the task is drawn at the first reset(); call reset() first")
        return self._current

    @property
    def observed(self) -> bool:
        """Whether the task must be appended to the observation (it changes between episodes)."""
        return self.mode == "per_episode"

    def snapshot(self) -> np.ndarray | None:
        """The current task, for a checkpoint (None before the first reset of a random mode)."""
        return None if self._current is None else self._current.copy()

    def restore(self, current: np.ndarray | None) -> None:
        self._current = None if current is None else np.asarray(current, dtype=np.float64)

    def on_reset(self, np_random: np.random.Generator) -> np.ndarray:
        if self.mode == "per_episode" or self._current is None:
            self._current = self._sample(np_random)
        return self._current
