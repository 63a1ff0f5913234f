"""Tests for rdr.learning.population: CEM-RL's sepCEM and separable CMA-ES as ask/tell strategies."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from helpers import roundtrip

from rdr.learning.population import PopulationStrategy, SepCEM, SepCMAES, log_rank_weights, make_strategy

# Log-rank weights for parents = 2, by hand: w_i proportional to ln(3 / i), i = 1, 2.
W1 = math.log(3.0) / (math.log(3.0) + math.log(1.5))  # 0.7304227...
W2 = math.log(1.5) / (math.log(3.0) + math.log(1.5))  # 0.2695773...


def sphere_fitness(x: np.ndarray) -> np.ndarray:
    """-||x - 3||^2 per row, maximised at x = 3."""
    return -np.sum((x - 3.0) ** 2, axis=1)


# --------------------------------------------------------------------------- weights


def test_log_rank_weights_match_cem_rl_values() -> None:
    assert abs(W1 - 0.7304227) < 1e-7
    np.testing.assert_allclose(log_rank_weights(2), [W1, W2], rtol=1e-15)
    # pop 10 -> 5 parents: the values and mu_eff quoted in the spec (section 4.2).
    w = log_rank_weights(5)
    np.testing.assert_allclose(w, [0.4296, 0.2634, 0.1662, 0.0972, 0.0437], atol=1e-4)
    assert 1.0 / np.sum(w**2) == pytest.approx(3.41, abs=0.01)


# --------------------------------------------------------------------------- SepCEM


def test_sepcem_update_matches_hand_computation() -> None:
    m0 = np.array([0.5, -1.0, 2.0])
    es = SepCEM(3, m0, pop_size=4, sigma_init=0.04, damp=1e-3, damp_limit=1e-5, seed=0)
    solutions = np.array(
        [
            [0.4, -1.2, 2.1],
            [0.7, -0.9, 1.8],  # best (fitness 5)
            [0.1, -1.1, 2.3],
            [0.6, -0.8, 2.0],  # second (fitness 3)
        ]
    )
    es.tell(solutions, np.array([1.0, 5.0, -2.0, 3.0]))
    # mean = W1 * x1 + W2 * x3
    expected_mean = [0.7 * W1 + 0.6 * W2, -0.9 * W1 - 0.8 * W2, 1.8 * W1 + 2.0 * W2]
    np.testing.assert_allclose(es.mean, expected_mean, rtol=1e-12)
    np.testing.assert_allclose(es.mean, [0.6730423, -0.8730423, 1.8539155], atol=1e-7)
    # damp is decayed before use: 0.95 * 1e-3 + 0.05 * 1e-5.
    damp1 = 0.0009505
    assert es.damp == pytest.approx(damp1, rel=1e-12)
    # deviations from the OLD mean: x1 - m0 = [0.2, 0.1, -0.2], x3 - m0 = [0.1, 0.2, 0.0];
    # variance = (1 / parents) * sum_i w_i dev_i^2 + damp, parents = 2.
    expected_var = [
        0.5 * (0.04 * W1 + 0.01 * W2) + damp1,
        0.5 * (0.01 * W1 + 0.04 * W2) + damp1,
        0.5 * (0.04 * W1 + 0.00 * W2) + damp1,
    ]
    np.testing.assert_allclose(es.variance, expected_var, rtol=1e-12)
    np.testing.assert_allclose(es.variance, [0.0169068, 0.0099942, 0.0155590], atol=1e-7)


def test_sepcem_damp_decays_geometrically_to_its_limit() -> None:
    es = SepCEM(2, pop_size=4, damp=1e-3, damp_limit=1e-5, seed=0)
    x = np.arange(8.0).reshape(4, 2)
    for k in range(1, 61):
        es.tell(x, np.arange(4.0))
        assert es.damp == pytest.approx(1e-5 + (1e-3 - 1e-5) * 0.95**k, rel=1e-12)
    # The variance never drops below the damping term: identical candidates at the mean leave only damp.
    es.tell(np.ones((4, 2)), np.arange(4.0))  # moves the mean to 1
    es.tell(np.ones((4, 2)), np.arange(4.0))
    np.testing.assert_allclose(es.variance, es.damp, rtol=1e-12)


def test_antithetic_pairs_sum_to_twice_the_mean() -> None:
    for es in (
        SepCEM(6, np.linspace(-1, 1, 6), pop_size=10, sigma_init=0.3, seed=3),
        SepCMAES(6, np.linspace(-1, 1, 6), pop_size=10, sigma_init=0.3, seed=3),
    ):
        x = es.ask()
        assert x.shape == (10, 6) and x.dtype == np.float64
        np.testing.assert_allclose(x[:5] + x[5:], np.tile(2.0 * es.mean, (5, 1)), rtol=0, atol=1e-12)
        assert not np.allclose(x[:5], x[5:])
        # Odd sizes cannot be mirrored; they fall back to independent draws (as in CEM-RL's ES.py).
        odd = es.ask(5)
        assert odd.shape == (5, 6)
        assert not np.allclose(odd[:2] + odd[2:4], 2.0 * es.mean)


@pytest.mark.parametrize("cls", [SepCEM, SepCMAES])
def test_sampling_statistics_match_the_distribution(cls: type[PopulationStrategy]) -> None:
    dim, n = 50, 4000
    es = cls(dim, np.linspace(-2.0, 2.0, dim), pop_size=10, sigma_init=0.25, antithetic=False, seed=7)
    rng = np.random.default_rng(0)
    for _ in range(3):  # make the variance uneven across coordinates first
        x = es.ask()
        es.tell(x, rng.standard_normal(10))
    z = (es.ask(n) - es.mean) / np.sqrt(es.variance)
    # z should be iid N(0, 1). Pooled mean over n * dim = 2e5 draws has std 2.2e-3: tolerance ~5 std.
    assert abs(z.mean()) < 0.011
    # Per-coordinate means have std 1/sqrt(n) = 0.016; 0.08 is 5 std (50 coordinates).
    assert np.max(np.abs(z.mean(axis=0))) < 0.08
    # Per-coordinate variances have std sqrt(2/n) = 0.022; 0.12 is 5.4 std. Pooled: std 3.2e-3.
    assert np.max(np.abs(z.var(axis=0) - 1.0)) < 0.12
    assert abs(z.var() - 1.0) < 0.016


def test_sepcem_elitism_puts_the_last_best_in_the_last_row() -> None:
    es = SepCEM(4, pop_size=6, elitism=True, seed=1)
    first = es.ask()  # no elite before the first tell: all rows are samples
    np.testing.assert_allclose(first[:3] + first[3:], np.tile(2.0 * es.mean, (3, 1)), atol=1e-12)
    fitness = np.array([0.0, 2.0, 9.0, 1.0, 3.0, -1.0])
    es.tell(first, fitness)
    assert es.elite_score == 9.0
    np.testing.assert_array_equal(es.ask()[-1], first[2])


# --------------------------------------------------------------------------- SepCMAES


def test_sepcmaes_one_generation_matches_hand_computation() -> None:
    m0 = np.array([1.0, -1.0])
    es = SepCMAES(2, m0, pop_size=4, sigma_init=0.25, step_size_init=2.0, seed=0)
    solutions = np.array([[0.0, 3.0], [2.0, 0.0], [0.5, -0.5], [-4.0, 1.0]])
    es.tell(solutions, np.array([-3.0, 10.0, 4.0, -7.0]))  # best: row 1, then row 2

    n, mu_eff = 2.0, 1.0 / (W1**2 + W2**2)
    c_s = (mu_eff + 2) / (n + mu_eff + 3)
    d_s = 1 + c_s  # sqrt((mu_eff - 1) / 3) - 1 < 0
    c_c = 4 / (n + 4)
    rank_one = (1 / mu_eff) * 2 / (n + math.sqrt(2)) ** 2
    rank_mu = (1 - 1 / mu_eff) * min(1, (2 * mu_eff - 1) / ((n + 2) ** 2 + mu_eff))
    c_cov = (n + 2) / 3 * (rank_one + rank_mu)  # the separable boost (n + 2) / 3
    chi_n = math.sqrt(n) * (1 - 1 / (4 * n) + 1 / (21 * n**2))
    # y = (x - m0) / sigma: y1 = (1, 1) / 2, y2 = (-0.5, 0.5) / 2; z = y / sqrt(C) = 2 y.
    y1, y2 = (0.5, 0.5), (-0.25, 0.25)
    z_w = [W1 * 2 * y1[k] + W2 * 2 * y2[k] for k in range(2)]  # (W1 - 0.5 W2, W1 + 0.5 W2)
    p_s = [math.sqrt(c_s * (2 - c_s) * mu_eff) * z for z in z_w]
    norm_p_s = math.hypot(*p_s)
    h = 1.0 if norm_p_s / math.sqrt(1 - (1 - c_s) ** 2) <= (1.4 + 2 / (n + 1)) * chi_n else 0.0
    assert h == 1.0  # so the rank-one path is exercised
    p_c = [h * math.sqrt(c_c * (2 - c_c) * mu_eff) * 0.5 * z for z in z_w]
    cov = [
        (1 - c_cov) * 0.25
        + c_cov / mu_eff * p_c[k] ** 2
        + c_cov * (1 - 1 / mu_eff) * (W1 * y1[k] ** 2 + W2 * y2[k] ** 2)
        for k in range(2)
    ]
    step = 2.0 * math.exp(c_s / d_s * (norm_p_s / chi_n - 1))

    np.testing.assert_allclose(es.mean, [2.0 * W1 + 0.5 * W2, 0.0 * W1 - 0.5 * W2], rtol=1e-12)
    assert es.mu_eff == pytest.approx(mu_eff, rel=1e-12)
    constants = (es.c_s, es.d_s, es.c_c, es.c_cov, es.chi_n)
    assert constants == pytest.approx((c_s, d_s, c_c, c_cov, chi_n), rel=1e-12)
    state = es.state_dict()
    np.testing.assert_allclose(state["p_s"].numpy(), p_s, rtol=1e-12)
    np.testing.assert_allclose(state["p_c"].numpy(), p_c, rtol=1e-12)
    np.testing.assert_allclose(es.cov_diag, cov, rtol=1e-12)
    assert es.step_size == pytest.approx(step, rel=1e-12)
    np.testing.assert_allclose(es.variance, np.array(cov) * step**2, rtol=1e-12)


def test_sepcmaes_long_step_stalls_the_rank_one_path() -> None:
    # A jump of 100 standard deviations makes ||p_s|| far exceed (1.4 + 2/(n+1)) chi_n: h = 0, p_c stays 0.
    es = SepCMAES(2, pop_size=4, sigma_init=1.0, seed=0)
    jump = np.array([[100.0, 100.0], [100.0, 100.0], [0.0, 0.0], [0.0, 0.0]])
    es.tell(jump, np.array([1.0, 1.0, 0.0, 0.0]))
    np.testing.assert_array_equal(es.state_dict()["p_c"].numpy(), [0.0, 0.0])
    assert es.step_size > 1.0


def test_sepcmaes_initial_variance_equals_cem_rl_sigma_init() -> None:
    es = SepCMAES(100, pop_size=10, seed=0)
    np.testing.assert_array_equal(es.variance, np.full(100, 1e-3))
    assert es.step_size == 1.0


def test_sepcmaes_covariance_stays_diagonal_and_positive() -> None:
    es = SepCMAES(10, pop_size=10, sigma_init=1.0, seed=2)
    for _ in range(300):
        x = es.ask()
        es.tell(x, sphere_fitness(x))
        cov = es.cov_diag
        assert cov.shape == (10,) and np.all(cov > 0) and np.all(np.isfinite(cov))


def test_sepcmaes_step_size_grows_on_a_slope_and_shrinks_near_an_optimum() -> None:
    slope = SepCMAES(10, pop_size=10, sigma_init=1.0, antithetic=False, seed=0)
    for _ in range(30):
        x = slope.ask()
        slope.tell(x, x.sum(axis=1))
    assert slope.step_size > 10.0  # consistent progress lengthens p_s, CSA enlarges sigma

    sphere = SepCMAES(10, pop_size=10, sigma_init=1.0, seed=0)
    for _ in range(200):
        x = sphere.ask()
        sphere.tell(x, sphere_fitness(x))
    assert sphere.step_size < 1e-3


def test_sepcmaes_step_size_under_random_selection() -> None:
    """Unbiased with independent samples; mirrored samples bias sigma down (documented, small at n=1e5)."""
    log_steps = {True: [], False: []}
    for antithetic in (True, False):
        for seed in range(4):
            es = SepCMAES(10, pop_size=10, sigma_init=1.0, antithetic=antithetic, seed=seed)
            rng = np.random.default_rng(100 + seed)
            for _ in range(200):
                es.tell(es.ask(), rng.standard_normal(10))
            log_steps[antithetic].append(math.log(es.step_size))
    assert abs(np.mean(log_steps[False])) < 1.5
    assert np.mean(log_steps[True]) < -5.0


# --------------------------------------------------------------------------- both


def test_both_strategies_maximise_a_separable_quadratic() -> None:
    cem = SepCEM(10, pop_size=10, sigma_init=1.0, damp=1.0, damp_limit=1e-4, seed=0)
    cma = SepCMAES(10, pop_size=10, sigma_init=1.0, seed=0)
    for _ in range(150):
        for es in (cem, cma):
            x = es.ask()
            es.tell(x, sphere_fitness(x))
    assert np.linalg.norm(cem.mean - 3.0) < 0.1  # CEM stalls at the resolution set by damp_limit
    assert np.linalg.norm(cma.mean - 3.0) < 1e-4


@pytest.mark.parametrize("name,cfg", [("sepcem", {"elitism": True}), ("sepcmaes", {})])
def test_state_dict_roundtrip_continues_bit_for_bit(name: str, cfg: dict) -> None:
    init = np.linspace(-1.0, 1.0, 12, dtype=np.float32)
    reference = make_strategy(name, 12, init, pop_size=6, sigma_init=0.1, seed=11, **cfg)
    for _ in range(3):
        x = reference.ask()
        reference.tell(x, sphere_fitness(x))
    state = roundtrip(reference.state_dict())
    _check_plain(state)

    resumed = make_strategy(name, 12, np.zeros(12), pop_size=6, sigma_init=0.5, seed=999, **cfg)
    resumed.load_state_dict(state)
    for _ in range(3):
        x_ref, x_res = reference.ask(), resumed.ask()
        np.testing.assert_array_equal(x_ref, x_res)
        reference.tell(x_ref, sphere_fitness(x_ref))
        resumed.tell(x_res, sphere_fitness(x_res))
    np.testing.assert_array_equal(reference.mean, resumed.mean)
    np.testing.assert_array_equal(reference.variance, resumed.variance)
    assert reference.generation == resumed.generation == 6
    # Saving does not alias live arrays: later updates leave an old state dict untouched.
    assert not np.array_equal(state["mean"].numpy(), reference.mean)


def _check_plain(value: object) -> None:
    """Only tensors, python scalars, strings, None, lists and dicts: loadable with weights_only=True."""
    if isinstance(value, dict):
        for k, v in value.items():
            assert isinstance(k, str)
            _check_plain(v)
    elif isinstance(value, list):
        for v in value:
            _check_plain(v)
    else:
        assert value is None or isinstance(value, torch.Tensor | bool | int | float | str), type(value)


def test_load_state_dict_refuses_other_strategies_and_settings() -> None:
    cem = SepCEM(5, pop_size=4, seed=0)
    with pytest.raises(ValueError, match="strategy 'sepcem'"):
        SepCMAES(5, pop_size=4).load_state_dict(cem.state_dict())
    with pytest.raises(ValueError, match="pop_size: saved 4, here 6"):
        SepCEM(5, pop_size=6).load_state_dict(cem.state_dict())
    with pytest.raises(ValueError, match="dim"):
        SepCEM(6, pop_size=4).load_state_dict(cem.state_dict())


def test_make_strategy_builds_each_and_rejects_unknown_names() -> None:
    for name, cls in (("sepcem", SepCEM), ("sepcmaes", SepCMAES)):
        es = make_strategy(name, 4, np.ones(4), pop_size=4, seed=0)
        assert isinstance(es, cls) and isinstance(es, PopulationStrategy)
        np.testing.assert_array_equal(es.mean, np.ones(4))
        assert set(es.diagnostics()) and all(isinstance(v, float) for v in es.diagnostics().values())
    with pytest.raises(ValueError, match=r"'cmaes'.*choices: \['sepcem', 'sepcmaes'\]"):
        make_strategy("cmaes", 4, np.ones(4))


@pytest.mark.parametrize("cls", [SepCEM, SepCMAES])
def test_bad_arguments_raise_clear_errors(cls: type[PopulationStrategy]) -> None:
    with pytest.raises(ValueError, match="pop_size must be an integer >= 2"):
        cls(3, pop_size=1)
    with pytest.raises(ValueError, match="sigma_init"):
        cls(3, sigma_init=-1e-3)
    with pytest.raises(ValueError, match="sigma_init"):
        cls(3, sigma_init=0.0)
    with pytest.raises(ValueError, match=r"init must have shape \(3,\)"):
        cls(3, np.zeros(4))
    with pytest.raises(ValueError, match="parents"):
        cls(3, pop_size=4, parents=5)
    es = cls(3, pop_size=4, seed=0)
    with pytest.raises(ValueError, match="positive integer"):
        es.ask(0)
    x = es.ask()
    with pytest.raises(ValueError, match=r"solutions must have shape \[k, 3\]"):
        es.tell(x[:, :2], np.zeros(4))
    with pytest.raises(ValueError, match=r"fitness must have shape \[4\]"):
        es.tell(x, np.zeros(3))
    with pytest.raises(ValueError, match="at least parents=2"):
        es.tell(x[:1], np.zeros(1))
    with pytest.raises(ValueError, match="finite"):
        es.tell(x, np.array([0.0, np.nan, 1.0, 2.0]))
    np.testing.assert_array_equal(es.mean, np.zeros(3))  # failed tells change nothing


def test_bad_damping_and_step_size_arguments() -> None:
    with pytest.raises(ValueError, match="damp"):
        SepCEM(3, damp=-1.0)
    with pytest.raises(ValueError, match="damp_tau"):
        SepCEM(3, damp_tau=1.5)
    with pytest.raises(ValueError, match="step_size_init"):
        SepCMAES(3, step_size_init=0.0)
