"""Statistics against hand computations on tiny cases."""

import math

import numpy as np
import pytest
from scipy import stats as scipy_stats
from synthetic_runs import write_run

from analysis.aggregate import aggregate_table
from analysis.grids import TABLES
from analysis.runs import load_runs
from analysis.stats import iqm, probability_of_improvement, stratified_bootstrap, summarize, welch_pvalue


def test_summary_is_mean_and_sample_std():
    s = summarize([1.0, 2.0, 6.0])
    assert (s.n, s.mean) == (3, 3.0)
    assert s.std == pytest.approx(math.sqrt(((1 - 3) ** 2 + (2 - 3) ** 2 + (6 - 3) ** 2) / 2))
    one = summarize([4.0, float("nan")])
    assert (one.n, one.mean) == (1, 4.0) and math.isnan(one.std)


def test_welch_matches_the_formula():
    a, b = [1.0, 2.0, 3.0, 4.0], [2.0, 4.0, 9.0]
    va, vb = np.var(a, ddof=1) / 4, np.var(b, ddof=1) / 3
    t = (np.mean(a) - np.mean(b)) / math.sqrt(va + vb)
    df = (va + vb) ** 2 / (va**2 / 3 + vb**2 / 2)
    assert welch_pvalue(a, b) == pytest.approx(2 * scipy_stats.t.sf(abs(t), df))
    assert math.isnan(welch_pvalue([1.0], b))


def test_iqm_is_the_mean_of_the_middle_half():
    assert iqm(np.array([8.0, 1, 7, 2, 6, 3, 5, 4])) == pytest.approx((3 + 4 + 5 + 6) / 4)
    for x in (np.arange(7.0) ** 2, np.array([3.0, -1.0, 2.0, 2.0, 9.0, 0.5]), np.array([4.0])):
        assert iqm(x) == pytest.approx(scipy_stats.trim_mean(x, 0.25))


def test_probability_of_improvement_by_hand():
    # Task 1: 1 beats nothing, 3 beats 2, 5 beats both: 3 of 6 pairs. Task 2: 10 beats both. Ties count 1/2.
    x = [np.array([1.0, 3.0, 5.0]), np.array([10.0])]
    y = [np.array([2.0, 4.0]), np.array([1.0, 2.0])]
    assert probability_of_improvement(x, y) == pytest.approx((3 / 6 + 1.0) / 2)
    assert probability_of_improvement([np.array([2.0])], [np.array([2.0])]) == 0.5


def test_bootstrap_is_reproducible_and_brackets_the_estimate():
    data = [[np.array([0.1, 0.4, 0.5, 0.9]), np.array([0.2, 0.3, 0.8])]]

    def pooled(tasks):
        return iqm(np.concatenate(tasks))

    first = stratified_bootstrap(data, pooled, reps=300, seed=7)
    assert first == stratified_bootstrap(data, pooled, reps=300, seed=7)
    assert first != stratified_bootstrap(data, pooled, reps=300, seed=8)
    assert first.low <= first.value <= first.high
    assert first.value == pytest.approx(pooled(data[0]))
    flat = stratified_bootstrap([[np.array([0.5, 0.5])]], pooled, reps=50)
    assert (flat.low, flat.value, flat.high) == (0.5, 0.5, 0.5)


def test_aggregate_by_hand(tmp_path):
    # nav2d_v1: X = [0, 2], Ours+X = [4, 10] -> min-max (0, 10) -> X [0, .2], Ours [.4, 1].
    # nav2d_v2: X = [1, 3], Ours+X = [3, 5] -> min-max (1, 5) -> X [0, .5], Ours [.5, 1].
    finals = {
        ("nav2d_v1", 0.0): [0, 2],
        ("nav2d_v1", 0.001): [4, 10],
        ("nav2d_v2", 0.0): [1, 3],
        ("nav2d_v2", 0.001): [3, 5],
    }
    for (env, beta), values in finals.items():
        for seed, value in enumerate(values):
            write_run(tmp_path, "tddr", env, beta, seed, final=float(value))
    results = aggregate_table(TABLES[2], load_runs([tmp_path]), reps=200)
    assert [r.label for r in results] == ["TDDR", "all"]
    tddr = results[0]
    assert tddr.n_tasks == 2
    assert tddr.iqm_base.value == pytest.approx((0 + 0.2) / 2)  # sorted [0, 0, .2, .5]: middle two
    assert tddr.iqm_ours.value == pytest.approx((0.5 + 1.0) / 2)  # sorted [.4, .5, 1, 1]
    # nav2d_v1: Ours wins all 4 pairs; nav2d_v2: .5 vs (0, .5) -> 1 + 1/2, 1 vs (0, .5) -> 2: 3.5 / 4.
    assert tddr.improvement.value == pytest.approx((1.0 + 3.5 / 4) / 2)
    assert results[1].improvement.value == pytest.approx(tddr.improvement.value)
