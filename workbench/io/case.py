"""Case files: one TOML file describes one reconstruction (``docs/formats.md``, "Case file").

The case file uses human units (degrees, deg/s); :class:`Case` holds SI
(rad, rad/s) so the library never converts again. Every problem is an
:class:`~workbench.core.errors.InputError` naming the file and the key.

The tables and keys the reader accepts are :data:`CASE_KEYS` of
:mod:`workbench.io.case_keys` (their types, defaults, units and meanings,
and the key reference of ``docs/formats.md``); the reader's unknown-key
check is derived from it. :func:`case_to_dict` and :func:`dump_case` write
a case back.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import math
import os
import tomllib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any, NoReturn, cast

import numpy as np
import tomli_w

from workbench.core.environment import check_arc_epoch
from workbench.core.errors import InputError
from workbench.core.orbit import datetime_utc, parse_tle
from workbench.core.parameters import (
    PARAMETER_ORDER,
    PARAMETERS,
    PERIODIC,
    TUMBLER_PARAMETERS,
    ParameterSpec,
)
from workbench.io.birds import BIRDS_PANELS
from workbench.io.case_keys import (
    ALBEDO_MODELS,
    ALBEDO_PROFILES,
    AXIS_ESTIMATORS,
    CASE_KEYS,
    CASE_TABLES,
    DE_OBJECTIVES,
    DE_STARTS,
    DE_STOP_RULES,
    DE_STRATEGIES,
    DEFAULT_ESTIMATED,
    DEFAULT_PANELS,
    DEFAULT_VALUES,
    FIELD_MODELS,
    FORMATS,
    FRAMES,
    GNSS_OBJECTIVES,
    MAX_RATE_DEG_S,
    METHODS,
    NOMINAL_NAMES,
    PARAMETER_MEANINGS,
    SHADOW_MODELS,
    TORQUES,
    Key,
    Text,
    case_keys_markdown,
)

__all__ = [
    # the reader and writer
    "Case", "DESettings", "Parameter", "case_from_dict", "case_to_dict", "check_de", "dump_case", "load_case",
    # the case reader's names for the parameter table (workbench.core.parameters)
    "PARAMETERS", "PARAMETER_ORDER", "PERIODIC", "TUMBLER_PARAMETERS", "ParameterSpec",
    # the keys it accepts (workbench.io.case_keys)
    "ALBEDO_MODELS", "ALBEDO_PROFILES", "AXIS_ESTIMATORS", "CASE_KEYS", "CASE_TABLES", "DEFAULT_ESTIMATED",
    "DEFAULT_PANELS", "DEFAULT_VALUES", "DE_OBJECTIVES", "DE_STARTS", "DE_STOP_RULES", "DE_STRATEGIES", "FIELD_MODELS",
    "FORMATS", "FRAMES",
    "GNSS_OBJECTIVES", "MAX_RATE_DEG_S", "METHODS", "NOMINAL_NAMES", "PARAMETER_MEANINGS", "SHADOW_MODELS",
    "TORQUES", "Key", "Text", "case_keys_markdown",
]


@dataclass
class Parameter:
    """One entry of the parameter vector, in SI.

    Either estimated within ``bounds`` or fixed at ``value``.
    """

    name: str
    value: float | None = None
    bounds: tuple[float, float] | None = None

    @property
    def fixed(self) -> bool:
        return self.bounds is None

    @property
    def unit(self) -> str:
        return PARAMETERS[self.name].si_unit

    def to_case_units(self) -> dict[str, Any]:
        """The TOML table of this parameter in the case file's units."""
        f = PARAMETERS[self.name].to_si
        if self.fixed:
            # fixed: a fixed parameter carries its value
            return {"value": _clean(cast(float, self.value) / f)}
        bounds = cast("tuple[float, float]", self.bounds)   # not fixed: bounds is set
        return {"bounds": [_clean(bounds[0] / f), _clean(bounds[1] / f)]}


@dataclass
class DESettings:
    """Differential-evolution settings (``[de]``, ``docs/formats.md``; the search: ``docs/design.md``, section 9)."""

    population: int = 140
    F: float = 0.5
    crossover: float = 0.9
    tol: float = 0.001
    patience: int = 30
    max_generations: int = 2000
    seed: int = 1
    polish: bool = True
    strategy: str = "robust"
    restarts: int = 4
    min_generations: int = 100
    stop_rule: str = "auto"
    objective: str = "auto"
    start: str = "sun-vector"


