"""Figures: panels, labels and plotted numbers of the returned matplotlib Figures, and the files written."""

import numpy as np
import pytest
from synthetic_runs import STEPS, curve, write_run

from analysis.figures import actor_count, diversity_curves, learning_curves, save_figure
from analysis.grids import ACTOR_COUNT_FIGURE, CURVE_FIGURES, GridMismatchError
from analysis.layout import figure_legend, new_figure
from analysis.runs import load_runs


def test_learning_curves_have_a_panel_per_algorithm_and_task(tmp_path):
    for seed, (base, ours) in enumerate([(-20.0, -12.0), (-22.0, -10.0)]):
        write_run(tmp_path, "cal", "ant_nav", 0.0, seed, final=base)
        write_run(tmp_path, "cal", "ant_nav", 0.001, seed, final=ours)
    fig = learning_curves(load_runs([tmp_path]).runs, CURVE_FIGURES[4])
    axes = fig.get_axes()
    assert len(axes) == 2 * 4
    assert [ax.get_title() for ax in axes[:4]] == [
        "CAL · 2DNav-v1",
        "CAL · 2DNav-v2",
        "CAL · ReacherNav",
        "CAL · AntNav",
    ]
    assert axes[4].get_title() == "TDDR · 2DNav-v1"
    panel = axes[3]
    assert [line.get_label() for line in panel.get_lines()] == ["CAL", "Ours+CAL"]
    assert panel.get_xlabel() == "environment steps" and axes[0].get_ylabel() == "episode return"
    base = panel.get_lines()[0]
    np.testing.assert_array_equal(base.get_xdata(), STEPS)
    np.testing.assert_allclose(base.get_ydata(), (curve(-20.0) + curve(-22.0)) / 2)
    assert len(panel.collections) == 2  # the std bands
    assert not axes[0].get_lines() and axes[0].texts[0].get_text() == "no completed runs"


def test_actor_count_figure_plots_mean_final_return_per_actor_count(tmp_path):
    for n, final in [(2, -10.0), (5, -8.0), (15, -9.0), (25, -7.0)]:
        for seed in range(2):
            write_run(tmp_path, "darc", "nav2d_v1", 0.001, seed, final=final + seed, n_actors=n)
    fig = actor_count(load_runs([tmp_path]).runs, ACTOR_COUNT_FIGURE)
    axes = fig.get_axes()
    assert [ax.get_title() for ax in axes] == ["2DNav-v1", "AntNav"]
    (line,) = axes[0].get_lines()
    assert line.get_label() == "Ours+DARC"
    np.testing.assert_array_equal(line.get_xdata(), [2, 5, 15, 25])
    np.testing.assert_allclose(line.get_ydata(), [-9.5, -7.5, -8.5, -6.5])
    assert axes[0].get_xlabel() == "number of actors" and axes[0].get_ylabel() == "final return"


def test_diversity_curves_compare_baseline_and_rdr_for_multi_actor_runs(tmp_path):
    write_run(tmp_path, "darc", "hopper", 0.0, 0, final=1.0, phi_cosine=0.9)
    write_run(tmp_path, "darc", "hopper", 0.001, 0, final=1.0, phi_cosine=0.2)
    write_run(tmp_path, "td3", "hopper", 0.0, 0, final=1.0)
    runs = load_runs([tmp_path]).runs
    fig = diversity_curves(runs, "phi_cosine", beta=0.001)
    (ax,) = fig.get_axes()
    assert ax.get_title() == "DARC · Hopper" and ax.get_ylabel() == "phi_cosine"
    assert [(line.get_label(), line.get_ydata()[0]) for line in ax.get_lines()] == [
        ("DARC", 0.9),
        ("Ours+DARC", 0.2),
    ]
    distance = diversity_curves(runs, "action_distance", beta=0.001).get_axes()[0]
    assert distance.get_lines()[1].get_ydata()[0] == pytest.approx(0.8)
    with pytest.raises(GridMismatchError, match="no multi-actor run"):
        diversity_curves([r for r in runs if r.algo == "td3"], "phi_cosine", beta=0.001)


def test_save_writes_png_and_pdf(tmp_path):
    write_run(tmp_path / "runs", "cal", "nav2d_v1", 0.0, 0, final=-14.0)
    fig = actor_count(load_runs([tmp_path / "runs"]).runs, ACTOR_COUNT_FIGURE)
    paths = save_figure(fig, tmp_path / "out", "fig5")
    assert [p.name for p in paths] == ["fig5.png", "fig5.pdf"]
    assert paths[0].read_bytes()[:4] == b"\x89PNG" and paths[1].read_bytes()[:4] == b"%PDF"


def test_figure_of_another_grid_is_refused(tmp_path):
    write_run(tmp_path, "cal", "hopper", 0.0, 0, final=1.0)
    with pytest.raises(GridMismatchError, match="figure 4"):
        learning_curves(load_runs([tmp_path]).runs, CURVE_FIGURES[4])


def test_the_diversity_figure_says_when_it_has_one_seed_and_no_baseline(tmp_path):
    write_run(tmp_path, "darc", "hopper", 0.001, 0, final=1.0, phi_cosine=0.2)
    fig = diversity_curves(load_runs([tmp_path]).runs, "phi_cosine", beta=0.001)
    (ax,) = fig.get_axes()
    assert fig._suptitle.get_text().endswith("one seed per curve (no spread to show)")
    assert [line.get_label() for line in ax.get_lines()] == ["Ours+DARC"]
    assert [t.get_text() for t in ax.texts] == ["no DARC runs"]
    for seed in (0, 1):
        write_run(tmp_path, "darc", "hopper", 0.0, seed, final=1.0, phi_cosine=0.9)
    write_run(tmp_path, "darc", "hopper", 0.001, 1, final=1.0, phi_cosine=0.3)
    fig = diversity_curves(load_runs([tmp_path]).runs, "phi_cosine", beta=0.001)
    assert fig._suptitle.get_text().endswith("mean ± std over 2 seeds") and not fig.get_axes()[0].texts


def test_a_legend_that_must_wrap_breaks_between_words_never_inside_one(tmp_path):
    fig = new_figure(2.0, 2.0)
    ax = fig.subplots()
    labels = ["Ours+DARC", "Ours+SERDA-DARC with beta=0.001 and n_actors=2 over many words"]
    for label in labels:
        ax.plot([0, 1], [0, 1], label=label)
    figure_legend(fig, *ax.get_legend_handles_labels(), max_cols=2)
    save_figure(fig, tmp_path, "narrow")
    words = {word for label in labels for word in label.split()}
    shown = [text.get_text() for text in fig.legends[0].get_texts()]
    assert shown != labels and all(set(text.split()) <= words for text in shown), shown  # wrapped, words whole
