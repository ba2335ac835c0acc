"""The 3-D view tab: this session's viser scene in an iframe, and its time player.

The tab embeds the process-wide viser server of :mod:`workbench.viz.scene`;
the session draws into its own viser client scene
(:class:`workbench.viz.scene.SessionView`, matched by a token in the iframe's
websocket URL). Its time player moves the attitude and a time cursor in the
Result plots; clicking a Result plot sets the time. While a fit runs the
scene shows the current best candidate.
"""

import html

import numpy as np
import panel as pn
from bokeh.events import Tap
from bokeh.models import Span

from workbench.viz.scene import SessionView, scene_data_from_problem


class View3DTab(pn.viewable.Viewer):
    """The player, the panel-colour choice and the iframe of the session's scene.

    Parameters
    ----------
    guard : callable
        ``guard(fn)`` runs a UI action and shows its error (the page's).
    """

    def __init__(self, guard, **params):
        super().__init__(**params)
        self.guard = guard
        self.view = None          # workbench.viz.scene.SessionView, created when served
        self.times = None         # the time grid of the scene, s
        self.spans = []           # the time cursors in the Result plots
        # the player steps through the model grid (index)
        self.w_time = pn.widgets.Player(start=0, end=1, value=0, interval=300,
                                        loop_policy="loop", show_value=False, width=520, disabled=True)
        self.w_source3d = pn.widgets.RadioButtonGroup(options=["model", "measured"],
                                                      value="model", width=200)
        self.time_info = pn.pane.Markdown("No attitude yet: run a fit.", margin=(0, 10))
        self.view_frame = pn.pane.HTML("<p>The 3-D view starts with the served app.</p>",
                                       sizing_mode="stretch_width", height=620)
        self.w_time.param.watch(lambda e: self.guard(lambda: self.show_time(e.new)), "value")
        self.w_source3d.param.watch(lambda e: self.guard(lambda: self.set_source(e.new)), "value")
        self._layout = pn.Column(
            pn.Row(self.w_time, pn.Column(pn.pane.Markdown("Panel colours:", margin=(0, 5)), self.w_source3d)),
            self.time_info, self.view_frame, sizing_mode="stretch_width")

    def __panel__(self):
        return self._layout

    def start(self, host):
        """This session's scene in the one viser server of the process, and its iframe;
        ``host``: the host name the browser reached the page by. Returns the view."""
        self.view = SessionView()
        url = html.escape(self.view.url(host), quote=True)
        self.view_frame.object = (f'<iframe src="{url}" title="3-D attitude view" '
                                  'style="width:100%;height:600px;border:0"></iframe>')
        return self.view

    def set_data(self, data):
        """Show new scene data (a Result, or SceneData mid-fit) and set up the player."""
        if self.view is not None:
            self.view.set_data(data)
        t = np.asarray(data.t, dtype=float)
        if self.times is None or len(t) != len(self.times):
            self.times = t
            self.w_time.param.update(end=max(len(t) - 1, 1), value=0, disabled=False)
        self.times = t
        self.show_time(self.w_time.value)

    def show_time(self, index):
        """The scene and the time cursors at grid point ``index``."""
        if self.times is None:
            return
        i = int(min(max(index, 0), len(self.times) - 1))
        t = float(self.times[i])
        if self.view is not None:
            self.view.set_time(t)
        for sp in self.spans:
            sp.location = t / 60.0        # the plots' time axis is in minutes
        self.time_info.object = f"t = **{t:.0f} s** ({t / 60:.2f} min) of {self.times[-1]:.0f} s"

    def set_source(self, source):
        if self.view is not None:
            self.view.set_source(source)

    def tap(self, x_min):
        """A click on a plot at ``x_min`` minutes: the nearest grid time."""
        if self.times is not None and x_min is not None:
            self.w_time.value = int(np.argmin(np.abs(self.times - 60.0 * x_min)))

    def set_time_cursor(self, figs):
        """A time cursor in each of ``figs`` (replacing the old ones); a click sets the time."""
        self.spans = []
        for f in figs:
            sp = Span(location=0.0, dimension="height", line_color="#d62728", line_width=2)
            f.add_layout(sp)
            self.spans.append(sp)
            f.on_event(Tap, lambda ev: self.guard(lambda: self.tap(ev.x)))

    def show_live(self, problem, best):
        """The current best candidate's attitude (mid-fit, method S problems)."""
        if self.view is None or problem is None or best is None:
            return
        x = problem.pmap.vector(best)
        q, _ = problem.histories(x[None, :])
        model = problem.grid_currents(x[None, :])[0]
        if self.view.data is None or len(self.view.data.t) != len(problem.arc.t):
            self.set_data(scene_data_from_problem(problem, q[0], model))
        else:
            self.view.set_attitude_history(problem.arc.t, q[0], model)