@dataclass
class Case:
    """A reconstruction case, in SI units. Build with :func:`load_case`."""

    name: str = "case"
    method: str = "solar"
    frame: str = "orbital"
    start: datetime | None = None
    duration_s: float | None = None
    step_s: float = 10.0
    tle: tuple[str, str] | None = None
    state: dict[str, Any] | None = None
    imax_a: np.ndarray = field(default_factory=lambda: np.full(6, 0.95))
    panels: np.ndarray = field(default_factory=lambda: np.array(DEFAULT_PANELS, float))
    panel_columns: list[str] = field(default_factory=lambda: [f"I{i}" for i in range(1, 7)])
    antenna_axis: np.ndarray = field(default_factory=lambda: np.array([0.0, 1.0, 0.0]))
    antenna_half_angle_deg: float = 90.0
    center_of_pressure_m: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.1, 0.0]))
    albedo: str = "lambert"
    albedo_profile: str = "uniform"
    shadow: str = "conical"
    torques: tuple[str, ...] = ("gravity", "magnetic")
    magnetic_field: str = "igrf"
    telemetry_file: Path | None = None
    time_column: str = "time"
    max_gap_s: float = 300.0
    sampling_s: float = 60.0
    telemetry_format: str = "csv"
    window_s: tuple[float, float] | None = None
    noise_sigma_a: np.ndarray | None = None
    constellations: list[str] = field(default_factory=lambda: ["nominal"])
    #: method S+G: the tracked-satellite log beside the currents ([gnss].log), and
    #: the interval of the log the simulator writes ([gnss].sampling_s; None: sampling_s)
    gnss_log: Path | None = None
    gnss_sampling_s: float | None = None
    # method G extras ([gnss] table, docs/formats.md)
    grazing_altitude_m: float = 50e3
    loss_of_lock: float = 0.0
    axis_estimator: str = "cone"
    gnss_objective: str = "axis"
    edge_width_deg: float = 3.0
    parameters: dict[str, Parameter] = field(default_factory=dict)
    de: DESettings = field(default_factory=DESettings)
    truth: dict[str, float] | None = None
    path: Path | None = None
    #: the file (or name) messages about this case cite
    source: str = "case"
    #: ``[tumbler]`` table as read (free-tumbler settings, checked by
    #: :func:`workbench.methods.tumbler.settings_from_case`)
    tumbler: dict[str, Any] = field(default_factory=dict)
    #: names given in ``[parameters]`` (the free tumbler has its own defaults)
    explicit_parameters: set[str] = field(default_factory=set)

    @property
    def base_dir(self) -> Path:
        return self.path.parent if self.path else Path.cwd()

    @property
    def free_names(self) -> list[str]:
        """Names of the estimated parameters, in the canonical order."""
        return [n for n in PARAMETER_ORDER if n in self.parameters and not self.parameters[n].fixed]

    def replace(self, **changes: Any) -> Case:
        """A copy with some fields changed (the original is untouched)."""
        new = copy.deepcopy(self)
        for k, v in changes.items():
            if not hasattr(new, k):
                raise AttributeError(k)
            setattr(new, k, v)
        return new


def _clean(x):
    """Round-trip-safe float for TOML output (drop representation noise)."""
    return float(f"{x:.12g}")



#: Table -> accepted key names (the reader's unknown-key check).
_KEYS = {table: {k.name for k in keys} for table, keys in CASE_KEYS.items()}


# --------------------------------------------------------------------------
# reading

