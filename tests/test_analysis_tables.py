"""Tables: numbers against an independent computation, n/N, marks, notes, and the three formats."""

import io
import re

import numpy as np
import pandas as pd
import pytest
from synthetic_runs import seed_values, write_run

from analysis.grids import TABLES, GridMismatchError
from analysis.runs import load_runs
from analysis.tables import build_table, render, to_frame

TABLE3 = TABLES[3]


def write_table3(root, skip=()):
    """Every cell of Table III with 5 seeds; returns {(row label, env): values}.
    ``skip`` holds (label, env, seed) to leave out."""
    expected = {}
    for i, row in enumerate(TABLE3.rows):
        for j, env in enumerate(TABLE3.envs):
            values = seed_values(-10.0 - 3 * i - 7 * j, 0.5 + 0.1 * i)
            kept = [v for s, v in enumerate(values) if (row.label, env, s) not in skip]
            for seed, value in enumerate(values):
                if (row.label, env, seed) not in skip:
                    write_run(root, row.algo, env, row.beta, seed, final=value)
            expected[(row.label, env)] = kept
    return expected


def test_table_numbers_match_an_independent_computation(tmp_path):
    expected = write_table3(tmp_path)
    table = build_table(TABLE3, load_runs([tmp_path]))
    frame = to_frame(table)
    assert len(frame) == len(TABLE3.rows) * len(TABLE3.envs)
    for rec in frame.itertuples():
        values = np.array(expected[(rec.row, rec.env)])
        assert rec.n == 5
        assert rec.mean == pytest.approx(values.mean())
        assert rec.std == pytest.approx(np.sqrt(((values - values.mean()) ** 2).sum() / 4))
    markdown = render(table, "markdown")
    cal = TABLE3.rows[1]  # not the best beta of CAL, so not bold
    values = np.array(expected[(cal.label, "nav2d_v1")])
    assert f"| {cal.label} | {values.mean():.3f} ± {values.std(ddof=1):.3f}" in markdown
    assert "sample standard deviation (ddof = 1)" in markdown
    assert "the last 300 of 1000 environment steps (3 deterministic episodes every 100 steps" in markdown


def test_missing_seed_failed_run_and_corrupt_csv(tmp_path):
    cal = TABLE3.rows[0]
    write_table3(tmp_path, skip={(cal.label, "ant_nav", 4), (cal.label, "ant_nav", 3)})
    write_run(tmp_path, "cal", "ant_nav", 0.01, 4, final=None, status="failed", error="RuntimeError: nan")
    corrupt = write_run(tmp_path / "other", "cal", "ant_nav", 0.01, 3, final=-1.0)
    (corrupt / "eval.csv").write_text("step,return_mean\n1,2,3,4\n\x00\x00\n")
    runset = load_runs([tmp_path])
    table = build_table(TABLE3, runset)
    cell = table.cell(cal, "ant_nav")
    assert len(cell.values) == 3
    row = next(line for line in render(table, "markdown").splitlines() if line.startswith(f"| {cal.label} |"))
    assert row.split(" | ")[2].endswith("(3/5) |")
    notes = " ".join(table.notes)
    assert "of this grid's runs: 1 failed " in notes
    assert "Skipped 1 unreadable run directory " in notes
    assert "1 cell has fewer than 5 completed seeds" in notes


def _pair(root, algo, env, base, ours):
    for seed, value in enumerate(base):
        write_run(root, algo, env, 0.0, seed, final=value)
    for seed, value in enumerate(ours):
        write_run(root, algo, env, 0.001, seed, final=value)


def test_bold_and_dagger_against_the_baseline(tmp_path):
    _pair(tmp_path, "darc", "hopper", seed_values(100, 1), seed_values(200, 1))  # higher, significant
    _pair(tmp_path, "darc", "walker2d", seed_values(100, 30), seed_values(101, 30))  # higher, not significant
    _pair(tmp_path, "darc", "humanoid", seed_values(200, 1), seed_values(100, 1))  # lower, significant
    table = build_table(TABLES[1], load_runs([tmp_path]))
    ours, base = TABLES[1].rows[1], TABLES[1].rows[0]
    marks = {
        env: (table.cell(ours, env).bold, table.cell(ours, env).dagger) for env in ("hopper", "walker2d", "humanoid")
    }
    assert marks == {"hopper": (True, True), "walker2d": (True, False), "humanoid": (False, True)}
    assert not any(table.cell(base, env).bold or table.cell(base, env).dagger for env in TABLES[1].envs)
    text = render(table, "markdown")
    assert "**200.00 ± 1.58**†" in text and "**101.00 ± 47.43** |" in text and "| 100.00 ± 1.58† |" in text
    assert "Bold: Ours+X has a higher mean than X" in table.caption and "Welch" in table.caption


