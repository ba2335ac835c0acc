"""The sidebar's settings cards: parameters, fit settings, model and arc,
spacecraft panels. Their widgets are made by Panel from the
``param.Parameterized`` objects of :mod:`workbench.app.settings`.

Each card shows only what the case's method reads (:meth:`show_method`,
from the registry's ``Method.reads``) and marks its bad fields
(:meth:`mark`, with the :class:`~workbench.app.validation.FieldProblem` s
of the form): a red frame for an error, an amber one for a warning.
"""

import panel as pn

from workbench.app.config import TUMBLER_DE_KEYS
from workbench.app.settings import ArcSettings, DESettings, ModelSettings, ParameterBounds, SpacecraftPanels

#: The look of a marked field (the widgets render in shadow DOM: per-widget stylesheet).
MARK_CSS = """
:host(.wb-error) input, :host(.wb-error) select { border: 2px solid #c62828 !important; background: #fdecea; }
:host(.wb-warning) input, :host(.wb-warning) select { border: 2px solid #e08a00 !important; }
"""
CELL_STYLE = {"error": "background-color: #f8c9c4; color: #000", "warning": "background-color: #ffe3b0; color: #000"}


def mark_widgets(widgets, problems):
    """Mark each widget of ``widgets`` (key -> widget) with its problem's level, unmark the others."""
    levels = {}
    for p in problems:
        if p.key in widgets and levels.get(p.key) != "error":
            levels[p.key] = p.level
    for key, w in widgets.items():
        want = [f"wb-{levels[key]}"] if key in levels else []
        if list(w.css_classes) != want:
            w.css_classes = want


class TableMarks:
    """Cell marks of a Tabulator (row label column, column name -> level).

    The marks go through the table's pandas Styler (``Tabulator.style``),
    sent again when they change (Panel's ``Tabulator._update_style``: the
    public way, re-sending the value, would loop through the settings).
    """

    def __init__(self, table, row_column=None):
        self.table = table
        self.row_column = row_column
        self.marks = {}
        table.style.apply(self._styles, axis=None)

    def _row_key(self, i, row):
        return str(row[self.row_column]) if self.row_column else str(i + 1)

    def _styles(self, df):
        out = df.copy().astype(object)
        out.loc[:, :] = ""
        for i, (_, row) in enumerate(df.iterrows()):
            for col in df.columns:
                level = self.marks.get((self._row_key(i, row), col))
                if level:
                    out.iloc[i, df.columns.get_loc(col)] = CELL_STYLE[level]
        return out

    def mark(self, prefix, problems):
        """Mark the cells of ``problems`` whose key is ``prefix.<row>.<column>``."""
        marks = {}
        for p in problems:
            parts = p.key.split(".")
            if parts[0] == prefix and len(parts) == 3 and marks.get((parts[1], parts[2])) != "error":
                marks[(parts[1], parts[2])] = p.level
        if marks != self.marks:
            self.marks = marks
            # re-send the cell styles only: re-sending the value from inside the
            # settings' watchers could write a stale table back to the settings
            self.table._update_style()


class ParametersCard(pn.viewable.Viewer):
    """*2 · Parameters*: the table of :class:`~workbench.app.settings.ParameterBounds`."""

    def __init__(self, bounds: ParameterBounds, **params):
        super().__init__(**params)
        self.w_params = pn.widgets.Tabulator.from_param(
            bounds.param.table, show_index=False, sizing_mode="stretch_width", layout="fit_columns", height=360,
            sortable=False, editors={"parameter": None, "unit": None, "estimate": {"type": "tickCross"},
                                     "value": {"type": "number"}, "lower": {"type": "number"},
                                     "upper": {"type": "number"}},
            formatters={"estimate": {"type": "tickCross"}},
            titles={"parameter": "name", "estimate": "fit?", "value": "fixed at"},
            widths={"parameter": 62, "estimate": 46, "value": 72, "lower": 72, "upper": 72, "unit": 62},
            text_align={"estimate": "center"},
            # a cell opens its editor on a click, not when the keyboard's focus passes it
            configuration={"editTriggerEvent": "click"})
        self.marks = TableMarks(self.w_params, row_column="parameter")
        self._layout = pn.Card(
            pn.pane.Markdown("Units as in the case file. Tick **fit?** to estimate a parameter "
                             "between *lower* and *upper*; untick it to fix it at *fixed value*.",
                             margin=(0, 10), styles={"font-size": "12px"}),
            self.w_params, title="2 · Parameters", sizing_mode="stretch_width")

    def __panel__(self):
        return self._layout

    def inputs(self):
        return [self.w_params]

    def mark(self, problems):
        self.marks.mark("parameters", problems)