class _Reader:
    """Typed access to one TOML document that names the key in every error."""

    def __init__(self, doc: dict[str, Any], source: str | None) -> None:
        self.doc = doc
        self.source = source

    def fail(self, key: str, message: str) -> NoReturn:
        raise InputError(message, self.source, f"key {key}")

    def table(self, name: str) -> dict[str, Any]:
        t = self.doc.get(name, {})
        if not isinstance(t, dict):
            self.fail(f"[{name}]", "must be a table")
        unknown = sorted(set(t) - _KEYS[name])
        if unknown:
            self.fail(f"[{name}].{unknown[0]}",
                      f"unknown key; expected one of {', '.join(sorted(_KEYS[name]))}")
        return t

    def number(self, tname: str, t: dict[str, Any], key: str, default: Any, positive: bool = False,
               integer: bool = False) -> Any:
        if key not in t:
            return default
        v = t[key]
        ok = isinstance(v, int) if integer else isinstance(v, (int, float))
        if isinstance(v, bool) or not ok or (not integer and not math.isfinite(v)):
            self.fail(f"[{tname}].{key}",
                      f"expected {'an integer' if integer else 'a finite number'}, got {v!r}")
        if positive and v <= 0:
            self.fail(f"[{tname}].{key}", f"must be > 0, got {v!r}")
        return int(v) if integer else float(v)

    def string(self, tname: str, t: dict[str, Any], key: str, default: Any,
               choices: Sequence[str] | None = None) -> Any:
        if key not in t:
            return default
        v = t[key]
        if not isinstance(v, str):
            self.fail(f"[{tname}].{key}", f"expected a string, got {v!r}")
        if choices and v not in choices:
            self.fail(f"[{tname}].{key}", f"{v!r} is not one of {', '.join(choices)}")
        return v

    def vectors(self, tname: str, t: dict[str, Any], key: str, default: Any, ncols: int = 3,
                unit: bool = True) -> Any:
        if key not in t:
            return default
        v = t[key]
        try:
            a = np.array(v, dtype=float)
        except (TypeError, ValueError):
            self.fail(f"[{tname}].{key}", f"expected numbers, got {v!r}")
        if ncols and a.ndim == 1 and default is not None and np.ndim(default) == 1:
            a = a[None, :]
            single = True
        else:
            single = False
        if a.ndim != 2 or a.shape[1] != ncols or a.shape[0] == 0:
            self.fail(f"[{tname}].{key}", f"expected {'a list of ' if not single else ''}[x, y, z] vectors, got {v!r}")
        if not np.all(np.isfinite(a)):
            self.fail(f"[{tname}].{key}", "contains a non-finite number")
        if unit:
            n = np.linalg.norm(a, axis=1)
            if np.any(n == 0):
                self.fail(f"[{tname}].{key}", "contains a zero vector")
            a = a / n[:, None]
        return a[0] if single else a


def load_case(path_or_text: str | Path, *, source: str | None = None, base_dir: str | os.PathLike[str] | None = None,
              allowed_dirs: Sequence[str | os.PathLike[str]] | None = None) -> Case:
    """Read a case file.

    Parameters
    ----------
    path_or_text : str or Path
        A path to a TOML file, or the TOML text itself (then give ``source``
        for messages and ``base_dir`` for relative paths).
    allowed_dirs : sequence of path-like, optional
        When given (a served app), every file the case names must resolve
        inside one of these folders; else :class:`InputError` before it is read.

    Returns
    -------
    Case
    """
    path = None
    if isinstance(path_or_text, Path) or (isinstance(path_or_text, str) and "\n" not in path_or_text
                                           and path_or_text.endswith(".toml")):
        path = Path(path_or_text)
        source = source or str(path)
        try:
            raw = path.read_bytes()
        except OSError as e:
            raise InputError(f"cannot read the case file ({e.strerror})", source) from None
        try:
            text = raw.decode("utf-8-sig")
        except UnicodeDecodeError as e:
            raise InputError(f"not UTF-8 text (byte {e.start})", source) from None
    else:
        text = path_or_text
        source = source or "case"
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise InputError(f"invalid TOML: {e}", source) from None
    return case_from_dict(doc, source=source, path=path,
                          base_dir=Path(base_dir) if base_dir else None, allowed_dirs=allowed_dirs)


def case_from_dict(doc: dict[str, Any], *, source: str = "case", path: Path | None = None,
                   base_dir: Path | None = None,
                   allowed_dirs: Sequence[str | os.PathLike[str]] | None = None) -> Case:
    """Build a :class:`Case` from a parsed TOML document (dict).

    ``allowed_dirs``: see :func:`load_case`. The tables are read in the
    order of :data:`CASE_KEYS`; the first problem found is raised.
    """
    rd = _Reader(doc, source)
    unknown = sorted(set(doc) - set(_KEYS))
    if unknown:
        raise InputError(f"unknown table; expected one of {', '.join(_KEYS)}",
                         source, f"key [{unknown[0]}]")
    base = base_dir or (path.parent if path else Path.cwd())
    local = functools.partial(_local_file, rd, base, allowed_dirs)
    c = Case(path=path.resolve() if path else (base / "case.toml"), source=str(source))
    _read_case_table(rd, rd.table("case"), c)
    _read_orbit(rd, rd.table("orbit"), c, local)
    t = rd.table("spacecraft")
    birds = isinstance(doc.get("telemetry"), dict) and doc["telemetry"].get("format") == "birds"
    _read_spacecraft(rd, t, c, birds)
    _read_model(rd, rd.table("model"), c)
    _read_telemetry(rd, rd.table("telemetry"), c, local)
    _read_gnss(rd, rd.table("gnss"), c, local)
    t = rd.table("parameters")
    c.parameters = _read_parameters(rd, t, c.method)
    c.explicit_parameters = set(t)
    if "tumbler" in doc:
        c.tumbler = dict(rd.table("tumbler"))
    c.de = _read_de(rd, rd.table("de"))
    if "truth" in doc:
        c.truth = _read_truth(rd, rd.table("truth"))
    _check_together(rd, c)
    return c


