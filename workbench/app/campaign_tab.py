"""The Campaign tab: a small Monte Carlo campaign with histograms filling in live."""

import io
import os

import panel as pn
from bokeh.layouts import gridplot

from workbench.app.campaign_session import CampaignSession
from workbench.campaign import SOLAR_VARIANTS, comparison, study_for, summarise
from workbench.core.errors import InputError
from workbench.viz.figures import PANEL_COLORS, campaign_histogram_figures, campaign_table_html

#: What a campaign run does, per method (the Campaign tab's first line).
CAMPAIGN_INTRO = {
    "solar": ("Each run draws a random initial state (|w| <= 1 deg/s), simulates noise-free currents "
              "with albedo from the loaded case and fits them with each ticked model variant."),
    "gnss": ("Each run draws a random initial state (|w| <= 3 deg/s) on the published 1500 s arc, "
             "simulates the antenna-axis series of each ticked variant (the true axis with 15 deg "
             "3-sigma errors, or a simulated tracked-satellite log with the cone or least-squares "
             "estimator) and fits it by the two-step method."),
}


class CampaignTab(pn.viewable.Viewer):
    """Runs a :class:`~workbench.app.campaign_session.CampaignSession` on the loaded case.

    Parameters
    ----------
    current_case : callable
        The case to run the campaign on (the session's, as edited).
    guard : callable
        ``guard(fn)`` runs a UI action and shows its error (the page's).
    show_error : callable
        Shows a message in the page's alert.
    loop : workbench.app.session_loop.SessionLoop
        Where the campaign thread's page updates run.
    """

    def __init__(self, current_case, guard, show_error, loop, **params):
        super().__init__(**params)
        self.current_case = current_case
        self.guard = guard
        self.show_error = show_error
        self.loop = loop
        self.session = CampaignSession()
        self.w_runs = pn.widgets.IntInput(label="runs", value=8, start=1, end=400, width=100)
        self.w_workers = pn.widgets.IntInput(label="worker processes", value=min(2, os.cpu_count() or 1),
                                             start=1, end=os.cpu_count() or 1, width=130)
        self.w_variants = pn.widgets.CheckBoxGroup(label="variants", value=["albedo", "no-albedo"],
                                                   options=list(SOLAR_VARIANTS), inline=True)
        self.w_quick = pn.widgets.Checkbox(label="quick look: 15-min arc, population 30, 25 generations",
                                           value=True)
        self.w_start = pn.widgets.Button(label="Run campaign", color="primary", width=140)
        self.w_stop = pn.widgets.Button(label="Stop", color="warning", width=90, disabled=True)
        self.w_download = pn.widgets.FileDownload(callback=self._download, filename="campaign.parquet",
                                                  label="Results (Parquet)", width=180, disabled=True)
        self.status = pn.pane.Markdown(CAMPAIGN_INTRO["solar"], sizing_mode="stretch_width")
        self._method = "solar"
        self.table = pn.pane.HTML("", sizing_mode="stretch_width")
        self.plots = pn.Column(sizing_mode="stretch_width")
        self.w_start.on_click(lambda e: self.guard(self._on_start))
        self.w_stop.on_click(lambda e: self.session.stop())
        self._layout = pn.Column(
            pn.Row(self.w_runs, self.w_workers, self.w_start, self.w_stop, self.w_download),
            self.w_variants, self.w_quick, self.status, self.table, self.plots,
            sizing_mode="stretch_width")

    def __panel__(self):
        return self._layout

    def show_case(self, case):
        """Offer the variants of the loaded case's study (method S or G)."""
        if case is None or case.method == self._method or self.session.running:
            return
        try:
            study = study_for(case)
        except InputError:
            return          # a model without a study: the Run button says so
        self._method = case.method
        self.w_variants.param.update(options=list(study.variants), value=list(study.default_variants))
        self.status.object = CAMPAIGN_INTRO.get(case.method, "")

    def _on_start(self):
        self.session.start(self.current_case(), self.w_runs.value, list(self.w_variants.value),
                           workers=self.w_workers.value, quick=self.w_quick.value, notify=self._notify)
        self.w_start.disabled = True
        self.w_stop.disabled = False
        self.status.object = "Starting the local Dask cluster ..."
        self.plots.objects = []
        self.table.object = ""

    def _notify(self):
        # from the campaign thread: schedule the page update on the session's loop
        self.loop.schedule(lambda: self.guard(self.refresh))

    def _download(self):
        out = self.session.out
        return io.BytesIO(out.read_bytes()) if out and out.exists() else io.BytesIO(b"")

    def refresh(self):
        """Show the rows so far: the numbers and one histogram grid per variant."""
        st = self.session.drain()
        df = st["rows"]
        dash = f" Dask dashboard: {st['dashboard']}" if st["dashboard"] else ""
        state = "finished" if st["finished"] else "running"
        self.status.object = f"**{st['done']} of {st['total']} runs done** ({state}).{dash}"
        if st["error"]:
            self.show_error(st["error"])
        if df is not None and len(df):
            self.table.object = campaign_table_html(summarise(df), comparison(df))
            self.plots.objects = [
                pn.Column(pn.pane.Markdown(f"#### {v} ({len(d)} runs)"),
                          pn.pane.Bokeh(gridplot(campaign_histogram_figures(d, width=260, height=200,
                                                                            color=PANEL_COLORS[i % 10]),
                                                 ncols=4)))
                for i, (v, d) in enumerate(df.groupby("variant", sort=False))]
            self.w_download.disabled = False
        if st["finished"]:
            self.w_start.disabled = False
            self.w_stop.disabled = True
