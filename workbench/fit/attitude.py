"""The three attitude angles among a fit's parameters.

A parameter vector ``x`` holds the free parameters in the order of
``ParameterMap.free``; when ``psi``, ``alpha`` and ``phi`` are all free over
their whole ranges every attitude is inside the box, so a local search may
leave the box in the angles and be mapped back through the quaternion, and
the attitude may be turned about a fixed axis (the Sun line, the antenna
axis) to reach the directions the data cannot fix (``docs/design.md``,
section 8).
"""

from __future__ import annotations

import math

import numpy as np

from workbench.core.frames import (
    euler_from_quaternion,
    quaternion_about_axis,
    quaternion_from_euler,
    quaternion_multiply,
)

ANGLES = ("psi", "alpha", "phi")


def attitude_to_params(pmap, x, q0):
    """Replace the Euler angles of ``x`` by those of ``q0`` (where free)."""
    psi, alpha, phi = euler_from_quaternion(q0)
    x = np.array(x, dtype=float)
    for name, v in zip(ANGLES, (psi, alpha, phi), strict=True):
        if name in pmap.free:
            x[pmap.free.index(name)] = float(v)
    return x


def initial_quaternion(pmap, x):
    """The attitude quaternion at t0 of the parameter vector ``x``."""
    v = pmap.values(x)
    return quaternion_from_euler(v["psi"], v["alpha"], v["phi"])


def full_attitude_box(pmap):
    """True when psi, alpha, phi are all free over their whole ranges.

    Only then is every attitude inside the box, so the polish may leave the
    box in the angles and be mapped back through the quaternion; a box the
    user narrowed (say, to exclude a twin valley) is kept as bounds.
    """
    full = {"psi": 2 * math.pi, "alpha": math.pi, "phi": 2 * math.pi}
    return all(n in pmap.free and
               pmap.upper[pmap.free.index(n)] - pmap.lower[pmap.free.index(n)] >= w - 1e-9
               for n, w in full.items())


def wrap_free(pmap, x):
    """Map the angles back to psi, phi in [0, 2 pi), alpha in [0, pi] (full box),
    else clip them into their bounds."""
    if full_attitude_box(pmap):
        return attitude_to_params(pmap, x, initial_quaternion(pmap, x))
    return np.clip(np.asarray(x, dtype=float), pmap.lower, pmap.upper)


def rotations_about(pmap, x, axis_O, step_deg):
    """Candidates: ``x`` with its t0 attitude turned about the orbital-frame ``axis_O``.

    Returns (n_angles, n_free), one row per multiple of ``step_deg`` in
    [0, 360), the first row ``x`` itself. Only when all three angles are
    free over their whole ranges (else ``x`` alone, (1, n_free)).
    """
    if not full_attitude_box(pmap):
        return np.atleast_2d(x)
    q0 = initial_quaternion(pmap, x)
    angles = np.radians(np.arange(0.0, 360.0, step_deg))
    rots = quaternion_about_axis(np.broadcast_to(axis_O, (len(angles), 3)), angles)
    # turning the body by R about an O-frame axis: R(q') = R_s R(q), q' = q_s * q
    qs = quaternion_multiply(rots, np.broadcast_to(q0, (len(angles), 4)))
    return np.array([attitude_to_params(pmap, x, q) for q in qs])