class FitSettingsCard(pn.viewable.Viewer):
    """*3 · Fit settings*: the widgets of :class:`~workbench.app.settings.DESettings`."""

    def __init__(self, de: DESettings, **params):
        super().__init__(**params)
        p = de.param
        self.w_population = pn.widgets.IntInput.from_param(p.population, step=10, width=120)
        self.w_max_gen = pn.widgets.IntInput.from_param(p.max_generations, step=50, width=120)
        self.w_min_gen = pn.widgets.IntInput.from_param(p.min_generations, step=10, width=120)
        self.w_patience = pn.widgets.IntInput.from_param(p.patience, width=120)
        self.w_F = pn.widgets.FloatInput.from_param(p.F, step=0.05, width=120)
        self.w_cr = pn.widgets.FloatInput.from_param(p.crossover, step=0.05, width=120)
        self.w_tol = pn.widgets.FloatInput.from_param(p.tol, step=1e-4, width=120)
        self.w_restarts = pn.widgets.IntInput.from_param(p.restarts, width=120)
        self.w_seed = pn.widgets.IntInput.from_param(p.seed, width=120)
        self.w_strategy = pn.widgets.Select.from_param(p.strategy, width=120)
        self.w_start = pn.widgets.Select.from_param(p.start, width=120)
        self.w_polish = pn.widgets.Checkbox.from_param(p.polish, width=250)
        self.fields = {f"de.{k}": w for k, w in zip(
            ("population", "max_generations", "min_generations", "patience", "F", "crossover", "tol", "restarts",
             "seed"), self.inputs()[:9], strict=True)}
        for w in self.inputs():
            w.stylesheets = [MARK_CSS]
        self._layout = pn.Card(
            pn.GridBox(self.w_population, self.w_max_gen, self.w_min_gen, self.w_patience,
                       self.w_F, self.w_cr, self.w_tol, self.w_restarts, self.w_seed, self.w_strategy,
                       self.w_start, ncols=3),
            pn.Column(self.w_polish, margin=0),      # a card restores its direct children's visibility
            title="3 · Fit settings (differential evolution)", collapsed=True, sizing_mode="stretch_width")

    def __panel__(self):
        return self._layout

    def inputs(self):
        return [self.w_population, self.w_max_gen, self.w_min_gen, self.w_patience, self.w_F, self.w_cr,
                self.w_tol, self.w_restarts, self.w_seed, self.w_strategy, self.w_start, self.w_polish]

    def mark(self, problems):
        mark_widgets(self.fields, problems)

    def show_method(self, method):
        """Only the settings ``method`` takes; the tolerance in its objective's unit."""
        tumbler = method.name == "tumbler"
        for key, w in self.fields.items():
            w.visible = not tumbler or key[3:] in TUMBLER_DE_KEYS
        for w in (self.w_F, self.w_cr, self.w_strategy, self.w_polish):
            w.visible = not tumbler
        # the Sun-vector start needs panel currents and the dynamics of method S
        self.w_start.visible = method.name == "solar"
        unit = {"A^2": "A²"}.get(method.J_unit, method.J_unit)
        self.w_tol.label = f"Tolerance, {unit}" if unit else "Tolerance (of J)"


