"""The free-tumbler reconstruction of a case: :func:`reconstruct_tumbler` and :class:`TumblerResult`.

The case-file entry point (``docs/design.md``, section 7, ``frame =
"inertial-sun"``): the case's arc fitted (:func:`~workbench.methods.tumbler.arcfit.fit_arc`)
and reported with the parameter names of ``docs/formats.md`` and the fields
every reconstruction result has.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from workbench import __version__
from workbench.core.frames import attitude_matrix, euler_from_quaternion
from workbench.core.orbit import utc_iso
from workbench.fit.ambiguity import Candidate, ambiguity_report
from workbench.fit.noise_floor import ACCEPT_P, at_floor, chi2_p_value
from workbench.fit.progress import Progress
from workbench.fit.results import jsonable, parameters_document
from workbench.io.birds import session_date_from_name
from workbench.io.case import Parameter, case_to_dict
from workbench.io.telemetry import BIRDS_QUANTUM_A
from workbench.methods.tumbler.arcfit import ArcFit, fit_arc
from workbench.methods.tumbler.compare import mirror_axes, mirror_parameters
from workbench.methods.tumbler.model import attitude_from_sun_angles
from workbench.methods.tumbler.session import Session, build_tumbler_problem
from workbench.methods.tumbler.settings import TumblerSettings, settings_from_case


def quantisation_sigma(quantum_a):
    """Noise of a reading quantised to ``quantum_a`` steps (4.66 mA for BIRDS):
    ``q / sqrt(12)`` (uniform rounding error), A; the floor of the reduced chi-square."""
    return quantum_a / math.sqrt(12.0)


#: What the result JSON of a free-tumbler fit says of its frame (``attitude_history.note``).
INERTIAL_NOTE = ("q is the body relative to the Sun frame I (inertial, the Sun on +Y_I); the rotation about "
                 "the Sun line is not observable (fixed by psi = 0), so the fit has no absolute inertial "
                 "orientation: no attitude relative to GCRS. The body rates are relative to an inertial frame.")


@dataclass
class TumblerResult:
    """A free-tumbler reconstruction of one arc (what :func:`reconstruct_tumbler` returns).

    The fields and properties every reconstruction result has (those the
    command line, reports, campaigns and the app read from any method's
    result) mean here:

    case : workbench.io.case.Case
        The case as fitted: its ``[parameters]`` those the free tumbler used
        (:func:`model_parameters`; ``psi``, ``p`` and ``k_a`` fixed at 0).
    names : list of str
        The free parameters among ``values`` (the keys of ``sigma``).
    values : dict
        Every parameter of ``case`` by the names of ``docs/formats.md``, SI:
        ``wx wy wz alpha phi lambda mu A`` from the fit, the others 0.
    sigma : dict
        1-sigma of each free parameter, SI (NaN where the joint fit has none).
    J : float
        Sum of the squared residuals over the valid samples, A^2 (plain
        least squares, like method S's; the robust cost the fit minimised is
        ``fit.J``).
    n_points : int
        Valid samples in the arc.
    sigma_fit, sigma_rel : float
        RMS residual, A (no correction for the degrees of freedom), and the
        same over the largest fitted ``imax``.
    chi2, floor_reached
        ``(sigma_fit / q_sigma)^2`` with ``q_sigma`` the noise of the BIRDS
        quantisation (:func:`quantisation_sigma`); the floor is reached when
        ``floor_p`` is at least :data:`workbench.fit.noise_floor.ACCEPT_P`.
    floor_p, floor_dof, floor_noise_dof
        The p-value of ``n_points chi2`` under ``chi2(floor_dof)``,
        ``floor_dof = n_points - n_free`` (the joint fit's free parameters,
        the linear ones included); the quantisation noise is known
        (``floor_noise_dof = inf``).
    generations, evaluations : int
        DE generations summed over every continuation stage and restart; the
        model's candidate evaluations over the search and the polish.
    wall_s : float
        Wall time of the reconstruction, s.
    history : list of [int, float]
        One entry per continuation stage (numbered from 1 over all
        restarts): the stage's best robust cost on its head, A^2 (method S
        has one per generation).
    minima : list
        Empty: the free tumbler reports one solution (its restarts are in
        ``fit.stages``).
    t, q, omega_B : ndarray (m,), (m, 4), (m, 3)
        Sample times (s from the arc start, ``fit.t0_s`` in the session),
        the attitude of the body relative to the Sun frame I (Sun on
        ``+Y_I``, psi = 0) and the body rates, rad/s; ``euler`` the Euler
        angles of ``q[0]``.
    cancelled, message
        Whether the fit was cancelled (the best solution so far reported),
        and a one-paragraph summary including any mirror ambiguity.
    to_json(), history_frame()
        The result JSON of ``docs/formats.md`` with the free-tumbler details,
        and the attitude history as a table.

    Its own fields:

    fit : ArcFit
        The fit of the arc: the joint parameters with the per-panel ``imax``
        and ``offset``, the nuisance terms (albedo, nadir direction,
        ``isat``), model and measured currents, and the search stages.
    session : Session
        The telemetry as prepared: eclipse offsets, dead channels, sunlit spans.
    settings : TumblerSettings
        The settings of the fit.
    """

    case: object
    fit: ArcFit
    session: Session
    settings: TumblerSettings
    values: dict
    sigma: dict
    names: list
    wall_s: float
    cancelled: bool = False
    message: str = ""
    minima: list = field(default_factory=list)
    history: list = field(default_factory=list)
    #: The solutions the data cannot tell apart from this one (:func:`mirror_ambiguities`), or None.
    ambiguities: dict | None = None

    @property
    def q(self):
        return self.fit.q

    @property
    def omega_B(self):
        return self.fit.omega_B

    @property
    def t(self):
        return self.fit.t

    @property
    def euler(self):
        return tuple(float(a) for a in euler_from_quaternion(self.fit.q[0]))

    @property
    def J(self):
        return float(np.sum((self.fit.model - self.fit.y)[np.isfinite(self.fit.y)] ** 2))

    @property
    def n_points(self):
        return self.fit.n_points

    @property
    def sigma_fit(self):
        return self.fit.rms_a

    @property
    def sigma_rel(self):
        im = [v for k, v in self.fit.values.items() if k.startswith("imax_") and np.isfinite(v)]
        return self.fit.rms_a / max(max(im, default=1.0), 1e-9)

    @property
    def chi2(self):
        return (self.fit.rms_a / quantisation_sigma(BIRDS_QUANTUM_A)) ** 2

    @property
    def floor_dof(self):
        return max(int(self.n_points) - len(self.fit.names), 1)

    floor_noise_dof = math.inf

    @property
    def floor_p(self):
        """p-value of the quantisation chi-square ``sum r^2 / q_sigma^2 = n_points chi2``
        (:func:`workbench.fit.noise_floor.chi2_p_value`)."""
        return chi2_p_value(self.n_points * self.chi2, self.floor_dof)

    @property
    def floor_reached(self):
        """True when the residuals are at the quantisation noise (``floor_p`` at least
        :data:`workbench.fit.noise_floor.ACCEPT_P`, as for method S)."""
        return at_floor(self.floor_p)

    @property
    def generations(self):
        return sum(s.generations for s in self.fit.stages)

    @property
    def evaluations(self):
        return self.fit.evaluations

    def to_json(self):
        """Result JSON of ``docs/formats.md`` plus the free-tumbler details."""
        params = parameters_document(self.case.parameters, self.values, self.sigma)
        psi, alpha, phi = self.euler
        w0 = self.fit.omega_B[0]
        panels = {}
        for j, c in enumerate(self.fit.columns):
            panels[c] = {"normal_B": [float(x) for x in self.session.normals_B[j]],
                         "imax_a": self.fit.values[f"imax_{c}"],
                         "offset_a": self.fit.values[f"offset_{c}"],
                         "eclipse_offset_a": float(self.session.offsets[j]),
                         "dead": bool(self.session.dead[j]),
                         "sigma_imax_a": self.fit.sigma.get(f"imax_{c}")}
        doc = {
            "parameters": params,
            "euler_deg": {"psi": math.degrees(psi), "alpha": math.degrees(alpha), "phi": math.degrees(phi)},
            "q0": [float(v) for v in self.fit.q[0]],
            "omega0_deg_s": [math.degrees(float(v)) for v in w0],
            "omega_norm_deg_s": math.degrees(float(np.linalg.norm(w0))),
            "J": self.J, "n_points": self.n_points, "sigma_fit": self.sigma_fit,
            "sigma_rel": self.sigma_rel, "generations": self.generations,
            "evaluations": self.evaluations, "wall_s": self.wall_s,
            "history": self.history,
            "frame": "inertial-sun",
            "message": self.message, "cancelled": self.cancelled,
            "ambiguities": self.ambiguities,
            "rms_mA": 1e3 * self.fit.rms_a, "rms_inliers_mA": 1e3 * self.fit.rms_inliers_a,
            "chi2_quantisation": self.chi2,
            "noise_floor_p": self.floor_p, "noise_floor_dof": self.floor_dof, "noise_floor_level": ACCEPT_P,
            "arc": {"t0_s": self.fit.t0_s, "duration_s": float(self.fit.t[-1])},
            "panels": panels,
            "nuisance": {n: (self.fit.values[n] if n != "isat" or self.settings.power == "ceiling" else None)
                         for n in ("A", "nadir_theta", "nadir_az", "isat")},
            "power": self.settings.power, "loss": self.settings.loss, "f_scale_a": self.settings.f_scale_a,
            "joint_free": list(self.fit.names),
            "joint_sigma": self.fit.sigma,
            "stages": [s.__dict__ for s in self.fit.stages],
            "session": {"source": self.session.source, "offsets_a": self.session.offsets.tolist(),
                        "dead": self.session.dead.tolist(), "sunlit_s": self.session.sunlit},
            "attitude_history": self._history_document(),
            "workbench_version": __version__,
            "case": case_to_dict(self.case),
        }
        return jsonable(doc)

    @property
    def utc_nominal(self):
        """True when the time tags are nominal: a BIRDS export has relative times only,
        its epoch is the date of its file name at 00:00 UTC (``docs/formats.md``)."""
        return self.case.telemetry_format == "birds"

    def utc(self):
        """ISO 8601 UTC time tags of the samples (session epoch + session seconds);
        None without an epoch, or for a BIRDS export whose file name gives no date
        (its reader's epoch is then a placeholder). Nominal when :attr:`utc_nominal`."""
        if self.session.epoch is None:
            return None
        if self.utc_nominal and session_date_from_name(self.session.source or "") is None:
            return None
        return utc_iso(self.session.epoch, self.fit.t + self.fit.t0_s)

    def _history_document(self):
        """The ``attitude_history`` of the result JSON: the attitude relative to the Sun
        frame I only, which has no absolute inertial orientation."""
        f = self.fit
        return {"t_s": f.t.tolist(), "q": f.q.tolist(), "omega_rad_s": f.omega_B.tolist(),
                "q_frame": "inertial-sun", "utc": self.utc(), "utc_nominal": self.utc_nominal,
                "inertial_frame": None, "q_BI": None, "absolute_inertial_orientation": False,
                "note": INERTIAL_NOTE}

    def history_frame(self):
        """Attitude history as a table (time from the arc start, UTC, quaternion, rates)."""
        # pandas is slow to import and only the table needs it
        import pandas as pd
        f = self.fit
        cols = {"t_s": f.t, "t_session_s": f.t + f.t0_s}
        utc = self.utc()
        if utc is not None:
            cols["utc"] = utc
        cols.update({"q0": f.q[:, 0], "q1": f.q[:, 1], "q2": f.q[:, 2], "q3": f.q[:, 3],
                     "wx_deg_s": np.degrees(f.omega_B[:, 0]), "wy_deg_s": np.degrees(f.omega_B[:, 1]),
                     "wz_deg_s": np.degrees(f.omega_B[:, 2])})
        return pd.DataFrame(cols)


def model_parameters(case):
    """The ``[parameters]`` of a free-tumbler case as the model uses them.

    ``wx wy wz alpha phi lambda mu A`` (bounds or value, SI; the defaults
    of :data:`NONLINEAR` where the case gives none, ``A`` fixed at 0 without
    albedo) and ``psi`` fixed at 0; ``p`` and ``k_a`` have no role (the
    result lists them fixed at 0).
    """
    rc = _result_case(case, settings_from_case(case))
    return {n: p for n, p in rc.parameters.items() if n not in ("p", "k_a")}


def _result_case(case, settings):
    """The case with its parameters as the free tumbler used them."""
    c = case.replace()
    for n in ("wx", "wy", "wz", "alpha", "phi", "lambda", "mu", "A"):
        if n in settings.bounds:
            c.parameters[n] = Parameter(n, bounds=tuple(settings.bounds[n]))
        else:
            c.parameters[n] = Parameter(n, value=settings.fixed.get(n, 0.0))
    for n in ("psi", "p", "k_a"):
        c.parameters[n] = Parameter(n, value=0.0)
    return c


def _tumbler_candidate(problem, values, source, sigma2, axis):
    """A :class:`~workbench.fit.ambiguity.Candidate` of the nonlinear ``values``: its
    robust cost over ``sigma2`` (the linear parameters solved in closed form) and, kept,
    the Sun in body axes projected on the plane perpendicular to the mirror ``axis``."""
    X = np.array([[values[n] for n in problem.free]], dtype=float)
    J = float(problem.objective(X)[0])
    q, _ = problem.attitude(problem.full(X))
    s_B = attitude_matrix(q[0])[:, :, 1]
    p_B = s_B - np.outer(s_B @ axis, axis)
    p_B /= np.maximum(np.linalg.norm(p_B, axis=1, keepdims=True), 1e-300)
    return Candidate(source=source, chi2=J / sigma2, J=J,
                     q0=attitude_from_sun_angles(values["alpha"], values["phi"]),
                     omega0_B=np.array([values["wx"], values["wy"], values["wz"]], dtype=float),
                     values={n: float(values[n]) for n in problem.free}, kept={"sun_B_panel_plane": p_B})


def mirror_ambiguities(problem, fit, normals_B):
    """The ambiguity report of a free-tumbler fit: its dead-panel mirror twins.

    For each body axis every panel with data is perpendicular to
    (:func:`~workbench.methods.tumbler.compare.mirror_axes`), the twin of
    :func:`~workbench.methods.tumbler.compare.mirror_parameters`, its linear
    parameters solved again; ``chi2`` is the robust cost over the best fit's
    mean square residual (the Gaussian limit of the soft-L1 and Huber losses).
    None when there is no such axis.
    """
    axes = mirror_axes(normals_B[problem.valid.any(axis=0)])
    if not axes:
        return None
    sigma2 = max(fit.rms_a ** 2, 1e-300)
    nonlinear = {n: fit.values[n] for n in problem.free}
    best = _tumbler_candidate(problem, nonlinear, "best", sigma2, axes[0])
    cands = []
    for e in axes:
        twin = mirror_parameters(nonlinear, e)
        lo, hi = problem.lower, problem.upper
        if all(lo[j] - 1e-12 <= twin[n] <= hi[j] + 1e-12 for j, n in enumerate(problem.free)):
            cands.append(_tumbler_candidate(problem, twin, f"the mirror twin about body axis {e.astype(int).tolist()} "
                                            "(Sun component along it and the other two rates negated)", sigma2, e))
    return ambiguity_report(best, cands, noise="RMS residual of the best fit")


def reconstruct_tumbler(case, telemetry=None, on_generation=None, cancel=None):
    """Fit the free-tumbler model to the case's arc (``frame = "inertial-sun"``).

    Parameters
    ----------
    case : workbench.io.case.Case
    telemetry : Telemetry, optional
    on_generation : callable, optional
        Receives a :class:`workbench.fit.progress.Progress` after each
        continuation stage.
    cancel : threading.Event, optional

    Returns
    -------
    TumblerResult
    """
    t_start = time.perf_counter()
    cancel = cancel or threading.Event()
    session, problem = build_tumbler_problem(case, telemetry)
    history = []

    def stage(rep):
        history.append([len(history) + 1, rep.J])
        if on_generation is not None:
            el = time.perf_counter() - t_start
            on_generation(Progress(restart=rep.restart, generation=len(history), best_J=rep.J,
                                   best={}, evaluations=problem.evaluations, elapsed_s=el,
                                   evals_per_s=problem.evaluations / max(el, 1e-9),
                                   stage=f"head {rep.head_s:.0f} s"))

    fit = fit_arc(problem, cancel=cancel, on_stage=stage)
    msg = (f"free tumbler: RMS {1e3 * fit.rms_a:.1f} mA over {fit.n_points} samples "
           f"({1e3 * fit.rms_inliers_a:.1f} mA within 3 f_scale); the rotation about the Sun line is fixed (psi = 0)")
    live = session.normals_B[problem.valid.any(axis=0)]
    for e in mirror_axes(live):
        msg += (f"; every panel with data is perpendicular to body axis {e.astype(int).tolist()}: the motion "
                "reflected about that plane (its Sun component and the other two rates negated) fits "
                "exactly as well")
    if cancel.is_set():
        msg = "cancelled: the best solution so far is reported"
    res = tumbler_result(case, session, problem, fit, wall_s=time.perf_counter() - t_start,
                         cancelled=cancel.is_set(), message=msg, history=history)
    if not cancel.is_set():
        res.ambiguities = mirror_ambiguities(problem, fit, session.normals_B)
    return res


def tumbler_result(case, session, problem, fit, wall_s, cancelled=False, message="", history=()):
    """The :class:`TumblerResult` of a fit ``fit`` (:class:`ArcFit`) of ``case``'s arc ``problem``.

    The parameters are reported by the names of ``docs/formats.md``
    (:func:`model_parameters`; ``psi``, ``p`` and ``k_a`` 0); what the
    fit does not carry (wall time, whether it was cancelled, its message
    and per-stage history) is given.
    """
    rc = _result_case(case, problem.settings)
    values = {n: 0.0 for n in rc.parameters}
    for n in ("wx", "wy", "wz", "alpha", "phi", "lambda", "mu", "A"):
        values[n] = fit.values[n]
    sigma = {n: fit.sigma.get(n, math.nan) for n in rc.parameters if not rc.parameters[n].fixed}
    return TumblerResult(case=rc, fit=fit, session=session, settings=problem.settings, values=values,
                         sigma=sigma, names=list(sigma), wall_s=float(wall_s), cancelled=bool(cancelled),
                         message=message, history=[list(h) for h in history])
