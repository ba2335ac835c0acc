"""Monte Carlo campaigns: the published 400-run accuracy studies, on Dask.

Both source papers judge their methods by statistical simulation
(``docs/design.md``, section 1): draw random initial states, simulate the
measurements, fit them and histogram the errors against the truth. For
method S (Belokonov, Kramlikh, Lomaka and Nikolaev 2019, section 5; the
references of ``docs/design.md``):

1. 400 initial states ``wx, wy, wz, psi, alpha, phi``, "each uniformly
   distributed", ``|w| <= 1 deg/s``, psi and phi in [0, 360) deg, alpha in
   [0, 180) deg;
2. noise-free currents simulated WITH the Earth albedo;
3. each data set fitted twice, with and without the albedo model;
4. the errors histogrammed with their mean M and standard deviation sigma
   (the published Figs. 7 and 8).

The layers, from the core out:

* :func:`draw_initial_state` (one run's truth from ``(seed, run)``),
  :func:`run_one` (simulate, then reconstruct per model variant, then the
  errors: one table row per variant), :func:`solar_errors`;
* :func:`run_campaign`: the dask.distributed engine (a ``LocalCluster`` with
  one single-threaded worker process per core by default, or an existing
  cluster by its scheduler address), results rewritten atomically to a
  Parquet file as runs finish, resume, progress bar;
* :func:`summarise` and :func:`comparison`: the report's numbers;
  :func:`workbench.viz.figures.campaign_report` writes them with the
  figures.

Method registry
---------------
What a run does depends on ``case.method``: :data:`STUDIES` maps a method to
a :class:`Study` (how states are drawn, the run function, the model
variants, the published values). Method G is registered below the same
way: ``Study(method="gnss", run=run_gnss, variants=GNSS_VARIANTS,
max_rate_deg_s=3.0, duration_s=1500.0)``; :func:`run_gnss` returns one row
dict per variant with the same error columns (:data:`ERROR_COLUMNS`).
Its published experiment (Belokonov, Kramlikh and Lomaka 2019, the
method-G paper): 400 initial states with
``|w| <= 3`` deg/s, the antenna-axis series on a 1500 s arc measured to
3 sigma = 15 deg, the two-step fit; sigma 5 deg in angles and 0.12 deg/s
in rates (variant ``axis-noise``, :func:`perturb_axes`). Variants ``cone``
and ``lsq`` fit a simulated tracked-satellite log instead.

Noise-free data and the noise-floor test
----------------------------------------
:func:`workbench.methods.estimation.reconstruct` restarts DE (up to ``[de].restarts``
times) until the reduced chi-square of the residuals against the known
noise is below ``FLOOR_CHI2``. With zero noise the test needs a stand-in
sigma, chosen per variant by what the variant's misfit at the true
solution is:

* a variant that fits with the simulation's own model (``exact``, the
  ``albedo`` variant) reaches ~0 at the truth (measured 2e-7 A RMS: the
  integrator), so its floor is :data:`EXACT_FLOOR_A` (1e-4 A, or the
  simulated noise when there is some). With the nominal 0.01 A instead, a
  wrong minimum was accepted on a 15-minute arc
  (87 deg off at 0.006 A RMS, measured);
* a variant with a different model (``no-albedo``) cannot go below its
  model error (measured 0.004 A RMS for A = 0.1 on the 68-minute arc), so it
  is tested against a nominal sensor noise: the case's ``[telemetry]
  noise_sigma_a``, else :data:`NOMINAL_NOISE_A` (0.01 A). Its local minima
  (reduced chi-square 50-600 against 0.01 A, measured) still restart DE,
  while its model error passes: that error is what the study measures, not
  a failed search.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import signal
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from workbench.core.errors import InputError
from workbench.io.atomic import replace_atomic

#: Noise sigma (A) for the fit's noise-floor test on noise-free data when the
#: case gives none (module docstring).
NOMINAL_NOISE_A = 0.01
#: Noise sigma (A) for the floor test of a variant fitted with the
#: simulation's own model on noise-free data (module docstring).
EXACT_FLOOR_A = 1e-4

#: Signed error columns of every row, in the report's order: (column, label,
#: unit). Euler-angle errors are estimate - truth wrapped to (-180, 180] deg.
ERROR_COLUMNS = (
    ("psi_err_deg", "psi", "deg"),
    ("alpha_err_deg", "alpha", "deg"),
    ("phi_err_deg", "phi", "deg"),
    ("wx_err_deg_s", "wx", "deg/s"),
    ("wy_err_deg_s", "wy", "deg/s"),
    ("wz_err_deg_s", "wz", "deg/s"),
    ("att_t0_deg", "attitude at t0 (quaternion distance)", "deg"),
    ("att_arc_max_deg", "attitude, largest along the arc", "deg"),
)
ANGLE_ERRORS = ("psi_err_deg", "alpha_err_deg", "phi_err_deg")
RATE_ERRORS = ("wx_err_deg_s", "wy_err_deg_s", "wz_err_deg_s")


# --------------------------------------------------------------------------
# drawing the initial states


def draw_initial_state(seed, run, max_rate_deg_s=1.0):
    """One run's initial state, reproducible from ``(seed, run)`` alone.

    The published draw (module docstring): every component uniform, with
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


