"""Training speed measured on a reference machine: what a sweep's dry run prices jobs with when no
completed run of the same kind exists yet (rdr/plan.py).

Source: docs/performance.md, "The training loop (HalfCheetah-v5, after learning starts)", measured on
2026-12-13 on a quiet 2-core AMD EPYC (AVX2) machine, torch 2.13.0+cpu: env steps/s of the whole loop
(act, env step, buffer add, update), median of 5 rounds at 1 thread and 3 rounds at 2. The loop there
has no evaluation and no checkpoint, so a real run is somewhat slower; tasks with larger observations
(Humanoid) are slower too. The completed runs' own rates (result.json) are preferred where they exist.
"""

from __future__ import annotations

from dataclasses import dataclass

from rdr.wording import plural

SOURCE = "docs/performance.md, the training loop on HalfCheetah-v5, 2-core AMD EPYC, 2026-12-13"

# (algorithm, torch threads) -> env steps/s, at the actor count in MEASURED_ACTORS.
MEASURED: dict[tuple[str, int], float] = {
    ("td3", 1): 59.9, ("td3", 2): 92.6,
    ("darc", 1): 23.2, ("darc", 2): 39.0,
    ("ccep", 1): 27.0, ("ccep", 2): 43.7,
    ("cmaes", 1): 8.0,
}
MEASURED_ACTORS = {"td3": 1, "darc": 2, "ccep": 5, "cmaes": 10}

# Algorithms without a measurement of their own, priced as the measured one with the same update shape:
# SAC like TD3 (one actor, twin critics), the double-actor methods like DARC, TEEN like CCEP (an
# ensemble of 5), CEPG like CMAES (the same CEM-RL loop).
PROXY = {"sac": "td3", "gd3": "darc", "tddr": "darc", "serda": "darc", "cal": "darc", "cal_reference": "darc",
         "teen": "ccep", "cepg": "cmaes"}


@dataclass(frozen=True)
class Rate:
    """Env steps per second of one run using `threads` cores, and where the number comes from."""

    steps_per_s: float
    threads: int
    source: str


def reference_rate(algo: str, n_actors: int, threads: int | None) -> Rate | None:
    """The reference machine's rate for a run of `algo` with `n_actors` actors and `threads` torch threads
    (None: the table's largest), or None for an algorithm the table cannot price. Actor counts other than
    the measured one are scaled linearly (an update's cost grows with the number of actor-critic pairs)."""
    measured = PROXY.get(algo, algo)
    rows = {t: rate for (name, t), rate in MEASURED.items() if name == measured}
    if not rows:
        return None
    usable = [t for t in rows if threads is None or t <= threads] or [min(rows)]
    t = max(usable)
    ref_actors = MEASURED_ACTORS[measured]
    label = f"reference: {measured}" + (f" for {algo}" if measured != algo else "") + f", {plural(t, 'thread')}"
    if n_actors != ref_actors:
        label += f", scaled from {ref_actors} to {plural(n_actors, 'actor')}"
    return Rate(rows[t] * ref_actors / n_actors, t, label)
