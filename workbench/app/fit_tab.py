"""The Fit (live) tab: progress bar and line, convergence plot, current best and live model."""

import html

import panel as pn
from bokeh.models import ColumnDataSource

from workbench.app.panes import best_html
from workbench.methods.joint import currents_part
from workbench.viz.figures import (
    CONVERGENCE_TITLES,
    convergence_figure,
    live_fit_data,
    live_fit_figure,
    sun_vector_data,
    sun_vector_figures,
)

#: How a unit of J is written on the page.
UNIT_TEXT = {"A^2": "A²"}


def set_progress(bar, value, maximum):
    """Set a progress bar's value (-1: no count) and maximum.

    ``Progress.value`` is checked against the maximum it has when it is set,
    so a larger maximum goes first and a smaller one last.
    """
    if maximum >= bar.max:
        bar.max = maximum
        bar.value = value
    else:
        bar.value = min(value, maximum)
        bar.max = maximum


def time_left_s(generation, total_generations, elapsed_s):
    """The longest the DE can still take, s: the generations left at the pace so far.

    ``generation`` counts over the restarts (as :class:`~workbench.fit.progress.Progress`
    does), ``total_generations`` is their limit (restarts x max generations).
    The stop rule usually ends a run earlier, so this is an upper estimate;
    None before the first generation.
    """
    if generation <= 0 or elapsed_s <= 0:
        return None
    return max(total_generations - generation, 0) * elapsed_s / generation


