"""Method S+G: one fit of the panel currents and the GNSS tracking log with one dynamics model.

Each method alone has a blind direction (``docs/design.md``, section 8):
method S cannot see a rotation about the Sun line when albedo and magnetic
signals are weak, and nothing in eclipse; method G cannot tell the motion
from its exact twin (180 deg about the antenna axis, the two other rates
reversed). The currents fix the Sun direction in body axes, the log the
antenna axis in the orbital frame: together they fix the attitude.

The fit minimises the sum of the two chi-squares, each data type whitened by
its own noise (the two likelihoods of independent data multiply):

    chi2(b) = sum_ik (r_ik / sigma_k)^2 + sum_t |zeta_t - eta_t|^2 / (c sigma_a^2 / 2)

with the per-panel current noise ``sigma_k`` (the case's, or the smoothing
spline's estimate) and the axis estimator's expected error ``sigma_a`` with
the variance factor ``c`` of its correlated errors on this geometry (the
parametric bootstrap of :meth:`workbench.methods.gnss.GnssProblem.axis_error_law`).
The free parameters are those of method S (method G's are among them);
the covariance is a sandwich of the two (:meth:`JointProblem.estimate_covariance`).
The search: the Sun-vector start of method S, turned about the Sun line and
to the antenna twin of each turn, polished on both data; when that misses
the noise floor of either part (or the currents give no Sun direction),
method G's own search on the log alone, its best minima and their twins
polished on both data (:func:`gnss_start`); then the DE search on the joint
chi-square, each of its runs turned the same way, or, on an arc without a
sunlit sample, about the antenna axis as method G's search turns its runs.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np
from scipy import stats

from workbench.core.errors import InputError
from workbench.core.forward import check_inertia
from workbench.core.frames import attitude_matrix, rotate
from workbench.core.sensors import antenna_axis_orbital
from workbench.fit.ambiguity import Candidate, ambiguity_report
from workbench.fit.attitude import initial_quaternion
from workbench.fit.noise_floor import ACCEPT_P
from workbench.fit.polish import polish, steps
from workbench.fit.results import FitResult, insert_after, jsonable
from workbench.fit.search import (
    Minimum,
    Search,
    final_estimate,
    fit_setup,
    merge_minima,
    progress_reporter,
    search_minima,
    start_minima,
)
from workbench.fit.statistics import central_jacobian, information_sigmas, two_data_covariance
from workbench.fit.sun_vector_start import MIN_ESTIMATES, fit_sun_series
from workbench.methods.gnss import (
    GnssProblem,
    axis_rotations,
    axis_twin,
    build_gnss_problem,
    gnss_minimum,
    read_case_log,
)
from workbench.methods.solar import (
    PARTNER_NFEV,
    SEARCH_PATHS,
    SUN_LINE_PARTNER_STEP_DEG,
    SUN_LINE_STEP_DEG,
    build_problem,
    floor_words,
    sun_line_rotations,
)
from workbench.methods.solar import Problem as SolarProblem


@dataclass
class JointData:
    """Already-read data of a method-S+G case: the currents and the tracked-satellite log."""

    currents: object       # workbench.io.telemetry.Telemetry
    log: object            # workbench.io.telemetry.GnssLog


@dataclass
class JointProblem:
    """A method-S+G fit: the method-S and method-G problems of one case, one parameter map.

    Has the interface the search, polish and covariance need (``case``,
    ``pmap``, ``arc``, ``objective``, ``raw_residuals``, ``grid_residuals``,
    ``fit_on``, ``evaluations``).

    Attributes
    ----------
    solar : workbench.methods.solar.Problem
    gnss : workbench.methods.gnss.GnssProblem
        Its ``pmap`` is the solar problem's.
    sigma_s : ndarray (k,)
        Current noise per panel, A.
    sigma_axis : float
        Expected error of the per-epoch axis estimates, rad (:meth:`weigh_axes`).
    axis_variance : float
        Their variance factor ``c`` (1: independent epochs).
    """

    solar: object
    gnss: object
    sigma_s: np.ndarray
    #: method G's parameter map of the log alone (the free parameters it can see)
    gnss_pmap: object = None
    sigma_axis: float = math.nan
    axis_variance: float = 1.0
    fit_on: str = "raw"
    #: how the sigmas were computed (:meth:`estimate_covariance`)
    sigma_method: str = ""
    #: (x as bytes, JointParts) of the last :func:`floor_parts`
    last_parts: tuple | None = field(default=None, repr=False)

    @property
    def case(self):
        return self.solar.case

    @property
    def pmap(self):
        return self.solar.pmap

    @property
    def arc(self):
        return self.solar.arc

    #: candidates integrated by method G's search of the log alone (:func:`gnss_start`)
    gnss_evaluations: int = 0

    @property
    def evaluations(self):
        """Candidates integrated (each once for each data type; method G's own search counted too)."""
        return self.solar.evaluations + self.gnss_evaluations

    @property
    def n_raw(self):
        return int(self.solar.use.sum()) + 2 * int(self.gnss.valid.sum())

    def weigh_axes(self, x):
        """Set :attr:`sigma_axis` and :attr:`axis_variance` from the axis estimator's
        error law on the motion ``x`` (:meth:`~workbench.methods.gnss.GnssProblem.axis_error_law`)."""
        rms, rho = self.gnss.axis_error_law(np.asarray(x, dtype=float))
        self.sigma_axis = max(rms, 1e-6)
        self.axis_variance = 1.0 + 2.0 * float(np.sum(np.square(rho)))

    def solar_residuals(self, X):
        """Whitened current residuals (S, m_used): ``r_ik / sigma_k``."""
        pr = self.solar
        col = np.broadcast_to(np.arange(pr.y_raw.shape[1]), pr.y_raw.shape)[pr.use]
        return pr.raw_residuals(X) / self.sigma_s[col][None, :]

    def gnss_residuals(self, X):
        """Whitened axis residuals (S, 3 n_valid): ``(zeta - eta) / sqrt(c sigma_a^2 / 2)``."""
        return self.gnss.axis_residuals(self.gnss.zeta(X)) / math.sqrt(0.5 * self.axis_variance
                                                                         * self.sigma_axis ** 2)

    def raw_residuals(self, X):
        """Both whitened residual vectors, concatenated (S, m_used + 3 n_valid)."""
        X = np.atleast_2d(X)
        return np.hstack([self.solar_residuals(X), self.gnss_residuals(X)])

    grid_residuals = raw_residuals

    def objective(self, X):
        """The joint chi-square of a population ``X`` (S, n_free)."""
        X = np.atleast_2d(X)
        r = self.raw_residuals(X)
        J = np.einsum("sk,sk->s", r, r)
        P = self.pmap.full(X)
        J[~check_inertia(P["lambda"], P["mu"])] = np.inf
        return J

    def histories(self, X):
        return self.solar.histories(X)

    def estimate_covariance(self, x, jac, res):
        """The covariance of the joint estimate: a sandwich of the two data types
        (:func:`workbench.fit.statistics.two_data_covariance`).

        The currents' part of it is the inverse-Fisher term of their known
        noise; the axis residuals' the Newey-West long-run covariance over
        the log epochs, as method G's own covariance
        (:meth:`workbench.methods.gnss.GnssProblem.estimate_covariance`):
        consecutive axis estimates share their satellites, so their errors
        are correlated, which the weight ``c sigma_a^2 / 2`` of the chi-square
        does not carry into the covariance. Sets :attr:`sigma_method`.
        """
        g = self.gnss
        m_g = 3 * int(g.valid.sum())
        dt = float(np.median(np.diff(g.t_obs))) if len(g.t_obs) > 1 else 1.0
        epoch = np.rint((g.t_obs - g.t_obs[0]) / dt).astype(int)
        m_s = len(res) - m_g
        cov, corr, lags = two_data_covariance(jac[:m_s], jac[m_s:], res[m_s:], np.repeat(epoch[g.valid], 3),
                                              n_data=2 * int(g.valid.sum()))
        self.sigma_method = (f"sandwich: the currents' information (their known noise) and a Newey-West "
                             f"long-run covariance of the axis residuals (Bartlett kernel, {lags} lags of "
                             f"{dt:g} s over {int(g.valid.sum())} epochs)")
        return cov, corr


def currents_part(problem):
    """The method-S problem of a prepared problem: itself (method S), its currents' part
    (method S+G), None for the others (no panel currents)."""
    if isinstance(problem, JointProblem):
        return problem.solar
    return problem if isinstance(problem, SolarProblem) else None


def log_part(problem):
    """The method-G problem of a prepared problem: itself (method G), its log's part
    (method S+G), None for the others (no tracked-satellite log)."""
    if isinstance(problem, JointProblem):
        return problem.gnss
    return problem if isinstance(problem, GnssProblem) else None


def _read_log(case, log_path):
    if not log_path.is_file():
        raise InputError(f"the GNSS log {log_path} does not exist", case.source, "key [gnss].log")
    return read_case_log(case, log_path)


def build_joint_problem(case, telemetry=None):
    """Read the currents and the log of a method-S+G case and prepare both problems.

    Parameters
    ----------
    case : workbench.io.case.Case
        ``method = "solar+gnss"``, with ``[telemetry].file`` (currents) and
        ``[gnss].log``.
    telemetry : JointData, optional
        Already-read data instead of the two files.

    Returns
    -------
    JointProblem
    """
    if case.start is None or case.duration_s is None:
        # both data types must be fitted on the same arc, from the same t = 0
        raise InputError("method solar+gnss needs [case].start and [case].duration_s (one arc for both "
                         "data types)", case.source, "key [case].start")
    if telemetry is not None and not isinstance(telemetry, JointData):
        raise TypeError("telemetry of method solar+gnss is a JointData (currents and log)")
    if telemetry is None and case.gnss_log is None:
        raise InputError("no tracked-satellite log: give [gnss].log", case.source, "key [gnss].log")
    solar = build_problem(case, None if telemetry is None else telemetry.currents)
    solar.fit_on = "raw"
    log = telemetry.log if telemetry is not None else _read_log(case, case.gnss_log)
    gnss = build_gnss_problem(case.replace(method="gnss", gnss_objective="axis"), log)
    # one parameter vector: method S's (A does not move the antenna axis; the dynamics,
    # the magnetic torque's p included, are integrated on the same grid from the same t = 0);
    # the log's own (without what it cannot see) for method G's search of :func:`gnss_start`
    gnss_pmap, gnss.pmap = gnss.pmap, solar.pmap
    noise = np.asarray(solar.noise_sigma, dtype=float)
    if not np.all(np.isfinite(noise)):
        # channels the spline cannot resolve: its own estimate, an upper bound there
        noise = np.where(np.isfinite(noise), noise, np.asarray(solar.resampled.noise_sigma, dtype=float))
    return JointProblem(solar=solar, gnss=gnss, sigma_s=noise, gnss_pmap=gnss_pmap)


def cramer_rao_bounds(problem, x):
    """Cramer-Rao sigmas of every free parameter at ``x`` (the truth, in a study), for
    the currents alone, the log alone and both.

    ``(J^T J)^-1`` of the whitened residuals at ``x``
    (:func:`workbench.fit.statistics.information_sigmas`): for Gaussian
    data with the noise of the weights, the smallest covariance an unbiased
    estimator can have (Kay, *Fundamentals of Statistical Signal Processing:
    Estimation Theory*, 1993, sec. 3.7). The axis part uses the chi-square's
    weight ``c sigma_a^2 / 2`` of the axis estimates, which are neither
    Gaussian nor independent: there it is the inverse information of the
    fit's own weights, a bound in that sense only. The two data sets are
    independent, so their informations add and the joint bound is never
    larger than either alone. A parameter not determined within its box (a
    sigma wider than the box, or no effect at all) is inf: any attitude angle
    of the currents on an arc wholly in shadow. The axis part uses the
    problem's current weights (:meth:`JointProblem.weigh_axes` at ``x`` first).

    Returns
    -------
    dict
        ``"solar"``, ``"gnss"``, ``"solar+gnss"`` -> {parameter: sigma} (SI).
    """
    x = np.asarray(x, dtype=float)
    widths = problem.pmap.upper - problem.pmap.lower

    def bound(resid):
        sig = information_sigmas(central_jacobian(resid, x, steps(problem.pmap)), widths)
        return dict(zip(problem.pmap.free, (float(s) for s in sig), strict=True))

    return {"solar": bound(problem.solar_residuals), "gnss": bound(problem.gnss_residuals),
            "solar+gnss": bound(problem.raw_residuals)}


@dataclass(frozen=True)
class JointParts:
    """The noise-floor tests of the two data types at one estimate."""

    solar: object          # FloorTest of the currents
    gnss: object           # FloorTest of the axis series

    @property
    def p_value(self):
        """Both together (Fisher's method, as the whiteness test joins the chi-square of method S)."""
        p = np.maximum([self.solar.p_value, self.gnss.p_value], 1e-300)
        return float(stats.combine_pvalues(p, method="fisher").pvalue)


def floor_parts(problem, x):
    """The noise-floor test of each data type at ``x``: method S's (with its
    whiteness test) and method G's (the bootstrap axis error).

    The last test is kept on the problem: the result asks again for the
    estimate's, which costs a bootstrap and a Jacobian."""
    key = np.asarray(x, dtype=float).tobytes()
    last = problem.last_parts
    if last is not None and last[0] == key:
        return last[1]
    pr = problem.solar
    r = pr.raw_currents(x[None, :])[0] - pr.y_raw
    jac = pr.residual_jacobian(x)
    solar = pr.floor_test(r, model_sigma=pr.model_error_sigma(x, jac=jac), jac=jac)
    parts = JointParts(solar=solar, gnss=problem.gnss.axis_floor_test(x))
    problem.last_parts = (key, parts)
    return parts


def joint_minimum(problem, x, source):
    """The minimum at ``x``: the joint chi-square, and both floor tests combined."""
    x = np.asarray(x, dtype=float)
    parts = floor_parts(problem, x)
    J = float(problem.objective(x[None, :])[0])
    dof = parts.solar.dof + parts.gnss.dof
    return Minimum(x=np.array(x), J=J, J_raw=J, chi2=(parts.solar.chi2_sum + parts.gnss.chi2_sum) / max(dof, 1),
                   q0=initial_quaternion(problem.pmap, x), source=source, p=parts.p_value, dof=dof)


def joint_rotations(problem, x):
    """Candidates: ``x`` turned about the Sun line at t0 (method S's blind direction)
    and the antenna twin of each turn (method G's), ``x`` itself first."""
    turns = sun_line_rotations(problem.solar, x)
    twins = [t for t in (axis_twin(problem.gnss, c) for c in turns) if t is not None]
    return np.vstack([turns] + twins) if twins else turns


def joint_turn_words(n_turns):
    """``describe(i)`` (:func:`workbench.fit.search.turned_minima`) of candidate ``i``
    of :func:`joint_rotations`: one of its ``n_turns`` turns about the Sun line,
    from ``i = n_turns`` on the antenna twin of one."""
    def describe(i):
        turn = i % n_turns
        words = f"turned {turn * SUN_LINE_STEP_DEG:.0f} deg about the Sun line" if turn else ""
        if i < n_turns:
            return words
        return f"{words}, its antenna twin" if words else "its antenna twin"
    return describe


def joint_candidate(problem, x, source):
    """A :class:`~workbench.fit.ambiguity.Candidate` of the ambiguity report: the
    joint chi-square; kept directions the Sun in body axes at the lit grid
    times and the antenna axis in the orbital frame at the log epochs."""
    x = np.asarray(x, dtype=float)
    q, w = problem.histories(x[None, :])
    lit = problem.arc.illum > 0.5
    v = problem.pmap.values(x)
    J = float(problem.objective(x[None, :])[0])
    return Candidate(source=source, chi2=J, J=J, q0=q[0, 0], omega0_B=w[0, 0],
                     values={n: v[n] for n in problem.pmap.free},
                     kept={"sun_B": rotate(attitude_matrix(q[0][lit]), problem.arc.sun_O[lit]),
                           "antenna_axis_O": problem.gnss.zeta(x[None, :])[0]})


def joint_ambiguities(problem, x, minima):
    """The ambiguity report of a joint fit: the blind partners of each method alone
    (the Sun-line turns of method S, the antenna twin of method G), each polished
    on both data, and the other distinct minima of the search."""
    cands = [(c, f"the best solution turned {(i + 1) * SUN_LINE_PARTNER_STEP_DEG:.0f} deg about the Sun line")
             for i, c in enumerate(sun_line_rotations(problem.solar, x, step_deg=SUN_LINE_PARTNER_STEP_DEG)[1:])]
    twin = axis_twin(problem.gnss, x)
    if twin is not None:
        cands.append((twin, "the antenna twin: 180 deg about the antenna axis, two rates reversed"))
    found = [joint_candidate(problem, polish(problem, c, on="raw", max_nfev=PARTNER_NFEV)[0], label + ", polished")
             for c, label in cands]
    found += [joint_candidate(problem, m.x, m.source) for m in minima[1:]]
    return ambiguity_report(joint_candidate(problem, x, "best"), found,
                            noise="each data type's own: the panels' current noise and the axis "
                                  "estimator's expected error")


#: How many of method G's distinct minima (each with its antenna twin) :func:`gnss_start` polishes on both data.
GNSS_STARTS = 3

#: The joint search's paths beyond method S's (:data:`workbench.methods.solar.SEARCH_PATHS`).
JOINT_PATHS = {
    "gnss": "sun-vector, then method G's search",
    "fallback": "sun-vector, then method G's search, then differential evolution",
    "no-sun": "method G's search: fewer than three non-coplanar lit normals",
    "no-sun fallback": "method G's search, then differential evolution: fewer than three non-coplanar lit normals",
}


def rescore(problem, minima):
    """The minima with their joint chi-square under the problem's current weights, best first
    (:meth:`JointProblem.weigh_axes` changes J, not the floor tests)."""
    if not minima:
        return []
    J = problem.objective(np.array([m.x for m in minima]))
    return sorted((replace(m, J=float(v), J_raw=float(v)) for m, v in zip(minima, J, strict=True)),
                  key=lambda m: m.J)


def gnss_start(problem, x_start, t_start, ev0, on_generation, cancel):
    """Method G's two-step start feeding the joint search.

    Method G's own search on the log alone (its free parameters, its turns
    about the antenna axis, its noise-floor test: as
    :func:`workbench.methods.gnss.reconstruct_gnss` runs it); then its
    :data:`GNSS_STARTS` best distinct minima and the antenna twin of each,
    the parameters the log cannot see (the albedo A) taken from ``x_start``,
    polished on both data with the axis weight of method G's best.

    Returns
    -------
    workbench.fit.search.Search
        The joint minima, best first; ``history`` the joint chi-square of
        method G's best at each of its DE generations (its own J is in
        other units), ``generations`` its generations.
    """
    g = replace(problem.gnss, pmap=problem.gnss_pmap)
    g.evaluations = 0
    base = problem.pmap.values(x_start)

    def joint_x(x_g):
        # only the log's free parameters: the ones it fixed (A) are the start's
        return problem.pmap.vector({**base, **dict(zip(g.pmap.free, x_g, strict=True))})

    if math.isnan(problem.sigma_axis):
        problem.weigh_axes(x_start)
    history = []

    def progress(p):
        # method G's progress in the joint problem's terms: its best completed, the joint chi-square
        x = joint_x(g.pmap.vector(p.best))
        J = float(problem.objective(x[None, :])[0])
        if p.stage == "de":
            history.append((p.generation, J))
        if on_generation is not None:
            on_generation(replace(p, best=problem.pmap.values(x), best_J=J,
                                  evaluations=problem.evaluations - ev0 + g.evaluations))

    search_g = search_minima(g, t_start, 0, progress, cancel, gnss_minimum, lambda v: axis_rotations(g, v),
                             "the antenna axis", "method G's axis-rotation scan")
    problem.gnss_evaluations += g.evaluations
    report = progress_reporter(problem, t_start, ev0, on_generation,
                               {"restart": 0, "generations": search_g.generations})
    starts = []
    for m in search_g.minima[:GNSS_STARTS]:
        x = joint_x(m.x)
        starts.append((x, f"method G's {m.source}"))
        twin = axis_twin(problem.gnss, x)
        if twin is not None:
            starts.append((twin, f"method G's {m.source}, its antenna twin"))
    found = []
    if not cancel.is_set():
        problem.weigh_axes(starts[0][0])
    for x, source in starts:
        if cancel.is_set():
            break
        found.append(joint_minimum(problem, polish(problem, x, on="raw")[0], source + ", polished on both data"))
    if not found:
        found.append(joint_minimum(problem, starts[0][0], "method G's search (cancelled)"))
    minima: list = []
    merge_minima(minima, found)
    report("polish on both data", minima[0].x, minima[0].J)
    return Search(minima=minima, history=history, generations=search_g.generations,
                  message=search_g.message, report=report)


@dataclass(kw_only=True)
class JointResult(FitResult):
    """The outcome of :func:`reconstruct_joint` (method S+G).

    ``J`` is the joint chi-square over ``n_points`` residual components
    (the currents used and three components per axis estimate).

    Attributes
    ----------
    model_raw : ndarray (m, k)
        Model currents at the raw sample times, A.
    model_grid : ndarray (g, k)
        Model currents on the model grid, A.
    axis_fit : ndarray (n, 3)
        Model antenna axis at the log epochs, orbital frame.
    axis_model_O : ndarray (g, 3)
        Model antenna axis on the model grid.
    parts : dict
        Per data type: its chi-square, degrees of freedom and noise-floor p-value.
    search_path : str
    """

    model_raw: np.ndarray
    model_grid: np.ndarray
    axis_fit: np.ndarray
    axis_model_O: np.ndarray
    parts: dict
    search_path: str = SEARCH_PATHS["de"]
    sigma_method: str = ""

    def to_json(self):
        """The result JSON document of ``docs/formats.md`` with the method-S+G fields."""
        doc = self._document()
        doc = insert_after(doc, "history", {"search_path": self.search_path})
        p = self.problem
        doc.update({
            "method": "solar+gnss",
            "J_unit": "chi-square (each data type over its own noise)",
            "parts": self.parts,
            "noise_sigma_a": [float(s) for s in p.sigma_s] if p is not None else None,
            "axis_expected_error_deg": math.degrees(p.sigma_axis) if p is not None else None,
            "axis_variance_factor": p.axis_variance if p is not None else None,
            "sigma_method": self.sigma_method,
        })
        return jsonable(doc)


def reconstruct_joint(case, telemetry=None, on_generation=None, cancel=None, problem=None):
    """Reconstruct the attitude motion from panel currents and a GNSS log together (method S+G).

    Parameters and return as :func:`workbench.methods.solar.reconstruct_solar`
    (``telemetry`` is a :class:`JointData`, ``problem`` a :class:`JointProblem`);
    returns a :class:`JointResult`.
    """
    t_start = time.perf_counter()
    problem = problem or build_joint_problem(case, telemetry)
    case, de, pmap, cancel, ev0 = fit_setup(problem, cancel)

    if np.any(problem.solar.samples.illum > 0.5):
        def rotations(v):
            return joint_rotations(problem, v)
        axis = "the Sun line and the antenna axis"
        describe = joint_turn_words(len(sun_line_rotations(problem.solar, 0.5 * (pmap.lower + pmap.upper))))
    else:
        # no sunlit sample: the currents fix nothing of the attitude, and the blind
        # direction left is method G's, the turn about the antenna axis
        def rotations(v):
            return axis_rotations(problem.gnss, v)
        axis = "the antenna axis"
        describe = None
    est, path, earlier = None, SEARCH_PATHS["de"], []
    series = problem.solar.sun_series()
    x_start = 0.5 * (pmap.lower + pmap.upper)
    if de.start == "sun-vector":
        sun = series.n >= MIN_ESTIMATES
        if sun:
            x_start, _ = fit_sun_series(problem.solar, series, cancel)
            problem.weigh_axes(x_start)
            search = start_minima(problem, x_start, t_start, ev0, on_generation, cancel, joint_minimum, rotations,
                                  axis, f"sun-vector fit ({series.n} Sun directions)", "sun-vector scan",
                                  until_floor=True, describe=describe)
            est = final_estimate(problem, search, cancel, joint_minimum, "polish on both data", on="raw")
            path = SEARCH_PATHS["sun-vector"]
        if not sun or not (est.final.at_floor or cancel.is_set()):
            # the other method's two-step start: method G's search on the log alone
            earlier = est.search.minima if est is not None else []
            search = gnss_start(problem, x_start, t_start, ev0, on_generation, cancel)
            if not cancel.is_set():
                problem.weigh_axes(search.minima[0].x)
            # every candidate's J under the same weights
            candidates = rescore(problem, search.minima + earlier)
            search.minima[:] = []
            merge_minima(search.minima, candidates)
            est = final_estimate(problem, search, cancel, joint_minimum, "polish on both data", on="raw")
            path = JOINT_PATHS["gnss" if sun else "no-sun"]
            earlier = search.minima
            if not (est.final.at_floor or cancel.is_set()):
                est, path = None, JOINT_PATHS["fallback" if sun else "no-sun fallback"]
    if est is None:
        if math.isnan(problem.sigma_axis):
            problem.weigh_axes(x_start)
        search = search_minima(problem, t_start, ev0, on_generation, cancel, joint_minimum, rotations, axis,
                               "rotation scan", describe=describe)
        # the starts' minima stay candidates (scored under the same weights): the best of all is the estimate
        merge_minima(search.minima, rescore(problem, earlier))
        est = final_estimate(problem, search, cancel, joint_minimum, "polish on both data", on="raw")
    # the axis weight at the estimate itself, and the polish again with it: J, the
    # sigmas and the floor test are then all of the weights the result reports
    if not cancel.is_set():
        problem.weigh_axes(est.x)
        est.search.minima[:] = rescore(problem, est.search.minima)
        est = final_estimate(problem, est.search, cancel, joint_minimum, "polish on both data", on="raw",
                             label="")
    search, x, final = est.search, est.x, est.final
    parts = floor_parts(problem, x)
    ambiguities = None if cancel.is_set() else joint_ambiguities(problem, x, search.minima)
    q, w = problem.histories(x[None, :])
    J = float(est.res @ est.res)
    n = len(est.res)
    floor = final.at_floor
    s_test = floor_words(replace(final, chi2=parts.solar.reduced, dof=parts.solar.dof, p=parts.solar.p_value,
                                 chi2_p=parts.solar.chi2_p, whiteness_p=parts.solar.whiteness_p))
    g_test = f"reduced chi-square {parts.gnss.reduced:.2f} at {parts.gnss.dof} dof, p = {parts.gnss.p_value:.2g}"
    message = search.message or (
        f"fit {'reached' if floor else 'did NOT reach'} the noise floor of both data (p = {final.p:.2g}"
        f"{'' if floor else f' < {ACCEPT_P:g}'}; currents: {s_test}; GNSS axes: {g_test})"
        + ("" if floor else "; the solution may be a local minimum"))
    if de.start != "de":
        message = f"{message}; search path: {path}"
    zeta = problem.gnss.zeta(x[None, :])[0]
    return JointResult(
        case=case, names=list(pmap.free), x=x, values=pmap.values(x), sigma=est.sigma,
        correlation=est.correlation, J=J, n_points=n, sigma_fit=math.sqrt(J / max(n - pmap.n_free, 1)),
        chi2=final.chi2, floor_reached=bool(floor), generations=search.generations,
        evaluations=problem.evaluations - ev0, wall_s=time.perf_counter() - t_start, history=search.history,
        minima=search.minima, t=problem.arc.t, q=q[0], omega_B=w[0], cancelled=cancel.is_set(),
        message=message, problem=problem, ambiguities=ambiguities,
        floor_p=final.p, floor_dof=final.dof, floor_noise_dof=math.inf,
        model_raw=problem.solar.raw_currents(x[None, :])[0], model_grid=problem.solar.grid_currents(x[None, :])[0],
        axis_fit=zeta,
        axis_model_O=antenna_axis_orbital(q[0], problem.gnss.axis_B),
        parts={"currents": {"chi2_reduced": parts.solar.reduced, "dof": parts.solar.dof,
                            "noise_floor_p": parts.solar.p_value, "chi2_p": parts.solar.chi2_p,
                            "residual_whiteness_p": parts.solar.whiteness_p},
               "gnss_axes": {"chi2_reduced": parts.gnss.reduced, "dof": parts.gnss.dof,
                             "noise_floor_p": parts.gnss.p_value}},
        search_path=path, sigma_method=problem.sigma_method)