def _local_file(rd: _Reader, base: Path, allowed_dirs: Sequence[str | os.PathLike[str]] | None,
                key: str, name: str) -> Path:
    """Resolve a file name the case gives; with ``allowed_dirs``, refuse one outside them
    (symlinks and ".." resolved first) before anything reads it."""
    p = (base / name).resolve()
    if allowed_dirs is not None and not any(p.is_relative_to(Path(d).resolve())
                                            for d in allowed_dirs):
        rd.fail(key, f"{name!r} is outside the folders this server may read")
    return p


def _read_case_table(rd: _Reader, t: dict[str, Any], c: Case) -> None:
    """``[case]``: name, method, frame and the arc."""
    c.name = rd.string("case", t, "name", c.name)
    c.method = rd.string("case", t, "method", c.method, METHODS)
    c.frame = rd.string("case", t, "frame", c.frame, FRAMES)
    if "start" in t:
        v = t["start"]
        try:
            c.start = datetime_utc(v)
        except InputError as e:
            rd.fail("[case].start", e.message)
    c.duration_s = rd.number("case", t, "duration_s", None, positive=True)
    c.step_s = rd.number("case", t, "step_s", c.step_s, positive=True)


def _read_orbit(rd: _Reader, t: dict[str, Any], c: Case, local: Callable[[str, str], Path]) -> None:
    """``[orbit]``: exactly one of a TLE, a TLE file or a state vector."""
    given = [k for k in ("tle", "tle_file", "state") if k in t]
    if len(given) > 1:
        rd.fail("[orbit]", f"give exactly one of tle, tle_file, state (got {', '.join(given)})")
    if "tle" in t:
        v = t["tle"]
        if not (isinstance(v, list) and all(isinstance(s, str) for s in v)):
            rd.fail("[orbit].tle", "expected a list of two or three strings (the TLE lines)")
        _, l1, l2 = parse_tle(v, source=f"{rd.source}: key [orbit].tle")
        c.tle = (l1, l2)
    elif "tle_file" in t:
        v = t["tle_file"]
        if not isinstance(v, str):
            rd.fail("[orbit].tle_file", "expected a file name")
        p = local("[orbit].tle_file", v)
        try:
            lines = p.read_text(encoding="utf-8-sig").splitlines()
        except (OSError, UnicodeDecodeError) as e:
            rd.fail("[orbit].tle_file", f"cannot read {p} ({getattr(e, 'strerror', e)})")
        _, l1, l2 = parse_tle(lines, source=str(p))
        c.tle = (l1, l2)
    elif "state" in t:
        s = t["state"]
        if not isinstance(s, dict) or set(s) != {"epoch", "r_m", "v_m_s"}:
            rd.fail("[orbit].state", "expected { epoch = \"...\", r_m = [x, y, z], v_m_s = [vx, vy, vz] }")
        try:
            epoch = datetime_utc(s["epoch"])
        except InputError as e:
            rd.fail("[orbit].state.epoch", e.message)
        r = rd.vectors("orbit.state", s, "r_m", np.zeros(3), unit=False)
        v = rd.vectors("orbit.state", s, "v_m_s", np.zeros(3), unit=False)
        if np.linalg.norm(r) < 6.4e6 or np.linalg.norm(r) > 1e8:
            rd.fail("[orbit].state.r_m", f"|r| = {np.linalg.norm(r):.0f} m is not an Earth orbit")
        c.state = {"epoch": epoch, "r_m": r, "v_m_s": v}


