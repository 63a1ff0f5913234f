"""rliable-style aggregates and figures against independent computations (the rliable definitions)."""

import itertools

import numpy as np
import pandas as pd
import pytest
from scipy import stats as scipy_stats
from synthetic_runs import write_run

from analysis.aggregate import interval_estimates, pair_aggregates, performance_profiles
from analysis.cli import main
from analysis.scores import ScoreSet
from rdr.envs.references import optimal_returns

A = {"t1": np.array([0.1, 0.9, 0.4]), "t2": np.array([0.0, 0.6, 0.8])}
B = {"t1": np.array([0.2, 0.3, 0.3]), "t2": np.array([0.5, 1.2, 0.1])}
SCORES = ScoreSet({"A": A, "B": B}, ("t1", "t2"), "test", pairs=[("A", "B")])


def exact_stratified(groups, statistic):
    """The statistic on every stratified resample (each task's runs drawn with replacement, all index
    tuples equally likely): the exact bootstrap distribution."""
    strata = [t for g in groups for t in g]
    choices = [list(itertools.product(range(len(t)), repeat=len(t))) for t in strata]
    values = []
    for picks in itertools.product(*choices):
        resampled = [t[list(p)] for t, p in zip(strata, picks, strict=True)]
        it = iter(resampled)
        values.append(statistic(*[[next(it) for _ in g] for g in groups]))
    return np.array(values)


def assert_interval(low, high, exact):
    """Monte Carlo percentile ends (1000 replicates) within the exact distribution's [1%, 4%] and [96%, 99%]
    points."""
    assert np.percentile(exact, 1.0) - 1e-12 <= low <= np.percentile(exact, 4.0) + 1e-12
    assert np.percentile(exact, 96.0) - 1e-12 <= high <= np.percentile(exact, 99.0) + 1e-12


def by_hand(tasks):
    pooled = np.sort(np.concatenate(tasks))  # 6 runs: the IQM keeps the middle half after trimming 25% a side
    trimmed = pooled[1:-1]  # scipy's trim_mean(0.25) of 6 cuts int(1.5) = 1 from each end
    return {
        "IQM": trimmed.mean(),
        "Median": np.median([t.mean() for t in tasks]),
        "Mean": np.mean([t.mean() for t in tasks]),
        "Optimality gap": np.mean([max(0.0, 1.0 - s) for s in pooled]),
    }


def test_interval_estimates_match_the_definitions(tmp_path):
    frame = interval_estimates(SCORES, reps=1000, seed=0)
    for method, per_task in SCORES.scores.items():
        tasks = [per_task["t1"], per_task["t2"]]
        expected = by_hand(tasks)
        exact = exact_stratified([tasks], lambda resampled: list(by_hand(resampled).values()))
        for row in frame[frame["method"] == method].itertuples():
            assert row.value == pytest.approx(expected[row.statistic])
            assert_interval(row.low, row.high, exact[:, list(expected).index(row.statistic)])
    assert set(frame["runs"]) == {6} and set(frame["tasks"]) == {2}


def test_performance_profile_is_the_fraction_above_tau_averaged_over_tasks():
    taus = np.array([0.0, 0.25, 0.5, 0.85, 1.0])
    frame = performance_profiles(SCORES, taus, reps=1000, seed=0)
    a = frame[frame["method"] == "A"]
    # t1: 0.1 0.9 0.4; t2: 0.0 0.6 0.8.  tau 0: 3/3, 2/3; 0.25: 2/3, 2/3; 0.5: 1/3, 2/3; 0.85: 1/3, 0; 1: 0, 0.
    np.testing.assert_allclose(a["value"], [5 / 6, 2 / 3, 0.5, 1 / 6, 0.0])
    exact = exact_stratified([[A["t1"], A["t2"]]], lambda t: np.mean([np.mean(x > 0.5) for x in t]))
    assert_interval(a["low"].iloc[2], a["high"].iloc[2], exact)


