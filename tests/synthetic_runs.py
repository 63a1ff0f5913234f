"""Synthetic run directories in the layout training writes, with numbers the tests know.

Imported by the tests/test_analysis_*.py modules (pytest puts tests/ on sys.path); no tests here.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from analysis.grids import PAPER_N_ACTORS

TOTAL_STEPS = 1000
EVAL_EVERY = 100
FINAL_WINDOW = 300
EPISODES = 3
BUDGET = {
    "name": "fake",
    "total_steps": TOTAL_STEPS,
    "start_steps": 100,
    "eval_every": EVAL_EVERY,
    "eval_episodes": EPISODES,
    "final_window": FINAL_WINDOW,
}
STEPS = np.arange(EVAL_EVERY, TOTAL_STEPS + 1, EVAL_EVERY)


def curve(final: float) -> np.ndarray:
    """return_mean per evaluation: rising to ``final`` - 1, final, final + 1 over the final window, so the
    final return (mean over step > TOTAL_STEPS - FINAL_WINDOW) is exactly ``final``."""
    early = np.linspace(final - 50.0, final - 10.0, len(STEPS) - 3)
    return np.concatenate([early, [final - 1.0, final, final + 1.0]])


def write_run(
    root: Path,
    algo: str,
    env: str,
    beta: float,
    seed: int,
    final: float | None,
    n_actors: int | None = None,
    status: str = "completed",
    stored_final: float | None = None,
    phi_cosine: float = 0.5,
    error: str | None = None,
    identity: dict[str, object] | None = None,
    columns: dict[str, object] | None = None,
) -> Path:
    """A run directory under ``root`` as training lays it out; returns its path.

    ``final`` shapes eval.csv; result.json's final_return is ``stored_final`` if given, else ``final``.
    ``identity`` sets more identity keys, dotted (``{"algo.nu": 0.05}``); they also name the directory.
    ``columns`` adds eval.csv columns (a value per evaluation, or one for all)."""
    n_actors = PAPER_N_ACTORS[algo] if n_actors is None else n_actors
    extra = ",".join(f"{k}={v}" for k, v in (identity or {}).items())
    path = root / algo / env / f"beta{beta:g}-n{n_actors}" / extra / f"seed{seed}"
    path.mkdir(parents=True)
    if final is not None:
        means = curve(final)
        evals = {"step": STEPS, "return_mean": means, "return_std": np.full(len(STEPS), 2.0)}
        for k in range(EPISODES):
            evals[f"return_{k}"] = means + (k - 1) * 2.0
        diversity = np.full(len(STEPS), phi_cosine if n_actors > 1 else np.nan)
        evals |= {
            "wall_time_s": STEPS / 100.0,
            "env_steps_per_s": np.full(len(STEPS), 100.0),
            "phi_cosine": diversity,
            "phi_inner": diversity * 10,
            "action_distance": 1.0 - diversity,
            "dead_frac": np.full(len(STEPS), 0.01),
        } | (columns or {})
        pd.DataFrame(evals).to_csv(path / "eval.csv", index=False)
        pd.DataFrame({"step": STEPS, "critic_loss": 1.0 / STEPS, "actor_loss": -STEPS / 10}).to_csv(
            path / "train.csv", index=False
        )
    done = status == "completed"
    result = {
        "status": status,
        "algo": algo,
        "env": env,
        "beta": beta,
        "n_actors": n_actors,
        "seed": seed,
        "sweep": root.name,
        "budget": "fake",
        "final_return": (stored_final if stored_final is not None else final) if done else None,
        "steps": TOTAL_STEPS if done else TOTAL_STEPS // 2,
        "total_steps": TOTAL_STEPS,
        "wall_time_s": 10.0,
        "env_steps_per_s": 100.0,
        "error": error,
        "traceback": f"Traceback (most recent call last):\n{error}" if error else None,
        "versions": {"python": "3.11"},
        "git_commit": None,
        "config": {"budget": BUDGET, "algo": {"name": algo}, "env": {"name": env, "id": env}},
        "identity": _identity(algo, env, beta, n_actors, seed, root.name, identity or {}),
    }
    (path / "result.json").write_text(json.dumps(result))
    return path


def _identity(algo: str, env: str, beta: float, n_actors: int, seed: int, sweep: str, extra: dict) -> dict:
    identity = {"algo": {"name": algo}, "env": {"name": env, "id": env}, "budget": dict(BUDGET), "beta": beta,
                "n_actors": n_actors, "seed": seed, "sweep": sweep}
    for dotted, value in extra.items():
        *parents, leaf = dotted.split(".")
        node = identity
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    return identity


def seed_values(mean: float, spread: float, n: int = 5) -> list[float]:
    """n distinct final returns around ``mean``."""
    return [mean + spread * (k - (n - 1) / 2) for k in range(n)]
