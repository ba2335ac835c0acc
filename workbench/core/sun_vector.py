"""The Sun direction in body axes from the panel currents of one sample.

The current model of :mod:`workbench.core.sensors` (``docs/design.md``,
section 5) is, for a panel with unit normal ``n_k`` lit by the Sun,

    I_k / Imax_k - A phi2_k = f n_k . S_B

linear in ``v = f S_B``. Over the lit panels of one sample (at least three
non-coplanar normals) the weighted least squares of ``v`` and its
covariance follow from the normal equations; ``S_B = v / |v|`` and its
covariance from the linearised normalisation (the tangent-plane
projection). The albedo term depends on the whole attitude, which one
Sun direction fixes only up to a turn about the Sun line: the caller gives
its mean and variance over that turn (:func:`sun_line_family`).

The constant-rate kinematics of a short run of Sun vectors
(:func:`constant_rate_directions`) give a start for the rates: for a body
turning at ``omega_B`` the inertially fixed Sun moves in body axes as
``dS/dt = S x omega_B`` [MC14, ch. 3], i.e. ``S(t) = R(omega_hat,
-|omega| t) S(0)`` while ``omega_B`` stays constant.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from workbench.core.frames import attitude_matrix, quaternion_about_axis

#: A panel counts as lit at the first pass when its current, less the
#: modelled albedo, exceeds this many noise sigmas.
LIT_SIGMA = 3.0

#: Rank test of the lit normals: the smallest singular value of the (n_lit, 3)
#: matrix of unit normals over the largest. Below it the normals are taken
#: as coplanar: the Sun component out of their plane would have a variance
#: at least 1 / 0.1^2 = 100 times the in-plane one.
RANK_TOL = 0.1

#: Re-selections of the lit panels by the estimate (``n_k . S_B > 0``).
SELECT_ROUNDS = 3


def rotation_matrices(axis: ArrayLike, angle: ArrayLike) -> NDArray[np.float64]:
    """Active rotation matrices (..., 3, 3) turning vectors by ``angle`` about unit ``axis``.

    The transpose of :func:`workbench.core.frames.attitude_matrix` of
    :func:`~workbench.core.frames.quaternion_about_axis` (that matrix maps
    components into the turned frame, i.e. turns vectors by ``-angle``).
    """
    return attitude_matrix(quaternion_about_axis(axis, -np.asarray(angle, dtype=float)))


def lit_rank_ok(normals_B: ArrayLike, lit: ArrayLike, tol: float = RANK_TOL) -> NDArray[np.bool_]:
    """(m,) True where the lit normals of a sample span three dimensions.

    ``lit`` (m, k) bool; the test is the ratio of the smallest to the largest
    singular value of the lit unit normals (:data:`RANK_TOL`).
    """
    n = np.asarray(normals_B, dtype=float)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    lit = np.asarray(lit, dtype=bool)
    rows = lit[..., None] * n[None, :, :]                      # (m, k, 3), unlit rows zero
    s = np.linalg.svd(rows, compute_uv=False)                  # (m, 3)
    return (lit.sum(axis=1) >= 3) & (s[:, 2] > tol * np.maximum(s[:, 0], 1e-300))


def sun_vectors(currents: ArrayLike, normals_B: ArrayLike, imax: ArrayLike, sigma: ArrayLike, illum: ArrayLike,
                albedo_a: ArrayLike | None = None, albedo_var: ArrayLike | None = None,
                tol: float = RANK_TOL) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_],
                                                NDArray[np.bool_]]:
    """Sun direction in body axes per sample by least squares over the lit panels.

    Solves ``(I_k - Ialb_k) / Imax_k = n_k . v`` for ``v = f S_B`` over the
    lit panels, weighted by ``Imax_k^2 / (sigma_k^2 + var_k)``; the panels
    are first those whose corrected current exceeds :data:`LIT_SIGMA`
    sigmas, then those with ``n_k . S_B > 0`` by the estimate
    (:data:`SELECT_ROUNDS` times). Covariance of ``v``: ``(N^T W N)^-1``;
    of ``S_B = v / |v|``: ``P cov_v P / |v|^2``, ``P = 1 - S S^T`` (the
    linearised normalisation, rank 2).

    Parameters
    ----------
    currents : ndarray (m, k)
        Raw currents, A (NaN: missing).
    normals_B : ndarray (k, 3)
        Unit panel normals, body axes.
    imax : ndarray (k,)
        Current at normal incidence, A.
    sigma : ndarray (k,)
        Noise sigma of each panel, A.
    illum : ndarray (m,)
        Illuminated fraction; samples below 0.5 give no estimate.
    albedo_a : ndarray (m, k), optional
        Modelled albedo current to subtract, A.
    albedo_var : ndarray (m, k), optional
        Its variance (its spread over the unknown turn about the Sun line), A^2.
    tol : float
        Rank tolerance of the lit normals (:func:`lit_rank_ok`).

    Returns
    -------
    sun_B : ndarray (m, 3)
        Unit Sun directions (NaN where no estimate).
    cov : ndarray (m, 3, 3)
        Their covariance (NaN where no estimate).
    valid : ndarray of bool (m,)
    lit : ndarray of bool (m, k)
        The panels used.
    """
    y_a = np.asarray(currents, dtype=float)
    n = np.asarray(normals_B, dtype=float)
    imax = np.asarray(imax, dtype=float)
    sig = np.asarray(sigma, dtype=float)
    m, k = y_a.shape
    alb = np.zeros((m, k)) if albedo_a is None else np.asarray(albedo_a, dtype=float)
    var = np.zeros((m, k)) if albedo_var is None else np.asarray(albedo_var, dtype=float)
    measured = np.isfinite(y_a)
    y = np.where(measured, (y_a - alb) / imax, 0.0)
    w = np.where(measured, imax ** 2 / (sig ** 2 + var), 0.0)
    sunlit = np.asarray(illum, dtype=float) >= 0.5
    lit = measured & (y * imax > LIT_SIGMA * sig) & sunlit[:, None]
    sun_B = np.full((m, 3), np.nan)
    cov = np.full((m, 3, 3), np.nan)
    valid = np.zeros(m, dtype=bool)
    for _ in range(SELECT_ROUNDS + 1):
        valid = lit_rank_ok(n, lit, tol) & sunlit
        wl = np.where(lit & valid[:, None], w, 0.0)
        M = np.einsum("mk,ki,kj->mij", wl, n, n)
        b = np.einsum("mk,mk,ki->mi", wl, y, n)
        M[~valid] = np.eye(3)
        cov_v = np.linalg.inv(M)
        v = np.einsum("mij,mj->mi", cov_v, b)
        norm = np.linalg.norm(v, axis=1)
        valid &= norm > 0
        s = v / np.where(norm > 0, norm, 1.0)[:, None]
        P = np.eye(3) - s[:, :, None] * s[:, None, :]
        c = P @ cov_v @ P / np.where(norm > 0, norm, 1.0)[:, None, None] ** 2
        sun_B = np.where(valid[:, None], s, np.nan)
        cov = np.where(valid[:, None, None], c, np.nan)
        new = measured & sunlit[:, None] & np.where(valid[:, None], s @ n.T > 0.0, lit)
        if np.array_equal(new, lit):
            break
        lit = new
    return sun_B, cov, valid, lit


def tangent_whitening(sun_B: ArrayLike, cov: ArrayLike) -> NDArray[np.float64]:
    """(m, 2, 3) matrices ``W`` with ``W (s - S_B)`` of unit covariance.

    ``W = L^T E^T``, ``E`` (3, 2) an orthonormal basis of the tangent plane
    at ``S_B`` and ``L L^T`` the inverse of ``E^T cov E``: a difference of
    unit vectors near ``S_B`` is a tangent vector to first order.
    """
    s = np.asarray(sun_B, dtype=float)
    helper = np.where(np.abs(s[:, :1]) < 0.9, np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    e1 = np.cross(s, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(s, e1)
    E = np.stack([e1, e2], axis=-1)                           # (m, 3, 2)
    C2 = np.einsum("mki,mkl,mlj->mij", E, np.asarray(cov, dtype=float), E)
    L = np.linalg.cholesky(np.linalg.inv(C2))
    return np.einsum("mji,mkj->mik", L, E)


def constant_rate_directions(s0_B: ArrayLike, omega_B: ArrayLike, dt: ArrayLike) -> NDArray[np.float64]:
    """Sun directions (G, n, 3) after ``dt`` (n,) s for constant body rates ``omega_B`` (G, 3), rad/s.

    ``S(t) = R(omega_hat, -|omega| t) S(0)`` (``dS/dt = S x omega``, the
    Sun fixed in inertial space; torque-free over a short time).
    """
    w = np.atleast_2d(np.asarray(omega_B, dtype=float))
    rate = np.linalg.norm(w, axis=1)
    axis = w / np.where(rate > 0, rate, 1.0)[:, None]
    axis[rate == 0] = (1.0, 0.0, 0.0)
    ang = -rate[:, None] * np.asarray(dt, dtype=float)[None, :]           # (G, n)
    R = rotation_matrices(np.broadcast_to(axis[:, None, :], ang.shape + (3,)), ang)
    return np.einsum("gnij,j->gni", R, np.asarray(s0_B, dtype=float))


def sun_line_family(sun_B: ArrayLike, sun_O: ArrayLike, angles: ArrayLike) -> NDArray[np.float64]:
    """Attitude matrices ``A_BO`` (n_angles, m, 3, 3) with ``A_BO sun_O = sun_B``.

    The shortest turn taking ``sun_O`` to ``sun_B``, composed with each
    turn ``angles`` about ``sun_O``: every attitude the Sun direction allows
    (``docs/design.md``, section 8). ``sun_B``, ``sun_O`` (m, 3) unit.
    """
    sB = np.asarray(sun_B, dtype=float)
    sO = np.asarray(sun_O, dtype=float)
    ax = np.cross(sO, sB)
    sn = np.linalg.norm(ax, axis=1)
    cs = np.einsum("mi,mi->m", sO, sB)
    # opposite vectors: any axis perpendicular to sun_O
    perp = np.cross(sO, np.where(np.abs(sO[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]]))
    ax = np.where(sn[:, None] > 1e-12, ax, perp)
    ax /= np.linalg.norm(ax, axis=1, keepdims=True)
    A0 = rotation_matrices(ax, np.arctan2(sn, cs))            # (m, 3, 3): v_B = A0 v_O
    ang = np.asarray(angles, dtype=float)
    Rs = rotation_matrices(np.broadcast_to(sO, (len(ang),) + sO.shape), ang[:, None] * np.ones(len(sO)))
    return A0[None] @ Rs
