"""The covariance of a least-squares estimate against analytic cases: the
degrees of freedom of unit-vector residuals, and the Newey-West sandwich
estimator on an AR(1) series.

Truths used: the exact covariance ``sigma^2 (X^T X)^-1`` of a Gaussian linear
model and the chi-square law of its residual variance, over seeded noise
draws, and the chi-square law of a residual variance with known Gaussian
noise (Press et al., Numerical Recipes, ch. 15); the autocovariance
``gamma_l = s_e^2 rho^l / (1 - rho^2)`` of an AR(1) process and its long-run
variance ``sum_l gamma_l = gamma_0 (1 + rho) / (1 - rho)`` (Hamilton, Time
Series Analysis, 1994, chs. 3 and 7); the hand-differentiated Hessian
of a polynomial; the known covariance ``sigma^2 (X^T X)^-1`` of a Gaussian
linear model, to which the Huber-White sandwich of its likelihood tends;
the distribution of ``e^T C^-1 e`` for a covariance estimated from K draws,
simulated from its definition (independent Gaussian draws), against
Hotelling's T^2 (Mardia, Kent and Bibby, Multivariate Analysis, 1979,
th. 3.5.2).
"""

import math

import numpy as np
import pytest
from scipy.optimize import least_squares
from scipy.signal import lfilter
from scipy.stats import chi2

from workbench.fit.statistics import (
    LEVEL_3SIGMA,
    central_hessian,
    central_jacobian,
    covariance,
    hac_covariance,
    information_sigmas,
    newey_west_lags,
    offset_covariance,
    region_level,
    sample_scores,
    sandwich_covariance,
    two_data_covariance,
)


def _axis_fit(n, sigma_rad, seed):
    """A constant unit axis fitted to ``n`` noisy unit vectors: the residuals
    ``zeta(b) - eta_t`` (3 components each) and their Jacobian at the fit.

    ``eta_t`` is the true axis tilted by a Gaussian error of ``sigma_rad``
    per tangent component; ``b`` is the two tilt angles of the model axis.
    """
    rng = np.random.default_rng(seed)
    a, u, v = np.eye(3)
    n_t = rng.normal(0.0, sigma_rad, (n, 2))
    eta = a + n_t[:, :1] * u + n_t[:, 1:] * v
    eta /= np.linalg.norm(eta, axis=1, keepdims=True)

    def resid(B):
        z = a[None] + B[:, :1] * u + B[:, 1:] * v
        z /= np.linalg.norm(z, axis=1, keepdims=True)
        return (z[:, None, :] - eta[None]).reshape(len(B), -1)

    sol = least_squares(lambda b: resid(b[None])[0], np.zeros(2), xtol=1e-14, ftol=1e-14)
    jac = central_jacobian(resid, sol.x, np.full(2, 1e-6))
    return jac, resid(sol.x[None])[0]


def test_covariance_of_a_linear_model_matches_the_spread_over_noise_draws():
    # Truth: for y = X b + e, e ~ N(0, s^2) i.i.d., the least-squares estimate has
    # cov(b) = s^2 (X^T X)^-1 exactly, and s^2 = |r|^2 / (n - p) is unbiased with
    # (n - p) s^2 / s_true^2 ~ chi2(n - p) (Gauss-Markov; Press et al., Numerical
    # Recipes, sec. 15.4). Over D draws the mean of the reported variances is then
    # chi2(D (n - p)) / (D (n - p)) times the exact one, and the squared errors
    # of b_j over its exact sigma sum to chi2(D): both within their 99.9 %
    # intervals. Dividing by n instead of n - p (5 of 40 here) would put the
    # variances 12.5 % low, far outside the first interval (+-2.5 %).
    rng = np.random.default_rng(5)
    n, p, s, D = 40, 5, 0.2, 1000
    X = np.column_stack([np.ones(n), rng.normal(size=(n, p - 1))])
    b_true = rng.normal(size=p)
    exact = s ** 2 * np.diag(np.linalg.inv(X.T @ X))
    var, err = np.empty((D, p)), np.empty((D, p))
    for d in range(D):
        y = X @ b_true + rng.normal(0.0, s, n)
        b = np.linalg.lstsq(X, y, rcond=None)[0]
        cov, _ = covariance(X, X @ b - y, p)
        var[d], err[d] = np.diag(cov), b - b_true
    dof = D * (n - p)
    lo, hi = chi2.ppf([0.0005, 0.9995], dof) / dof
    ratio = var.mean(axis=0) / exact
    assert np.all((lo < ratio) & (ratio < hi)), (ratio, lo, hi)
    lo, hi = chi2.ppf([0.0005, 0.9995], D)
    z2 = np.sum(err ** 2 / exact, axis=0)
    assert np.all((lo < z2) & (z2 < hi)), (z2, lo, hi)


