"""conf/experiment/*.yaml launch exactly the grids the tables and figures of analysis/grids.py read."""

import itertools
from pathlib import Path

import pytest
from hydra.core.override_parser.overrides_parser import OverridesParser
from omegaconf import OmegaConf

from analysis.grids import ACTOR_COUNT_FIGURE, CURVE_FIGURES, N_SEEDS, PAPER_N_ACTORS, TABLES

CONF = Path(__file__).resolve().parents[1] / "conf"
PRESETS = {
    "table1": TABLES[1].cells(),
    "table2": TABLES[2].cells(),
    "table3": TABLES[3].cells(),
    "fig3": CURVE_FIGURES[3].cells(),
    "fig4": CURVE_FIGURES[4].cells(),
    "fig5": ACTOR_COUNT_FIGURE.cells(),
}


def _values(key, value):
    """The values one sweep override (e.g. "beta=0,0.001" or "seed=range(5)") takes."""
    (override,) = OverridesParser.create().parse_overrides([f"{key}={value}"])
    return list(override.sweep_string_iterator()) if override.is_sweep_override() else [str(value)]


def expand(name):
    """The jobs of a preset, computed here without Hydra's sweepers: params x each grid, as (cell, seed)."""
    sweeper = OmegaConf.to_container(OmegaConf.load(CONF / "experiment" / f"{name}.yaml").hydra.sweeper)
    jobs = set()
    for grid in sweeper.get("grids") or [{}]:
        keys = {**sweeper["params"], **grid}
        for combo in itertools.product(*(_values(k, v) for k, v in keys.items())):
            job = dict(zip(keys, combo, strict=True))
            n_actors = int(job["n_actors"]) if "n_actors" in job else PAPER_N_ACTORS[job["algo"]]
            jobs.add(((job["algo"], job["env"], float(job["beta"]), n_actors), int(job["seed"])))
    return jobs


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_preset_grid_is_the_analysis_grid(name):
    text = (CONF / "experiment" / f"{name}.yaml").read_text()
    assert text.startswith("# @package _global_\n")
    assert OmegaConf.create(text).sweep == name
    jobs = expand(name)
    assert jobs == {(cell, seed) for cell in PRESETS[name] for seed in range(N_SEEDS)}
    assert not any(cell[3] == 1 and cell[2] > 0 for cell, _ in jobs), "RDR needs at least 2 actors"


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_preset_composes_with_the_paper_budget(name):
    from hydra import compose, initialize_config_dir

    import rdr.commands.hydra_config

    rdr.commands.hydra_config.register()
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("config", overrides=[f"experiment={name}", "budget=short"], return_hydra_config=True)
        assert (cfg.sweep, cfg.budget.name) == (name, "short")
        assert compose("config", overrides=[f"experiment={name}"]).budget.name == "paper"
    assert cfg.hydra.sweeper._target_.endswith("UnionSweeper")  # the platform's sweeper for every sweep
