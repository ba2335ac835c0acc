"""How a free-tumbler fit is set up: :class:`TumblerSettings` from ``[tumbler]`` and ``[parameters]``.

The nonlinear parameters the search varies (:data:`NONLINEAR`), their values
when switched off, the default settings and the reading and checking of a
case's ``[tumbler]`` table (``docs/formats.md``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from workbench.core.errors import InputError
from workbench.io.case import CASE_KEYS, TUMBLER_PARAMETERS

#: Nonlinear parameters: name -> :class:`workbench.io.case.ParameterSpec`
#: (case unit, factor to SI, default bounds in case units).
NONLINEAR = TUMBLER_PARAMETERS
NONLINEAR_ORDER = tuple(NONLINEAR)
#: Values of the nonlinear parameters when switched off.
OFF_VALUES = {"A": 0.0, "nadir_theta": 0.0, "nadir_az": 0.0, "isat": 10.0}


@dataclass
class TumblerSettings:
    """How a free-tumbler fit is set up (``[tumbler]`` and ``[parameters]``).

    ``bounds`` / ``fixed`` hold the nonlinear parameters in SI; ``imax`` and
    ``offset`` are ``"estimate"`` or an array (A) of fixed values per panel
    (``"eclipse"`` for the offsets: fixed at the eclipse estimate).
    """

    bounds: dict = field(default_factory=dict)
    fixed: dict = field(default_factory=dict)
    imax: object = "estimate"
    offset: object = "eclipse"
    albedo: bool = True
    power: str = "share"
    loss: str = "soft_l1"
    f_scale_a: float = 0.01
    imax_max_a: float = 0.8
    altitude_m: float = 400e3
    arc_s: float = 180.0
    continuation_s: tuple = (30.0, 60.0, 110.0)
    restarts: int = 3
    population: int = 60
    max_generations: int = 200
    patience: int = 20
    tol: float = 1e-3   # relative improvement of the best cost over `patience` generations
    seed: int = 1

    @property
    def free(self):
        return [n for n in NONLINEAR_ORDER if n in self.bounds]


def default_settings(**changes):
    """:class:`TumblerSettings` with the default bounds of :data:`NONLINEAR`.

    ``isat`` only with ``power = "ceiling"``; the albedo parameters fixed at
    0 with ``albedo = False``. Keyword arguments set fields.
    """
    s = TumblerSettings(**changes)
    for n, spec in NONLINEAR.items():
        if n == "isat" and s.power != "ceiling":
            s.fixed[n] = OFF_VALUES[n]
        elif n in ("A", "nadir_theta", "nadir_az") and not s.albedo:
            s.fixed[n] = OFF_VALUES[n]
        else:
            s.bounds[n] = (spec.bounds[0] * spec.to_si, spec.bounds[1] * spec.to_si)
    return s


_TUMBLER_KEYS = {k.name for k in CASE_KEYS["tumbler"]}


def settings_from_case(case):
    """The :class:`TumblerSettings` of a case (``[tumbler]``, ``[parameters]``, ``[de]``).

    ``[parameters]`` gives ``wx wy wz alpha phi lambda mu A`` (bounds or
    value, case units); ``psi`` must stay fixed (the rotation about the Sun
    line). ``[tumbler]`` may give ``nadir_theta``, ``nadir_az`` (deg) and
    ``isat`` (A) the same way, and the other keys of :class:`TumblerSettings`.
    """
    src = str(case.path) if case.path else "case"
    t = dict(getattr(case, "tumbler", None) or {})
    unknown = sorted(set(t) - _TUMBLER_KEYS)
    if unknown:
        raise InputError(f"unknown key; expected one of {', '.join(sorted(_TUMBLER_KEYS))}", src,
                         f"key [tumbler].{unknown[0]}")
    s = TumblerSettings(seed=case.de.seed)
    psi = case.parameters.get("psi")
    explicit = getattr(case, "explicit_parameters", None) or set()
    if psi is not None and not psi.fixed and "psi" in explicit:
        raise InputError("frame \"inertial-sun\" fixes psi (the rotation about the Sun line, "
                         "which the data cannot see): give psi = { value = 0 } or leave it out",
                         src, "key [parameters].psi")
    for n in ("wx", "wy", "wz", "alpha", "phi", "lambda", "mu", "A"):
        p = case.parameters[n]
        if n in explicit or n in ("alpha", "phi"):
            if p.fixed:
                s.fixed[n] = p.value
            else:
                s.bounds[n] = tuple(p.bounds)
        else:
            lo, hi = NONLINEAR[n].bounds
            s.bounds[n] = (lo * NONLINEAR[n].to_si, hi * NONLINEAR[n].to_si)
    if "power" in t:
        if t["power"] not in ("share", "ceiling", "none"):
            raise InputError(f"expected \"share\", \"ceiling\" or \"none\", got {t['power']!r}", src,
                             "key [tumbler].power")
        s.power = t["power"]
    for key in ("albedo",):
        if key in t:
            if not isinstance(t[key], bool):
                raise InputError(f"expected true or false, got {t[key]!r}", src, f"key [tumbler].{key}")
            setattr(s, key, t[key])
    if case.albedo == "none":
        s.albedo = False
    for n in ("nadir_theta", "nadir_az", "isat"):
        f, (lo, hi) = NONLINEAR[n].to_si, NONLINEAR[n].bounds
        if n in t:
            e = t[n]
            if isinstance(e, (int, float)) and not isinstance(e, bool):
                e = {"value": e}
            if not isinstance(e, dict) or set(e) not in ({"value"}, {"bounds"}):
                raise InputError("expected { bounds = [lo, hi] } or { value = x }", src, f"key [tumbler].{n}")
            if "value" in e:
                s.fixed[n] = float(e["value"]) * f
            else:
                b = e["bounds"]
                if not (isinstance(b, list) and len(b) == 2 and b[0] < b[1]):
                    raise InputError(f"bounds must be [lo, hi] with lo < hi, got {b!r}", src,
                                     f"key [tumbler].{n}")
                s.bounds[n] = (float(b[0]) * f, float(b[1]) * f)
        else:
            s.bounds[n] = (lo * f, hi * f)
    if not s.albedo:
        for n in ("A", "nadir_theta", "nadir_az"):
            s.bounds.pop(n, None)
            s.fixed[n] = OFF_VALUES[n]
    if s.power != "ceiling":
        s.bounds.pop("isat", None)
        s.fixed["isat"] = OFF_VALUES["isat"]
    k = len(case.panels)
    for key in ("imax", "offset"):
        if key in t:
            v = t[key]
            ok = v in ("estimate", "eclipse") if isinstance(v, str) else (
                isinstance(v, list) and len(v) == k and all(isinstance(x, (int, float)) for x in v))
            if not ok or (key == "imax" and v == "eclipse"):
                choices = "\"estimate\"" + (", \"eclipse\"" if key == "offset" else "")
                raise InputError(f"expected {choices} or a list of {k} values in A, got {v!r}", src,
                                 f"key [tumbler].{key}")
            setattr(s, key, v if isinstance(v, str) else np.array(v, dtype=float))
    if "loss" in t:
        if t["loss"] not in ("linear", "soft_l1", "huber"):
            raise InputError(f"expected \"linear\", \"soft_l1\" or \"huber\", got {t['loss']!r}", src,
                             "key [tumbler].loss")
        s.loss = t["loss"]
    for key in ("f_scale_a", "imax_max_a", "altitude_m", "arc_s"):
        if key in t:
            v = t[key]
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not v > 0:
                raise InputError(f"expected a positive number, got {v!r}", src, f"key [tumbler].{key}")
            setattr(s, key, float(v))
    for key in ("restarts", "population", "max_generations", "patience", "seed"):
        if key in t:
            v = t[key]
            if not isinstance(v, int) or isinstance(v, bool) or v < (0 if key == "seed" else 1):
                raise InputError(f"expected a positive integer, got {v!r}", src, f"key [tumbler].{key}")
            setattr(s, key, v)
    if "continuation_s" in t:
        v = t["continuation_s"]
        if not (isinstance(v, list) and all(isinstance(x, (int, float)) and x > 0 for x in v)):
            raise InputError(f"expected a list of head lengths in s, got {v!r}", src,
                             "key [tumbler].continuation_s")
        s.continuation_s = tuple(sorted(float(x) for x in v))
    if s.population < 5:
        raise InputError("population must be at least 5", src, "key [tumbler].population")
    return s
