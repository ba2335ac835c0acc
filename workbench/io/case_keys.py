"""The vocabulary of case files: every table and key the reader accepts (``docs/formats.md``, "Case file").

:data:`CASE_KEYS` lists each key with its type, default, unit and meaning,
and the allowed strings of a key that takes one of a fixed set; the case
reader (:mod:`workbench.io.case`) derives its unknown-key check from it, and
:func:`case_keys_markdown` renders it as the key reference of
``docs/formats.md`` (``scripts/make_formats_doc.py`` writes it there).
"""

from __future__ import annotations

from dataclasses import dataclass

from workbench.core.parameters import PARAMETERS, TUMBLER_PARAMETERS

#: Which parameters are estimated by default, per method; the others are
#: fixed at DEFAULT_VALUES.
DEFAULT_ESTIMATED = {
    "solar": ("wx", "wy", "wz", "psi", "alpha", "phi", "A", "lambda", "mu", "p"),
    "gnss": ("wx", "wy", "wz", "psi", "alpha", "phi"),
    # both data types: the union of the two methods' (method G's are among S's)
    "solar+gnss": ("wx", "wy", "wz", "psi", "alpha", "phi", "A", "lambda", "mu", "p"),
}
DEFAULT_VALUES = {"A": 0.3, "lambda": 0.832, "mu": 0.214, "p": 0.0, "k_a": 0.0}

DEFAULT_PANELS = [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]]

ALBEDO_MODELS = ("none", "view-factor", "lambert")
ALBEDO_PROFILES = ("uniform", "zonal")
SHADOW_MODELS = ("cylindrical", "conical")
FIELD_MODELS = ("igrf", "dipole")
TORQUES = ("gravity", "magnetic", "aero")
METHODS = ("solar", "gnss", "solar+gnss")
FRAMES = ("orbital", "inertial-sun")
FORMATS = ("csv", "birds")
NOMINAL_NAMES = ("nominal", "nominal-gps", "nominal-glonass", "nominal-galileo", "nominal-beidou")
AXIS_ESTIMATORS = ("lsq", "cone")
GNSS_OBJECTIVES = ("axis", "visibility")

@dataclass(frozen=True)
class Text:
    """A default that is a rule rather than a value (rendered as written)."""

    text: str


@dataclass(frozen=True)
class Key:
    """One key of a case-file table.

    Attributes
    ----------
    name : str
    type : str
        The TOML value it takes, in words (``"number"``, ``"[x, y, z]"``...).
    default : object
        What the reader applies when the key is absent, in case-file units:
        a value, a :class:`Text` describing a rule, or None (no default).
    unit : str
        Unit in the case file ("" for none).
    meaning : str
        One line.
    choices : tuple of str
        The allowed strings, for a key that takes one of a fixed set.
    """

    name: str
    type: str
    default: object
    unit: str = ""
    meaning: str = ""
    choices: tuple[str, ...] = ()


#: Allowed ``[de].strategy`` and ``[de].objective``.
DE_STRATEGIES = ("robust", "published")
DE_OBJECTIVES = ("auto", "smoothed", "raw")
#: Allowed ``[de].start`` (method S): DE alone, or the Sun-vector start with DE as the fallback.
DE_STARTS = ("de", "sun-vector")
#: The DE stop rules (``[de].stop_rule``).
DE_STOP_RULES = ("auto", "stall", "collapse")

#: One line per estimable parameter (``[parameters]`` and ``[truth]``).
PARAMETER_MEANINGS = {
    "wx": "initial absolute angular velocity, body x component",
    "wy": "initial absolute angular velocity, body y component",
    "wz": "initial absolute angular velocity, body z component",
    "psi": "first Euler angle of the initial attitude (about Y), q = qY(psi) qZ(alpha) qY(phi)",
    "alpha": "second Euler angle of the initial attitude (about Z)",
    "phi": "third Euler angle of the initial attitude (about Y)",
    "A": "mean Earth albedo",
    "lambda": "inertia ratio Ix/Iz",
    "mu": "inertia parameter (Iy - Iz)/Ix",
    "p": "magnetic parameter: the dipole of the coils is lambda p H, H the angular momentum",
    "k_a": "aerodynamic parameter Cd S / (2 Ix)",
}

_PARAMETER_TYPE = "`{ bounds = [lo, hi] }`, `{ value = x }` or a number (the value)"
_VECTOR = "`[x, y, z]`"
_BIRDS_COLUMNS = "Ipy, Ipx, Imz, Imx, Ipz"

