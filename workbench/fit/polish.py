"""The local least-squares polish of a DE solution and its finite-difference steps."""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares

from workbench.core.forward import check_inertia
from workbench.fit.attitude import ANGLES, full_attitude_box, wrap_free
from workbench.fit.statistics import central_jacobian


def ls_bounds(pmap):
    """Bounds of the polish: the box, open in the angles when they span their whole range."""
    lo, hi = pmap.lower.copy(), pmap.upper.copy()
    if full_attitude_box(pmap):
        for j, n in enumerate(pmap.free):
            # the angles may leave their box in the polish; wrapped afterwards
            if n in ANGLES:
                lo[j], hi[j] = -np.inf, np.inf
    return lo, hi


def steps(pmap):
    """Finite-difference steps, scaled to each parameter's box."""
    return 1e-6 * np.maximum(pmap.upper - pmap.lower, 1e-6)


def polish(problem, x, on="fit", max_nfev=60):
    """Local least-squares refinement (scipy ``least_squares``, trf).

    The Jacobian is one batched forward-model call (central differences for
    all parameters at once).

    Parameters
    ----------
    problem : object
        A fit problem with ``pmap``, ``fit_on`` and the batched residual
        functions ``raw_residuals`` and ``grid_residuals`` (S, m).
    x : ndarray (n_free,)
    on : {"fit", "raw"}
        Fit what DE fits (``problem.fit_on``) or the raw samples.
    max_nfev : int

    Returns
    -------
    x : ndarray
    jac : ndarray (m, n_free)
        Jacobian of the residuals at ``x``.
    res : ndarray (m,)
    """
    pmap = problem.pmap
    resid = problem.raw_residuals if on == "raw" or problem.fit_on == "raw" else problem.grid_residuals
    h = steps(pmap)
    lo, hi = ls_bounds(pmap)
    x0 = np.clip(np.asarray(x, dtype=float), lo, hi)

    def fun(v):
        return resid(v[None, :])[0]

    def jac(v):
        return central_jacobian(resid, v, h)

    try:
        sol = least_squares(fun, x0, jac=jac, bounds=(lo, hi), method="trf", x_scale="jac",
                            max_nfev=max_nfev, xtol=1e-10, ftol=1e-10, gtol=1e-10)
        xs = sol.x
    except (ValueError, np.linalg.LinAlgError):
        xs = x0
    xs = wrap_free(pmap, xs)
    v = pmap.values(xs)
    if not check_inertia(v["lambda"], v["mu"]):
        # least_squares knows nothing of the triangle inequality: stay physical
        xs = wrap_free(pmap, x0)
    return xs, jac(xs), fun(xs)