def _read_spacecraft(rd: _Reader, t: dict[str, Any], c: Case, birds: bool) -> None:
    """``[spacecraft]``: panels (the BIRDS layout by default with format "birds"), antenna, centre of pressure."""
    if birds and "panels" not in t:
        # the BIRDS layout by default (workbench.io.birds.BIRDS_PANELS; docs/formats.md, "BIRDS CSV export")
        c.panels = np.array([n for _, n in BIRDS_PANELS.values()], dtype=float)
        if "panel_columns" not in t:
            t = dict(t, panel_columns=list(BIRDS_PANELS))
        if "imax_a" not in t:
            t = dict(t, imax_a=0.5)
    c.panels = rd.vectors("spacecraft", t, "panels", c.panels)
    k = len(c.panels)
    if "imax_a" in t:
        v = t["imax_a"]
        vals = np.atleast_1d(np.array(v, dtype=float)) if _is_numeric(v) else None
        if vals is None or vals.ndim != 1 or vals.size not in (1, k) or np.any(~np.isfinite(vals)) \
                or np.any(vals <= 0):
            rd.fail("[spacecraft].imax_a", f"expected one positive number or {k} (one per panel), got {v!r}")
        c.imax_a = np.broadcast_to(vals, (k,)).copy()
    else:
        c.imax_a = np.full(k, 0.95)
    if "panel_columns" in t:
        v = t["panel_columns"]
        if not (isinstance(v, list) and all(isinstance(s, str) and s for s in v)) or len(v) != k \
                or len(set(v)) != k:
            rd.fail("[spacecraft].panel_columns", f"expected {k} distinct column names (one per panel), got {v!r}")
        c.panel_columns = list(v)
    else:
        c.panel_columns = [f"I{i}" for i in range(1, k + 1)]
    c.antenna_axis = rd.vectors("spacecraft", t, "antenna_axis", c.antenna_axis)
    c.antenna_half_angle_deg = rd.number("spacecraft", t, "antenna_half_angle_deg",
                                         c.antenna_half_angle_deg, positive=True)
    if c.antenna_half_angle_deg > 180:
        rd.fail("[spacecraft].antenna_half_angle_deg", "must be at most 180")
    c.center_of_pressure_m = rd.vectors("spacecraft", t, "center_of_pressure_m",
                                        c.center_of_pressure_m, unit=False)


def _read_model(rd: _Reader, t: dict[str, Any], c: Case) -> None:
    """``[model]``: environment and torque models."""
    c.albedo = rd.string("model", t, "albedo", c.albedo, ALBEDO_MODELS)
    c.albedo_profile = rd.string("model", t, "albedo_profile", c.albedo_profile, ALBEDO_PROFILES)
    c.shadow = rd.string("model", t, "shadow", c.shadow, SHADOW_MODELS)
    c.magnetic_field = rd.string("model", t, "magnetic_field", c.magnetic_field, FIELD_MODELS)
    if "torques" in t:
        v = t["torques"]
        if not isinstance(v, list) or any(x not in TORQUES for x in v):
            rd.fail("[model].torques", f"expected a list of {', '.join(TORQUES)}, got {v!r}")
        if "gravity" not in v:
            rd.fail("[model].torques", "the gravity-gradient torque is always on; list \"gravity\"")
        c.torques = tuple(x for x in TORQUES if x in v)


def _read_telemetry(rd: _Reader, t: dict[str, Any], c: Case, local: Callable[[str, str], Path]) -> None:
    """``[telemetry]``: the measurement file and its preprocessing (after ``[spacecraft]``: one sigma per panel)."""
    k = len(c.panels)
    if "file" in t:
        if not isinstance(t["file"], str) or not t["file"]:
            rd.fail("[telemetry].file", "expected a file name")
        c.telemetry_file = local("[telemetry].file", t["file"])
    c.time_column = rd.string("telemetry", t, "time_column", c.time_column)
    c.max_gap_s = rd.number("telemetry", t, "max_gap_s", c.max_gap_s, positive=True)
    c.sampling_s = rd.number("telemetry", t, "sampling_s", c.sampling_s, positive=True)
    c.telemetry_format = rd.string("telemetry", t, "format", c.telemetry_format, FORMATS)
    if "window_s" in t:
        w = t["window_s"]
        if not (isinstance(w, list) and len(w) == 2 and all(_is_number(x) for x in w) and w[0] < w[1]):
            rd.fail("[telemetry].window_s", f"expected [start, end] seconds with start < end, got {w!r}")
        c.window_s = (float(w[0]), float(w[1]))

    if "noise_sigma_a" in t:
        v = t["noise_sigma_a"]
        vals = np.atleast_1d(np.array(v, dtype=float)) if _is_numeric(v) else None
        if vals is None or vals.ndim != 1 or vals.size not in (1, k) or np.any(vals <= 0):
            rd.fail("[telemetry].noise_sigma_a",
                    f"expected one positive number or {k} (one per panel), A; got {v!r}")
        c.noise_sigma_a = np.broadcast_to(vals, (k,)).copy()


