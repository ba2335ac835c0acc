"""The Campaign tab: a small Monte Carlo campaign with histograms filling in live."""

import io
import os

import panel as pn

from workbench.app.campaign_session import MAX_RUNS, CampaignSession
from workbench.app.problems import guarded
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
#: The least width of one histogram (px): the grid wraps to fewer columns below it.
HISTOGRAM_MIN_WIDTH = 300
#: How often the elapsed time and the estimate move on while a campaign runs (s).
TICK_S = 1.0


def clock(seconds):
    """``seconds`` as ``m:ss`` (``h:mm:ss`` from an hour)."""
    s = max(0, int(round(seconds)))
    h, m = divmod(s // 60, 60)
    return f"{h}:{m:02d}:{s % 60:02d}" if h else f"{m}:{s % 60:02d}"


def status_text(st):
    """The state line of a :class:`~workbench.app.campaign_session.CampaignState` (Markdown)."""
    count = f"{st.done} of {st.total} runs"
    elapsed = f"elapsed {clock(st.elapsed_s)}"
    kept = "the previous results are kept" if st.results is not None else "no results"
    if st.phase == "starting":
        return f"**Starting** the local Dask cluster: {count} done · {elapsed} · time left: estimating..."
    if st.phase == "running":
        left = "estimating..." if st.eta_s is None else f"about {clock(st.eta_s)}"
        dash = f" · [Dask dashboard]({st.dashboard})" if st.dashboard else ""
        return f"**Running**: {count} done · {elapsed} · time left: {left}{dash}"
    if st.phase == "stopping":
        return f"**Stopping**: {count} done · {elapsed} · the runs in flight are dropped"
    if st.phase == "stopped":
        if not st.done:
            return f"**Stopped before any run finished**: nothing new; {kept}."
        return f"**Stopped: {st.done} of {st.total} runs kept** · {elapsed}"
    if st.phase == "finished":
        lost = st.total - st.done
        failed = f"; {lost} failed (see the server log)" if lost else ""
        return f"**Finished**: {count} done{failed} · {elapsed}"
    if st.phase == "failed":
        return f"**Failed** after {count} done · {elapsed}; " + (
            "the rows of its finished runs are shown." if st.new else f"{kept}.")
    return ""


class CampaignTab(pn.viewable.Viewer):
    """Runs a :class:`~workbench.app.campaign_session.CampaignSession` on the loaded case.

    Its own messages (bad settings, a failed campaign, a case without a
    study) are shown in the tab, under its controls.

    Parameters
    ----------
    current_case : callable
        The case to run the campaign on (the session's, as edited).
    loop : workbench.app.session_loop.SessionLoop
        Where the campaign thread's page updates run.
    """

    def __init__(self, current_case, loop, **params):
        super().__init__(**params)
        self.current_case = current_case
        self.loop = loop
        self.session = CampaignSession()
        self.w_runs = pn.widgets.IntInput(label="runs", value=8, start=1, end=MAX_RUNS, width=100)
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
        self.message = pn.pane.Alert("", alert_type="danger", visible=False, sizing_mode="stretch_width",
                                     margin=(0, 10))
        self.intro = pn.pane.Markdown(CAMPAIGN_INTRO["solar"], sizing_mode="stretch_width")
        self.progress = pn.indicators.Progress(value=0, max=1, visible=False, bar_color="primary",
                                               sizing_mode="stretch_width", height=16, margin=(0, 10))
        self.status = pn.pane.Markdown("", sizing_mode="stretch_width")
        self.results_note = pn.pane.Markdown("", sizing_mode="stretch_width", visible=False)
        self._study_method = "solar"
        self._no_study = ""         # why Run is off for the loaded case ("" when it has a study)
        self._shown = None          # the CampaignResults on screen (what the download gives)
        self._ticking = False
        self.table = pn.pane.HTML("", sizing_mode="stretch_width")
        self.plots = pn.Column(sizing_mode="stretch_width")
        self.w_start.on_click(lambda e: self._act(self._on_start))
        self.w_stop.on_click(lambda e: self._act(self._on_stop))
        self._layout = pn.Column(
            pn.Row(self.w_runs, self.w_workers, self.w_start, self.w_stop, self.w_download),
            self.message, self.w_variants, self.w_quick, self.intro, self.progress, self.status,
            self.results_note, self.table, self.plots, sizing_mode="stretch_width")

    def __panel__(self):
        return self._layout

    # ---------------------------------------------------------------- messages

    def _act(self, fn):
        """Run a UI action; its error goes to the tab's message line. True when it succeeded."""
        return guarded(fn, self.say, "campaign tab action")

    def say(self, text, kind="danger"):
        """Show one line under the tab's controls ("" hides it)."""
        self.message.param.update(object=text, alert_type=kind, visible=bool(text))

    # ---------------------------------------------------------------- the case

    def show_case(self, case, over=False):
        """Offer the variants of the loaded case's study (method S or G); no study: Run is off, says why.

        ``over``: the campaign has ended (its thread may not have yet).
        """
        if case is None or (self.session.running and not over):
            return
        try:
            study = study_for(case)
        except InputError as e:
            self._no_study = f"Run campaign is off for this case: {e.message}."
            self.intro.object = ""
            self.say(self._no_study, "warning")
            self.w_start.param.update(disabled=True, description=self._no_study)
            return
        if self._no_study:
            self._no_study = ""
            self.say("")
        self.w_start.param.update(disabled=False, description=None)
        if study.method != self._study_method:
            self._study_method = study.method
            self.w_variants.param.update(options=list(study.variants), value=list(study.default_variants))
        self.intro.object = CAMPAIGN_INTRO.get(study.method, "")

    # ---------------------------------------------------------------- running

    def _on_start(self):
        self.say("")
        self.session.start(self.current_case(), self.w_runs.value, list(self.w_variants.value),
                           workers=self.w_workers.value, quick=self.w_quick.value, notify=self._notify)
        self.w_start.disabled = True
        self.w_stop.disabled = False
        self.refresh()
        if self.loop.served and not self._ticking:
            self._ticking = True
            self.loop.later(self._tick, TICK_S)

    def _on_stop(self):
        self.session.stop()
        self.w_stop.disabled = True
        self.refresh()

    def _tick(self):
        # the elapsed time and the estimate move on between finished runs
        if self.session.drain().over:
            self._ticking = False
            return
        self._act(self.refresh)
        self.loop.later(self._tick, TICK_S)

    def _notify(self):
        # from the campaign thread: schedule the page update on the session's loop
        self.loop.schedule(lambda: self._act(self.refresh))

    def _download(self):
        shown = self._shown
        return io.BytesIO(shown.parquet_bytes() if shown is not None and len(shown.rows) else b"")

    def refresh(self):
        """Show the state: progress, the results (this campaign's once it has rows) and its message."""
        st = self.session.drain()
        if st.phase == "idle":
            return
        self.status.object = status_text(st)
        # max first: it sets the bounds of value; -1 animates (the cluster coming up)
        self.progress.max = max(st.total, 1)
        self.progress.param.update(visible=True, value=-1 if st.phase == "starting" else st.done,
                                   bar_color={"failed": "danger", "stopped": "warning", "stopping": "warning",
                                              "finished": "success"}.get(st.phase, "primary"))
        self.results_note.param.update(
            visible=st.results is not None and not st.new and not st.over,
            object="Shown until this campaign's first run finishes: the previous campaign's results.")
        if st.results is not self._shown and st.results is not None:
            self._show_results(st.results)
        if st.phase == "failed":
            self.say(f"The campaign failed: {st.error}")
        if st.over:
            self.w_stop.disabled = True
            self.w_start.disabled = False
            self.show_case(self.current_case(), over=True)      # the case may have changed meanwhile

    def _show_results(self, results):
        """The numbers and one histogram grid per variant; the download gives these rows."""
        df = results.rows
        self._shown = results
        self.w_download.disabled = not len(df)
        if not len(df):
            return
        self.table.object = campaign_table_html(summarise(df), comparison(df))
        self.plots.objects = [
            pn.Column(pn.pane.Markdown(f"#### {v} ({len(d)} runs)"), histogram_grid(d, PANEL_COLORS[i % 10]),
                      sizing_mode="stretch_width")
            for i, (v, d) in enumerate(df.groupby("variant", sort=False))]


def histogram_grid(df, color):
    """One variant's histograms in a grid that wraps with the tab's width (at least one column)."""
    figs = campaign_histogram_figures(df, width=HISTOGRAM_MIN_WIDTH, height=210, color=color, stretch=True)
    # a CSS grid of equal columns, as many as fit (each item is a figure: the
    # FlexBox's wrappers are display: contents)
    grid = (f"div[id^=flexbox] {{ display: grid !important; gap: 6px; "
            f"grid-template-columns: repeat(auto-fill, minmax({HISTOGRAM_MIN_WIDTH}px, 1fr)); }}")
    return pn.FlexBox(*figs, sizing_mode="stretch_width", stylesheets=[grid])
