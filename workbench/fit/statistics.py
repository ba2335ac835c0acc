"""The statistics of a least-squares estimate: the legacy noise-floor threshold, the
Jacobian by central differences, the covariance scaled by the residual and
its heteroskedasticity- and autocorrelation-consistent (sandwich) variant."""

from __future__ import annotations

import math

import numpy as np
from scipy import stats

#: The two-sided 3-sigma level of one normal parameter, 0.9973: the level of
#: the joint 3-sigma region of :func:`region_level`.
LEVEL_3SIGMA = 1.0 - 2.0 * float(stats.norm.sf(3.0))

#: The fixed reduced chi-square below which results saved before the
#: noise-floor p-value (:mod:`workbench.fit.noise_floor`) were judged at the
#: floor; read only to explain such a result (``workbench export``).
FLOOR_CHI2 = 1.5


def central_jacobian(resid, x, h):
    """Central-difference Jacobian of a batched residual function.

    All 2 n perturbed candidates go through one call of ``resid``, so the
    Jacobian costs one batched forward-model evaluation.
    """
    nf = len(x)
    X = np.repeat(np.asarray(x, dtype=float)[None, :], 2 * nf, axis=0)
    X[np.arange(nf), np.arange(nf)] += h
    X[nf + np.arange(nf), np.arange(nf)] -= h
    R = resid(X)
    return ((R[:nf] - R[nf:]) / (2 * h[:, None])).T


def _pseudo_inverse(jac):
    """``(J^T J)^+`` by an SVD cut at 1e-12 of the largest singular value, and
    the mask of the parameters with weight on a direction the data do not
    constrain (their variance is infinite, not the zero the pseudo-inverse gives)."""
    u, sv, vt = np.linalg.svd(jac, full_matrices=False)
    cut = sv > sv[0] * 1e-12
    inv = (vt[cut].T / sv[cut] ** 2) @ vt[cut]
    blind = np.any(np.abs(vt[~cut]) > 1e-6, axis=0)
    return inv, blind


