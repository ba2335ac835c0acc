"""The Data tab: the telemetry as read and what the fit will see (method S+G: both of its files)."""

import html

import numpy as np
import pandas as pd
import panel as pn
from bokeh.models import BoxAnnotation

from workbench.app.panes import FIG_KEY, grid, hide_legends, sky_grid
from workbench.core.errors import InputError
from workbench.viz.figures import currents_figures, gnss_data_figures


class DataTab(pn.viewable.Viewer):
    """A preview table of the telemetry and its plots, per method."""

    def __init__(self, **params):
        super().__init__(**params)
        self.data_info = pn.pane.Markdown("", sizing_mode="stretch_width")
        self.data_table = pn.widgets.Tabulator(pd.DataFrame(), disabled=True, show_index=False,
                                               pagination="local", page_size=8, sizing_mode="stretch_width")
        # method S+G's second file, the tracked-satellite log
        self.log_heading = pn.pane.Markdown("#### Tracked-satellite log", visible=False)
        self.log_table = pn.widgets.Tabulator(pd.DataFrame(), disabled=True, show_index=False, visible=False,
                                              pagination="local", page_size=8, sizing_mode="stretch_width")
        self.data_plots = pn.Column(sizing_mode="stretch_width")
        self._layout = pn.Column(self.data_info, self.data_table, self.log_heading, self.log_table,
                                 self.data_plots, sizing_mode="stretch_width")

    def __panel__(self):
        return self._layout

    def show(self, session):
        """The session's telemetry: preview table and plots (the problem is prepared here)."""
        joint = session.method().name == "solar+gnss"
        currents, log = session.parts if joint else (session.telemetry, None)
        self.data_table.value = session.telemetry_frame() if currents is not None else pd.DataFrame()
        self.data_table.visible = currents is not None
        self.log_table.value = session.log_frame() if log is not None else pd.DataFrame()
        self.log_table.visible = self.log_heading.visible = log is not None
        if session.telemetry is None:
            if joint:
                what = (f"Upload {html.escape(session.missing())} in the sidebar (*1 · Load*): method S+G "
                        f"fits both.\n\n{html.escape(session.telemetry_summary())}")
            else:
                what = "Upload a telemetry CSV in the sidebar (*1 · Load*)."
            self.data_info.object = f"### No telemetry\n{what}"
            self.data_plots.objects = []
            return
        self.data_info.object = f"### Telemetry\n{html.escape(session.telemetry_summary())}"
        try:
            pr = session.prepare()
        except InputError as e:
            self.data_plots.objects = [pn.pane.Alert(html.escape(str(e)), alert_type="warning")]
            return
        name = session.method().name
        if name == "gnss":
            self._show_gnss(pr)
        elif name == "solar+gnss":
            # both data types of the one fit: the currents, then the log's geometry
            self._show_currents(pr.solar, session.case.panel_columns)
            currents = list(self.data_plots.objects)
            self._show_gnss(pr.gnss)
            self.data_plots.objects = currents + list(self.data_plots.objects)
        elif name == "tumbler":
            self._show_tumbler(session.telemetry, *pr)
        else:
            self._show_currents(pr, session.case.panel_columns)

    def _show_currents(self, pr, columns):
        """Method S: raw samples and the smoothed series on the model grid, per panel."""
        figs = currents_figures(pr.samples.t, pr.y_raw, columns, t_grid=pr.arc.t,
                                y_smooth=pr.y, width=340, height=240)
        hide_legends(figs)
        self.data_plots.objects = [pn.pane.Markdown("#### Raw samples and the smoothed series (model grid)"),
                                   pn.pane.Markdown(FIG_KEY, styles={"font-size": "12px"}),
                                   grid(figs)]

    def _show_gnss(self, pr):
        """Method G: lines of sight around the estimated axis, the per-epoch axis estimates."""
        sky, (fc, fn) = gnss_data_figures(pr)
        self.data_plots.objects = [
            pn.pane.Markdown("#### Lines of sight around the estimated antenna axis "
                             "(green tracked, grey not tracked, red behind the Earth; dashed: the cone; "
                             "grey rings: elevation above the antenna's horizon)"),
            sky_grid(sky),
            pn.pane.Markdown("#### Per-epoch antenna-axis estimates"), pn.pane.Bokeh(fc), pn.pane.Bokeh(fn)]

    def _show_tumbler(self, tel, session, arc):
        """The free tumbler: the session as read, the fitted arc shaded."""
        t0 = float(session.t_s[0])
        a = arc.t0_s - t0
        b = a + float(arc.t[-1])
        figs = currents_figures(np.asarray(tel.t_s, float) - t0, np.asarray(tel.currents, float),
                                list(tel.columns), width=340, height=240)
        hide_legends(figs)
        for f, dead in zip(figs, session.dead, strict=True):
            f.add_layout(BoxAnnotation(left=a / 60.0, right=b / 60.0, fill_color="#1f77b4", fill_alpha=0.15))
            f.xaxis.axis_label = "time from the first sample, min"
            if dead:
                f.title.text += " (dead channel: not fitted)"
        dead = [c for c, d in zip(session.columns, session.dead, strict=True) if d]
        offsets = ", ".join(f"{c} {1e3 * o:.1f}" for c, o in zip(session.columns, session.offsets, strict=True))
        self.data_plots.objects = [
            pn.pane.Markdown(f"#### The session as read; shaded: the arc the fit sees ({a:.0f} .. {b:.0f} s "
                             f"from the first sample, {len(arc.t)} samples)"),
            pn.pane.Markdown(f"Free-tumbler model: no smoothing, the samples are fitted as read. Eclipse "
                             f"zero offsets (mA): {html.escape(offsets)}. Dead channels: "
                             f"{html.escape(', '.join(dead) or 'none')}.", styles={"font-size": "12px"}),
            grid(figs)]
