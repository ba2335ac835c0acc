"""What a campaign runs for each method: studies, their model variants and the rows they give.

What a run does depends on the case's method (the one
:func:`workbench.methods.method_of` gives): :data:`STUDIES` maps a method
name to a :class:`Study` (how states are drawn, the run function, the model
variants, the published values). Method S is registered in
:mod:`workbench.campaign.solar_study`, method G in
:mod:`workbench.campaign.gnss_study`, the same way:
``register_study(Study(method="gnss", run=run_gnss, variants=GNSS_VARIANTS,
max_rate_deg_s=3.0, duration_s=1500.0))``. A run function returns one row
dict per variant with the same error columns (:data:`ERROR_COLUMNS`).
"""

from __future__ import annotations

import math
import os
import socket
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from workbench.core.errors import InputError
from workbench.methods import method_of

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


@dataclass(frozen=True)
class Variant:
    """A model variant fitted to every run's data.

    ``fit_case(case) -> Case`` returns the case the fit uses; ``exact``
    says that it is the simulation's own model (the noise-floor test then
    uses :data:`~workbench.campaign.solar_study.EXACT_FLOOR_A` on noise-free data;
    :mod:`workbench.campaign.solar_study`).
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
        Published figures for :func:`workbench.campaign.report.comparison`: variant -> {quantity: value}.
    """

    method: str
    run: Callable
    variants: dict
    default_variants: tuple
    max_rate_deg_s: float
    duration_s: float | None = None
    published: dict = field(default_factory=dict)
    current_noise: bool = True      # False: ``--noise`` (a current noise, A) does not apply
    #: ``noise_default(case) -> A``: the current noise of a campaign without ``--noise`` (None: 0, noise-free)
    noise_default: Callable | None = None


STUDIES = {}


def register_study(study):
    """Make campaigns of ``study.method`` cases possible (see the module docstring)."""
    STUDIES[study.method] = study
    return study


def study_for(case):
    """The :class:`Study` of the case's method (InputError if there is none).

    The method is the registry's (:func:`workbench.methods.method_of`); the
    studies draw states in the orbital frame, so a method whose attitude is
    in another frame (the free tumbler) has none. A study registered under a
    name the registry does not know (a stand-in) is found by ``[case].method``.
    """
    try:
        method = method_of(case)
    except InputError:
        method = None                       # not a registered method: a study of its own may still be
    if method is not None and method.attitude_frame != "orbital":
        raise InputError(f"no Monte Carlo study for the free-tumbler model (frame \"{method.attitude_frame}\"): "
                         "the studies draw states in the orbital frame", case.source, "key [case].frame")
    try:
        return STUDIES[method.name if method is not None else case.method]
    except KeyError:
        raise InputError(f"no Monte Carlo study for method {case.method!r} in this build "
                         f"(available: {', '.join(sorted(STUDIES))})", case.source,
                         "key [case].method") from None


#: The drawn components of every run's state (:func:`workbench.campaign.draws.draw_initial_state`).
STATE_NAMES = ("wx", "wy", "wz", "psi", "alpha", "phi")


def run_truth(case, state):
    """The parameters a run simulates with: the case's fixed values, then its ``[truth]``,
    then the drawn state."""
    truth = {n: p.value for n, p in case.parameters.items() if p.fixed}
    truth.update(case.truth or {})
    truth.update({n: state[n] for n in STATE_NAMES})
    return truth


def fit_columns(res, wall_s, sim_wall_s):
    """The columns every row has of its fit: J, its noise-floor test, the work and the times."""
    return {"J": float(res.J), "chi2": float(res.chi2), "floor_p": float(res.floor_p),
            "floor_dof": int(res.floor_dof), "floor_reached": bool(res.floor_reached),
            "generations": int(res.generations), "evaluations": int(res.evaluations),
            "wall_s": float(wall_s), "sim_wall_s": float(sim_wall_s)}


def row_head(case, run, seed, variant, state):
    """The columns every row starts with: the run, its variant and seeds, the drawn state (deg, deg/s), the worker."""
    w = np.array([state["wx"], state["wy"], state["wz"]])
    return {"run": int(run), "variant": variant, "method": case.method, "seed": int(seed),
            "de_seed": int(state["de_seed"]),
            "wx_true_deg_s": math.degrees(state["wx"]), "wy_true_deg_s": math.degrees(state["wy"]),
            "wz_true_deg_s": math.degrees(state["wz"]),
            "w_norm_deg_s": math.degrees(float(np.linalg.norm(w))),
            "psi_true_deg": math.degrees(state["psi"]), "alpha_true_deg": math.degrees(state["alpha"]),
            "phi_true_deg": math.degrees(state["phi"]),
            "worker": f"{socket.gethostname()}:{os.getpid()}"}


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

