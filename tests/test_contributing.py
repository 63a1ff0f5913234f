"""CONTRIBUTING.md's checklists, checked: every algorithm, task, table and launcher has each piece the platform
needs of it, and a missing one fails naming the file and what to add there."""

import re
from pathlib import Path

import gymnasium as gym
import pytest
from omegaconf import OmegaConf

import rdr.envs  # noqa: F401 - registers the navigation tasks with gymnasium
from analysis.grids import ALGO_LABELS, ENV_LABELS, PAPER_N_ACTORS, TABLES
from analysis.paper import published_frame
from rdr.algos import REGISTRY
from rdr.config import rates
from rdr.recording.trajectory_log import PERTURBATIONS

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"
ALGORITHM_DOCS = ("docs/algorithms-double-actor.md", "docs/algorithms-ensemble-evolutionary.md")


def _options(group: str) -> list[str]:
    return sorted(p.stem for p in (CONF / group).glob("*.yaml"))


def _mentioned(name: str, docs: tuple[str, ...]) -> bool:
    pattern = re.compile(rf"`{re.escape(name)}`|\b{re.escape(name)}\b", re.IGNORECASE)
    return any(pattern.search((ROOT / doc).read_text()) for doc in docs)


def test_contributing_names_every_piece_checked_here():
    text = (ROOT / "CONTRIBUTING.md").read_text()
    for piece in ("rdr/algos/", "conf/algo/", "rdr/config/rates.py", "analysis/grids.py", "rdr/envs/", "conf/env/",
                  "rdr/recording/trajectory_log.py", "docs/tasks.md", "conf/experiment/", "published_results.csv",
                  "conf/launcher/", "rdr/commands/plan.py", "docs/fidelity.md", "tests/test_contributing.py"):
        assert piece in text, f"CONTRIBUTING.md does not name {piece}"


def test_where_things_live_names_every_sub_package_of_rdr():
    text = (ROOT / "CONTRIBUTING.md").read_text().split("## Where things live", 1)[-1].split("\n## ", 1)[0]
    for package in sorted(p.parent.name for p in (ROOT / "rdr").glob("*/__init__.py")):
        assert f"`rdr/{package}/`" in text, f"CONTRIBUTING.md's 'Where things live' does not name rdr/{package}/"


@pytest.mark.parametrize("name", sorted(REGISTRY))
def test_every_algorithm_has_its_pieces(name):
    agent = REGISTRY[name]
    assert name in _options("algo"), f"conf/algo/{name}.yaml is missing: the algo= option of {agent.__name__}"
    actors = agent.config_class().default_actors
    assert rates.reference_rate(name, actors, 1) is not None, (
        f"rdr/config/rates.py cannot price {name}: add it to MEASURED (measured alone), RELATIVE (measured side by "
        "side with a measured method, benchmarks/algo_rates.py) or PROXY, so the dry run estimates its cost")
    assert name in ALGO_LABELS or name.endswith("_reference"), f"analysis/grids.py ALGO_LABELS lacks {name}: its " \
        "label in tables and figures"
    assert PAPER_N_ACTORS.get(name, actors) == actors, (
        f"analysis/grids.py PAPER_N_ACTORS gives {name} {PAPER_N_ACTORS.get(name)} actors, its config "
        f"(rdr/algos/, default_actors) {actors}: the analysis, which never imports the algorithms, keeps a copy")
    assert _mentioned(name.removesuffix("_reference"), ALGORITHM_DOCS), (
        f"neither of {', '.join(ALGORITHM_DOCS)} describes {name}")


@pytest.mark.parametrize("option", _options("algo"))
def test_every_algo_option_is_a_registered_algorithm(option):
    name = OmegaConf.load(CONF / "algo" / f"{option}.yaml").name
    assert name == option and name in REGISTRY, (
        f"conf/algo/{option}.yaml names {name!r}; no class in rdr/algos/ has name = {option!r}")


@pytest.mark.parametrize("option", _options("env"))
def test_every_task_has_its_pieces(option):
    task = OmegaConf.load(CONF / "env" / f"{option}.yaml")
    assert task.name == option, f"conf/env/{option}.yaml sets name={task.name!r}; it must be {option!r}"
    assert task.id in gym.registry, f"{task.id} (conf/env/{option}.yaml) is not registered: rdr/envs/__init__.py"
    assert task.id in PERTURBATIONS, (
        f"rdr/recording/trajectory_log.py PERTURBATIONS lacks {task.id}: how its start is perturbed for the "
        "trajectory figures")
    assert option in ENV_LABELS or option.endswith("_far"), f"analysis/grids.py ENV_LABELS lacks {option}"
    assert _mentioned(option, ("docs/tasks.md",)), f"docs/tasks.md does not describe {option}"


@pytest.mark.parametrize("number", sorted(TABLES))
def test_every_table_has_its_pieces(number):
    assert f"table{number}" in _options("experiment"), (
        f"conf/experiment/table{number}.yaml is missing: the preset that launches Table {number}'s grid")
    published = published_frame()
    assert (published.table == number).any(), f"analysis/data/published_results.csv has no row of table {number}"


@pytest.mark.parametrize("option", _options("launcher"))
def test_every_launcher_is_priced_by_the_dry_run(option):
    from hydra import compose, initialize_config_dir

    import rdr.commands.hydra_config
    from rdr.commands.plan import launcher_parallelism

    rdr.commands.hydra_config.register()
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("config", overrides=[f"launcher={option}"], return_hydra_config=True)
    name, parallel, _ = launcher_parallelism(cfg.hydra, 100)
    assert name != "basic" and parallel >= 1, (
        f"rdr/commands/plan.py launcher_parallelism does not know conf/launcher/{option}.yaml's launcher "
        f"({cfg.hydra.launcher._target_}): the dry run would price its sweep as one job at a time")
