"""The jobs of a sweep: the union of several Cartesian grids, each swept as Hydra's BasicSweeper sweeps its params.

One owner for the expansion: the union sweeper (hydra_plugins/rdr_sweeper) launches these jobs, and the analysis
reads a finished sweep's plan back from its multirun.yaml with the same function (analysis/sweep_plan.py).
"""

from __future__ import annotations

from typing import Any

from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
from hydra.core.override_parser.overrides_parser import OverridesParser


def union_jobs(params: Any, grids: Any, arguments: list[str], config_loader: Any = None) -> list[list[str]]:
    """The override lists of every job of ``params`` x each grid, then the command line's ``arguments`` (a key
    given later replaces it), in grid order, without repeats; with no grids, the one grid of ``params``."""
    parser = OverridesParser.create(config_loader=config_loader)
    jobs, seen = [], set()
    for grid in [dict(g) for g in grids or []] or [{}]:
        lines = [f"{key}={value}" for key, value in {**dict(params or {}), **grid}.items()] + list(arguments)
        (batch,) = BasicSweeper.split_arguments(parser.parse_overrides(lines), None)
        for job in batch:
            if frozenset(job) not in seen:
                seen.add(frozenset(job))
                jobs.append(job)
    return jobs