# --------------------------------------------------------------------------
# model variants and the method registry


@dataclass(frozen=True)
class Variant:
    """A model variant fitted to every run's data.

    ``fit_case(case) -> Case`` returns the case the fit uses; ``exact``
    says that it is the simulation's own model (the noise-floor test then
    uses :data:`EXACT_FLOOR_A` on noise-free data; module docstring).
    """

    name: str
    description: str
    fit_case: Callable
    exact: bool = False


@dataclass(frozen=True)
class Study:
    """How a campaign runs for one ``case.method``.

    Attributes
    ----------
    method : str
    run : callable
        ``run(case, state, variants, *, run, seed, noise_sigma) -> list[dict]``
        (``variants``: a list of :class:`Variant`), one row per variant with the :data:`ERROR_COLUMNS` and the fit's
        ``J``, ``generations``, ``wall_s``.
    variants : dict
        name -> :class:`Variant`.
    default_variants : tuple
    max_rate_deg_s : float
        Bound of ``|w|`` of the drawn initial states.
    duration_s : float or None
        Arc length of the study (None: the case's).
    published : dict
        Published figures for :func:`comparison`: variant -> {quantity: value}.
    """

    method: str
    run: Callable
    variants: dict
    default_variants: tuple
    max_rate_deg_s: float
    duration_s: float | None = None
    published: dict = field(default_factory=dict)
    current_noise: bool = True      # False: ``--noise`` (a current noise, A) does not apply


STUDIES = {}


def register_study(study):
    """Make campaigns of ``study.method`` cases possible (see the module docstring)."""
    STUDIES[study.method] = study
    return study


def study_for(case):
    """The :class:`Study` of ``case.method`` (InputError if there is none)."""
    if case.frame == "inertial-sun":
        raise InputError("no Monte Carlo study for the free-tumbler model (frame \"inertial-sun\"): "
                         "the studies draw states in the orbital frame", case.source, "key [case].frame")
    try:
        return STUDIES[case.method]
    except KeyError:
        raise InputError(f"no Monte Carlo study for method {case.method!r} in this build "
                         f"(available: {', '.join(sorted(STUDIES))})", case.source,
                         "key [case].method") from None


def _with_albedo(case):
    # the case's albedo model; a case without one is simulated and fitted
    # with the Lambertian Earth (the study is about the albedo)
    return case if case.albedo != "none" else case.replace(albedo="lambert")


SOLAR_VARIANTS = {
    "albedo": Variant("albedo", "fitted with the albedo model of the simulation (the case's; "
                      "lambert if it has none)", _with_albedo, exact=True),
    "no-albedo": Variant("no-albedo", "fitted without albedo (albedo = none, A fixed at 0)",
                         lambda c: c.replace(albedo="none")),
    "view-factor": Variant("view-factor", "fitted with the view-factor approximation",
                           lambda c: c.replace(albedo="view-factor")),
}


# --------------------------------------------------------------------------
# one run (method S)


def solar_errors(result, sim):
    """Errors of a method-S fit against the simulated truth (signed, deg and deg/s).

    Parameters
    ----------
    result : workbench.methods.estimation.Result
    sim : workbench.simulation.Simulation

    Returns
    -------
    dict
        The :data:`ERROR_COLUMNS` plus ``att_arc_rms_deg``, ``rate_err_max_deg_s``
        and, for lambda, mu, A, p, the estimate and its error ``*_err``.
    """
    from workbench.core.frames import euler_from_quaternion, quaternion_distance, wrap_angle
    est = np.array(result.euler)
    tru = np.array([float(a) for a in euler_from_quaternion(sim.q[0])])
    d_ang = np.degrees(wrap_angle(est - tru))
    d_w = np.degrees(result.omega_B[0] - sim.omega_B[0])
    # the fit's grid and the simulation's grid share t = 0 and the step when
    # the sampling is a multiple of the step; compare at the common times
    common, i_r, i_s = np.intersect1d(np.round(result.t, 6), np.round(sim.t_grid, 6),
                                      return_indices=True)
    along = np.degrees(quaternion_distance(result.q[i_r], sim.q[i_s]))
    row = {"psi_err_deg": d_ang[0], "alpha_err_deg": d_ang[1], "phi_err_deg": d_ang[2],
           "wx_err_deg_s": d_w[0], "wy_err_deg_s": d_w[1], "wz_err_deg_s": d_w[2],
           "att_t0_deg": math.degrees(float(quaternion_distance(result.q[0], sim.q[0]))),
           "att_arc_max_deg": float(along.max()),
           "att_arc_rms_deg": float(np.sqrt(np.mean(along ** 2))),
           "rate_err_max_deg_s": float(np.max(np.abs(d_w)))}
    for n in ("A", "lambda", "mu", "p"):
        if n in result.values:
            row[f"{n}_est"] = float(result.values[n])
            row[f"{n}_err"] = float(result.values[n] - sim.truth[n]) if n in sim.truth else math.nan
    return {k: float(v) for k, v in row.items()}


