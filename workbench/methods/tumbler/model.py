"""The free-tumbler physics: torque-free motion with the Sun fixed in I, and the panel model.

The model of :mod:`workbench.methods.tumbler` (its package docstring) on
arrays: the torque-free attitude histories, the attitude from the two Sun
angles, the nadir direction, the per-panel current bases, and the closed-form
solves of the linear parameters (variable projection, Golub & Pereyra, SIAM
J. Numer. Anal. 10, 1973) with the power-limited share of the panels.
"""

from __future__ import annotations

import numba
import numpy as np

from workbench.core.albedo import view_factor
from workbench.core.dynamics import Environment, integrate_batch
from workbench.core.frames import attitude_matrix, quaternion_from_euler

#: Sun direction in the inertial frame of the free tumbler.
SUN_I = np.array([0.0, 1.0, 0.0])
#: numba threads for the free-tumbler integrations (see tumbler_histories).
TUMBLER_THREADS = 1


def torque_free_environment(t):
    """A zero :class:`~workbench.core.dynamics.Environment` (no torque, no orbit).

    With ``nu = 0``, ``w_orb = 0``, ``b = 0`` and ``rho = 0`` the equations of
    ``docs/design.md``, section 3, reduce to Euler's torque-free equations and the
    kinematics ``dq/dt = 1/2 q * (0, omega)`` relative to an inertial frame.
    """
    t = np.asarray(t, dtype=float)
    n = len(t)
    z, z3 = np.zeros(n), np.zeros((n, 3))
    return Environment(t=t, nu=z, w_orb=z, b_O=z3, rho=z, vrel_O=z3)


def tumbler_histories(t, omega0_B, q0, lam, mu):
    """Torque-free attitude (body relative to I) and body rates on a uniform grid.

    Parameters
    ----------
    t : ndarray (n,), uniform
    omega0_B : ndarray (S, 3), rad/s
    q0 : ndarray (S, 4)
    lam, mu : ndarray (S,) or float

    Returns
    -------
    q : ndarray (S, n, 4)
    omega_B : ndarray (S, n, 3)
    """
    threads = numba.get_num_threads()
    # small batches (60 candidates x 37 steps): one thread; measured here on
    # the loaded 2-core machine, 2.5 ms with one thread, 35 ms with two (the
    # threads' barrier waits for a core)
    numba.set_num_threads(min(threads, TUMBLER_THREADS))
    try:
        return integrate_batch(torque_free_environment(t), omega0_B, q0, lam, mu, 0.0, 0.0,
                               magnetic=False, aero=False)
    finally:
        numba.set_num_threads(threads)


def attitude_from_sun_angles(alpha, phi):
    """``q = qZ(alpha) qY(phi)``: psi = 0, the rotation about the Sun line fixed.

    The Sun in body axes is then ``s_B = RY(-phi) RZ(-alpha) Y``, i.e. at
    angle ``alpha`` from body ``+Y``.
    """
    alpha = np.asarray(alpha, dtype=float)
    return quaternion_from_euler(np.zeros_like(alpha), alpha, np.asarray(phi, dtype=float))


def nadir_direction(theta, az):
    """Unit nadir direction in I: ``theta`` from the Sun line (``Y_I``), azimuth about it."""
    theta, az = np.asarray(theta, dtype=float), np.asarray(az, dtype=float)
    return np.stack([np.sin(theta) * np.cos(az), np.cos(theta), np.sin(theta) * np.sin(az)], -1)


def panel_bases(q, normals_B, albedo, nadir_I, altitude_m):
    """Per-panel current per unit ``imax``: ``max(0, n . s_B) + A F(h, beta)``.

    Parameters
    ----------
    q : ndarray (S, m, 4)
    normals_B : ndarray (k, 3)
    albedo : ndarray (S,)
    nadir_I : ndarray (S, 3)
    altitude_m : float

    Returns
    -------
    ndarray (S, m, k)
    """
    a = attitude_matrix(q)                      # (S, m, 3, 3), v_B = A v_I
    sun_B = a[..., :, 1]                        # A @ Y_I
    direct = np.clip(np.einsum("smj,kj->smk", sun_B, normals_B), 0.0, None)
    if np.all(albedo == 0):
        return direct
    nad_B = np.einsum("smij,sj->smi", a, nadir_I)
    cos_beta = np.einsum("smj,kj->smk", nad_B, normals_B)
    beta = np.arccos(np.clip(cos_beta, -1.0, 1.0))
    return direct + albedo[:, None, None] * view_factor(altitude_m, beta)