class LiveFitTab(pn.viewable.Viewer):
    """What a running fit shows: the page applies each drained
    :class:`~workbench.app.fit_session.Snapshot` with :meth:`show_progress`."""

    def __init__(self, **params):
        super().__init__(**params)
        self.progress = pn.pane.Markdown("Press **▶ Run fit** in the sidebar to start.",
                                         sizing_mode="stretch_width", styles={"font-size": "15px"})
        # indeterminate (value -1) while the arc is prepared, then generations of the limit
        self.bar = pn.indicators.Progress(value=0, max=1, visible=False, sizing_mode="stretch_width",
                                          height=14, bar_color="primary", margin=(0, 10))
        self.J_unit = "A^2"
        # named so a browser test can read its length (Bokeh.documents[0].get_model_by_name)
        self.conv_source = ColumnDataSource({"generation": [], "J": []}, name="wb-convergence")
        self.best_table = pn.pane.HTML("", sizing_mode="stretch_width")
        self.live_pane = pn.Column(sizing_mode="stretch_width")
        self.n_stream_updates = 0
        self.live_problem = None   # the running fit's problem (methods S and S+G: drawn live)
        self._live_source = None
        self._sun_sources = None
        self.sun_heading = pn.pane.Markdown(
            "#### Sun direction in body axes: the lit panels' estimates vs the current best", visible=False)
        self.sun_pane = pn.Column(sizing_mode="stretch_width")
        self._reset_pending = False
        conv = convergence_figure(source=self.conv_source, width=750, height=250)
        conv.sizing_mode = "stretch_width"
        self.conv_fig = conv
        self.live_heading = pn.pane.Markdown("#### Model (current best) vs measured", visible=False)
        self._layout = pn.Column(
            self.bar, self.progress, pn.pane.Bokeh(conv, sizing_mode="stretch_width"),
            pn.Row(pn.Column(pn.pane.Markdown("#### Current best parameters"), self.best_table, width=230),
                   pn.Column(self.live_heading, self.live_pane, sizing_mode="stretch_width"),
                   sizing_mode="stretch_width"),
            self.sun_heading, self.sun_pane,
            sizing_mode="stretch_width")

    def __panel__(self):
        return self._layout

    def begin(self, loop):
        """A new run: clear the tab (the plot's data on the session's ``loop``)."""
        self._reset_pending = True
        loop.schedule(self._reset_convergence)
        self.n_stream_updates = 0
        self.best_table.object = ""
        self.live_pane.objects = []
        self.live_heading.visible = False
        self._live_source = None
        self.live_problem = None
        self.sun_pane.objects = []
        self.sun_heading.visible = False
        self._sun_sources = None

    def started(self, per_stage, method, max_generations, runs):
        """The run is on; ``per_stage``: one convergence point per continuation stage.

        ``method`` (the registry's entry) gives the unit of J; the bar counts
        generations of ``runs`` DE runs of ``max_generations``.
        """
        self.J_unit = method.J_unit
        unit = UNIT_TEXT.get(self.J_unit, self.J_unit)
        self.conv_fig.title.text, self.conv_fig.xaxis.axis_label = CONVERGENCE_TITLES[bool(per_stage)]
        self.conv_fig.yaxis.axis_label = f"J, {unit}" if unit else "J"
        self._limit = max(int(max_generations), 1) * max(int(runs), 1)
        set_progress(self.bar, -1, self._limit)
        self.bar.param.update(visible=True, bar_color="primary")
        self.progress.object = (f"**Preparing the data** for method {method.letter} ({html.escape(method.label)}) "
                                "... the first generation follows.")

    def _reset_convergence(self):
        if self._reset_pending:
            self.conv_source.data = {"generation": [], "J": []}
            self._reset_pending = False

    def show_progress(self, snap, per_stage, free_names):
        """Apply one snapshot: the problem, the streamed J, the live model and the status line."""
        self._reset_convergence()
        if snap.problem is not None:
            self.live_problem = snap.problem
            if currents_part(snap.problem) is not None and snap.problem.case.de.start == "sun-vector":
                self.progress.object = ("**Sun-vector start** ... the Sun directions of the lit panels are "
                                        "fitted first; differential evolution only if that misses the noise floor.")
            else:
                self.progress.object = "**Differential evolution starting** ... the first generation follows."
        # method S+G: its currents are drawn (its solar part)
        pr = currents_part(self.live_problem)
        if snap.model is not None and self._live_source is None and pr is not None:
            fig, self._live_source = live_fit_figure(pr.samples.t, pr.y_raw, pr.case.panel_columns,
                                                     pr.arc.t, snap.model, imax_a=pr.case.imax_a,
                                                     width=520, height=330)
            self.live_pane.objects = [pn.pane.Bokeh(fig)]
            self.live_heading.visible = True
        if snap.history:
            g, J = zip(*snap.history, strict=True)
            self.conv_source.stream({"generation": list(g), "J": list(J)})
            self.n_stream_updates += 1
        if snap.model is not None and self._live_source is not None:
            self._live_source.data = live_fit_data(pr.arc.t, snap.model)
        if snap.sun is not None:
            self._show_sun(snap.sun)
        p = snap.progress
        if p is not None:
            stage = {"de": "differential evolution"}.get(p.stage, p.stage)
            if p.fallback:
                stage += " (the Sun-vector start missed the noise floor)"
            # a stage before any DE generation (the Sun-vector start) has no generation to count
            step = f"generation **{p.generation}** · " if p.stage == "de" or p.generation or per_stage else ""
            unit = UNIT_TEXT.get(self.J_unit, self.J_unit)
            J = f"best J = **{p.best_J:.5g}{' ' + unit if unit else ''}**"
            left = ""
            if per_stage:
                step, stage = f"stage **{p.generation}** · ", f"arc continuation, {stage}"
                self.bar.value = -1
            elif p.stage == "de":
                t_left = time_left_s(p.generation, self._limit, p.elapsed_s)
                if t_left is not None:
                    left = f" · at most **{t_left:.0f} s** left"
                set_progress(self.bar, min(p.generation, self._limit), self._limit)
            else:
                self.bar.value = -1       # polishing: no count to show
            self.progress.object = (
                f"**Run {p.restart + 1}** · {step}{J} · "
                f"**{p.evals_per_s:,.0f}** evaluations/s · elapsed **{p.elapsed_s:.1f} s**{left} · {stage}")
            self.best_table.object = best_html(p.best, free_names)

    def _show_sun(self, comparison):
        """Method S: the Sun directions of the data against the current best's (drawn once, then redrawn)."""
        if self._sun_sources is None:
            fc, fa, self._sun_sources = sun_vector_figures(comparison, width=750, height=200)
            fc.name = "wb-live-sun-vector"
            self.sun_pane.objects = [pn.pane.Bokeh(fc), pn.pane.Bokeh(fa)]
            self.sun_heading.visible = True
            return
        for name, data in sun_vector_data(comparison).items():
            self._sun_sources[name].data = data

    def stopping(self):
        self.bar.value = -1
        self.progress.object = "Stopping: finishing with the best solution so far ..."

    def failed(self, error):
        self.bar.param.update(value=0, visible=False)
        self.progress.object = f"**The run failed**: {html.escape(error)}"

    def finished(self, r, stop_latency_s):
        """The run's end in the status line (the result itself goes to the Result tab)."""
        set_progress(self.bar, self.bar.max, self.bar.max)
        self.bar.bar_color = "warning" if r.cancelled else "success"
        stop = ""
        if r.cancelled and stop_latency_s is not None:
            stop = f" (ended {stop_latency_s:.2f} s after Stop)"
        path = {"sun-vector": " (the Sun-vector start: no DE needed)",
                "sun-vector, arc continuation": " (the Sun-vector start and the arc continuation: no DE needed)",
                }.get(getattr(r, "search_path", ""), "")
        self.progress.object = (f"**{'Stopped' if r.cancelled else 'Finished'}** after {r.generations} "
                                f"generations{path}, {r.evaluations:,} evaluations, {r.wall_s:.1f} s{stop}: "
                                f"{html.escape(r.message)}. See the **Result** tab.")
