"""Random draws of a campaign: each run's initial state, and the method-G axis-measurement errors.

Both are reproducible from the campaign seed and the run number alone, so a
resumed or extended campaign draws the same runs again.
"""

from __future__ import annotations

import math

import numpy as np


def draw_initial_state(seed, run, max_rate_deg_s=1.0):
    """One run's initial state, reproducible from ``(seed, run)`` alone.

    The published draw (:mod:`workbench.campaign.solar_study`): every component uniform, with
    ``|w| <= max_rate_deg_s``. Components drawn uniformly in the cube
    ``[-wmax, wmax]^3`` and kept when ``|w| <= wmax`` (rejection) are
    uniform in the ball: this reads "each uniform" and "``|w| <= 1``"
    together (per-axis uniform conditioned on the bound). Angles uniform in
    psi, phi in [0, 2 pi) and alpha in [0, pi), as published (not uniform
    over the rotation group: alpha near 0 and pi, where the psi-alpha-phi
    sequence is singular, is drawn as often as any other alpha).

    The generator is seeded with the pair ``(seed, run)`` (numpy
    ``SeedSequence`` entropy), so run k has the same state whatever else
    the campaign does: a resumed campaign gives the same rows.

    Returns
    -------
    dict
        ``wx, wy, wz`` (rad/s), ``psi, alpha, phi`` (rad) and ``de_seed`` (int,
        the fit's DE seed for this run).
    """
    rng = np.random.default_rng([int(seed), int(run)])
    wmax = math.radians(max_rate_deg_s)
    while True:
        w = rng.uniform(-wmax, wmax, 3)
        if w @ w <= wmax * wmax:
            break
    return {"wx": float(w[0]), "wy": float(w[1]), "wz": float(w[2]),
            "psi": float(rng.uniform(0.0, 2 * math.pi)),
            "alpha": float(rng.uniform(0.0, math.pi)),
            "phi": float(rng.uniform(0.0, 2 * math.pi)),
            "de_seed": int(rng.integers(0, 2**31 - 1))}


def perturb_axes(axis_O, sigma_rad, rng):
    """The axis series turned by random rotations with 1-sigma angle ``sigma_rad``.

    Each epoch independently: a rotation about a unit axis ``e``
    perpendicular to the true axis ``a`` (its direction uniform in the plane
    normal to ``a``), by a signed angle ``theta ~ N(0, sigma_rad)``, so
    ``eta = cos(theta) a + sin(theta) (e x a)``. A rotation's component
    about ``a`` itself does not move the axis, so only the perpendicular
    part is drawn: the angle between ``eta`` and ``a`` is then exactly
    ``|theta|``, and with ``sigma_rad`` = 5 deg 99.7 % of the measurements
    are within 15 deg of the truth, the published "3 sigma = 15 deg".

    Parameters
    ----------
    axis_O : ndarray (m, 3)
        Unit axis vectors.
    sigma_rad : float
    rng : numpy.random.Generator

    Returns
    -------
    eta : ndarray (m, 3)
        Unit vectors.
    theta : ndarray (m,)
        The signed angles drawn, rad.
    """
    a = np.asarray(axis_O, dtype=float)
    m = len(a)
    # an orthonormal pair (u, v) normal to each a, then a uniform direction in it
    ref = np.where(np.abs(a[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    u = np.cross(a, ref)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(a, u)
    az = rng.uniform(0.0, 2 * math.pi, m)
    theta = rng.normal(0.0, sigma_rad, m)
    d = np.cos(az)[:, None] * u + np.sin(az)[:, None] * v     # = e x a, unit, normal to a
    eta = np.cos(theta)[:, None] * a + np.sin(theta)[:, None] * d
    return eta / np.linalg.norm(eta, axis=1, keepdims=True), theta


def axis_noise_rms(sigma_rad):
    """RMS of ``|eta - a|`` for :func:`perturb_axes`: ``E|eta - a|^2 = 2 (1 - E cos theta)
    = 2 (1 - exp(-sigma^2 / 2))`` for ``theta ~ N(0, sigma)`` (the characteristic
    function of the normal law)."""
    return math.sqrt(2.0 * (1.0 - math.exp(-0.5 * sigma_rad ** 2)))