def test_probability_of_improvement_is_the_mean_mann_whitney_statistic():
    (result, pooled) = pair_aggregates(SCORES, reps=200, seed=0)
    u = [scipy_stats.mannwhitneyu(A[t], B[t]).statistic / 9 for t in ("t1", "t2")]
    assert result.label == "A > B" and result.improvement.value == pytest.approx(np.mean(u))
    assert pooled.label == "all" and pooled.improvement.value == pytest.approx(np.mean(u))

    def p_by_hand(xs, ys):
        u = [scipy_stats.mannwhitneyu(x, y, method="asymptotic").statistic for x, y in zip(xs, ys, strict=True)]
        return np.mean([ui / (len(x) * len(y)) for ui, x, y in zip(u, xs, ys, strict=True)])

    small = [[A["t1"][:2], A["t2"][:2]], [B["t1"][:2], B["t2"][:2]]]
    (two, _) = pair_aggregates(ScoreSet({"A": {"t1": small[0][0], "t2": small[0][1]},
                                         "B": {"t1": small[1][0], "t2": small[1][1]}},
                                        ("t1", "t2"), "test", [("A", "B")]), reps=1000, seed=0)
    assert_interval(two.improvement.low, two.improvement.high, exact_stratified(small, p_by_hand))


def _table2_runs(root):
    """TDDR on 2DNav-v1 and -v2, X and Ours+X, 2 seeds each."""
    finals = {("nav2d_v1", 0.0): [-4.0, -2.0], ("nav2d_v1", 0.001): [-1.0, -0.5],
              ("nav2d_v2", 0.0): [-30.0, -20.0], ("nav2d_v2", 0.001): [-10.0, -25.0]}
    for (env, beta), values in finals.items():
        for seed, value in enumerate(values):
            write_run(root, "tddr", env, beta, seed, final=value)
    return finals


@pytest.mark.parametrize("normalise", ["minmax", "optimal"])
def test_table_figures_write_the_numbers_they_plot(tmp_path, normalise, capsys):
    finals = _table2_runs(tmp_path / "runs")
    out = tmp_path / "out"
    names = ("profile", "intervals", "improvement") if normalise == "minmax" else ("intervals",)
    for name in names:
        assert main(["figure", name, "2", str(tmp_path / "runs"), "--out", str(out), "--reps", "100",
                     "--normalise", normalise]) == 0
        assert {f"{name}_table2.{ext}" for ext in ("png", "pdf", "csv")} <= {p.name for p in out.iterdir()}
    top = {"minmax": {"nav2d_v1": -0.5, "nav2d_v2": -10.0}, "optimal": optimal_returns()}[normalise]
    low = {"nav2d_v1": -4.0, "nav2d_v2": -30.0}
    score = {key: (np.array(v) - low[key[0]]) / (top[key[0]] - low[key[0]]) for key, v in finals.items()}
    ours = [score[("nav2d_v1", 0.001)], score[("nav2d_v2", 0.001)]]
    base = [score[("nav2d_v1", 0.0)], score[("nav2d_v2", 0.0)]]
    intervals = pd.read_csv(out / "intervals_table2.csv").set_index(["method", "statistic"])
    assert intervals.loc[("Ours+TDDR", "Mean"), "value"] == pytest.approx(np.mean([t.mean() for t in ours]))
    assert intervals.loc[("TDDR", "Optimality gap"), "value"] == pytest.approx(
        np.mean(np.maximum(0, 1 - np.concatenate(base))))
    assert ("R*" in capsys.readouterr().err) == (normalise == "optimal")
    if normalise == "optimal":
        return
    improvement = pd.read_csv(out / "improvement_table2.csv").set_index("pair")
    u = np.mean([scipy_stats.mannwhitneyu(o, b).statistic / 4 for o, b in zip(ours, base, strict=True)])
    assert improvement.loc["Ours+TDDR > TDDR", "value"] == pytest.approx(u)
    profile = pd.read_csv(out / "profile_table2.csv")
    at_half = profile[(profile["method"] == "TDDR") & np.isclose(profile["tau"], 0.5)]["value"]
    if len(at_half):
        assert at_half.iloc[0] == pytest.approx(np.mean([np.mean(b > 0.5) for b in base]))


def test_figure_arguments_are_checked(tmp_path, capsys):
    _table2_runs(tmp_path)
    with pytest.raises(SystemExit):
        main(["figure", "profile", str(tmp_path), "--out", str(tmp_path / "o")])
    assert "figure profile {1,2,sweep} RUNS" in capsys.readouterr().err
    assert main(["figure", "improvement", "sweep", str(tmp_path), "--by", "beta", "--out", str(tmp_path / "o")]) == 1
    assert "--baseline KEY=VALUE" in capsys.readouterr().err
    assert main(["figure", "improvement", "sweep", str(tmp_path), "--by", "beta", "--baseline", "beta=0.5",
                 "--out", str(tmp_path / "o")]) == 1
    assert "no method has beta=0.5; beta takes 0, 0.001" in capsys.readouterr().err
    assert main(["figure", "improvement", "sweep", str(tmp_path), "--by", "beta", "--baseline", "beta=0",
                 "--out", str(tmp_path / "o"), "--reps", "50"]) == 0
    assert pd.read_csv(tmp_path / "o" / "improvement_sweep.csv")["pair"].tolist() == ["beta=0.001 > beta=0"]


