"""The reconstruction methods: solar-panel currents (method S,
:mod:`~workbench.methods.solar`), GNSS visibility (method G,
:mod:`~workbench.methods.gnss`) and the free tumbler for real BIRDS
telemetry (:mod:`~workbench.methods.tumbler`), with
:mod:`~workbench.methods.registry` saying which method a case uses.

The layers above (simulation, campaign, viz, app, cli) import the methods'
entry points from here (the registry and the tumbler's geometry helpers
also from their modules). :func:`reconstruct` and
:func:`build_problem` dispatch to the case's method.
"""

from workbench.methods.gnss import (
    GnssProblem,
    GnssResult,
    axis_twin,
    build_gnss_problem,
    reconstruct_gnss,
    twin_recovery_errors,
)
from workbench.methods.registry import (
    REGISTERED,
    Method,
    build_problem,
    method_of,
    method_of_result,
    reconstruct,
)
from workbench.methods.solar import (
    Problem,
    Result,
    SolarResult,
    covariance_distance,
    current_limits,
    reconstruct_solar,
    recovery_errors,
    sun_line_rotations,
    sun_vector_comparison,
)
from workbench.methods.tumbler import TumblerResult, model_parameters, reconstruct_tumbler, settings_from_case

__all__ = [
    "REGISTERED", "GnssProblem", "GnssResult", "Method", "Problem", "Result", "SolarResult", "TumblerResult",
    "axis_twin", "build_gnss_problem", "build_problem", "current_limits", "method_of",
    "method_of_result", "model_parameters", "reconstruct", "reconstruct_gnss", "reconstruct_solar",
    "reconstruct_tumbler", "recovery_errors", "covariance_distance", "settings_from_case", "sun_line_rotations",
    "sun_vector_comparison", "twin_recovery_errors",
]