def _read_gnss(rd: _Reader, t: dict[str, Any], c: Case, local: Callable[[str, str], Path]) -> None:
    """``[gnss]``: the log of method S+G, constellations, visibility and the objective of method G."""
    if "log" in t:
        if not isinstance(t["log"], str) or not t["log"]:
            rd.fail("[gnss].log", "expected a file name")
        c.gnss_log = local("[gnss].log", t["log"])
    if "sampling_s" in t:
        c.gnss_sampling_s = rd.number("gnss", t, "sampling_s", 10.0, positive=True)
    if "constellations" in t:
        v = t["constellations"]
        if not (isinstance(v, list) and v and all(isinstance(s, str) for s in v)):
            rd.fail("[gnss].constellations", "expected a list of TLE file names or \"nominal\"")
        c.constellations = [s if s.startswith("nominal") else str(local("[gnss].constellations", s))
                            for s in v]
        for s in c.constellations:
            if s.startswith("nominal") and s not in NOMINAL_NAMES:
                rd.fail("[gnss].constellations", f"{s!r} is not one of {', '.join(NOMINAL_NAMES)} "
                        "(or a TLE file name)")
    if "grazing_altitude_km" in t:
        c.grazing_altitude_m = 1e3 * rd.number("gnss", t, "grazing_altitude_km", 50.0)
        if c.grazing_altitude_m < 0:
            rd.fail("[gnss].grazing_altitude_km", "must be >= 0")
    c.loss_of_lock = rd.number("gnss", t, "loss_of_lock", c.loss_of_lock)
    if not 0.0 <= c.loss_of_lock < 1.0:
        rd.fail("[gnss].loss_of_lock", f"a probability in [0, 1) is expected, got {c.loss_of_lock}")
    c.axis_estimator = rd.string("gnss", t, "axis_estimator", c.axis_estimator, AXIS_ESTIMATORS)
    c.gnss_objective = rd.string("gnss", t, "objective", c.gnss_objective, GNSS_OBJECTIVES)
    c.edge_width_deg = rd.number("gnss", t, "edge_width_deg", c.edge_width_deg, positive=True)


def _read_de(rd: _Reader, t: dict[str, Any]) -> DESettings:
    """``[de]``: the search settings, typed by the fields of :class:`DESettings`."""
    d = DESettings()
    for f in dataclasses.fields(DESettings):
        if f.type in ("int",):
            setattr(d, f.name, rd.number("de", t, f.name, getattr(d, f.name), integer=True))
        elif f.type == "float":
            setattr(d, f.name, rd.number("de", t, f.name, getattr(d, f.name)))
        elif f.type == "bool":
            if f.name in t and not isinstance(t[f.name], bool):
                rd.fail(f"[de].{f.name}", f"expected true or false, got {t[f.name]!r}")
            setattr(d, f.name, t.get(f.name, getattr(d, f.name)))
        else:
            setattr(d, f.name, rd.string("de", t, f.name, getattr(d, f.name)))
    _check_de(rd, d)
    return d


def _read_truth(rd: _Reader, t: dict[str, Any]) -> dict[str, float]:
    """``[truth]``: known true values, converted to SI."""
    truth = {}
    for name, v in t.items():
        if not _is_number(v):
            rd.fail(f"[truth].{name}", f"expected a number, got {v!r}")
        truth[name] = float(v) * PARAMETERS[name].to_si
    return truth


