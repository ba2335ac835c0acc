"""Method G: the attitude motion from the GNSS satellites a receiver tracks.

The published two-step method (``docs/design.md``, section 6): per-epoch
antenna-axis estimates ``eta`` from the tracked satellites, then
differential evolution on ``J(b) = sum_t |zeta(t; b) - eta(t)|^2``; or the
tracked / untracked pattern fitted directly (``[gnss] objective =
"visibility"``). The search, restarts and final polish are those of method
S (:mod:`workbench.fit.search`), turning about the antenna axis instead of
the Sun line.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from workbench.core.arc import arc_grid, prepare_arc
from workbench.core.constellations import load_constellations
from workbench.core.errors import InputError
from workbench.core.forward import ParameterMap, attitude_at, attitude_histories, check_inertia
from workbench.core.frames import quaternion_about_axis, quaternion_distance, quaternion_multiply
from workbench.core.gnss import gnss_geometry
from workbench.core.sensors import (
    antenna_axis_orbital,
    estimate_axis,
    tracking_probability,
    visible,
)
from workbench.fit.ambiguity import Candidate, ambiguity_report
from workbench.fit.attitude import attitude_to_params, full_attitude_box, initial_quaternion, rotations_about
from workbench.fit.noise_floor import (
    ACCEPT_P,
    FloorTest,
    correlated_chi2_p_value,
    lag_autocorrelations,
    variance_factor,
)
from workbench.fit.results import FitResult, jsonable
from workbench.fit.search import ROTATION_STEP_DEG, Minimum, final_estimate, fit_setup, search_minima
from workbench.fit.statistics import (
    central_hessian,
    covariance,
    hac_covariance,
    newey_west_lags,
    sample_scores,
    sandwich_covariance,
)
from workbench.io.telemetry import read_gnss_log
from workbench.methods.solar import fix_dead_parameters, recovery_errors

# --------------------------------------------------------------------------
# the problem

#: Loss-of-lock draws averaged by :meth:`GnssProblem.axis_error_law`.
EXPECTED_ERROR_DRAWS = 4
#: Step of the deviance Hessian (visibility objective), as a fraction of each
#: parameter's box width: 1e-5 gives the same sigmas to 1 % on the sample case.
HESSIAN_STEP = 1e-4


@dataclass
class GnssProblem:
    """A method-G fit: the log, its geometry and the per-epoch axis estimates.

    Has the interface :func:`workbench.fit.search.run_de`,
    :func:`workbench.fit.polish.polish` and the covariance need (``case``, ``pmap``, ``arc``, ``objective``,
    ``raw_residuals``, ``evaluations``, ``fit_on``).

    Attributes
    ----------
    t_obs : ndarray (m,)
        Log epochs, s from the arc epoch.
    ids : list of str
        Constellation ids, the columns of ``g_O``.
    g_O : ndarray (m, n_sat, 3)
        Unit lines of sight, orbital frame.
    tracked, usable : ndarray of bool (m, n_sat)
        Tracked; not hidden by the Earth (or tracked).
    eta : ndarray (m, 3)
        Per-epoch axis estimates (orbital frame), NaN where undetermined.
    valid : ndarray of bool (m,)
    objective_kind : {"axis", "visibility"}
        ``J = sum |zeta - eta|^2`` (the published two-step method) or the
        deviance ``-2 log L`` of the tracked / untracked pattern under
        :func:`workbench.core.sensors.tracking_probability`.
    """

    case: object
    pmap: ParameterMap
    arc: object
    t_obs: np.ndarray
    ids: list
    g_O: np.ndarray
    tracked: np.ndarray
    usable: np.ndarray
    eta: np.ndarray
    valid: np.ndarray
    objective_kind: str = "axis"
    estimator: str = "cone"
    fit_on: str = "raw"
    noise_source: str = "axis estimator on the fitted geometry (parametric bootstrap)"
    log: object = None
    evaluations: int = 0
    sigma_method: str = ""

    def __post_init__(self):
        h = self.arc.t[1] - self.arc.t[0]
        k = np.rint((self.t_obs - self.arc.t[0]) / h).astype(int)
        on = np.all(np.abs(self.t_obs - self.arc.t[0] - k * h) < 1e-6) and \
            np.all((k >= 0) & (k < len(self.arc.t)))
        self._on_grid = k if on else None
        self.axis_B = np.asarray(self.case.antenna_axis, dtype=float)
        self.half_angle = math.radians(self.case.antenna_half_angle_deg)
        self.sigma_axis = math.nan
        self.axis_variance_factor = 1.0
        self._eps = max(self.case.loss_of_lock, 1e-3)
        self._width = math.radians(self.case.edge_width_deg)

    @property
    def n_points(self):
        return int(self.valid.sum()) if self.objective_kind == "axis" else int(self.usable.sum())

    @property
    def n_raw(self):
        return self.n_points

    def histories(self, X):
        return attitude_histories(self.arc, self.case, self.pmap.full(np.atleast_2d(X)))

    def zeta(self, X):
        """Model antenna axis (S, m, 3), orbital frame, at the log epochs."""
        P = self.pmap.full(np.atleast_2d(X))
        self.evaluations += len(P["wx"])
        q, w = attitude_histories(self.arc, self.case, P)
        qs = q[:, self._on_grid] if self._on_grid is not None else attitude_at(self.arc, q, w, self.t_obs)
        return antenna_axis_orbital(qs, self.axis_B)

    def _deviance(self, zeta):
        """Per-pair deviance ``-2 log P`` (S, n_pairs) over the usable pairs."""
        c = np.einsum("smi,mki->smk", zeta, self.g_O)[:, self.usable]
        p = tracking_probability(c, self.half_angle, self._width, self._eps)
        y = self.tracked[self.usable]
        prob = np.where(y[None, :], p, 1.0 - p)
        return -2.0 * np.log(np.maximum(prob, 1e-300))

    def axis_residuals(self, zeta):
        """``zeta - eta`` (S, 3 n_valid) at the epochs with an estimate."""
        return (zeta[:, self.valid] - self.eta[self.valid][None]).reshape(len(zeta), -1)

    def raw_residuals(self, X):
        """Residuals whose squares sum to J (S, k)."""
        zeta = self.zeta(X)
        if self.objective_kind == "axis":
            return self.axis_residuals(zeta)
        return np.sqrt(self._deviance(zeta))

    grid_residuals = raw_residuals

    def objective(self, X):
        X = np.atleast_2d(X)
        P = self.pmap.full(X)
        zeta = self.zeta(X)
        if self.objective_kind == "axis":
            r = self.axis_residuals(zeta)
            J = np.einsum("sk,sk->s", r, r)
        else:
            J = self._deviance(zeta).sum(axis=1)
        J[~check_inertia(P["lambda"], P["mu"])] = np.inf
        return J

    @property
    def n_dof(self):
        """Independent residual components: 2 per axis residual (the difference
        of two unit vectors is tangent to them to first order; its radial part
        is of second order in the angle), 1 per satellite-epoch pair."""
        return 2 * int(self.valid.sum()) if self.objective_kind == "axis" else int(self.usable.sum())

    def estimate_covariance(self, x, jac, res):
        """Covariance of the estimate ``x`` (``docs/design.md``, section 9).

        Objective ``"axis"``: the consecutive per-epoch axis estimates may
        share their errors (their satellites), and their size varies with
        the geometry: the Newey-West sandwich estimator
        :func:`workbench.fit.statistics.hac_covariance` over the epochs, with
        2 degrees of freedom per epoch (:attr:`n_dof`).
        Objective ``"visibility"``: the deviance is a likelihood whose edge
        model (a logistic roll-off) is only an approximation, so the
        Huber-White sandwich :func:`workbench.fit.statistics.sandwich_covariance`:
        the Hessian of ``J / 2 = -log L`` by central differences
        (:data:`HESSIAN_STEP` of each box width) and the per-epoch scores
        (the pairs of one epoch share its attitude; loss-of-lock draws are
        independent between epochs, so no lags).
        Sets :attr:`sigma_method`.

        Parameters
        ----------
        x : ndarray (n_free,)
        jac : ndarray (m, n_free)
            Jacobian of :meth:`raw_residuals` at ``x``.
        res : ndarray (m,)

        Returns
        -------
        cov, corr : ndarray (n_free, n_free)
        """
        n_free = self.pmap.n_free
        dt = float(np.median(np.diff(self.t_obs))) if len(self.t_obs) > 1 else 1.0
        epoch = np.rint((self.t_obs - self.t_obs[0]) / dt).astype(int)
        if self.objective_kind == "axis":
            cov, corr, lags = hac_covariance(jac, res, np.repeat(epoch[self.valid], 3), n_free,
                                             n_data=self.n_dof)
            self.sigma_method = (f"Newey-West sandwich (Bartlett kernel, {lags} lags of {dt:g} s) over "
                                 f"{int(self.valid.sum())} epochs, 2 degrees of freedom per axis residual")
            return cov, corr
        H = 0.5 * central_hessian(self.objective, x, HESSIAN_STEP * (self.pmap.upper - self.pmap.lower))
        if np.all(np.isfinite(H)):
            g = sample_scores(jac, res, epoch[np.nonzero(self.usable)[0]])
            cov, corr = sandwich_covariance(H, g)
            self.sigma_method = ("Huber-White sandwich: Hessian of the deviance by central differences, "
                                 f"scores of {len(g)} epochs")
            return cov, corr
        # a step left the physical inertia region: the Gauss-Newton information,
        # covariance() scaled by s^2 = deviance / (m - n_free), that scale undone
        cov, corr = covariance(jac, res, n_free)
        cov = cov / max(float(res @ res) / max(len(res) - n_free, 1), 1e-300)
        self.sigma_method = "unscaled Gauss-Newton information of the square-root deviance residuals"
        return cov, corr

    def axis_error_law(self, x, draws=EXPECTED_ERROR_DRAWS, seed=0):
        """How the axis estimator would err if ``x`` were the truth: RMS angle (rad) and lag autocorrelations.

        A parametric bootstrap on the log's own geometry: the tracked
        pattern the model at ``x`` implies (with the case's loss of lock) is
        fed to the same estimator and compared with the model axis. This is
        the noise floor of the axis residual, which depends on how many
        satellites are in view and how they are spread; consecutive
        estimates see nearly the same satellites, so their errors are
        correlated (:func:`~workbench.fit.noise_floor.lag_autocorrelations`
        of the error vectors over :func:`~workbench.fit.statistics.newey_west_lags`
        epochs, the epochs without an estimate skipped).

        Returns
        -------
        rms : float
        rho : ndarray (L,)
        """
        zeta = self.zeta(np.atleast_2d(x))[0]
        vis = visible(zeta, self.g_O, ~self.usable, self.half_angle)
        rng = np.random.default_rng(seed)
        errors = []
        for _ in range(draws if self.case.loss_of_lock > 0 else 1):
            tr = vis & (rng.random(vis.shape) >= self.case.loss_of_lock)
            est, ok = estimate_axis(self.g_O, tr, self.usable, self.half_angle, self.estimator)
            ok &= self.valid
            errors.append(est[ok] - zeta[ok])
        lags = newey_west_lags(int(self.valid.sum()))
        rho = np.mean([lag_autocorrelations(e, lags) for e in errors], axis=0)
        return float(math.sqrt(np.mean(np.concatenate([np.sum(e ** 2, axis=1) for e in errors])))), rho

    def expected_axis_error(self, x, draws=EXPECTED_ERROR_DRAWS, seed=0):
        """RMS angle (rad) the axis estimator would err by if ``x`` were the truth (:meth:`axis_error_law`)."""
        return self.axis_error_law(x, draws, seed)[0]

    def axis_floor_test(self, x):
        """The noise-floor test of method G at ``x``
        (:class:`workbench.fit.noise_floor.FloorTest`).

        Each axis residual has 2 degrees of freedom and the
        bootstrap RMS ``sigma_a`` of :meth:`axis_error_law`, so each of
        its tangent components has variance ``sigma_a^2 / 2``:
        ``chi2_sum = sum |zeta - eta|^2 / (sigma_a^2 / 2)`` at ``2 n - n_free``
        degrees of freedom, tested as with a known noise (the bootstrap's
        draws make its own error small), with the bootstrap errors' lag
        autocorrelations (:func:`~workbench.fit.noise_floor.correlated_chi2_p_value`).
        ``n`` counts the epochs with an axis estimate whatever the objective:
        with ``objective = "visibility"`` :attr:`n_dof` counts satellite-epochs,
        which are not this test's data.
        """
        r = self.axis_residuals(self.zeta(np.atleast_2d(x)))[0]
        floor, rho = self.axis_error_law(x)
        self.sigma_axis, self.axis_variance_factor = floor, variance_factor(rho)
        chi2_sum = axis_chi2_sum(float(r @ r), floor)
        dof = max(2 * int(self.valid.sum()) - self.pmap.n_free, 1)
        return FloorTest(chi2_sum=chi2_sum, dof=dof, noise_dof=math.inf,
                         p_value=correlated_chi2_p_value(chi2_sum, dof, rho))

    def misclassified(self, x):
        """Fraction of usable pairs the model at ``x`` gets wrong (tracked vs in the cone)."""
        zeta = self.zeta(np.atleast_2d(x))[0]
        vis = visible(zeta, self.g_O, ~self.usable, self.half_angle)
        return float(np.mean((vis != self.tracked)[self.usable]))

def read_case_log(case, path):
    """The tracked-satellite log ``path`` of ``case``, its satellites checked against the
    case's constellations (at ``[case].start``, else the log's own first epoch)."""
    src = str(path)
    epoch = case.start or read_gnss_log(path, time_column=case.time_column, source=src).epoch
    const = load_constellations(case.constellations, epoch)
    return read_gnss_log(path, time_column=case.time_column, epoch=epoch, known_ids=const.ids, source=src)


def build_gnss_problem(case, log=None, objective=None, estimator=None):
    """Read a method-G log, compute the geometry and the per-epoch axis estimates.

    Parameters
    ----------
    case : workbench.io.case.Case
        ``method = "gnss"``.
    log : workbench.io.telemetry.GnssLog, optional
        Already-read log; by default ``case.telemetry_file`` is read.
    objective : {"axis", "visibility"}, optional
        Default ``case.gnss_objective``.
    estimator : {"lsq", "cone"}, optional
        Default ``case.axis_estimator``.

    Returns
    -------
    GnssProblem
    """
    if case.frame != "orbital":
        raise InputError(f"frame {case.frame!r} is not available for method gnss", case.source, "key [case].frame")
    case = fix_dead_parameters(case, "none")
    objective = objective or case.gnss_objective
    estimator = estimator or case.axis_estimator
    if log is None:
        if case.telemetry_file is None:
            raise InputError("no GNSS log: give [telemetry].file or --telemetry", case.source,
                             "key [telemetry].file")
        log = read_case_log(case, case.telemetry_file)
    epoch = case.start or log.epoch
    t_raw = np.asarray(log.t_s, dtype=float) + (log.epoch - epoch).total_seconds()
    rows = np.arange(len(t_raw))
    if case.window_s is not None:
        t_first = t_raw[0]
        rows = rows[(t_raw >= t_first + case.window_s[0]) & (t_raw <= t_first + case.window_s[1])]
    if case.duration_s is not None:
        duration = case.duration_s
    elif rows.size:
        duration = float(t_raw[rows][-1])
    else:
        raise InputError("no log epoch inside [telemetry].window_s", log.source)
    t = arc_grid(duration, case.step_s)
    rows = rows[(t_raw[rows] >= -1e-9) & (t_raw[rows] <= t[-1] + 1e-9)]
    if rows.size < 3:
        raise InputError(f"fewer than 3 log epochs fall inside the arc (0 .. {duration:.0f} s from "
                         f"{epoch.isoformat()})", log.source)
    t_obs = t_raw[rows]
    arc = prepare_arc(case, epoch=epoch, t=t, albedo_model="none")
    obs = prepare_arc(case, epoch=epoch, t=t_obs, albedo_model="none")
    ids, g_O, blocked = gnss_geometry(case, epoch, t_obs, arc=obs)
    col = {i: j for j, i in enumerate(ids)}
    tracked = np.zeros(blocked.shape, dtype=bool)
    for k, r in enumerate(rows):
        for sat in log.tracked[r]:
            if sat not in col:
                raise InputError(f"unknown satellite {sat} (not in the constellations "
                                 f"{', '.join(map(str, case.constellations))})", log.source,
                                 f"row {r + 2}, column tracked")
            tracked[k, col[sat]] = True
    # a tracked satellite the spherical Earth would hide grazes the limb: it counts
    usable = ~blocked | tracked
    eta, valid = estimate_axis(g_O, tracked, usable, math.radians(case.antenna_half_angle_deg), estimator)
    pmap = ParameterMap(case.parameters)
    n_data = 2 * int(valid.sum()) if objective == "axis" else int(usable.sum())
    if n_data <= pmap.n_free:
        raise InputError(f"{int(valid.sum())} epochs with an axis estimate cannot determine "
                         f"{pmap.n_free} free parameters", log.source)
    return GnssProblem(case=case, pmap=pmap, arc=arc, t_obs=t_obs, ids=ids, g_O=g_O, tracked=tracked,
                       usable=usable, eta=eta, valid=valid, objective_kind=objective,
                       estimator=estimator, log=log)



# --------------------------------------------------------------------------
# the result


@dataclass(kw_only=True)
class GnssResult(FitResult):
    """The outcome of a method-G reconstruction.

    ``J`` is in the unit of the objective (squared unit-vector differences,
    or the deviance ``-2 log L``), over ``n_points`` epochs with an axis
    estimate (or satellite-epochs for the visibility objective);
    ``sigma_fit`` is ``sqrt(J / (m - n_free))`` over its ``m`` independent
    residual components (2 per axis residual, :attr:`GnssProblem.n_dof`).

    Attributes
    ----------
    axis_model_O : ndarray (n, 3)
        Fitted antenna axis on the model grid ``t``, orbital frame.
    axis_fit : ndarray (m, 3)
        Fitted antenna axis at the log epochs (``problem.t_obs``), orbital frame.
    axis_noise_rad : float
        Expected error of the per-epoch axis estimates on this geometry,
        rad: the noise floor of the axis residual
        (:meth:`GnssProblem.axis_error_law`).
    axis_variance_factor : float
        ``c = 1 + 2 sum rho_k^2`` of the axis estimates' lag correlations: the
        noise-floor test compares ``chi2_sum / c`` with ``chi2(dof / c)``
        (:func:`workbench.fit.noise_floor.correlated_chi2_p_value`).
    misclassified : float
        Fraction of the usable satellite-epochs the fitted attitude gets wrong.
    """

    axis_model_O: np.ndarray
    axis_fit: np.ndarray
    axis_noise_rad: float
    axis_variance_factor: float = 1.0
    misclassified: float = float("nan")
    #: How the covariance was estimated (the problem's :attr:`GnssProblem.sigma_method` at
    #: the end of this fit: a later fit of the same problem may change the problem's).
    sigma_method: str = ""

    def to_json(self):
        """The result JSON document of ``docs/formats.md`` with the method-G fields."""
        doc = self._document()
        p = self.problem
        ang = np.degrees(np.arccos(np.clip(np.sum(self.axis_fit * p.eta, axis=1), -1, 1)))
        doc.update({
            "noise_source": p.noise_source,
            "method": "gnss", "gnss_objective": p.objective_kind, "axis_estimator": p.estimator,
            "J_unit": "dimensionless, unit vectors" if p.objective_kind == "axis" else "deviance (-2 log L)",
            "sigma_method": self.sigma_method,
            "axis_residual_rms_deg": float(np.sqrt(np.mean(ang[p.valid] ** 2))),
            "misclassified_fraction": self.misclassified,
            # the noise floor of the axis residual
            "axis_expected_error_deg": math.degrees(float(self.axis_noise_rad)),
            "axis_variance_factor": float(self.axis_variance_factor),
            "axis_series": {"t_s": p.t_obs.tolist(), "estimate_O": p.eta.tolist(),
                            "fit_O": self.axis_fit.tolist(), "valid": p.valid.tolist(),
                            "n_tracked": p.tracked.sum(axis=1).tolist()},
        })
        return jsonable(doc)


# --------------------------------------------------------------------------
# the reconstruction


def gnss_minimum(problem, x, source):
    """The minimum at ``x``: J and the axis noise-floor statistic."""
    q0 = initial_quaternion(problem.pmap, x)
    J = float(problem.objective(x[None, :])[0])
    test = problem.axis_floor_test(x)
    return Minimum(x=np.array(x), J=J, J_raw=J, chi2=test.reduced, q0=q0, source=source,
                   p=test.p_value, dof=test.dof, noise_dof=test.noise_dof)


def axis_chi2_sum(sum_sq, sigma_axis):
    """``sum |zeta - eta|^2 / (sigma_a^2 / 2)``: the axis residuals' squares
    ``sum_sq`` over the variance of each of their two tangent components
    (:meth:`GnssProblem.axis_floor_test`)."""
    return sum_sq / (0.5 * max(sigma_axis, 1e-9) ** 2)


def gnss_candidate(problem, x, source, sigma_axis=None, variance=1.0):
    """A :class:`~workbench.fit.ambiguity.Candidate` of the ambiguity report at ``x``.

    ``chi2``: for the axis objective :func:`axis_chi2_sum` of ``J`` with
    ``sigma_axis``, the expected axis error of the best fit (default
    :attr:`GnssProblem.sigma_axis`, that of the last noise-floor test), over
    the variance factor ``c`` of correlated axis errors (``variance``; a
    Delta chi-square of correlated residuals is ``c`` times that of as many
    independent ones, :func:`~workbench.fit.noise_floor.correlated_chi2_p_value`); for
    the visibility objective the deviance ``J = -2 log L`` itself. The kept
    direction is the antenna axis in the orbital frame at the log epochs
    (``antenna_axis_O``).
    """
    x = np.asarray(x, dtype=float)
    sigma_axis = problem.sigma_axis if sigma_axis is None else sigma_axis
    zeta = problem.zeta(x[None, :])
    J = float(problem.objective(x[None, :])[0])
    if problem.objective_kind == "axis":
        chi2 = axis_chi2_sum(J, sigma_axis) / variance if math.isfinite(sigma_axis) else math.nan
    else:
        chi2 = J
    q, w = problem.histories(x[None, :])
    v = problem.pmap.values(x)
    return Candidate(source=source, chi2=chi2, J=J, q0=q[0, 0], omega0_B=w[0, 0],
                     values={n: v[n] for n in problem.pmap.free}, kept={"antenna_axis_O": zeta[0]})


def gnss_ambiguities(problem, x, minima, sigma_axis=None, variance=1.0):
    """The ambiguity report of a method-G fit at ``x``: its exact twin
    (:func:`axis_twin`, already among ``minima``) and the other distinct
    minima, every chi-square with the expected axis error ``sigma_axis`` and
    the variance factor ``variance`` of the fit at ``x`` (default
    :attr:`GnssProblem.sigma_axis`; :func:`gnss_candidate`)."""
    sigma_axis = problem.sigma_axis if sigma_axis is None else sigma_axis
    best = gnss_candidate(problem, x, "best", sigma_axis, variance)
    noise = ("expected axis error of the fit (parametric bootstrap), shared by two components per epoch"
             if problem.objective_kind == "axis" else "none: the deviance is -2 log L")
    return ambiguity_report(best, [gnss_candidate(problem, m.x, m.source, sigma_axis, variance)
                                   for m in minima[1:]],
                            noise=noise)


def axis_rotations(problem, x):
    """Candidates: ``x`` turned about the antenna axis at t0, which the axis series fixes
    no better than sunlight fixes the Sun line (``docs/design.md``, section 8)."""
    return rotations_about(problem.pmap, x, problem.zeta(x[None, :])[0, 0], ROTATION_STEP_DEG)


def reconstruct_gnss(case, log=None, on_generation=None, cancel=None, problem=None):
    """Reconstruct the attitude motion from a GNSS tracking log (method G).

    The published two-step method (``[gnss] objective = "axis"``): per-epoch
    antenna-axis estimates ``eta`` (``[gnss] axis_estimator``), then DE on
    ``J(b) = sum_t |zeta(t; b) - eta(t)|^2`` (``docs/design.md``, section 6). With
    ``objective = "visibility"`` DE fits the tracked / untracked pattern
    itself (:meth:`GnssProblem._deviance`). Then, as for method S: the best
    solution turned about the antenna axis at t0 in 30 deg steps, each
    polished; restarts until the axis residual reaches the estimator's
    expected error (:meth:`GnssProblem.axis_error_law`); a final polish and the
    covariance of :meth:`GnssProblem.estimate_covariance`.

    Parameters and return as :func:`workbench.methods.solar.reconstruct_solar`
    (``log`` is a :class:`workbench.io.telemetry.GnssLog`, ``problem`` a
    :class:`GnssProblem`); returns a :class:`GnssResult`.
    """
    t_start = time.perf_counter()
    problem = problem or build_gnss_problem(case, log)
    case, de, pmap, cancel, ev0 = fit_setup(problem, cancel)
    search = search_minima(problem, t_start, ev0, on_generation, cancel, gnss_minimum,
                           lambda x: axis_rotations(problem, x), "the antenna axis", "axis-rotation scan")
    # the covariance: GnssProblem.estimate_covariance (sandwich estimators)
    est = final_estimate(problem, search, cancel, gnss_minimum, "final polish")
    x, res, final = est.x, est.res, est.final
    # the expected axis error of the final estimate (its noise-floor test set it;
    # the twin's test below sets the problem's again)
    sigma_axis, variance = problem.sigma_axis, problem.axis_variance_factor
    twin_note = (" [exact twin: 180 deg about the antenna axis with the rates across it "
                 "reversed; no data on this axis can tell them apart]")
    minima = [final] + [m for m in search.minima[1:] if not _is_axis_twin(problem, final, m)]
    xt = axis_twin(problem, x)
    if xt is not None:
        minima.insert(1, gnss_minimum(problem, xt, "the best solution turned 180 deg about the antenna axis"
                                      + twin_note))
    ambiguities = None if cancel.is_set() else gnss_ambiguities(problem, x, minima, sigma_axis, variance)
    evaluations = problem.evaluations - ev0
    q, w = problem.histories(x[None, :])
    zeta = problem.zeta(x[None, :])[0]
    J = float(res @ res)
    sigma_fit = math.sqrt(J / max(problem.n_dof - pmap.n_free, 1))
    floor = final.at_floor
    message = search.message
    if not message:
        # the axis residuals, not ``res``: with objective "visibility" those are deviance residuals
        r_axis = problem.axis_residuals(problem.zeta(x[None, :]))[0]
        rms = math.degrees(math.sqrt(float(r_axis @ r_axis) / max(int(problem.valid.sum()), 1)))
        test = f"reduced chi-square {final.chi2:.2f} at {final.dof} dof, p = {final.p:.2g}"
        message = (f"axis residual {rms:.1f} deg RMS: at the estimator's error level ({test})" if floor else
                   f"fit did NOT reach the estimator's error level (axis residual {rms:.1f} deg RMS, "
                   f"{test} < {ACCEPT_P:g}); the solution may be a local minimum")
    return GnssResult(
        case=case, names=list(pmap.free), x=x, values=pmap.values(x), sigma=est.sigma,
        correlation=est.correlation, J=J, n_points=problem.n_points, sigma_fit=sigma_fit,
        chi2=final.chi2, floor_reached=bool(floor), generations=search.generations,
        evaluations=evaluations, wall_s=time.perf_counter() - t_start, history=search.history,
        minima=minima, t=problem.arc.t, q=q[0], omega_B=w[0], cancelled=cancel.is_set(),
        message=message, problem=problem, ambiguities=ambiguities,
        floor_p=final.p, floor_dof=final.dof, floor_noise_dof=final.noise_dof,
        axis_model_O=antenna_axis_orbital(q[0], problem.axis_B), axis_fit=zeta,
        axis_noise_rad=float(sigma_axis), axis_variance_factor=float(variance),
        misclassified=problem.misclassified(x),
        sigma_method=problem.sigma_method)


def _is_axis_twin(problem, a, b, tol_deg=2.0):
    """True when minimum ``b`` is ``a`` turned 180 deg about the body antenna axis.

    With the antenna on a principal axis (and the centre of pressure on it),
    that turn maps the dynamics onto themselves with the two other rate
    components reversed, and leaves the antenna axis history unchanged.
    """
    flip = quaternion_about_axis(problem.axis_B, math.pi)
    # a body-axis turn multiplies on the right: q' = q * q_b
    return math.degrees(float(quaternion_distance(quaternion_multiply(a.q0, flip), b.q0))) < tol_deg


def axis_twin(problem, x):
    """The exact twin of ``x`` (method G), or None when there is none.

    When the antenna lies on a principal axis ``k`` (and the centre of
    pressure on it, or drag is off), turning the body by 180 deg about that
    axis maps the gravity-gradient (and drag) dynamics onto themselves with
    the two other rate components reversed and leaves the antenna axis
    history unchanged: no visibility data can separate the two.
    Only when the three angles and the two reversed rates are free.
    """
    pmap = problem.pmap
    axis = np.asarray(problem.axis_B, dtype=float)
    k = int(np.argmax(np.abs(axis)))
    if np.sum(np.abs(axis) > 1e-12) != 1:
        return None
    d = np.asarray(problem.case.center_of_pressure_m, dtype=float)
    if "aero" in problem.case.torques and np.any(np.abs(np.delete(d, k)) > 1e-12):
        return None
    rates = [n for i, n in enumerate(("wx", "wy", "wz")) if i != k]
    if not all(n in pmap.free for n in rates) or not full_attitude_box(pmap):
        return None
    q0 = initial_quaternion(pmap, x)
    qt = quaternion_multiply(q0, quaternion_about_axis(axis, math.pi))
    xt = attitude_to_params(pmap, x, qt)
    for n in rates:
        j = pmap.free.index(n)
        xt[j] = -xt[j]
    lo, hi = pmap.lower, pmap.upper
    return xt if np.all((xt >= lo - 1e-12) & (xt <= hi + 1e-12)) else None


def twin_recovery_errors(result, truth, q0_true, axis_B=None):
    """:func:`recovery_errors` modulo the exact twin of method G.

    With the antenna on a principal axis ``k`` the truth turned 180 deg
    about that body axis, with the two other rate components reversed,
    gives the same antenna history (:func:`axis_twin`): visibility data
    cannot tell the two apart, so a fit is judged against whichever of the
    truth and its twin is closer in attitude at t0.

    Parameters
    ----------
    result : Result
    truth : dict
        True parameter values, SI.
    q0_true : ndarray (4,)
    axis_B : array_like (3,), optional
        Antenna axis in body axes (default ``result.case.antenna_axis``).

    Returns
    -------
    dict
        :func:`recovery_errors` of the closer one, plus ``twin`` (True when
        it is the twin). Without a twin (antenna off the principal axes)
        the plain errors with ``twin = False``.
    """
    axis = np.asarray(result.case.antenna_axis if axis_B is None else axis_B, dtype=float)
    plain = dict(recovery_errors(result, truth, q0_true), twin=False)
    if np.sum(np.abs(axis) > 1e-12) != 1:
        return plain
    k = int(np.argmax(np.abs(axis)))
    t = dict(truth)
    for i, n in enumerate(("wx", "wy", "wz")):
        if i != k:
            t[n] = -truth[n]
    # a body-axis turn multiplies on the right: q' = q * q_b
    q_twin = quaternion_multiply(np.asarray(q0_true, dtype=float), quaternion_about_axis(axis, math.pi))
    twin = dict(recovery_errors(result, t, q_twin), twin=True)
    return twin if twin["attitude_deg"] < plain["attitude_deg"] else plain
