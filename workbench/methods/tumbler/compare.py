"""Comparing free-tumbler fits: with each other, with a truth, and with their mirror twins.

Overlapping arcs must agree where they overlap; consecutive arcs of one
session must be compatible with torque-free motion (|H| and the kinetic
energy kept); attitudes relative to I are compared up to the rotation about
the Sun line the data cannot see; and where every panel with data is
perpendicular to one body axis, the reflected motion fits exactly as well
(:func:`mirror_axes`, :func:`mirror_twin`).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import minimize_scalar

from workbench.core.dynamics import angular_momentum, kinetic_energy_ratio
from workbench.core.frames import attitude_matrix
from workbench.methods.tumbler.model import attitude_from_sun_angles, nadir_direction


def rates_at(fit, t_session):
    """Body rates (rad/s) of a fit at session times inside its arc (torque-free model)."""
    tt = np.asarray(t_session, float) - fit.t0_s
    return np.stack([np.interp(tt, fit.t, fit.omega_B[:, j]) for j in range(3)], -1)


def overlap_agreement(fit_a, fit_b):
    """Compare two fits on overlapping arcs at their common sample times.

    Returns a dict: ``common_s`` (overlap length), ``d_omega_norm_deg_s``
    (difference of |w| at the overlap's middle), ``max_rate_diff_deg_s``
    (largest body-rate component difference over the overlap), and
    ``sun_B_diff_deg`` (largest angle between the two fits' Sun directions
    in body axes over the overlap: the attitude both see).
    """
    ta = fit_a.t + fit_a.t0_s
    tb = fit_b.t + fit_b.t0_s
    common = np.intersect1d(np.round(ta, 6), np.round(tb, 6))
    if common.size < 2:
        raise ValueError("the arcs do not overlap")
    ia = np.searchsorted(np.round(ta, 6), common)
    ib = np.searchsorted(np.round(tb, 6), common)
    wa, wb = fit_a.omega_B[ia], fit_b.omega_B[ib]
    sa = attitude_matrix(fit_a.q[ia])[..., :, 1]
    sb = attitude_matrix(fit_b.q[ib])[..., :, 1]
    ang = np.degrees(np.arccos(np.clip(np.sum(sa * sb, -1), -1, 1)))
    mid = len(common) // 2
    return {"common_s": float(common[-1] - common[0]),
            "d_omega_norm_deg_s": math.degrees(float(np.linalg.norm(wa[mid]) - np.linalg.norm(wb[mid]))),
            "max_rate_diff_deg_s": math.degrees(float(np.max(np.abs(wa - wb)))),
            "sun_B_diff_deg": float(np.max(ang))}


def invariants(fit):
    """Torque-free invariants of a fit: |H|/Iz and 2T/Iz in (deg/s)^2-like units.

    ``H = I omega``, ``T = 1/2 omega . I omega`` with ``I / Iz`` from
    lambda and mu (:func:`workbench.core.dynamics.angular_momentum`); and |w|.
    """
    lam, mu = fit.values["lambda"], fit.values["mu"]
    w = fit.omega_B[0]
    h = float(np.linalg.norm(angular_momentum(w, lam, mu)))
    e = float(kinetic_energy_ratio(w, lam, mu))
    return {"H_norm": h, "energy": e, "omega_norm_deg_s": math.degrees(float(np.linalg.norm(w)))}


def torque_free_compatibility(fits):
    """Compare consecutive fits of one session with torque-free motion.

    Torque-free motion keeps |H| and the kinetic energy; for a near-spherical
    1U cube |w| itself is nearly constant. Returns one dict per consecutive
    pair: the gap (s), the change of |w| (deg/s) and the relative change of
    |H| (each fit's own lambda, mu) and its 1-sigma from the fits' rate
    sigmas (first-order, rates only).
    """
    out = []
    for a, b in zip(fits[:-1], fits[1:], strict=True):
        ia, ib = invariants(a), invariants(b)
        sa = math.sqrt(sum(a.sigma.get(n, 0.0) ** 2 for n in ("wx", "wy", "wz")))
        sb = math.sqrt(sum(b.sigma.get(n, 0.0) ** 2 for n in ("wx", "wy", "wz")))
        d = ib["omega_norm_deg_s"] - ia["omega_norm_deg_s"]
        out.append({"t0_a_s": a.t0_s, "t0_b_s": b.t0_s, "gap_s": b.t0_s - a.t0_s,
                    "omega_a_deg_s": ia["omega_norm_deg_s"], "omega_b_deg_s": ib["omega_norm_deg_s"],
                    "d_omega_norm_deg_s": d,
                    "sigma_d_deg_s": math.degrees(math.hypot(sa, sb)),
                    "rel_d_H": (ib["H_norm"] - ia["H_norm"]) / ia["H_norm"]})
    return out


def attitude_error_deg(q_a, q_b):
    """Angle (deg) between two attitudes relative to I, up to a rotation about the Sun line.

    The free tumbler's inertial frame is fixed only up to a rotation about
    ``Y_I`` (the Sun line; psi = 0 at the arc start), so two fits starting
    at different times, or a fit and a simulation's truth, are compared
    after the best such rotation: ``min_theta angle(A_a^T A_b R_Y(theta))``
    (rotation angle from the trace), by a 1-degree scan refined with
    :func:`scipy.optimize.minimize_scalar`.
    """
    a = attitude_matrix(np.asarray(q_a, float))
    b = attitude_matrix(np.asarray(q_b, float))
    m = a.T @ b

    def angle(th):
        c, s = math.cos(th), math.sin(th)
        ry = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
        return math.acos(max(-1.0, min(1.0, (np.trace(m @ ry) - 1.0) / 2.0)))

    grid = np.radians(np.arange(0.0, 360.0, 1.0))
    th0 = grid[int(np.argmin([angle(t) for t in grid]))]
    r = minimize_scalar(angle, bounds=(th0 - 0.02, th0 + 0.02), method="bounded",
                        options={"xatol": 1e-10})
    return math.degrees(min(r.fun, angle(th0)))


def mirror_axes(normals_B):
    """Body axes whose reflection is an exact symmetry of the panel currents.

    When every panel that carries data is perpendicular to a body axis
    ``e`` (BIRDS with the +Y panel dead: all live normals in the XZ plane),
    the currents depend on the Sun direction only through its components
    perpendicular to ``e``, and the reflected motion (Sun component along
    ``e`` negated, ``omega -> -M omega`` with ``M`` the reflection: a
    pseudo-vector; Euler's equations with a diagonal inertia are invariant)
    fits exactly as well. Returns the list of such unit axes (body frame).
    """
    n = np.asarray(normals_B, dtype=float)
    out = []
    for e in np.eye(3):
        if n.size and np.all(np.abs(n @ e) < 1e-12):
            out.append(e)
    return out


def mirror_twin(q, omega_B, axis):
    """The reflected twin (Sun direction in body axes, body rates) of a motion.

    Parameters
    ----------
    q : ndarray (..., 4)
    omega_B : ndarray (..., 3)
    axis : ndarray (3,), a body axis from :func:`mirror_axes`

    Returns
    -------
    sun_B : ndarray (..., 3)
        ``M s_B`` with ``M = I - 2 e e^T``.
    omega_B : ndarray (..., 3)
        ``-M omega``.
    """
    e = np.asarray(axis, dtype=float)
    m = np.eye(3) - 2.0 * np.outer(e, e)
    s_B = attitude_matrix(np.asarray(q, float))[..., :, 1]
    return s_B @ m.T, -(np.asarray(omega_B, float) @ m.T)


def sun_angles(sun_B):
    """``(alpha, phi)`` of a Sun direction in body axes, the inverse of
    :func:`~workbench.methods.tumbler.model.attitude_from_sun_angles`:
    ``s_B = (sin alpha cos phi, cos alpha, sin alpha sin phi)``, so
    ``alpha = acos(s_y)``, ``phi = atan2(s_z, s_x)`` in [0, 2 pi)."""
    s = np.asarray(sun_B, dtype=float)
    return (np.arccos(np.clip(s[..., 1], -1.0, 1.0)),
            np.mod(np.arctan2(s[..., 2], s[..., 0]), 2.0 * math.pi))


def mirror_parameters(values, axis):
    """The nonlinear parameters of the mirror twin of a free-tumbler state (:func:`mirror_twin`).

    Parameters
    ----------
    values : dict
        ``wx wy wz alpha phi`` (SI; the Sun frame's psi = 0) and, when the
        albedo term is on, ``nadir_theta`` and ``nadir_az``; other entries
        (``lambda``, ``mu``, ``A``, ``isat``) are kept.
    axis : ndarray (3,), a body axis from :func:`mirror_axes`

    Returns
    -------
    dict
        The same keys: ``omega -> -M omega``, the Sun angles of ``M s_B``
        (:func:`sun_angles`) and the nadir ``N n_I`` with ``N = A^T M A'``
        (*derived here*: the twin's attitude is ``A'(t) = M A(t) N``, which
        solves the kinematics because ``M [w x] M = -[(M w) x]`` for a
        reflection; ``N`` is a reflection of I that keeps the Sun line, so
        the twin's nadir in body axes is ``M n_B``, as its Sun direction is).
    """
    e = np.asarray(axis, dtype=float)
    m = np.eye(3) - 2.0 * np.outer(e, e)
    out = dict(values)
    w = -(m @ np.array([values["wx"], values["wy"], values["wz"]], dtype=float))
    out["wx"], out["wy"], out["wz"] = (float(c) for c in w)
    a = attitude_matrix(attitude_from_sun_angles(values["alpha"], values["phi"]))
    alpha, phi = sun_angles(m @ a[:, 1])
    out["alpha"], out["phi"] = float(alpha), float(phi)
    if "nadir_theta" in values and "nadir_az" in values:
        a_twin = attitude_matrix(attitude_from_sun_angles(alpha, phi))
        n_I = (a.T @ m @ a_twin) @ nadir_direction(values["nadir_theta"], values["nadir_az"])
        out["nadir_theta"] = float(np.arccos(np.clip(n_I[1], -1.0, 1.0)))
        out["nadir_az"] = float(np.mod(np.arctan2(n_I[2], n_I[0]), 2.0 * math.pi))
    return out


def sun_direction_error_deg(q_a, q_b):
    """Angle between the Sun directions in body axes of two attitudes (deg).

    Equal to :func:`attitude_error_deg` (the attitude up to the rotation
    about the Sun line is the Sun direction in body axes).
    """
    sa = attitude_matrix(np.asarray(q_a, float))[..., :, 1]
    sb = attitude_matrix(np.asarray(q_b, float))[..., :, 1]
    return float(np.degrees(np.arccos(np.clip(np.sum(sa * sb, -1), -1.0, 1.0))))
