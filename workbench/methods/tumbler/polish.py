"""The joint polish of one arc and its covariance.

After the search, every free parameter (the nonlinear ones and the solved
per-panel ``imax`` and ``offset``) is fitted jointly with a robust loss
(scipy ``least_squares``, soft-L1 or Huber) against the outliers of the
data; the covariance comes from the Jacobian with the loss's IRLS weights.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import least_squares

from workbench.core.forward import check_inertia
from workbench.fit.statistics import central_jacobian, covariance
from workbench.methods.tumbler.model import robust_rho


def pack_joint(problem, x, imax, offset):
    """Joint vector: nonlinear free, then the solved imax / offset of the panels with data."""
    fi, fo = problem.fixed_linear()
    seen = problem.valid.any(axis=0)
    parts = [np.asarray(x, float)]
    if fi is None:
        parts.append(imax[seen])
    if fo is None:
        parts.append(offset[seen])
    return np.concatenate(parts)


def unpack_joint(problem, v):
    """(X (S, n), imax (S, k), offset (S, k)) from joint vectors (S, n + ...).

    Panels without data get imax 0 and their eclipse offset.
    """
    v = np.atleast_2d(v)
    n, k = len(problem.free), problem.y.shape[1]
    seen = problem.valid.any(axis=0)
    ks = int(seen.sum())
    fi, fo = problem.fixed_linear()
    X = v[:, :n]
    j = n
    if fi is None:
        im = np.zeros((len(v), k))
        im[:, seen] = v[:, j:j + ks]
        j += ks
    else:
        im = np.broadcast_to(fi, (len(v), k))
    if fo is None:
        of = np.broadcast_to(np.nan_to_num(problem.offsets), (len(v), k)).copy()
        of[:, seen] = v[:, j:j + ks]
    else:
        of = np.broadcast_to(fo, (len(v), k))
    return X, im, of


def joint_names(problem):
    """Names of the joint free parameters: the nonlinear ones, then ``imax_<col>`` and
    ``offset_<col>`` of the panels with data (those solved, not fixed)."""
    fi, fo = problem.fixed_linear()
    seen = problem.valid.any(axis=0)
    cols = [c for c, ok in zip(problem.columns, seen, strict=True) if ok]
    names = list(problem.free)
    if fi is None:
        names += [f"imax_{c}" for c in cols]
    if fo is None:
        names += [f"offset_{c}" for c in cols]
    return names


def joint_residuals(problem, V):
    """Residuals (S, n_valid) of joint vectors."""
    X, im, of = unpack_joint(problem, V)
    cur, _, _ = problem.model(X, linear=(im, of))
    return (cur - np.nan_to_num(problem.y)[None])[:, problem.valid]


def polish_fit(problem, x, max_nfev=100):
    """Joint robust least squares from DE's ``x`` (scipy ``least_squares``, trf).

    Returns the joint vector, its Jacobian and the residuals.
    """
    _, im, of = problem.model(np.asarray(x)[None])
    v0 = pack_joint(problem, x, im[0], of[0])
    n = len(problem.free)
    lo = np.concatenate([problem.lower, np.full(len(v0) - n, -np.inf)])
    hi = np.concatenate([problem.upper, np.full(len(v0) - n, np.inf)])
    fi, _ = problem.fixed_linear()
    s = problem.settings
    ks = int(problem.valid.any(axis=0).sum())
    if fi is None:
        lo[n:n + ks] = 0.0
        hi[n:n + ks] = s.imax_max_a
    # phi wraps: free of its box in the polish, mapped back afterwards
    if "phi" in problem.free:
        j = problem.free.index("phi")
        lo[j], hi[j] = -np.inf, np.inf
    v0 = np.clip(v0, lo, hi)
    width = np.concatenate([problem.upper - problem.lower, np.full(len(v0) - n, 0.5)])
    h = 1e-6 * np.maximum(width, 1e-6)

    def fun(v):
        return joint_residuals(problem, v[None])[0]

    def jac(v):
        return central_jacobian(lambda V: joint_residuals(problem, V), v, h)

    s = problem.settings
    try:
        sol = least_squares(fun, v0, jac=jac, bounds=(lo, hi), method="trf", loss=s.loss,
                            f_scale=s.f_scale_a, x_scale="jac", max_nfev=max_nfev,
                            xtol=1e-10, ftol=1e-10, gtol=1e-10)
        v = sol.x
        if robust_rho(fun(v), s.f_scale_a, s.loss).sum() > robust_rho(fun(v0), s.f_scale_a, s.loss).sum():
            v = v0
    except (ValueError, np.linalg.LinAlgError):
        v = v0
    if "phi" in problem.free:
        j = problem.free.index("phi")
        v[j] = v[j] % (2 * math.pi)
    P = problem.full(v[None, :n])
    if not check_inertia(P["lambda"], P["mu"])[0]:
        v = v0
    return v, jac(v), fun(v)


def robust_covariance(jac, res, f_scale, loss, n_free):
    """Covariance of a robust fit: IRLS weights, then ``s^2 (J^T W J)^-1``.

    The weights ``rho'((r/f)^2)`` are those scipy applies internally
    (``least_squares`` documentation); ``s^2`` is the weighted residual
    variance. A sandwich-free approximation, adequate for the sigma of a
    fit where most residuals are inside ``f``.
    """
    z = (res / f_scale) ** 2
    if loss == "soft_l1":
        wt = 1.0 / np.sqrt(1.0 + z)
    elif loss == "huber":
        wt = np.where(z <= 1, 1.0, 1.0 / np.sqrt(np.maximum(z, 1e-300)))
    else:
        wt = np.ones_like(res)
    sw = np.sqrt(wt)
    return covariance(jac * sw[:, None], res * sw, n_free)
