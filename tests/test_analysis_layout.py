"""Every figure's titles and legends lie inside its canvas, with one panel and with many."""

from pathlib import Path

import numpy as np
import pytest
from synthetic_runs import write_run

from analysis import figures
from analysis.aggregate import interval_estimates, pair_aggregates, performance_profiles
from analysis.aggregate_figures import improvement_figure, intervals_figure, profile_figure
from analysis.cli import main
from analysis.curves import build_curves, curves_figure
from analysis.grids import ACTOR_COUNT_FIGURE, CURVE_FIGURES
from analysis.layout import fit_text
from analysis.runs import load_runs
from analysis.scores import ScoreSet
from analysis.trajectories import RunTrajectories, trajectory_figure


def outside(fig):
    """The titles and legends whose drawn extent leaves the figure (1 px of slack)."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    box = fig.bbox
    artists = [fig._suptitle] if fig._suptitle is not None else []
    for ax in fig.get_axes():
        if ax.get_visible():
            artists += [ax.title] + ([ax.get_legend()] if ax.get_legend() else [])
    artists += fig.legends
    bad = []
    for artist in artists:
        e = artist.get_window_extent(renderer)
        if e.x0 < box.x0 - 1 or e.x1 > box.x1 + 1 or e.y0 < box.y0 - 1 or e.y1 > box.y1 + 1:
            bad.append(getattr(artist, "get_text", lambda: "legend")())
    return bad


def test_the_one_panel_diversity_figure_of_the_report_now_fits(tmp_path, monkeypatch):
    write_run(tmp_path / "runs", "darc", "nav2d_v1", 0.0, 0, final=-1.0, phi_cosine=0.9)
    write_run(tmp_path / "runs", "darc", "nav2d_v1", 0.001, 0, final=-1.0, phi_cosine=0.2)
    unfitted = figures.diversity_curves(load_runs([tmp_path / "runs"]).runs, "phi_cosine", 0.001)
    assert outside(unfitted)  # the suptitle runs off both edges of the one panel: the test can fail
    drawn = []
    save = figures.save_figure
    monkeypatch.setattr(figures, "save_figure", lambda fig, out, stem: drawn.append(fig) or save(fig, out, stem))
    assert main(["figure", "diversity", str(tmp_path / "runs"), "--out", str(tmp_path / "out")]) == 0
    # phi cosine, action distance and dead units (the synthetic runs log no unit overlap)
    assert len(drawn) == 3 and all(outside(fig) == [] for fig in drawn)
    assert "mean pairwise cosine of actor" in " ".join(drawn[0]._suptitle.get_text().split())  # wrapped, not cut


def _runs(root, algos, envs):
    for algo in algos:
        for env in envs:
            for beta in (0.0, 0.001):
                write_run(root, algo, env, beta, 0, final=-1.0, identity={"algo.a_rather_long_key_name": 0.1})
                write_run(root, algo, env, beta, 1, final=-2.0, identity={"algo.a_rather_long_key_name": 0.2})
    return load_runs([root]).runs


@pytest.mark.parametrize("many", [False, True])
def test_every_figure_fits_its_canvas(tmp_path, many):
    envs = ("nav2d_v1", "nav2d_v2", "reacher_nav", "ant_nav") if many else ("nav2d_v1",)
    runs = _runs(tmp_path, ("cal", "tddr") if many else ("cal",), envs)
    curves, _, _ = build_curves(runs, "return_mean", ["algo", "beta", "algo.a_rather_long_key_name"], reps=20)
    one_task = {m: {"nav2d_v1": np.array([0.2, 0.8])} for m in ("a method with a long name", "another one")}
    scoreset = ScoreSet(one_task if not many else {f"m{i} " * 6: {e: np.array([0.1 * i, 0.5]) for e in envs}
                                                     for i in range(8)},
                        envs, "test", [])
    pairs = ScoreSet(scoreset.scores, envs, "test", list(zip(list(scoreset.scores)[1:], list(scoreset.scores)[:-1])))
    one_config = [r for r in runs if r.identity["algo.a_rather_long_key_name"] == 0.1]  # what paper figures take
    made = {
        "curves": curves_figure(curves, "return_mean", 20),
        "diversity": figures.diversity_curves(one_config, "phi_cosine", 0.001),
        "fig4": figures.learning_curves(one_config, CURVE_FIGURES[4]),
        "profile": profile_figure(performance_profiles(scoreset, reps=20), "Performance profiles " * 3),
        "intervals": intervals_figure(interval_estimates(scoreset, reps=20), "Aggregate scores " * 4),
        "improvement": improvement_figure(pair_aggregates(pairs, reps=20), "Probability of improvement " * 3),
    }
    if many:
        write_run(tmp_path / "fig5", "darc", "nav2d_v1", 0.001, 0, final=-1.0, n_actors=5)
        made["fig5"] = figures.actor_count(load_runs([tmp_path / "fig5"]).runs, ACTOR_COUNT_FIGURE)
    else:
        made["trajectories"] = trajectory_figure([RunTrajectories(
            path=Path("run"), algo="darc", env="hopper", beta=0.001, n_actors=2, seed=0, step=300,
            positions=np.zeros((2, 3, 5, 1)), lengths=np.full((2, 3), 4), returns=np.zeros((2, 3)),
            labels=["actor 0 with a long label", "actor 1", "evaluation policy"], geometry=None)])
    for name, fig in made.items():
        fig.set_dpi(figures.SAVE_DPI)  # as save_figure measures and writes the PNG
        fit_text(fig)
        assert outside(fig) == [], name


def test_the_tune_report_figure_fits_too(tmp_path):
    optuna = pytest.importorskip("optuna")
    from analysis.tune_report import history_figure

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(direction="maximize", sampler=optuna.samplers.RandomSampler(seed=0))
    study.optimize(lambda t: -abs(np.log10(t.suggest_float("beta", 1e-4, 1e-1, log=True)) + 2), n_trials=3)
    fig = history_figure(study)  # a plain Figure(): save_figure gives it a canvas to measure
    figures.save_figure(fig, tmp_path, "tune")
    assert outside(fig) == []
