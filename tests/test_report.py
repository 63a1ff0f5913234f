"""python -m analysis report: the results page of synthetic sweeps (one seed, partly finished with a plan, a
damaged run, the paper's Table II preset), and python -m analysis publish."""

import json

import numpy as np
import pytest
import yaml
from helpers import CONF
from omegaconf import OmegaConf
from synthetic_runs import curve, seed_values, write_run

from analysis.cli import main
from analysis.grids import N_SEEDS, TABLES
from analysis.publish import publish, vouched_published
from analysis.stats import welch_pvalue
from analysis.sweep_plan import read_plans
from rdr.storage.run_record import as_record

DARC_BASE, DARC_RDR = seed_values(-16.0, 0.5, 3), seed_values(-10.0, 0.5, 3)


def _plan(root, grids, command=("experiment=test",), params=None):
    """The multirun.yaml Hydra writes at a sweep's root, reduced to what the report reads."""
    root.mkdir(parents=True, exist_ok=True)
    cfg = {"hydra": {"sweeper": {"params": params, "grids": grids}, "overrides": {"task": list(command)}}}
    (root / "multirun.yaml").write_text(yaml.safe_dump(cfg))


def _overrides(run_dir, **values):
    (run_dir / ".hydra").mkdir(exist_ok=True)
    lines = [f"{k}={v}" for k, v in values.items()] + ["experiment=test"]
    (run_dir / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(lines))


def _run(root, algo, beta, seed, final, **kwargs):
    path = write_run(root, algo, "nav2d_v2", beta, seed, final, **kwargs)
    _overrides(path, algo=algo, beta=f"{beta:g}", seed=seed)
    return path


@pytest.fixture
def partial(tmp_path):
    """A planned sweep of DARC at beta 0 and 0.001 and TD3, 4 seeds: DARC's seeds 0-2 completed, seed 3 of
    beta 0 failed and of beta 0.001 never started, TD3 seed 0 completed and seed 1 damaged (unreadable)."""
    root = tmp_path / "runs" / "test"
    _plan(root, [{"algo": "darc", "beta": "0,0.001", "seed": "range(4)"}, {"algo": "td3", "beta": "0",
                                                                          "seed": "0,1"}])
    for seed, (base, rdr) in enumerate(zip(DARC_BASE, DARC_RDR, strict=True)):
        _run(root, "darc", 0.0, seed, base)
        _run(root, "darc", 0.001, seed, rdr)
    _run(root, "darc", 0.0, 3, None, status="failed", error="RuntimeError: out of memory\nmore")
    _run(root, "td3", 0.0, 0, -30.0)
    damaged = _run(root, "td3", 0.0, 1, -31.0)
    (damaged / "result.json").write_bytes(b"\xff{not json")
    return root


def _page(root, out, *extra):
    assert main(["report", str(root), "--out", str(out), "--reps", "200", *extra]) == 0
    return (out / "README.md").read_text()


