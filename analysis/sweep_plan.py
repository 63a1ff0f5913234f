"""What a sweep planned, read back from the multirun.yaml Hydra writes at the sweep's root.

A run directory exists only once its job has started, so the runs alone cannot say how many seeds a cell was
meant to have, nor which cells never started. The sweep's multirun.yaml holds the command line and the
sweeper's params and grids; expanded as the union sweeper expands them (one owner: rdr.config.sweep_grids), they give
every planned job's overrides. A run is matched to its job by the overrides in its .hydra/overrides.yaml, compared on
the keys that vary between the plan's jobs.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

from omegaconf import OmegaConf

from rdr.config.sweep_grids import union_jobs
from rdr.storage.records import run_dirs_under

PLAN_FILE = "multirun.yaml"
LAUNCH = "python launch.py"

JobKey = tuple[tuple[str, str], ...]
"""A job's values of the plan's varying keys other than the seed, in the plan's key order: its cell."""


def parse_overrides(overrides: Iterable[str]) -> dict[str, str]:
    """``key=value`` strings as a mapping, a leading ``+``/``++``/``~`` kept in the key (it changes what the
    override does)."""
    pairs = (line.split("=", 1) for line in overrides if "=" in line)
    return {key: value for key, value in pairs}


@dataclass(frozen=True)
class SweepPlan:
    root: Path
    """The sweep's folder (where multirun.yaml lies)."""
    command: tuple[str, ...]
    """The sweep's command-line overrides, as the user typed them."""
    jobs: tuple[dict[str, str], ...]
    """Every planned job's overrides."""

    @cached_property
    def varying(self) -> list[str]:
        """The keys whose value differs between jobs, in the order the first job names them."""
        keys = list(dict.fromkeys(k for job in self.jobs for k in job))
        return [k for k in keys if len({job.get(k) for job in self.jobs}) > 1]

    def cell_of(self, overrides: dict[str, str]) -> JobKey:
        return tuple((k, overrides.get(k, "")) for k in self.varying if k != "seed")

    @cached_property
    def seeds(self) -> dict[JobKey, list[str]]:
        """The planned seeds of each cell, in plan order (computed once: every run of the sweep asks)."""
        found: dict[JobKey, list[str]] = {}
        for job in self.jobs:
            found.setdefault(self.cell_of(job), []).append(job.get("seed", ""))
        return found

    @property
    def launch_line(self) -> str:
        """The command that launched the sweep."""
        return " ".join([LAUNCH, "-m", *self.command])

    def rerun_command(self, cell: JobKey) -> str:
        """The command that runs this cell's planned jobs: the sweep's command with the cell's values in place
        of the keys it sweeps (a completed run is skipped; ``run_root=DIR`` trains it again elsewhere)."""
        values = dict(cell)
        line = [f"{key}={values.pop(key)}" if key in values else f"{key}={value}"
                for key, value in parse_overrides(self.command).items()]
        line += [f"{key}={value}" for key, value in values.items()]
        return " ".join([LAUNCH, "-m", *line])


def read_plans(roots: Sequence[Path], problems: list[str] | None = None) -> list[SweepPlan]:
    """The plan of every sweep folder under ``roots`` (or at them, or above a run given directly) that holds a
    multirun.yaml, sorted by folder; one that cannot be read is left out, and named in ``problems``."""
    places = {p.resolve(): p for root in roots for p in _plan_files(root)}
    plans = []
    for key in sorted(places):
        try:
            plans.append(_read_plan(places[key]))
        except Exception as err:  # noqa: BLE001 - any unreadable plan: its runs are still reported, as found
            if problems is not None:
                problems.append(f"{places[key]}: {type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}")
    return plans


def _plan_files(root: Path) -> list[Path]:
    found = [root / PLAN_FILE] if (root / PLAN_FILE).is_file() else []
    found += [parent / PLAN_FILE for parent in root.parents if (parent / PLAN_FILE).is_file()][:1]
    inside = {d.resolve() for d in run_dirs_under([root])}
    return found + [p for p in sorted(root.rglob(PLAN_FILE)) if p.parent.resolve() not in inside]


def _read_plan(path: Path) -> SweepPlan:
    cfg = OmegaConf.load(path)
    sweeper = OmegaConf.to_container(cfg.hydra.sweeper, resolve=False)
    command = [str(o) for o in cfg.hydra.overrides.task]
    jobs = union_jobs(sweeper.get("params"), sweeper.get("grids"), command)
    return SweepPlan(path.parent, tuple(command), tuple(parse_overrides(job) for job in jobs))


def run_overrides(run_dir: Path) -> dict[str, str] | None:
    """The overrides a run was launched with (.hydra/overrides.yaml), or None where it has none."""
    path = run_dir / ".hydra" / "overrides.yaml"
    try:
        return parse_overrides(str(o) for o in OmegaConf.load(path))
    except Exception:  # noqa: BLE001 - a missing or unreadable file: the run is matched to no plan
        return None


def plan_of(run_dir: Path, plans: Sequence[SweepPlan]) -> SweepPlan | None:
    """The plan whose folder holds the run."""
    resolved = run_dir.resolve()
    return next((p for p in plans if p.root.resolve() in resolved.parents), None)
