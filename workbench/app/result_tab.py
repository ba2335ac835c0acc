"""The Result tab: a header, the one results table, the method's plots, the downloads.

The tab is in one of three states (:attr:`ResultTab.state`): ``"empty"`` (no
result; downloads disabled), ``"current"`` (the result of the settings now
in the sidebar) and ``"stale"`` (the settings changed since: the result
stays, under a banner, and the downloads say they are of the previous run).
"""

import html
import io
import re

import numpy as np
import panel as pn

from workbench.app.panes import FIG_KEY, grid, hide_legends, sky_grid
from workbench.methods import method_of_result, sun_vector_comparison
from workbench.methods.joint import currents_part, log_part
from workbench.methods.registry import JOINT, TUMBLER
from workbench.viz.figures import (
    NOT_FITTED,
    SUN_FRAME_NOTE,
    attitude_figures,
    convergence_figure,
    currents_figures,
    gnss_data_figures,
    panel_scales_html,
    residual_figure,
    result_header_html,
    summary_html,
    sun_vector_figures,
    tumbler_figures,
)

#: What the tab shows before the first result.
NO_RESULT = "No result yet: run a fit."
#: The download buttons' labels (a stale result's get :data:`PREVIOUS` appended).
LABELS = {"json": "Result JSON", "csv": "Attitude history CSV", "aem": "Attitude AEM (CCSDS)",
          "toml": "Case TOML (reproduce)"}
PREVIOUS = " (previous run)"


def aem_filename(case_name):
    """The AEM download's file name: the case's name with characters safe in a file name."""
    stem = re.sub(r"[^A-Za-z0-9._-]+", "_", str(case_name)).strip("._") or "attitude"
    return f"{stem}.aem"


