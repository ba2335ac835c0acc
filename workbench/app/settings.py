"""The sidebar's settings as ``param.Parameterized`` objects.

Each object holds one group of a case's settings in the units of the case
file; the sidebar cards let Panel make (and keep in step) their widgets
(``pn.widgets.X.from_param``). :class:`FitSettings` gathers them: it shows a
session's case (:meth:`FitSettings.show`), gives the values as
:meth:`workbench.app.fit_session.FitSession.apply` keywords
(:meth:`FitSettings.values`) and calls its ``on_edit`` callback when the user
changes any of them.
"""

import contextlib

import numpy as np
import pandas as pd
import param
from param.parameterized import batch_call_watchers

from workbench.app.config import STRATEGIES
from workbench.app.fit_session import number
from workbench.core.errors import InputError
from workbench.io.case import ALBEDO_MODELS, ALBEDO_PROFILES, DE_STARTS, PARAMETERS, SHADOW_MODELS
from workbench.io.case import DESettings as CaseDE

PARAMETER_COLUMNS = ["parameter", "estimate", "value", "lower", "upper", "unit"]
PANEL_COLUMNS = ["column", "nx", "ny", "nz", "Imax_A"]


def _count(label):
    return param.Integer(default=None, allow_None=True, label=label)


def _real(label):
    return param.Number(default=None, allow_None=True, label=label)


class DESettings(param.Parameterized):
    """``[de]`` (the free tumbler: population, generations, patience, restarts and seed of ``[tumbler]``)."""

    population = _count("Population")
    max_generations = _count("Max generations")
    min_generations = _count("Min generations")
    patience = _count("Patience (gen.)")
    F = _real("F (mutation)")
    crossover = _real("Crossover CR")
    tol = _real("Tolerance, A²")
    restarts = _count("Restarts")
    seed = _count("Seed")
    strategy = param.Selector(default=STRATEGIES[0], objects=list(STRATEGIES), label="Strategy")
    start = param.Selector(default=CaseDE.start, objects=list(DE_STARTS), label="Start (method S)")
    polish = param.Boolean(default=False, label="Local polish (least squares)")

    KEYS = ("population", "max_generations", "min_generations", "patience", "F", "crossover", "tol",
            "restarts", "seed", "strategy", "start", "polish")

    def show(self, de):
        """Take the values of ``FitSession.de_settings()`` (a strategy not offered is added)."""
        opts = list(STRATEGIES) + ([de["strategy"]] if de["strategy"] not in STRATEGIES else [])
        self.param.strategy.objects = opts
        self.param.update(**{k: de[k] for k in self.KEYS if k != "polish"}, polish=bool(de["polish"]))

    def values(self):
        de = {k: getattr(self, k) for k in self.KEYS}
        de["polish"] = bool(de["polish"])
        missing = [k for k, v in de.items() if v is None]
        if missing:
            raise InputError(f"empty field {missing[0]}", "fit settings")
        return de


class ModelSettings(param.Parameterized):
    """``[model]``: albedo, Earth shadow and the torques besides the gravity gradient."""

    albedo = param.Selector(default=ALBEDO_MODELS[0], objects=list(ALBEDO_MODELS), label="Albedo model")
    albedo_profile = param.Selector(default=ALBEDO_PROFILES[0], objects=list(ALBEDO_PROFILES),
                                    label="Albedo profile")
    shadow = param.Selector(default=SHADOW_MODELS[0], objects=list(SHADOW_MODELS), label="Earth shadow")
    torques = param.ListSelector(default=[], objects=["magnetic", "aero"], label="Torques")

    def show(self, model):
        """Take the values of ``FitSession.model_settings()``."""
        self.param.update(albedo=model["albedo"], albedo_profile=model["albedo_profile"],
                          shadow=model["shadow"], torques=[t for t in model["torques"] if t != "gravity"])

    def values(self):
        return {"albedo": self.albedo, "albedo_profile": self.albedo_profile, "shadow": self.shadow,
                "torques": ["gravity"] + list(self.torques)}


class ArcSettings(param.Parameterized):
    """The arc: its length and model step (``[case]``) and the longest gap (``[telemetry]``)."""

    duration_s = _real("Arc length, s")
    step_s = _real("Model step, s")
    max_gap_s = _real("Max gap, s")

    def show(self, arc):
        """Take the values of ``FitSession.arc_settings()``."""
        self.param.update(**arc)

    def values(self):
        return {"duration_s": self.duration_s, "step_s": self.step_s, "max_gap_s": self.max_gap_s}