#: What each table is for (one line, for the reference).
CASE_TABLES = {
    "case": "The run: its name, method, frame and arc.",
    "orbit": "The orbit of the satellite: give exactly one of the three keys (none with frame \"inertial-sun\").",
    "spacecraft": "Panels, GNSS antenna and centre of pressure, in body axes.",
    "model": "Environment and torque models.",
    "telemetry": "The measurement file and its preprocessing.",
    "gnss": "Methods G and S+G: the tracked-satellite log (S+G), constellations, antenna visibility and the "
            "fit's objective.",
    "parameters": "The parameter vector: each parameter estimated within bounds or fixed at a value.",
    "de": "The differential-evolution search and the local polish.",
    "truth": "Known true values (for `workbench simulate` and for comparison), case units.",
    "tumbler": "Free-tumbler model only (`[case].frame = \"inertial-sun\"`).",
}

#: Every table and key the reader accepts, in reading order.
CASE_KEYS = {
    "case": (
        Key("name", "string", "case", "", "label of the case in results, reports and messages"),
        Key("method", "string", "solar", "",
            "S (solar-panel currents), G (GNSS visibility), or S+G (both in one fit)", METHODS),
        Key("start", "ISO 8601 UTC time (string or TOML date-time)",
            Text("first telemetry sample"), "", "start of the arc, t = 0; naive times are UTC"),
        Key("duration_s", "number > 0", Text("to the last telemetry sample"), "s", "length of the arc"),
        Key("step_s", "number > 0", 10.0, "s", "step of the model grid (integration and smoothed telemetry)"),
        Key("frame", "string", "orbital", "",
            "attitude relative to the orbital frame, or the free tumbler (Sun fixed in inertial space)",
            FRAMES),
    ),
    "orbit": (
        Key("tle", "list of 2 or 3 strings", None, "", "a two-line element set (a name line may come first)"),
        Key("tle_file", "file name", None, "", "a file holding one two- or three-line element set"),
        Key("state", "`{ epoch = \"...\", r_m = [x, y, z], v_m_s = [vx, vy, vz] }`", None, "m, m/s",
            "a GCRS state vector at epoch (ISO 8601 UTC), propagated with J2 and J4"),
    ),
    "spacecraft": (
        Key("imax_a", "number > 0, or one per panel", 0.95, "A",
            "panel current in full normal sunlight; 0.5 with format \"birds\""),
        Key("panels", f"list of {_VECTOR}", DEFAULT_PANELS, "",
            "outward panel normals in body axes (normalised); with format \"birds\" the BIRDS layout"),
        Key("panel_columns", "list of strings, one per panel", Text("I1, I2, ... (one per panel)"), "",
            f"telemetry column of each panel, in the order of panels; with format \"birds\" {_BIRDS_COLUMNS}"),
        Key("antenna_axis", _VECTOR, [0.0, 1.0, 0.0], "", "boresight of the GNSS antenna in body axes (normalised)"),
        Key("antenna_half_angle_deg", "number in (0, 180]", 90.0, "deg",
            "half angle of the antenna's visibility cone"),
        Key("center_of_pressure_m", _VECTOR, [0.0, 0.1, 0.0], "m",
            "centre of pressure from the centre of mass, body axes (aerodynamic torque)"),
    ),
    "model": (
        Key("albedo", "string", "lambert", "", "Earth albedo irradiance on the panels", ALBEDO_MODELS),
        Key("albedo_profile", "string", "uniform", "", "albedo over the Earth: constant, or varying with latitude",
            ALBEDO_PROFILES),
        Key("shadow", "string", "conical", "", "Earth shadow model", SHADOW_MODELS),
        Key("torques", "list of strings", ["gravity", "magnetic"], "",
            "external torques; the gravity gradient is always on and must be listed", TORQUES),
        Key("magnetic_field", "string", "igrf", "", "geomagnetic field model of the magnetic torque", FIELD_MODELS),
    ),
    "telemetry": (
        Key("file", "file name", None, "",
            "the telemetry CSV (methods S and S+G), GNSS log CSV (method G) or BIRDS export; or `--telemetry`"),
        Key("time_column", "string", "time", "", "name of the time column (csv format)"),
        Key("max_gap_s", "number > 0", 300.0, "s", "longest gap between samples the smoothing spline bridges"),
        Key("format", "string", "csv", "",
            "the workbench's CSV, or the BIRDS export (free tumbler, method S)", FORMATS),
        Key("window_s", "`[start, end]`, start < end", Text("the whole file"), "s",
            "part of the file to fit, from the first sample; the free tumbler's arc"),
        Key("sampling_s", "number > 0", 60.0, "s", "sampling interval of what `workbench simulate` writes"),
        Key("noise_sigma_a", "number > 0, or one per panel", Text("estimated from the data"), "A",
            "white-noise sigma of the currents (the noise-floor test)"),
    ),
    "gnss": (
        Key("log", "file name", None, "",
            "method S+G: the tracked-satellite log CSV (the format of method G's), beside `[telemetry].file`"),
        Key("sampling_s", "number > 0", Text("[telemetry].sampling_s"), "s",
            "method S+G: sampling interval of the log `workbench simulate` writes"),
        Key("constellations", "list of strings", ["nominal"], "",
            f"TLE files of the GNSS satellites, or built-in geometries: {', '.join(NOMINAL_NAMES)}"),
        Key("grazing_altitude_km", "number >= 0", 50.0, "km",
            "a line of sight passing lower than this over the Earth is blocked"),
        Key("loss_of_lock", "number in [0, 1)", 0.0, "",
            "probability that a visible satellite is not tracked at an epoch"),
        Key("axis_estimator", "string", "cone", "",
            "per-epoch antenna-axis estimate: least squares (published) or cone fit", AXIS_ESTIMATORS),
        Key("objective", "string", "axis", "",
            "fit the axis series (published two-step) or the tracked/untracked pattern itself",
            GNSS_OBJECTIVES),
        Key("edge_width_deg", "number > 0", 3.0, "deg",
            "angular width of the soft cone edge in the visibility objective"),
    ),
    "parameters": tuple(
        Key(n, _PARAMETER_TYPE, Text("by method, see below"), PARAMETERS[n].unit, PARAMETER_MEANINGS[n])
        for n in PARAMETERS),
    "de": (
        Key("population", "integer >= 5", 140, "", "population size: members per generation (not per parameter)"),
        Key("F", "number in (0, 2]", 0.5, "", "mutation factor (strategy \"published\"; robust dithers it)"),
        Key("crossover", "number in [0, 1]", 0.9, "", "crossover probability"),
        Key("tol", "number >= 0", 0.001, "as J",
            "stop when the best J improved by less than this over patience generations (stop_rule)"),
        Key("patience", "integer >= 1", 30, "", "generations of the stop rule"),
        Key("max_generations", "integer >= 1", 2000, "", "generations per run at most"),
        Key("seed", "integer >= 0", 1, "", "random seed (run k uses seed + k)"),
        Key("polish", "boolean", True, "", "finish with a least-squares polish and its covariance"),
        Key("strategy", "string", "robust", "",
            "robust: current-to-best/1 with restarts and scans; published: rand/1/bin, one run", DE_STRATEGIES),
        Key("restarts", "integer >= 1", 4, "",
            "DE runs at most, the first included (1: no restart); strategy robust, stopping at the first "
            "run that reaches the noise floor"),
        Key("min_generations", "integer", 100, "", "generations before the collapse stop rule applies"),
        Key("stop_rule", "string", "auto", "",
            "stall: the best J stalled (tol, patience); collapse: stalled after min_generations and the "
            "population's J within 1 % of their mean; auto: stall for published, collapse for robust", DE_STOP_RULES),
        Key("objective", "string", "auto", "",
            "what DE fits: the smoothed grid or the raw samples; auto: smoothed for published, raw for robust",
            DE_OBJECTIVES),
        Key("start", "string", "sun-vector", "",
            "method S: de, the DE search alone; sun-vector, the Sun direction per lit sample fitted by the "
            "dynamics, then polished on the currents, with the DE search only when that misses the noise floor",
            DE_STARTS),
    ),
    "truth": tuple(
        Key(n, "number", Text("the fixed value of [parameters]"), PARAMETERS[n].unit, PARAMETER_MEANINGS[n])
        for n in PARAMETERS),
    "tumbler": (
        Key("imax", "`\"estimate\"` or one number per panel", "estimate", "A",
            "per-panel peak current: solved for each candidate, or fixed"),
        Key("offset", "`\"eclipse\"`, `\"estimate\"` or one number per panel", "eclipse", "A",
            "per-panel zero offset: from the eclipse, solved for, or fixed"),
        Key("albedo", "boolean", True, "", "albedo nuisance term (off when [model].albedo = \"none\")"),
        Key("power", "string", "share", "",
            "power-system limit: load shared by the panels, a common ceiling isat, or none",
            ("share", "ceiling", "none")),
        Key("loss", "string", "soft_l1", "", "loss of the final joint polish", ("linear", "soft_l1", "huber")),
        Key("f_scale_a", "number > 0", 0.01, "A", "residual scale of the robust loss"),
        Key("imax_max_a", "number > 0", 0.8, "A", "upper bound of a solved per-panel peak current"),
        Key("altitude_m", "number > 0", 400e3, "m", "altitude of the albedo view factor"),
        Key("arc_s", "number > 0", 180.0, "s", "arc length from the first sunlit span when window_s is not given"),
        Key("continuation_s", "list of numbers > 0", [30.0, 60.0, 110.0], "s",
            "head lengths of the arc continuation stages, then the whole arc"),
        Key("restarts", "integer >= 1", 3, "",
            "DE runs at most, the first included (1: no restart), stopping when two agree"),
        Key("population", "integer >= 5", 60, "", "DE population size: members per generation"),
        Key("max_generations", "integer >= 1", 200, "", "generations per stage at most"),
        Key("patience", "integer >= 1", 20, "", "generations of the stop rule"),
        Key("nadir_theta", _PARAMETER_TYPE, Text("bounds [0, 180]"), "deg",
            "albedo direction: angle from the Sun line"),
        Key("nadir_az", _PARAMETER_TYPE, Text("bounds [0, 360]"), "deg",
            "albedo direction: azimuth about the Sun line"),
        Key("isat", _PARAMETER_TYPE, Text("bounds [0.1, 0.8] with power = \"ceiling\", else off"), "A",
            "common current ceiling of the power system"),
        Key("seed", "integer >= 0", Text("[de].seed"), "", "random seed"),
    ),
}


