"""The free-tumbler model: torque-free rigid body, Sun fixed in inertial space.

For telemetry without a usable orbit or absolute time (the BIRDS-3 sessions,
``docs/design.md``, section 7, ``[case].frame = "inertial-sun"``). Over an arc of a few
minutes:

* the Sun direction is fixed in an inertial frame I (it moves 0.04 deg per
  minute); we put it on ``Y_I``;
* the body is torque-free (a 1U CubeSat: gravity-gradient and magnetic
  torques change the rates by far less than the fit's resolution over
  minutes), so Euler's equations with ``nu = 0`` and
  ``dq/dt = 1/2 q * (0, omega)`` (the integrator of :mod:`workbench.core.dynamics`
  with a zero environment);
* with the Sun on ``Y_I`` the first Euler rotation ``psi`` (about ``Y_I``) is
  the rotation about the Sun line, which neither the dynamics (isotropic
  without torques) nor the direct-Sun currents can see: it is fixed at 0 by
  construction, and the attitude is ``q = qZ(alpha) * qY(phi)``;
* panel ``k`` reads ``I_k = min(isat, imax_k (max(0, n_k . s_B) + A F(h,
  beta_k)) + offset_k)``, quantised by the telemetry: ``imax_k`` a per-panel
  peak current (scale factor), ``offset_k`` the channel's zero offset,
  ``A F`` an albedo nuisance term (``F`` the plate-to-sphere view factor of
  :func:`workbench.core.albedo.view_factor` at altitude ``h``, ``beta_k`` the
  angle from the normal to a nadir direction fixed in I by two angles, ``A``
  the effective albedo including the solar zenith cosine) and ``isat`` a
  common current ceiling of the power system (the flat tops in the data).

Nonlinear parameters (``wx wy wz alpha phi lambda mu A nadir_theta nadir_az
isat``) are searched by differential evolution; the per-panel ``imax_k``
and ``offset_k`` enter linearly and are solved in closed form for every
candidate (variable projection, Golub & Pereyra, SIAM J. Numer. Anal. 10,
1973), which removes 5-10 dimensions from the search. The final polish fits
everything jointly with a robust loss (scipy ``least_squares``, soft-L1 or
Huber) against the outliers of the data.

Exact ambiguity: when every panel with data is perpendicular to one body
axis (BIRDS with the +Y panel dead), the reflection of the motion about that
plane fits exactly as well (:func:`mirror_axes`, :func:`mirror_twin`): the
sign of the Sun's +Y component and of ``wx, wz`` are then not determined,
|w| is.

Search over the very multimodal objective of fast tumblers: arc
continuation (fit the first 30 s, extend the arc step by step, each DE
population started from the previous stage's) and restarts from new random
populations.

The package, one concept a module (each imports only those before it):

* :mod:`~workbench.methods.tumbler.model`: the physics on arrays (torque-free
  histories, Sun-angle attitude, panel bases) and the closed-form solves of
  the linear parameters;
* :mod:`~workbench.methods.tumbler.settings`: :class:`TumblerSettings` from a
  case's ``[tumbler]`` and ``[parameters]``;
* :mod:`~workbench.methods.tumbler.problem`: :class:`ArcProblem`, the model
  and robust cost on one arc;
* :mod:`~workbench.methods.tumbler.session`: from telemetry to a
  :class:`Session` and its arcs, :func:`build_tumbler_problem`;
* :mod:`~workbench.methods.tumbler.search`: differential evolution with arc
  continuation and restarts (:func:`run_de_stage`, :func:`search`);
* :mod:`~workbench.methods.tumbler.polish`: the joint robust polish and its
  covariance;
* :mod:`~workbench.methods.tumbler.arcfit`: :class:`ArcFit` and
  :func:`fit_arc` (search, polish, summary);
* :mod:`~workbench.methods.tumbler.compare`: comparing fits (overlaps,
  torque-free invariants, attitude up to the Sun line, mirror twins);
* :mod:`~workbench.methods.tumbler.result`: :func:`reconstruct_tumbler` and
  :class:`TumblerResult`, the case-file entry point.

The names below are re-exported here: import them from
:mod:`workbench.methods.tumbler`.
"""

from workbench.methods.tumbler.arcfit import ArcFit, arc_fit_at, fit_arc
from workbench.methods.tumbler.compare import (
    attitude_error_deg,
    invariants,
    mirror_axes,
    mirror_parameters,
    mirror_twin,
    overlap_agreement,
    rates_at,
    sun_angles,
    sun_direction_error_deg,
    torque_free_compatibility,
)
from workbench.methods.tumbler.model import (
    SUN_I,
    attitude_from_sun_angles,
    nadir_direction,
    panel_bases,
    robust_rho,
    solve_linear,
    solve_share,
    torque_free_environment,
    tumbler_histories,
    water_fill,
)
from workbench.methods.tumbler.polish import joint_names, joint_residuals, polish_fit, robust_covariance, unpack_joint
from workbench.methods.tumbler.problem import ArcProblem
from workbench.methods.tumbler.result import (
    TumblerResult,
    mirror_ambiguities,
    model_parameters,
    quantisation_sigma,
    reconstruct_tumbler,
    tumbler_result,
)
from workbench.methods.tumbler.search import StageReport, continuation_heads, run_de_stage, search
from workbench.methods.tumbler.session import (
    Session,
    arc_problem,
    build_tumbler_problem,
    prepare_session,
    read_case_telemetry,
    session_arcs,
)
from workbench.methods.tumbler.settings import (
    NONLINEAR,
    NONLINEAR_ORDER,
    OFF_VALUES,
    TumblerSettings,
    default_settings,
    settings_from_case,
)

__all__ = [
    "NONLINEAR", "NONLINEAR_ORDER", "OFF_VALUES", "SUN_I", "ArcFit", "ArcProblem", "Session",
    "StageReport", "TumblerResult", "TumblerSettings", "arc_fit_at", "arc_problem", "attitude_error_deg",
    "attitude_from_sun_angles", "build_tumbler_problem", "continuation_heads", "default_settings",
    "fit_arc", "invariants", "joint_names", "joint_residuals", "mirror_ambiguities", "mirror_axes",
    "mirror_parameters", "mirror_twin", "model_parameters", "nadir_direction", "overlap_agreement",
    "panel_bases", "polish_fit",
    "prepare_session", "quantisation_sigma", "rates_at", "read_case_telemetry", "reconstruct_tumbler",
    "robust_covariance", "robust_rho", "run_de_stage", "search", "session_arcs", "settings_from_case",
    "solve_linear", "solve_share", "sun_angles", "sun_direction_error_deg", "torque_free_compatibility",
    "torque_free_environment", "tumbler_histories", "tumbler_result", "unpack_joint", "water_fill",
]