def solve_linear(basis, y, valid, imax=None, offset=None, isat=None, imax_max=0.8):
    """Per-panel ``imax_k`` and ``offset_k`` by least squares (variable projection).

    Minimises ``sum_i (imax_k b_ik + offset_k - y_ik)^2`` per candidate and
    panel over the valid samples, with ``imax_k >= 0``; where ``isat`` is
    given, samples the model puts above the ceiling are left out and the
    solve repeated once (the ceiling replaces them).

    Parameters
    ----------
    basis : ndarray (S, m, k)
    y : ndarray (m, k) or (S, m, k), NaN where missing
    valid : ndarray of bool (m, k) or (S, m, k)
    imax, offset : ndarray (k,) or None
        Fixed values (NaN entries are solved); None: solve all.
    isat : ndarray (S,) or None
    imax_max : float
        Upper bound of a solved ``imax``, A.

    Returns
    -------
    imax, offset : ndarray (S, k)
    """
    S, m, k = basis.shape
    yy = np.where(valid, np.nan_to_num(y), 0.0)
    yy = yy if yy.ndim == 3 else yy[None]
    fix_i = np.full(k, np.nan) if imax is None else np.asarray(imax, dtype=float)
    fix_o = np.full(k, np.nan) if offset is None else np.asarray(offset, dtype=float)
    w = np.broadcast_to(valid if valid.ndim == 3 else valid[None], basis.shape).astype(float)
    for it in range(2 if isat is not None else 1):
        sw = w.sum(1)
        sb = (w * basis).sum(1)
        sbb = (w * basis * basis).sum(1)
        sy = (w * yy).sum(1)
        sby = (w * basis * yy).sum(1)
        # both free: the 2x2 normal equations
        det = sw * sbb - sb * sb
        with np.errstate(invalid="ignore", divide="ignore"):
            i_both = np.where(det > 1e-12, (sw * sby - sb * sy) / det, 0.0)
            o_both = np.where(sw > 0, (sy - i_both * sb) / np.maximum(sw, 1e-300), 0.0)
            # offset fixed: imax alone
            o_f = np.where(np.isfinite(fix_o), fix_o, 0.0)[None]
            i_only = np.where(sbb > 1e-12, (sby - o_f * sb) / np.maximum(sbb, 1e-300), 0.0)
            # imax fixed: offset alone
            i_f = np.where(np.isfinite(fix_i), fix_i, 0.0)[None]
            o_only = np.where(sw > 0, (sy - i_f * sb) / np.maximum(sw, 1e-300), 0.0)
        free_i, free_o = ~np.isfinite(fix_i)[None], ~np.isfinite(fix_o)[None]
        im = np.where(free_i & free_o, i_both, np.where(free_i, i_only, i_f))
        # 0 <= imax <= imax_max: a panel the candidate never lights reads its
        # offset only; the upper bound stops a clipped, over-scaled panel from
        # imitating on/off steps through the ceiling
        neg = (im < 0) | (im > imax_max)
        im = np.where(free_i, np.clip(im, 0.0, imax_max), im)
        of = np.where(free_o & free_i & ~neg, o_both,
                      np.where(free_o, np.where(free_i, (sy - im * sb) / np.maximum(sw, 1e-300), o_only), o_f))
        if isat is not None and it == 0:
            over = im[:, None, :] * basis + of[:, None, :] > isat[:, None, None]
            w = w * ~over
    return im, of


