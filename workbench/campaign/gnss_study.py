"""The method-G study: the published accuracy study of the GNSS-visibility method.

Belokonov, Kramlikh and Lomaka 2019 (the method-G paper; the references of
``docs/design.md``): 400 initial states with ``|w| <= 3`` deg/s, the
antenna-axis series on a 1500 s arc measured to 3 sigma = 15 deg, the
two-step fit; sigma 5 deg in angles and 0.12 deg/s in rates (variant
``axis-noise``, :func:`workbench.campaign.draws.perturb_axes`). Variants
``cone`` and ``lsq`` fit a simulated tracked-satellite log instead.
"""

from __future__ import annotations

import dataclasses
import math
import time
from types import SimpleNamespace

import numpy as np

from workbench.campaign.draws import axis_noise_rms, perturb_axes
from workbench.campaign.solar_study import solar_errors
from workbench.campaign.studies import Study, Variant, fit_columns, register_study, row_head, run_truth
from workbench.core.frames import quaternion_about_axis, quaternion_multiply
from workbench.io.case import Parameter
from workbench.io.gnss_log import GnssLog
from workbench.methods import GnssProblem, build_gnss_problem, reconstruct_gnss
from workbench.simulation import simulate_gnss

#: The published accuracy of the antenna-axis measurements of the method-G
#: study: "not worse than 3 sigma = 15 deg" (Belokonov, Kramlikh and Lomaka
#: 2019, Monte Carlo step 2; ``docs/design.md``, section 1).
AXIS_ERROR_3SIGMA_DEG = 15.0


def _axis_noise_problem(problem, eta, sigma_rad):
    """``problem`` fitted to the axis series ``eta`` whose error law is known.

    The noise-floor test of :func:`workbench.methods.reconstruct_gnss`
    compares the axis residual with ``problem.axis_error_law``; for a
    series with a known error law that is :func:`axis_noise_rms`, not the
    estimator's bootstrap.
    """

    @dataclasses.dataclass
    class KnownNoiseProblem(GnssProblem):
        axis_rms: float = 0.0
        noise_source: str = "the drawn axis-measurement error (known law)"

        def axis_error_law(self, x, draws=0, seed=0):
            # independent rotations at each epoch: no correlation
            return self.axis_rms, np.zeros(1)

    kw = {f.name: getattr(problem, f.name) for f in dataclasses.fields(GnssProblem)}
    kw.update(eta=np.array(eta, dtype=float), valid=np.ones(len(eta), dtype=bool),
              noise_source="the drawn axis-measurement error (known law)")
    return KnownNoiseProblem(**kw, axis_rms=axis_noise_rms(sigma_rad))


def gnss_errors(result, sim, axis_B, center_of_pressure_m=(0.0, 0.0, 0.0), torques=()):
    """Errors of a method-G fit against the truth or its exact twin, whichever is nearer.

    With the antenna on a principal axis ``k`` (and the centre of pressure
    on it, or drag off), the motion turned by 180 deg about that body axis,
    with the two other rate components reversed, has the same antenna-axis
    history (:func:`workbench.methods.gnss.axis_twin`): no GNSS data can
    separate the two, so the fit is scored against the nearer one (by the
    quaternion distance at t0), as ``benchmarks/gnss_study.py`` does.

    Returns
    -------
    dict
        :func:`solar_errors` of the nearer motion plus ``twin`` (1.0 when it
        is the twin, else 0.0).
    """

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

    t0 = time.perf_counter()
    truth = run_truth(case, state)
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
        row = row_head(case, run, seed, variant.name, state)
        row.update(gnss_errors(res, sim, case.antenna_axis, case.center_of_pressure_m, case.torques))
        row.update(fit_columns(res, wall, sim_wall))
        row.update({"noise_sigma_a": 0.0,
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


#: The box of lambda and mu when the published-way variant frees them (the
#: method-S paper's box, ``docs/design.md``, section 1).
FREE_MODEL_BOUNDS = {"lambda": (0.7, 1.5), "mu": (-0.5, 0.5)}


def _axis_noise_published(free=False, stop_rule="stall"):
    """The published experiment fitted the published way: rand/1/bin, one run, no scan, no polish.

    ``stop_rule`` as for the method-S study's published-way variants.
    """

    def fit_case(c):
        params = dict(c.parameters)
        if free:
            params.update({n: Parameter(n, bounds=b) for n, b in FREE_MODEL_BOUNDS.items()})
        de = dataclasses.replace(c.de, strategy="published", polish=False, stop_rule=stop_rule)
        return c.replace(gnss_objective="axis", parameters=params, de=de)

    return fit_case


GNSS_VARIANTS = {
    # exact = the fit sees the simulation's own measurement model (the drawn axis errors)
    "axis-noise": Variant("axis-noise", "the published experiment: the true antenna axis turned by "
                          f"random rotations (3 sigma = {AXIS_ERROR_3SIGMA_DEG:g} deg), two-step fit",
                          _axis_noise_case, exact=True),
    "cone": Variant("cone", "simulated tracked-satellite log, per-epoch cone estimator, two-step fit",
                    _gnss_estimator("cone")),
    "lsq": Variant("lsq", "simulated tracked-satellite log, the published per-epoch linear "
                   "least-squares estimator, two-step fit", _gnss_estimator("lsq")),
    # the published way (docs/validation.md, "Why the published figures differ")
    "axis-noise-published": Variant("axis-noise-published", "the published experiment fitted the published "
                                    "way: rand/1/bin, one run, no scan, no polish",
                                    _axis_noise_published(), exact=True),
    "axis-noise-published-collapse": Variant("axis-noise-published-collapse", "as axis-noise-published, but "
                                             "run on until the population has collapsed or "
                                             "[de].max_generations",
                                             _axis_noise_published(stop_rule="collapse"), exact=True),
    "axis-noise-published-collapse-free": Variant("axis-noise-published-collapse-free", "as "
                                                  "axis-noise-published-collapse, lambda and mu free",
                                                  _axis_noise_published(free=True, stop_rule="collapse"),
                                                  exact=True),
}

#: The published method-G result (``docs/design.md``, section 1): sigma 5 deg
#: in angles and 0.12 deg/s in rates, given here as 3 sigma for
#: :func:`workbench.campaign.report.comparison`.
GNSS_PUBLISHED = {"attitude_3sigma_deg": 3 * 5.0, "rate_3sigma_deg_s": 3 * 0.12,
                  "attitude_sigma_deg": 5.0, "rate_sigma_deg_s": 0.12}

register_study(Study(
    method="gnss", run=run_gnss, variants=GNSS_VARIANTS,
    default_variants=("axis-noise", "cone", "lsq"), max_rate_deg_s=3.0, duration_s=1500.0,
    published={v: dict(GNSS_PUBLISHED) for v in GNSS_VARIANTS}, current_noise=False))