def run_solar(case, state, variants, *, run, seed, noise_sigma=0.0):
    """One method-S run: simulate with albedo, fit each variant, the errors.

    Parameters
    ----------
    case : workbench.io.case.Case
        The study's case: orbit, arc, spacecraft, model, parameter box, DE
        settings. Parameters that are not drawn (A, lambda, mu, p) take the
        case's ``[truth]`` (else its fixed values, else the published Aist-1
        estimate).
    state : dict
        :func:`draw_initial_state`.
    variants : sequence of Variant
    run, seed : int
        Recorded in the rows.
    noise_sigma : float
        Current noise of the simulated data, A (published: 0).

    Returns
    -------
    list of dict, one per variant
    """
    from workbench.io.telemetry import Telemetry
    from workbench.methods import reconstruct
    from workbench.simulation import simulate

    t0 = time.perf_counter()
    base = _with_albedo(case)
    truth = dict(PUBLISHED_ESTIMATE)
    truth.update({n: p.value for n, p in base.parameters.items() if p.fixed})
    truth.update(base.truth or {})
    truth.update({n: state[n] for n in ("wx", "wy", "wz", "psi", "alpha", "phi")})
    sim = simulate(base.replace(truth=truth), seed=state["de_seed"], noise_sigma=noise_sigma)
    sim_wall = time.perf_counter() - t0
    tel = Telemetry(t_s=sim.t_s, currents=sim.currents, columns=sim.columns, epoch=sim.epoch,
                    source=f"campaign run {run}")
    k = len(case.panels)
    nominal = case.noise_sigma_a if case.noise_sigma_a is not None else np.full(k, NOMINAL_NOISE_A)
    rows = []
    for variant in variants:
        if variant.exact:
            floor = np.full(k, noise_sigma if noise_sigma > 0 else EXACT_FLOOR_A)
        else:
            floor = np.maximum(nominal, noise_sigma)
        fit = variant.fit_case(case).replace(noise_sigma_a=floor)
        fit.de.seed = state["de_seed"]
        t1 = time.perf_counter()
        res = reconstruct(fit, telemetry=tel)
        wall = time.perf_counter() - t1
        row = _row_head(case, run, seed, variant.name, state)
        row.update(solar_errors(res, sim))
        row.update({"J": float(res.J), "chi2": float(res.chi2), "floor_reached": bool(res.floor_reached),
                    "generations": int(res.generations), "evaluations": int(res.evaluations),
                    "wall_s": float(wall), "sim_wall_s": float(sim_wall),
                    "noise_sigma_a": float(noise_sigma), "floor_sigma_a": float(np.max(floor))})
        rows.append(row)
    return rows


def _row_head(case, run, seed, variant, state):
    w = np.array([state["wx"], state["wy"], state["wz"]])
    return {"run": int(run), "variant": variant, "method": case.method, "seed": int(seed),
            "de_seed": int(state["de_seed"]),
            "wx_true_deg_s": math.degrees(state["wx"]), "wy_true_deg_s": math.degrees(state["wy"]),
            "wz_true_deg_s": math.degrees(state["wz"]),
            "w_norm_deg_s": math.degrees(float(np.linalg.norm(w))),
            "psi_true_deg": math.degrees(state["psi"]), "alpha_true_deg": math.degrees(state["alpha"]),
            "phi_true_deg": math.degrees(state["phi"]),
            "worker": f"{socket.gethostname()}:{os.getpid()}"}


#: The published Aist-1 estimate (``docs/design.md``, section 1) for the
#: parameters the study does not draw, when the case gives no truth for them.
PUBLISHED_ESTIMATE = {"A": 0.102, "lambda": 0.832, "mu": 0.214, "p": -18.0, "k_a": 0.0}


register_study(Study(
    method="solar", run=run_solar, variants=SOLAR_VARIANTS,
    default_variants=("albedo", "no-albedo"), max_rate_deg_s=1.0, duration_s=None,
    published={"no-albedo": {"attitude_3sigma_deg": 12.0, "rate_3sigma_deg_s": 0.075}}))


# --------------------------------------------------------------------------
# method G (GNSS visibility): the published study of the second paper

