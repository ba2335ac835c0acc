"""The estimable parameters: units, the factor to SI and the default search box.

One table for methods S and G (:data:`PARAMETERS`) and one, of the same
:class:`ParameterSpec`, for the free tumbler (:data:`TUMBLER_PARAMETERS`).
Case files use the case unit (degrees, deg/s); the library uses SI.
"""

from __future__ import annotations

import math
from typing import NamedTuple


class ParameterSpec(NamedTuple):
    """One estimable parameter: its units and default search box.

    Attributes
    ----------
    unit : str
        Unit in the case file and the app ("" for none).
    si_unit : str
        Unit inside the library and in the result JSON.
    to_si : float
        Factor from the case-file unit to SI.
    bounds : tuple of float
        Default search bounds, case units.
    limits : tuple of float or None
        What the physics allows, case units (``None``: no limit); a search
        box reaching outside it is physically implausible.
    meaning : str
        What the parameter is, in one sentence (the app's glossary).
    """

    unit: str
    si_unit: str
    to_si: float
    bounds: tuple[float, float]
    limits: tuple[float, float] | None = None
    meaning: str = ""

    def with_bounds(self, lo: float, hi: float) -> ParameterSpec:
        """The same parameter with other default bounds (case units)."""
        return self._replace(bounds=(lo, hi))


_DEG = math.pi / 180.0

#: The parameters of methods S and G: name -> :class:`ParameterSpec`.
PARAMETERS = {
    "wx": ParameterSpec("deg/s", "rad/s", _DEG, (-2.0, 2.0), None,
                        "initial angular rate about body X (absolute rate, body axes)"),
    "wy": ParameterSpec("deg/s", "rad/s", _DEG, (-2.0, 2.0), None,
                        "initial angular rate about body Y (absolute rate, body axes)"),
    "wz": ParameterSpec("deg/s", "rad/s", _DEG, (-2.0, 2.0), None,
                        "initial angular rate about body Z (absolute rate, body axes)"),
    "psi": ParameterSpec("deg", "rad", _DEG, (0.0, 360.0), None,
                         "initial attitude, first angle: precession about the orbital Y axis"),
    "alpha": ParameterSpec("deg", "rad", _DEG, (0.0, 180.0), (0.0, 180.0),
                           "initial attitude, second angle: about the new Z axis (0 .. 180 deg holds every attitude)"),
    "phi": ParameterSpec("deg", "rad", _DEG, (0.0, 360.0), None,
                         "initial attitude, third angle: proper rotation about the new Y axis"),
    "A": ParameterSpec("", "", 1.0, (0.0, 1.0), (0.0, 1.0),
                       "Earth albedo: the fraction of sunlight the Earth reflects onto the panels"),
    "lambda": ParameterSpec("", "", 1.0, (0.7, 1.5), (0.0, math.inf),
                            "inertia ratio Ix/Iz (moment about body X over the moment about body Z)"),
    "mu": ParameterSpec("", "", 1.0, (-0.5, 0.5), (-1.0, 1.0),
                        "inertia ratio (Iy - Iz)/Ix (Ix : Iy : Iz = 1 : 1/lambda + mu : 1/lambda)"),
    "p": ParameterSpec("A s/kg", "A s/kg", 1.0, (-100.0, 100.0), None,
                       "magnetic constant: the spacecraft's dipole is lambda p H (H the angular momentum)"),
    "k_a": ParameterSpec("1/kg", "1/kg", 1.0, (0.0, 0.1), (0.0, math.inf),
                         "aerodynamic constant Cd S / (2 Ix): drag coefficient times area per moment of inertia"),
}
PARAMETER_ORDER = tuple(PARAMETERS)
#: The free tumbler's nonlinear parameters (``[case].frame = "inertial-sun"``),
#: in the same spec: tighter rate and inertia boxes than :data:`PARAMETERS`,
#: plus the albedo nadir direction and the power-share ceiling (``[tumbler]``).
TUMBLER_PARAMETERS = {
    "wx": PARAMETERS["wx"].with_bounds(-6.0, 6.0),
    "wy": PARAMETERS["wy"].with_bounds(-6.0, 6.0),
    "wz": PARAMETERS["wz"].with_bounds(-6.0, 6.0),
    "alpha": PARAMETERS["alpha"],
    "phi": PARAMETERS["phi"],
    "lambda": PARAMETERS["lambda"].with_bounds(0.8, 1.25),
    "mu": PARAMETERS["mu"].with_bounds(-0.2, 0.2),
    "A": PARAMETERS["A"].with_bounds(0.0, 0.6),
    "nadir_theta": ParameterSpec("deg", "rad", _DEG, (0.0, 180.0), (0.0, 180.0),
                                 "albedo source direction: its angle from the Sun line"),
    "nadir_az": ParameterSpec("deg", "rad", _DEG, (0.0, 360.0), None,
                              "albedo source direction: its azimuth about the Sun line"),
    "isat": ParameterSpec("A", "A", 1.0, (0.1, 0.8), (0.0, math.inf),
                          "the common ceiling every panel current is clipped at (power model 'ceiling')"),
}
#: Angles that wrap (periodic in the search).
PERIODIC = {"psi": 2 * math.pi, "phi": 2 * math.pi}
