"""The noise-floor test (workbench.fit.noise_floor) against Monte Carlo draws of
its own hypothesis, and its verdict on fits of the sample case: the truth
passes, a wrong fit is flagged.

Monte Carlo truths: residuals of a linear least-squares fit to Gaussian noise
(their chi-square is exactly chi2(n - p) by Cochran's theorem); the fraction of
seeded draws with p below a level must be that level within a binomial
tolerance of 4 standard deviations (a false failure once in 30 000)."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
from helpers import short_sample_case

from workbench.fit.noise_floor import (
    ACCEPT_P,
    channel_floor_test,
    chi2_p_value,
    combined_p_value,
    correlated_chi2_p_value,
    floor_p_value,
    lag_autocorrelations,
    pooled_noise_dof,
    unabsorbed_model_error,
    von_neumann_dof,
    whiteness_p_value,
)
from workbench.io.smoothing import pseudo_residual_dof

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "data" / "aist-like" / "case.toml"

#: Monte Carlo draws per test, and the binomial tolerance in standard deviations.
DRAWS = 20000
Z = 4.0
LEVELS = (0.001, 0.01, 0.05, 0.5)


def _linear_fit_residuals(rng, n, n_free, draws, sigma=1.0):
    """Residuals (draws, n) of least-squares fits of a polynomial of ``n_free``
    terms to pure Gaussian noise of standard deviation ``sigma``."""
    t = np.linspace(-1.0, 1.0, n)
    X = np.vander(t, n_free)
    e = sigma * rng.standard_normal((draws, n))
    coef, *_ = np.linalg.lstsq(X, e.T, rcond=None)
    return e - (X @ coef).T


def _assert_fraction(p, level, z=Z, rel_model=0.0):
    """The fraction of ``p`` below ``level`` is ``level`` within ``z`` binomial
    standard deviations (plus a relative allowance for an approximation)."""
    frac = float(np.mean(np.asarray(p) < level))
    tol = z * math.sqrt(level * (1 - level) / len(p)) + rel_model * level
    assert abs(frac - level) <= tol, (level, frac, tol)


def test_chi2_p_value_of_gaussian_residuals_with_known_sigma_is_uniform():
    rng = np.random.default_rng(11)
    n, n_free, sigma = 60, 4, 0.01
    r = _linear_fit_residuals(rng, n, n_free, DRAWS, sigma)
    chi2_sum = np.sum((r / sigma) ** 2, axis=1)
    p = chi2_p_value(chi2_sum, n - n_free)
    for level in LEVELS:
        _assert_fraction(p, level)


def test_two_moment_p_value_of_autocorrelated_residuals_is_uniform():
    # truth: an AR(1) series of unit variance, z_t = a z_(t-1) + sqrt(1 - a^2) e_t,
    # whose autocorrelations are exactly a^k (Box, Jenkins and Reinsel 2008,
    # sec. 3.2.4); two independent components per sample as for an axis
    # residual, a = 0.31, the largest lag-1 correlation measured for the
    # published axis estimator (0.21-0.25 on the demo case). The
    # plain chi-square test flags correct fits too often; the two-moment test
    # with the law's rho does not (10 % of the level allowed for the
    # approximation on top of the binomial tolerance)
    rng = np.random.default_rng(17)
    n, a, draws = 150, 0.31, DRAWS
    e = rng.standard_normal((draws, n, 2))
    z = np.empty_like(e)
    z[:, 0] = e[:, 0]
    for t in range(1, n):
        z[:, t] = a * z[:, t - 1] + math.sqrt(1 - a * a) * e[:, t]
    chi2_sum = np.sum(z ** 2, axis=(1, 2))
    rho = a ** np.arange(1, 5)
    p = correlated_chi2_p_value(chi2_sum, 2 * n, rho)
    for level in (0.001, 0.01, 0.05):
        _assert_fraction(p, level, rel_model=0.1)
    assert np.mean(chi2_p_value(chi2_sum, 2 * n) < 0.01) > 1.5 * 0.01
    # rho = 0 is the plain test; the estimator recovers the law's rho from one long series
    assert correlated_chi2_p_value(300.0, 280, [0.0]) == chi2_p_value(300.0, 280)
    long = z[:200].reshape(-1, 2)      # 200 series end to end: 30 000 samples
    np.testing.assert_allclose(lag_autocorrelations(long, 4), rho, atol=0.02)


def test_f_p_value_with_sigma_estimated_from_an_independent_sample_is_uniform():
    # sigma estimated from an independent sample with nu2 = 8 dof; the plain
    # chi-square test with that estimate flags far too many correct fits
    rng = np.random.default_rng(12)
    n, n_free, nu2, sigma = 60, 4, 8, 0.02
    r = _linear_fit_residuals(rng, n, n_free, DRAWS, sigma)
    s2 = sigma ** 2 * rng.chisquare(nu2, DRAWS) / nu2
    chi2_sum = np.sum(r ** 2, axis=1) / s2
    p_f = floor_p_value(chi2_sum, n - n_free, nu2)
    for level in LEVELS:
        _assert_fraction(p_f, level)
    p_chi2 = chi2_p_value(chi2_sum, n - n_free)
    assert np.mean(p_chi2 < 0.01) > 5 * 0.01


def test_per_channel_noise_estimates_give_a_uniform_p_value():
    # three channels: sigma known, estimated with 40 and with 15 dof (a single
    # F test with the pooled noise dof gave 3.6 % below 0.01 here); the channels
    # share the 9 fitted parameters, allowed 10 % of the level on top of the
    # binomial tolerance
    rng = np.random.default_rng(13)
    n_per, k, n_free = 80, 3, 9
    sigma = np.array([0.01, 0.02, 0.005])
    nu = np.array([math.inf, 40.0, 15.0])
    t = np.linspace(-1.0, 1.0, n_per)
    # the fit: 3 polynomial terms per channel (9 free parameters)
    X = np.vander(t, 3)
    draws = 2000
    p = np.empty(draws)
    for d in range(draws):
        e = sigma[None, :] * rng.standard_normal((n_per, k))
        coef, *_ = np.linalg.lstsq(X, e, rcond=None)
        r = e - X @ coef
        s = sigma * np.sqrt(np.where(np.isfinite(nu), rng.chisquare(np.where(np.isfinite(nu), nu, 1.0)) / nu,
                                     1.0))
        p[d] = channel_floor_test(r, s, n_free, nu).p_value
    for level in (0.01, 0.05, 0.5):
        _assert_fraction(p, level, rel_model=0.1)


def _ar1(rng, shape, a):
    """AR(1) series of unit variance along axis 1, ``z_t = a z_(t-1) + sqrt(1 - a^2) e_t``
    (autocorrelations ``a^k``; Box, Jenkins and Reinsel 2008, sec. 3.2.4)."""
    e = rng.standard_normal(shape)
    z = np.empty_like(e)
    z[:, 0] = e[:, 0]
    for t in range(1, shape[1]):
        z[:, t] = a * z[:, t - 1] + math.sqrt(1 - a * a) * e[:, t]
    return z


def test_whiteness_p_of_white_noise_with_gaps_is_uniform():
    # truth: under white Gaussian noise the Ljung-Box statistic is chi-square with
    # as many dof as lags (Ljung and Box 1978); six channels of 69 samples as the
    # sample case, 3 % of the values missing, pooled; 10 % of the level allowed
    # on top of the binomial tolerance for the large-sample approximation
    rng = np.random.default_rng(21)
    draws = 4000
    z = rng.standard_normal((draws, 69, 6))
    z[rng.random(z.shape) < 0.03] = np.nan
    p = np.array([whiteness_p_value(d) for d in z])
    for level in (0.01, 0.05, 0.5):
        _assert_fraction(p, level, rel_model=0.1)


def test_whiteness_test_flags_residuals_correlated_like_a_neighbouring_wrong_motion():
    # truth: AR(1) residuals with lag-1 correlation -0.19 in every channel, what the
    # fit of recovery truth 39 in a narrow valley beside the truth's left (reduced
    # chi-square 1.13, p = 0.043 alone); the lag-1 correlation alone gives
    # Q = 414 * 0.19^2 = 15 on top of the 10 of noise, p about 0.01 (its own residuals
    # there, correlated at further lags too, gave 0.0004)
    rng = np.random.default_rng(22)
    z = _ar1(rng, (200, 69, 6), -0.19)
    p = np.array([whiteness_p_value(d) for d in z])
    assert np.median(p) < 0.03 and np.mean(p < 0.05) > 0.6
    # a pattern far below the noise (the rounding of a noise-free simulation) is not flagged
    assert np.all([whiteness_p_value(0.1 * d) > 0.5 for d in z[:20]])


def test_chi2_and_whiteness_combined_keep_the_false_alarm_rate():
    # truth: for independent uniform p-values Fisher's -2 sum log p is chi-square
    # with 4 dof, so the combined test of correct fits (white Gaussian residuals of a
    # fit of 9 parameters, known sigma) is uniform too; 10 % of the level allowed
    # for the shared fitted parameters. The fit's hat matrix gives the correlation
    # the fit itself leaves in the residuals (whiteness_p_value): without it the
    # smooth regressors here flag too many correct fits
    rng = np.random.default_rng(23)
    n_per, k, n_free = 80, 3, 9
    sigma = np.array([0.01, 0.02, 0.005])
    X = np.vander(np.linspace(-1.0, 1.0, n_per), 3)
    # the Jacobian of the residuals of all channels: 3 regressors per channel, by sample then channel
    jac = np.kron(X, np.eye(k))
    draws = 3000
    p = np.empty(draws)
    for d in range(draws):
        e = sigma[None, :] * rng.standard_normal((n_per, k))
        coef, *_ = np.linalg.lstsq(X, e, rcond=None)
        test = channel_floor_test(e - X @ coef, sigma, n_free, whiteness=True, jac=jac)
        assert math.isfinite(test.whiteness_p) and test.chi2_p != test.p_value
        p[d] = test.p_value
    for level in (0.01, 0.05, 0.5):
        _assert_fraction(p, level, rel_model=0.1)


def test_pooled_noise_dof_is_the_single_channel_dof_and_infinite_for_known_noise():
    assert pooled_noise_dof([100], [37.0]) == pytest.approx(37.0)
    assert pooled_noise_dof([50, 50], [math.inf, math.inf]) == math.inf
    # two equal channels, each estimated with nu: the pooled estimate has 2 nu
    assert pooled_noise_dof([50, 50], [20.0, 20.0]) == pytest.approx(40.0)


def test_von_neumann_dof_matches_the_spread_of_the_estimate():
    # truth: the Monte Carlo variance of the successive-difference variance estimate
    rng = np.random.default_rng(14)
    n = 50
    e = rng.standard_normal((DRAWS, n))
    s2 = np.sum(np.diff(e, axis=1) ** 2, axis=1) / (2 * (n - 1))
    nu_mc = 2.0 / np.var(s2)
    # the relative error of a variance estimated from 20 000 draws: about 2 %
    assert nu_mc == pytest.approx(von_neumann_dof(n), rel=0.06)


def test_pseudo_residual_dof_matches_the_spread_of_the_estimate():
    rng = np.random.default_rng(15)
    n = 200
    y = rng.standard_normal((DRAWS, n + 2))
    e = (y[:, :-2] - 2 * y[:, 1:-1] + y[:, 2:]) / math.sqrt(6.0)
    s2 = np.mean(e ** 2, axis=1)
    assert 2.0 / np.var(s2) == pytest.approx(pseudo_residual_dof(n), rel=0.06)


def test_unabsorbed_model_error_is_the_residual_of_the_fit_without_the_term():
    # truth: numpy's polynomial least squares of data that hold an omitted term
    t = np.linspace(0.0, 1.0, 40)
    omitted = 0.3 * np.sin(7.0 * t)
    y = 1.0 + 2.0 * t - t ** 2 + omitted
    resid = y - np.polyval(np.polyfit(t, y, 2), t)
    jac = np.vander(t, 3)
    assert np.allclose(unabsorbed_model_error(jac, omitted), resid, atol=1e-12)


# ---------------------------------------------------------------------------
# the verdict on fits of the sample case


@pytest.fixture(scope="module")
def sample_problem():
    from workbench.io.case import load_case
    from workbench.methods.solar import build_problem
    case = load_case(SAMPLE)
    return case, build_problem(case)


@pytest.mark.slow
def test_the_truth_of_the_sample_case_reaches_the_floor_and_a_wrong_fit_does_not(sample_problem):
    # data/aist-like was simulated from its [truth] with 0.01 A noise (the case's noise_sigma_a)
    from workbench.methods.solar import solar_minimum
    case, pr = sample_problem
    x = pr.pmap.vector(case.truth)
    truth = solar_minimum(pr, x, "truth")
    assert truth.at_floor and truth.dof == pr.n_raw - pr.pmap.n_free
    wrong = x.copy()
    wrong[pr.pmap.free.index("lambda")] += 0.05       # a deliberately wrong inertia ratio
    bad = solar_minimum(pr, wrong, "wrong")
    assert not bad.at_floor and bad.p < ACCEPT_P


@pytest.mark.slow
def test_a_wrong_fit_without_albedo_is_flagged_and_the_polished_truth_is_not():
    # the published study's setting: noise-free currents simulated with albedo
    # (A = 0.102), fitted without albedo. The no-albedo fit polished from the
    # truth is the correct answer of that model; a fit with its inertia ratio
    # moved until the misfit is 0.0105 A RMS is wrong, yet the fixed rule
    # against the nominal 0.01 A passed it (reduced chi-square about 1.1 at
    # about 400 dof). The model error of the left-out albedo enters the test.
    from workbench.campaign.solar_study import EXACT_FLOOR_A, NOMINAL_NOISE_A
    from workbench.fit.polish import polish
    from workbench.io.case import load_case
    from workbench.io.telemetry import Telemetry
    from workbench.methods.solar import build_problem, solar_minimum
    from workbench.simulation import simulate
    case = load_case(SAMPLE)
    sim = simulate(case, seed=1, noise_sigma=0.0)
    tel = Telemetry(t_s=sim.t_s, currents=sim.currents, columns=sim.columns, epoch=sim.epoch, source="sim")
    pr = build_problem(case.replace(albedo="none", noise_sigma_a=np.full(6, EXACT_FLOOR_A)), tel)
    assert pr.omitted_albedo == pytest.approx(case.truth["A"])
    x = polish(pr, pr.pmap.vector(sim.truth))[0]
    right = solar_minimum(pr, x, "polished truth")
    assert right.at_floor

    def rms(xx):
        return float(np.sqrt(np.nanmean((pr.raw_currents(xx[None, :])[0] - pr.y_raw) ** 2)))

    d = np.zeros_like(x)
    d[pr.pmap.free.index("lambda")] = 1.0
    lo, hi = 0.0, 0.2
    for _ in range(30):          # bisection: misfit 0.0105 A RMS
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if rms(x + mid * d) < 0.0105 else (lo, mid)
    wrong = x + hi * d
    old_chi2 = rms(wrong) ** 2 / NOMINAL_NOISE_A ** 2 * pr.n_raw / (pr.n_raw - pr.pmap.n_free)
    assert 1.05 < old_chi2 < 1.5            # the fixed rule would have accepted it
    bad = solar_minimum(pr, wrong, "wrong lambda")
    assert not bad.at_floor, bad


@pytest.mark.slow
def test_a_saved_result_without_the_p_value_is_restored(tmp_path):
    # results written before the p-value (and before the outlier test and the
    # ambiguity report) have none of their keys: restored with NaN / 0 / inf / None
    from workbench.io.case import load_case
    from workbench.methods import reconstruct
    from workbench.methods.restore import restore_result
    case = load_case(short_sample_case(tmp_path, population=12, max_generations=2,
                                       extra_de="min_generations = 0"))
    doc = reconstruct(case).to_json()
    assert 0.0 <= doc["noise_floor_p"] <= 1.0 and doc["noise_floor_dof"] > 0
    r = restore_result(case, None, json.loads(json.dumps(doc)))
    assert r.floor_p == pytest.approx(doc["noise_floor_p"]) and r.floor_dof == doc["noise_floor_dof"]
    for key in ("noise_floor_p", "noise_floor_dof", "noise_floor_noise_dof", "noise_floor_level",
                "model_error_sigma_a", "shadow_edge", "outlier_test", "ambiguities"):
        doc.pop(key)
    for m in doc["minima"]:
        m.pop("noise_floor_p")
    old = restore_result(case, None, doc)
    assert math.isnan(old.floor_p) and old.floor_dof == 0 and old.floor_reached == doc["noise_floor_reached"]
    assert old.outliers is None and old.ambiguities is None


@pytest.mark.slow
def test_model_error_of_a_test_mask_is_that_of_the_problem_left_without_those_residuals():
    # truth: the problem's own mask path (outliers set on the problem) for the
    # same residuals; solar_minimum tests with its own outlier mask before the
    # problem has one, and the model error must be taken over the same rows
    from workbench.io.case import load_case
    from workbench.methods.solar import build_problem
    case = load_case(SAMPLE)
    pr = build_problem(case.replace(albedo="none"))
    x = pr.pmap.vector(case.truth)
    use = pr.tested.copy()
    use[np.flatnonzero(use[:, 0])[:5], 0] = False      # five residuals of panel 0 left out
    b_mask = pr.model_error_sigma(x, use)
    pr.outliers = pr.tested & ~use
    np.testing.assert_allclose(pr.model_error_sigma(x), b_mask, rtol=1e-12)
    pr.outliers = None
    assert not np.allclose(pr.model_error_sigma(x), b_mask, rtol=1e-6)


def test_stouffer_of_a_zero_and_a_one_p_value_is_a_number():
    # p = 0 (a hopeless channel) with p = 1 (a chi-square of exactly 0) is not NaN
    p = combined_p_value([0.0, 1.0], [100, 100])
    assert math.isfinite(p) and 0.0 <= p <= 1.0
    # and a hopeless channel beside a perfect one of far fewer dof still fails
    assert combined_p_value([0.0, 1.0], [400, 4]) < ACCEPT_P