def test_unit_vector_residuals_have_two_degrees_of_freedom():
    # Truth: with Gaussian errors of sigma per tangent component, sum |r|^2 / sigma^2
    # is chi-square with 2 n - 2 dof (the radial part of r is second order:
    # sigma^2 / 2 per vector, 0.1 % of the sum here). The implied s^2 of the
    # covariance must lie in that law's 99.9 % interval; counting 3 dof per
    # vector gives s^2 = 2/3 sigma^2, far outside it.
    n, sigma = 600, 0.05
    jac, res = _axis_fit(n, sigma, seed=11)
    dof = 2 * n - 2
    lo, hi = chi2.ppf([0.0005, 0.9995], dof) / dof
    inv = np.linalg.inv(jac.T @ jac)
    cov, _ = covariance(jac, res, 2, n_data=2 * n)
    s2 = cov[0, 0] / inv[0, 0] / sigma ** 2
    assert lo < s2 < hi, (s2, lo, hi)
    old, _ = covariance(jac, res, 2)               # 3 components counted per vector
    assert not lo < old[0, 0] / inv[0, 0] / sigma ** 2 < hi
    # the sandwich estimator with no lags sees the same two degrees of freedom
    hac, _, lags = hac_covariance(jac, res, np.repeat(np.arange(n), 3), 2, n_data=2 * n, lags=0)
    assert lags == 0
    np.testing.assert_allclose(np.diag(hac) / np.diag(cov), 1.0, atol=0.15)


def test_newey_west_variance_of_an_ar1_mean():
    # Truth: an AR(1) series x_t = rho x_{t-1} + e_t; the mean fitted by least
    # squares (Jacobian a column of ones). The Bartlett-kernel estimate with L
    # lags has the expectation (gamma_0 + 2 sum_{l<=L} (1 - l/(L+1)) gamma_l) / n,
    # which tends to the long-run variance gamma_0 (1 + rho) / (1 - rho) / n:
    # n_eff = n (1 - rho) / (1 + rho), a third of n for rho = 0.5.
    n, rho, L = 200_000, 0.5, 60
    rng = np.random.default_rng(5)
    x = lfilter([1.0], [1.0, -rho], rng.normal(0.0, 1.0, n))
    res = x - x.mean()
    jac = np.ones((n, 1))
    cov, _, used = hac_covariance(jac, res, np.arange(n), 1, lags=L)
    assert used == L
    gamma = rho ** np.arange(L + 1) / (1 - rho ** 2)
    expected = (gamma[0] + 2 * np.sum((1 - np.arange(1, L + 1) / (L + 1)) * gamma[1:])) / n
    long_run = gamma[0] * (1 + rho) / (1 - rho) / n
    # sampling sd of a Bartlett estimate: sqrt(4 L / (3 n)) = 2 % here; 4 sd
    assert abs(cov[0, 0] / expected - 1) < 0.08, cov[0, 0] / expected
    # the kernel's truncation bias: -2 rho / ((1 - rho)^2 (L + 1)) / 3 = -2.2 %
    assert abs(cov[0, 0] / long_run - 1) < 0.10
    iid, _ = covariance(jac, res, 1)
    n_eff = n * iid[0, 0] / cov[0, 0]
    assert abs(n_eff / (n * (1 - rho) / (1 + rho)) - 1) < 0.10


def test_newey_west_lag_rule():
    # Truth: the printed rule floor(4 (n / 100)^(2/9)) of Newey and West (1994)
    assert [newey_west_lags(n) for n in (100, 151, 1000)] == [4, 4, math.floor(4 * 10 ** (2 / 9))]


def test_missing_samples_keep_the_lags_in_time():
    # a sample left out contributes a zero score: the lag-1 term then pairs
    # only the residuals one sample apart in time, never across the gap
    jac = np.ones((4, 1))
    res = np.array([1.0, 1.0, -1.0, -1.0])
    gap, _, _ = hac_covariance(jac, res, np.array([0, 1, 3, 4]), 1, lags=1)
    # scores 1, 1, 0, -1, -1: S = 4 + 2 * 0.5 * (1 + 0 + 0 + 1) = 6; C = 4/3 * 6 / 16
    assert gap[0, 0] == pytest.approx(4 / 3 * 6 / 16, rel=1e-12)
    # without the gap the lag-1 term is 1 - 1 + 1 = 1: S = 5
    tight, _, _ = hac_covariance(jac, res, np.arange(4), 1, lags=1)
    assert tight[0, 0] == pytest.approx(4 / 3 * 5 / 16, rel=1e-12)


