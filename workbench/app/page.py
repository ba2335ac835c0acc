"""The page of one browser session: the sidebar cards and the tabs, wired.

:class:`ReconApp` (a Panel ``Viewer``) owns one
:class:`~workbench.app.fit_session.FitSession` and the components of the
page, and connects them through their public methods: a load action or a
settings edit goes to the session, the session's state to the cards and
tabs. The worker's progress is applied to the page on the session's event
loop (:class:`~workbench.app.session_loop.SessionLoop`): Bokeh models are
never touched from the worker thread.
"""

import html
import logging
import threading
import time
import traceback
from pathlib import Path

import panel as pn

from workbench.app.accessibility import Accessibility
from workbench.app.campaign_tab import CampaignTab
from workbench.app.case_card import CaseCard
from workbench.app.config import DATA, DEFAULT_CASE, FLUSH_INTERVAL_S, TUMBLER_DE_KEYS, bundled_cases
from workbench.app.data_tab import DataTab
from workbench.app.fit_session import FitSession
from workbench.app.fit_tab import LiveFitTab, set_progress
from workbench.app.help_tab import HelpTab
from workbench.app.problems import ProblemsBox, guarded
from workbench.app.result_tab import ResultTab
from workbench.app.runs_tab import RunsTab
from workbench.app.serving import (
    app_logger,
    memory_figures,
    register_session,
    release_memory,
    warn_if_allocator_untuned,
)
from workbench.app.session_loop import SessionLoop
from workbench.app.settings import FitSettings
from workbench.app.settings_cards import FitSettingsCard, ModelCard, PanelsCard, ParametersCard
from workbench.app.theme import ThemeSwitch, take_parked
from workbench.app.validation import check_settings
from workbench.app.view3d_tab import View3DTab
from workbench.core.errors import InputError
from workbench.core.parameters import PARAMETERS, TUMBLER_PARAMETERS
from workbench.io.case import dump_case

log = app_logger()      # WORKBENCH_LOG_LEVEL=info: session counts and memory on stderr

TITLE = "Attitude reconstruction workbench"

#: What the free-tumbler model takes from the sidebar (shown with such a case).
TUMBLER_NOTE = ("**Free-tumbler model** (`frame = \"inertial-sun\"`): the Sun fixed in inertial space, "
                "torque-free motion, psi fixed at 0; the arc is the case's `[telemetry].window_s`. Of the fit "
                "settings only population, max generations, patience, restarts and seed apply (to each "
                "continuation stage); albedo model *none* switches the albedo term off; the orbit, shadow, "
                "torques and arc settings are not used.")

#: The widgets of the cards and tabs a test or script reaches through the page, by component.
WIDGETS = {
    "case_card": ("w_case", "w_telemetry", "w_log", "w_method", "telemetry_info", "w_toml_file", "w_toml_text",
                  "w_toml_apply", "w_tle_text", "w_tle_apply"),
    "params_card": ("w_params",),
    "de_card": ("w_population", "w_max_gen", "w_min_gen", "w_patience", "w_F", "w_cr", "w_tol", "w_restarts",
                "w_seed", "w_strategy", "w_start", "w_polish"),
    "model_card": ("w_albedo", "w_profile", "w_shadow", "w_torques", "w_duration", "w_step", "w_gap"),
    "panels_card": ("w_panels",),
    "fit_tab": ("progress", "bar", "conv_source", "conv_fig", "best_table", "live_pane"),
    "data_tab": ("data_info", "data_table", "log_table", "data_plots"),
    "result_tab": ("result_pane", "w_dl_json", "w_dl_csv", "w_dl_aem", "w_dl_toml"),
    "view3d": ("w_time", "w_source3d", "time_info", "view_frame"),
}


#: Each tab as tall as its own content. Bokeh stacks every tab in one grid
#: cell and hides the inactive ones with ``visibility: hidden``, so the cell
#: would be as tall as the tallest tab: the hidden ones are taken out of the
#: flow instead (kept at their own size, so a plot or the 3-D view need no new
#: layout when shown) and clipped at the tabs' edges (also Bokeh's empty
#: renderer boxes, which reach some 40-70 px past a plot's right edge and
#: would make the main area scroll sideways).
TABS_CSS = """
:host { position: relative; overflow: clip; }
:host > [style*="visibility: hidden"] { position: absolute; top: 0; left: 0; right: 0; }
"""


