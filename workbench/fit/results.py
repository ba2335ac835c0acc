"""The result of a fit and its JSON: the fields every method has, the
parameter table and plain-JSON values."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from workbench import __version__
from workbench.core.frames import (
    euler_from_quaternion,
    inertial_attitude,
    orbital_body_rate,
    quaternion_continuous,
    quaternion_distance,
)
from workbench.core.orbit import utc_iso
from workbench.core.parameters import PARAMETERS
from workbench.fit.noise_floor import ACCEPT_P
from workbench.io.case import case_to_dict


def parameters_document(parameters, values, sigma):
    """The ``parameters`` table of the result JSON (``docs/formats.md``).

    Each parameter of the case: its value (SI), unit, and ``fixed = true`` or
    its 1-sigma (NaN where ``sigma`` has none).
    """
    doc = {}
    for n, p in parameters.items():
        e = {"value": float(values[n]), "unit": PARAMETERS[n].si_unit}
        if p.fixed:
            e["fixed"] = True
        else:
            e["sigma"] = float(sigma.get(n, math.nan))
        doc[n] = e
    return doc


def jsonable(obj):
    """Plain-JSON copy: numpy scalars to Python, non-finite floats to None."""
    if isinstance(obj, dict):
        return {k: jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, (np.floating, np.integer)):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def attitude_history_csv(result):
    """The attitude history CSV of a result (any method): its ``history_frame()``
    as CSV text, one row per model time, no index column.

    The one writer of this file: the app's *Attitude history CSV* download
    and ``workbench reconstruct --history``.
    """
    return result.history_frame().to_csv(index=False)


def insert_after(doc, key, items):
    """A copy of the dict ``doc`` with ``items`` placed right after ``key``."""
    out = {}
    for k, v in doc.items():
        out[k] = v
        if k == key:
            out.update(items)
    return out


@dataclass(kw_only=True)
class FitResult:
    """What every reconstruction of methods S and G returns; each method adds its own fields.

    Attributes
    ----------
    case : workbench.io.case.Case
        The case as fitted (dead parameters fixed).
    names : list of str
        The free parameters, in the order of ``x``.
    x : ndarray (n_free,)
    values, sigma : dict
        Every parameter's value, and each free one's 1-sigma, SI.
    correlation : ndarray (n_free, n_free)
    J : float
        The objective at the solution over its ``n_points`` data.
    n_points : int
    sigma_fit : float
        Residual standard deviation, ``sqrt(J / (m - n_free))``.
    chi2 : float
        The noise-floor statistic (reduced chi-square or its analogue).
    floor_reached : bool
        ``floor_p`` at least :data:`~workbench.fit.noise_floor.ACCEPT_P`.
    floor_p : float
        p-value of the noise-floor test (:mod:`workbench.fit.noise_floor`);
        NaN when unknown (a result saved without it).
    floor_dof : int
        Its degrees of freedom ``n_data - n_free`` (0 when unknown).
    floor_noise_dof : float
        Degrees of freedom of the noise estimate (``inf``: known noise).
    generations, evaluations : int
        DE generations over all runs; model evaluations.
    wall_s : float
    history : list of (generation, best J)
    minima : list of workbench.fit.search.Minimum
        The distinct minima found, best first.
    t, q, omega_B : ndarray
        The fitted motion on the model grid: times (s), quaternions (n, 4),
        body rates (n, 3) rad/s.
    cancelled : bool
    message : str
        One line: the verdict and any ambiguity to know about.
    problem : object
        The problem fitted.
    ambiguities : dict or None
        The solutions the data cannot tell apart from this one
        (:func:`workbench.fit.ambiguity.ambiguity_report`); None when not evaluated.
    """

    case: object
    names: list
    x: np.ndarray
    values: dict
    sigma: dict
    correlation: np.ndarray
    J: float
    n_points: int
    sigma_fit: float
    chi2: float
    floor_reached: bool
    generations: int
    evaluations: int
    wall_s: float
    history: list
    minima: list
    t: np.ndarray
    q: np.ndarray
    omega_B: np.ndarray
    cancelled: bool = False
    message: str = ""
    problem: object = None
    floor_p: float = math.nan
    floor_dof: int = 0
    floor_noise_dof: float = math.inf
    ambiguities: dict | None = None

    @property
    def q0(self):
        return self.q[0]

    @property
    def euler(self):
        return tuple(float(a) for a in euler_from_quaternion(self.q[0]))

    def _document(self):
        """The result JSON fields every method has, in the order of ``docs/formats.md``
        (plain Python values; :func:`jsonable` is applied by ``to_json``)."""
        psi, alpha, phi = self.euler
        w0 = self.omega_B[0]
        return {
            "parameters": parameters_document(self.case.parameters, self.values, self.sigma),
            "euler_deg": {"psi": math.degrees(psi), "alpha": math.degrees(alpha),
                          "phi": math.degrees(phi)},
            "q0": [float(v) for v in self.q[0]],
            "omega0_deg_s": [math.degrees(float(v)) for v in w0],
            "omega_norm_deg_s": math.degrees(float(np.linalg.norm(w0))),
            "J": self.J, "n_points": self.n_points, "sigma_fit": self.sigma_fit,
            "generations": self.generations, "evaluations": self.evaluations,
            "wall_s": self.wall_s,
            "history": [[int(g), float(j)] for g, j in self.history],
            "chi2_reduced": self.chi2, "noise_floor_reached": self.floor_reached,
            "noise_floor_p": self.floor_p, "noise_floor_dof": self.floor_dof or None,
            "noise_floor_noise_dof": self.floor_noise_dof, "noise_floor_level": ACCEPT_P,
            "message": self.message, "cancelled": self.cancelled,
            "free": list(self.names),
            "correlation": [[float(c) for c in row] for row in self.correlation],
            "minima": [{"J": m.J_raw, "chi2_reduced": m.chi2, "noise_floor_p": m.p, "source": m.source,
                        "angle_from_best_deg": math.degrees(float(quaternion_distance(self.q[0], m.q0))),
                        "values": {n: float(v) for n, v in zip(self.names, m.x, strict=True)}}
                       for m in self.minima[1:]],
            "ambiguities": self.ambiguities,
            "attitude_history": self._history_document(),
            "workbench_version": __version__,
            "seed": self.case.de.seed,
            "case": case_to_dict(self.case),
        }

    def inertial_history(self):
        """The attitude history with UTC time tags and relative to GCRS, through the
        orbit of the fit (``self.problem.arc``); None without the problem.

        Returns
        -------
        dict or None
            ``utc`` (ISO 8601 tags of ``arc.epoch + t``), ``q_BI`` (n, 4)
            (body relative to GCRS, ``A_BI = A_BO A_OI``, signs continuous), ``omega_BI_B``
            (n, 3) and ``omega_BO_B`` (n, 3) rad/s (body axes, relative to
            GCRS and to the orbital frame).

        Notes
        -----
        The state of the dynamics is the absolute rate (``docs/design.md``,
        section 3), so ``omega_BI_B`` is ``omega_B``; the orbital frame turns
        at ``(0, 0, w_orb)`` in its own axes, the rate the model's kinematics
        use, and ``omega_BO_B = omega_BI_B - A_BO (0, 0, w_orb)``.
        """
        arc = getattr(self.problem, "arc", None)
        if arc is None or len(arc.t) != len(self.t) or not np.allclose(arc.t, self.t):
            return None
        omega_OI_O = np.zeros((len(self.t), 3))
        omega_OI_O[:, 2] = arc.env.w_orb
        # sign-continuous, as the orbital-frame history is: an AEM reader may interpolate component-wise
        q_BI = quaternion_continuous(inertial_attitude(self.q, arc.A_OI))
        return {"utc": utc_iso(arc.epoch, self.t), "q_BI": q_BI,
                "omega_BI_B": np.asarray(self.omega_B, dtype=float),
                "omega_BO_B": orbital_body_rate(self.omega_B, self.q, omega_OI_O)}

    def _history_document(self):
        """The ``attitude_history`` of the result JSON (``docs/formats.md``)."""
        doc = {"t_s": self.t.tolist(), "q": self.q.tolist(), "omega_rad_s": self.omega_B.tolist(),
               "q_frame": "orbital"}
        inertial = self.inertial_history()
        if inertial is not None:
            doc.update({"utc": inertial["utc"], "inertial_frame": "GCRS", "q_BI": inertial["q_BI"].tolist(),
                        "omega_BI_rad_s": inertial["omega_BI_B"].tolist(),
                        "omega_BO_rad_s": inertial["omega_BO_B"].tolist()})
        return doc

    def to_json(self):
        """The result JSON document of ``docs/formats.md`` (plus diagnostics)."""
        return jsonable(self._document())

    def history_frame(self):
        """Attitude history as a table (time, quaternion, Euler angles, rates; with the
        orbit, UTC and the attitude relative to GCRS: ``docs/formats.md``)."""
        import pandas as pd  # optional heavy dependency, only for tables
        psi, alpha, phi = euler_from_quaternion(self.q)
        cols = {"t_s": self.t}
        inertial = self.inertial_history()
        if inertial is not None:
            cols["utc"] = inertial["utc"]
        cols.update({
            "q0": self.q[:, 0], "q1": self.q[:, 1], "q2": self.q[:, 2],
            "q3": self.q[:, 3], "psi_deg": np.degrees(psi), "alpha_deg": np.degrees(alpha),
            "phi_deg": np.degrees(phi), "wx_deg_s": np.degrees(self.omega_B[:, 0]),
            "wy_deg_s": np.degrees(self.omega_B[:, 1]), "wz_deg_s": np.degrees(self.omega_B[:, 2]),
        })
        if inertial is not None:
            q_BI, w_BO = inertial["q_BI"], np.degrees(inertial["omega_BO_B"])
            cols.update({f"q_BI_{k}": q_BI[:, k] for k in range(4)})
            cols.update({f"w{a}_BO_deg_s": w_BO[:, k] for k, a in enumerate("xyz")})
        return pd.DataFrame(cols)
