"""Method S: the attitude motion from solar-panel currents.

The published method (``docs/design.md``, sections 1 and 5): minimise

    J(b) = sum_k sum_i (I_ki - I^_ki(b))^2

over the smoothed, resampled currents with differential evolution
(rand/1/bin, N = 140, F = 0.5, CR = 0.9), which needs only bounds; or, with
the robust strategy, over the raw samples with restarts, the scan about the
Sun line and a noise-floor test (:mod:`workbench.fit.search`). A final
least-squares polish on the raw samples (the maximum-likelihood estimate
for white noise) gives the covariance from its Jacobian, scaled by the
residual.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from datetime import timedelta
from pathlib import Path

import numpy as np
from scipy.stats import chi2 as chi2_distribution

from workbench.core.arc import arc_grid, prepare_arc
from workbench.core.environment import SHADOW_RADIUS_BAND_M, check_arc_epoch, shadow_edge
from workbench.core.errors import InputError
from workbench.core.forward import ParameterMap, attitude_at, attitude_histories, check_inertia, model_currents
from workbench.core.frames import (
    attitude_matrix,
    euler_from_quaternion,
    quaternion_distance,
    quaternion_from_euler,
    rotate,
    wrap_angle,
)
from workbench.core.sensors import panel_currents_batch
from workbench.fit.ambiguity import Candidate, ambiguity_report
from workbench.fit.attitude import full_attitude_box, initial_quaternion, rotations_about, wrap_free
from workbench.fit.noise_floor import ACCEPT_P, channel_floor_test, unabsorbed_model_error, von_neumann_dof
from workbench.fit.outliers import Outliers, find_outliers
from workbench.fit.polish import polish, steps
from workbench.fit.results import FitResult, insert_after, jsonable
from workbench.fit.search import (
    ROTATION_STEP_DEG,
    Minimum,
    Search,
    continuation_windows,
    continue_search,
    continued_minimum,
    final_estimate,
    fit_setup,
    progress_reporter,
    run_de,
    search_minima,
    start_minima,
)
from workbench.fit.shooting import propagated_covariances, shoot, states_backward, two_sided_states
from workbench.fit.statistics import central_jacobian, covariance, mahalanobis2, offset_covariance
from workbench.fit.sun_vector_start import MIN_ESTIMATES, fit_sun_series, sun_vector_series
from workbench.io.case import Parameter
from workbench.io.telemetry import read_telemetry_csv, smooth_and_resample

#: Angles tried about the Sun line at t0 (``docs/design.md``, section 8).
SUN_LINE_STEP_DEG = ROTATION_STEP_DEG

#: The albedo the model error of a fit without albedo is computed with when the
#: case names none (no [truth] A, A not fixed): the Earth's global mean,
#: a0 = 0.303 of North, Cahalan and Coakley 1981 (``docs/design.md``, section 5).
REFERENCE_ALBEDO = 0.3

#: The best fit's Sun-line partners of the ambiguity report: turned by
#: multiples of this angle (deg) about the Sun line at t0.
SUN_LINE_PARTNER_STEP_DEG = 90.0

#: Function evaluations of the brief polish of each Sun-line partner. Measured
#: on 25 minutes of the sample case (seed 3, albedo and magnetic torque on): 10, 25
#: and 60 end at the same partners; with 10 the report costs about 2 s on the
#: whole 68-minute sample case.
PARTNER_NFEV = 10


# --------------------------------------------------------------------------
# the problem


@dataclass
class Problem:
    """Everything a fit needs, computed once: data, arc and parameter map.

    Attributes
    ----------
    case : workbench.io.case.Case
    pmap : workbench.core.forward.ParameterMap
    arc : workbench.core.arc.Arc
        The model grid (DE objective) and its environment.
    y : ndarray (n, k)
        Smoothed, resampled currents on the model grid, NaN where missing.
    w : ndarray (n, k)
        1 where ``y`` is measured, else 0.
    samples : workbench.core.arc.Arc
        The geometry at the raw sample times (for the polish and statistics).
    y_raw : ndarray (m, k)
        Raw currents at the sample times, NaN where missing.
    noise_sigma : ndarray (k,)
        Noise of each channel estimated from the data, A.
    noise_dof : ndarray (k,)
        Degrees of freedom of ``noise_sigma`` (``inf``: given by the case;
        NaN: estimated from the fit's residuals).
    omitted_albedo : float or None
        For a fit without albedo (a deliberately simplified model), the
        albedo A of the current it leaves out, whose unabsorbed part enters
        the noise-floor test as a model error (:meth:`model_error_sigma`).
    telemetry : object
        The telemetry as read (for display).
    resampled : object
        The smoothing result (for display).
    edge : ndarray of bool (m,), optional
        Raw samples at the shadow edge (:func:`workbench.core.environment.shadow_edge`):
        weighted out of the raw-sample objective, the polish, the chi-square
        and the covariance.
    outliers : ndarray of bool (m, k), optional
        Raw residuals left out by the outlier test (:func:`find_sample_outliers`),
        set by the final estimate of :func:`reconstruct_solar`.
    """

    case: object
    pmap: ParameterMap
    arc: object
    y: np.ndarray
    w: np.ndarray
    samples: object
    y_raw: np.ndarray
    noise_sigma: np.ndarray
    noise_source: str = "case"
    noise_dof: np.ndarray | None = None
    omitted_albedo: float | None = None
    fit_on: str = "smoothed"
    telemetry: object = None
    resampled: object = None
    #: forward-model evaluations (candidates integrated) so far
    evaluations: int = 0
    edge: np.ndarray | None = None
    outliers: np.ndarray | None = None
    #: the raw-sample geometry with the Lambertian albedo terms (:meth:`omitted_currents`),
    #: prepared on first use; not copied by ``dataclasses.replace``
    lambert_samples: object = field(default=None, init=False, repr=False, compare=False)
    #: the end of the arc continuation's window, s (:func:`workbench.fit.search.continued_minimum`):
    #: the raw samples after it are not used; None: the whole arc
    continuation_end_s: float | None = None
    #: the Sun directions of the lit samples (:meth:`sun_series`), computed on first use
    sun_series_cache: object = field(default=None, init=False, repr=False, compare=False)

    def sun_series(self):
        """The Sun direction in body axes per lit raw sample
        (:func:`workbench.fit.sun_vector_start.sun_vector_series`), computed once:
        the fit's start, the live view and the Result tab read the same series."""
        if self.sun_series_cache is None:
            self.sun_series_cache = sun_vector_series(self)
        return self.sun_series_cache

    @property
    def n_points(self):
        return int(self.w.sum())

    @property
    def n_raw(self):
        """Raw residuals the fit uses (measured, not at the shadow edge, not left out)."""
        return int(self.use.sum())

    @property
    def tested(self):
        """(m, k) bool: measured raw residuals off the shadow edge (what the outlier test sees),
        inside the continuation's window (:attr:`continuation_end_s`)."""
        ok = np.isfinite(self.y_raw)
        if self.edge is not None:
            ok &= ~self.edge[:, None]
        if self.continuation_end_s is not None:
            ok &= (self.samples.t <= self.continuation_end_s)[:, None]
        return ok

    @property
    def use(self):
        """(m, k) bool: the raw residuals the fit and its statistics use."""
        ok = self.tested
        if self.outliers is not None:
            ok &= ~self.outliers
        return ok

    def __post_init__(self):
        # sample times that fall on the model grid need no interpolation
        h = self.arc.t[1] - self.arc.t[0]
        k = np.rint((self.samples.t - self.arc.t[0]) / h).astype(int)
        on = np.all(np.abs(self.samples.t - self.arc.t[0] - k * h) < 1e-6) and \
            np.all((k >= 0) & (k < len(self.arc.t)))
        self._on_grid = k if on else None

    def objective(self, X):
        """J of a population ``X`` (S, n_free), A^2, on the fitted series.

        The smoothed grid (``docs/design.md``, section 5, the published
        method) or, when ``fit_on == "raw"``, the raw samples.
        """
        X = np.atleast_2d(X)
        P = self.pmap.full(X)
        if self.fit_on == "raw":
            r = np.where(self.use, self.raw_currents(X) - np.nan_to_num(self.y_raw), 0.0)
        else:
            cur = self.grid_currents(X)
            r = np.where(self.w > 0, cur - np.nan_to_num(self.y), 0.0)
        J = np.einsum("snk,snk->s", r, r)
        # unphysical inertia (possible when lambda and mu are both free)
        J[~check_inertia(P["lambda"], P["mu"])] = np.inf
        return J

    def histories(self, X):
        """Attitude and rate histories (S, n, 4), (S, n, 3) on the model grid."""
        return attitude_histories(self.arc, self.case, self.pmap.full(np.atleast_2d(X)))

    def grid_currents(self, X):
        """Model currents (S, n, k) on the model grid."""
        X = np.atleast_2d(X)
        self.evaluations += len(X)
        return model_currents(self.arc, self.case, self.pmap.full(X))

    def _sample_attitudes(self, P):
        """Quaternions (S, m, 4) at the raw sample times of the full parameters ``P``."""
        self.evaluations += len(P["wx"])
        q, w = attitude_histories(self.arc, self.case, P)
        if self._on_grid is not None:
            return q[:, self._on_grid]
        return attitude_at(self.arc, q, w, self.samples.t)

    def sample_sun_B(self, X):
        """Model Sun directions in body axes (S, m, 3) at the raw sample times."""
        qs = self._sample_attitudes(self.pmap.full(np.atleast_2d(X)))
        return rotate(attitude_matrix(qs), self.samples.sun_O)

    def raw_currents(self, X):
        """Model currents (S, m, k) at the raw sample times."""
        P = self.pmap.full(np.atleast_2d(X))
        qs = self._sample_attitudes(P)
        s = self.samples
        return panel_currents_batch(qs, s.sun_O, s.illum, self.case.panels, self.case.imax_a,
                                    P["A"], s.albedo_model, s.albedo_terms)

    def omitted_currents(self, x):
        """The Lambertian albedo current (m, k) at ``x`` that a fit without albedo leaves
        out, with A = :attr:`omitted_albedo` (``docs/design.md``, section 9)."""
        if self.lambert_samples is None:
            self.lambert_samples = prepare_arc(self.case, epoch=self.samples.epoch, t=self.samples.t,
                                               albedo_model="lambert")
        s = self.lambert_samples
        qs = self._sample_attitudes(self.pmap.full(np.atleast_2d(x)))
        args = (qs, s.sun_O, s.illum, self.case.panels, self.case.imax_a)
        lit = panel_currents_batch(*args, np.array([self.omitted_albedo]), s.albedo_model, s.albedo_terms)
        dark = panel_currents_batch(*args, np.zeros(1), s.albedo_model, s.albedo_terms)
        return (lit - dark)[0]

    def model_error_sigma(self, x, use=None, jac=None):
        """Model-error sigma per channel (k,) of a fit without albedo at ``x``, A.

        The albedo current left out (:meth:`omitted_currents`) minus what
        the free parameters absorb of it, linearised at ``x``
        (:func:`workbench.fit.noise_floor.unabsorbed_model_error`); per channel
        ``b_k^2 = sum_i (M g)_ki^2 / (n_k (1 - n_free / n))`` over the raw
        residuals where ``use`` (default :attr:`use`), the rows of the test
        it enters (``jac``: their :meth:`residual_jacobian`, if already
        computed). None when the model is not simplified.
        """
        if self.omitted_albedo is None:
            return None
        valid = self.use if use is None else np.asarray(use, dtype=bool)
        g = self.omitted_currents(x)
        if jac is None:
            jac = self.residual_jacobian(x, valid)
        mg = np.full(g.shape, np.nan)
        mg[valid] = unabsorbed_model_error(jac, g[valid])
        n_k = valid.sum(axis=0)
        share = 1.0 - self.pmap.n_free / max(int(valid.sum()), 1)
        return np.sqrt(np.nansum(mg ** 2, axis=0) / np.maximum(n_k * share, 1.0))

    def raw_residuals(self, X, use=None):
        """Residuals (S, m_used) model - measured at the raw samples where ``use``
        (default :attr:`use`)."""
        return (self.raw_currents(X) - np.nan_to_num(self.y_raw))[:, self.use if use is None else use]

    def grid_residuals(self, X):
        """Residuals (S, n_valid) on the smoothed grid."""
        valid = self.w > 0
        return (self.grid_currents(X) - np.nan_to_num(self.y))[:, valid]

    def effective_noise(self, residuals=None, use=None):
        """Noise sigma per channel, filling unknown channels from residuals (m, k)
        (those where ``use``, default :attr:`use`)."""
        sig = self.noise_sigma
        if np.any(~np.isfinite(sig)):
            if residuals is None:
                raise ValueError("residuals are needed for channels without a noise estimate")
            r = np.where(self.use if use is None else use, residuals, np.nan)
            sig = np.where(np.isfinite(sig), sig, residual_noise_sigma(self.samples.t, r))
        return sig

    def chi2(self, residuals, use=None):
        """Reduced chi-square ``sum (r / sigma_k)^2 / (m - n_free)`` of raw residuals.

        ``residuals`` (m, k), NaN where missing; only those where ``use``
        (default :attr:`use`) count, in the sum and in ``m``. Channels with
        no noise estimate take the successive-difference estimate of these
        residuals (:func:`residual_noise_sigma`).
        """
        use = self.use if use is None else use
        r = np.where(use, residuals, np.nan)
        # the chi-square alone: the whiteness test is not needed for it
        return channel_floor_test(r, self.effective_noise(residuals, use), self.pmap.n_free,
                                  self.effective_noise_dof(r)).reduced

    def effective_noise_dof(self, residuals):
        """Degrees of freedom (k,) of :meth:`effective_noise`: the case's (``inf``),
        the spline's residual dof, or von Neumann's for the residual estimate
        (``residuals`` (m, k), NaN where not used)."""
        nu = np.full(len(self.noise_sigma), math.inf) if self.noise_dof is None else \
            np.asarray(self.noise_dof, dtype=float)
        fill = ~np.isfinite(self.noise_sigma) | np.isnan(nu)
        n_k = np.isfinite(residuals).sum(axis=0)
        return np.where(fill, [von_neumann_dof(n) for n in n_k], nu)

    def floor_test(self, residuals, use=None, model_sigma=None, jac=None):
        """The noise-floor test (:func:`workbench.fit.noise_floor.channel_floor_test`)
        of raw residuals (m, k) where ``use`` (default :attr:`use`): the
        channels' noise and its degrees of freedom, and, for a fit without
        albedo, its model-error sigma ``model_sigma`` (k,) (:meth:`model_error_sigma`).
        With the whiteness test of the residuals: a neighbouring wrong
        motion can match the currents' size of misfit yet leave its
        residuals following each other in a pattern (measured in
        ``docs/validation.md``, "The whiteness test of method S"); ``jac``,
        the Jacobian of :meth:`raw_residuals` where ``use``, gives the
        correlation the fit itself leaves in them. Not with a model error:
        the part of the left-out albedo the fit cannot absorb is a smooth
        curve, not white noise."""
        use = self.use if use is None else use
        r = np.where(use, residuals, np.nan)
        return channel_floor_test(r, self.effective_noise(residuals, use), self.pmap.n_free,
                                  self.effective_noise_dof(r), model_sigma, whiteness=model_sigma is None,
                                  jac=jac)

    def sample_span(self):
        """(first, last) time of the samples the fit uses, s (the arc continuation's span)."""
        t = np.asarray(self.samples.t)[np.any(self.tested, axis=1)]
        return (float(t[0]), float(t[-1])) if len(t) else (0.0, float(self.arc.t[-1]))

    def residual_jacobian(self, x, use=None):
        """Jacobian (m_used, n_free) of :meth:`raw_residuals` where ``use`` at ``x``
        (central differences, one batched model call)."""
        valid = self.use if use is None else np.asarray(use, dtype=bool)
        return central_jacobian(lambda X: self.raw_residuals(X, valid), np.asarray(x, dtype=float),
                                steps(self.pmap))

    def find_outliers(self, residuals):
        """The outlier test (:func:`workbench.fit.outliers.find_outliers`) on raw
        residuals (m, k) over the :attr:`tested` ones, each over its channel's noise sigma."""
        tested = self.tested
        sig = self.effective_noise(residuals, tested)
        return find_outliers(np.where(tested, residuals / sig[None, :], np.nan))


def _read_case_telemetry(case):
    """The telemetry CSV the case names, with the plausible current range checked."""
    if case.telemetry_file is None:
        raise InputError("no telemetry: give [telemetry].file or --telemetry", case.source,
                         "key [telemetry].file")
    if not Path(case.telemetry_file).is_file():
        raise InputError(f"the telemetry file {case.telemetry_file} does not exist", case.source,
                         "key [telemetry].file")
    return read_telemetry_csv(case.telemetry_file, case.panel_columns, time_column=case.time_column,
                              epoch=case.start, source=str(case.telemetry_file), **current_limits(case))


def build_problem(case, telemetry=None, albedo_model=None):
    """Read and preprocess the telemetry and prepare the arc (method S).

    Parameters
    ----------
    case : workbench.io.case.Case
    telemetry : workbench.io.telemetry.Telemetry, optional
        Already-read telemetry; by default ``case.telemetry_file`` is read.
    albedo_model : str, optional
        Override the case's albedo model.

    Returns
    -------
    Problem
    """
    if case.telemetry_format == "birds":
        raise InputError("BIRDS telemetry has relative times only and no orbit: use "
                         "[case].frame = \"inertial-sun\" (the free-tumbler model)", case.source,
                         "key [case].frame")
    original = case
    case = fix_dead_parameters(case, albedo_model or case.albedo)
    _check_inertia_box(case)
    if telemetry is None:
        telemetry = _read_case_telemetry(case)
    epoch = case.start or telemetry.epoch
    if case.start is None:      # else checked with the case
        try:
            check_arc_epoch(epoch, case.duration_s or float(telemetry.t_s[-1]),
                            igrf="magnetic" in case.torques and case.magnetic_field == "igrf")
        except InputError as e:
            raise InputError(e.message, telemetry.source, "column " + case.time_column) from None
    # sample times relative to the arc start
    t_raw = np.asarray(telemetry.t_s, dtype=float) + (telemetry.epoch - epoch).total_seconds()
    y_raw = np.asarray(telemetry.currents, dtype=float)
    if case.window_s is not None:
        t_first = t_raw[0]
        keep = (t_raw >= t_first + case.window_s[0]) & (t_raw <= t_first + case.window_s[1])
        t_raw, y_raw = t_raw[keep], y_raw[keep]
    duration = case.duration_s if case.duration_s is not None else float(t_raw[-1])
    keep = (t_raw >= -1e-9) & (t_raw <= duration + 1e-9)
    n_free = ParameterMap(case.parameters).n_free
    if keep.sum() < 4:
        # either file may be wrong: name both
        raise InputError(f"only {int(keep.sum())} telemetry samples fall inside the arc (0 .. "
                         f"{duration:.0f} s from {epoch.isoformat()}, set by [case].start and "
                         f"duration_s of {case.source}): too few for {n_free} free parameters; "
                         "lengthen the arc or fix parameters", telemetry.source)
    t_raw, y_raw = t_raw[keep], y_raw[keep]
    t = arc_grid(duration, case.step_s)
    # no sample beyond the last grid point (the model is not extrapolated)
    keep = t_raw <= t[-1] + 1e-9
    t_raw, y_raw = t_raw[keep], y_raw[keep]
    arc = prepare_arc(case, epoch=epoch, t=t, albedo_model=albedo_model)
    samples = prepare_arc(case, epoch=epoch, t=t_raw, albedo_model=albedo_model)
    # the currents jump at shadow entry and exit (attitude-independent times)
    rs = smooth_and_resample(t_raw, y_raw, grid_step_s=case.step_s, max_gap_s=case.max_gap_s,
                             noise_sigma=case.noise_sigma_a, t_start=0.0, t_end=float(t[-1]),
                             break_times=shadow_transitions(arc))
    y = np.where(rs.mask, rs.values, np.nan)
    w = rs.mask.astype(float)
    pmap = ParameterMap(case.parameters)
    if w.sum() <= pmap.n_free:
        raise InputError(f"{int(w.sum())} resampled points cannot determine {pmap.n_free} "
                         "free parameters: lengthen the arc or fix parameters", telemetry.source)
    # the samples whose illumination the shadow model cannot tell (docs/design.md, section 5)
    edge = shadow_edge(samples.r_eci, samples.sun_eci, model=case.shadow)
    n_off_edge = int((np.isfinite(y_raw) & ~edge[:, None]).sum())
    if n_off_edge <= pmap.n_free:
        raise InputError(f"{n_off_edge} samples off the shadow edge cannot determine {pmap.n_free} "
                         "free parameters", telemetry.source)
    k = y_raw.shape[1]
    if case.noise_sigma_a is not None:
        noise, noise_source = np.asarray(case.noise_sigma_a, dtype=float), "case"
        noise_dof = np.full(k, math.inf)
    else:
        # the spline's estimate where the samples resolve the signal; elsewhere
        # (coarse sampling of a fast tumbler) it is only an upper bound, and the
        # fit's own residuals give the floor (see residual_noise_sigma)
        noise = np.where(rs.resolved, np.asarray(rs.noise_sigma, dtype=float), np.nan)
        noise_dof = np.where(rs.resolved, np.asarray(rs.noise_dof, dtype=float), np.nan)
        noise_source = "smoothing spline" if np.all(rs.resolved) else "smoothing spline + residuals"
    # What DE fits: "auto" is the smoothed grid for the published strategy
    # (``docs/design.md``, section 5) and the raw samples for the robust one.
    # Measured on data/aist-like: the same solution in 415 instead of 758 generations
    # (5.5 s vs 15.7 s); on 10 random truths with |w| up to 2.4 deg/s
    # (60 s sampling, up to 140 deg of rotation between samples) 10 of 10
    # reached the noise floor on the raw samples, 0 of 4 on the smoothed
    # grid, where the spline smooths the aliased signal away as if it were noise.
    fit_on = case.de.objective
    if fit_on == "auto":
        fit_on = "smoothed" if case.de.strategy == "published" else "raw"
    return Problem(case=case, pmap=pmap, arc=arc, y=y, w=w, samples=samples, y_raw=y_raw,
                   noise_sigma=noise, noise_source=noise_source, noise_dof=noise_dof,
                   omitted_albedo=omitted_albedo(original) if (albedo_model or case.albedo) == "none" else None,
                   fit_on=fit_on, telemetry=telemetry, resampled=rs, edge=edge)


def omitted_albedo(case):
    """The albedo A of the current a fit without albedo leaves out: the case's
    ``[truth]`` A, else its fixed A, else :data:`REFERENCE_ALBEDO`."""
    if case.truth and "A" in case.truth:
        return float(case.truth["A"])
    a = case.parameters["A"]
    return float(a.value) if a.fixed and a.value and a.value > 0 else REFERENCE_ALBEDO


def current_limits(case):
    """Plausible current range of a case's panels, as ``read_telemetry_csv`` keywords.

    Negative currents beyond the noise are errors (``docs/formats.md``,
    telemetry CSV); direct sunlight gives at most ``imax_a`` and albedo less than that again, so a
    current above twice ``imax_a`` is a unit or transmission error.
    """
    neg = 0.05 if case.noise_sigma_a is None else max(0.05, 5.0 * float(np.max(case.noise_sigma_a)))
    return {"negative_tolerance_a": neg, "max_current_a": 2.0 * np.asarray(case.imax_a) + neg}


def _check_inertia_box(case):
    """Refuse a lambda-mu box that holds no physical rigid body (before any work)."""
    lam, mu = case.parameters["lambda"], case.parameters["mu"]
    grid = [np.array([p.value]) if p.fixed else np.linspace(*p.bounds, 201) for p in (lam, mu)]
    L, M = np.meshgrid(*grid)
    if not np.any(check_inertia(L, M)):
        raise InputError("no lambda, mu in these bounds or values gives a physical body (positive "
                         "moments obeying the triangle inequality, docs/design.md, section 3)", case.source,
                         "keys [parameters].lambda and [parameters].mu")


def fix_dead_parameters(case, albedo_model):
    """Fix parameters the model does not use (A without albedo, p without the
    magnetic torque, k_a without drag) at 0: the data cannot determine them."""
    dead = {"A": albedo_model == "none", "p": "magnetic" not in case.torques,
            "k_a": "aero" not in case.torques}
    if not any(dead[n] and not case.parameters[n].fixed for n in dead):
        return case
    case = case.replace()
    for n, off in dead.items():
        if off and not case.parameters[n].fixed:
            case.parameters[n] = Parameter(n, value=0.0)
    return case


def shadow_transitions(arc):
    """Times (s) where the illuminated fraction crosses 0.5 on the arc grid."""
    lit = arc.illum > 0.5
    i = np.flatnonzero(lit[1:] != lit[:-1])
    f0, f1 = arc.illum[i], arc.illum[i + 1]
    return arc.t[i] + (0.5 - f0) / (f1 - f0) * (arc.t[i + 1] - arc.t[i])


def residual_noise_sigma(t, residuals):
    """Noise sigma per channel from the differences of fit residuals.

    Von Neumann's mean-square successive difference, ``sum (r_i -
    r_{i-1})^2 / (2 (m - 1))`` (J. von Neumann, Ann. Math. Stat. 12, 1941):
    it removes what the residuals share with their neighbours, so a smooth
    systematic misfit inflates it much less than the mean square. A weaker
    floor than a known noise level; used only for channels whose noise the
    case does not give and the smoothing spline could not estimate.

    Parameters
    ----------
    t : ndarray (m,)
    residuals : ndarray (m, k), NaN where missing

    Returns
    -------
    ndarray (k,)
    """
    out = np.full(residuals.shape[1], np.nan)
    for j in range(residuals.shape[1]):
        r = residuals[np.isfinite(residuals[:, j]), j]
        if len(r) > 2:
            out[j] = math.sqrt(np.sum(np.diff(r) ** 2) / (2 * (len(r) - 1)))
    return out



# --------------------------------------------------------------------------
# the result


@dataclass(kw_only=True)
class SolarResult(FitResult):
    """The outcome of :func:`reconstruct_solar` (method S).

    ``J``, ``n_points`` and ``sigma_fit`` are over the raw current samples, A.

    Attributes
    ----------
    J_smoothed : float
        The same misfit on the smoothed, resampled grid, A^2.
    n_smoothed : int
        Its points.
    sigma_rel : float
        ``sigma_fit`` over the largest ``imax_a``.
    noise_sigma : ndarray (k,)
        Noise sigma of each panel as the noise-floor test used it, A.
    model_grid : ndarray (n, k)
        Model currents on the model grid ``t``, A.
    model_raw : ndarray (m, k)
        Model currents at the raw sample times, A.
    model_error_sigma : ndarray (k,) or None
        For a fit without albedo, the model-error sigma of each panel the
        noise-floor test added to its noise (:meth:`Problem.model_error_sigma`), A.
    outliers : workbench.fit.outliers.Outliers, optional
        The outlier test at the estimate (its ``mask`` the residuals left out).
    search_path : str
        Which search gave the estimate (``[de].start``, :data:`SEARCH_PATHS`).
    floor_chi2_p, whiteness_p : float
        The two tests ``floor_p`` combines: the residuals' chi-square and
        their whiteness (:func:`workbench.fit.noise_floor.channel_floor_test`);
        NaN in results saved before the whiteness test.
    sigma_check : dict
        The check that the sigmas describe the error (:func:`sigma_check`):
        ``half_arc_ratio``, and ``bootstrap_d2`` with its ``bootstrap_p``
        when the ratio asked for the bootstrap (NaN otherwise);
        ``bootstrap_draws``, the refits whose spread gives ``sigma`` and
        ``correlation`` (0: the linearised covariance); empty in results
        saved before the check.
    """

    J_smoothed: float
    n_smoothed: int
    sigma_rel: float
    noise_sigma: np.ndarray
    model_grid: np.ndarray
    model_raw: np.ndarray
    model_error_sigma: np.ndarray | None = None
    outliers: Outliers | None = None
    search_path: str = "differential evolution"
    floor_chi2_p: float = math.nan
    whiteness_p: float = math.nan
    sigma_check: dict = field(default_factory=dict)

    @property
    def sigmas_described(self):
        """False when the bootstrap of :func:`sigma_check` found the linearised sigmas far
        too small for the error; True when it was not needed, and for results saved before it.

        Still false when the bootstrap covariance replaced them (``bootstrap_draws``): it
        is nearer the error than the linearised one, not a verified description of it
        (``docs/validation.md``, the bootstrap sigmas)."""
        p = self.sigma_check.get("bootstrap_p", math.nan)
        return not (math.isfinite(p) and p < ACCEPT_P)

    def robust_document(self):
        """``shadow_edge`` and ``outlier_test`` of the result JSON (``docs/formats.md``)."""
        pr = self.problem
        edge = pr.edge if pr is not None and pr.edge is not None else None
        doc = {"shadow_edge": None, "outlier_test": None}
        if edge is not None:
            i = np.flatnonzero(edge)
            doc["shadow_edge"] = {
                "radius_band_m": SHADOW_RADIUS_BAND_M,
                "t_s": [float(v) for v in pr.samples.t[i]],
                "illuminated_fraction": [float(v) for v in pr.samples.illum[i]]}
        o = self.outliers
        if o is not None:
            rows = []
            if pr is not None:
                sig = self.noise_sigma
                for k, j in zip(*np.nonzero(o.mask), strict=True):
                    r = float(self.model_raw[k, j] - pr.y_raw[k, j])
                    rows.append({"t_s": float(pr.samples.t[k]), "column": pr.case.panel_columns[j],
                                 "residual_a": r, "z": r / float(sig[j])})
            doc["outlier_test"] = {"threshold_sigma": o.threshold, "tested": o.tested,
                                   "max_excluded": o.cap, "beyond_threshold": o.candidates,
                                   "excluded": rows}
        return doc

    def to_json(self):
        """The result JSON document of ``docs/formats.md`` (plus diagnostics)."""
        doc = insert_after(self._document(), "sigma_fit", {"sigma_rel": self.sigma_rel})
        doc = insert_after(doc, "history", {
            "J_smoothed": self.J_smoothed, "n_smoothed": self.n_smoothed,
            "de_objective": self.problem.fit_on if self.problem else None,
            "search_path": self.search_path})
        doc = insert_after(doc, "noise_floor_noise_dof", {
            "noise_floor_chi2_p": self.floor_chi2_p, "residual_whiteness_p": self.whiteness_p})
        doc = insert_after(doc, "correlation", {"sigma_check": dict(
            self.sigma_check, half_arc_limit=HALF_ARC_RATIO, sigmas_described=self.sigmas_described)})
        doc = insert_after(doc, "noise_floor_reached", {
            "noise_sigma_a": [float(s) for s in self.noise_sigma],
            "noise_source": self.problem.noise_source if self.problem else None,
            "model_error_sigma_a": None if self.model_error_sigma is None else
            [float(s) for s in self.model_error_sigma]})
        doc = insert_after(doc, "model_error_sigma_a", self.robust_document())
        return jsonable(doc)


#: The name the upper layers know the method-S result by.
Result = SolarResult


# --------------------------------------------------------------------------
# the reconstruction


def sun_line_rotations(problem, x, step_deg=SUN_LINE_STEP_DEG, axis_O=None):
    """Candidates: ``x`` with its t0 attitude turned about the Sun line.

    ``docs/design.md``, section 8: direct sunlight only fixes the Sun
    direction in body axes, so the attitude turned about the Sun line (same body rates) is a
    near-solution. Returns (n_angles, n_free), the first row ``x`` itself.
    Only when all three angles are free over their whole ranges (else ``x``).
    ``axis_O`` (orbital frame) replaces the Sun line
    (:func:`workbench.fit.attitude.rotations_about`).
    """
    sun_O = problem.arc.sun_O[0] if axis_O is None else np.asarray(axis_O, dtype=float)
    return rotations_about(problem.pmap, x, sun_O, step_deg)


def solar_minimum(problem, x, source):
    """The minimum at ``x``: J on what DE fits, J and chi-square on the raw samples."""
    q0 = initial_quaternion(problem.pmap, x)
    r = problem.raw_currents(x[None, :])[0] - problem.y_raw
    J_raw = float(np.sum(np.where(problem.use, r, 0.0) ** 2))
    # the objective is J_raw itself when DE fits the raw samples
    J = J_raw if problem.fit_on == "raw" else float(problem.objective(x[None, :])[0])
    # the noise-floor test without the outlying residuals: the set the fit is
    # polished without once there is one (:func:`find_sample_outliers`), else
    # those the outlier test leaves out here (a search minimum)
    use = problem.use if problem.outliers is not None else problem.tested & ~problem.find_outliers(r).mask
    jac = problem.residual_jacobian(x, use)
    model_error = problem.model_error_sigma(x, use, jac)
    test = problem.floor_test(r, use=use, model_sigma=model_error, jac=jac)
    return Minimum(x=np.array(x), J=J, J_raw=J_raw, chi2=test.reduced, q0=q0, source=source,
                   p=test.p_value, dof=test.dof, noise_dof=test.noise_dof, model_error_sigma=model_error,
                   chi2_p=test.chi2_p, whiteness_p=test.whiteness_p)


#: Rounds of the outlier test and re-polish at the end of a fit (the set left
#: out usually settles in one).
OUTLIER_ROUNDS = 3


def find_sample_outliers(problem, search, est, cancel):
    """The final estimate without the outlying raw residuals.

    The outlier test (:func:`workbench.fit.outliers.find_outliers`) at the
    polished estimate; when it leaves residuals out, the estimate is polished
    again without them (its Jacobian and covariance too), until the set
    settles (at most :data:`OUTLIER_ROUNDS` rounds). Sets ``problem.outliers``.

    Returns
    -------
    est : workbench.fit.search.Estimate
    outliers : workbench.fit.outliers.Outliers
        The test whose set the returned estimate was polished without: the
        test at it once the set settled, else the test that chose the set.
    """
    def test_at(x):
        return problem.find_outliers(problem.raw_currents(x[None, :])[0] - problem.y_raw)

    # the estimate so far was polished on every tested residual
    problem.outliers = np.zeros(problem.y_raw.shape, dtype=bool)
    test = applied = test_at(est.x)
    for _ in range(OUTLIER_ROUNDS):
        if np.array_equal(test.mask, problem.outliers):
            return est, test
        problem.outliers, applied = test.mask, test
        est = final_estimate(problem, search, cancel, solar_minimum, "polish without outliers", on="raw",
                             label="")
        test = test_at(est.x)
    return est, test if np.array_equal(test.mask, problem.outliers) else applied


def robust_note(problem, outliers):
    """What the message says of the samples left out (empty when none)."""
    n_edge = int(problem.edge.sum()) if problem.edge is not None else 0
    parts = []
    if n_edge:
        parts.append(f"{n_edge} sample{'s' * (n_edge != 1)} at the shadow edge weighted out")
    if outliers.excluded:
        parts.append(f"{outliers.excluded} outlying residual{'s' * (outliers.excluded != 1)} "
                     f"(beyond {outliers.threshold:.1f} sigma) left out")
    elif outliers.candidates:
        parts.append(f"{outliers.candidates} residuals beyond {outliers.threshold:.1f} sigma, "
                     f"more than the {outliers.cap} an outlier test may leave out: none left out")
    return "; ".join(parts)


def solar_candidate(problem, x, source, sigma):
    """A :class:`~workbench.fit.ambiguity.Candidate` of the ambiguity report at ``x``.

    ``chi2`` is ``sum (r / sigma_k)^2`` over the raw samples the fit uses
    (:attr:`Problem.use`: not at the shadow edge, not left out as outliers)
    with the noise ``sigma`` (k,) of the best fit; the kept direction is the
    Sun in body axes at the sunlit grid times (``sun_B``), which is all
    direct sunlight fixes (``docs/design.md``, section 8).
    """
    x = np.asarray(x, dtype=float)
    r = np.where(problem.use, problem.raw_currents(x[None, :])[0] - problem.y_raw, np.nan)
    q, w = problem.histories(x[None, :])
    lit = problem.arc.illum > 0.5
    sun_B = rotate(attitude_matrix(q[0][lit]), problem.arc.sun_O[lit])
    v = problem.pmap.values(x)
    return Candidate(source=source, chi2=float(np.nansum((r / sigma[None, :]) ** 2)), J=float(np.nansum(r * r)),
                     q0=q[0, 0], omega0_B=w[0, 0], values={n: v[n] for n in problem.pmap.free},
                     kept={"sun_B": sun_B})


def sun_line_partners(problem, x, step_deg=SUN_LINE_PARTNER_STEP_DEG, nfev=PARTNER_NFEV):
    """The Sun-line family of ``x``: its t0 attitude turned about the Sun line by
    each multiple of ``step_deg`` (same rates), each polished briefly on the raw samples.

    Without albedo and magnetic torque the turn changes no direct current and
    only the gravity-gradient torque tells the turned motions apart
    (``docs/design.md``, section 8). Returns a list of ``(x, label)``; empty
    unless the three angles are free over their whole ranges.
    """
    cands = sun_line_rotations(problem, x, step_deg=step_deg)[1:]
    return [(polish(problem, c, on="raw", max_nfev=nfev)[0],
             f"the best solution turned {(i + 1) * step_deg:.0f} deg about the Sun line, polished")
            for i, c in enumerate(cands)]


def solar_ambiguities(problem, x, minima, residuals, model_error=None):
    """The ambiguity report of a method-S fit at ``x`` (:func:`~workbench.fit.ambiguity.ambiguity_report`).

    Candidates: the Sun-line partners of ``x`` (:func:`sun_line_partners`)
    and the other distinct minima of the search; ``residuals`` (m, k) of
    ``x`` give the noise (:meth:`Problem.effective_noise`) every chi-square
    uses, with the model-error sigma (k,) of a fit without albedo
    (:meth:`Problem.model_error_sigma`) added in quadrature, as the
    noise-floor test adds it.
    """
    sigma = problem.effective_noise(residuals)
    if model_error is not None:
        sigma = np.hypot(sigma, model_error)
    best = solar_candidate(problem, x, "best", sigma)
    cands = [solar_candidate(problem, xp, label, sigma) for xp, label in sun_line_partners(problem, x)]
    cands += [solar_candidate(problem, m.x, m.source, sigma) for m in minima[1:]]
    return ambiguity_report(best, cands, noise=f"per-panel noise sigma of the best fit ({problem.noise_source})")


#: The half-arc test of :func:`sigma_check`, only a filter that spares the
#: bootstrap where it is not needed: the largest ratio of a parameter's sigma
#: from the first half of the arc to its sigma from the whole. A regular
#: motion's attitude error grows in proportion to a rate error (each sample's
#: information on a rate grows as t^2: 2^(3/2) = 2.8 for an evenly sampled
#: arc), or as t^2 for an inertia error, and the correlations between the
#: parameters add to that (measured: 11 on the sample case, 1.9-2.5 on four
#: faster recovery truths); exponential growth, as in a chaotic tumble, gives
#: thousands (7,600 on recovery truth 39).
HALF_ARC_RATIO = 100.0

#: Refits of the parametric bootstrap whose spread replaces linearised sigmas
#: that the sigma check rejects. Measured on recovery truth 39: 0.2-0.6 s a
#: refit. The 3-sigma region of a covariance estimated from K draws is wider
#: than chi-square's (Hotelling's T^2,
#: :func:`workbench.fit.statistics.region_level`): 41.3 for 10 parameters and
#: 50 draws, against 26.9. The sigmas stay flagged: the bootstrap's spread is
#: not verified (``docs/validation.md``, the bootstrap sigmas).
BOOTSTRAP_DRAWS = 50

#: The bootstrap's own stream of ``[de].seed`` (:func:`sigma_check`).
BOOTSTRAP_STREAM = 0xB007

#: The ``search_path`` of a result: which search gave the estimate.
SEARCH_PATHS = {
    "de": "differential evolution",
    "sun-vector": "sun-vector",
    "continuation": "sun-vector, arc continuation",
    "fallback": "sun-vector, then differential evolution",
    "bridge": "sun-vector, then differential evolution, then multiple shooting across the eclipse",
    "no-sun": "differential evolution: fewer than three non-coplanar lit normals",
}


@dataclass(frozen=True)
class SunVectorComparison:
    """The Sun-vector estimates of the data beside the fitted model's Sun direction (body axes).

    Attributes
    ----------
    t : ndarray (n,)
        Times of the lit samples that gave an estimate, s.
    estimate : ndarray (n, 3)
        :func:`workbench.fit.sun_vector_start.sun_vector_series`.
    sigma_deg : ndarray (n,)
        Each estimate's 1-sigma direction error, ``sqrt(trace C)`` in deg.
    model : ndarray (n, 3)
        The fit's Sun direction at the same samples.
    angle_deg : ndarray (n,)
        Angle between estimate and model.
    t_grid, model_grid : ndarray (g,), (g, 3)
        The fit's Sun direction on the model grid.
    """

    t: np.ndarray
    estimate: np.ndarray
    sigma_deg: np.ndarray
    model: np.ndarray
    angle_deg: np.ndarray
    t_grid: np.ndarray
    model_grid: np.ndarray


def compare_sun_vectors(problem, series, x):
    """The Sun directions ``series`` the currents give, against those of the motion ``x`` (method S).

    Parameters
    ----------
    problem : Problem
    series : workbench.fit.sun_vector_start.SunSeries
        :func:`~workbench.fit.sun_vector_start.sun_vector_series` of ``problem``.
    x : ndarray (n_free,)

    Returns
    -------
    SunVectorComparison
    """
    model = problem.sample_sun_B(x[None, :])[0][series.index]
    cos = np.clip(np.sum(model * series.sun_B, axis=1), -1.0, 1.0)
    q, _ = problem.histories(x[None, :])
    return SunVectorComparison(
        t=series.t, estimate=series.sun_B,
        sigma_deg=np.degrees(np.sqrt(np.trace(series.cov, axis1=1, axis2=2))), model=model,
        angle_deg=np.degrees(np.arccos(cos)), t_grid=np.asarray(problem.arc.t),
        model_grid=rotate(attitude_matrix(q[0]), problem.arc.sun_O))


def sun_vector_comparison(result, problem=None):
    """The Sun directions the currents give, against those of the fitted motion (method S).

    Parameters
    ----------
    result : SolarResult
        With its ``problem``.
    problem : Problem, optional
        The method-S problem of the result when that is not ``result.problem``
        (method S+G: its currents' part).

    Returns
    -------
    SunVectorComparison or None
        None when no sample has three non-coplanar lit normals.
    """
    problem = result.problem if problem is None else problem
    series = problem.sun_series()
    if series.n == 0:
        return None
    return compare_sun_vectors(problem, series, problem.pmap.vector(result.values))


def wrap_difference(pmap, d):
    """A parameter difference ``d`` (n_free,) with the angles that span a whole turn
    (psi, phi) wrapped into [-pi, pi)."""
    d = np.array(d, dtype=float)
    for j, n in enumerate(pmap.free):
        if n in ("psi", "phi"):
            d[j] = float(wrap_angle(d[j]))
    return d


def sigma_check(problem, est, model_raw, cancel, report=None):
    """Do the linearised sigmas of ``est`` describe its error? (method S)

    The covariance of a least-squares fit assumes the chi-square is
    quadratic over the region noise moves the minimum. For a motion whose
    sensitivity to its parameters grows exponentially (a chaotic tumble
    over thousands of degrees) the valley of the minimum can be far
    narrower than that: recovery truth 39 has sigmas 8,000 times smaller
    than its error. Two steps:

    1. the half-arc ratio, free: the largest ratio of a parameter's sigma
       from the Jacobian rows of the first half of the samples' span to its
       sigma from all rows (:data:`HALF_ARC_RATIO`: what a regular motion
       gives); NaN, and no bootstrap, when either half has no more rows than
       free parameters;
    2. above :data:`HALF_ARC_RATIO`, one parametric bootstrap draw: the
       fit's own model plus new Gaussian noise of its noise sigma (seed
       ``[de].seed``), refitted from the estimate by the arc continuation
       (:func:`workbench.fit.search.continued_minimum`). With honest sigmas
       the refit's offset ``d`` is a draw of the covariance, so
       ``d^T C^-1 d`` is chi-square with ``n_free`` degrees of freedom
       (B. Efron and R. J. Tibshirani, An Introduction to the Bootstrap,
       Chapman and Hall, 1993, ch. 6); its p-value below
       :data:`~workbench.fit.noise_floor.ACCEPT_P` rejects the linearised sigmas;
    3. then, for a fit at the noise floor, :data:`BOOTSTRAP_DRAWS` draws in
       all (the first included), and the covariance of their offsets
       (:func:`workbench.fit.statistics.offset_covariance`) replaces the
       linearised one; a parameter the refits never moved, or whose
       linearised sigma is infinite, gets an infinite sigma.

    The noise draws come from their own stream of ``[de].seed``
    (:data:`BOOTSTRAP_STREAM`), not the one
    :func:`workbench.simulation.simulate` draws a case's noise from with
    the same seed: a draw equal to the data's own noise would move the refit
    by the estimate's own error.

    Parameters
    ----------
    report : callable, optional
        ``report(stage, x, J)``, told of each refit after the first.

    Returns
    -------
    check : dict
        ``half_arc_ratio``; ``bootstrap_d2`` and ``bootstrap_p`` of the
        first draw (NaN when not needed); ``bootstrap_draws``, the refits
        the reported covariance comes from (0: the linearised one).
    bootstrap : tuple of ndarray (n_free, n_free), or None
        The bootstrap covariance and correlation; None when the linearised
        ones stand.
    """
    pmap = problem.pmap
    use = problem.use
    res = (model_raw - np.nan_to_num(problem.y_raw))[use]
    t_used = np.broadcast_to(problem.samples.t[:, None], use.shape)[use]
    out = {"half_arc_ratio": math.nan, "bootstrap_d2": math.nan, "bootstrap_p": math.nan, "bootstrap_draws": 0}
    if not len(t_used):
        return out, None
    # the first half of the samples' span (a window or a late first sample moves it)
    first = t_used <= 0.5 * (float(t_used.min()) + float(t_used.max()))
    if min(int(first.sum()), int((~first).sum())) <= pmap.n_free:
        return out, None
    sig_half = np.sqrt(np.maximum(np.diag(covariance(est.jac[first], res[first], pmap.n_free)[0]), 0.0))
    sig = np.sqrt(np.maximum(np.diag(est.cov), 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        ratios = (sig_half / sig)[(sig > 0) & np.isfinite(sig)]
    ratio = float(np.nanmax(ratios)) if np.any(~np.isnan(ratios)) else math.nan
    out["half_arc_ratio"] = ratio
    if not ratio > HALF_ARC_RATIO:
        return out, None
    saved, outliers = problem.y_raw, problem.outliers
    rng = np.random.default_rng([problem.case.de.seed, BOOTSTRAP_STREAM])
    noise = problem.effective_noise(model_raw - saved)

    def offset():
        try:
            problem.y_raw = np.where(np.isfinite(saved), model_raw + rng.normal(0.0, 1.0, saved.shape) * noise,
                                     np.nan)
            refit = continued_minimum(problem, est.x, solar_minimum, cancel, "bootstrap")
        finally:
            problem.y_raw, problem.outliers = saved, outliers
        return wrap_difference(pmap, refit.x - est.x)

    offsets = [offset()]
    if cancel.is_set():
        return out, None
    d2 = mahalanobis2(offsets[0], sig, est.correlation)
    out.update(bootstrap_d2=d2, bootstrap_p=float(chi2_distribution.sf(d2, pmap.n_free)))
    # a fit off the noise floor is flagged already: its sigmas are not worth the refits;
    # no more draws than parameters: the covariance would be singular
    if out["bootstrap_p"] >= ACCEPT_P or not est.final.at_floor or BOOTSTRAP_DRAWS <= pmap.n_free:
        return out, None
    while len(offsets) < BOOTSTRAP_DRAWS and not cancel.is_set():
        if report is not None:
            report(f"bootstrap refit {len(offsets) + 1} of {BOOTSTRAP_DRAWS}", est.x, est.final.J)
        offsets.append(offset())
    if cancel.is_set():
        return out, None
    out["bootstrap_draws"] = len(offsets)
    d = np.array(offsets)
    return out, offset_covariance(d, blind=~np.isfinite(sig) | np.all(d == 0.0, axis=0))


def sun_vector_estimate(problem, t_start, ev0, on_generation, cancel):
    """The estimate of the Sun-vector start (``[de].start = "sun-vector"``), if it reaches the noise floor.

    The Sun directions in body axes per lit sample
    (:func:`workbench.fit.sun_vector_start.sun_vector_series`), the
    dynamics fitted to them (:func:`~workbench.fit.sun_vector_start.fit_sun_series`),
    then the current model: the fit polished, then turned about the Sun
    line at t0 and each turn polished until one reaches the noise floor
    (:func:`workbench.fit.search.start_minima`), the best polished on the
    raw samples (:func:`workbench.fit.search.final_estimate`); when that
    misses the floor, the arc continuation from it
    (:func:`workbench.fit.search.continued_minimum`). Reports the
    stage of the dynamics fit to ``on_generation``.

    Returns
    -------
    est : workbench.fit.search.Estimate or None
        None when the DE search must run: too few samples with three
        non-coplanar lit normals, or the polished fit misses the noise floor.
    path : str
        The ``search_path`` (:data:`SEARCH_PATHS`) the result will report.
    """
    series = problem.sun_series()
    if series.n < MIN_ESTIMATES:
        return None, SEARCH_PATHS["no-sun"]
    x, _ = fit_sun_series(problem, series, cancel)
    report = progress_reporter(problem, t_start, ev0, on_generation, {"restart": 0, "generations": 0})
    report(f"dynamics fitted to {series.n} Sun directions", x, float(problem.objective(x[None, :])[0]))
    search = start_minima(problem, x, t_start, ev0, on_generation, cancel, solar_minimum,
                          lambda v: sun_line_rotations(problem, v), "the Sun line",
                          f"sun-vector fit ({series.n} Sun directions)", "sun-vector scan",
                          until_floor=True)
    est = final_estimate(problem, search, cancel, solar_minimum, "polish on raw samples", on="raw",
                         label=", polished on raw samples")
    if est.final.at_floor or cancel.is_set():
        return est, SEARCH_PATHS["sun-vector"]
    # a fast tumbler's valleys narrow over the arc: follow one from a short arc
    search = continue_search(problem, search, est.x, solar_minimum, cancel, est.final.source)
    if search.minima[0].at_floor and not cancel.is_set():
        est = final_estimate(problem, search, cancel, solar_minimum, "polish on raw samples", on="raw",
                             label="")
        if est.final.at_floor:
            return est, SEARCH_PATHS["continuation"]
    return None, SEARCH_PATHS["fallback"]


#: A gap between lit samples longer than this, s (an eclipse), is bridged by
#: multiple shooting when the search misses the noise floor (:func:`bridged_minimum`)
BRIDGE_GAP_S = 600.0
#: Node spacing across the gap, s
BRIDGE_NODE_S = 60.0
#: The fit after the gap keeps the parameters of the motion (inertia, magnetic
#: coefficient, albedo) within this many sigmas of the fit before it
BRIDGE_SIGMAS = 6.0
#: ... and its rates within this factor of the largest rate component the fit
#: before the gap reaches when carried across (or the case's box, if wider)
BRIDGE_RATE_MARGIN = 1.25
#: The parameters of the state at t0; the others are the motion's constants
STATE = ("wx", "wy", "wz", "psi", "alpha", "phi")


def lit_gap(problem):
    """The longest gap ``(t_before, t_after)``, s, between measured lit samples off
    the shadow edge, when longer than :data:`BRIDGE_GAP_S`; else None."""
    lit = (problem.samples.illum > 0.5) & np.any(np.isfinite(problem.y_raw), axis=1)
    if problem.edge is not None:
        lit &= ~problem.edge
    t = problem.samples.t[lit]
    if len(t) < 2:
        return None
    k = int(np.argmax(np.diff(t)))
    return (float(t[k]), float(t[k + 1])) if t[k + 1] - t[k] > BRIDGE_GAP_S else None


def segment_problem(problem, t0, t1, parameters=None):
    """The method-S problem of the arc's stretch ``[t0, t1]`` s (grid points), its
    free parameters those of the state at ``t0`` (``parameters``: other bounds)."""
    case = problem.case.replace(start=problem.arc.epoch + timedelta(seconds=t0), duration_s=t1 - t0,
                                parameters=parameters or problem.case.parameters)
    return build_problem(case, problem.telemetry)


def segment_estimate(problem, cancel):
    """A stretch's own fit, or None when it misses the noise floor.

    The Sun-vector start (:func:`sun_vector_estimate`); when it misses the
    floor, up to ``[de].restarts`` DE runs on the first window of the arc
    continuation (:func:`workbench.fit.search.continuation_windows`), where a
    fast tumbler's valleys are still wide, each polished there and followed
    by the continuation (:func:`workbench.fit.search.continued_minimum`) over
    the stretch, until one reaches the floor.
    """
    t_start = time.perf_counter()
    est, _ = sun_vector_estimate(problem, t_start, problem.evaluations, None, cancel)
    if est is not None or cancel.is_set():
        return None if cancel.is_set() else est
    de = problem.case.de
    t0, t1 = problem.sample_span()
    first = continuation_windows(t1, t_start=t0)[0]
    for k in range(de.restarts):
        try:
            problem.continuation_end_s = first
            run = run_de(problem, de.seed + k, cancel=cancel)
            x = polish(problem, run.x, on="raw")[0]
        finally:
            problem.continuation_end_s = None
        if cancel.is_set():
            return None
        found = continued_minimum(problem, x, solar_minimum, cancel, f"de seed {de.seed + k} on {first - t0:.0f} s")
        if found.at_floor and not cancel.is_set():
            search = Search(minima=[found], history=run.history, generations=run.generations, message="",
                            report=progress_reporter(problem, t_start, 0, None, {"restart": k, "generations": 0}))
            est = final_estimate(problem, search, cancel, solar_minimum, "polish on raw samples", on="raw",
                                 label="")
            return est if est.final.at_floor else None
    return None


def shooting_residuals(problem, x, constants, t_nodes):
    """The data of ``problem`` as :func:`workbench.fit.shooting.shoot` takes them.

    Parameters
    ----------
    x : ndarray (n_free,)
        A fit, for the noise sigma of channels without one
        (:meth:`Problem.effective_noise`) and the values of the parameters
        that are not ``constants``.
    constants : list of str
        The free parameters of the motion the shooting fits (not the state).
    t_nodes : ndarray (M,)
        Node times, s.

    Returns
    -------
    residuals : callable
        ``residuals(q, omega_B, c)``: the raw residuals where
        :attr:`Problem.use`, over their channels' noise sigma, of the
        histories (n, 4), (n, 3) on the arc's grid and the constants ``c``.
    row_node : ndarray (m, 2) of int
        The nodes each residual depends on: the one starting its segment,
        and the next for a sample after the segment's last grid point but one
        (interpolated from the next node's state).
    """
    pmap, case, arc, s = problem.pmap, problem.case, problem.arc, problem.samples
    use, y, on = problem.use, np.nan_to_num(problem.y_raw), problem._on_grid
    per_row = problem.effective_noise(problem.raw_currents(x[None, :])[0] - y)[np.nonzero(use)[1]]
    t_rows = s.t[np.nonzero(use)[0]]
    h = float(arc.t[1] - arc.t[0])
    last = len(t_nodes) - 1
    first = np.clip(np.searchsorted(t_nodes, t_rows + 1e-6, side="right") - 1, 0, last)
    # a sample between the segment's last two grid points is interpolated from both
    near_end = (first < last) & (t_rows > np.take(t_nodes, np.minimum(first + 1, last)) - h + 1e-6)
    row_node = np.stack([first, np.where(near_end & (on is None), first + 1, first)], axis=1)

    def residuals(q, w, c):
        P = pmap.full(pmap.vector({**pmap.values(x), **dict(zip(constants, c, strict=True))})[None, :])
        problem.evaluations += 1
        qs = q[None, on] if on is not None else attitude_at(arc, q[None], w[None], s.t)
        cur = panel_currents_batch(qs, s.sun_O, s.illum, case.panels, case.imax_a, P["A"], s.albedo_model,
                                   s.albedo_terms)[0]
        return (cur - y)[use] / per_row

    return residuals, row_node


def bridged_minimum(problem, cancel, report=None):
    """The minimum of one motion through the data on both sides of an eclipse.

    For a fast tumbler the valleys of J after a long gap in the data are
    narrower than the errors of any start carried across it (recovery truth
    78 in ``docs/validation.md``). Instead:

    1. the stretches before and after the gap (:func:`lit_gap`) are fitted
       alone (:func:`segment_estimate`); after it, the motion's constants
       within :data:`BRIDGE_SIGMAS` of the fit before, its rates in a box
       :data:`BRIDGE_RATE_MARGIN` times the largest the fit before reaches;
    2. states every :data:`BRIDGE_NODE_S` along the arc: each side's own
       motion on its side, and across the gap the two motions carried
       forward and backward with their covariances, combined by the
       two-filter rule (:func:`workbench.fit.shooting.two_sided_states`);
    3. multiple shooting from those states joins them into one motion
       (:func:`workbench.fit.shooting.shoot`), the rates at t0 in the case's box;
    4. its constants and state at t0 are the parameters of the minimum.

    Parameters
    ----------
    report : callable, optional
        ``report(stage)``, told of each step.

    Returns
    -------
    Minimum or None
        None when the arc has no such gap, the case fits a window of it
        (``[telemetry] window_s``), the state at t0 is not free over its whole
        box, or a stretch alone misses the noise floor.
    """
    pmap, case, arc = problem.pmap, problem.case, problem.arc
    gap = lit_gap(problem)
    # a fit window would have to be cut into the stretches too: not bridged
    if gap is None or case.window_s is not None or not all(n in pmap.free for n in STATE) or \
            not full_attitude_box(pmap):
        return None
    h = float(arc.t[1] - arc.t[0])
    t_first, t_last = h * math.ceil(gap[0] / h - 1e-9), h * math.floor(gap[1] / h + 1e-9)
    t_end = float(arc.t[-1])
    tell = report or (lambda stage: None)
    tell(f"fit before the gap ({gap[0]:.0f} s)")
    head_p = segment_problem(problem, 0.0, t_first)
    head = segment_estimate(head_p, cancel)
    problem.evaluations += head_p.evaluations
    sig_head = np.array([head.sigma[n] for n in pmap.free]) if head is not None else None
    if head is None or cancel.is_set() or not np.all(np.isfinite(sig_head) & (sig_head > 0)):
        return None
    constants = [n for n in pmap.free if n not in STATE]
    # the fit before the gap carried over the arc, and with its parameters moved one at a
    # time (the sensitivities its covariance is carried by, below)
    dx = 1e-3 * sig_head
    q_m, w_m = problem.histories(np.vstack([head.x, head.x + np.diag(dx)]))
    rate_max = BRIDGE_RATE_MARGIN * float(np.max(np.abs(w_m[0])))
    parameters = dict(case.parameters)
    for n in pmap.free:
        lo, hi = case.parameters[n].bounds
        if n in ("wx", "wy", "wz"):
            lo, hi = min(lo, -rate_max), max(hi, rate_max)
        elif n in constants:
            v, d = head.x[pmap.free.index(n)], BRIDGE_SIGMAS * head.sigma[n]
            lo, hi = max(lo, v - d), min(hi, v + d)
        parameters[n] = Parameter(n, bounds=(lo, hi))
    tell(f"fit after the gap ({gap[1]:.0f} s)")
    tail_p = segment_problem(problem, t_last, t_end, parameters)
    tail = segment_estimate(tail_p, cancel)
    problem.evaluations += tail_p.evaluations
    sig_tail = np.array([tail.sigma[n] for n in tail_p.pmap.free]) if tail is not None else None
    if tail is None or cancel.is_set() or not np.all(np.isfinite(sig_tail) & (sig_tail > 0)):
        return None

    def dynamics(c):
        P = pmap.full(with_constants(c)[None, :])
        return (P["lambda"], P["mu"], P["p"], P["k_a"], case.center_of_pressure_m, "magnetic" in case.torques,
                "aero" in case.torques)

    def with_constants(c, x=head.x):
        return pmap.vector({**pmap.values(x), **dict(zip(constants, c, strict=True))})

    tell("the two sides carried across the gap")
    t_nodes = h * np.unique(np.rint(np.linspace(0.0, t_end, int(round(t_end / BRIDGE_NODE_S)) + 1) / h))
    k_nodes = np.rint(t_nodes / h).astype(int)
    inside = (t_nodes > t_first) & (t_nodes < t_last)
    # forward: the covariance of the fit before the gap carried to the nodes
    k_in = k_nodes[inside]
    cov_f = propagated_covariances(q_m[0, k_in], w_m[0, k_in], q_m[1:, k_in], w_m[1:, k_in], dx, head.cov)
    # backward: the fit after it, from its state at its first sample
    dt = 1e-3 * sig_tail
    moved = []
    for x in np.vstack([tail.x, tail.x + np.diag(dt)]):
        v = tail_p.pmap.values(x)
        lam, mu, p, k_a, d_B, magnetic, aero = dynamics([v[n] for n in constants])
        q_t0 = quaternion_from_euler(v["psi"], v["alpha"], v["phi"])
        moved.append(states_backward(arc.env, t_last, q_t0 / np.linalg.norm(q_t0), [v["wx"], v["wy"], v["wz"]],
                                     t_nodes[inside], float(lam[0]), float(mu[0]), float(p[0]), float(k_a[0]), d_B,
                                     magnetic, aero))
        if cancel.is_set():
            return None
    q_b, w_b = np.array([m[0] for m in moved]), np.array([m[1] for m in moved])
    cov_b = propagated_covariances(q_b[0], w_b[0], q_b[1:], w_b[1:], dt, tail.cov)
    q_n, w_n = q_m[0, k_nodes].copy(), w_m[0, k_nodes].copy()
    q_n[inside], w_n[inside], _ = two_sided_states(q_m[0, k_in], w_m[0, k_in], cov_f, q_b[0], w_b[0], cov_b)
    after = t_nodes >= t_last
    q_t, w_t = tail_p.histories(tail.x[None, :])
    k_t = k_nodes[after] - int(round(t_last / h))
    q_n[after], w_n[after] = q_t[0, k_t], w_t[0, k_t]

    residuals, row_node = shooting_residuals(problem, head.x, constants, t_nodes)
    tell(f"multiple shooting along the arc ({len(t_nodes)} nodes)")
    ci = [pmap.free.index(n) for n in constants]
    wi = [pmap.free.index(n) for n in ("wx", "wy", "wz")]
    c, q_n, w_n, _ = shoot(residuals, row_node, head.x[ci],
                           ([parameters[n].bounds[0] for n in constants], [parameters[n].bounds[1] for n in constants]),
                           sig_head[ci], dynamics, arc.env, t_nodes, q_n, w_n, (pmap.lower[wi], pmap.upper[wi]), cancel)
    if cancel.is_set():
        return None
    psi, alpha, phi = euler_from_quaternion(q_n[0])
    x = pmap.vector({**pmap.values(with_constants(c)), "wx": w_n[0, 0], "wy": w_n[0, 1], "wz": w_n[0, 2],
                     "psi": float(psi), "alpha": float(alpha), "phi": float(phi)})
    return solar_minimum(problem, wrap_free(pmap, x),
                         f"multiple shooting across the gap {gap[0]:.0f}-{gap[1]:.0f} s")


def floor_words(m):
    """The noise-floor test of the minimum ``m`` in words, for the result's message."""
    test = f"reduced chi-square {m.chi2:.2f} at {m.dof} dof, p = {m.chi2_p:.2g}"
    if not math.isfinite(m.whiteness_p):
        return f"reduced chi-square {m.chi2:.2f} at {m.dof} dof, p = {m.p:.2g}"
    return (f"{test}; residual whiteness p = {m.whiteness_p:.2g} (Ljung-Box); "
            f"both together p = {m.p:.2g}")


def _marked_fallback(on_generation):
    """``on_generation`` with each :class:`~workbench.fit.progress.Progress` marked as the DE fallback."""
    return lambda p: on_generation(dataclasses.replace(p, fallback=True))


def reconstruct_solar(case, telemetry=None, on_generation=None, cancel=None, problem=None):
    """Reconstruct the attitude motion from solar-panel currents (method S).

    Parameters
    ----------
    case : workbench.io.case.Case
    telemetry : workbench.io.telemetry.Telemetry, optional
        Use this instead of reading ``case.telemetry_file``.
    on_generation : callable, optional
        Receives a :class:`workbench.fit.progress.Progress` per generation
        (and per polish stage).
    cancel : threading.Event, optional
        Set it to stop; the best solution so far is returned
        (``SolarResult.cancelled``).
    problem : Problem, optional
        A prepared problem of :func:`build_problem` (skips reading and
        preprocessing).

    Returns
    -------
    SolarResult
    """
    t_start = time.perf_counter()
    problem = problem or build_problem(case, telemetry)
    problem.outliers = None     # a problem may be fitted again
    case, de, pmap, cancel, ev0 = fit_setup(problem, cancel)
    est, path = None, SEARCH_PATHS["de"]
    if de.start == "sun-vector":
        est, path = sun_vector_estimate(problem, t_start, ev0, on_generation, cancel)
    if est is None:
        if path == SEARCH_PATHS["fallback"] and on_generation is not None:
            on_generation = _marked_fallback(on_generation)
        search = search_minima(problem, t_start, ev0, on_generation, cancel, solar_minimum,
                               lambda x: sun_line_rotations(problem, x), "the Sun line", "sun-line scan")
        est = final_estimate(problem, search, cancel, solar_minimum, "polish on raw samples", on="raw",
                             label=", polished on raw samples")
        if de.start == "sun-vector" and not (est.final.at_floor or cancel.is_set()):
            best = est
            bridged = bridged_minimum(problem, cancel, lambda stage: best.search.report(stage, best.x, best.final.J))
            if bridged is not None and bridged.at_floor and not cancel.is_set():
                est.search.minima.insert(0, bridged)
                est = final_estimate(problem, est.search, cancel, solar_minimum, "polish on raw samples", on="raw",
                                     label="")
                path = SEARCH_PATHS["bridge"]
    search = est.search
    est, outliers = find_sample_outliers(problem, search, est, cancel)
    x, res, final = est.x, est.res, est.final
    q, w = problem.histories(x[None, :])
    n_raw = len(res)
    J_raw = float(res @ res)
    sigma_fit = math.sqrt(J_raw / max(n_raw - pmap.n_free, 1))
    floor = final.at_floor
    model_raw = problem.raw_currents(x[None, :])[0]
    model_grid = problem.grid_currents(x[None, :])[0]
    # the final minimum's test was taken over problem.use, as the statistics here
    model_error = final.model_error_sigma
    ambiguities = None if cancel.is_set() else solar_ambiguities(problem, x, search.minima,
                                                                  model_raw - problem.y_raw, model_error)
    test = floor_words(final)
    simplified = " with the model error of the albedo left out" if model_error is not None else ""
    message = search.message or (
        f"fit reached the noise floor ({test}{simplified})" if floor else
        f"fit did NOT reach the noise floor ({test} < {ACCEPT_P:g}{simplified}); "
        "the solution may be a local minimum")
    check, boot = ({}, None) if cancel.is_set() else sigma_check(problem, est, model_raw, cancel, search.report)
    sigma, correlation = est.sigma, est.correlation
    if check.get("bootstrap_p", 1.0) < ACCEPT_P:
        message = (f"{message}; the linearised sigmas do NOT describe this fit: refitted to its own model with "
                   f"new noise, it moves {math.sqrt(check['bootstrap_d2']):.3g} of them "
                   f"(p = {check['bootstrap_p']:.2g}); the motion is so sensitive to its parameters that the "
                   "valley of the minimum is narrower than the noise moves it")
        if boot is not None:
            sigma = dict(zip(pmap.free, np.sqrt(np.diag(boot[0])).tolist(), strict=True))
            correlation = boot[1]
            message = (f"{message}; the sigmas reported are the spread of {check['bootstrap_draws']} such refits "
                       "(parametric bootstrap), nearer the error but still possibly too small: the spread about "
                       "this estimate need not be the spread about the truth")
    note = robust_note(problem, outliers)
    if note:
        message = f"{message}; {note}"
    if de.start != "de":
        message = f"{message}; search path: {path}"
    return SolarResult(
        case=case, names=list(pmap.free), x=x, values=pmap.values(x), sigma=sigma,
        correlation=correlation, J=J_raw, n_points=n_raw, sigma_fit=sigma_fit,
        chi2=final.chi2, floor_reached=bool(floor), generations=search.generations,
        # the sigma check's bootstrap refits counted too
        evaluations=problem.evaluations - ev0, wall_s=time.perf_counter() - t_start, history=search.history,
        minima=search.minima, t=problem.arc.t, q=q[0], omega_B=w[0], cancelled=cancel.is_set(),
        message=message, problem=problem, ambiguities=ambiguities,
        floor_p=final.p, floor_dof=final.dof, floor_noise_dof=final.noise_dof, model_error_sigma=model_error,
        J_smoothed=float(np.sum(np.where(problem.w > 0, model_grid - np.nan_to_num(problem.y), 0.0) ** 2)),
        n_smoothed=problem.n_points, sigma_rel=sigma_fit / float(np.max(case.imax_a)),
        noise_sigma=problem.effective_noise(model_raw - problem.y_raw),
        model_grid=model_grid, model_raw=model_raw, outliers=outliers, search_path=path,
        floor_chi2_p=final.chi2_p, whiteness_p=final.whiteness_p, sigma_check=check)


def covariance_distance(result, truth):
    """``e^T C^-1 e`` of a result's error ``e`` (estimate - truth, psi and phi wrapped)
    under its own covariance (:func:`workbench.fit.statistics.mahalanobis2`):
    chi-square with ``len(result.names)`` degrees of freedom for honest
    Gaussian sigmas (simulation studies)."""
    e = [float(wrap_angle(result.values[n] - truth[n])) if n in ("psi", "phi") else result.values[n] - truth[n]
         for n in result.names]
    return mahalanobis2(e, [result.sigma[n] for n in result.names], result.correlation)


def recovery_errors(result, truth, q0_true):
    """Errors of a result against a known truth (simulation studies).

    Returns a dict: ``attitude_deg`` (quaternion distance at t0),
    ``rate_deg_s`` (largest body-rate component error at t0), per-angle
    wrapped Euler errors ``psi_deg``, ``alpha_deg``, ``phi_deg``, and the
    absolute error of every other estimated parameter by name.
    """
    out = {"attitude_deg": math.degrees(float(quaternion_distance(result.q[0], q0_true)))}
    w_true = np.array([truth["wx"], truth["wy"], truth["wz"]])
    out["rate_deg_s"] = math.degrees(float(np.max(np.abs(result.omega_B[0] - w_true))))
    psi, alpha, phi = euler_from_quaternion(q0_true)
    for name, est, tru in zip(("psi", "alpha", "phi"), result.euler, (psi, alpha, phi), strict=True):
        out[f"{name}_deg"] = abs(math.degrees(float(wrap_angle(est - tru))))
    for n, v in result.values.items():
        if n in truth and n not in ("wx", "wy", "wz", "psi", "alpha", "phi"):
            out[n] = abs(v - truth[n])
    return out