def test_partly_finished_sweep_page(partial, tmp_path):
    page = _page(partial, tmp_path / "page")
    # the cell table: mean ± std, seeds completed of planned, the Welch mark against beta = 0, the paper's value
    mean, std = np.mean(DARC_RDR), np.std(DARC_RDR, ddof=1)
    row = next(line for line in page.splitlines() if line.startswith("| DARC + RDR, beta=0.001 |"))
    assert f"| {mean:.3f} ± {std:.3f} |" in row and "| 3/4 (0-2) |" in row
    assert f"{mean - np.mean(DARC_BASE):+.3f} [" in row and " ↑ " in row
    assert f"(p = {welch_pvalue(DARC_RDR, DARC_BASE):.2g})" in row
    assert "| -10.120 ± 0.752 (Table II) |" in row  # published_results: Ours+DARC on 2DNav-v2
    assert "| DARC, beta=0 |" in page and "| 3/4 (0-2) | base |" in page
    assert "| TD3, beta=0 | -30.000 | - | 1/2 (0) | - |" in page  # no RDR cell of TD3 compares with it
    # the reading says the direction, and the paper's
    assert ("- DARC + RDR, beta=0.001: higher than its base beyond the CI" in page
            and "The paper (Table II): -10.120 against -16.487, higher: the same direction as ours." in page)
    assert "2DNav-v2: 1 of 1 RDR cell with a base differs from it beyond the 95% CI (1 higher); by the means " \
           "alone, 1 higher; the paper reports this task in Table II." in page
    # nothing silently dropped: the failed run with its error and remedy, the job never started, the damaged run
    assert "darc/nav2d_v2/beta0-n2/seed3`: failed (RuntimeError: out of memory) at step 500: read the error" in page
    assert ("- not started: algo=darc beta=0.001 seed 3: `python launch.py -m experiment=test algo=darc beta=0.001` "
            "runs it") in page
    assert "td3/nav2d_v2/beta0-n1/seed1`: unreadable or damaged (" in page
    # every cell's rerun command, from the plan
    assert "| 2DNav-v2: TD3, beta=0 | `python launch.py -m experiment=test algo=td3 beta=0` |" in page
    # what was run: the plan, the budget's share of the paper's, the cost
    assert "`python launch.py -m experiment=test`, 10 jobs planned" in page
    assert "1,000 environment steps per run (0.1% of the paper's 1,000,000-step protocol)" in page
    assert "1 planned job not started; 1 unreadable or damaged" in page
    # figures beside it, their numbers as CSV, and cells.csv
    out = tmp_path / "page"
    for stem in ("curves_nav2d_v2", "aggregate_iqm", "aggregate_improvement", "cells"):
        assert (out / f"{stem}.csv").is_file()
    assert "![Learning curves, 2DNav-v2](curves_nav2d_v2.png)" in page
    cells = __import__("pandas").read_csv(out / "cells.csv")
    darc = cells[(cells.algo == "darc") & (cells.beta == 0.001)].iloc[0]
    assert (darc.completed, darc.planned, darc.paper_mean) == (3, 4, -10.120)


def test_page_is_deterministic_and_its_figures_carry_no_date(partial, tmp_path):
    first = _page(partial, tmp_path / "a")
    png = (tmp_path / "a" / "curves_nav2d_v2.png").read_bytes()
    assert b"tIME" not in png and b"Date" not in png and b"Software" not in png
    assert _page(partial, tmp_path / "a") == first  # again, into the same folder
    (tmp_path / "b").mkdir()
    assert _page(partial, tmp_path / "b").replace("--out " + str(tmp_path / "b"), "") == \
        first.replace("--out " + str(tmp_path / "a"), "")


def test_one_seed_sweep_without_a_plan(tmp_path):
    root = tmp_path / "runs" / "one"
    for algo, beta, final in [("cal", 0.0, -14.0), ("cal", 0.001, -9.0)]:
        _run(root, algo, beta, 0, final)
    page = _page(root, tmp_path / "page")
    assert ("| CAL + RDR, beta=0.001 | -9.000 | - | 1/1 found (0) | fewer than 3 seeds a side | -9.123 ± 0.607 "
            "(Table II) |") in page
    assert "No RDR cell and its base have 3 or more completed seeds each." in page
    # the rerun command comes from the run's own overrides
    assert "| 2DNav-v2: CAL + RDR, beta=0.001 | `python launch.py algo=cal beta=0.001 experiment=test seed=0` |" in page
    assert "Nothing: every planned run completed" in page
    (root / "multirun.yaml").write_text("hydra: [not, a, plan")  # a damaged plan is named, never silently dropped
    page = _page(root, tmp_path / "page")
    assert "multirun.yaml`: the sweep's plan is unreadable (" in page and "| 1/1 found (0) |" in page


