"""The noise-floor test: is the misfit of a fit no larger than its noise?

A fit "reaches the noise floor" when its residual chi-square is a plausible
draw of the chi-square distribution with the fit's degrees of freedom,
``n_data - n_free`` (``docs/design.md``, section 9, "The noise-floor
test"). The verdict is a p-value, compared with :data:`ACCEPT_P`:

* noise sigma known (given by the case, or a bootstrap): the upper tail of
  ``chi2(nu1)`` (:func:`chi2_p_value`); residuals correlated from one
  sample to the next with a known law (method G's axis estimates): the
  two-moment chi-square (:func:`correlated_chi2_p_value`);
* noise sigma estimated with ``nu_k`` degrees of freedom per channel (the
  smoothing spline's residual dof): an F test per channel
  (:func:`floor_p_value`), combined over the channels
  (:func:`channel_floor_test`);
* a deliberately simplified model (method S without albedo): the part of the
  omitted term the model cannot absorb enters as a model-error variance
  (:func:`unabsorbed_model_error`).

Pure functions on arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import stats

#: The acceptance level of the noise-floor test: a fit is at the noise floor
#: when the p-value of its residual chi-square is at least this. At 1e-3 a
#: correct fit is flagged once in a thousand; at 400 degrees of freedom a
#: reduced chi-square above 1.23 (known noise) is flagged.
ACCEPT_P = 1e-3


@dataclass(frozen=True)
class FloorTest:
    """The outcome of the noise-floor test.

    Attributes
    ----------
    chi2_sum : float
        ``sum (r / sigma)^2``.
    dof : int
        ``nu1 = n_data - n_free``.
    noise_dof : float
        ``nu2``, the degrees of freedom of the noise estimate (``inf``: known).
    p_value : float
        Upper-tail probability of ``chi2_sum`` under the noise-only
        hypothesis; with a whiteness test, of both tests together (Fisher's
        method, :func:`channel_floor_test`).
    chi2_p : float
        The chi-square test's own p-value (``p_value`` without a whiteness test).
    whiteness_p : float
        :func:`whiteness_p_value` of the residuals; NaN when not tested.
    """

    chi2_sum: float
    dof: int
    noise_dof: float
    p_value: float
    chi2_p: float = math.nan
    whiteness_p: float = math.nan

    @property
    def reduced(self):
        """``chi2_sum / dof``, the reduced chi-square."""
        return self.chi2_sum / max(self.dof, 1)

    @property
    def reached(self):
        """True when :attr:`p_value` is at least :data:`ACCEPT_P`."""
        return at_floor(self.p_value)


def at_floor(p_value, level=ACCEPT_P):
    """The verdict: ``p_value >= level`` (a NaN p-value is not at the floor)."""
    return bool(p_value >= level)


def chi2_p_value(chi2_sum, dof):
    """``P(X >= chi2_sum)`` for ``X ~ chi2(dof)``: the test with a known noise sigma.

    With Gaussian residuals of known sigma, ``sum (r / sigma)^2`` of a
    least-squares fit that is right follows ``chi2(n_data - n_free)``
    (linearised; Press et al., Numerical Recipes, 3rd ed., 2007, sec. 15.1
    and 15.2; scipy.stats.chi2.sf).
    """
    return _scalar(stats.chi2.sf(np.asarray(chi2_sum, dtype=float), np.maximum(dof, 1.0)))


def lag_autocorrelations(series, lags):
    """Sample autocorrelations ``rho_1 .. rho_lags`` of a series, its columns pooled.

    ``rho_k = sum_t x_t . x_{t+k} / sum_t x_t . x_t`` about the column means
    (the biased estimator, which keeps the sequence positive definite; Box,
    Jenkins and Reinsel, Time Series Analysis, 4th ed., 2008, sec. 2.1.5).

    Parameters
    ----------
    series : ndarray (n,) or (n, m)
        One row per sample, in time order.
    lags : int

    Returns
    -------
    ndarray (lags,)
    """
    x = np.asarray(series, dtype=float)
    if len(x) < 2:
        return np.zeros(lags)
    x = x.reshape(len(x), -1)
    x = x - x.mean(axis=0)
    c0 = float(np.sum(x * x))
    if c0 <= 0.0:
        return np.zeros(lags)
    return np.array([float(np.sum(x[k:] * x[:-k])) / c0 if k < len(x) else 0.0 for k in range(1, lags + 1)])


def variance_factor(rho):
    """``c = 1 + 2 sum_k rho_k^2``: how much lag correlations ``rho`` inflate the
    variance of a sum of squares (:func:`correlated_chi2_p_value`)."""
    return 1.0 + 2.0 * float(np.sum(np.square(rho)))


def correlated_chi2_p_value(chi2_sum, dof, rho):
    """The chi-square test for residuals correlated from one sample to the next.

    For a stationary Gaussian series of unit variance with autocorrelations
    ``rho_k``, ``S = sum z_t^2`` has mean ``n`` and variance
    ``2 n c``, ``c = 1 + 2 sum_k rho_k^2`` (large ``n``; :func:`variance_factor`).
    Satterthwaite's two-moment approximation takes ``S / c ~ chi2(dof / c)``
    (G. E. P. Box, Ann. Math. Statist.
    25, 290-302, 1954, eqs. 1.2 and 3.1; F. E. Satterthwaite, Biometrics
    Bull. 2, 110-114, 1946). ``rho = 0`` is :func:`chi2_p_value`.

    Parameters
    ----------
    chi2_sum : float
        ``sum (r / sigma)^2``.
    dof : float
        ``n_data - n_free``.
    rho : array_like
        ``rho_1 .. rho_L`` of the residuals under the noise-only hypothesis
        (from the noise's own law, not from the residuals tested: a misfit
        would pass as correlation).

    Returns
    -------
    float
    """
    inflation = variance_factor(rho)
    nu = max(dof, 1.0) / inflation
    return _scalar(stats.chi2.sf(np.asarray(chi2_sum, dtype=float) / inflation, nu))


def _scalar(v):
    """A float for a scalar, else the array."""
    v = np.asarray(v, dtype=float)
    return float(v) if v.ndim == 0 else v


def pooled_noise_dof(share, nu):
    """Effective degrees of freedom of per-channel noise estimates pooled in one test.

    The statistic ``T = sum_k S_k / s_k^2`` divides each channel's sum of
    squares ``S_k`` by its own variance estimate ``s_k^2 = sigma_k^2
    V_k``, ``nu_k V_k ~ chi2(nu_k)``. To first order in ``V_k - 1``,
    ``T = X / V`` with ``X ~ chi2(nu1)`` and ``V = sum_k w_k V_k``, ``w_k``
    channel k's share of the degrees of freedom. Matching the variance of
    ``V``, ``2 sum_k w_k^2 / nu_k``, to that of a ``chi2(nu2) / nu2`` gives
    (*derived here*, the moment matching of Satterthwaite, F. E., An
    approximate distribution of estimates of variance components,
    Biometrics Bulletin 2, 110-114, 1946; Welch, B. L., Biometrika 34, 28-35,
    1947)::

        nu2 = 1 / sum_k (w_k^2 / nu_k)

    A channel with a known sigma has ``nu_k = inf`` and adds nothing.

    Parameters
    ----------
    share : array_like (k,)
        Data points per channel (normalised here).
    nu : array_like (k,)
        Degrees of freedom of each channel's noise estimate (``inf``: known).

    Returns
    -------
    float
        ``inf`` when every sigma is known.
    """
    w = np.asarray(share, dtype=float)
    w = w / max(float(w.sum()), 1e-300)
    nu = np.asarray(nu, dtype=float)
    est = np.isfinite(nu) & (w > 0)
    if not np.any(est):
        return math.inf
    return float(1.0 / np.sum(w[est] ** 2 / np.maximum(nu[est], 1e-9)))


def floor_p_value(chi2_sum, dof, noise_dof=math.inf):
    """p-value of the residual chi-square, allowing for an estimated noise sigma.

    Known sigma (``noise_dof = inf``): :func:`chi2_p_value`. Sigma estimated
    with ``nu2`` degrees of freedom independently of the fit's residuals:
    ``(chi2_sum / nu1)`` is then the ratio of two independent mean squares,
    ``F(nu1, nu2)``-distributed (Snedecor's F; e.g. Mood, Graybill and Boes,
    Introduction to the Theory of Statistics, 3rd ed., 1974, ch. VI.4;
    scipy.stats.f.sf). The spline's estimate comes from the same samples as
    the fit's residuals, so the two are positively correlated and the
    ratio varies less than F says: the test is then conservative (a correct
    fit is flagged less often than :data:`ACCEPT_P`), never the other way.

    Parameters
    ----------
    chi2_sum : float or ndarray
        ``sum (r / s)^2`` with the (estimated) sigmas ``s``.
    dof : int
        ``nu1 = n_data - n_free``.
    noise_dof : float
        ``nu2`` (:func:`pooled_noise_dof`); ``inf`` for a known sigma.

    Returns
    -------
    float (ndarray for an array ``chi2_sum``)
    """
    nu1 = max(float(dof), 1.0)
    if not math.isfinite(noise_dof):
        return chi2_p_value(chi2_sum, nu1)
    return _scalar(stats.f.sf(np.asarray(chi2_sum, dtype=float) / nu1, nu1, max(float(noise_dof), 1e-9)))


def von_neumann_dof(n):
    """Effective degrees of freedom of von Neumann's successive-difference
    variance estimate from ``n`` values: its relative variance is
    ``(3 n - 4) / (n - 1)^2`` (von Neumann, Kent, Bellinson and Hart, The
    mean square successive difference, Ann. Math. Stat. 12, 153-162, 1941),
    so ``nu = 2 (n - 1)^2 / (3 n - 4)``."""
    n = float(n)
    return max(2.0 * (n - 1.0) ** 2 / max(3.0 * n - 4.0, 1.0), 1.0)


def unabsorbed_model_error(jac, omitted):
    """The part of a term left out of the model that the fit cannot absorb.

    A linear model fitted without a term ``g`` that the data hold leaves,
    in expectation, the residual ``M g``, ``M = I - J (J^T J)^+ J^T`` the
    projection off the model's columns: the expected residual sum of
    squares grows by ``|M g|^2`` (omitted-variable bias: Seber and Lee,
    Linear Regression Analysis, 2nd ed., 2003, sec. 9.2, "underfitting";
    linearised at the fit with its Jacobian ``J``).

    Parameters
    ----------
    jac : ndarray (m, n_free)
        Jacobian of the residuals at the fit.
    omitted : ndarray (m,)
        The omitted term at the fit, at the same residuals.

    Returns
    -------
    ndarray (m,)
        ``M g``.
    """
    jac = np.asarray(jac, dtype=float)
    g = np.asarray(omitted, dtype=float)
    coef, *_ = np.linalg.lstsq(jac, g, rcond=1e-12)
    return g - jac @ coef


def combined_p_value(p_values, dof):
    """One p-value from independent tests: Stouffer's weighted Z.

    ``Z = sum_k w_k z_k / sqrt(sum_k w_k^2)``, ``z_k = Phi^-1(1 - p_k)``,
    ``w_k = sqrt(dof_k)`` (Stouffer et al., The American Soldier, 1949;
    the weighted form of Liptak, T., On the combination of independent
    tests, Magyar Tud. Akad. Mat. Kutato Int. Kozl. 3, 171-197, 1958): exact
    when each ``p_k`` is uniform and the tests are independent; weighting by
    the degrees of freedom keeps the power of one pooled test against an
    excess spread over all channels.
    """
    p = np.asarray(p_values, dtype=float)
    w = np.sqrt(np.asarray(dof, dtype=float))
    if p.size == 1:
        return float(p[0])
    # a channel at exactly p = 0 and another at p = 1 (a chi-square of 0, as in
    # noise-free simulations) would give inf - inf: clip to what doubles resolve
    z = stats.norm.isf(np.clip(p, 1e-300, 1.0 - 1e-16))
    return float(stats.norm.sf(np.sum(w * z) / math.sqrt(float(np.sum(w ** 2)))))


#: Lags of the whiteness test: 10, the usual choice for a series without a
#: season (R. J. Hyndman and G. Athanasopoulos, Forecasting: Principles and
#: Practice, 3rd ed., 2021, sec. 5.4), fewer for short series.
WHITENESS_LAGS = 10


def whiteness_p_value(z, lags=WHITENESS_LAGS, jac=None):
    """The Ljung-Box test that standardised residuals are white, its channels pooled.

    ``rho_k = sum z_t z_{t+k} / N`` over every channel, the pairs ``t, t+k``
    where both are present; ``Q = N (N + 2) sum_k rho_k^2 / n_k`` (``n_k``
    pairs, ``N`` values) is chi-square with ``lags`` degrees of freedom: the
    Ljung-Box statistic ``N (N + 2) sum rho_k^2 / (N - k)`` of one gap-free
    series, where ``n_k = N - k``, generalised to gaps and pooled channels
    (G. M. Ljung and G. E. P. Box, Biometrika 65, 297-303, 1978). Written here
    because statsmodels' ``acorr_ljungbox`` takes one gap-free series.

    The null hypothesis is zero-mean white noise of the sigma ``z`` is
    scaled by, so no mean is removed, and the lag sums are divided by
    ``sum z_t^2``, or by ``N`` (the noise variance times ``N``) when that is
    larger: a pattern far below the noise (the rounding of a noise-free
    simulation) is not flagged. At the noise level the ``rho_k`` are then
    ratios that do not depend on the noise's scale, so for Gaussian noise
    this test is independent of the chi-square of the same residuals
    (Basu's theorem; dividing by ``N`` alone would make them dependent:
    measured, 2.3 % of the combined tests below 0.01).

    The residuals of a least-squares fit are not white even when the noise
    is: ``E[r r^T] = I - H`` with the hat matrix ``H = J (J^T J)^+ J^T`` of
    the standardised Jacobian ``J``, so each lag's sum has the mean
    ``-sum_t H_{t,t+k}`` (about ``-n_free / N`` of ``rho_k`` for smooth
    regressors). Given ``jac``, that mean is taken out of each sum (measured:
    without it, three regressors per channel fitted to 80 samples in each of
    3 channels gave 2.7 % of the p-values below 0.01).

    Parameters
    ----------
    z : ndarray (m,) or (m, k)
        Residuals over their noise sigma, rows in time order, NaN where missing.
    lags : int
        At most this many lags; at most a fifth of the rows.
    jac : ndarray (N, n_free), optional
        The Jacobian of the present ``z`` (row-major order: by time, then
        channel) with respect to the fitted parameters.

    Returns
    -------
    float
        The upper-tail probability of ``Q``; NaN when too few rows.
    """
    z = np.asarray(z, dtype=float)
    z = z.reshape(len(z), -1)
    h = min(int(lags), len(z) // 5)
    ok = np.isfinite(z)
    n = int(ok.sum())
    if h < 1 or n == 0:
        return math.nan
    x = np.where(ok, z, 0.0)
    c0 = max(float(np.sum(x * x)), float(n))
    hat = None
    if jac is not None:
        a = np.asarray(jac, dtype=float)
        if a.ndim != 2 or a.shape[0] != n:
            raise ValueError(f"jac has {a.shape[0] if a.ndim else 0} rows for {n} residuals")
        # H = b a^T with b = a (a^T a)^+: only the lagged pairs' entries are needed,
        # O(N n_free) per lag, never the N x N matrix
        hat = (a @ np.linalg.pinv(a.T @ a), a)
        index = np.full(z.shape, -1)
        index[ok] = np.arange(n)
    q = 0.0
    for k in range(1, h + 1):
        pair = ok[k:] & ok[:-k]
        n_k = int(pair.sum())
        if not n_k:
            continue
        lag_sum = float(np.sum(x[k:] * x[:-k]))
        if hat is not None:
            b, a = hat
            lag_sum += float(np.einsum("ij,ij->", b[index[:-k][pair]], a[index[k:][pair]]))
        q += (lag_sum / c0) ** 2 * n * (n + 2) / n_k
    return float(stats.chi2.sf(q, h))


def channel_floor_test(residuals, sigma, n_free, noise_dof=None, model_sigma=None, whiteness=False,
                       jac=None):
    """The noise-floor test of residuals in channels with their own noise sigma.

    ``chi2_sum = sum_k sum_i r_ki^2 / (sigma_k^2 + b_k^2)``, ``b_k`` the
    model-error sigma of a deliberately simplified model (0 otherwise), at
    ``nu1 = n_data - n_free``. The p-value: channels whose sigma is known
    are pooled in one :func:`chi2_p_value`; a channel whose sigma is
    estimated with ``nu_k`` dof is an :func:`floor_p_value` F test of its own
    chi-square at its share ``a_k = n_k nu1 / n_data`` of the degrees of
    freedom; the groups are combined by :func:`combined_p_value`.

    Why not one F test with pooled noise dof (:func:`pooled_noise_dof`):
    each channel divides by its own estimate, so the statistic is a sum of
    scaled F variates, whose upper tail is set by the channel with the
    fewest noise dof. Measured on Monte Carlo draws (one known channel, two
    estimated with 40 and 15 dof), the pooled F gave p < 0.01 in 3.6 % of
    correct fits; the per-channel tests are exact (up to the small coupling
    of the channels through the ``n_free`` shared parameters) whatever the
    ``nu_k``. With every sigma known it is the plain chi-square test.

    Parameters
    ----------
    residuals : ndarray (m, k)
        NaN where missing.
    sigma : ndarray (k,)
        Noise sigma per channel.
    n_free : int
    noise_dof : ndarray (k,), optional
        Degrees of freedom of each channel's sigma (``inf`` or None: known).
    model_sigma : ndarray (k,), optional
        ``b_k``, known (its variance adds to the noise's and lowers the
        weight of the noise estimate's uncertainty).
    whiteness : bool
        Also test that ``r_ki / sqrt(sigma_k^2 + b_k^2)`` are white
        (:func:`whiteness_p_value`), and combine the two p-values by
        Fisher's method (``-2 sum log p`` is chi-square with 4 degrees of
        freedom for two independent tests; R. A. Fisher, Statistical
        Methods for Research Workers, 4th ed., 1932, sec. 21.1;
        ``scipy.stats.combine_pvalues``): a correct fit is still flagged at
        the rate :data:`ACCEPT_P`.
    jac : ndarray (n_data, n_free), optional
        For the whiteness test: the Jacobian of the present residuals
        (row-major: by sample, then channel), whose hat matrix gives the
        correlation the fit itself leaves (:func:`whiteness_p_value`).

    Returns
    -------
    FloorTest
        ``noise_dof`` is the :func:`pooled_noise_dof` of the channels (for
        the report).
    """
    r = np.asarray(residuals, dtype=float)
    k = r.shape[1]
    s2 = np.asarray(sigma, dtype=float) ** 2
    var = s2 + (0.0 if model_sigma is None else np.asarray(model_sigma, dtype=float) ** 2)
    valid = np.isfinite(r)
    n_k = valid.sum(axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        chi2_k = np.nansum(r ** 2 / var[None, :], axis=0)
    nu = np.full(k, math.inf) if noise_dof is None else np.asarray(noise_dof, dtype=float).copy()
    # only the estimated noise's share of the variance is uncertain: its
    # relative variance 2 / nu_k scales with the square of that share
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = np.where(var > 0, s2 / var, 0.0)
    nu = np.where(np.isfinite(nu) & (frac > 0), nu / np.maximum(frac, 1e-300) ** 2, math.inf)
    n_data = int(valid.sum())
    dof = max(n_data - int(n_free), 1)
    a_k = n_k * dof / max(n_data, 1)
    used = n_k > 0
    known, est = used & ~np.isfinite(nu), used & np.isfinite(nu)
    p, w = [], []
    if known.any():
        p.append(chi2_p_value(float(chi2_k[known].sum()), float(a_k[known].sum())))
        w.append(float(a_k[known].sum()))
    for j in np.flatnonzero(est):
        p.append(floor_p_value(float(chi2_k[j]), float(a_k[j]), float(nu[j])))
        w.append(float(a_k[j]))
    chi2_p = combined_p_value(p, w) if p else math.nan
    p_value, white_p = chi2_p, math.nan
    if whiteness:
        with np.errstate(divide="ignore", invalid="ignore"):
            sd = np.sqrt(var)
            z = r / sd[None, :]
            jz = None
            if jac is not None:
                # the Jacobian's rows of the present residuals; a channel of zero sigma drops out of both
                jz = (np.asarray(jac, dtype=float) / np.broadcast_to(sd, r.shape)[valid][:, None])[
                    np.isfinite(z)[valid]]
            white_p = whiteness_p_value(z, jac=jz)
        if math.isfinite(white_p) and math.isfinite(chi2_p):
            # a p of exactly 0 (a chi-square beyond what doubles resolve) stays 0
            p_value = float(stats.combine_pvalues(np.maximum([chi2_p, white_p], 1e-300), method="fisher").pvalue)
    return FloorTest(chi2_sum=float(chi2_k.sum()), dof=dof, noise_dof=pooled_noise_dof(n_k, nu),
                     p_value=p_value, chi2_p=chi2_p, whiteness_p=white_p)


def describe(p_value, dof, noise_dof=math.inf):
    """The test in words for tables and headers: ``"p = 0.42 at 394 dof"``, with
    the noise estimate's dof when the noise was estimated; ``""`` when unknown
    (a result saved before the p-value was recorded)."""
    if p_value is None or not math.isfinite(p_value) or not dof:
        return ""
    out = f"p = {p_value:.2g} at {int(dof)} dof"
    if noise_dof is not None and math.isfinite(noise_dof):
        out += f", noise estimated with {noise_dof:.0f} dof"
    return out
