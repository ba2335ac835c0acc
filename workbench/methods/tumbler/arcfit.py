"""A free-tumbler fit on one arc: search, polish and summary (:class:`ArcFit`)."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from workbench.fit.results import jsonable
from workbench.methods.tumbler.model import attitude_from_sun_angles, robust_rho, tumbler_histories
from workbench.methods.tumbler.polish import joint_names, polish_fit, robust_covariance, unpack_joint
from workbench.methods.tumbler.search import search


@dataclass
class ArcFit:
    """A free-tumbler fit on one arc.

    Attributes
    ----------
    names : list of str
        Joint free parameters (nonlinear, then ``imax_<col>``, ``offset_<col>``).
    v : ndarray
        Their values (SI).
    sigma : dict
        1-sigma per joint free parameter.
    values : dict
        Every parameter (nonlinear incl. fixed; per-panel imax and offset).
    t : ndarray (m,)
        Sample times, s from the arc start; ``t0_s`` the start in the session.
    q, omega_B : ndarray (m, 4), (m, 3)
        Attitude (body relative to the Sun frame I) and body rates.
    model, y : ndarray (m, k)
    rms_a : float
        RMS residual over the valid samples, A.
    rms_inliers_a : float
        RMS over the residuals within 3 f_scale.
    """

    names: list
    v: np.ndarray
    sigma: dict
    values: dict
    t: np.ndarray
    t0_s: float
    q: np.ndarray
    omega_B: np.ndarray
    model: np.ndarray
    y: np.ndarray
    columns: list
    rms_a: float
    rms_inliers_a: float
    J: float
    n_points: int
    evaluations: int
    wall_s: float
    stages: list
    correlation: np.ndarray = None

    @property
    def omega_norm_deg_s(self):
        return math.degrees(float(np.linalg.norm(self.omega_B[0])))

    @property
    def residuals(self):
        return self.model - self.y

    def to_json(self):
        return jsonable({
            "t0_s": self.t0_s, "duration_s": float(self.t[-1]),
            "rms_mA": 1e3 * self.rms_a, "rms_inliers_mA": 1e3 * self.rms_inliers_a,
            "omega0_deg_s": [math.degrees(float(w)) for w in self.omega_B[0]],
            "omega_norm_deg_s": self.omega_norm_deg_s,
            "q0": [float(c) for c in self.q[0]],
            "values": {k: float(v) for k, v in self.values.items()},
            "sigma": {k: float(v) for k, v in self.sigma.items()},
            "J": self.J, "n_points": self.n_points, "evaluations": self.evaluations,
            "wall_s": self.wall_s,
            "stages": [s.__dict__ for s in self.stages],
        })


def fit_arc(problem, continuation=True, cancel=None, on_stage=None):
    """Search, polish and summarise one arc (:class:`ArcFit`)."""
    t0 = time.perf_counter()
    s = problem.settings
    x, J, log = search(problem, cancel=cancel, continuation=continuation, on_stage=on_stage)
    v, jac, res = polish_fit(problem, x)
    cov, corr = robust_covariance(jac, res, s.f_scale_a, s.loss, len(v))
    sig = np.sqrt(np.maximum(np.diag(cov), 0.0))
    return arc_fit_at(problem, v, sig, corr, log, time.perf_counter() - t0)


def arc_fit_at(problem, v, sigma, correlation, stages, wall_s):
    """The :class:`ArcFit` of ``problem`` at the joint vector ``v`` (no search).

    The model, the attitude and the residual statistics are evaluated at
    ``v`` (the names of :func:`~workbench.methods.tumbler.polish.joint_names`);
    ``sigma`` (one per entry of ``v``), ``correlation``, the search's
    ``stages`` and ``wall_s`` are reported as given. :func:`fit_arc` ends
    here after its polish; a saved fit is shown again through it
    (:mod:`workbench.methods.restore`).
    """
    s = problem.settings
    v = np.asarray(v, dtype=float)
    names = joint_names(problem)
    X, im, of = unpack_joint(problem, v[None])
    cur, _, _ = problem.model(X, linear=(im, of))
    P = problem.full(X)
    q, w = problem.attitude(P)
    if w is None:   # off-grid samples: rates from the grid
        omega0 = np.stack([P["wx"], P["wy"], P["wz"]], -1)
        qg, wg = tumbler_histories(problem.grid, omega0, attitude_from_sun_angles(P["alpha"], P["phi"]),
                                   P["lambda"], P["mu"])
        w = np.stack([np.interp(problem.t, problem.grid, wg[0, :, j]) for j in range(3)], -1)[None]
    values = {k: float(a[0]) for k, a in P.items()}
    seen = problem.valid.any(axis=0)
    for j, c in enumerate(problem.columns):
        values[f"imax_{c}"] = float(im[0, j]) if seen[j] else math.nan
        values[f"offset_{c}"] = float(of[0, j]) if seen[j] else math.nan
    r = (cur[0] - problem.y)[problem.valid]
    inl = np.abs(r) <= 3 * s.f_scale_a
    return ArcFit(names=names, v=v, sigma={nm: float(x_) for nm, x_ in zip(names, sigma, strict=True)},
                  values=values, t=problem.t, t0_s=problem.t0_s, q=q[0], omega_B=w[0], model=cur[0], y=problem.y,
                  columns=list(problem.columns),
                  rms_a=float(np.sqrt(np.mean(r ** 2))),
                  rms_inliers_a=float(np.sqrt(np.mean(r[inl] ** 2))) if inl.any() else math.nan,
                  J=float(robust_rho(r, s.f_scale_a, s.loss).sum()), n_points=int(r.size),
                  evaluations=problem.evaluations, wall_s=wall_s, stages=stages,
                  correlation=correlation)