@pytest.mark.parametrize("number", [1, 2, 3])
def test_paper_presets(tmp_path, number):
    """Each paper preset's plan expands to its table's cells x 5 seeds; the first planned cell, run, gets the
    paper's value of that table."""
    preset = OmegaConf.load(CONF / "experiment" / f"table{number}.yaml")
    root = tmp_path / "runs" / f"table{number}"
    sweeper = OmegaConf.to_container(preset.hydra.sweeper)
    _plan(root, sweeper.get("grids"), (f"experiment=table{number}",), sweeper["params"])
    (plan,) = read_plans([root])
    first = plan.jobs[0]
    cell = [job for job in plan.jobs if all(job[k] == first[k] for k in job if k != "seed")]
    for job in cell:
        path = write_run(root, first["algo"], first["env"], float(first["beta"]), int(job["seed"]),
                         -20.0 + int(job["seed"]))
        _overrides(path, **job)
    page = _page(root, tmp_path / "page")
    planned = len(TABLES[number].cells()) * N_SEEDS
    assert len(plan.jobs) == planned and f"{planned} jobs planned" in page
    assert f"{planned - N_SEEDS} planned jobs not started" in page
    row = next(line for line in page.splitlines() if line.startswith("| ") and "| -18.000 ± 1.581 |" in line)
    assert "| 5/5 (0-4) |" in row and f"(Table {'I' * number}) |" in row
    if number == 2:  # TDDR + RDR alone: no base, no mechanism columns in synthetic runs
        # a figure the runs cannot give is a line saying why; the others are still drawn
        assert "![Aggregate scores](aggregate_iqm.png)" in page
        assert "The probability of improvement: not drawn: no RDR cell has a completed beta = 0 base" in page
        assert "The mechanism figure: not drawn: no multi-actor run (at the paper's actor count) has logged " \
            "unit_overlap" in page


def test_report_refuses_out_inside_a_run(partial):
    run = next(partial.rglob("result.json")).parent
    assert main(["report", str(partial), "--out", str(run / "page")]) == 1


def test_publish_copies_records_not_weights_and_never_overwrites(tmp_path):
    root = tmp_path / "runs" / "pub"
    run = _run(root, "td3", 0.0, 0, -30.0)
    (run / "agent.pt").write_bytes(b"weights")
    record = json.loads((run / "result.json").read_text())
    record["files"] = {"eval.csv": {}, "agent.pt": {}}
    assert vouched_published(as_record(record)) == ["eval.csv"]
    dest = tmp_path / "published"
    assert publish(root, dest) == 4  # result.json, eval.csv, train.csv, .hydra/overrides.yaml; no agent.pt
    copied = dest / run.relative_to(root)
    assert not (copied / "agent.pt").exists() and (copied / "eval.csv").read_bytes() == (run / "eval.csv").read_bytes()
    assert publish(root, dest) == 0  # nothing new
    (copied / "eval.csv").write_text("changed")
    assert main(["publish", str(root), "--to", str(dest)]) == 1
    assert (copied / "eval.csv").read_text() == "changed"


def test_per_actor_scores_shown_where_a_rescoring_leaves_the_rules_interval(tmp_path):
    """Actor 0 alone scores 5 above the rule at every evaluation and its critic rates it higher: best_critic's mean
    lies outside the rule's CI and is shown; actor_mean (the rule + 2.5) too; the reported number stays the rule's."""
    root = tmp_path / "runs" / "actors"
    for seed, final in enumerate(DARC_BASE):
        rule = curve(final)
        _run(root, "darc", 0.0, seed, final, columns={
            "actor0_return_mean": rule + 5.0, "actor1_return_mean": rule, "actor0_q": 2.0, "actor1_q": 1.0})
    page = _page(root, tmp_path / "page")
    mean = np.mean(DARC_BASE)
    assert f"| DARC, beta=0 | {mean:.3f} ± " in page
    assert "| `best_critic`: the best actor by its critic" in page and f"| {mean + 5:.3f} |" in page
    assert f"| `actor_mean`: each actor alone, the mean over the actors | {mean + 2.5:.3f} |" in page


def _attempts(run_dir, *start_steps):
    """Give the run's record one attempt per start step, each a go ending where the next begins."""
    record = json.loads((run_dir / "result.json").read_text())
    ends = [*start_steps[1:], record["steps"]]
    record["attempts"] = [
        {"started_at": None, "hostname": "node", "slurm": None, "torch_threads": 1, "finished_at": None,
         "status": "completed" if i == len(start_steps) - 1 else "interrupted", "start_step": start,
         "steps": end, "wall_time_s": 1.0, "env_steps_per_s": 100.0, "error": None}
        for i, (start, end) in enumerate(zip(start_steps, ends, strict=True))]
    (run_dir / "result.json").write_text(json.dumps(record))


