"""Attitude reconstruction workbench.

Reconstruct the rotation of a tumbling satellite from its solar-panel
currents (method S) or the GNSS satellites its receiver tracks (method G)
by fitting rigid-body dynamics with differential evolution.

Layers, each depending only on those before it (``docs/design.md``,
"Architecture"): :mod:`workbench.core` (physics on arrays),
:mod:`workbench.io` (case files, telemetry), :mod:`workbench.fit` (what
every fit shares), :mod:`workbench.methods` (S, G, the free tumbler),
:mod:`workbench.simulation`, :mod:`workbench.campaign`,
:mod:`workbench.viz`, :mod:`workbench.app`, :mod:`workbench.cli`.
"""

import importlib

__version__ = "0.1.0"

from workbench.core.errors import InputError  # noqa: E402,F401
from workbench.io.case import Case, load_case  # noqa: E402,F401

#: Names of the top-level API loaded on first use (the fitting API imports
#: numba and skyfield), and their modules.
_LAZY = {"reconstruct": "workbench.methods", "build_problem": "workbench.methods",
         "Result": "workbench.methods", "Progress": "workbench.fit.progress",
         "simulate": "workbench.simulation"}


def __getattr__(name):
    if name in _LAZY:
        # by name, so that the package itself depends on no layer
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'workbench' has no attribute {name!r}")