def fill_fixed_values(table):
    """The parameter table with a value for each newly fixed parameter.

    A parameter whose *estimate* tick was just removed has no value yet: it
    starts from the middle of its bounds (or its default lower bound).
    Returns ``(table, changed)``; ``table`` is a copy when it changed.
    """
    df = table.copy()
    changed = False
    for i, row in df.iterrows():
        name = row["parameter"]
        if not row["estimate"] and not np.isfinite(number(row["value"])):
            lo, hi = number(row["lower"]), number(row["upper"])
            df.at[i, "value"] = 0.5 * (lo + hi) if np.isfinite(lo + hi) else PARAMETERS[name].bounds[0]
            changed = True
    return (df, True) if changed else (table, False)


class ParameterBounds(param.Parameterized):
    """``[parameters]``: per parameter, estimated between bounds or fixed at a value (case units)."""

    table = param.DataFrame(default=pd.DataFrame(columns=PARAMETER_COLUMNS), label="Parameters")

    @param.depends("table", watch=True, on_init=False)
    def _fill_fixed_values(self):
        # runs before the FitSettings watcher (declared first): the case gets the filled table
        df, changed = fill_fixed_values(self.table)
        if changed:
            self.table = df


class SpacecraftPanels(param.Parameterized):
    """``[spacecraft]``: each panel's normal in body axes, its telemetry column and Imax."""

    table = param.DataFrame(default=pd.DataFrame(columns=PANEL_COLUMNS), label="Panels")


def _same(a, b):
    """Equal settings values (DataFrames compared cell by cell, NaN equal to NaN)."""
    if isinstance(a, pd.DataFrame) or isinstance(b, pd.DataFrame):
        return isinstance(a, pd.DataFrame) and isinstance(b, pd.DataFrame) and a.equals(b)
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    return a == b


def _snapshot(values):
    """A copy of :meth:`FitSettings.values` that later edits (in place, by the table widgets) leave alone."""
    return {k: v.copy(deep=True) if isinstance(v, pd.DataFrame) else dict(v) for k, v in values.items()}


class FitSettings:
    """Every setting of the sidebar, and what the user changed.

    Parameters
    ----------
    on_edit : callable, optional
        ``on_edit(changed)`` after the user changed a setting: ``changed`` is
        False when the settings are again those of the session's case (as
        last shown or applied); the callback applies :meth:`values` to the
        session and returns True when they were. Changes made by
        :meth:`show` are not edits.
    """

    def __init__(self, on_edit=None):
        self.de = DESettings()
        self.model = ModelSettings()
        self.arc = ArcSettings()
        self.bounds = ParameterBounds()
        self.panels = SpacecraftPanels()
        self.on_edit = on_edit
        self._case_values = None      # the values of the case last shown or applied
        for obj in self.objects():
            obj.param.watch(self._changed, [n for n in obj.param if n != "name"])

    def objects(self):
        return (self.de, self.model, self.arc, self.bounds, self.panels)

    def values(self):
        """The settings as ``FitSession.apply`` keywords (InputError for an empty field)."""
        return dict(parameters=self.bounds.table, panels=self.panels.table, de=self.de.values(),
                    model=self.model.values(), arc=self.arc.values())

    def _numeric(self):
        """key -> the Parameterized holding it and its name, of every number field."""
        out = {f"de.{k}": (self.de, k) for k in DESettings.KEYS if k not in ("strategy", "start", "polish")}
        out.update({f"arc.{k}": (self.arc, k) for k in ("duration_s", "step_s", "max_gap_s")})
        return out

    def numbers(self):
        """key (``"de.F"``, ``"arc.step_s"``) -> the number as typed (None when empty)."""
        return {k: getattr(obj, n) for k, (obj, n) in self._numeric().items()}

    def labels(self):
        """key -> the field's label in the form."""
        return {k: obj.param[n].label for k, (obj, n) in self._numeric().items()}

    def show(self, session):
        """Show the session's case; the watchers run once everything is in place."""
        with contextlib.ExitStack() as stack:
            for obj in self.objects():
                stack.enter_context(batch_call_watchers(obj))
            self.bounds.table = session.parameter_frame()
            self.panels.table = session.panel_frame()
            self.de.show(session.de_settings())
            self.model.show(session.model_settings())
            self.arc.show(session.arc_settings())
            self.mark_applied()

    def mark_applied(self):
        """The current values are the session's case now."""
        try:
            self._case_values = _snapshot(self.values())
        except InputError:
            self._case_values = None

    def _changed(self, *events):
        try:
            changed = self._case_values is None or not _same(self.values(), self._case_values)
        except InputError:
            changed = True
        if self.on_edit is not None and self.on_edit(changed) and changed:
            self.mark_applied()