#: The published accuracy of the antenna-axis measurements of the method-G
#: study: "not worse than 3 sigma = 15 deg" (Belokonov, Kramlikh and Lomaka
#: 2019, Monte Carlo step 2; ``docs/design.md``, section 1).
AXIS_ERROR_3SIGMA_DEG = 15.0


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


def _axis_noise_problem(problem, eta, sigma_rad):
    """``problem`` fitted to the axis series ``eta`` whose error law is known.

    The noise-floor test of :func:`workbench.methods.estimation.reconstruct_gnss`
    compares the axis residual with ``problem.expected_axis_error``; for a
    series with a known error law that is :func:`axis_noise_rms`, not the
    estimator's bootstrap.
    """
    import dataclasses

    from workbench.methods import GnssProblem

    @dataclasses.dataclass
    class KnownNoiseProblem(GnssProblem):
        axis_rms: float = 0.0
        noise_source: str = "the drawn axis-measurement error (known law)"

        def expected_axis_error(self, x, draws=0, seed=0):
            return self.axis_rms

    kw = {f.name: getattr(problem, f.name) for f in dataclasses.fields(GnssProblem)}
    kw.update(eta=np.array(eta, dtype=float), valid=np.ones(len(eta), dtype=bool),
              noise_source="the drawn axis-measurement error (known law)")
    return KnownNoiseProblem(**kw, axis_rms=axis_noise_rms(sigma_rad))


def gnss_errors(result, sim, axis_B, center_of_pressure_m=(0.0, 0.0, 0.0), torques=()):
    """Errors of a method-G fit against the truth or its exact twin, whichever is nearer.

    With the antenna on a principal axis ``k`` (and the centre of pressure
    on it, or drag off), the motion turned by 180 deg about that body axis,
    with the two other rate components reversed, has the same antenna-axis
    history (:func:`workbench.methods.estimation.axis_twin`): no GNSS data can
    separate the two, so the fit is scored against the nearer one (by the
    quaternion distance at t0), as ``benchmarks/gnss_study.py`` does.

    Returns
    -------
    dict
        :func:`solar_errors` of the nearer motion plus ``twin`` (1.0 when it
        is the twin, else 0.0).
    """
    from types import SimpleNamespace

    from workbench.core.frames import quaternion_about_axis, quaternion_multiply
    row = solar_errors(result, sim)
    row["twin"] = 0.0
    axis = np.asarray(axis_B, dtype=float)
    k = int(np.argmax(np.abs(axis)))
    d = np.asarray(center_of_pressure_m, dtype=float)
    if np.sum(np.abs(axis) > 1e-12) != 1 or ("aero" in torques and np.any(np.abs(np.delete(d, k)) > 1e-12)):
        return row
    sign = -np.ones(3)
    sign[k] = 1.0
    # a body-axis turn multiplies on the right, at every time of the history
    twin = SimpleNamespace(q=quaternion_multiply(sim.q, quaternion_about_axis(axis, math.pi)),
                           omega_B=sim.omega_B * sign, t_grid=sim.t_grid, truth=sim.truth)
    alt = solar_errors(result, twin)
    if alt["att_t0_deg"] < row["att_t0_deg"]:
        alt["twin"] = 1.0
        return alt
    return row