class ResultTab(pn.viewable.Viewer):
    """A finished fit's result and its four downloads (of the session's
    ``result_json``, ``history_csv``, ``aem_text`` and ``case_toml``; the AEM
    is named after the case, ``<case>.aem``)."""

    def __init__(self, session, **params):
        super().__init__(**params)
        self._state = "empty"
        self.banner = pn.pane.Alert("", alert_type="warning", visible=False, sizing_mode="stretch_width")
        self.result_pane = pn.Column(pn.pane.Markdown(NO_RESULT), sizing_mode="stretch_width")
        self.w_dl_json = pn.widgets.FileDownload(callback=lambda: io.StringIO(session.result_json()),
                                                 filename="result.json", label=LABELS["json"],
                                                 color="success", width=240, disabled=True)
        self.w_dl_csv = pn.widgets.FileDownload(callback=lambda: io.StringIO(session.history_csv()),
                                                filename="attitude_history.csv", label=LABELS["csv"],
                                                color="success", width=260, disabled=True)
        self.w_dl_aem = pn.widgets.FileDownload(callback=lambda: io.StringIO(session.aem_text()),
                                                filename="attitude.aem", label=LABELS["aem"],
                                                color="success", width=240, disabled=True)
        self.w_dl_toml = pn.widgets.FileDownload(callback=lambda: io.StringIO(session.case_toml()),
                                                 filename="case.toml", label=LABELS["toml"],
                                                 color="success", width=260, disabled=True)
        self._downloads = {"json": self.w_dl_json, "csv": self.w_dl_csv, "aem": self.w_dl_aem,
                           "toml": self.w_dl_toml}
        # wraps: four buttons do not fit beside each other in a 1280 px window
        self._layout = pn.Column(self.banner, pn.FlexBox(*self._downloads.values(), flex_wrap="wrap"),
                                 self.result_pane,
                                 sizing_mode="stretch_width")

    def __panel__(self):
        return self._layout

    @property
    def state(self):
        """``"empty"``, ``"current"`` or ``"stale"``."""
        return self._state

    def _set_state(self, state, banner=""):
        self._state = state
        self.banner.object = banner
        self.banner.visible = bool(banner)
        for key, w in self._downloads.items():
            w.disabled = state == "empty"
            w.label = LABELS[key] + (PREVIOUS if state == "stale" else "")

    def show(self, r, with_time=None, started_utc=None):
        """Show result ``r`` (the current one: no banner, downloads enabled).

        ``with_time(figs)`` is called with the figures that get a time
        cursor, before the page shows them; ``started_utc`` (a timezone-aware
        datetime or None) is the run's start, shown in the header.
        """
        head = pn.pane.HTML(result_header_html(r, started_utc), sizing_mode="stretch_width")
        self.w_dl_aem.filename = aem_filename(r.case.name)
        if method_of_result(r).name == "gnss":
            self._show_gnss(r, with_time, head)
        else:
            self._show_currents(r, with_time, head)
        self._set_state("current")

    def mark_stale(self, reason):
        """Keep the result, under a banner: the settings changed since its run (``reason``: what changed)."""
        if self._state == "empty":
            return
        self._set_state("stale", f"**Settings changed since this run:** {html.escape(reason)}. "
                                 "Run the fit again. (The result and the downloads below are of the previous run.)")

    def clear(self, reason=NO_RESULT):
        """No result: the message ``reason`` instead, downloads disabled."""
        self.result_pane.objects = [pn.pane.Markdown(html.escape(reason))]
        self._set_state("empty")

    def _table(self, r):
        return [pn.pane.Markdown("### Estimated parameters (case-file units; hover a name for its meaning)"),
                pn.Row(pn.pane.HTML(summary_html(r), min_width=420, sizing_mode="stretch_width",
                                    max_width=1100), sizing_mode="stretch_width")]

    def _show_currents(self, r, with_time, head):
        """Methods S and S+G and the free tumbler: measured vs model per panel, residuals, attitude
        (method S+G: also its antenna axis against the log, as in its report)."""
        joint = method_of_result(r) is JOINT
        pr = currents_part(getattr(r, "problem", None))
        cols = r.case.panel_columns
        tumbler = method_of_result(r) is TUMBLER
        conv = convergence_figure(r.history, J_unit=method_of_result(r).J_unit, per_stage=tumbler)
        extra, key, frame, sun, gnss, gnss_figs = [], FIG_KEY, "", [], [], []
        if tumbler:             # its ArcFit: the arc's samples as read, the model at them
            figs, res = tumbler_figures(r, width=340, height=240)
            key = ("Black dots: measured samples (what the fit sees, not smoothed) · coloured line: model; "
                   f"a dead channel has no data and no model ({NOT_FITTED})")
            frame = f"The attitude is that of the {SUN_FRAME_NOTE}."
            # below the parameter table: beside it, both are wider than the tab at 1280 px
            extra = [pn.pane.HTML(panel_scales_html(r.to_json().get("panels", {})), sizing_mode="stretch_width")]
        else:                   # method S: the samples, their smoothed series on the model grid
            t_raw, y_raw, model_raw = pr.samples.t, pr.y_raw, r.model_raw
            figs = currents_figures(t_raw, y_raw, cols, t_grid=pr.arc.t, y_smooth=pr.y,
                                    t_model=r.t, y_model=r.model_grid, width=340, height=240)
            for j, fig in enumerate(figs):
                if not np.isfinite(y_raw[:, j]).any():
                    fig.title.text += " (no data)"
            res = residual_figure(t_raw, y_raw - model_raw, cols)
            sun = self._sun_vector(r, pr)
            if joint:
                gnss, gnss_figs = self._gnss_views(r)
        res.name = "wb-residuals"       # found by name in the page (tests, scripts)
        fa, fw = attitude_figures(r.t, r.q, r.omega_B)
        hide_legends(figs)
        if with_time is not None:
            with_time(list(figs) + [res, fa, fw] + gnss_figs
                      + [p.object for p in sun if isinstance(p, pn.pane.Bokeh)])
        self.result_pane.objects = [
            head, *self._table(r), *extra,
            pn.pane.Markdown("### Measured vs model currents per panel"),
            pn.pane.Markdown(key, styles={"font-size": "12px"}),
            grid(figs),
            pn.pane.Bokeh(res),
            *sun,
            *gnss,
            pn.pane.Markdown("### Attitude history"),
            *([pn.pane.Markdown(frame, styles={"font-size": "12px"})] if frame else []),
            pn.pane.Bokeh(fa), pn.pane.Bokeh(fw),
            pn.pane.Bokeh(conv),
        ]

    @staticmethod
    def _gnss_views(r):
        """The log of methods G and S+G: the antenna axis estimates against the fitted axis, the
        angle between them (its residuals) and sky plots. Returns the panes and the two axis
        figures (they get a time cursor)."""
        sky, (fc, fn) = gnss_data_figures(log_part(r.problem), result=r)
        fc.name, fn.name = "wb-antenna-axis", "wb-axis-residuals"
        return [pn.pane.Markdown("### Antenna axis: per-epoch estimates vs the fitted motion"),
                pn.pane.Bokeh(fc), pn.pane.Bokeh(fn),
                pn.pane.Markdown("### Lines of sight around the fitted antenna axis (azimuth 0: body X; "
                                 "rings: elevation above the antenna's horizon)"),
                sky_grid(sky)], [fc, fn]

    @staticmethod
    def _sun_vector(r, problem):
        """Methods S and S+G: the Sun direction the lit panels give per sample against the fit's
        (``problem``: the method-S problem of the result)."""
        c = sun_vector_comparison(r, problem)
        if c is None:
            return [pn.pane.Markdown("*No sample has three non-coplanar lit panels: the currents give no Sun "
                                     "direction of their own.*", styles={"font-size": "12px"})]
        fc, fa, _ = sun_vector_figures(c)
        fc.name = "wb-sun-vector"
        return [pn.pane.Markdown(f"### Sun direction in body axes ({len(c.t)} lit samples; search path: "
                                 f"{html.escape(r.search_path)})"), pn.pane.Bokeh(fc), pn.pane.Bokeh(fa)]

    def _show_gnss(self, r, with_time, head):
        """Method G: the axis estimates vs the fitted axis, sky plots."""
        gnss, (fc, fn) = self._gnss_views(r)
        fa, fw = attitude_figures(r.t, r.q, r.omega_B)
        conv = convergence_figure(r.history, J_unit=method_of_result(r).J_unit)
        if with_time is not None:
            with_time([fc, fn, fa, fw])
        self.result_pane.objects = [
            head, *self._table(r), *gnss,
            pn.pane.Markdown("### Attitude history"), pn.pane.Bokeh(fa), pn.pane.Bokeh(fw), pn.pane.Bokeh(conv)]
