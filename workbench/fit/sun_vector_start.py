"""The Sun-vector start of method S: the dynamics fitted to the Sun directions
the currents give, before any search on the currents themselves.

Three steps (``docs/design.md``, section 8: direct sunlight fixes the Sun
direction in body axes; the turn about the Sun line is left to the
currents' weaker terms):

1. the Sun direction in body axes per lit raw sample with its covariance
   (:func:`sun_vector_series`, least squares over the lit panel normals of
   :func:`workbench.core.sun_vector.sun_vectors`), the albedo current
   subtracted by iteration;
2. a start for the rates from the constant-rate kinematics of the first few
   estimates (a grid over the rate box, :func:`rate_starts`), then the
   dynamics fitted by least squares to windows of the series that double in
   length up to the whole arc (:func:`fit_sun_series`). A scan rather than a
   DE on this objective: the kinematics of a few minutes need no
   integration, so a fine rate grid costs no model evaluation at all, and
   the doubling windows keep each least-squares step inside its basin;
3. the caller polishes the current model from there.

A fit problem here has ``case``, ``pmap``, ``y_raw``, ``tested``,
``noise_sigma``, ``samples`` (the raw-sample geometry), ``arc`` and
``sample_sun_B(X)`` (model Sun directions (S, m, 3) at the sample times,
counted as model evaluations).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from workbench.core.albedo import albedo_factor
from workbench.core.forward import check_inertia
from workbench.core.frames import euler_from_quaternion, quaternion_from_matrix
from workbench.core.sun_vector import (
    constant_rate_directions,
    rotation_matrices,
    sun_line_family,
    sun_vectors,
    tangent_whitening,
)
from workbench.fit.attitude import full_attitude_box
from workbench.fit.statistics import central_jacobian

#: Rounds of the albedo correction (Sun estimate -> albedo current -> Sun estimate).
ALBEDO_ROUNDS = 3

#: Turns about the Sun line over which the albedo current is averaged (its
#: spread over them enters the panel variance): 30 deg steps.
FAMILY_ANGLES = np.radians(np.arange(0.0, 360.0, 30.0))

#: Length of the first window (s from the first estimate) of the kinematic
#: rate scan; the dynamics fit's windows start at twice this.
WINDOW_S = 120.0

#: Rate grid step: a rate error of half a step turns the Sun by at most half
#: this angle over the first window, inside the basin of the least squares.
GRID_TURN_DEG = 10.0

#: Distinct rate starts carried into the dynamics fit.
N_STARTS = 3

#: Candidates per block of the rate grid (memory).
GRID_BLOCK = 20000

#: Grid points per rate axis at most (sparse sampling: a coarser step).
GRID_MAX_PER_AXIS = 64

#: Least-squares evaluations per window of the dynamics fit.
WINDOW_NFEV = 30

#: Fewest Sun-vector estimates for the fit.
MIN_ESTIMATES = 4

#: A start whose fit has a chi-square below this many times its degrees of
#: freedom (``2 n - n_free``) ends the fit: later starts are not tried. Loose:
#: the albedo spread about the Sun line is not Gaussian, and the current
#: model's polish and noise-floor test decide.
ACCEPT_CHI2_RATIO = 2.0

#: Turns about the Sun line at t0 tried for each rate start (deg): the Sun
#: directions fix the attitude only up to that turn, which the torques then
#: tell apart; a wrong turn can hold the fit in a local minimum.
START_TURNS_DEG = (0.0, 90.0, 180.0, 270.0)

#: Rate starts whose kinematic cost exceeds the best's by more than this
#: many times the window's degrees of freedom are dropped.
START_COST_RATIO = 10.0


@dataclass
class SunSeries:
    """Sun directions in body axes at the raw samples (:func:`sun_vector_series`).

    Attributes
    ----------
    t : ndarray (n,)
        Sample times of the estimates, s.
    index : ndarray of int (n,)
        Their rows among the raw samples.
    sun_B : ndarray (n, 3)
    cov : ndarray (n, 3, 3)
    whiten : ndarray (n, 2, 3)
        :func:`workbench.core.sun_vector.tangent_whitening` of each.
    albedo : float
        The albedo A the correction used (estimated from the unlit panels
        when A is free).
    """

    t: np.ndarray
    index: np.ndarray
    sun_B: np.ndarray
    cov: np.ndarray
    whiten: np.ndarray
    albedo: float

    @property
    def n(self):
        return len(self.t)


def albedo_spread(sun_B, sun_O, normals_B, albedo_model, albedo_terms, angles=FAMILY_ANGLES):
    """Mean and variance (m, k) of the unit-albedo factor phi2 over the
    attitudes the Sun directions allow (:func:`workbench.core.sun_vector.sun_line_family`)."""
    A = sun_line_family(sun_B, sun_O, angles)                       # (a, m, 3, 3)
    nO = np.einsum("amji,kj->akmi", A, np.asarray(normals_B, dtype=float))     # A^T n_B
    phi = albedo_factor(albedo_model, albedo_terms, nO)              # (a, k, m)
    return phi.mean(axis=0).T, phi.var(axis=0).T


def albedo_guess(pmap):
    """The albedo A to start from: fixed value, else the middle of its bounds."""
    if "A" in pmap.free:
        j = pmap.free.index("A")
        return 0.5 * (pmap.lower[j] + pmap.upper[j])
    return float(pmap.fixed.get("A", 0.0))


def sun_vector_series(problem, rounds=ALBEDO_ROUNDS):
    """The Sun direction in body axes per lit raw sample, albedo corrected.

    Each round subtracts the albedo current of the current Sun estimates,
    averaged over the turn about the Sun line (its spread added to the panel
    variance), and re-estimates; with A free, A is re-estimated each round
    from the unlit panels (their current is ``A Imax phi2``, a linear least
    squares in A), clipped to its bounds.
    """
    case, pmap, s = problem.case, problem.pmap, problem.samples
    y = np.where(problem.tested, problem.y_raw, np.nan)
    imax = np.asarray(case.imax_a, dtype=float) * np.ones(y.shape[1])
    sigma = np.asarray(problem.noise_sigma, dtype=float)
    if np.any(~np.isfinite(sigma)):
        # no noise estimate: the spline's upper bound, else 1 % of Imax
        rs = getattr(problem, "resampled", None)
        alt = np.asarray(rs.noise_sigma, dtype=float) if rs is not None else np.full(len(sigma), np.nan)
        sigma = np.where(np.isfinite(sigma), sigma, np.where(np.isfinite(alt), alt, 0.01 * imax))
    normals = np.asarray(case.panels, dtype=float)
    A = albedo_guess(pmap)
    use_albedo = s.albedo_model != "none"
    alb = var = None
    sun_B, cov, valid, lit = sun_vectors(y, normals, imax, sigma, s.illum)
    for _ in range(rounds if use_albedo else 0):
        fill = np.where(valid[:, None], sun_B, s.sun_O)             # anything unit where no estimate
        mean, spread = albedo_spread(fill, s.sun_O, normals, s.albedo_model, s.albedo_terms)
        if "A" in pmap.free:
            dark = valid[:, None] & ~lit & np.isfinite(y) & (mean > 0)
            g = np.where(dark, imax * mean, 0.0)
            wgt = 1.0 / sigma ** 2
            den = float(np.sum(wgt * g * g))
            if den > 0:
                j = pmap.free.index("A")
                A = float(np.clip(np.sum(wgt * g * np.nan_to_num(y)) / den, pmap.lower[j], pmap.upper[j]))
        alb = A * imax * mean
        var = (A * imax) ** 2 * spread
        sun_B, cov, valid, lit = sun_vectors(y, normals, imax, sigma, s.illum, alb, var)
    i = np.flatnonzero(valid)
    whiten = tangent_whitening(sun_B[i], cov[i]) if len(i) else np.zeros((0, 2, 3))
    return SunSeries(t=np.asarray(s.t)[i], index=i, sun_B=sun_B[i], cov=cov[i], whiten=whiten, albedo=A)


def _rate_box(pmap):
    """Lower and upper bounds of (wx, wy, wz), rad/s (a fixed rate: its value)."""
    lo, hi = [], []
    for n in ("wx", "wy", "wz"):
        if n in pmap.free:
            j = pmap.free.index(n)
            lo.append(pmap.lower[j])
            hi.append(pmap.upper[j])
        else:
            v = float(pmap.fixed.get(n, 0.0))
            lo.append(v)
            hi.append(v)
    return np.array(lo), np.array(hi)


def _kinematic_residuals(series, first, omega):
    """Whitened residuals (G, 2 n) of constant rates ``omega`` (G, 3) over the window rows ``first``."""
    s0 = series.sun_B[first[0]]
    pred = constant_rate_directions(s0, omega, series.t[first] - series.t[first[0]])
    r = np.einsum("nij,gnj->gni", series.whiten[first], pred - series.sun_B[first][None])
    return r.reshape(len(omega), -1)


def rate_starts(series, pmap, window_s=WINDOW_S, n_starts=N_STARTS):
    """Constant body rates (n_starts, 3) that best carry the first Sun estimate
    through the first ``window_s`` seconds, best first.

    A grid over the rate box whose step turns the Sun by at most
    :data:`GRID_TURN_DEG` over the window, then each distinct best point
    refined by least squares on the same kinematics. Returns also the rows of
    the window.
    """
    first = np.flatnonzero(series.t <= series.t[0] + window_s)
    if len(first) < 3:
        first = np.arange(min(3, series.n))
    span = float(series.t[first[-1]] - series.t[first[0]])
    lo, hi = _rate_box(pmap)
    step = max(math.radians(GRID_TURN_DEG) / max(span, 1.0), float(np.max(hi - lo)) / GRID_MAX_PER_AXIS)
    # whole steps from the lower bound; one that runs past the upper bound is put on it
    axes = [np.unique(np.minimum(np.arange(a, b + 0.5 * step, step), b)) if b > a else np.array([a])
            for a, b in zip(lo, hi, strict=True)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    cost = np.empty(len(grid))
    for k in range(0, len(grid), GRID_BLOCK):
        r = _kinematic_residuals(series, first, grid[k:k + GRID_BLOCK])
        cost[k:k + GRID_BLOCK] = np.einsum("gi,gi->g", r, r)
    starts: list[np.ndarray] = []
    for g in np.argsort(cost):
        if len(starts) >= 4 * n_starts:
            break
        if all(np.max(np.abs(grid[g] - s)) > 2.5 * step for s in starts):
            starts.append(grid[g])
    refined = []
    for w0 in starts:
        sol = least_squares(lambda w: _kinematic_residuals(series, first, w[None])[0], w0,
                            bounds=(lo - 1e-12, hi + 1e-12), method="trf", max_nfev=50)
        refined.append((float(2 * sol.cost), sol.x))
    refined.sort(key=lambda c: c[0])
    out: list[np.ndarray] = []
    limit = refined[0][0] + START_COST_RATIO * 2 * len(first)
    for c, w in refined:
        if c <= limit and all(np.max(np.abs(w - o)) > step for o in out):
            out.append(w)
    return np.array(out[:n_starts]), first


def start_vector(problem, series, omega_B, turn=0.0):
    """The parameter vector of a start: rates ``omega_B`` at t0 and the t0
    attitude that puts the first Sun estimate, carried back to t0 at those
    rates, on the Sun line, turned by ``turn`` (rad) about it; inertia
    ratios mid-box, A from the series, p 0."""
    pmap = problem.pmap
    rate = float(np.linalg.norm(omega_B))
    s = series.sun_B[0]
    if rate > 0:
        s = rotation_matrices(omega_B / rate, rate * series.t[0]) @ s
    A_BO = sun_line_family(s[None], problem.arc.sun_O[:1], [turn])[0, 0]
    psi, alpha, phi = euler_from_quaternion(quaternion_from_matrix(A_BO))
    x = 0.5 * (pmap.lower + pmap.upper)
    given = {"wx": omega_B[0], "wy": omega_B[1], "wz": omega_B[2], "psi": psi, "alpha": alpha, "phi": phi,
             "A": series.albedo, "p": 0.0}
    for n, v in given.items():
        if n in pmap.free:
            j = pmap.free.index(n)
            x[j] = float(np.clip(v, pmap.lower[j], pmap.upper[j]))
    return x


#: Parameters the Sun directions do not depend on (kept at the start's value).
NOT_IN_SUN = ("A",)


def fit_sun_series(problem, series, cancel=None):
    """The parameter vector whose Sun directions best fit ``series``.

    Rate starts from :func:`rate_starts`, each with the turns
    :data:`START_TURNS_DEG` about the Sun line; each fitted by least squares
    (scipy ``least_squares``, trf, central-difference Jacobian in one batched
    call) to windows from the first estimate doubling in length until the
    whole series; the best by chi-square over the whole series.

    Returns
    -------
    x : ndarray (n_free,)
    chi2 : float
        ``sum |W (s_model - s)|^2`` over the series.
    """
    pmap = problem.pmap
    sub = np.array([j for j, n in enumerate(pmap.free) if n not in NOT_IN_SUN])
    h = 1e-6 * np.maximum(pmap.upper - pmap.lower, 1e-6)[sub]
    omegas, first = rate_starts(series, pmap)
    lo, hi = pmap.lower[sub], pmap.upper[sub]
    if full_attitude_box(pmap):
        # the angles may leave the box (every attitude is in it); the polish wraps them
        angles = [k for k, j in enumerate(sub) if pmap.free[j] in ("psi", "alpha", "phi")]
        lo[angles], hi[angles] = -np.inf, np.inf

    def residuals(rows, base):
        def fun(Xs):
            Xs = np.atleast_2d(Xs)
            X = np.repeat(base[None, :], len(Xs), axis=0)
            X[:, sub] = Xs
            s = problem.sample_sun_B(X)[:, series.index[rows]]           # (S, n, 3)
            r = np.einsum("nij,snj->sni", series.whiten[rows], s - series.sun_B[rows][None])
            r = r.reshape(len(Xs), -1)
            P = pmap.full(X)
            r[~check_inertia(P["lambda"], P["mu"])] = 1e6
            return r
        return fun

    best = None
    starts = [(w0, math.radians(a)) for w0 in omegas for a in START_TURNS_DEG]
    for w0, turn in starts:
        if cancel is not None and cancel.is_set():
            break
        x = start_vector(problem, series, w0, turn)
        end = series.t[first[-1]]
        while True:
            end = 2 * end - series.t[0] if end > series.t[0] else series.t[0] + 2 * WINDOW_S
            rows = np.flatnonzero(series.t <= end)
            fun = residuals(rows, x)
            try:
                sol = least_squares(lambda v, f=fun: f(v)[0], np.clip(x[sub], lo, hi),
                                    jac=lambda v, f=fun: central_jacobian(f, v, h),
                                    bounds=(lo, hi), method="trf", x_scale="jac", max_nfev=WINDOW_NFEV)
                x = x.copy()
                x[sub] = sol.x
            except (ValueError, np.linalg.LinAlgError):
                break
            if len(rows) == series.n:
                break
        r = residuals(np.arange(series.n), x)(x[sub])[0]
        chi2 = float(r @ r)
        if best is None or chi2 < best[1]:
            best = (x, chi2)
        if chi2 <= ACCEPT_CHI2_RATIO * max(2 * series.n - len(sub), 1):
            break
    if best is None:
        return start_vector(problem, series, omegas[0]), math.inf
    return best