def water_fill(light, total):
    """Common current drop ``d >= 0`` with ``sum_k max(0, light_k - d) = total``.

    The power-limited share of panels in parallel: when the battery is full
    the power system draws only the load ``total``; panels on one bus at a
    common voltage above their maximum-power point each lose the same diode
    current ``d`` from their light current (identical cells; the single-diode
    model, e.g. Patel, "Wind and Solar Power Systems", ch. 8), so the
    brightest panels carry the load and dim ones drop to zero. ``d = 0``
    where the panels' light currents sum to less than ``total`` (not limited).
    Solved exactly by sorting (as the Euclidean projection onto a simplex,
    Duchi et al., ICML 2008).

    Parameters
    ----------
    light : ndarray (S, m, k), A
    total : ndarray (m,), A (inf: not limited)

    Returns
    -------
    ndarray (S, m)
    """
    a = -np.sort(-light, axis=-1)
    cs = np.cumsum(a, axis=-1)
    j = np.arange(1, a.shape[-1] + 1)
    d_j = (cs - total[None, :, None]) / j
    ok = a > d_j
    # the last j where the sorted light exceeds its candidate drop
    last = a.shape[-1] - 1 - np.argmax(ok[..., ::-1], axis=-1)
    d = np.take_along_axis(d_j, last[..., None], axis=-1)[..., 0]
    return np.maximum(d, 0.0)


def robust_rho(r, f_scale, loss):
    """Per-residual cost ``f^2 rho((r/f)^2)`` with scipy ``least_squares``'s rho.

    ``"linear"``: ``r^2``; ``"soft_l1"``: ``2 f^2 (sqrt(1 + (r/f)^2) - 1)``;
    ``"huber"``: ``r^2`` inside ``f``, ``2 f |r| - f^2`` outside. (So the sum
    is twice scipy's ``cost``.)
    """
    z = (r / f_scale) ** 2
    if loss == "linear":
        return r * r
    if loss == "soft_l1":
        return 2.0 * f_scale ** 2 * (np.sqrt(1.0 + z) - 1.0)
    if loss == "huber":
        return f_scale ** 2 * np.where(z <= 1.0, z, 2.0 * np.sqrt(z) - 1.0)
    raise ValueError(f"unknown loss {loss!r}")


def solve_share(basis, y, valid, load, imax_max=0.8, iterations=3):
    """Panel scales ``imax`` (S, k) of the power-limited share model by least squares.

    Parameters
    ----------
    basis : ndarray (S, m, k)
        Current per unit imax of each panel.
    y : ndarray (m, k)
        Measured currents minus the offsets, NaN where missing.
    valid : ndarray of bool (m, k)
    load : ndarray (m,)
        Measured total (inf where unknown: treated as not limited).
    """
    S, m, k = basis.shape
    yc = np.where(valid, np.nan_to_num(y), 0.0)
    im, _ = solve_linear(basis, yc, valid, None, np.zeros(k), None, imax_max)
    eye = np.eye(k)
    finite = np.isfinite(load)
    L = np.where(finite, load, 0.0)
    for _ in range(iterations):
        light = im[:, None, :] * basis
        d = water_fill(light, load)
        lim = (d > 0) & finite[None]
        on = light > d[..., None]
        n_on = np.maximum(on.sum(-1), 1)
        share = (lim / n_on)[..., None] * on                       # (S, m, k): 1/n_on where on & limited
        # G[s, i, kk, j]: coefficient of imax_j in the model of panel kk at sample i
        G = basis[..., None, :] * eye[None, None] - share[..., :, None] * (on * basis)[..., None, :]
        rhs = yc[None] - share * L[None, :, None]
        w = valid[None] & (~lim[..., None] | on)
        N = np.einsum("smkj,smkl,smk->sjl", G, G, w)
        b = np.einsum("smkj,smk,smk->sj", G, rhs, w)
        ridge = 1e-9 * np.maximum(np.trace(N, axis1=1, axis2=2), 1e-12)
        im = np.linalg.solve(N + ridge[:, None, None] * eye, b[..., None])[..., 0]
        im = np.clip(im, 0.0, imax_max)
    return im