def _check_together(rd: _Reader, c: Case) -> None:
    """What no single table can check: the free-tumbler table, the format of method G, the arc's epoch."""
    if c.tumbler and c.frame != "inertial-sun":
        rd.fail("[tumbler]", "applies to the free-tumbler model only; set [case].frame = "
                "\"inertial-sun\" or remove the table")
    if c.method == "gnss" and c.telemetry_format == "birds":
        rd.fail("[telemetry].format", "\"birds\" is solar-panel telemetry; method \"gnss\" reads a "
                "tracked-satellite log (format \"csv\")")
    if c.method == "solar+gnss" and (c.telemetry_format == "birds" or c.frame != "orbital"):
        rd.fail("[telemetry].format" if c.telemetry_format == "birds" else "[case].frame",
                "method \"solar+gnss\" fits absolute times in the orbital frame: the workbench's CSV "
                "currents and a tracked-satellite log")
    if c.gnss_log is not None and c.method != "solar+gnss":
        rd.fail("[gnss].log", f"only method \"solar+gnss\" reads a second file; method {c.method!r} "
                "reads [telemetry].file")
    if c.start is not None:
        try:
            check_arc_epoch(c.start, c.duration_s or 0.0,
                            igrf="magnetic" in c.torques and c.magnetic_field == "igrf")
        except InputError as e:
            rd.fail("[case].start", e.message)


