"""One arc of panel currents and the free-tumbler model: :class:`ArcProblem`.

The problem the search and the polish work on: the nonlinear parameters of
a population (:data:`~workbench.methods.tumbler.settings.NONLINEAR`), the
model currents with the linear parameters solved in closed form for each
candidate (:mod:`workbench.methods.tumbler.model`), and the robust cost.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workbench.core.forward import attitude_at, check_inertia
from workbench.methods.tumbler.model import (
    attitude_from_sun_angles,
    nadir_direction,
    panel_bases,
    robust_rho,
    solve_linear,
    solve_share,
    torque_free_environment,
    tumbler_histories,
    water_fill,
)
from workbench.methods.tumbler.settings import NONLINEAR_ORDER, OFF_VALUES, TumblerSettings


@dataclass
class ArcProblem:
    """One arc of panel currents and the free-tumbler model.

    Attributes
    ----------
    t : ndarray (m,)
        Sample times, s from the arc start (``t0_s`` in the session).
    y : ndarray (m, k)
        Currents, A, NaN where missing (dead panels are NaN throughout).
    normals_B : ndarray (k, 3)
    settings : TumblerSettings
    offsets : ndarray (k,)
        Eclipse zero offsets, A (used when ``settings.offset == "eclipse"``).
    columns : list of str
    t0_s : float
    """

    t: np.ndarray
    y: np.ndarray
    normals_B: np.ndarray
    settings: TumblerSettings
    offsets: np.ndarray
    columns: list
    t0_s: float = 0.0
    evaluations: int = 0

    def __post_init__(self):
        self.valid = np.isfinite(self.y)
        h = float(np.min(np.diff(self.t))) if len(self.t) > 1 else 5.0
        self.h = h
        self.grid = np.arange(int(round(self.t[-1] / h)) + 1) * h
        k = np.rint(self.t / h).astype(int)
        self._on_grid = k if np.all(np.abs(self.t - k * h) < 1e-6) else None

    @property
    def free(self):
        return self.settings.free

    @property
    def lower(self):
        return np.array([self.settings.bounds[n][0] for n in self.free])

    @property
    def upper(self):
        return np.array([self.settings.bounds[n][1] for n in self.free])

    def full(self, X):
        """Dict name -> (S,) of every nonlinear parameter."""
        X = np.atleast_2d(X)
        out = {n: np.full(len(X), float(v)) for n, v in self.settings.fixed.items()}
        for j, n in enumerate(self.free):
            out[n] = X[:, j]
        for n in NONLINEAR_ORDER:
            out.setdefault(n, np.full(len(X), OFF_VALUES.get(n, 0.0)))
        return out

    def head(self, length_s):
        """The same problem on the samples within ``length_s`` of the start."""
        keep = self.t <= length_s + 1e-9
        return ArcProblem(t=self.t[keep], y=self.y[keep], normals_B=self.normals_B,
                          settings=self.settings, offsets=self.offsets, columns=self.columns,
                          t0_s=self.t0_s)

    def attitude(self, P):
        """Attitude and rates (S, m, 4), (S, m, 3) at the sample times."""
        omega0 = np.stack([P["wx"], P["wy"], P["wz"]], -1)
        q0 = attitude_from_sun_angles(P["alpha"], P["phi"])
        q, w = tumbler_histories(self.grid, omega0, q0, P["lambda"], P["mu"])
        self.evaluations += len(omega0)
        if self._on_grid is not None:
            return q[:, self._on_grid], w[:, self._on_grid]
        grid = _Grid(self.grid)
        return attitude_at(grid, q, w, self.t), None

    def fixed_linear(self):
        s = self.settings
        imax = None if isinstance(s.imax, str) else s.imax
        if isinstance(s.offset, str):
            offset = self.offsets if s.offset == "eclipse" else None
        else:
            offset = s.offset
        return imax, offset

    def model(self, X, linear=None):
        """Model currents (S, m, k) and the linear parameters (imax, offset), each (S, k).

        ``linear`` = (imax, offset) arrays (S, k) to use instead of solving.
        """
        P = self.full(X)
        q, _ = self.attitude(P)
        nadir = nadir_direction(P["nadir_theta"], P["nadir_az"])
        basis = panel_bases(q, self.normals_B, P["A"], nadir, self.settings.altitude_m)
        if self.settings.power == "share":
            return self._model_share(basis, linear)
        isat = P["isat"] if self.settings.power == "ceiling" else None
        if linear is None:
            imax, offset = self.fixed_linear()
            im, of = solve_linear(basis, self.y, self.valid, imax, offset, isat,
                                  self.settings.imax_max_a)
        else:
            im, of = linear
        cur = im[:, None, :] * basis + of[:, None, :]
        if isat is not None:
            cur = np.minimum(cur, isat[:, None, None])
        return cur, im, of

    @property
    def load(self):
        """Measured total sun current per sample (A; inf where a channel is missing)."""
        seen = self.valid.any(axis=0)
        off = np.nan_to_num(self.offsets)
        tot = np.sum(np.clip(self.y[:, seen] - off[seen], 0.0, None), axis=1)
        return np.where(np.all(self.valid[:, seen], axis=1), tot, np.inf)

    def _model_share(self, basis, linear, iterations=3):
        """Power-limited panels (:func:`water_fill`): ``max(0, imax b - d) + offset``.

        The load is the measured total. For a given set of panels "on" at
        each sample the model is linear in the vector ``imax`` (where limited,
        ``I_k = imax_k b_k - (sum_on imax_j b_j - load) / n_on``), so the
        panel scales are solved jointly by least squares, the on-sets
        updated from the solution, a few times (:func:`solve_share`).
        """
        load = self.load
        imax, offset = self.fixed_linear()
        of = np.broadcast_to(np.nan_to_num(offset if offset is not None else self.offsets),
                             (basis.shape[0], basis.shape[2]))
        if linear is not None:
            im, of = linear
        elif imax is not None:
            im = np.broadcast_to(imax, of.shape)
        else:
            im = solve_share(basis, self.y - of[0], self.valid, load, self.settings.imax_max_a,
                             iterations)
        light = im[:, None, :] * basis
        d = water_fill(light, load)
        return np.maximum(light - d[..., None], 0.0) + of[:, None, :], im, of

    def objective(self, X):
        """Robust cost of a population (S,) over the valid samples, A^2."""
        X = np.atleast_2d(X)
        cur, _, _ = self.model(X)
        r = np.where(self.valid[None], cur - np.nan_to_num(self.y)[None], 0.0)
        J = robust_rho(r, self.settings.f_scale_a, self.settings.loss).sum(axis=(1, 2))
        P = self.full(X)
        J[~check_inertia(P["lambda"], P["mu"])] = np.inf
        return J


class _Grid:
    """The two attributes of an Arc that :func:`workbench.core.forward.attitude_at` reads."""

    def __init__(self, t):
        self.t = t
        self.env = torque_free_environment(t)
