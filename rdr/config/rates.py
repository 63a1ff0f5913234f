"""Training speed on a reference machine: what a sweep's dry run prices jobs with when no completed run of the
same kind exists yet (rdr/commands/plan.py).

MEASURED holds env steps/s of the whole loop (act, env step, buffer add, update) for TD3, DARC, CCEP and CMAES;
every other method is priced as one of those times the ratio measured side by side with it
(benchmarks/algo_rates.py), since a ratio survives a loaded machine better than a rate does. docs/performance.md
holds the measurements (the machine, the dates, the rounds and their spread): change both together. The loop
measured there has no evaluation and no checkpoint, so a real run is somewhat slower, and tasks with larger
observations (Humanoid) are slower too; the completed runs' own rates (result.json) are preferred where they exist.
"""

from __future__ import annotations

from dataclasses import dataclass

from rdr.messages.wording import plural

SOURCE = "docs/performance.md, the training loop on HalfCheetah-v5, 2-core AMD EPYC, 2026-12-13"

# (algorithm, torch threads) -> env steps/s, at the actor count in MEASURED_ACTORS.
MEASURED: dict[tuple[str, int], float] = {
    ("td3", 1): 59.9, ("td3", 2): 92.6,
    ("darc", 1): 23.2, ("darc", 2): 39.0,
    ("ccep", 1): 27.0, ("ccep", 2): 43.7,
    ("cmaes", 1): 8.0,
}
MEASURED_ACTORS = {"td3": 1, "darc": 2, "ccep": 5, "cmaes": 10}

# Methods measured side by side with one of MEASURED's, at their default actor counts: (that method, the median
# per-round ratio of env steps per CPU-second). docs/performance.md, "Every other method".
RELATIVE: dict[str, tuple[str, float]] = {
    "sac": ("td3", 0.628),
    "gd3": ("darc", 0.123),  # its softmax over sampled actions
    "tddr": ("darc", 0.935),
    "serda": ("darc", 0.953),  # its K-means refit, every 5000 steps, is not in the ratio (a small share)
    "cal": ("darc", 1.117),  # one shared minibatch per step
    "cal_reference": ("darc", 1.337),
    "teen": ("ccep", 0.444),
}
# Not measured: CEPG is priced as CMAES, the same CEM-RL loop.
PROXY = {"cepg": "cmaes"}
MEASURED_TASK = "HalfCheetah-v5"  # the one task of the table: any other task borrows its rates, and says so

# Seconds a job costs outside its training loop where the launcher starts each job in a process of its own: the
# process start, imports, composing its config, building its env and agent, the final writes; on SLURM also the
# scheduler starting it and submitit's wrapper. Medians of benchmarks/job_start.py (docs/performance.md, "A job's
# start"). A sweep of many short jobs is mostly this; launchers that reuse one process (basic, joblib) pay it once.
PROCESS_START_S = 2.3
SLURM_START_S = 3.8


@dataclass(frozen=True)
class Rate:
    """Env steps per second of one run using `threads` cores, and where the number comes from."""

    steps_per_s: float
    threads: int
    source: str
    borrowed_for: str = ""  # the task this rate, measured on MEASURED_TASK, stands in for ("": its own)


def reference_rate(algo: str, n_actors: int, threads: int | None, task: str = MEASURED_TASK) -> Rate | None:
    """The reference machine's rate for a run of `algo` with `n_actors` actors and `threads` torch threads
    (None: the table's largest) on the gymnasium id `task`, or None for an algorithm the table cannot price. A
    RELATIVE method's rate is its base's times the measured ratio (measured at one thread, applied at every count).
    Actor counts other than the measured one are scaled linearly (an update's cost grows with the number of
    actor-critic pairs). Every rate was measured on MEASURED_TASK: on another task it is borrowed, and the Rate
    says for which (a task with larger observations, Humanoid's, runs slower)."""
    measured, ratio = RELATIVE.get(algo, (PROXY.get(algo, algo), 1.0))
    rows = {t: rate for (name, t), rate in MEASURED.items() if name == measured}
    if not rows:
        return None
    usable = [t for t in rows if threads is None or t <= threads] or [min(rows)]
    t = max(usable)
    ref_actors = MEASURED_ACTORS[measured]
    if algo in RELATIVE:
        label = f"reference: {measured} x {ratio} for {algo} (measured side by side)"
    else:
        label = f"reference: {measured}" + (f" for {algo}" if measured != algo else "")
    label += f", {plural(t, 'thread')}"
    if n_actors != ref_actors:
        label += f", scaled from {ref_actors} to {plural(n_actors, 'actor')}"
    return Rate(rows[t] * ratio * ref_actors / n_actors, t, label, "" if task == MEASURED_TASK else task)