class ModelCard(pn.viewable.Viewer):
    """*4 · Model and arc*: :class:`~workbench.app.settings.ModelSettings` and
    :class:`~workbench.app.settings.ArcSettings`."""

    def __init__(self, model: ModelSettings, arc: ArcSettings, **params):
        super().__init__(**params)
        self.w_albedo = pn.widgets.Select.from_param(model.param.albedo, width=180)
        self.w_profile = pn.widgets.Select.from_param(model.param.albedo_profile, width=180)
        self.w_shadow = pn.widgets.Select.from_param(model.param.shadow, width=180)
        self.w_torques = pn.widgets.CheckBoxGroup.from_param(model.param.torques, inline=True)
        self.w_duration = pn.widgets.FloatInput.from_param(arc.param.duration_s, step=60.0, width=120)
        self.w_step = pn.widgets.FloatInput.from_param(arc.param.step_s, step=1.0, width=120)
        self.w_gap = pn.widgets.FloatInput.from_param(arc.param.max_gap_s, step=10.0, width=120)
        self.fields = {"arc.duration_s": self.w_duration, "arc.step_s": self.w_step, "arc.max_gap_s": self.w_gap}
        for w in self.inputs():
            w.stylesheets = [MARK_CSS]
        self.torques_label = pn.pane.Markdown("**Torques** (gravity gradient is always on):", margin=(0, 10))
        self.unused_note = pn.pane.Markdown("", margin=(0, 10), styles={"font-size": "12px"})
        self._by_setting = {"albedo": [self.w_albedo], "albedo_profile": [self.w_profile],
                            "shadow": [self.w_shadow], "torques": [self.torques_label, self.w_torques],
                            "duration_s": [self.w_duration], "step_s": [self.w_step], "max_gap_s": [self.w_gap]}
        # in a Column: a card restores its direct children's visibility when it opens
        self._layout = pn.Card(
            pn.Column(pn.Row(self.w_albedo, self.w_profile), self.w_shadow, self.torques_label, self.w_torques,
                      pn.Row(self.w_duration, self.w_step, self.w_gap), self.unused_note,
                      sizing_mode="stretch_width", margin=0),
            title="4 · Model and arc", collapsed=True, sizing_mode="stretch_width")

    def __panel__(self):
        return self._layout

    def inputs(self):
        return [self.w_albedo, self.w_profile, self.w_shadow, self.w_torques, self.w_duration, self.w_step,
                self.w_gap]

    def mark(self, problems):
        mark_widgets(self.fields, problems)

    def show_method(self, method):
        """Only the settings ``method``'s model reads (``Method.reads``)."""
        for setting, widgets in self._by_setting.items():
            for w in widgets:
                w.visible = setting in method.reads
        hidden = [s for s in self._by_setting if s not in method.reads]
        self.unused_note.object = (f"Method {method.letter} ({method.label}) reads only the settings shown "
                                   "here." if hidden else "")


class PanelsCard(pn.viewable.Viewer):
    """*5 · Spacecraft panels*: the table of :class:`~workbench.app.settings.SpacecraftPanels`."""

    def __init__(self, panels: SpacecraftPanels, **params):
        super().__init__(**params)
        self.w_panels = pn.widgets.Tabulator.from_param(
            panels.param.table, show_index=False, sizing_mode="stretch_width", layout="fit_columns", height=220,
            sortable=False, titles={"column": "CSV column", "Imax_A": "Imax, A"},
            editors={c: {"type": "number"} for c in ("nx", "ny", "nz", "Imax_A")},
            configuration={"editTriggerEvent": "click"})
        self.marks = TableMarks(self.w_panels)
        self._layout = pn.Card(
            pn.pane.Markdown("Panel normals in body axes (normalised on use) and the short-circuit "
                             "current Imax of each panel.", margin=(0, 10), styles={"font-size": "12px"}),
            self.w_panels, title="5 · Spacecraft panels", collapsed=True, sizing_mode="stretch_width")

    def __panel__(self):
        return self._layout

    def inputs(self):
        return [self.w_panels]

    def mark(self, problems):
        self.marks.mark("panels", problems)

    def show_method(self, method):
        """Shown for a method that reads panels; the Imax column only when it reads Imax."""
        self._layout.visible = "panels" in method.reads
        self.w_panels.hidden_columns = [] if "imax" in method.reads else ["Imax_A"]
