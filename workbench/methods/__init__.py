"""The reconstruction methods: solar-panel currents (method S), GNSS
visibility (method G) and the free tumbler for real BIRDS telemetry, with
:mod:`~workbench.methods.registry` saying which method a case uses.

The layers above (simulation, campaign, viz, app, cli) import these names
from here, not from the modules that define them.
"""

from workbench.methods.estimation import (
    GnssProblem,
    GnssResult,
    Problem,
    Result,
    build_gnss_problem,
    build_problem,
    current_limits,
    reconstruct,
    reconstruct_gnss,
)
from workbench.methods.registry import REGISTERED, Method, method_named, method_of, method_of_result
from workbench.methods.tumbler import TumblerResult, model_parameters, reconstruct_tumbler, settings_from_case

__all__ = [
    "REGISTERED", "GnssProblem", "GnssResult", "Method", "Problem", "Result", "TumblerResult",
    "build_gnss_problem", "build_problem", "current_limits", "method_named", "method_of",
    "method_of_result", "model_parameters", "reconstruct", "reconstruct_gnss", "reconstruct_tumbler",
    "settings_from_case",
]