def test_a_page_says_which_runs_were_resumed_and_which_started_again(tmp_path):
    root = tmp_path / "runs" / "attempts"
    for seed, (base, rdr) in enumerate(zip(DARC_BASE, DARC_RDR, strict=True)):
        _run(root, "darc", 0.0, seed, base)
        _run(root, "darc", 0.001, seed, rdr)
    assert "(6 completed), each in one attempt" in _page(root, tmp_path / "page")
    _attempts(root / "darc" / "nav2d_v2" / "beta0-n2" / "seed0", 0, 400)  # resumed from a checkpoint at 400
    _attempts(root / "darc" / "nav2d_v2" / "beta0-n2" / "seed1", 0, 600, 800)
    _attempts(root / "darc" / "nav2d_v2" / "beta0.001-n2" / "seed2", 0, 0)  # retry=restart
    page = _page(root, tmp_path / "page")
    assert "(6 completed), 2 runs resumed from a checkpoint, 1 run started again from step 0" in page
    assert "CPU-hours spent in 10 attempts" in page


def test_readings_place_a_beta_the_paper_reports_elsewhere_and_rank_the_betas(tmp_path):
    """DARC at beta 0.01 is in the paper's Table III (2DNav-v1, AntNav), not on 2DNav-v2; of the RDR betas run,
    the page names the one with the highest mean beside the one Table III has highest. A beta = 0 cell no RDR
    cell is compared with is not called a base."""
    root = tmp_path / "runs" / "betas"
    for seed, base in enumerate(DARC_BASE):
        _run(root, "darc", 0.0, seed, base)
        _run(root, "darc", 0.001, seed, base + 1.0)
        _run(root, "darc", 0.01, seed, base + 2.0)
        _run(root, "sac", 0.0, seed, base)
    page = _page(root, tmp_path / "page")
    assert ("- DARC + RDR, beta=0.01: higher than its base beyond the CI (-14.000 against -16.000, difference "
            "+2.000 [") in page
    assert "The paper reports it on 2DNav-v1 and AntNav only (Table III), not on 2DNav-v2." in page
    assert ("  - DARC: of beta 0.001, 0.01, beta = 0.01 has the highest mean; the paper's Table III (2DNav-v1 and "
            "AntNav) has beta = 0.001 highest.") in page
    rows = {line.split(" | ")[0]: line for line in page.splitlines() if line.startswith("| ")}
    assert rows["| DARC, beta=0"].endswith("| 3/3 found (0-2) | base | -16.487 ± 1.364 (Table II) |")
    assert rows["| SAC, beta=0"].endswith("| 3/3 found (0-2) | - | -12.566 ± 1.255 (Table II) |")


def test_mechanism_numbers_hold_every_metric_the_figure_draws(tmp_path):
    root = tmp_path / "runs" / "mechanism"
    for seed in range(3):
        for beta, (cosine, dead, overlap) in {0.0: (0.3, 0.1, 0.5), 0.001: (0.0, 0.2, 0.05)}.items():
            _run(root, "cal", beta, seed, -10.0 - seed, phi_cosine=cosine,
                 columns={"dead_frac": dead, "unit_overlap": overlap, "unit_overlap_l1": overlap})
    page = _page(root, tmp_path / "page")
    frame = __import__("pandas").read_csv(tmp_path / "page" / "mechanism.csv")
    assert list(frame.columns) == ["algo", "env", "beta", "phi_cosine_last", "dead_frac_last", "unit_overlap_l1_last"]
    values = frame[["beta", "phi_cosine_last", "dead_frac_last", "unit_overlap_l1_last"]].to_numpy()
    np.testing.assert_allclose(values, [[0.0, 0.3, 0.1, 0.5], [0.001, 0.0, 0.2, 0.05]])
    assert ("CAL on 2DNav-v2: phi cosine 0.300 to 0.000, dead units (phi) 0.100 to 0.200, unit overlap in layer 1 "
            "0.500 to 0.050.") in page