def test_central_hessian_of_a_polynomial():
    # Truth: f(x) = x^T A x / 2 + sum x_i^3 has the Hessian A + diag(6 x)
    A = np.array([[4.0, 1.0, -0.5], [1.0, 3.0, 0.2], [-0.5, 0.2, 2.0]])
    x = np.array([0.3, -0.7, 1.1])

    def f(X):
        return 0.5 * np.einsum("si,ij,sj->s", X, A, X) + np.sum(X ** 3, axis=1)

    # central differences of a cubic are exact up to rounding: 1e-6 relative
    np.testing.assert_allclose(central_hessian(f, x, np.full(3, 1e-3)), A + np.diag(6 * x), rtol=1e-6, atol=1e-6)


def test_sandwich_of_a_correct_gaussian_likelihood_is_the_known_covariance():
    # Truth: a linear model y = X b + e, e ~ N(0, s^2), has cov(b) = s^2 (X^T X)^-1.
    # Its -log L = sum r^2 / (2 s^2): Hessian X^T X / s^2, scores x_i r_i / s^2;
    # the sandwich tends to the known covariance (White 1982); with n = 20000
    # its sampling error is a few % (tolerance 8 %).
    rng = np.random.default_rng(2)
    n, s = 20_000, 0.3
    X = np.column_stack([np.ones(n), rng.normal(size=n), rng.uniform(-1, 1, n)])
    y = X @ np.array([1.0, -2.0, 0.5]) + rng.normal(0.0, s, n)
    b = np.linalg.lstsq(X, y, rcond=None)[0]
    r = y - X @ b
    H = X.T @ X / s ** 2
    cov, _ = sandwich_covariance(H, sample_scores(-X / s, r / s, np.arange(n)))
    np.testing.assert_allclose(np.diag(cov), np.diag(s ** 2 * np.linalg.inv(X.T @ X)), rtol=0.08)


def test_two_data_sandwich_matches_the_spread_of_estimates_with_correlated_second_data():
    # truth: the spread of 2000 least-squares estimates of a linear model (Monte Carlo).
    # The first data set has white noise of the weight it is given; the second AR(1)
    # errors (rho = 0.3) on slowly varying regressors, weighted as if white: its
    # long-run variance is (1 + rho) / (1 - rho) = 1.86 times the white one, so the
    # inverse information B^-1 understates the sigmas it carries by a factor
    # sqrt(1.86) = 1.36, and the sandwich should not. Tolerance: 10 % on each sigma
    # (Monte Carlo error 1.6 %, the Bartlett kernel's bias at 5 lags about 5 %).
    rng = np.random.default_rng(11)
    m1, m2, rho = 200, 300, 0.3
    t = np.arange(m2)
    j1 = np.column_stack([rng.normal(size=m1), 0.2 * rng.normal(size=m1), 0.2 * rng.normal(size=m1)])
    j2 = np.column_stack([np.full(m2, 0.3), np.sin(t / 60.0), np.cos(t / 45.0)])
    jac = np.vstack([j1, j2])
    pinv = np.linalg.pinv(jac)
    est, sand = [], []
    for _ in range(2000):
        # unit-variance AR(1), stationary after the 50 samples dropped (rho^50 = 7e-27)
        e = lfilter([math.sqrt(1 - rho ** 2)], [1.0, -rho], rng.normal(size=m2 + 50))[50:]
        y = np.concatenate([rng.normal(size=m1), e])
        x = pinv @ y
        est.append(x)
        res = y - jac @ x
        sand.append(np.sqrt(np.diag(two_data_covariance(j1, j2, res[m1:], t)[0])))
    spread = np.std(est, axis=0, ddof=1)
    naive = np.sqrt(np.diag(np.linalg.inv(jac.T @ jac)))
    assert np.all(np.abs(np.mean(sand, axis=0) / spread - 1.0) < 0.10), (np.mean(sand, axis=0), spread)
    # the second data set carries parameters 1 and 2: there the inverse information is too small
    assert np.all(naive[1:] / spread[1:] < 0.85), (naive, spread)


