"""The method-S+G study: the currents alone, the log alone and both, on the same draws.

Each run draws an initial state (:func:`workbench.campaign.draws.draw_initial_state`,
``|w| <= 1.5`` deg/s) on the case's arc, simulates both files from it
(:func:`workbench.simulation.simulate_joint`: the currents with ``--noise``,
else the case's ``[telemetry] noise_sigma_a`` (:func:`case_noise`); the log
with the case's loss of lock) and fits them three times (:data:`JOINT_VARIANTS`): method S on the
currents, method G on the log, method S+G on both. The rows carry the
error columns of every study; the attitude error of methods G and S+G is
judged against the truth, and ``twin`` says when the fit is nearer the
antenna twin (:func:`workbench.campaign.gnss_study.gnss_errors`), which only
method G cannot tell apart. Each row also has the Cramer-Rao bound of its
variant at the truth (:func:`workbench.methods.joint.cramer_rao_bounds`):
``crb_att_deg`` (the largest of the three angles) and ``crb_rate_deg_s``.
"""

from __future__ import annotations

import math
import time

import numpy as np

from workbench.campaign.gnss_study import gnss_errors
from workbench.campaign.solar_study import NOMINAL_NOISE_A, solar_errors
from workbench.campaign.studies import Study, Variant, fit_columns, register_study, row_head, run_truth
from workbench.methods import covariance_distance, reconstruct
from workbench.methods.gnss import axis_twin
from workbench.methods.joint import build_joint_problem, cramer_rao_bounds
from workbench.simulation import simulate_joint

ANGLES = ("psi", "alpha", "phi")
RATES = ("wx", "wy", "wz")


def _currents_alone(c):
    return c.replace(method="solar", gnss_log=None)


def _log_alone(c):
    return c.replace(method="gnss", telemetry_file=c.gnss_log, gnss_log=None)


def _both(c):
    return c


#: The three fits of every run; ``exact`` is unused here (the noise is real).
JOINT_VARIANTS = {
    "solar": Variant("solar", "the currents alone (method S)", _currents_alone),
    "gnss": Variant("gnss", "the tracked-satellite log alone (method G)", _log_alone),
    "solar+gnss": Variant("solar+gnss", "both in one fit (method S+G)", _both),
}


#: What the ambiguity report of methods G and S+G calls the antenna twin (the exact 180 deg turn).
TWIN_WORDS = "180 deg about the antenna axis"


def twin_reported(source):
    """Whether an ambiguity-report partner's ``source`` is the antenna twin (not, say, a turn of
    30 deg about the antenna axis)."""
    return TWIN_WORDS in source


def _data_of(variant, data):
    """What the variant's fit reads: the currents, the log or both (:class:`JointData`)."""
    return {"solar": data.currents, "gnss": data.log}.get(variant, data)


def _covariance_distance(res, truth, twin=False):
    """:func:`~workbench.methods.solar.covariance_distance` of the fit against the truth or
    (``twin``) its antenna twin (:func:`workbench.methods.gnss.axis_twin`)."""
    if twin:
        pmap = res.problem.pmap
        x_twin = axis_twin(res.problem, pmap.vector(truth))
        if x_twin is None:
            return math.nan
        truth = dict(truth, **pmap.values(x_twin))
    return covariance_distance(res, truth)


def case_noise(case):
    """The current noise a method-S+G campaign simulates without ``--noise``: the case's
    ``[telemetry] noise_sigma_a`` (the largest panel's), else
    :data:`~workbench.campaign.solar_study.NOMINAL_NOISE_A`. Real noise: the two data
    types are weighed by their own noise, which noise-free currents would not have."""
    return float(np.max(case.noise_sigma_a)) if case.noise_sigma_a is not None else NOMINAL_NOISE_A


def run_joint(case, state, variants, *, run, seed, noise_sigma=0.0):
    """One method-S+G run: simulate both files, fit each variant, the errors and the bounds.

    Parameters
    ----------
    case : workbench.io.case.Case
        The study's case (``method = "solar+gnss"``): orbit, arc, panels,
        antenna, constellations, parameter box, DE settings. Parameters
        that are not drawn take its ``[truth]``, else its fixed values.
    state : dict
        :func:`draw_initial_state`.
    variants : sequence of Variant
    run, seed : int
    noise_sigma : float
        Current noise, A; 0: :func:`case_noise`.

    Returns
    -------
    list of dict, one per variant
    """
    t0 = time.perf_counter()
    truth = run_truth(case, state)
    noise_sigma = noise_sigma if noise_sigma > 0 else case_noise(case)
    # the fits weigh the currents by the noise they were simulated with
    base = case.replace(truth=truth, noise_sigma_a=np.full(len(case.panels), noise_sigma))
    sim = simulate_joint(base, seed=state["de_seed"], noise_sigma=noise_sigma)
    data = sim.telemetry(f"campaign run {run}")
    # the bounds at the truth, each data set over its own noise
    problem = build_joint_problem(base, data)
    x_true = problem.pmap.vector(truth)
    problem.weigh_axes(x_true)
    bounds = cramer_rao_bounds(problem, x_true)
    lit = float(np.mean(problem.solar.samples.illum > 0.5))
    sim_wall = time.perf_counter() - t0
    rows = []
    for variant in variants:
        fit = variant.fit_case(base)
        fit.de.seed = state["de_seed"]
        t1 = time.perf_counter()
        res = reconstruct(fit, telemetry=_data_of(variant.name, data))
        wall = time.perf_counter() - t1
        row = row_head(case, run, seed, variant.name, state)
        if variant.name == "solar":
            row.update(solar_errors(res, sim), twin=0.0)
        else:
            near = gnss_errors(res, sim, case.antenna_axis, case.center_of_pressure_m, case.torques)
            # method G is judged modulo its twin; a fit with the currents must find the truth itself
            row.update(near if variant.name == "gnss" else dict(solar_errors(res, sim), twin=near["twin"]))
        partners = (res.ambiguities or {}).get("partners", [])
        b = bounds[variant.name]
        row.update(fit_columns(res, wall, sim_wall))
        row.update({"noise_sigma_a": float(noise_sigma),
                    "lit_fraction": lit, "partners": len(partners),
                    "twin_reported": any(twin_reported(p["source"]) for p in partners),
                    # method G against the nearer of the truth and its twin, as its errors; the others the truth
                    "covariance_d2": _covariance_distance(res, truth,
                                                          twin=variant.name == "gnss" and row["twin"] == 1.0),
                    "crb_att_deg": math.degrees(max((b[n] for n in ANGLES if n in b), default=math.nan)),
                    "crb_rate_deg_s": math.degrees(max((b[n] for n in RATES if n in b), default=math.nan)),
                    "search_path": getattr(res, "search_path", "")})
        rows.append(row)
    return rows


register_study(Study(
    method="solar+gnss", run=run_joint, variants=JOINT_VARIANTS,
    default_variants=tuple(JOINT_VARIANTS), max_rate_deg_s=1.5, duration_s=None, noise_default=case_noise))
