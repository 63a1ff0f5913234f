"""Reference returns of the tasks, the one table of them: by task config name (conf/env/NAME.yaml), at the
task's default horizon, the return of a uniformly random policy and the optimal return, each with where it
comes from and how it was found.

The tuner's objective scales a final return from the random policy's (0) to the optimum (1), rdr/tune/score.py;
the analysis's `--normalise optimal` divides by the distance to the optimum, analysis/scores.py. Only exact
optima are listed: the best returns found on ReacherNav and AntNav are lower bounds (docs/tasks.md, "Optimal
returns"), and one taken for the optimum would overstate every score.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Reference:
    value: float
    source: str  # how it was found: the command or computation, and the document that gives it


@dataclass(frozen=True)
class TaskReferences:
    random: Reference | None = None  # the mean return of uniformly random actions
    optimum: Reference | None = None  # the best return any policy can reach


REFERENCE_RETURNS: dict[str, TaskReferences] = {
    "nav2d_v1": TaskReferences(
        random=Reference(-1246.2, "uniformly random actions, mean of 10 episodes: python benchmarks/random_policy.py "
                                  "RDR/Nav2D-v1 --episodes 10 --seed 100 (README, 'Quick start')"),
        optimum=Reference(-0.2833, "3 steps (0.1, 0.1), (0.1, 0.1), (0.05, 0.05); the lattice search of "
                                   "benchmarks/nav_optimum.py finds the same plan (docs/tasks.md, 'Optimal returns')")),
    "nav2d_v1_far": TaskReferences(
        optimum=Reference(-6.3660, "ten diagonal steps (0.1, 0.1): benchmarks/nav_optimum.py nav2d_v1_far "
                                   "(docs/tasks.md, 'Optimal returns')")),
    "nav2d_v2": TaskReferences(
        optimum=Reference(-7.155, "dynamic programming on a 0.00125 lattice, replayed through the env: "
                                  "benchmarks/nav_optimum.py nav2d_v2 --grid 0.00125 "
                                  "(docs/tasks.md, 'Optimal returns')")),
}


def optimal_returns() -> dict[str, float]:
    """{task: optimal return} of the tasks with a known optimum."""
    return {task: refs.optimum.value for task, refs in REFERENCE_RETURNS.items() if refs.optimum is not None}


def score_ranges() -> dict[str, tuple[float, float]]:
    """{task: (random policy's return, optimal return)} of the tasks that have both."""
    return {task: (refs.random.value, refs.optimum.value) for task, refs in REFERENCE_RETURNS.items()
            if refs.random is not None and refs.optimum is not None}
