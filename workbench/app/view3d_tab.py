"""The 3-D view tab: this session's viser scene in an iframe, its player and its legend.

The tab embeds the process-wide viser server of :mod:`workbench.viz.scene`;
the session draws into its own viser client scene
(:class:`workbench.viz.scene.SessionView`, matched by a token in the iframe's
websocket URL). Its player (play / pause, step back / forward, a time slider
and a speed) moves the attitude and a time cursor in the Result plots;
clicking a Result plot sets the time. Beside the scene: camera presets, the
panel-colour choice and a legend of what the scene draws, in the scene's own
colours (:func:`workbench.viz.scene.legend_entries`). While a fit runs the
scene shows the current best candidate.
"""

import html

import numpy as np
import panel as pn
from bokeh.events import Tap
from bokeh.models import Span

from workbench.methods.joint import currents_part
from workbench.viz.scene import (
    CAMERA_PRESETS,
    FRAME_CAPTIONS,
    ORBITAL_PRESETS,
    SceneData,
    SessionView,
    has_panel_currents,
    legend_entries,
    scene_data_from_problem,
)

#: the player's speeds: grid points advanced per tick of :data:`PLAY_PERIOD_MS`
SPEEDS = {"1×": 1, "2×": 2, "5×": 5, "10×": 10}
PLAY_PERIOD_MS = 250
PLAY_LABEL, PAUSE_LABEL = "▶ Play", "‖ Pause"
NO_SCENE = "No attitude yet: run a fit."
#: the panel-colour choice: the active button solid, the other outlined
#: (!important: the design's own button rules are more specific)
TOGGLE_CSS = """
.bk-btn-group .bk-btn { border: 2px solid #1f5fa8 !important; background: #ffffff !important;
  color: #1f5fa8 !important; }
.bk-btn-group .bk-btn.bk-active { background: #1f5fa8 !important; color: #ffffff !important;
  font-weight: 600; box-shadow: none !important; }
"""


def legend_html(entries):
    """The legend of ``entries`` (:class:`workbench.viz.scene.LegendEntry`) as HTML."""
    rows = []
    for e in entries:
        label = html.escape(e.label)
        if e.scale:
            stops = ", ".join(f"rgb{c}" for c in e.colors)
            swatch = f'<span class="sw scale" style="background:linear-gradient(to right, {stops})"></span>'
            label += f' <span class="ends">({html.escape(e.low)} … {html.escape(e.high)})</span>'
        else:
            swatch = "".join(f'<span class="sw" style="background:rgb{c}"></span>' for c in e.colors)
        rows.append(f'<li data-key="{e.key}"><span class="sws">{swatch}</span><span class="lab">{label}</span></li>')
    return ('<div class="legend3d" role="list" aria-label="legend of the 3-D view">'
            '<style>.legend3d ul{list-style:none;margin:0;padding:0;font-size:13px}'
            '.legend3d li{margin:4px 0;display:flex;align-items:flex-start;gap:6px}'
            '.legend3d .sws{flex:0 0 54px;display:flex;gap:2px}'
            '.legend3d .sw{display:inline-block;width:14px;height:14px;border:1px solid #555}'
            '.legend3d .scale{width:52px}.legend3d .ends{font-size:11px;color:#444;white-space:nowrap}'
            '</style>'
            f'<ul>{"".join(rows)}</ul></div>')