#: Largest body rate a parameter box may reach, deg/s (see _read_parameters).
MAX_RATE_DEG_S = 30.0


# --------------------------------------------------------------------------
# the key reference of docs/formats.md


def _value_markdown(v):
    """A default as it reads in the reference: TOML in backticks, or the rule's words."""
    if v is None:
        return "none"
    if isinstance(v, Text):
        return v.text
    return f"`{_toml_text(v)}`"


def _toml_text(v):
    """``v`` written as TOML (floats without representation noise)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_text(x) for x in v) + "]"
    return str(v)


def _type_markdown(key):
    """The type cell: the type, then the allowed strings if any."""
    if not key.choices:
        return key.type
    return f"{key.type}: " + ", ".join(f'`"{c}"`' for c in key.choices)


def _key_table(keys):
    """Markdown table rows of a sequence of :class:`Key`."""
    rows = ["| key | type | default | unit | meaning |", "|---|---|---|---|---|"]
    for k in keys:
        rows.append(f"| `{k.name}` | {_type_markdown(k)} | {_value_markdown(k.default)} | {k.unit} | {k.meaning} |")
    return rows


def _parameter_default(name, method):
    """A parameter's default for ``method``: its default bounds when estimated, else its fixed value."""
    lo, hi = PARAMETERS[name].bounds
    if name in DEFAULT_ESTIMATED[method]:
        return f"`[{lo:g}, {hi:g}]`"
    return f"fixed `{DEFAULT_VALUES.get(name, 0.0):g}`"


