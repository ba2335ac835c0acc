"""Preprocessing of method S (``docs/design.md``, section 5): smoothing splines and the noise estimate.

:func:`smooth_and_resample` fits a cubic smoothing spline to each channel
and evaluates it on a uniform grid common to all channels, only inside the
measured spans, never across long gaps; it also estimates each channel's
white-noise sigma.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, cast

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import CubicSpline
from scipy.linalg import cho_solve_banded, cholesky_banded
from scipy.optimize import minimize_scalar

from workbench.io.csv_table import check_times

if TYPE_CHECKING:
    import pandas as pd

# Fewest samples a segment needs for a smoothing spline with a data-driven
# smoothing level: a natural cubic spline has 2 free "linear" parameters, and
# GCV needs residual degrees of freedom left over (scipy's
# make_smoothing_spline enforces the same minimum of 5).
MIN_SEGMENT_POINTS = 5

# Below this fraction of residual degrees of freedom, (m - df) / m, the chosen
# spline nearly interpolates the samples: the data do not resolve the signal
# and noise cannot be told from signal (see Resampled.resolved).
MIN_RESIDUAL_DOF_FRACTION = 0.2


@dataclass
class Resampled:
    """Smoothed channels on a uniform grid common to all channels.

    Attributes
    ----------
    t_grid : ndarray, shape (n,)
        ``t_start + j * grid_step_s``, s (same time origin as the input).
    values : ndarray, shape (n, k)
        Smoothed values; NaN where a channel has no segment covering the
        grid point.
    mask : ndarray of bool, shape (n, k)
        True where ``values`` is valid.
    noise_sigma : ndarray, shape (k,)
        White-noise standard deviation of each channel's raw samples (the
        given one when ``noise_sigma`` was passed), NaN for a channel with
        no usable segment.
    resolved : ndarray of bool, shape (k,)
        False when the samples do not resolve the signal: the selected
        spline leaves fewer than ``MIN_RESIDUAL_DOF_FRACTION`` of the
        degrees of freedom to the noise (it nearly interpolates). The
        channel's noise sigma then comes from the second-difference
        estimator, which signal curvature inflates: read it as an upper
        bound.
    segments : list of list of (float, float)
        Per channel, the (first, last) sample time of each smoothed segment.
    dropped : list of list of (float, float, int)
        Per channel, segments too short to smooth (fewer than
        ``MIN_SEGMENT_POINTS`` samples): (first, last, n_samples). Their grid
        points are masked out.
    lam : list of list of float
        Per channel and segment, the smoothing parameter lam (s^3) of
        ``sum (y - g)^2 + lam int g''^2 dt``, the convention of
        ``scipy.interpolate.make_smoothing_spline``.
    dof : list of list of float
        Per channel and segment, the effective number of parameters of the
        spline, ``tr(H)``.
    n_samples : ndarray of int, shape (k,)
        Raw samples smoothed per channel.
    noise_dof : ndarray, shape (k,)
        Degrees of freedom of each channel's noise estimate: the spline's
        residual dof ``sum (m - tr H)`` over its segments, or
        :func:`pseudo_residual_dof` of the pseudo-residuals when not
        resolved; ``inf`` for a given sigma, NaN without samples.
    """

    t_grid: np.ndarray
    values: np.ndarray
    mask: np.ndarray
    noise_sigma: np.ndarray
    resolved: np.ndarray
    segments: list[list[tuple[float, float]]] = field(default_factory=list)
    dropped: list[list[tuple[float, float, int]]] = field(default_factory=list)
    lam: list[list[float]] = field(default_factory=list)
    dof: list[list[float]] = field(default_factory=list)
    n_samples: np.ndarray | None = None
    noise_dof: np.ndarray | None = None

    def to_frame(self, columns: Iterable[str] | None = None) -> pd.DataFrame:
        """The grid values as a DataFrame indexed by ``t_grid`` (NaN = no data)."""
        import pandas as pd

        k = self.values.shape[1]
        columns = list(columns) if columns is not None else [f"c{j}" for j in range(k)]
        return pd.DataFrame(self.values, index=pd.Index(self.t_grid, name="t_s"),
                            columns=columns)


# ---------------------------------------------------------------------------
# Smoothing spline (Reinsch algorithm) with its exact hat-matrix trace
# ---------------------------------------------------------------------------

class _SmoothingProblem:
    """Cubic smoothing spline of one segment in the Reinsch form.

    The spline minimises ``sum (y_i - g(x_i))^2 + lam * int g''(x)^2 dx``
    (the convention of ``scipy.interpolate.make_smoothing_spline``). Following
    Green & Silverman, "Nonparametric Regression and Generalized Linear
    Models" (1994), section 2.3: with the tridiagonal matrices Q (m x m-2)
    and R (m-2 x m-2) of the spacings, the second derivatives at the interior
    knots solve ``(R + lam Q^T Q) gamma = Q^T y`` and ``g = y - lam Q gamma``.
    Hence ``I - H = lam Q (R + lam Q^T Q)^-1 Q^T`` and the trace needed by
    GCV is ``tr(I - H) = lam tr(B^-1 Q^T Q)``, which needs only the five
    central bands of ``B^-1``: computed in O(m) by the recursion of
    Hutchinson & de Hoog, Numer. Math. 47 (1985) 99-106.
    """

    def __init__(self, x: NDArray[np.float64], y: NDArray[np.float64]) -> None:
        self.x = x
        self.y = y
        self.m = x.size
        h = np.diff(x)
        a = 1.0 / h[:-1]          # Q[j, j]
        c = 1.0 / h[1:]           # Q[j+2, j]
        b = -a - c                # Q[j+1, j]
        self.abc = (a, b, c)
        n = self.m - 2
        qtq = np.zeros((3, n))    # lower banded storage of Q^T Q
        qtq[0] = a * a + b * b + c * c
        qtq[1, :-1] = b[:-1] * a[1:] + c[:-1] * b[1:]
        qtq[2, :-2] = c[:-2] * a[2:]
        self.qtq = qtq
        r = np.zeros((3, n))
        r[0] = (h[:-1] + h[1:]) / 3.0
        r[1, :-1] = h[1:-1] / 6.0
        self.r = r
        self.qty = a * y[:-2] + b * y[1:-1] + c * y[2:]
        # Natural scale of lam: where the two penalty matrices weigh alike.
        self.lam_scale = float(np.sum(r[0]) / np.sum(qtq[0]))

    def _q_times(self, gamma):
        a, b, c = self.abc
        out = np.zeros(self.m)
        out[:-2] += a * gamma
        out[1:-1] += b * gamma
        out[2:] += c * gamma
        return out

    def fit(self, lam: float) -> tuple[NDArray[np.float64], float, float]:
        """Fitted values g, residual sum of squares and tr(H) for ``lam``."""
        band = self.r + lam * self.qtq
        lower = cholesky_banded(band, lower=True, check_finite=False)
        gamma = cho_solve_banded((lower, True), self.qty, check_finite=False)
        g = self.y - lam * self._q_times(gamma)
        rss = float(np.sum((self.y - g) ** 2))
        trace_residual = lam * _trace_inverse_times_banded(lower, self.qtq)
        return g, rss, self.m - trace_residual


def _trace_inverse_times_banded(lower, c_bands):
    """``tr(B^-1 C)`` for ``B = L L^T`` and C symmetric, both bandwidth 2.

    Only the central bands of ``S = B^-1`` are needed; with ``B = U D U^T``
    (U unit lower) they follow from ``S = D^-1 U^-1 + (I - U^T) S`` swept
    from the last row up (Hutchinson & de Hoog, Numer. Math. 47 (1985)
    99-106), in O(n).

    Parameters
    ----------
    lower : ndarray, shape (3, n)
        Lower banded Cholesky factor (``scipy.linalg.cholesky_banded``).
    c_bands : ndarray, shape (3, n)
        Lower banded storage of C.
    """
    diag = lower[0]
    u1 = np.zeros_like(diag)
    u2 = np.zeros_like(diag)
    u1[:-1] = lower[1, :-1] / diag[:-1]
    u2[:-2] = lower[2, :-2] / diag[:-2]
    s0, s1, s2 = _central_bands_of_inverse(1.0 / diag ** 2, u1, u2)
    return float(np.sum(s0 * c_bands[0]) + 2.0 * np.sum(s1[:-1] * c_bands[1, :-1])
                 + 2.0 * np.sum(s2[:-2] * c_bands[2, :-2]))


@numba.njit(cache=True)
def _central_bands_of_inverse(d_inv, u1, u2):
    """Bands 0, 1, 2 of ``(U D U^T)^-1`` from ``1/D``, ``U[i+1,i]``, ``U[i+2,i]``."""
    n = d_inv.size
    s0 = np.zeros(n + 2)   # S[i, i]
    s1 = np.zeros(n + 2)   # S[i, i+1]
    s2 = np.zeros(n + 2)   # S[i, i+2]
    for i in range(n - 1, -1, -1):
        a1 = u1[i]
        a2 = u2[i]
        # S[i, i+1] = -(U[i+1,i] S[i+1,i+1] + U[i+2,i] S[i+2,i+1])
        v1 = -(a1 * s0[i + 1] + a2 * s1[i + 1])
        # S[i, i+2] = -(U[i+1,i] S[i+1,i+2] + U[i+2,i] S[i+2,i+2])
        v2 = -(a1 * s1[i + 1] + a2 * s0[i + 2])
        s1[i] = v1
        s2[i] = v2
        s0[i] = d_inv[i] - a1 * v1 - a2 * v2
    return s0[:n], s1[:n], s2[:n]


def _select_lam(problem, criterion, sigma=None):
    """Smoothing parameter minimising GCV or the unbiased risk.

    GCV (Craven & Wahba 1979; Wahba 1990, ch. 4):
    ``V = m RSS / tr(I - H)^2``. Unbiased risk with a known noise sigma
    (Mallows' C_L; Wahba 1990, ch. 4): ``U = RSS / m + 2 sigma^2 tr(H) / m``
    (the constant ``-sigma^2`` omitted).
    A coarse scan over log(lam) (the criteria can have several local minima)
    is refined by a bounded Brent search around the best scan point.
    """
    m = problem.m

    def score(log_lam):
        _, rss, df = problem.fit(problem.lam_scale * 10.0 ** log_lam)
        if criterion == "gcv":
            return m * rss / max(m - df, 1e-12) ** 2
        return rss / m + 2.0 * sigma ** 2 * df / m

    grid = np.arange(-5.0, 10.01, 0.5)
    values = [score(g) for g in grid]
    best = int(np.argmin(values))
    lo = grid[max(best - 1, 0)]
    hi = grid[min(best + 1, grid.size - 1)]
    result = minimize_scalar(score, bounds=(lo, hi), method="bounded",
                             options={"xatol": 0.01})
    log_lam = result.x if result.fun <= values[best] else grid[best]
    return problem.lam_scale * 10.0 ** log_lam


def smooth_spline(x: ArrayLike, y: ArrayLike, lam: float | None = None, criterion: str = "gcv",
                  sigma: float | None = None) -> tuple[CubicSpline, NDArray[np.float64], float, float]:
    """Cubic smoothing spline of one series; lam chosen by GCV or unbiased risk.

    Parameters
    ----------
    x : ndarray, shape (m,)
        Strictly increasing abscissae, m >= 5.
    y : ndarray, shape (m,)
    lam : float, optional
        Smoothing parameter (``make_smoothing_spline`` convention); chosen by
        ``criterion`` when None.
    criterion : {"gcv", "ubr"}
        Generalized cross-validation, or unbiased risk (needs ``sigma``).
    sigma : float, optional
        Known noise standard deviation for ``"ubr"``.

    Returns
    -------
    spline : scipy.interpolate.CubicSpline
        The natural cubic spline through the fitted values (the smoothing
        spline is exactly that spline; Green & Silverman 1994, theorem 2.4).
    g : ndarray, shape (m,)
        Fitted values at ``x``.
    lam : float
    df : float
        Effective number of parameters ``tr(H)``.
    """
    problem = _SmoothingProblem(np.asarray(x, float), np.asarray(y, float))
    if lam is None:
        lam = _select_lam(problem, criterion, sigma)
    g, _, df = problem.fit(float(lam))
    return CubicSpline(problem.x, g, bc_type="natural"), g, float(lam), float(df)


def estimate_noise_sigma_differences(t: NDArray[np.float64], y: NDArray[np.float64]) -> float:
    """White-noise sigma from second-order pseudo-residuals.

    Gasser, Sroka & Jennen-Steinmetz, Biometrika 73 (1986) 625-633: the
    pseudo-residual ``e_i = a_i y_{i-1} + b_i y_{i+1} - y_i`` (linear
    interpolation from the neighbours) has variance ``sigma^2 (a^2+b^2+1)``
    for white noise; on uniform spacing ``e`` is half the second difference,
    of variance ``6 sigma^2 / 4``. The scale is a trimmed RMS (see
    :func:`_trimmed_sigma`) rather than ``1.4826 MAD``: on quantised
    telemetry with constant stretches the MAD is zero. Signal curvature
    inflates the estimate, so on coarsely sampled signals read it as an
    upper bound.

    Parameters
    ----------
    t, y : ndarray, shape (m,), m >= 3, NaN-free.

    Returns
    -------
    float
    """
    e = _pseudo_residuals(t, y)
    return _trimmed_sigma(e, e.size) if e.size else math.nan


def pseudo_residual_dof(n: int) -> float:
    """Effective degrees of freedom of the pseudo-residual variance estimate
    (:func:`estimate_noise_sigma_differences`) from ``n`` pseudo-residuals.

    On a uniform grid consecutive pseudo-residuals ``(y_{i-1} - 2 y_i +
    y_{i+1}) / sqrt 6`` are correlated, ``rho_1 = -2/3``, ``rho_2 = 1/6``, so
    the variance of their mean square is ``2 sigma^4 (1 + 2 (rho_1^2 +
    rho_2^2)) / n`` and ``nu = n / (1 + 2 (4/9 + 1/36)) = 18 n / 35``
    (*derived here*).
    """
    return max(18.0 * float(n) / 35.0, 1.0)


def _pseudo_residuals(t, y):
    """Gasser et al. (1986) pseudo-residuals scaled to the noise variance."""
    t = np.asarray(t, float)
    y = np.asarray(y, float)
    if t.size < 3:
        return np.zeros(0)
    span = t[2:] - t[:-2]
    a = (t[2:] - t[1:-1]) / span
    b = (t[1:-1] - t[:-2]) / span
    return (a * y[:-2] + b * y[2:] - y[1:-1]) / np.sqrt(a * a + b * b + 1.0)


def _trimmed_sigma(residuals, dof_residual):
    """Noise sigma from residuals with ``dof_residual`` degrees of freedom.

    For a linear smoother ``sigma^2 = RSS / tr(I - H)`` (Green & Silverman
    1994, section 3.4; Wahba 1990, ch. 4). Made robust to a few outlying
    samples: residuals beyond 4.5 sigma (times the mean residual shrink
    ``sqrt(dof / n)``) are left out, with the dof scaled by the kept
    fraction, and sigma is recomputed until the kept set settles. For
    Gaussian noise only 7e-6 of the samples are cut. The start is the plain
    RSS estimate, not a MAD: quantised telemetry with long constant
    stretches has a MAD of zero.
    """
    r = np.asarray(residuals, float)
    shrink = math.sqrt(dof_residual / r.size)
    keep = np.ones(r.size, bool)
    sigma = math.sqrt(np.sum(r ** 2) / dof_residual)
    for _ in range(10):
        new_keep = np.abs(r) <= 4.5 * sigma * shrink
        if np.array_equal(new_keep, keep) or not new_keep.any():
            break
        keep = new_keep
        sigma = math.sqrt(np.sum(r[keep] ** 2) / (dof_residual * keep.sum() / r.size))
    return float(sigma)


def _split_segments(t, max_gap_s, break_times=()):
    """Index ranges [start, stop) of runs whose steps are all <= max_gap_s
    and that contain none of ``break_times`` between two samples."""
    gaps = np.diff(t) > max_gap_s
    for b in np.asarray(break_times, dtype=float).ravel():
        gaps |= (t[:-1] < b) & (t[1:] >= b)
    breaks = np.flatnonzero(gaps) + 1
    edges = np.concatenate([[0], breaks, [t.size]])
    return list(zip(edges[:-1].tolist(), edges[1:].tolist(), strict=True))


def smooth_and_resample(t_s: ArrayLike, currents: ArrayLike, grid_step_s: float = 10.0, max_gap_s: float = 300.0,
                        smoothing: str | float | None = None, noise_sigma: float | ArrayLike | None = None, *,
                        t_start: float | None = None, t_end: float | None = None,
                        break_times: ArrayLike = ()) -> Resampled:
    """Smooth each channel with a cubic smoothing spline and resample it.

    ``docs/design.md``, section 5, "Preprocessing". Per channel (NaN samples removed):

    1. split at gaps longer than ``max_gap_s`` between consecutive samples;
    2. fit a cubic smoothing spline to each segment with at least
       ``MIN_SEGMENT_POINTS`` (5) samples (shorter segments are dropped and
       listed in ``Resampled.dropped``: too few samples to tell noise from
       signal, and a linear join of 2-4 noisy samples would put unsmoothed
       noise on many correlated grid points);
    3. evaluate it on the common grid ``t_start + j * grid_step_s`` only at
       points inside the segment's measured span, so nothing is extrapolated
       and no gap longer than ``max_gap_s`` is bridged.

    The smoothing level is chosen per segment by generalized cross-validation
    (GCV; Craven & Wahba, Numer. Math. 31 (1979) 377-403), which needs no
    noise level and tracks the signal's own smoothness; when ``noise_sigma``
    is given the unbiased-risk criterion (Mallows' C_L; Wahba 1990, ch. 4)
    uses it instead. Why ``make_smoothing_spline``-type splines (knots at
    every sample, penalised curvature) rather than ``UnivariateSpline`` with
    ``s = m sigma^2``: the latter needs sigma before smoothing, and sigma is
    what we want to estimate; FITPACK's knot placement is also not a linear
    smoother, so its residual dof (needed for an unbiased sigma) are unknown.
    Here the hat-matrix trace is exact (see :class:`_SmoothingProblem`).

    The noise sigma of a channel is ``sqrt(RSS / (m - tr H))`` pooled over its
    segments (with outlying residuals trimmed). When the chosen spline
    nearly interpolates (residual dof below ``MIN_RESIDUAL_DOF_FRACTION`` of
    the samples), the samples do not resolve the signal; ``resolved`` is then
    False and sigma comes from :func:`estimate_noise_sigma_differences`.

    Parameters
    ----------
    t_s : array_like, shape (m,)
        Strictly increasing sample times, s.
    currents : array_like, shape (m, k) or (m,)
        Samples; NaN = missing.
    grid_step_s : float
        Grid step, s.
    max_gap_s : float
        Longest gap (between consecutive valid samples of a channel) that a
        spline may bridge, s.
    smoothing : None, "gcv", "ubr" or float
        None: GCV, or unbiased risk when ``noise_sigma`` is given. A float
        fixes the smoothing parameter lam of
        ``sum (y - g)^2 + lam int g''^2 dt`` (in s^3 with y in A, t in s).
    noise_sigma : float or array_like (k,), optional
        Known noise sigma per channel (A); returned unchanged.
    t_start, t_end : float, optional
        Grid origin and end (s); default the first and last valid sample.
    break_times : array_like, optional
        Times (s) where the signal jumps (shadow entry and exit): no spline
        crosses them, as none crosses a long gap, so the smoothing does not
        ring at the jump.

    Returns
    -------
    Resampled
    """
    t_s = check_times(t_s)
    y_all = np.asarray(currents, dtype=float)
    if y_all.ndim == 1:
        y_all = y_all[:, None]
    if y_all.shape[0] != t_s.size:
        raise ValueError(f"currents has {y_all.shape[0]} rows, t_s has {t_s.size}")
    if not grid_step_s > 0 or not max_gap_s > 0:
        raise ValueError("grid_step_s and max_gap_s must be positive")
    k = y_all.shape[1]
    given_sigma = None
    if noise_sigma is not None:
        given_sigma = np.broadcast_to(np.asarray(noise_sigma, float), (k,)).copy()
    criterion = _smoothing_criterion(smoothing, given_sigma)
    valid = np.isfinite(y_all)
    t_grid = _common_grid(t_s, valid, grid_step_s, t_start, t_end)
    values = np.full((t_grid.size, k), np.nan)
    channels = []
    for ch in range(k):
        sigma = None if given_sigma is None else float(given_sigma[ch])
        # values[:, ch] is a view: the channel's spline values are written into it
        channels.append(_smooth_channel(t_s[valid[:, ch]], y_all[valid[:, ch], ch], t_grid, values[:, ch],
                                        max_gap_s, break_times, smoothing, criterion, sigma))
    sigma_out = np.full(k, np.nan)
    dof_out = np.full(k, np.nan)
    for ch, c in enumerate(channels):
        if given_sigma is not None:
            sigma_out[ch], dof_out[ch] = given_sigma[ch], math.inf
        elif c.n_samples:
            sigma_out[ch], dof_out[ch] = c.noise_sigma, c.noise_dof
    mask = np.isfinite(values)
    return Resampled(t_grid=t_grid, values=values, mask=mask, noise_sigma=sigma_out,
                     resolved=np.array([c.resolved for c in channels], dtype=bool),
                     segments=[c.segments for c in channels], dropped=[c.dropped for c in channels],
                     lam=[c.lam for c in channels], dof=[c.dof for c in channels],
                     n_samples=np.array([c.n_samples for c in channels], dtype=int), noise_dof=dof_out)


def _smoothing_criterion(smoothing, given_sigma):
    """How lam is chosen: ``"gcv"``, ``"ubr"``, or None when ``smoothing`` fixes it (a number)."""
    if isinstance(smoothing, str):
        if smoothing not in ("gcv", "ubr"):
            raise ValueError(f"smoothing must be None, 'gcv', 'ubr' or a number, "
                             f"not {smoothing!r}")
        if smoothing == "ubr" and given_sigma is None:
            raise ValueError("smoothing='ubr' needs noise_sigma")
        return smoothing
    if smoothing is None:
        return "gcv" if given_sigma is None else "ubr"
    if not float(smoothing) >= 0:
        raise ValueError("a fixed smoothing parameter must be >= 0")
    return None


def _common_grid(t_s, valid, grid_step_s, t_start, t_end):
    """``t_start + j * grid_step_s`` up to ``t_end``; by default from the first to the last valid sample."""
    any_valid = np.flatnonzero(valid.any(axis=1))
    first = t_s[any_valid[0]] if any_valid.size else t_s[0]
    last = t_s[any_valid[-1]] if any_valid.size else t_s[-1]
    t0 = first if t_start is None else float(t_start)
    t1 = last if t_end is None else float(t_end)
    n = int(math.floor((t1 - t0) / grid_step_s + 1e-9)) + 1 if t1 >= t0 else 0
    return t0 + grid_step_s * np.arange(n)


@dataclass
class _SmoothedChannel:
    """One channel's share of :class:`Resampled` (see there)."""

    segments: list[tuple[float, float]]
    dropped: list[tuple[float, float, int]]
    lam: list[float]
    dof: list[float]
    n_samples: int
    resolved: bool
    #: from the residuals; NaN without samples or when the channel's sigma was given
    noise_sigma: float
    #: degrees of freedom of ``noise_sigma`` (NaN with it)
    noise_dof: float = math.nan


def _smooth_channel(t, y, t_grid, out, max_gap_s, break_times, smoothing, criterion, sigma):
    """Smooth one channel's valid samples ``(t, y)`` segment by segment into ``out`` (its grid column).

    ``sigma``: the channel's given noise sigma, or None. Returns a :class:`_SmoothedChannel`.
    """
    # Float round-off of t0 + j*step must not push a point that is on a
    # segment end off it; 1 us of "extrapolation" is immaterial.
    tol = 1e-6
    segments, dropped, lams, dofs = [], [], [], []
    residuals, pseudo, dof_res, n_used = [], [], 0.0, 0
    for start, stop in _split_segments(t, max_gap_s, break_times):
        ts, ys = t[start:stop], y[start:stop]
        if ts.size < MIN_SEGMENT_POINTS:
            dropped.append((float(ts[0]), float(ts[-1]), int(ts.size)))
            continue
        lam = float(cast(float, smoothing)) if criterion is None else None   # no criterion: a number
        spline, g, lam, df = smooth_spline(ts, ys, lam=lam, criterion=criterion or "gcv", sigma=sigma)
        inside = (t_grid >= ts[0] - tol) & (t_grid <= ts[-1] + tol)
        out[inside] = spline(np.clip(t_grid[inside], ts[0], ts[-1]))
        segments.append((float(ts[0]), float(ts[-1])))
        lams.append(lam)
        dofs.append(df)
        residuals.append(ys - g)
        pseudo.append(_pseudo_residuals(ts, ys))
        dof_res += ys.size - df
        n_used += ys.size
    resolved = bool(n_used) and bool(dof_res >= MIN_RESIDUAL_DOF_FRACTION * n_used)
    noise = noise_dof = math.nan
    if n_used and sigma is None:        # a given sigma is returned unchanged
        if resolved:
            noise, noise_dof = _trimmed_sigma(np.concatenate(residuals), dof_res), float(dof_res)
        else:
            # Pseudo-residuals per segment, so that none spans a gap.
            e = np.concatenate(pseudo)
            noise, noise_dof = _trimmed_sigma(e, e.size), pseudo_residual_dof(e.size)
    return _SmoothedChannel(segments=segments, dropped=dropped, lam=lams, dof=dofs, n_samples=n_used,
                            resolved=resolved, noise_sigma=noise, noise_dof=noise_dof)