def run_gnss(case, state, variants, *, run, seed, noise_sigma=0.0):
    """One method-G run: simulate the motion and its measurements, fit each variant, the errors.

    Parameters
    ----------
    case : workbench.io.case.Case
        The study's case (``method = "gnss"``): orbit, arc, antenna,
        constellations, loss of lock, parameter box, DE settings. Parameters
        that are not drawn (lambda, mu, k_a) take the case's ``[truth]``,
        else its fixed values.
    state : dict
        :func:`draw_initial_state` (``|w| <= 3`` deg/s for this study).
    variants : sequence of Variant
        ``fit_case(case)`` gives the fit's case; the variant's
        ``axis_noise`` flag (see :data:`GNSS_VARIANTS`) selects the series.
    run, seed : int
    noise_sigma : float
        Must be 0 (the current noise of method S; the axis error of the
        ``axis-noise`` variant is :data:`AXIS_ERROR_3SIGMA_DEG`).

    Returns
    -------
    list of dict, one per variant
    """
    from workbench.io.telemetry import GnssLog
    from workbench.methods import build_gnss_problem, reconstruct_gnss
    from workbench.simulation import simulate_gnss

    t0 = time.perf_counter()
    truth = {n: p.value for n, p in case.parameters.items() if p.fixed}
    truth.update(case.truth or {})
    truth.update({n: state[n] for n in ("wx", "wy", "wz", "psi", "alpha", "phi")})
    base = case.replace(truth=truth)
    # loss of lock and axis noise from the run's own generator: reproducible per (seed, run)
    sim = simulate_gnss(base, seed=state["de_seed"])
    log = GnssLog(t_s=sim.t_s, tracked=sim.tracked, epoch=base.start, source=f"campaign run {run}")
    sigma = math.radians(AXIS_ERROR_3SIGMA_DEG / 3.0)
    eta, theta = perturb_axes(sim.axis_O, sigma, np.random.default_rng([int(seed), int(run), 7]))
    sim_wall = time.perf_counter() - t0
    rows = []
    for variant in variants:
        fit = variant.fit_case(base)
        fit.de.seed = state["de_seed"]
        t1 = time.perf_counter()
        problem = build_gnss_problem(fit, log)
        if variant.exact:
            problem = _axis_noise_problem(problem, eta, sigma)
        res = reconstruct_gnss(fit, problem=problem)
        wall = time.perf_counter() - t1
        p = res.problem
        err = np.degrees(np.arccos(np.clip(np.sum(p.eta[p.valid] * sim.axis_O[p.valid], axis=1), -1, 1)))
        row = _row_head(case, run, seed, variant.name, state)
        row.update(gnss_errors(res, sim, case.antenna_axis, case.center_of_pressure_m, case.torques))
        row.update({"J": float(res.J), "chi2": float(res.chi2), "floor_reached": bool(res.floor_reached),
                    "generations": int(res.generations), "evaluations": int(res.evaluations),
                    "wall_s": float(wall), "sim_wall_s": float(sim_wall),
                    "noise_sigma_a": 0.0,
                    "axis_meas_rms_deg": float(np.sqrt(np.mean(err ** 2))),
                    "axis_meas_max_deg": float(err.max()),
                    "axis_valid_fraction": float(np.mean(p.valid)),
                    "n_tracked_mean": float(np.mean([len(t) for t in sim.tracked]))})
        rows.append(row)
    return rows


def _gnss_estimator(name):
    def fit_case(c):
        return c.replace(gnss_objective="axis", axis_estimator=name)
    fit_case.__name__ = f"fit_with_{name}"
    return fit_case


def _axis_noise_case(c):
    return c.replace(gnss_objective="axis")


GNSS_VARIANTS = {
    # exact = the fit sees the simulation's own measurement model (the drawn axis errors)
    "axis-noise": Variant("axis-noise", "the published experiment: the true antenna axis turned by "
                          f"random rotations (3 sigma = {AXIS_ERROR_3SIGMA_DEG:g} deg), two-step fit",
                          _axis_noise_case, exact=True),
    "cone": Variant("cone", "simulated tracked-satellite log, per-epoch cone estimator, two-step fit",
                    _gnss_estimator("cone")),
    "lsq": Variant("lsq", "simulated tracked-satellite log, the published per-epoch linear "
                   "least-squares estimator, two-step fit", _gnss_estimator("lsq")),
}

#: The published method-G result (``docs/design.md``, section 1): sigma 5 deg
#: in angles and 0.12 deg/s in rates, given here as 3 sigma for :func:`comparison`.
GNSS_PUBLISHED = {"attitude_3sigma_deg": 3 * 5.0, "rate_3sigma_deg_s": 3 * 0.12,
                  "attitude_sigma_deg": 5.0, "rate_sigma_deg_s": 0.12}

register_study(Study(
    method="gnss", run=run_gnss, variants=GNSS_VARIANTS,
    default_variants=("axis-noise", "cone", "lsq"), max_rate_deg_s=3.0, duration_s=1500.0,
    published={v: dict(GNSS_PUBLISHED) for v in GNSS_VARIANTS}, current_noise=False))


def run_one(case, run, seed, variants=None, noise_sigma=0.0, study=None):
    """One campaign run (the unit of work sent to a Dask worker).

    Draws the state of ``(seed, run)`` and calls the run function of
    ``study`` (default: the registered study of ``case.method``; the engine
    sends the study object itself, so a study registered only in the
    client process runs on the workers too).

    Returns
    -------
    list of dict
        One row per variant.
    """
    study = study or study_for(case)
    names = tuple(variants or study.default_variants)
    state = draw_initial_state(seed, run, study.max_rate_deg_s)
    return study.run(case, state, [study.variants[n] for n in names], run=run, seed=seed,
                     noise_sigma=noise_sigma)


def study_case(case):
    """The case a study runs on: the study's arc length where it fixes one."""
    study = study_for(case)
    if study.duration_s is not None:
        case = case.replace(duration_s=study.duration_s)
    if case.duration_s is None:
        raise InputError("give [case].duration_s for a Monte Carlo campaign", case.source,
                         "key [case].duration_s")
    return case


def check_variants(case, variants):
    """The variant names, checked against the study of ``case.method``."""
    study = study_for(case)
    if not variants:
        return tuple(study.default_variants)
    bad = [v for v in variants if v not in study.variants]
    if bad:
        raise InputError(f"unknown variant {bad[0]!r}; expected some of {', '.join(study.variants)}",
                         "--variants")
    return tuple(dict.fromkeys(variants))