def test_information_sigmas_do_not_depend_on_the_parameters_units():
    # truth: (J^T J)^-1 of a full-rank Jacobian (numpy's inverse), and its law under a change
    # of unit: a parameter measured in units 1e6 times smaller has a column 1e-6 times
    # smaller and a sigma 1e6 times larger, the others unchanged; a parameter with no
    # effect, or one only determined together with another (equal columns), is not determined
    rng = np.random.default_rng(5)
    jac = rng.normal(size=(60, 4))
    want = np.sqrt(np.diag(np.linalg.inv(jac.T @ jac)))
    np.testing.assert_allclose(information_sigmas(jac), want, rtol=1e-9)
    scaled = jac * np.array([1.0, 1e-6, 1.0, 1e5])
    np.testing.assert_allclose(information_sigmas(scaled), want / np.array([1.0, 1e-6, 1.0, 1e5]), rtol=1e-6)
    dead = jac.copy()
    dead[:, 2] = 0.0
    sig = information_sigmas(dead)
    assert sig[2] == math.inf and np.all(np.isfinite(sig[[0, 1, 3]]))
    twins = jac.copy()
    twins[:, 3] = 1e-4 * twins[:, 1]
    sig = information_sigmas(twins, widths=np.full(4, 10.0))
    assert sig[1] == math.inf and sig[3] == math.inf and np.all(np.isfinite(sig[[0, 2]]))


def test_the_3_sigma_region_of_a_covariance_from_k_draws_is_hotellings():
    # truth: the definition. K zero-mean Gaussian draws of a correlated 10-vector give
    # offset_covariance C; an independent error e of the same law. The fraction of
    # e^T C^-1 e inside region_level(level, 10, K) is the level, within 4 binomial sigmas
    # over 10,000 replicates; chi-square's level (C taken as known) is too narrow
    rng = np.random.default_rng(11)
    n, k, reps = 10, 50, 10000
    a = rng.normal(size=(n, n))
    sigma = a @ a.T + n * np.eye(n)
    chol = np.linalg.cholesky(sigma)
    d = rng.normal(size=(reps, k, n)) @ chol.T
    e = rng.normal(size=(reps, n)) @ chol.T
    d2 = np.empty(reps)
    for r in range(reps):
        c, _ = offset_covariance(d[r])
        d2[r] = e[r] @ np.linalg.solve(c, e[r])
    for level in (0.9, LEVEL_3SIGMA):
        inside = np.mean(d2 <= region_level(level, n, k))
        assert inside == pytest.approx(level, abs=4 * math.sqrt(level * (1 - level) / reps))
    assert np.mean(d2 <= region_level(LEVEL_3SIGMA, n)) < LEVEL_3SIGMA - 0.02
    # with C known, chi-square itself
    assert region_level(LEVEL_3SIGMA, n) == pytest.approx(chi2.ppf(LEVEL_3SIGMA, n), rel=1e-12)
    with pytest.raises(ValueError, match="draws must exceed"):
        region_level(0.9, n, n)


def test_offset_covariance_tends_to_the_covariance_of_the_draws():
    # truth: the law the offsets are drawn from (zero mean), and their correlation;
    # each variance within 5 of its sampling sigma sqrt(2 / K) in relative terms
    rng = np.random.default_rng(12)
    sigma = np.array([[4.0, 1.2, 0.0], [1.2, 1.0, -0.3], [0.0, -0.3, 0.25]])
    k = 20000
    d = rng.multivariate_normal(np.zeros(3), sigma, k)
    cov, corr = offset_covariance(d)
    np.testing.assert_allclose(np.diag(cov), np.diag(sigma), rtol=5 * math.sqrt(2 / k))
    np.testing.assert_allclose(corr, sigma / np.sqrt(np.outer(np.diag(sigma), np.diag(sigma))), atol=0.03)


def test_offset_covariance_is_the_mean_square_about_the_estimate_and_blind_where_told():
    # truth: the definition. Offsets that all equal v (a bias of the refits) give v v^T,
    # not the zero of a covariance about their mean; a parameter marked blind (never moved
    # by the refits, or undetermined) gets an infinite variance and no correlation
    v = np.array([0.5, -2.0, 1.0])
    cov, corr = offset_covariance(np.tile(v, (7, 1)))
    np.testing.assert_allclose(cov, np.outer(v, v), rtol=1e-12)
    d = np.random.default_rng(13).normal(size=(40, 3))
    d[:, 2] = 0.0
    cov, corr = offset_covariance(d, blind=[False, False, True])
    assert np.isinf(cov[2, 2]) and np.all(cov[2, :2] == 0.0) and np.all(np.isfinite(corr))
    np.testing.assert_allclose(cov[:2, :2], d[:, :2].T @ d[:, :2] / 40, rtol=1e-12)
