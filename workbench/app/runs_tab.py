"""The Runs tab: the session's runs, the comparison of two, saving and loading the session."""

import html
import io
import math
from datetime import UTC, datetime

import numpy as np
import pandas as pd
import panel as pn
from bokeh.plotting import figure

from workbench.app.panes import grid
from workbench.app.run_history import (
    COMPARISON_COLUMNS,
    TABLE_COLUMNS,
    RunHistory,
    comparable,
    compare_parameters,
    residual_series,
)
from workbench.app.session_file import FILENAME
from workbench.core.errors import InputError
from workbench.io.case import dump_case
from workbench.methods import method_of
from workbench.viz.figures import format_number, format_ratio

#: Run A and run B in the overlays (colour-blind-safe blue and orange).
COLORS = ("#0072b2", "#e69f00")

#: Tabulator options of the tab's tables: every row drawn (few rows), not only those
#: its virtual renderer measured as visible: it measures nothing in a hidden tab, so a
#: table filled there could stay blank when the tab was opened.
TABLE_CONFIG = {"renderVertical": "basic"}


def _cell(v, unit=""):
    """A number of the comparison table as text, formatted as in the Result tab (blank when there is none)."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return ""
    return format_number(v, angle=unit == "deg")


def overlay_figures(ra, rb, label_a, label_b, width=420, height=210):
    """One figure per channel with the residuals of two results overlaid.

    Parameters
    ----------
    ra, rb : workbench.app.run_history.Residuals
    label_a, label_b : str
        The legend of each.
    """
    figs = []
    for j, ch in enumerate(ra.channels):
        if ch not in rb.channels:
            continue
        k = rb.channels.index(ch)
        f = figure(width=width, height=height, title=f"{ch}: {ra.title}", x_axis_label="time from start, min",
                   y_axis_label=ra.unit, tools="pan,box_zoom,wheel_zoom,reset,save,hover")
        f.scatter(np.asarray(ra.t_s[j]) / 60.0, ra.values[j], size=4, color=COLORS[0], legend_label=label_a)
        f.scatter(np.asarray(rb.t_s[k]) / 60.0, rb.values[k], size=5, color=COLORS[1], marker="triangle",
                  legend_label=label_b)
        f.legend.location = "top_left"
        f.legend.background_fill_alpha = 0.6
        f.legend.label_text_font_size = "10px"
        # one key is enough: the colours are the same in every figure
        f.legend.visible = not figs
        figs.append(f)
    return figs


class RunsTab(pn.viewable.Viewer):
    """The runs of a session (:class:`~workbench.app.run_history.RunHistory`), two of them
    compared, and the session saved to or loaded from one file.

    Parameters
    ----------
    session : workbench.app.fit_session.FitSession
    on_show : callable, optional
        ``on_show(result, started_utc)``: show a run's result in the Result tab (the page's).
    on_load : callable, optional
        ``on_load(action)``: the page runs ``action()`` (a session load) and
        shows the new state, or the error (default: run it).
    guard : callable, optional
        ``guard(fn)``: run a user action and show its error (default: run it).
    """

    def __init__(self, session, on_show=None, on_load=None, guard=None, **params):
        super().__init__(**params)
        self.session = session
        self.history = RunHistory()
        self.on_show = on_show
        self.on_load = on_load or (lambda action: action())
        self.guard = guard or (lambda fn: fn())
        self.w_save = pn.widgets.FileDownload(callback=lambda: io.StringIO(session.session_file(self.history)),
                                              filename=FILENAME, label="Save session", color="success",
                                              width=160)
        self.w_load = pn.widgets.FileInput(accept=".json", width=300)
        self.load_info = pn.pane.Markdown("**Load session** (a saved `*.wbsession.json`):", margin=(8, 5, 0, 10))
        self.note = pn.pane.Markdown("", sizing_mode="stretch_width", styles={"font-size": "12px"})
        self.runs_table = pn.widgets.Tabulator(pd.DataFrame(columns=TABLE_COLUMNS), disabled=True,
                                               show_index=False, selectable="checkbox-single",
                                               sizing_mode="stretch_width", configuration=TABLE_CONFIG)
        self.w_a = pn.widgets.Select(label="Run A", options={}, width=300)
        self.w_b = pn.widgets.Select(label="Run B", options={}, width=300)
        self.w_show_a = pn.widgets.Button(label="Show A in the Result tab", width=200, disabled=True)
        self.w_show_b = pn.widgets.Button(label="Show B in the Result tab", width=200, disabled=True)
        self.compare_note = pn.pane.Markdown("", sizing_mode="stretch_width")
        self.compare_table = pn.widgets.Tabulator(pd.DataFrame(columns=COMPARISON_COLUMNS), disabled=True,
                                                  show_index=False, selectable=False, sizing_mode="stretch_width",
                                                  configuration=TABLE_CONFIG)
        self.residual_pane = pn.Column(sizing_mode="stretch_width")
        self.w_load.param.watch(self._on_upload, "value")
        self.runs_table.param.watch(self._on_selection, "selection")
        self.w_a.param.watch(lambda e: self.compare(), "value")
        self.w_b.param.watch(lambda e: self.compare(), "value")
        self.w_show_a.on_click(lambda e: self.guard(lambda: self.show_run(self.w_a.value)))
        self.w_show_b.on_click(lambda e: self.guard(lambda: self.show_run(self.w_b.value)))
        self._layout = pn.Column(
            pn.Row(self.w_save, self.load_info, self.w_load),
            pn.pane.Markdown(f"### Runs of this session (the last {self.history.limit} are kept)"),
            pn.pane.Markdown("Tick one or two rows (or pick them below) to compare them.",
                             styles={"font-size": "12px"}),
            self.runs_table, self.note,
            pn.pane.Markdown("### Compare two runs"),
            pn.Row(self.w_a, self.w_b), pn.Row(self.w_show_a, self.w_show_b),
            self.compare_note, self.compare_table, self.residual_pane,
            sizing_mode="stretch_width")
        self.refresh()

    def __panel__(self):
        return self._layout

    # ---------------------------------------------------------------- runs

    def add_run(self, session=None):
        """Keep the run the session just ended (finished, stopped or failed) and
        compare it with the one before."""
        s = session or self.session
        result = s.result if s.status in ("done", "cancelled") else None
        case = s.run_case or s.case
        started = s.started_utc or datetime.now(UTC)
        run = self.history.add(result, started, dump_case(case), error=s.error if result is None else None,
                               case_name=case.name, method=method_of(case).name,
                               telemetry_name=s.telemetry_name, telemetry_bytes=s.telemetry_bytes, case=case,
                               **s.run_log(case))
        self.refresh(a=self.history.runs[-2].number if len(self.history) > 1 else run.number, b=run.number)
        return run

    def set_runs(self, runs):
        """Replace the history by ``runs`` (oldest first; a loaded session's)."""
        self.history.clear()
        for r in runs:
            self.history.append(r)
        n = [r.number for r in self.history]
        self.refresh(a=n[-2] if len(n) > 1 else (n[-1] if n else None), b=n[-1] if n else None)

    def refresh(self, a=None, b=None):
        """The table and the pickers from the history; ``a``, ``b``: the runs to compare."""
        frame = self.history.frame()
        frame["J"] = [_cell(v) for v in frame["J"]]
        frame["p (noise floor)"] = ["" if not math.isfinite(v) else f"{v:.2g}" for v in frame["p (noise floor)"]]
        frame["wall s"] = ["" if not math.isfinite(v) else f"{v:.1f}" for v in frame["wall s"]]
        self.runs_table.value = frame
        opts = {r.label: r.number for r in self.history}
        a = a if a in opts.values() else self.w_a.value if self.w_a.value in opts.values() else None
        b = b if b in opts.values() else self.w_b.value if self.w_b.value in opts.values() else None
        with pn.io.hold():
            self.w_a.options, self.w_b.options = opts, opts
            self.w_a.value, self.w_b.value = a, b
        self.note.object = html.escape(self.history.note)
        self.compare()

    def _on_selection(self, event):
        rows = sorted(event.new)[:2]
        numbers = [int(self.runs_table.value.iloc[i]["run"]) for i in rows if i < len(self.runs_table.value)]
        if numbers:
            with pn.io.hold():
                self.w_a.value = numbers[0]
                if len(numbers) > 1:
                    self.w_b.value = numbers[1]

    # ---------------------------------------------------------------- comparison

    def _run(self, number):
        try:
            return self.history.get(number) if number is not None else None
        except KeyError:
            return None

    def compare(self):
        """Compare runs A and B: parameters side by side, residuals overlaid."""
        a, b = self._run(self.w_a.value), self._run(self.w_b.value)
        self.w_show_a.disabled = a is None or not a.has_plots
        self.w_show_b.disabled = b is None or not b.has_plots
        if a is None or b is None:
            self.compare_note.object = ("No runs yet: each run of this session is listed here when it ends."
                                        if not len(self.history) else "Pick run A and run B.")
            self.compare_table.value = pd.DataFrame(columns=COMPARISON_COLUMNS)
            self.residual_pane.objects = []
            return
        table = compare_parameters(a, b)
        shown = table.copy()
        for c in COMPARISON_COLUMNS[2:-1]:
            shown[c] = [_cell(v, u) for v, u in zip(table[c], table["unit"], strict=True)]
        shown[COMPARISON_COLUMNS[-1]] = [format_ratio(v) for v in table[COMPARISON_COLUMNS[-1]]]
        self.compare_table.value = shown
        same, why = comparable(a, b)
        head = (f"**A** = {html.escape(a.label)}; **B** = {html.escape(b.label)}. Estimates and 1-sigma in the "
                "case file's units; *(B - A) / sigma*: the difference in units of the combined sigma "
                "sqrt(sigma_A² + sigma_B²).")
        if a.number == b.number:
            why, same = "Run A and run B are the same run.", False
        self.compare_note.object = head + (f"\n\n*{html.escape(why)}*" if why else "")
        if not same:
            self.residual_pane.objects = []
            return
        ra, rb = residual_series(a.result), residual_series(b.result)
        figs = overlay_figures(ra, rb, f"A (#{a.number})", f"B (#{b.number})")
        self.residual_pane.objects = [pn.pane.Markdown(f"### Residuals, {html.escape(ra.title)}: A and B"),
                                      grid(figs)]

    def show_run(self, number):
        """Show run ``number`` in the Result tab (its result becomes the session's)."""
        run = self._run(number)
        if run is None:
            raise InputError("pick a run first", "Runs tab")
        if not run.has_plots:
            raise InputError(f"run #{run.number} has no plots to show (it {run.plots_note()}): run it again",
                             "Runs tab")
        self.session.show_run(run.result, run.case, run.started_utc)
        if self.on_show is not None:
            self.on_show(run.result, run.started_utc)

    # ---------------------------------------------------------------- loading

    def _on_upload(self, event):
        if event.new is None:
            return
        name = self.w_load.filename or FILENAME
        self.on_load(lambda: self.load(event.new, name))

    def load(self, data, filename=FILENAME, uploaded=True):
        """Load a session file: the session's case and telemetry, and its runs here
        (``uploaded=False``: the server's own file, see ``FitSession.load_session_file``)."""
        runs = self.session.load_session_file(data, filename, uploaded=uploaded)
        self.set_runs(runs)