# --------------------------------------------------------------------------
# Parquet results


META_KEY = b"workbench.campaign"


def write_results(rows, path, meta):
    """Write the rows to ``path`` (Parquet) atomically, with the campaign metadata.

    Parquet files cannot be appended in place: the whole table goes to a
    temporary file in the same folder, then ``os.replace`` swaps it in, so a
    reader (or a killed campaign) never sees a half-written file.
    """
    import pandas as pd
    import pyarrow as pa
    import pyarrow.parquet as pq
    path = Path(path)
    df = rows if isinstance(rows, pd.DataFrame) else pd.DataFrame(rows)
    if len(df):
        df = df.sort_values(["run", "variant"], kind="stable").reset_index(drop=True)
    table = pa.Table.from_pandas(df, preserve_index=False)
    table = table.replace_schema_metadata({**(table.schema.metadata or {}),
                                           META_KEY: json.dumps(meta).encode()})
    replace_atomic(path, lambda tmp: pq.write_table(table, tmp))


def read_results(path):
    """Rows and metadata of a campaign file.

    Returns
    -------
    df : pandas.DataFrame
    meta : dict
    """
    import pyarrow.parquet as pq
    path = Path(path)
    try:
        # one open file: pq.read_table(path) opens the path twice (footer, then
        # pages), and a campaign's os.replace in between mixes two files
        # (measured: "Page was smaller than expected" while a writer ran)
        with open(path, "rb") as f:
            table = pq.read_table(f)
    except FileNotFoundError:
        raise InputError("no such file", str(path)) from None
    except (OSError, ValueError) as e:
        raise InputError(f"not a readable Parquet file ({e})", str(path)) from None
    raw = (table.schema.metadata or {}).get(META_KEY)
    if raw is None:
        raise InputError("not a workbench campaign file (no campaign metadata)", str(path))
    df = table.to_pandas()
    if not len(df.columns):          # written at the start, before the first run finished
        import pandas as pd
        df = pd.DataFrame({"run": pd.Series(dtype="int64"), "variant": pd.Series(dtype="object")})
    missing = {"run", "variant"} - set(df.columns)
    if missing:
        raise InputError(f"no column {sorted(missing)[0]!r}", str(path))
    return df, json.loads(raw)


# --------------------------------------------------------------------------
# the engine


@dataclass
class CampaignProgress:
    """What a caller sees after each finished run."""

    done: int           # runs finished (including those found in the file)
    total: int
    new_rows: list      # rows of the run just finished
    rows: object        # pandas.DataFrame of every row so far
    elapsed_s: float
    dashboard: str | None
    failed: int = 0


def campaign_meta(case, seed, noise_sigma, variants):
    from workbench.io.case import case_to_dict
    try:
        case_doc = case_to_dict(case)
    except Exception:  # noqa: BLE001 - a case the writer cannot express: keep the essentials
        case_doc = None
    return {"method": case.method, "case_name": case.name, "seed": int(seed),
            "noise_sigma_a": float(noise_sigma), "variants": list(variants),
            "max_rate_deg_s": study_for(case).max_rate_deg_s,
            "duration_s": case.duration_s, "case": case_doc}