class ReconApp(pn.viewable.Viewer):
    """The app of one browser session (build one per session)."""

    def __init__(self, case_name=DEFAULT_CASE, data_dir=DATA, **params):
        super().__init__(**params)
        self.session = FitSession()
        self.data_dir = Path(data_dir)
        self.loop = SessionLoop.of_current_session()
        self._flush_scheduled = False
        self._last_flush = 0.0
        self._flush_lock = threading.Lock()
        self._running = False      # a fit of this page runs (its worker may still be ending)
        self.settings = FitSettings(on_edit=self._on_settings_edit)
        self._build_components()
        self._build_layout()
        if case_name in bundled_cases(self.data_dir):
            self.guard(lambda: self._load(lambda: self.session.load_bundled(case_name, self.data_dir)))
            self.w_case.value = case_name
        if self.loop.served:
            fit, campaign = self.session, self.campaign.session
            # stop a running fit or campaign, then give its memory back
            pn.state.on_session_destroyed(lambda ctx: (fit.stop(), campaign.stop(), release_memory()))
            self.guard(self._start_view3d)
            self._restore_parked()

    # ---------------------------------------------------------------- parts

    def _build_components(self):
        s = self.settings
        self.case_card = CaseCard(self.session, list(bundled_cases(self.data_dir)), self._on_load, self.data_dir)
        self.params_card = ParametersCard(s.bounds)
        self.de_card = FitSettingsCard(s.de)
        self.model_card = ModelCard(s.model, s.arc)
        self.panels_card = PanelsCard(s.panels)
        self.fit_tab = LiveFitTab()
        self.data_tab = DataTab()
        self.result_tab = ResultTab(self.session)
        self.view3d = View3DTab(self.guard)
        self.campaign = CampaignTab(lambda: self.session.case, self.loop)
        self.runs_tab = RunsTab(self.session, on_show=self._show_result_tab, on_load=self._on_load, guard=self.guard)
        self.help_tab = HelpTab()
        for part, names in WIDGETS.items():
            for name in names:
                setattr(self, name, getattr(getattr(self, part), name))
        # no tooltips: the Run button's would cover the Stop button beside it
        self.w_run = pn.widgets.Button(label="▶ Run fit", color="primary", width=170, height=42)
        self.w_stop = pn.widgets.Button(label="■ Stop", color="danger", width=170, height=42, disabled=True)
        # the run's progress under the buttons (the Fit tab has the details)
        self.run_bar = pn.indicators.Progress(value=-1, max=100, visible=False, sizing_mode="stretch_width",
                                              height=10, margin=(0, 10), bar_color="primary")
        # at the click, in the browser, before the server has seen it: Run disabled (no double
        # start) and the bar shown, whatever the server's load
        self.w_run.js_on_click(args={"bar": self.run_bar},
                               code="source.disabled = true; bar.visible = true; bar.active = true")
        self.run_reason = pn.pane.Markdown("", sizing_mode="stretch_width", margin=(0, 10),
                                           styles={"font-size": "12px"})
        self.status = pn.pane.Markdown("", sizing_mode="stretch_width", margin=(0, 10))
        self.frame_note = pn.pane.Alert(TUMBLER_NOTE, alert_type="info", visible=False,
                                        sizing_mode="stretch_width", styles={"font-size": "12px"})
        self.problems = ProblemsBox()
        self.alert = self.problems.alert
        self.w_run.on_click(lambda e: self.guard(self._on_run))
        self.w_stop.on_click(lambda e: self._on_stop())
        self.a11y = Accessibility()
        self.theme_switch = ThemeSwitch(self.session_snapshot, self.show_error)
        self._inputs = [w for card in (self.de_card, self.model_card, self.case_card, self.params_card,
                                       self.panels_card) for w in card.inputs()]

    def _build_layout(self):
        self.sidebar = pn.Column(
            pn.Row(self.w_run, self.w_stop), self.run_bar, self.run_reason, self.problems, self.status, self.frame_note,
            self.case_card, self.params_card, self.de_card, self.model_card, self.panels_card, self.a11y,
            sizing_mode="stretch_width")
        self.tabs = pn.Tabs(("Data", self.data_tab), ("Fit (live)", self.fit_tab), ("Result", self.result_tab),
                            ("3-D view", self.view3d), ("Campaign", self.campaign), ("Runs", self.runs_tab),
                            ("Help", self.help_tab), dynamic=False,
                            sizing_mode="stretch_width", stylesheets=[TABS_CSS])
        # scrolls itself, so a tab switch can also scroll back to the top
        self.main = pn.Column(self.tabs, sizing_mode="stretch_both", scroll=True)

    def template(self):
        return pn.template.FastListTemplate(
            title=TITLE, sidebar=[self.sidebar], main=[self.main], header=[self.theme_switch],
            # our switch replaces the template's: it keeps the session over the reload a theme needs
            sidebar_width=430, accent="#1f5f99", header_background="#1f5f99", theme_toggle=False)

    def session_snapshot(self):
        """The session file of this page (carried over a theme switch), or None."""
        if self.session.running or self.campaign.session.running:
            # the reload would end the job
            raise InputError("a fit or a campaign is running: stop it before switching the theme", "theme")
        if self.session.case is None:
            return None
        return self.session.session_file(self.runs_tab.history)

    def _restore_parked(self):
        """After a theme switch: take back the session the old page parked (``?restore=TOKEN``)."""
        token = pn.state.session_args.get("restore", [b""])[0].decode("utf-8", "replace")
        data = take_parked(token) if token else None
        if data is not None:
            self._on_load(lambda: self.runs_tab.load(data, "the session before the theme switch", uploaded=False))

    def __panel__(self):
        return pn.Row(pn.Column(self.sidebar, width=430), self.main)

    @property
    def n_stream_updates(self):
        """How many times the convergence plot was streamed to in this run."""
        return self.fit_tab.n_stream_updates

    # ---------------------------------------------------------------- errors

    def guard(self, fn):
        """Run a UI action; show an input error instead of raising. True when it succeeded."""
        return guarded(fn, self.show_error)

    def show_error(self, text):
        self.problems.show_error(text)

    def _clear_error(self):
        self.problems.clear_error()

    # ---------------------------------------------------------------- the form

    def check_form(self):
        """Check every field of the form, mark the bad ones; True when none is an error."""
        s = self.session
        if s.base_case is None:
            return True
        method = s.method(s.base_case)
        numbers, labels = self.settings.numbers(), self.settings.labels()
        keep = [k for k in numbers if (k.startswith("de.") and (method.name != "tumbler" or k[3:] in
                                                                 TUMBLER_DE_KEYS))
                or (k.startswith("arc.") and k[4:] in method.reads)]
        specs = TUMBLER_PARAMETERS if method.name == "tumbler" else PARAMETERS
        problems = check_settings({k: numbers[k] for k in keep}, labels, self.settings.bounds.table, specs,
                                  self.settings.panels.table if "panels" in method.reads else None,
                                  uses_imax="imax" in method.reads)
        for card in (self.de_card, self.model_card, self.params_card, self.panels_card):
            card.mark(problems)
        self.problems.show_form(problems)
        self._update_run()
        return not self.problems.errors

    def _field_message(self, e):
        """An InputError of the settings with the key named by its label in the form."""
        where = str(e.where or "").removeprefix("key ")
        label = self._key_labels().get(where)
        if label is None and where.startswith("[parameters]."):
            label = f"Parameters: {where.split('.', 1)[1]}"
        if label is None and where.startswith("[spacecraft]"):
            label = "Panels"
        return f"{label}: {e.message}" if label else str(e)

    def _key_labels(self):
        labels = self.settings.labels()
        out = {f"[de].{k[3:]}": v for k, v in labels.items() if k.startswith("de.")}
        out.update({"[case].duration_s": labels["arc.duration_s"], "[case].step_s": labels["arc.step_s"],
                    "[telemetry].max_gap_s": labels["arc.max_gap_s"]})
        return out

    def _update_run(self):
        """Run enabled only when a fit can start, with the reason when not."""
        s = self.session
        reason = ""
        if self._running:
            reason = ""
        elif s.base_case is None:
            reason = "load a case"
        elif s.telemetry is None:
            reason = f"no telemetry loaded (upload {s.missing()} under *1 · Load*)"
        elif self.problems.errors:
            n = len(self.problems.errors)
            reason = f"{n} setting{'s' if n > 1 else ''} to fix (listed below, marked in red)"
        elif not s.free_names():
            reason = "every parameter is fixed: tick *fit?* for at least one"
        self.w_run.disabled = self._running or bool(reason)
        self.run_reason.object = f"Run is disabled: {reason}." if reason else ""

    # ---------------------------------------------------------------- loading and editing

    def _on_load(self, action):
        self.guard(lambda: self._load(action))

    def _load(self, action):
        """A load action, then show the session's state in every card and the Data tab."""
        try:
            action()
        except Exception:
            # the cards must show the session's state even after an error (a
            # half-done method switch), or a later edit writes stale values back
            self._show_session()
            raise
        self._clear_error()
        self._show_session()

    def _show_session(self):
        s = self.session
        method = s.method()
        self.settings.show(s)
        self.case_card.show(s)
        for card in (self.de_card, self.model_card, self.panels_card):
            card.show_method(method)
        self.frame_note.visible = method.name == "tumbler"
        self.campaign.show_case(s.case)
        self.data_tab.show(s)
        if s.result is None:
            # new inputs: no result of them yet (earlier runs stay in the run history)
            why = f"No result for case {s.case.name} yet: press Run fit."
            self.result_tab.clear(why)
            self.view3d.clear(why)
        self.check_form()
        self.set_status()

    def _on_settings_edit(self, changed):
        """A setting changed in the sidebar: apply them all to the session."""
        if self.session.base_case is None:
            return False
        if not self.check_form():
            return False        # nothing applied until every field is valid
        if changed:
            try:
                self.session.apply(**self.settings.values())
            except InputError as e:
                self.show_error(self._field_message(e))
                self._update_run()
                return False
        self._clear_error()
        if changed and self.session.result is not None:
            self.result_tab.mark_stale(f"the settings changed after this run of {self.session.run_case.name}")
        self.set_status()
        return True

    def set_status(self):
        """The sidebar's status line: the loaded inputs, and the last run of them (never another case's)."""
        s = self.session
        name = s.case.name if s.case else "no case"
        if s.status == "running":
            text = (f"**Fitting** {html.escape(s.run_case.name)} (started {s.started_utc:%H:%M:%S} UTC) ... "
                    "press Stop to end it with the best so far.")
        elif s.telemetry is None:
            text = (f"Case **{html.escape(name)}** loaded; **no telemetry**: upload {html.escape(s.missing())} "
                    "under *1 · Load*.")
        else:
            text = (f"Case **{html.escape(name)}**, telemetry **{html.escape(s.telemetry_names())}** "
                    f"({s.telemetry_size()}), {len(s.free_names())} free parameters.")
            r = s.result
            if s.status in ("done", "cancelled") and r is not None:
                word = "Stopped" if s.status == "cancelled" else "Finished"
                stale = " The settings changed since: run again for a result of them." \
                    if s.case is not s.run_case else ""
                when = f" (started {s.started_utc:%H:%M:%S} UTC)" if s.started_utc else ""
                text += (f" Last run{when}: **{word}** in {r.wall_s:.1f} s, "
                         f"see the **Result** tab.{stale}")
            elif s.status == "error":
                text += " The last run failed (the message is above)."
        self.status.object = text
        self.case_card.show_telemetry(s)
        self._update_run()

    # ---------------------------------------------------------------- running

    def _on_run(self):
        if self.session.running:
            return              # a second click that reached the server before the button was disabled
        self._clear_error()
        try:
            if not self.check_form():
                return
            self.session.apply(**self.settings.values())
            self.settings.mark_applied()
            # Bokeh models are only changed on the session's loop (document locked)
            self.fit_tab.begin(self.loop)
            self.session.start(notify=self._notify)
        finally:
            # the browser disabled Run and showed the bar at the click: undo both unless running
            self._update_run()
            if not self.session.running:
                self.run_bar.param.trigger("visible")
        s = self.session
        de = s.de_settings(s.run_case)
        # the published strategy is one DE run; the robust one, restarts of it
        runs = 1 if de.get("strategy") == "published" else de["restarts"]
        self.fit_tab.started(s.per_stage_progress, s.method(s.run_case), de["max_generations"], runs)
        self._set_running(True)
        self.set_status()
        self._show_tab(1)

    def _on_stop(self):
        self.session.stop()
        self.w_stop.disabled = True
        self.fit_tab.stopping()

    def _show_tab(self, index):
        self.tabs.active = index
        # a changed value is needed for the page to scroll (it keeps no record of the user's scrolling)
        self.main.scroll_position = 1
        self.main.scroll_position = 0

    def _set_running(self, running):
        """Run/Stop buttons; the inputs are locked while a fit runs."""
        self._running = running
        self.run_bar.value = -1
        self.run_bar.visible = running
        self.w_stop.disabled = not running
        for w in self._inputs:
            w.disabled = running
        self._update_run()

    def _notify(self):
        """Called from the worker thread: schedule a page update, nothing else."""
        with self._flush_lock:
            if self._flush_scheduled:
                return
            self._flush_scheduled = True
        self.loop.schedule(self._flush)

    def _flush(self):
        """Apply the worker's progress to the page (runs on the session's loop)."""
        now = time.monotonic()
        wait = FLUSH_INTERVAL_S - (now - self._last_flush)
        if wait > 0 and self.loop.served:
            self.loop.later(self._flush, wait)
            return
        with self._flush_lock:
            self._flush_scheduled = False
        self._last_flush = now
        snap = self.session.drain()
        try:
            self._apply_snapshot(snap)
        except Exception as e:  # noqa: BLE001 - a display problem must not end the session
            log.error("page update failed:\n%s", traceback.format_exc())
            self.show_error(f"display error: {type(e).__name__}: {e}")
            if snap.finished:
                self._set_running(False)

    def _apply_snapshot(self, snap):
        s = self.session
        self.fit_tab.show_progress(snap, s.per_stage_progress, s.free_names(s.run_case))
        bar = self.fit_tab.bar
        set_progress(self.run_bar, bar.value, bar.max)
        self.run_bar.bar_color = bar.bar_color
        if snap.model is not None and snap.progress is not None:
            try:
                self._live_view3d(snap.progress.best)
            except Exception:  # noqa: BLE001 - the 3-D view is optional
                log.exception("live 3-D update failed")
        if snap.finished:
            self._finish(snap)

    def _live_view3d(self, best):
        """The current best candidate's attitude in the 3-D view (mid-fit)."""
        self.view3d.show_live(self.fit_tab.live_problem, best)

    def _finish(self, snap):
        self._set_running(False)
        if snap.status == "error":
            self.fit_tab.failed("the message is under the Run button")
            self.show_error(snap.error)
        else:
            r = snap.result
            self.fit_tab.finished(r, self.session.stop_latency_s)
            # the (large) result goes out in a later message, so this text shows at once;
            # not if the inputs changed meanwhile (the run is in the history)
            self.loop.schedule(lambda: self.session.result is r and self.guard(lambda: self._show_result_tab(r)))
        self.set_status()
        self.guard(lambda: self.runs_tab.add_run(self.session))

    def _show_result_tab(self, r, started_utc=None):
        """Result ``r`` in the Result tab and the 3-D view; ``started_utc``: its run's start
        (default: the session's last run). A result of other settings than those shown is
        marked so."""
        s = self.session
        self.result_tab.show(r, with_time=lambda figs: self._time_figures(figs, r),
                             started_utc=started_utc or s.started_utc)
        if s.run_case is not s.case and dump_case(s.run_case) != dump_case(s.case):
            self.result_tab.mark_stale(f"it is a run of {s.run_case.name} with other settings than those shown")
        self.set_status()
        self._show_tab(2)

    def _time_figures(self, figs, r):
        """The Result plots that get a time cursor; the 3-D view shows ``r``."""
        self.view3d.set_time_cursor(figs)
        try:
            # a result that is not drawn from an orbit arc gives its own scene
            self.view3d.set_data(r)
        except Exception:  # noqa: BLE001 - the 3-D view is optional
            log.exception("3-D view update failed")

    # ---------------------------------------------------------------- 3-D view

    def _start_view3d(self):
        view = self.view3d.start(self.loop.request_host())
        pn.state.on_session_destroyed(lambda ctx: view.close())


def build_page():
    """The page of one session (called by ``panel serve`` per session)."""
    pn.extension("tabulator")
    release_memory()        # what closed sessions left behind
    warn_if_allocator_untuned(log)
    app = ReconApp()
    n = register_session(app)
    if log.isEnabledFor(logging.INFO):
        mem = memory_figures()
        log.info("new session: %d app sessions alive; memory: RSS %.1f MB, malloc used %.1f MB, "
                 "malloc free %.1f MB, Python blocks %d, traced %.2f MB", n, mem["rss_mb"],
                 mem["malloc_used_mb"], mem["malloc_free_mb"], mem["python_blocks"], mem["traced_mb"])
    return app.template()


#: The browser tab's title of the served page.
TITLE = "Attitude reconstruction workbench"


def serve_page():
    """Make this session's page servable; the body of a served script.

    ``panel serve`` runs a served script once per browser session, so both
    ``apps/recon.py`` (a source checkout) and the packaged
    ``workbench/app/recon.py`` (what ``workbench serve`` runs, in a checkout
    or an installed wheel) call this under ``if pn.state.served:`` (which
    must stand in the script itself: it looks at its caller's module).
    """
    build_page().servable(title=TITLE)