def _is_number(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _is_numeric(v):
    return _is_number(v) or (isinstance(v, list) and all(_is_number(x) for x in v))




def _read_parameters(rd, t, method):
    params = {}
    for name in PARAMETER_ORDER:
        f, default_bounds = PARAMETERS[name].to_si, PARAMETERS[name].bounds
        if name in t:
            e = t[name]
            key = f"[parameters].{name}"
            if _is_number(e):
                e = {"value": e}
            if not isinstance(e, dict) or len(e) != 1 or not set(e) <= {"value", "bounds"}:
                rd.fail(key, "expected { bounds = [lo, hi] } or { value = x }")
            if "value" in e:
                if not _is_number(e["value"]):
                    rd.fail(key, f"value must be a finite number, got {e['value']!r}")
                params[name] = Parameter(name, value=float(e["value"]) * f)
            else:
                b = e["bounds"]
                if not (isinstance(b, list) and len(b) == 2 and all(_is_number(x) for x in b)):
                    rd.fail(key, f"bounds must be [lo, hi] numbers, got {b!r}")
                if not b[0] < b[1]:
                    rd.fail(key, f"bounds [{b[0]}, {b[1]}] are empty or inverted (need lo < hi)")
                if name in ("wx", "wy", "wz") and max(abs(b[0]), abs(b[1])) > MAX_RATE_DEG_S:
                    rd.fail(key, f"bounds [{b[0]}, {b[1]}] deg/s go beyond +-{MAX_RATE_DEG_S:g} "
                                 "deg/s, faster than this model resolves (the integrator would "
                                 "need over 50 steps per 10 s grid step)")
                params[name] = Parameter(name, bounds=(b[0] * f, b[1] * f))
        elif name in DEFAULT_ESTIMATED[method]:
            lo, hi = default_bounds
            params[name] = Parameter(name, bounds=(lo * f, hi * f))
        else:
            params[name] = Parameter(name, value=DEFAULT_VALUES.get(name, 0.0))
    return params


def check_de(de: DESettings, source: str | None = None) -> None:
    """Refuse ``[de]`` settings outside their ranges: :class:`InputError` naming the key.

    The one statement of the valid ranges, for settings made outside a case
    file (the command line's options) as for those read from one.
    """
    _check_de(_Reader({}, source), de)


def _check_de(rd, d):
    if d.population < 5:
        rd.fail("[de].population", f"population {d.population} is too small (at least 5)")
    if not 0 < d.F <= 2:
        rd.fail("[de].F", f"F must be in (0, 2], got {d.F}")
    if not 0 <= d.crossover <= 1:
        rd.fail("[de].crossover", f"crossover must be in [0, 1], got {d.crossover}")
    if d.tol < 0:
        rd.fail("[de].tol", "must be >= 0")
    if d.patience < 1:
        rd.fail("[de].patience", "must be >= 1")
    if d.max_generations < 1:
        rd.fail("[de].max_generations", "must be >= 1")
    if d.min_generations < 0:
        rd.fail("[de].min_generations", "must be >= 0")
    if d.restarts < 1:
        rd.fail("[de].restarts", "must be >= 1 (it counts the DE runs, the first included)")
    if d.seed < 0:
        rd.fail("[de].seed", "must be >= 0")
    if d.strategy not in DE_STRATEGIES:
        rd.fail("[de].strategy", f"{d.strategy!r} is not one of {', '.join(DE_STRATEGIES)}")
    if d.objective not in DE_OBJECTIVES:
        rd.fail("[de].objective", f"{d.objective!r} is not one of {', '.join(DE_OBJECTIVES)}")
    if d.start not in DE_STARTS:
        rd.fail("[de].start", f"{d.start!r} is not one of {', '.join(DE_STARTS)}")
    if d.stop_rule not in DE_STOP_RULES:
        rd.fail("[de].stop_rule", f"{d.stop_rule!r} is not one of {', '.join(DE_STOP_RULES)}")


# --------------------------------------------------------------------------
# writing

def case_to_dict(case: Case) -> dict[str, Any]:
    """The TOML document (dict, case-file units) that reproduces ``case``."""
    base = case.base_dir
    doc = {"case": {"name": case.name, "method": case.method, "step_s": case.step_s}}
    if case.frame != "orbital":
        doc["case"]["frame"] = case.frame
    if case.start is not None:
        doc["case"]["start"] = case.start.strftime("%Y-%m-%dT%H:%M:%S.%fZ").replace(".000000Z", "Z")
    if case.duration_s is not None:
        doc["case"]["duration_s"] = case.duration_s
    if case.tle:
        doc["orbit"] = {"tle": list(case.tle)}
    elif case.state:
        s = case.state
        doc["orbit"] = {"state": {"epoch": s["epoch"].isoformat().replace("+00:00", "Z"),
                                  "r_m": [float(x) for x in s["r_m"]],
                                  "v_m_s": [float(x) for x in s["v_m_s"]]}}
    imax = [float(x) for x in case.imax_a]
    doc["spacecraft"] = {
        "imax_a": imax[0] if len(set(imax)) == 1 else imax,
        "panels": [[_clean(x) for x in n] for n in case.panels],
        "panel_columns": list(case.panel_columns),
        "antenna_axis": [_clean(x) for x in case.antenna_axis],
        "antenna_half_angle_deg": case.antenna_half_angle_deg,
        "center_of_pressure_m": [float(x) for x in case.center_of_pressure_m],
    }
    doc["model"] = {"albedo": case.albedo, "albedo_profile": case.albedo_profile,
                    "shadow": case.shadow, "torques": list(case.torques),
                    "magnetic_field": case.magnetic_field}
    tel = {"time_column": case.time_column, "max_gap_s": case.max_gap_s,
           "sampling_s": case.sampling_s}
    if case.telemetry_file is not None:
        tel["file"] = _relative(case.telemetry_file, base)
    if case.telemetry_format != "csv":
        tel["format"] = case.telemetry_format
    if case.window_s:
        tel["window_s"] = list(case.window_s)
    if case.noise_sigma_a is not None:
        ns = [float(x) for x in case.noise_sigma_a]
        tel["noise_sigma_a"] = ns[0] if len(set(ns)) == 1 else ns
    doc["telemetry"] = tel
    if case.method in ("gnss", "solar+gnss"):
        doc["gnss"] = {"constellations": [c if c.startswith("nominal") else _relative(Path(c), base)
                                          for c in case.constellations],
                       "grazing_altitude_km": case.grazing_altitude_m / 1e3,
                       "loss_of_lock": case.loss_of_lock, "axis_estimator": case.axis_estimator,
                       "objective": case.gnss_objective, "edge_width_deg": case.edge_width_deg}
        if case.gnss_sampling_s is not None:
            doc["gnss"] = {"sampling_s": case.gnss_sampling_s, **doc["gnss"]}
        if case.gnss_log is not None:
            doc["gnss"] = {"log": _relative(case.gnss_log, base), **doc["gnss"]}
    doc["parameters"] = {n: p.to_case_units() for n, p in case.parameters.items()}
    doc["de"] = dataclasses.asdict(case.de)
    if case.tumbler:
        doc["tumbler"] = dict(case.tumbler)
    if case.truth:
        doc["truth"] = {n: _clean(v / PARAMETERS[n].to_si) for n, v in case.truth.items()}
    return doc


def _relative(p, base):
    p = Path(p)
    try:
        return str(p.resolve().relative_to(Path(base).resolve()))
    except ValueError:
        return str(p)


def dump_case(case: Case) -> str:
    """TOML text of :func:`case_to_dict`."""
    return tomli_w.dumps(case_to_dict(case))