def _finish(cov, blind):
    """Infinite variance on the undetermined parameters; the correlation matrix."""
    cov = np.array(cov, dtype=float)
    cov[blind, :] = cov[:, blind] = 0.0
    cov[blind, blind] = np.inf
    d = np.sqrt(np.maximum(np.diag(cov), 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(d, d)
    return cov, np.nan_to_num(corr)


def covariance(jac, res, n_free, n_data=None, scaled=True):
    """Covariance of the estimate from the Jacobian, scaled by the residual.

    ``C = s^2 (J^T J)^-1`` with ``s^2 = sum(res^2) / (n_data - n_free)``
    (Gauss-Markov; e.g. Press et al., Numerical Recipes, sec. 15.5); with
    ``scaled=False`` ``(J^T J)^-1`` itself, for residuals already divided by
    a known noise sigma (the Fisher information's inverse). Uses
    the pseudo-inverse through an SVD; a parameter the data do not
    determine at all gets an infinite sigma (null in the result JSON).

    Parameters
    ----------
    jac : ndarray (m, n_free)
    res : ndarray (m,)
    n_free : int
    n_data : int, optional
        Independent components in ``res`` (default ``m``). Less than ``m``
        when some components carry no noise to first order: the difference
        of two unit vectors has 3 components but 2 degrees of freedom, its
        radial part being of second order in the angle.

    Returns
    -------
    cov : ndarray (n_free, n_free)
    corr : ndarray (n_free, n_free)
    """
    m = len(res) if n_data is None else int(n_data)
    s2 = float(res @ res) / max(m - n_free, 1) if scaled else 1.0
    inv, blind = _pseudo_inverse(jac)
    return _finish(s2 * inv, blind)


def central_hessian(f, x, h):
    """Hessian of a batched scalar function by central differences.

    ``H_ij = (f(x + h_i e_i + h_j e_j) - f(x + h_i e_i - h_j e_j)
    - f(x - h_i e_i + h_j e_j) + f(x - h_i e_i - h_j e_j)) / (4 h_i h_j)``
    (the four-point central formula, e.g. Abramowitz and Stegun, Handbook of
    Mathematical Functions, 1964, sec. 25.3; on the diagonal the second
    difference with step ``2 h_i``); all ``2 n (n + 1)`` candidates go
    through one call of ``f``.

    Parameters
    ----------
    f : callable
        ``f(X)`` of a batch ``X`` (S, n) returns (S,).
    x : ndarray (n,)
    h : ndarray (n,)

    Returns
    -------
    ndarray (n, n)
    """
    x = np.asarray(x, dtype=float)
    n = len(x)
    pairs = [(i, j) for i in range(n) for j in range(i, n)]
    X = np.repeat(x[None, :], 4 * len(pairs), axis=0)
    for k, (i, j) in enumerate(pairs):
        for s, (si, sj) in enumerate(((1, 1), (1, -1), (-1, 1), (-1, -1))):
            X[4 * k + s, i] += si * h[i]
            X[4 * k + s, j] += sj * h[j]
    F = np.asarray(f(X), dtype=float).reshape(len(pairs), 4)
    H = np.empty((n, n))
    for k, (i, j) in enumerate(pairs):
        H[i, j] = H[j, i] = (F[k, 0] - F[k, 1] - F[k, 2] + F[k, 3]) / (4.0 * h[i] * h[j])
    return H


def newey_west_lags(n):
    """The bandwidth rule of Newey and West (1994), ``floor(4 (n / 100)^(2/9))``
    (Bartlett kernel; Newey, W. K. and West, K. D., Automatic lag selection in
    covariance matrix estimation, Rev. Econ. Stud. 61, 631-653, 1994)."""
    return int(math.floor(4.0 * (max(n, 1) / 100.0) ** (2.0 / 9.0)))


def sample_scores(jac, res, sample):
    """Per-sample scores ``g_t = sum_i jac_i res_i`` over the residuals ``i`` of
    sample ``t`` (the gradient of half that sample's squared residuals).

    Parameters
    ----------
    jac : ndarray (m, n_free)
    res : ndarray (m,)
    sample : ndarray of int (m,)
        Index of each residual's sample on a regular grid (from 0); a
        sample with no residual gets a zero score, which keeps lags in time.

    Returns
    -------
    ndarray (max(sample) + 1, n_free)
    """
    sample = np.asarray(sample, dtype=int)
    g = np.zeros((int(sample.max()) + 1, np.shape(jac)[1]))
    np.add.at(g, sample, np.asarray(jac, dtype=float) * np.asarray(res, dtype=float)[:, None])
    return g


def long_run_covariance(g, lags):
    """Bartlett-kernel (Newey-West) long-run covariance of a score series.

    ``S = G_0 + sum_{l=1..L} (1 - l / (L + 1)) (G_l + G_l^T)``,
    ``G_l = sum_t g_t g_{t-l}^T`` (Newey, W. K. and West, K. D., A simple,
    positive semi-definite, heteroskedasticity and autocorrelation
    consistent covariance matrix, Econometrica 55, 703-708, 1987).
    ``lags = 0`` is White's heteroskedasticity-consistent sum.

    Parameters
    ----------
    g : ndarray (n_samples, n_free)
    lags : int

    Returns
    -------
    ndarray (n_free, n_free)
    """
    g = np.asarray(g, dtype=float)
    S = g.T @ g
    L = max(0, min(int(lags), len(g) - 1))
    for lag in range(1, L + 1):
        G = g[lag:].T @ g[:-lag]
        S += (1.0 - lag / (L + 1.0)) * (G + G.T)
    return S


def _long_run_scores(jac, res, sample, lags=None):
    """The Newey-West long-run covariance of the per-sample scores and its bandwidth
    (:func:`sample_scores`, :func:`long_run_covariance`; default :func:`newey_west_lags`
    of the distinct samples)."""
    sample = np.asarray(sample, dtype=int)
    sample = sample - sample.min()
    g = sample_scores(jac, res, sample)
    L = newey_west_lags(len(np.unique(sample))) if lags is None else int(lags)
    L = max(0, min(L, len(g) - 1))
    return long_run_covariance(g, L), L


def information_sigmas(jac, widths=None):
    """Sigmas of the inverse information ``(J^T J)^-1`` of whitened residuals (their
    Cramer-Rao bounds at the point of ``jac``), inf for a parameter the data do not determine.

    The columns are scaled to unit norm first (Jacobi scaling), so that
    which parameters are determined does not depend on their units; the
    pseudo-inverse then cuts at 1e-12 of the largest singular value
    (:func:`covariance`). A parameter whose column is zero, or (``widths``
    given, e.g. its box) whose sigma exceeds that width, is not determined
    by the data within its range: inf.

    Parameters
    ----------
    jac : ndarray (m, n)
        Jacobian of the whitened residuals.
    widths : array_like (n,), optional

    Returns
    -------
    ndarray (n,)
    """
    jac = np.asarray(jac, dtype=float)
    norm = np.linalg.norm(jac, axis=0)
    scale = np.where(norm > 0, norm, 1.0)
    cov, _ = covariance(jac / scale, np.zeros(len(jac)), jac.shape[1], scaled=False)
    with np.errstate(invalid="ignore"):
        sig = np.sqrt(np.maximum(np.diag(cov), 0.0)) / scale
    sig[norm == 0] = np.inf
    if widths is not None:
        sig[sig > np.asarray(widths, dtype=float)] = np.inf
    return sig


def hac_covariance(jac, res, sample, n_free, n_data=None, lags=None):
    """Sandwich covariance of a least-squares estimate with correlated residuals.

    Newey-West (heteroskedasticity and autocorrelation consistent) estimator
    with the Bartlett kernel (Newey and West 1987, :func:`long_run_covariance`;
    the sandwich form as in Hayashi, Econometrics, 2000, ch. 6)::

        C = n_data / (n_data - n_free) (J^T J)^-1 S (J^T J)^-1

    ``S`` the long-run covariance of the per-sample scores
    (:func:`sample_scores`). Lags count samples, so the samples are on a
    regular grid; a missing one contributes a zero score, which keeps the
    lags in time. The factor ``n_data / (n_data - n_free)`` is the usual
    small-sample correction (with uncorrelated, homoskedastic residuals and
    no lags ``C`` then has about the expectation of :func:`covariance`).

    Parameters
    ----------
    jac : ndarray (m, n_free)
        Jacobian of the residuals.
    res : ndarray (m,)
    sample : ndarray of int (m,)
        Index of the sample (epoch) on the regular grid each residual
        belongs to; several residuals may share one (a vector residual).
    n_free : int
    n_data : int, optional
        Independent residual components (default ``m``; see :func:`covariance`).
    lags : int, optional
        Bandwidth ``L``; default :func:`newey_west_lags` of the number of
        distinct samples.

    Returns
    -------
    cov : ndarray (n_free, n_free)
    corr : ndarray (n_free, n_free)
    lags : int
        The bandwidth used.
    """
    S, L = _long_run_scores(jac, res, sample, lags)
    m = len(res) if n_data is None else int(n_data)
    inv, blind = _pseudo_inverse(np.asarray(jac, dtype=float))
    cov = m / max(m - n_free, 1) * (inv @ S @ inv)
    cov, corr = _finish(cov, blind)
    return cov, corr, L


def two_data_covariance(jac_known, jac_hac, res_hac, sample, n_data=None, lags=None):
    """Covariance of a least-squares fit of two independent data sets together: the
    first whitened by its known noise, the second with correlated residuals.

    The sandwich ``C = B^+ (J_1^T J_1 + f S_2) B^+`` with the bread
    ``B = J_1^T J_1 + J_2^T J_2`` (the information of the weights the fit
    used), the first set's part of the meat its own information (known,
    independent noise: the inverse-Fisher term), the second's the Newey-West
    long-run covariance ``S_2`` of its per-sample scores (as
    :func:`hac_covariance`, Hayashi, Econometrics, 2000, ch. 6) with the
    small-sample factor ``f = n_2 / (n_2 - n_free)``. The two sets are
    independent, so the meat has no cross terms. Where the second set's
    residuals are white with the variance of its weights, ``C`` tends to
    ``B^-1``; where they are correlated (or their weights misstate their
    noise), ``C`` says so and ``B^-1`` does not.

    Parameters
    ----------
    jac_known : ndarray (m1, n_free)
        Jacobian of the first set's whitened residuals.
    jac_hac, res_hac : ndarray (m2, n_free), (m2,)
        The second set's Jacobian and residuals (any consistent weighting).
    sample : ndarray of int (m2,)
        Index of the sample (epoch) on a regular grid each of the second
        set's residuals belongs to (:func:`hac_covariance`).
    n_data : int, optional
        Independent components of the second set (default ``m2``).
    lags : int, optional
        Bandwidth; default :func:`newey_west_lags` of its distinct samples.

    Returns
    -------
    cov, corr : ndarray (n_free, n_free)
    lags : int
    """
    j1 = np.asarray(jac_known, dtype=float)
    j2 = np.asarray(jac_hac, dtype=float)
    n_free = j1.shape[1]
    S, L = _long_run_scores(j2, res_hac, sample, lags)
    m2 = len(res_hac) if n_data is None else int(n_data)
    inv, blind = _pseudo_inverse(np.vstack([j1, j2]))
    meat = j1.T @ j1 + m2 / max(m2 - n_free, 1) * S
    cov, corr = _finish(inv @ meat @ inv, blind)
    return cov, corr, L


def sandwich_covariance(hessian, g, lags=0):
    """Huber-White sandwich covariance of an M-estimate (a likelihood that may be misspecified).

    ``C = H^-1 S H^-1`` with ``H`` the Hessian of the minimised
    ``-log L`` at the estimate and ``S`` the (long-run) covariance of the
    per-sample scores (:func:`long_run_covariance`; Huber, P. J., The
    behavior of maximum likelihood estimates under nonstandard conditions,
    Proc. Fifth Berkeley Symp. 1, 221-233, 1967; White, H., Maximum
    likelihood estimation of misspecified models, Econometrica 50, 1-25,
    1982). Where the model is right ``S`` tends to ``H`` and ``C``
    to the inverse information. A direction of ``H`` with no positive
    curvature (eigenvalue below 1e-12 of the largest) is undetermined: its
    parameters get an infinite variance.

    Parameters
    ----------
    hessian : ndarray (n_free, n_free)
    g : ndarray (n_samples, n_free)
        Per-sample scores (gradients of ``-log L`` of each sample).
    lags : int

    Returns
    -------
    cov, corr : ndarray (n_free, n_free)
    """
    H = 0.5 * (np.asarray(hessian, dtype=float) + np.asarray(hessian, dtype=float).T)
    w, V = np.linalg.eigh(H)
    cut = w > max(w[-1], 0.0) * 1e-12
    inv = (V[:, cut] / w[cut]) @ V[:, cut].T
    blind = np.any(np.abs(V[:, ~cut]) > 1e-6, axis=1)
    return _finish(inv @ long_run_covariance(g, lags) @ inv, blind)


def mahalanobis2(errors, sigma, correlation):
    """``e^T C^-1 e`` of an error vector ``e`` under ``C = diag(sigma) R diag(sigma)``.

    For an estimate with honest Gaussian errors this is chi-square with
    ``len(e)`` degrees of freedom (the joint confidence region of all the
    parameters; Press et al., Numerical Recipes, 3rd ed., 2007, sec. 15.6.4).
    ``R`` may be singular: its pseudo-inverse (directions the data do not
    fix count for nothing). ``inf`` when a sigma is not positive.

    Parameters
    ----------
    errors, sigma : array_like (n,)
    correlation : array_like (n, n)

    Returns
    -------
    float
    """
    e, s = np.asarray(errors, dtype=float), np.asarray(sigma, dtype=float)
    if np.any(~(s > 0)):
        return math.inf
    z = e / s
    return float(z @ np.linalg.lstsq(np.asarray(correlation, dtype=float), z, rcond=1e-12)[0])


def offset_covariance(offsets, blind=None):
    """Covariance and correlation of an estimator's error from bootstrap refits.

    ``C = (1/K) sum_k d_k d_k^T`` over the K refits' offsets ``d_k`` from the
    estimate they were drawn about: the mean square about the estimate, not
    about the refits' mean, so that a bias of the estimator is counted as
    error (B. Efron and R. J. Tibshirani, An Introduction to the Bootstrap,
    Chapman and Hall, 1993, ch. 6 and 10).

    Parameters
    ----------
    offsets : array_like (K, n)
    blind : array_like of bool (n,), optional
        Parameters the refits say nothing of (never moved, or undetermined):
        infinite variance, as :func:`covariance` gives them.

    Returns
    -------
    cov, corr : ndarray (n, n)
    """
    d = np.asarray(offsets, dtype=float)
    blind = np.zeros(d.shape[1], dtype=bool) if blind is None else np.asarray(blind, dtype=bool)
    return _finish(d.T @ d / len(d), blind)


def region_level(level, n, draws=None):
    """The ``level`` point of ``e^T C^-1 e`` for an error ``e`` of ``n`` components.

    With the covariance ``C`` known, chi-square with ``n`` degrees of
    freedom. With ``C`` the :func:`offset_covariance` of ``draws`` = K
    independent zero-mean Gaussian draws (K C is Wishart with K degrees of
    freedom) and ``e`` independent of them, Hotelling's
    ``T^2 = K n / (K - n + 1) F(n, K - n + 1)`` (K. V. Mardia, J. T. Kent and
    J. M. Bibby, Multivariate Analysis, Academic Press, 1979, th. 3.5.2):
    wider, since an estimated covariance is itself uncertain.

    Parameters
    ----------
    level : float
        For example :data:`LEVEL_3SIGMA`.
    n : int
    draws : int, optional
        K, more than ``n``; None for a known covariance.

    Returns
    -------
    float
    """
    if draws is None:
        return float(stats.chi2.ppf(level, n))
    if draws <= n:
        raise ValueError(f"draws must exceed the {n} components, got {draws}")
    return float(draws * n / (draws - n + 1) * stats.f.ppf(level, n, draws - n + 1))