@contextlib.contextmanager
def _workers_ignore_sigint():
    """Start worker processes with SIGINT ignored (they inherit SIG_IGN through exec).

    Ctrl-C in a terminal signals the whole process group: the client stops
    the campaign and closes the cluster (``workbench montecarlo``), while
    workers that took it themselves would die with a KeyboardInterrupt
    traceback each. Only in the main thread (where signals can be set).
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    prev = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, prev if prev is not None else signal.SIG_DFL)


def run_campaign(case, runs, out, *, variants=None, seed=None, noise_sigma=0.0, scheduler=None,
                 n_workers=None, retries=2, progress=True, on_progress=None, cancel=None,
                 dashboard_address="127.0.0.1:8787", client=None, connect_timeout="20s"):
    """Run (or resume) a Monte Carlo campaign on dask.distributed.

    Parameters
    ----------
    case : workbench.io.case.Case
    runs : int
        Runs 0 .. runs-1; those already in ``out`` (every requested variant
        present) are skipped, so a rerun resumes and a larger ``runs`` extends.
    out : str or Path
        Parquet file, rewritten atomically after every finished run.
    variants : sequence of str, optional
        Model variants (default: the study's, for method S ``albedo`` and
        ``no-albedo``).
    seed : int, optional
        Campaign seed (default ``case.de.seed``); run k is drawn from
        ``(seed, k)``.
    noise_sigma : float
        Current noise of the simulated data, A (published: 0).
    scheduler : str, optional
        Address of an existing Dask scheduler (``tcp://host:8786``); the
        workers must be able to import ``workbench``. Default: a
        ``LocalCluster`` with ``n_workers`` single-threaded processes.
    n_workers : int, optional
        Local worker processes (default: one per core).
    retries : int
        Dask retries of a run whose worker died.
    progress : bool
        A tqdm bar on stderr (runs done, ETA, dashboard address).
    on_progress : callable, optional
        Receives a :class:`CampaignProgress` after each finished run.
    cancel : threading.Event, optional
        Set it to stop: runs in flight are dropped, finished rows are kept.
    dashboard_address : str
        Of the local cluster (``":0"`` for any free port).
    client : distributed.Client, optional
        Use this client (and leave it open).
    connect_timeout : str
        How long to try reaching ``scheduler``.

    Returns
    -------
    pandas.DataFrame
        Every row of the file.
    """
    import pandas as pd
    from distributed import Client, LocalCluster, as_completed

    case = study_case(case)
    variants = check_variants(case, variants)
    if not isinstance(runs, int) or runs < 1:
        raise InputError(f"--runs must be a positive integer, got {runs!r}", "--runs")
    seed = case.de.seed if seed is None else int(seed)
    out = Path(out)
    if not out.parent.is_dir():
        raise InputError("the output folder does not exist", str(out))
    if noise_sigma and not study_for(case).current_noise:
        raise InputError(f"--noise (a current noise, A) does not apply to method {case.method!r}",
                         "--noise")
    meta = campaign_meta(case, seed, noise_sigma, variants)
    rows = []
    if out.exists():
        old, old_meta = read_results(out)
        for k in ("method", "seed", "noise_sigma_a", "case_name", "duration_s"):
            if old_meta.get(k) != meta[k]:
                raise InputError(f"was made with {k} = {old_meta.get(k)!r}, this campaign has "
                                 f"{meta[k]!r}: resume with the same settings or use another --out",
                                 str(out))
        meta["variants"] = list(dict.fromkeys(old_meta.get("variants", []) + list(variants)))
        rows = old.to_dict("records")
    have = {}
    for r in rows:
        have.setdefault(int(r["run"]), set()).add(r["variant"])
    todo = [(k, tuple(v for v in variants if v not in have.get(k, ())))
            for k in range(runs)]
    todo = [(k, v) for k, v in todo if v]
    total = runs
    done = runs - len(todo)
    if not out.exists():
        write_results(rows, out, meta)
    cancel = cancel or threading.Event()
    t0 = time.perf_counter()
    if not todo:
        return pd.DataFrame(rows) if rows else pd.DataFrame()

    own_cluster = own_client = None
    finished = threading.Event()
    bar = None
    failed = 0
    try:
        if client is None:
            if scheduler:
                try:
                    own_client = client = Client(scheduler, timeout=connect_timeout)
                except (OSError, TimeoutError) as e:
                    raise InputError(f"cannot connect to the Dask scheduler {scheduler!r} ({e})",
                                     "--scheduler") from None
            else:
                n = n_workers or os.cpu_count() or 1
                # one thread per process: numba's own threads would oversubscribe the cores
                # silence_logs: the workers' warnings (a run cancelled on Ctrl-C, ...)
                # would break the progress bar and the one-line messages
                with _workers_ignore_sigint():
                    own_cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                               host="127.0.0.1", dashboard_address=dashboard_address,
                                               silence_logs=logging.ERROR,
                                               env={"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"})
                own_client = client = Client(own_cluster)
        dash = client.dashboard_link if getattr(client, "dashboard_link", None) else None
        if progress:
            from tqdm import tqdm
            bar = tqdm(total=total, initial=done, unit="run", desc="campaign", dynamic_ncols=True,
                       smoothing=0.1)
            if dash:
                bar.set_postfix_str(f"dashboard {dash}")
        study = study_for(case)
        futures = [client.submit(run_one, case, k, seed, v, noise_sigma, study,
                                 key=f"mc-{seed}-{k}-{'+'.join(v)}-{time.time_ns()}",
                                 pure=False, retries=retries) for k, v in todo]
        ac = as_completed(futures, with_results=False)

        def watch_cancel():
            # Stop must not wait for the run in flight: cancelling the futures
            # wakes the loop below
            while not finished.wait(0.25):
                if cancel.is_set():
                    client.cancel(futures)
                    return
        threading.Thread(target=watch_cancel, name="campaign-cancel", daemon=True).start()
        for fut in ac:
            if cancel.is_set() or fut.status == "cancelled":
                break
            try:
                new = fut.result()
            except InputError:
                raise
            except Exception as e:  # noqa: BLE001 - a run that fails keeps failing: report, go on
                failed += 1
                import sys
                sys.stderr.write(f"\ncampaign: {fut.key} failed: {type(e).__name__}: {e}\n")
                continue
            rows.extend(new)
            write_results(rows, out, meta)
            done += 1
            if bar is not None:
                bar.update(1)
            if on_progress is not None:
                on_progress(CampaignProgress(done=done, total=total, new_rows=new,
                                             rows=pd.DataFrame(rows), elapsed_s=time.perf_counter() - t0,
                                             dashboard=dash, failed=failed))
        if cancel.is_set():
            client.cancel(futures)
    finally:
        finished.set()
        if bar is not None:
            bar.close()
        if own_client is not None:
            own_client.close()
        if own_cluster is not None:
            own_cluster.close()
    if failed:
        import sys
        sys.stderr.write(f"campaign: {failed} run(s) failed; rerun the same command to retry them\n")
    return pd.DataFrame(rows)


# --------------------------------------------------------------------------
# the report's numbers


def summarise(df):
    """Mean M, standard deviation sigma and 3 sigma of every error, per variant.

    sigma is the sample standard deviation (``ddof=1``), as for the
    published histograms' "sigma".

    Returns
    -------
    pandas.DataFrame
        Columns ``variant, quantity, label, unit, n, M, sigma, three_sigma,
        rms, max_abs``.
    """
    import pandas as pd
    out = []
    for variant, d in df.groupby("variant", sort=False):
        for col, label, unit in ERROR_COLUMNS:
            if col not in d:
                continue
            x = d[col].to_numpy(dtype=float)
            x = x[np.isfinite(x)]
            n = len(x)
            s = float(np.std(x, ddof=1)) if n > 1 else math.nan
            out.append({"variant": variant, "quantity": col, "label": label, "unit": unit, "n": n,
                        "M": float(np.mean(x)) if n else math.nan, "sigma": s, "three_sigma": 3 * s,
                        "rms": float(np.sqrt(np.mean(x * x))) if n else math.nan,
                        "max_abs": float(np.max(np.abs(x))) if n else math.nan})
    return pd.DataFrame(out)


def comparison(df, method="solar"):
    """Our 3-sigma attitude and rate errors next to the published ones.

    Attitude: the largest 3 sigma of the three Euler-angle errors; rate:
    the largest 3 sigma of the three rate components (the published figures
    give M and sigma per angle and per component; the text quotes one 3-sigma
    value for each kind). Each variant has a row over all its runs and one
    over the runs whose fit reached its noise floor (``"<variant>, floor
    reached"``): a fit that did not is flagged to the analyst as a miss (a
    local minimum), so the second row is the accuracy of the fits one would
    accept.

    Returns
    -------
    pandas.DataFrame
        ``variant, n, attitude_3sigma_deg, rate_3sigma_deg_s,
        att_t0_3sigma_deg, published_attitude_3sigma_deg,
        published_rate_3sigma_deg_s``.
    """
    import pandas as pd
    pub = STUDIES[method].published if method in STUDIES else {}
    groups = list(df.groupby("variant", sort=False))
    parts = [(v, v, d) for v, d in groups]
    if "floor_reached" in df:
        parts += [(f"{v}, floor reached", v, d[d.floor_reached.astype(bool)]) for v, d in groups]
    rows = []
    for label, variant, d in parts:
        by = summarise(d).set_index("quantity") if len(d) else None

        def three(cols, by=by):
            return float(by.loc[list(cols), "three_sigma"].max()) if by is not None else math.nan
        rows.append({
            "variant": label, "n": int(len(d)),
            "attitude_3sigma_deg": three(ANGLE_ERRORS),
            "rate_3sigma_deg_s": three(RATE_ERRORS),
            "att_t0_3sigma_deg": three(["att_t0_deg"]),
            "published_attitude_3sigma_deg": pub.get(variant, {}).get("attitude_3sigma_deg", math.nan),
            "published_rate_3sigma_deg_s": pub.get(variant, {}).get("rate_3sigma_deg_s", math.nan),
        })
    return pd.DataFrame(rows)


def format_comparison(comp):
    """The comparison table as text (printed by ``workbench report``)."""
    lines = [f"{'variant':<26} {'runs':>5} {'attitude 3s':>12} {'published':>10} "
             f"{'rate 3s':>10} {'published':>10} {'q-dist 3s':>10}",
             f"{'':<26} {'':>5} {'deg':>12} {'deg':>10} {'deg/s':>10} {'deg/s':>10} {'deg':>10}"]
    for r in comp.itertuples():
        def f(x, p):
            return "-" if not np.isfinite(x) else f"{x:.{p}f}"
        lines.append(f"{r.variant:<26} {r.n:>5} {f(r.attitude_3sigma_deg, 3):>12} "
                     f"{f(r.published_attitude_3sigma_deg, 1):>10} {f(r.rate_3sigma_deg_s, 5):>10} "
                     f"{f(r.published_rate_3sigma_deg_s, 3):>10} {f(r.att_t0_3sigma_deg, 3):>10}")
    return "\n".join(lines)