def _drawn(monkeypatch, argv):
    """The figure `main(argv)` draws, and its numbers (CSV), instead of writing them."""
    from analysis import cli

    made = {}
    def keep(figs, out, numbers, policy="rule"):
        made.update(fig=next(iter(figs.values())), frame=next(iter(numbers.values())))

    monkeypatch.setattr(cli, "_save", keep)
    assert main(argv) == 0
    return made["fig"], made["frame"]


def _extremes_inside(ax):
    """The score axis holds 0 and 1 as ticks, with room beyond both ends for the marks drawn there."""
    low, high = ax.get_xlim()
    assert low < 0 and high > 1 and {0.0, 1.0} <= {round(t, 6) for t in ax.get_xticks()}, ax.get_xlim()


@pytest.mark.parametrize("seeds", [3, 1])
def test_min_max_extremes_are_drawn_inside_the_frame_and_titles_match_the_intervals(tmp_path, monkeypatch, seeds):
    """beta 0.001 beats beta 0 on every seed: min-max puts the best run at 1 and the worst at 0, and P = 1."""
    for seed in range(seeds):
        write_run(tmp_path, "darc", "nav2d_v1", 0.0, seed, final=-4.0 + seed * 0.5)
        write_run(tmp_path, "darc", "nav2d_v1", 0.001, seed, final=-1.0 + seed * 0.25)
    sweep = ["sweep", str(tmp_path), "--by", "beta", "--reps", "50", "--out", str(tmp_path / "o")]
    intervals, frame = _drawn(monkeypatch, ["figure", "intervals", *sweep])
    improvement, pairs = _drawn(monkeypatch, ["figure", "improvement", *sweep, "--baseline", "beta=0"])
    profile, _ = _drawn(monkeypatch, ["figure", "profile", *sweep])
    assert pairs["value"].tolist() == [1.0]  # every run of beta 0.001 beats every run of beta 0
    for ax in [*intervals.get_axes(), *improvement.get_axes()]:
        _extremes_inside(ax)
    (p_mark,) = [line for line in improvement.get_axes()[0].get_lines() if line.get_linestyle() == "-"]
    assert p_mark.get_xdata().tolist() == [1.0, 1.0]
    titles = [fig._suptitle.get_text() for fig in (intervals, improvement, profile)]
    bands = len(profile.get_axes()[0].collections)
    if seeds == 1:  # nothing to resample: the intervals are the points, and no text claims one
        assert all(" ".join(t.split()).endswith("one run per task, so no bootstrap intervals") for t in titles)
        assert bands == 0 and (frame["low"] == frame["value"]).all() and (frame["high"] == frame["value"]).all()
        assert frame[frame["statistic"] == "Mean"]["value"].tolist() == [0.0, 1.0]  # the min-max extremes
    else:
        assert all("95% stratified bootstrap intervals (50 replicates)" in " ".join(t.split()) for t in titles)
        assert bands == 2


def test_optimal_normalisation_reaches_1_on_the_score_axis(tmp_path, monkeypatch):
    optimum = optimal_returns()["nav2d_v1"]
    for seed, (base, ours) in enumerate([(-0.9, optimum - 1e-4), (-0.7, -0.29), (-0.5, -0.30)]):
        write_run(tmp_path, "darc", "nav2d_v1", 0.0, seed, final=base)
        write_run(tmp_path, "darc", "nav2d_v1", 0.001, seed, final=ours)
    fig, frame = _drawn(monkeypatch, ["figure", "intervals", "sweep", str(tmp_path), "--by", "beta", "--reps", "50",
                                      "--normalise", "optimal", "--out", str(tmp_path / "o")])
    assert frame[frame["statistic"] == "Mean"]["high"].max() < 1.0  # the scores stop short of 1; the axis does not
    for ax in fig.get_axes():
        _extremes_inside(ax)
