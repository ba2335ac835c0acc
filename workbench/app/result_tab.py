"""The Result tab: the fitted parameters, measured vs model, the attitude, the downloads."""

import html
import io

import numpy as np
import panel as pn

from workbench.app.panes import FIG_KEY, grid, hide_legends, panel_scales_html, truth_html
from workbench.methods import method_of_result
from workbench.viz.figures import (
    attitude_figures,
    convergence_figure,
    currents_figures,
    gnss_data_figures,
    residual_figure,
    summary_html,
)


def _head(r):
    kind = "success" if r.floor_reached and not r.cancelled else "warning"
    return pn.pane.Alert(f"{'Stopped by the user: ' if r.cancelled else ''}{html.escape(r.message)}",
                         alert_type=kind, sizing_mode="stretch_width")


class ResultTab(pn.viewable.Viewer):
    """A finished fit's result and its three downloads (of the session's
    ``result_json``, ``history_csv`` and ``case_toml``)."""

    def __init__(self, session, **params):
        super().__init__(**params)
        self.result_pane = pn.Column(pn.pane.Markdown("No result yet: run a fit."), sizing_mode="stretch_width")
        self.w_dl_json = pn.widgets.FileDownload(callback=lambda: io.StringIO(session.result_json()),
                                                 filename="result.json", label="Result JSON",
                                                 color="success", width=180, disabled=True)
        self.w_dl_csv = pn.widgets.FileDownload(callback=lambda: io.StringIO(session.history_csv()),
                                                filename="attitude_history.csv", label="Attitude history CSV",
                                                color="success", width=200, disabled=True)
        self.w_dl_toml = pn.widgets.FileDownload(callback=lambda: io.StringIO(session.case_toml()),
                                                 filename="case.toml", label="Case TOML (reproduce)",
                                                 color="success", width=200, disabled=True)
        self._layout = pn.Column(pn.Row(self.w_dl_json, self.w_dl_csv, self.w_dl_toml), self.result_pane,
                                 sizing_mode="stretch_width")

    def __panel__(self):
        return self._layout

    def show(self, r, with_time=None):
        """Show result ``r``. ``with_time(figs)`` is called with the figures that
        get a time cursor, before the page shows them."""
        if method_of_result(r).name == "gnss":
            self._show_gnss(r, with_time)
        else:
            self._show_currents(r, with_time)
        for w in (self.w_dl_json, self.w_dl_csv, self.w_dl_toml):
            w.disabled = False

    def _show_currents(self, r, with_time):
        """Method S and the free tumbler: measured vs model per panel, residuals, attitude."""
        pr = getattr(r, "problem", None)
        cols = r.case.panel_columns
        conv = convergence_figure(r.history, width=750)
        extra, key, frame = [], FIG_KEY, ""
        if pr is not None:      # method S: the samples, their smoothed series on the model grid
            t_raw, y_raw, model_raw = pr.samples.t, pr.y_raw, r.model_raw
            figs = currents_figures(t_raw, y_raw, cols, t_grid=pr.arc.t, y_smooth=pr.y,
                                    t_model=r.t, y_model=r.model_grid, width=375, height=200)
        else:                   # the free tumbler (its ArcFit): the arc's samples as read, the model at them
            f = r.fit
            t_raw, y_raw, model_raw = f.t, f.y, f.model
            figs = currents_figures(t_raw, y_raw, cols, t_model=f.t, y_model=f.model, width=375, height=200)
            key = "Black dots: measured samples (what the fit sees, not smoothed) · coloured line: model"
            frame = " (body relative to the Sun frame: the Sun on +Y, the rotation about it fixed, psi = 0)"
            conv.title.text = "convergence: J at the end of each continuation stage"
            conv.xaxis.axis_label = "stage"
            extra = [pn.pane.HTML(panel_scales_html(r.to_json().get("panels", {})), width=420)]
        for j, fig in enumerate(figs):
            if not np.isfinite(y_raw[:, j]).any():
                fig.title.text += " (no data)"
        res = residual_figure(t_raw, y_raw - model_raw, cols, width=750)
        fa, fw = attitude_figures(r.t, r.q, r.omega_B, width=750)
        hide_legends(figs)
        if with_time is not None:
            with_time(list(figs) + [res, fa, fw])
        summary = [pn.pane.HTML(summary_html(r), width=480)] + extra
        if r.case.truth:
            summary.append(pn.pane.HTML(truth_html(r.case.truth), width=260))
        self.result_pane.objects = [
            _head(r),
            pn.pane.Markdown("### Estimated parameters (case-file units, 1-sigma)"),
            pn.Row(*summary),
            pn.pane.Markdown("### Measured vs model currents per panel"),
            pn.pane.Markdown(key, styles={"font-size": "12px"}),
            grid(figs),
            pn.pane.Bokeh(res),
            pn.pane.Markdown(f"### Attitude history{frame}"),
            pn.pane.Bokeh(fa), pn.pane.Bokeh(fw),
            pn.pane.Bokeh(conv),
        ]

    def _show_gnss(self, r, with_time):
        """Method G: the axis estimates vs the fitted axis, sky plots."""
        sky, (fc, fn) = gnss_data_figures(r.problem, result=r, width=750)
        fa, fw = attitude_figures(r.t, r.q, r.omega_B, width=750)
        conv = convergence_figure(r.history, width=750)
        if with_time is not None:
            with_time([fc, fn, fa, fw])
        self.result_pane.objects = [
            _head(r), pn.pane.Markdown("### Estimated parameters (case-file units, 1-sigma)"),
            pn.pane.HTML(summary_html(r), width=600),
            pn.pane.Markdown("### Antenna axis: per-epoch estimates vs the fitted motion"),
            pn.pane.Bokeh(fc), pn.pane.Bokeh(fn),
            pn.pane.Markdown("### Lines of sight around the fitted antenna axis (azimuth 0: body X)"),
            pn.GridBox(*[pn.pane.Bokeh(f) for f in sky], ncols=2),
            pn.pane.Markdown("### Attitude history"), pn.pane.Bokeh(fa), pn.pane.Bokeh(fw), pn.pane.Bokeh(conv)]