def _parameter_rows():
    """The ``[parameters]`` reference: one row per entry of :data:`PARAMETERS`."""
    rows = ["| parameter | unit | meaning | default, method S | default, method G | default, free tumbler |",
            "|---|---|---|---|---|---|"]
    for name in PARAMETERS:
        if name in TUMBLER_PARAMETERS:
            lo, hi = TUMBLER_PARAMETERS[name].bounds
            tumbler = f"`[{lo:g}, {hi:g}]`"
        else:
            tumbler = "fixed `0`"
        rows.append(f"| `{name}` | {PARAMETERS[name].unit} | {PARAMETER_MEANINGS[name]} | "
                    f"{_parameter_default(name, 'solar')} | {_parameter_default(name, 'gnss')} | {tumbler} |")
    return rows


def case_keys_markdown() -> str:
    """The Markdown key reference of ``docs/formats.md``, from :data:`CASE_KEYS` and :data:`PARAMETERS`.

    ``scripts/make_formats_doc.py`` writes it between the page's marker
    comments; ``tests/test_formats_doc.py`` checks the page holds it.

    Returns
    -------
    str
        Markdown, ending with a newline.
    """
    out = ["Every table and key the reader accepts; any other is refused, with the list of those expected. "
           "Every table is optional. Defaults are what the reader applies when a key is absent."]
    for table, keys in CASE_KEYS.items():
        out += ["", f"#### `[{table}]`", "", CASE_TABLES[table], ""]
        if table == "parameters":
            out += ["Each entry is `name = { bounds = [lo, hi] }` (estimated within the bounds), "
                    "`name = { value = x }` or `name = x` (fixed). A parameter left out takes the default of "
                    "its method; the free tumbler fixes `psi` (the rotation about the Sun line) at 0. "
                    f"Rate bounds beyond ±{MAX_RATE_DEG_S:g} deg/s are refused.", ""]
            out += _parameter_rows()
        elif table == "truth":
            names = ", ".join(f"`{k.name}`" + (f" ({k.unit})" if k.unit else "") for k in keys)
            out += [f"A number for any of {names}: the same names and units as `[parameters]`. "
                    "`workbench simulate` needs one for every estimated parameter and takes the fixed value "
                    "of the others."]
        else:
            out += _key_table(keys)
    return "\n".join(out) + "\n"