class View3DTab(pn.viewable.Viewer):
    """The player, the camera presets, the panel-colour choice, the legend and the
    iframe of the session's scene.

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
        self.data = None          # the SceneData shown
        self._play = None         # the periodic callback while playing
        self._live_of = None      # the problem the live scene was built for
        # the time slider steps through the model grid (index)
        self.w_time = pn.widgets.IntSlider(label="Time", start=0, end=1, value=0, disabled=True,
                                           sizing_mode="stretch_width", min_width=200)
        self.w_back = pn.widgets.Button(label="◀ Step back", width=110, disabled=True,
                                        description="one grid point earlier")
        self.w_play = pn.widgets.Button(label=PLAY_LABEL, width=100, disabled=True, color="primary",
                                        description="play through the arc (loops)")
        self.w_forward = pn.widgets.Button(label="Step forward ▶", width=130, disabled=True,
                                           description="one grid point later")
        self.w_speed = pn.widgets.Select(label="Speed", options=SPEEDS, value=1, width=80,
                                         description="grid points per step while playing")
        self.w_source3d = pn.widgets.RadioButtonGroup(options=["model", "measured"], value="model",
                                                      width=200, stylesheets=[TOGGLE_CSS], visible=False,
                                                      css_classes=["panel-colours"])
        self.source_label = pn.pane.Markdown("Panel colours:", margin=(0, 5), visible=False)
        self.w_cameras = {k: pn.widgets.Button(label=label, width=92, disabled=True,
                                               description=f"camera: {label.lower()}")
                          for k, label in CAMERA_PRESETS.items()}
        self.legend = pn.pane.HTML("", sizing_mode="stretch_width")
        # what the scene's world frame is (the free tumbler's has no orbit)
        self.caption = pn.pane.Markdown("", margin=(0, 10), sizing_mode="stretch_width",
                                        styles={"font-size": "13px"})
        self.time_info = pn.pane.Markdown(NO_SCENE, margin=(0, 10))
        # viser lays itself out for phones below 576 px: keep the scene wider
        self.view_frame = pn.pane.HTML("<p>The 3-D view starts with the served app.</p>",
                                       sizing_mode="stretch_width", min_width=620, height=620,
                                       styles={"flex": "1 1 620px"})
        self.w_time.param.watch(lambda e: self.guard(lambda: self.show_time(e.new)), "value")
        self.w_source3d.param.watch(lambda e: self.guard(lambda: self.set_source(e.new)), "value")
        self.w_back.on_click(lambda e: self.guard(lambda: self.step(-1)))
        self.w_forward.on_click(lambda e: self.guard(lambda: self.step(1)))
        self.w_play.on_click(lambda e: self.guard(self.toggle_play))
        for k, b in self.w_cameras.items():
            b.on_click(self._camera_action(k))
        side = pn.Column(pn.pane.Markdown("**Camera**", margin=(0, 5)),
                         pn.FlexBox(*self.w_cameras.values(), flex_wrap="wrap"),
                         self.source_label, self.w_source3d,
                         pn.pane.Markdown("**Legend**", margin=(10, 5, 0, 5)), self.legend, width=300)
        self._layout = pn.Column(
            pn.Row(self.w_back, self.w_play, self.w_forward, self.w_time, self.w_speed,
                   sizing_mode="stretch_width"),
            # the legend beside the scene, or below it if the page is too narrow: never over it
            self.time_info, self.caption,
            pn.FlexBox(self.view_frame, side, flex_wrap="wrap", sizing_mode="stretch_width"),
            sizing_mode="stretch_width")

    def __panel__(self):
        return self._layout

    @property
    def playing(self):
        """Whether the player is playing."""
        return self._play is not None and self._play.running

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
            self.w_time.param.update(end=max(len(t) - 1, 1), value=0)
        self.times = t
        if self.view is not None:
            self.data = self.view.data
        else:
            self.data = data if isinstance(data, SceneData) else SceneData.from_result(data)
        self._enable(True)
        self._show_legend()
        self.show_time(self.w_time.value)

    def clear(self, reason):
        """Nothing drawn any more (e.g. another case was loaded): the scene emptied,
        the player stopped and disabled, ``reason`` in the time line."""
        self.pause()
        if self.view is not None:
            self.view.clear()
        self.times = None
        self.data = None
        self._live_of = None
        self.w_time.param.update(value=0, end=1)
        self._enable(False)
        self.legend.object = ""
        self.caption.object = ""
        self.time_info.object = reason

    def _enable(self, on):
        for w in (self.w_time, self.w_back, self.w_play, self.w_forward, *self.w_cameras.values()):
            w.disabled = not on
        sun_frame = on and self.data is not None and self.data.sun_frame
        for k in ORBITAL_PRESETS:       # nothing to look at without an orbit
            self.w_cameras[k].disabled = not on or sun_frame
        self.caption.object = FRAME_CAPTIONS[self.data.frame] if on and self.data is not None else ""
        currents = on and self.data is not None and has_panel_currents(self.data)
        self.w_source3d.visible = self.source_label.visible = currents

    def _show_legend(self):
        self.legend.object = legend_html(legend_entries(self.data, self.w_source3d.value))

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

    def step(self, n):
        """Move the time by ``n`` grid points, looping at the ends."""
        if self.times is None:
            return
        self.w_time.value = int((self.w_time.value + n) % len(self.times))

    def toggle_play(self):
        """Play, or pause if playing."""
        if self.playing:
            self.pause()
        elif self.times is not None:
            if self._play is None:
                self._play = pn.state.add_periodic_callback(self._tick, period=PLAY_PERIOD_MS, start=False)
            self._play.start()
            self.w_play.label = PAUSE_LABEL

    def pause(self):
        """Stop playing (the time stays where it is)."""
        if self._play is not None and self._play.running:
            self._play.stop()
        self.w_play.label = PLAY_LABEL

    def _tick(self):
        self.guard(lambda: self.step(int(self.w_speed.value)))

    def set_source(self, source):
        if self.view is not None:
            self.view.set_source(source)
        if self.data is not None:
            self._show_legend()

    def _camera_action(self, preset):
        return lambda event: self.guard(lambda: self.set_camera(preset))

    def set_camera(self, preset):
        """Every client of the session at a camera preset (``"sun"``, ``"nadir"``, ``"earth"``)."""
        if self.view is not None:
            return self.view.set_camera(preset)
        return {}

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
        """The current best candidate's attitude (mid-fit, problems of methods S and S+G;
        S+G's scene also has the antenna and its lines of sight)."""
        solar = currents_part(problem)
        if self.view is None or solar is None or best is None:
            return
        x = problem.pmap.vector(best)
        q, _ = problem.histories(x[None, :])
        model = solar.grid_currents(x[None, :])[0]
        # a new run's first scene is built anew (another case's or method's scene may be shown)
        if (self._live_of is not problem or self.view.data is None or len(self.view.data.t) != len(problem.arc.t)
                or self.view.data.frame != "orbital"):      # after a free-tumbler result: its Sun frame
            self.set_data(scene_data_from_problem(problem, q[0], model))
            self._live_of = problem
        else:
            self.view.set_attitude_history(problem.arc.t, q[0], model)
