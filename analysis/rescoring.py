"""Which policy a cell scores (`--policy`): the method's rule, or a re-reading of the actors' recorded returns.

Training records, at each evaluation of a multi-actor run, every actor's return acting alone on the rule's
episodes (``actor{i}_return_mean``) and its value under the critic that judges it on the fixed diversity
batch (``actor{i}_q``; rdr/recording/actor_eval.py). From these a run is re-scored without retraining, under:

- ``rule``: the method's evaluation rule, eval.csv's ``return_mean`` (what training reports);
- ``best_critic``: at each evaluation, the return of the actor with the highest ``actor{i}_q`` (ties: the
  lowest index). The choice never looks at a test return, so no evaluation episode selects the policy it
  scores;
- ``actor_mean``: the mean over the actors of their own returns (the typical actor).

A single-actor run is its rule under every policy. A multi-actor run without the recorded values (written
before they existed, or with actor_eval_episodes=0), or without them at an evaluation of its final window,
cannot be re-scored: it gets the status ``unscored`` and is shown as missing, never as the rule's value.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pandas as pd

from analysis.runs import Run, RunSet, recompute_final_return
from rdr.messages.wording import plural
from rdr.storage.run_record import Status

POLICIES = {
    "rule": "the method's evaluation rule",
    "best_critic": "the best actor by its critic (at each evaluation, argmax_i of actor i's critic value on the "
    "diversity batch)",
    "actor_mean": "each actor alone, the mean over the actors",
}
UNSCORED = "unscored"


def policy_label(policy: str) -> str:
    text = f"policy scored: {POLICIES[policy]}"
    return text if policy == "rule" else f"{text} (re-scored from the recorded per-actor returns)"


def policy_sentence(policy: str) -> str:
    """The label as a caption's sentence."""
    label = policy_label(policy)
    return f"{label[0].upper()}{label[1:]}."


def policy_returns(evals: pd.DataFrame, n_actors: int, policy: str) -> pd.Series:
    """The policy's return at each evaluation; NaN where the per-actor values it needs are not recorded."""
    if policy not in POLICIES:
        raise ValueError(f"unknown policy {policy!r}; choose one of {', '.join(POLICIES)}")
    if policy == "rule" or n_actors < 2:
        return pd.to_numeric(evals["return_mean"], errors="coerce").astype(float)
    returns = _columns(evals, [f"actor{i}_return_mean" for i in range(n_actors)])
    if policy == "actor_mean":
        values = returns.mean(axis=1)
    else:
        q = _columns(evals, [f"actor{i}_q" for i in range(n_actors)])
        recorded = np.isfinite(q).all(axis=1)
        best = np.argmax(np.where(recorded[:, None], q, 0.0), axis=1)  # argmax: the first maximum
        values = np.where(recorded, returns[np.arange(len(best)), best], np.nan)
    return pd.Series(values, index=evals.index, dtype=float)


def _columns(evals: pd.DataFrame, names: list[str]) -> np.ndarray:
    """[rows, len(names)] as floats; all NaN when any column is missing (a run from before it was recorded)."""
    if not set(names) <= set(evals.columns):
        return np.full((len(evals), len(names)), np.nan)
    return evals[names].apply(pd.to_numeric, errors="coerce").to_numpy(dtype=float)


def rescore_run(run: Run, policy: str) -> Run:
    """The run with ``return_mean`` and the final return those of ``policy``; a completed run whose final
    window cannot be re-scored becomes ``unscored``."""
    if policy == "rule" or run.evals is None:
        return run
    evals = run.evals.assign(return_mean=policy_returns(run.evals, run.n_actors, policy))
    if run.status != Status.COMPLETED:
        return replace(run, evals=evals)
    score = recompute_final_return(evals, run.total_steps, int(run.budget.get("final_window", run.total_steps)))
    if not math.isfinite(score):  # no evaluation in the window, or one the policy cannot score
        return replace(run, evals=evals, status=UNSCORED, final_return=None)
    return replace(run, evals=evals, final_return=score)


def rescore(runset: RunSet, policy: str) -> RunSet:
    """Every run re-scored; a warning names the completed runs that cannot be (see the module docstring)."""
    runs = [rescore_run(run, policy) for run in runset.runs]
    lost = [run for run in runs if run.status == UNSCORED]
    warnings = list(runset.warnings)
    if lost:
        one = len(lost) == 1
        warnings.append(
            f"{plural(len(lost), 'completed run')} {'lacks' if one else 'lack'} the per-actor evaluations that "
            f"--policy {policy} needs (written before they were recorded, or with actor_eval_episodes=0) and "
            f"{'is' if one else 'are'} left out as {UNSCORED!r}, e.g. {lost[0].path}"
        )
    return replace(runset, runs=runs, warnings=warnings)