def test_best_beta_is_bold_and_daggered_against_the_runner_up(tmp_path):
    values = {0.01: seed_values(-20, 1), 0.001: seed_values(-8, 1), 0.0001: seed_values(-8.5, 1)}
    for beta, finals in values.items():
        for seed, value in enumerate(finals):
            write_run(tmp_path, "cal", "nav2d_v1", beta, seed, final=value)
            write_run(
                tmp_path,
                "darc",
                "nav2d_v1",
                beta,
                seed,
                final=value - 5 * (beta == 0.01) + 30 * (beta == 0.01),
            )
    table = build_table(TABLE3, load_runs([tmp_path]))
    cal = {row.beta: table.cell(row, "nav2d_v1") for row in TABLE3.rows if row.algo == "cal"}
    darc = {row.beta: table.cell(row, "nav2d_v1") for row in TABLE3.rows if row.algo == "darc"}
    assert [c.bold for c in cal.values()] == [False, True, False]
    assert not cal[0.001].dagger and cal[0.001].p_value > 0.05  # -8 vs -8.5 with spread 1.58
    assert [c.bold for c in darc.values()] == [True, False, False] and darc[0.01].dagger


def test_latex_and_csv_parse(tmp_path):
    write_table3(tmp_path)
    table = build_table(TABLE3, load_runs([tmp_path]), compare_paper=True)
    latex = render(table, "latex")
    assert latex.count(r"\begin{tabular}") == latex.count(r"\end{tabular}") == 1
    assert latex.count("{") == latex.count("}")
    body = latex.split(r"\midrule")[1].split(r"\bottomrule")[0].strip().splitlines()
    assert len(body) == len(TABLE3.rows)
    columns = 1 + 2 * len(TABLE3.envs)
    assert all(line.endswith(r"\\") and line.count("&") == columns - 1 for line in body)
    assert all(line.count("$") % 2 == 0 for line in body)
    assert re.search(r"\\begin\{tabular\}\{l(c+)\}", latex).group(1) == "c" * (columns - 1)
    frame = pd.read_csv(io.StringIO(render(table, "csv")))
    assert len(frame) == len(TABLE3.rows) * len(TABLE3.envs)
    assert {
        "row",
        "env",
        "n",
        "mean",
        "std",
        "bold",
        "dagger",
        "p_welch",
        "paper_mean",
        "delta_paper_std",
    } <= set(frame)


def test_compare_paper_gives_the_published_value_and_the_gap_in_its_std(tmp_path):
    expected = write_table3(tmp_path)
    table = build_table(TABLE3, load_runs([tmp_path]), compare_paper=True)
    cal = TABLE3.rows[1]  # 0.001 (CAL); paper: -7.960 ± 0.648 on 2DNav-v1
    cell = table.cell(cal, "nav2d_v1")
    assert cell.paper == (-7.960, 0.648)
    mean = np.mean(expected[(cal.label, "nav2d_v1")])
    assert cell.paper_delta == pytest.approx((mean - -7.960) / 0.648)
    assert f"-7.960 ± 0.648 (Δ {(mean + 7.960) / 0.648:+.1f}σ)" in render(table, "markdown")


def test_runs_of_another_grid_are_refused_with_what_was_found(tmp_path):
    write_run(tmp_path, "tddr", "nav2d_v1", 0.001, 0, final=-11.0)
    with pytest.raises(GridMismatchError, match=r"(?s)table 1 needs:.*darc on halfcheetah.*found:\n  tddr on nav2d_v1"):
        build_table(TABLES[1], load_runs([tmp_path]))


def test_runs_outside_the_grid_are_noted(tmp_path):
    write_table3(tmp_path)
    write_run(tmp_path, "cal", "nav2d_v1", 0.001, 0, final=-5.0, n_actors=5)  # a Fig. 5 run
    table = build_table(TABLE3, load_runs([tmp_path]))
    assert any("outside" in n and "cal on nav2d_v1: beta 0.001; n_actors 5" in n for n in table.notes)
