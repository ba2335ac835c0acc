"""The sidebar's settings cards: parameters, fit settings, model and arc,
spacecraft panels. Their widgets are made by Panel from the
``param.Parameterized`` objects of :mod:`workbench.app.settings`."""

import panel as pn

from workbench.app.settings import ArcSettings, DESettings, ModelSettings, ParameterBounds, SpacecraftPanels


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
            text_align={"estimate": "center"})
        self._layout = pn.Card(
            pn.pane.Markdown("Units as in the case file. Tick **fit?** to estimate a parameter "
                             "between *lower* and *upper*; untick it to fix it at *fixed value*.",
                             margin=(0, 10), styles={"font-size": "12px"}),
            self.w_params, title="2 · Parameters", sizing_mode="stretch_width")

    def __panel__(self):
        return self._layout

    def inputs(self):
        return [self.w_params]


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
        self.w_polish = pn.widgets.Checkbox.from_param(p.polish, width=250)
        self._layout = pn.Card(
            pn.GridBox(self.w_population, self.w_max_gen, self.w_min_gen, self.w_patience,
                       self.w_F, self.w_cr, self.w_tol, self.w_restarts, self.w_seed, self.w_strategy,
                       ncols=3),
            self.w_polish, title="3 · Fit settings (differential evolution)", collapsed=True,
            sizing_mode="stretch_width")

    def __panel__(self):
        return self._layout

    def inputs(self):
        return [self.w_population, self.w_max_gen, self.w_min_gen, self.w_patience, self.w_F, self.w_cr,
                self.w_tol, self.w_restarts, self.w_seed, self.w_strategy, self.w_polish]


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
        self._layout = pn.Card(
            pn.Row(self.w_albedo, self.w_profile), self.w_shadow,
            pn.pane.Markdown("**Torques** (gravity gradient is always on):", margin=(0, 10)),
            self.w_torques,
            pn.Row(self.w_duration, self.w_step, self.w_gap),
            title="4 · Model and arc", collapsed=True, sizing_mode="stretch_width")

    def __panel__(self):
        return self._layout

    def inputs(self):
        return [self.w_albedo, self.w_profile, self.w_shadow, self.w_torques, self.w_duration, self.w_step,
                self.w_gap]


class PanelsCard(pn.viewable.Viewer):
    """*5 · Spacecraft panels*: the table of :class:`~workbench.app.settings.SpacecraftPanels`."""

    def __init__(self, panels: SpacecraftPanels, **params):
        super().__init__(**params)
        self.w_panels = pn.widgets.Tabulator.from_param(
            panels.param.table, show_index=False, sizing_mode="stretch_width", layout="fit_columns", height=220,
            sortable=False, titles={"column": "CSV column", "Imax_A": "Imax, A"},
            editors={c: {"type": "number"} for c in ("nx", "ny", "nz", "Imax_A")})
        self._layout = pn.Card(
            pn.pane.Markdown("Panel normals in body axes (normalised on use) and the short-circuit "
                             "current Imax of each panel.", margin=(0, 10), styles={"font-size": "12px"}),
            self.w_panels, title="5 · Spacecraft panels", collapsed=True, sizing_mode="stretch_width")

    def __panel__(self):
        return self._layout

    def inputs(self):
        return [self.w_panels]
