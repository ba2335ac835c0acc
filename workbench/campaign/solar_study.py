"""The method-S study: the published 400-run accuracy study of the solar-panel method.

Belokonov, Kramlikh, Lomaka and Nikolaev 2019, section 5 (the references of
``docs/design.md``):

1. 400 initial states ``wx, wy, wz, psi, alpha, phi``, "each uniformly
   distributed", ``|w| <= 1 deg/s``, psi and phi in [0, 360) deg, alpha in
   [0, 180) deg (:func:`workbench.campaign.draws.draw_initial_state`);
2. noise-free currents simulated WITH the Earth albedo;
3. each data set fitted twice, with and without the albedo model
   (:data:`SOLAR_VARIANTS`);
4. the errors histogrammed with their mean M and standard deviation sigma
   (the published Figs. 7 and 8; :mod:`workbench.campaign.report`).

Noise-free data and the noise-floor test
----------------------------------------
:func:`workbench.methods.reconstruct` restarts DE (up to ``[de].restarts``
times) until the p-value of the residual chi-square against the known
noise reaches :data:`~workbench.fit.noise_floor.ACCEPT_P`. With zero noise
the test needs a stand-in sigma, chosen per variant by what the variant's
misfit at the true solution is:

* a variant that fits with the simulation's own model (``exact``, the
  ``albedo`` variant) reaches ~0 at the truth (measured 2e-7 A RMS: the
  integrator), so its floor is :data:`EXACT_FLOOR_A` (1e-4 A, or the
  simulated noise when there is some). With the nominal 0.01 A instead, a
  wrong minimum was accepted on a 15-minute arc
  (87 deg off at 0.006 A RMS, measured);
* the ``no-albedo`` variant leaves the albedo current out on purpose; the
  method adds the part of it the fit cannot absorb to the noise as a model
  error (``docs/design.md``, section 9), so it is tested against the same
  :data:`EXACT_FLOOR_A` plus that model error. Against the nominal 0.01 A
  it used before, a wrong fit 151 deg from the truth passed at reduced
  chi-square 1.10, while the correct fits' misfit is 0.004 A RMS;
* a variant with another approximate model whose error the method does not
  know (``view-factor``) is tested against a nominal sensor noise: the
  case's ``[telemetry] noise_sigma_a``, else :data:`NOMINAL_NOISE_A`
  (0.01 A).
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from workbench.campaign.studies import Study, Variant, fit_columns, register_study, row_head
from workbench.core.frames import euler_from_quaternion, quaternion_distance, wrap_angle
from workbench.io.case import Parameter
from workbench.io.telemetry_csv import Telemetry
from workbench.methods import reconstruct
from workbench.simulation import simulate

#: Noise sigma (A) for the fit's noise-floor test on noise-free data when the
#: case gives none (module docstring).
NOMINAL_NOISE_A = 0.01
#: Noise sigma (A) for the floor test of a variant fitted with the
#: simulation's own model on noise-free data (module docstring).
EXACT_FLOOR_A = 1e-4

#: The published Aist-1 estimate (``docs/design.md``, section 1) for the
#: parameters the study does not draw, when the case gives no truth for them.
PUBLISHED_ESTIMATE = {"A": 0.102, "lambda": 0.832, "mu": 0.214, "p": -18.0, "k_a": 0.0}


def _with_albedo(case):
    # the case's albedo model; a case without one is simulated and fitted
    # with the Lambertian Earth (the study is about the albedo)
    return case if case.albedo != "none" else case.replace(albedo="lambert")


def study_truth(case):
    """The parameters a run simulates with, besides the drawn state.

    The case's ``[truth]``, else its fixed values, else :data:`PUBLISHED_ESTIMATE`.
    """
    truth = dict(PUBLISHED_ESTIMATE)
    truth.update({n: p.value for n, p in case.parameters.items() if p.fixed})
    truth.update(case.truth or {})
    return truth


#: The model parameters the published-way variants fix at the truth in
#: ``*-fixed`` (the paper does not say whether it estimated them).
MODEL_PARAMETERS = ("lambda", "mu", "p")


def _published_way(polish=False, fixed=(), stop_rule="stall"):
    """A no-albedo fit the published way: rand/1/bin, one run, the smoothed grid.

    ``stop_rule="stall"`` is the published rule (the best J improved by less
    than ``[de].tol`` over ``[de].patience`` generations); ``"collapse"``
    runs on until the population has converged as well.
    """

    def fit_case(c):
        truth = study_truth(c)
        params = dict(c.parameters)
        for n in fixed:
            params[n] = Parameter(n, value=truth[n])
        de = dataclasses.replace(c.de, strategy="published", polish=polish, start="de", stop_rule=stop_rule)
        return c.replace(albedo="none", parameters=params, de=de)

    return fit_case


SOLAR_VARIANTS = {
    "albedo": Variant("albedo", "fitted with the albedo model of the simulation (the case's; "
                      "lambert if it has none)", _with_albedo, exact=True),
    "no-albedo": Variant("no-albedo", "fitted without albedo (albedo = none, A fixed at 0)",
                         lambda c: c.replace(albedo="none")),
    "view-factor": Variant("view-factor", "fitted with the view-factor approximation",
                           lambda c: c.replace(albedo="view-factor")),
    # the published way (docs/validation.md, "Why the published figures differ")
    "published": Variant("published", "without albedo, the published way: rand/1/bin, stop when J "
                         "improves by < tol over patience generations, one run, no polish",
                         _published_way()),
    "published-polish": Variant("published-polish", "as published, then the local polish",
                                _published_way(polish=True)),
    "published-fixed": Variant("published-fixed", "as published, lambda, mu and p fixed at the truth",
                               _published_way(fixed=MODEL_PARAMETERS)),
    "published-collapse": Variant("published-collapse", "as published, but run on until the population "
                                  "has collapsed (the robust stop rule) or [de].max_generations",
                                  _published_way(stop_rule="collapse")),
}


def solar_errors(result, sim):
    """Errors of a method-S fit against the simulated truth (signed, deg and deg/s).

    Parameters
    ----------
    result : workbench.methods.Result
    sim : workbench.simulation.Simulation

    Returns
    -------
    dict
        The :data:`ERROR_COLUMNS` plus ``att_arc_rms_deg``, ``rate_err_max_deg_s``
        and, for lambda, mu, A, p, the estimate and its error ``*_err``.
    """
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

    t0 = time.perf_counter()
    base = _with_albedo(case)
    truth = study_truth(base)
    truth.update({n: state[n] for n in ("wx", "wy", "wz", "psi", "alpha", "phi")})
    sim = simulate(base.replace(truth=truth), seed=state["de_seed"], noise_sigma=noise_sigma)
    sim_wall = time.perf_counter() - t0
    tel = Telemetry(t_s=sim.t_s, currents=sim.currents, columns=sim.columns, epoch=sim.epoch,
                    source=f"campaign run {run}")
    k = len(case.panels)
    nominal = case.noise_sigma_a if case.noise_sigma_a is not None else np.full(k, NOMINAL_NOISE_A)
    rows = []
    for variant in variants:
        fit = variant.fit_case(case)
        if variant.exact or fit.albedo == "none":
            # no-albedo: the method adds its model error (module docstring)
            floor = np.full(k, noise_sigma if noise_sigma > 0 else EXACT_FLOOR_A)
        else:
            floor = np.maximum(nominal, noise_sigma)
        fit = fit.replace(noise_sigma_a=floor)
        if fit.albedo == "none":
            # the model error is computed with the albedo the data were simulated with
            fit = fit.replace(truth={**(fit.truth or {}), "A": truth["A"]})
        fit.de.seed = state["de_seed"]
        t1 = time.perf_counter()
        res = reconstruct(fit, telemetry=tel)
        wall = time.perf_counter() - t1
        row = row_head(case, run, seed, variant.name, state)
        row.update(solar_errors(res, sim))
        row.update(fit_columns(res, wall, sim_wall))
        row.update({"noise_sigma_a": float(noise_sigma), "floor_sigma_a": float(np.max(floor)),
                    "search_path": res.search_path})
        rows.append(row)
    return rows


register_study(Study(
    method="solar", run=run_solar, variants=SOLAR_VARIANTS,
    default_variants=("albedo", "no-albedo"), max_rate_deg_s=1.0, duration_s=None,
    published={"no-albedo": {"attitude_3sigma_deg": 12.0, "rate_3sigma_deg_s": 0.075}}))

