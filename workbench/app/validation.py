"""Checks of the sidebar's settings, every field at once (no widgets).

The case loader (:func:`workbench.io.case.case_from_dict`) stops at the
first bad key and names it as the case file does (``key [de].F``); the form
instead marks every bad field with its own label. :func:`check_settings`
gives one :class:`FieldProblem` per bad field: an *error* (the fit cannot
run: Run is disabled) or a *warning* (it can run, but the box is physically
implausible: outside a parameter's :attr:`~workbench.core.parameters.ParameterSpec.limits`).
The ranges here are the loader's, so a form without errors loads.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

#: key -> (lowest, lowest allowed?, highest, highest allowed?, integer?) of the
#: numeric settings; the same limits as ``workbench.io.case`` checks.
RANGES = {
    "de.population": (5, True, None, True, True),
    "de.max_generations": (1, True, None, True, True),
    "de.min_generations": (0, True, None, True, True),
    "de.patience": (1, True, None, True, True),
    "de.F": (0.0, False, 2.0, True, False),
    "de.crossover": (0.0, True, 1.0, True, False),
    "de.tol": (0.0, True, None, True, False),
    "de.restarts": (1, True, None, True, True),
    "de.seed": (0, True, None, True, True),
    "arc.duration_s": (0.0, False, None, True, False),
    "arc.step_s": (0.0, False, None, True, False),
    "arc.max_gap_s": (0.0, False, None, True, False),
}
#: Settings that may stay empty (the arc length: the whole telemetry).
OPTIONAL = {"arc.duration_s"}


@dataclass(frozen=True)
class FieldProblem:
    """One bad field of the form.

    Attributes
    ----------
    key : str
        Which field: ``"de.F"``, ``"parameters.A.lower"``, ``"panels.2.nx"``.
    label : str
        Its label in the form (``"F (mutation)"``, ``"Parameters: A, lower"``).
    message : str
        What is wrong, with the value given.
    level : str
        ``"error"`` (Run is disabled) or ``"warning"``.
    """

    key: str
    label: str
    message: str
    level: str = "error"

    def text(self) -> str:
        return f"{self.label}: {self.message}"


def _number(x):
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v


def _range_text(lo, lo_in, hi, hi_in):
    if hi is None:
        return f"at least {lo:g}" if lo_in else f"above {lo:g}"
    return f"in {'[' if lo_in else '('}{lo:g}, {hi:g}{']' if hi_in else ')'}"


def check_number(key, label, value):
    """The problem of one numeric setting of :data:`RANGES`, or None."""
    lo, lo_in, hi, hi_in, integer = RANGES[key]
    if value is None or (isinstance(value, str) and not value.strip()):
        return None if key in OPTIONAL else FieldProblem(key, label, "empty: give a value")
    v = _number(value)
    if v is None or not math.isfinite(v):
        return FieldProblem(key, label, f"{value!r} is not a number")
    if integer and v != int(v):
        return FieldProblem(key, label, f"must be a whole number, got {value}")
    below = v < lo or (v == lo and not lo_in)
    above = hi is not None and (v > hi or (v == hi and not hi_in))
    if below or above:
        return FieldProblem(key, label, f"must be {_range_text(lo, lo_in, hi, hi_in)}, got {v:g}")
    return None


def check_parameters(table, specs):
    """Problems of the parameter table (rows of ``parameter, estimate, value, lower, upper``).

    ``specs``: name -> :class:`~workbench.core.parameters.ParameterSpec` of
    the case's model (case units). Inverted bounds or a missing number are
    errors; a box or fixed value outside the parameter's physical limits is a
    warning, as is an angle box wider than a turn.
    """
    out = []
    for _, row in table.iterrows():
        name = str(row["parameter"])
        spec = specs.get(name)
        where = f"Parameters: {name}"
        if bool(row["estimate"]):
            lo, hi = _number(row["lower"]), _number(row["upper"])
            bad = [c for c, v in (("lower", lo), ("upper", hi)) if v is None or not math.isfinite(v)]
            for c in bad:
                out.append(FieldProblem(f"parameters.{name}.{c}", f"{where}, {c}",
                                        f"{row[c]!r} is not a number"))
            if bad:
                continue
            if not lo < hi:
                out.append(FieldProblem(f"parameters.{name}.upper", f"{where}, upper",
                                        f"the box {lo:g} .. {hi:g} is empty or inverted (need lower < upper)"))
                continue
            values = (("lower", lo), ("upper", hi))
        else:
            v = _number(row["value"])
            if v is None or not math.isfinite(v):
                out.append(FieldProblem(f"parameters.{name}.value", f"{where}, fixed at",
                                        f"{row['value']!r} is not a number"))
                continue
            values = (("value", v),)
        if spec is None:
            continue
        unit = f" {spec.unit}" if spec.unit else ""
        if spec.limits is not None:
            lo_lim, hi_lim = spec.limits
            for c, v in values:
                if not lo_lim <= v <= hi_lim:
                    allowed = (f"at least {lo_lim:g}" if math.isinf(hi_lim) else f"{lo_lim:g} .. {hi_lim:g}")
                    out.append(FieldProblem(
                        f"parameters.{name}.{c}", f"{where}, {'fixed at' if c == 'value' else c}",
                        f"{v:g}{unit} is physically implausible ({name} is {allowed}: {spec.meaning})",
                        "warning"))
        if spec.unit == "deg" and len(values) == 2 and values[1][1] - values[0][1] > 360.0 + 1e-9:
            out.append(FieldProblem(f"parameters.{name}.upper", f"{where}, upper",
                                    f"the box spans {values[1][1] - values[0][1]:g} deg, more than a turn",
                                    "warning"))
    return out


def check_panels(table, uses_imax=True):
    """Problems of the panel table (``column, nx, ny, nz, Imax_A``)."""
    out = []
    seen = set()
    for i, row in enumerate(table.itertuples(index=False), start=1):
        where = f"Panels: row {i}"
        col = str(row.column).strip()
        if not col or col == "nan":
            out.append(FieldProblem(f"panels.{i}.column", f"{where}, CSV column", "empty: name the column"))
        elif col in seen:
            out.append(FieldProblem(f"panels.{i}.column", f"{where}, CSV column", f"{col!r} is used twice"))
        seen.add(col)
        n = [_number(v) for v in (row.nx, row.ny, row.nz)]
        if any(v is None or not math.isfinite(v) for v in n):
            out.append(FieldProblem(f"panels.{i}.nx", f"{where}, normal", "nx, ny and nz must be numbers"))
        elif math.hypot(*n) == 0.0:
            out.append(FieldProblem(f"panels.{i}.nx", f"{where}, normal", "the normal (0, 0, 0) has no direction"))
        imax = _number(row.Imax_A)
        if uses_imax and (imax is None or not math.isfinite(imax) or imax <= 0):
            out.append(FieldProblem(f"panels.{i}.Imax_A", f"{where}, Imax, A",
                                    f"must be a current above 0 A, got {row.Imax_A}"))
    return out


def check_settings(numbers, labels, parameters, specs, panels=None, uses_imax=True):
    """Every problem of the form, errors first.

    Parameters
    ----------
    numbers : dict
        key of :data:`RANGES` -> value as typed (None when empty).
    labels : dict
        key -> the field's label in the form.
    parameters : pandas.DataFrame
        The parameter table (case units).
    specs : dict
        name -> ParameterSpec of the case's model.
    panels : pandas.DataFrame, optional
        The panel table (left out for a method that has no panels).
    uses_imax : bool
        Whether the method reads the panels' Imax.

    Returns
    -------
    list of FieldProblem
    """
    out = [p for k, v in numbers.items() if (p := check_number(k, labels.get(k, k), v)) is not None]
    mn, mx = _number(numbers.get("de.min_generations")), _number(numbers.get("de.max_generations"))
    if mn is not None and mx is not None and mn > mx and not any(p.key.startswith("de.m") for p in out):
        out.append(FieldProblem("de.min_generations", labels.get("de.min_generations", "min generations"),
                                f"{mn:g} is above {labels.get('de.max_generations', 'max generations')} "
                                f"({mx:g}): the fit stops at {mx:g}", "warning"))
    out += check_parameters(parameters, specs)
    if panels is not None:
        out += check_panels(panels, uses_imax)
    return sorted(out, key=lambda p: p.level != "error")
