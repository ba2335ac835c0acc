"""The sidebar's first card: pick a bundled case or the method, upload telemetry
(method S+G: the currents and the tracked-satellite log, two uploads), load a
case TOML (file or pasted) or a pasted TLE."""

import html
from pathlib import Path

import panel as pn

from workbench.methods import REGISTERED


def method_options():
    """Radio label -> method name of the registered methods that read their own
    kind of file (the free tumbler is chosen by a case's frame, not here)."""
    return {f"{m.letter} · {m.label}": m.name for m in REGISTERED.values()
            if m.attitude_frame == "orbital"}


#: What the card asks for, by kind of case.
METHOD_HELP = ("**Method**, then the **telemetry CSV** (S: a `time` column and one current column per panel, A; "
               "G: a tracked-satellite log, columns `time` and `tracked`; S+G: the currents CSV here and the "
               "log below; a BIRDS-3 export: pick the case `birds-uguisu`, the free tumbler, first):")
#: The second upload's label (method S+G only).
LOG_HELP = "**Tracked-satellite log** of method S+G (columns `time` and `tracked`):"
TUMBLER_HELP = ("**Method {letter} · {label}**, chosen by the case's `frame = \"inertial-sun\"`. "
                "Upload another **BIRDS-3 export** (`Time Stamp` and the panel currents in mA) to fit it "
                "with this case's settings (the arc is `[telemetry].window_s` of the session).")


class CaseCard(pn.viewable.Viewer):
    """The *1 · Load* card.

    Parameters
    ----------
    session : workbench.app.fit_session.FitSession
    cases : list of str
        The bundled case names.
    on_load : callable
        ``on_load(action)``: the page runs ``action()`` (a session load) and
        shows the new state, or the error.
    data_dir : path
        The folder of the bundled cases.
    """

    def __init__(self, session, cases, on_load, data_dir, **params):
        super().__init__(**params)
        self.session = session
        self.on_load = on_load
        self.data_dir = data_dir
        self.w_case = pn.widgets.Select(label="Bundled case", options=cases, value=cases[0] if cases else None,
                                        sizing_mode="stretch_width")
        self.w_telemetry = pn.widgets.FileInput(accept=".csv,.txt", sizing_mode="stretch_width")
        # method S+G's second file; hidden for the methods that read one
        self.w_log = pn.widgets.FileInput(accept=".csv,.log,.txt", sizing_mode="stretch_width", visible=False)
        self.log_help = pn.pane.Markdown(LOG_HELP, margin=(0, 10), visible=False)
        # one button per line: three labels side by side do not fit the sidebar
        self.w_method = pn.widgets.RadioButtonGroup(options=method_options(), color="primary", variant="outline",
                                                    value="solar", orientation="vertical",
                                                    sizing_mode="stretch_width")
        self.telemetry_info = pn.pane.Markdown("", sizing_mode="stretch_width", margin=(0, 10))
        self.w_toml_file = pn.widgets.FileInput(accept=".toml", sizing_mode="stretch_width")
        self.w_toml_text = pn.widgets.TextAreaInput(label="...or paste a case TOML", height=120,
                                                    sizing_mode="stretch_width",
                                                    placeholder="[case]\nname = \"...\"\n...")
        self.w_toml_apply = pn.widgets.Button(label="Load pasted TOML", width=150)
        self.w_tle_text = pn.widgets.TextAreaInput(label="Orbit TLE (two lines, replaces the case's orbit)",
                                                   height=80, sizing_mode="stretch_width")
        self.w_tle_apply = pn.widgets.Button(label="Use this TLE", width=150)
        self._showing = False       # the picker set to show the session's case: no load
        self.w_case.param.watch(lambda e: self._showing or self.on_load(
            lambda: session.load_bundled(e.new, self.data_dir)), "value")
        self.w_telemetry.param.watch(self._on_telemetry_upload, "value")
        self.w_log.param.watch(self._on_log_upload, "value")
        self.w_toml_file.param.watch(self._on_toml_upload, "value")
        self.w_method.param.watch(self._on_method, "value")
        self.w_toml_apply.on_click(
            lambda e: self.on_load(lambda: session.load_case_text(self.w_toml_text.value, "pasted TOML")))
        self.w_tle_apply.on_click(lambda e: self.on_load(lambda: session.apply_tle(self.w_tle_text.value)))
        self.method_help = pn.pane.Markdown(METHOD_HELP, margin=(0, 10))
        # the free tumbler is chosen by the case's frame: its method in words, no radio
        self.tumbler_method = pn.pane.Markdown("", margin=(0, 10), visible=False)
        self._layout = pn.Card(
            self.w_case,
            self.method_help,
            self.w_method, self.tumbler_method,
            self.w_telemetry, self.log_help, self.w_log, self.telemetry_info,
            pn.Card(pn.pane.Markdown("**Case TOML file:**", margin=(0, 10)), self.w_toml_file,
                    self.w_toml_text, self.w_toml_apply, self.w_tle_text, self.w_tle_apply,
                    title="Case file / orbit", collapsed=True, sizing_mode="stretch_width"),
            title="1 · Load", sizing_mode="stretch_width")

    def __panel__(self):
        return self._layout

    def inputs(self):
        """The widgets locked while a fit runs."""
        return [self.w_case, self.w_telemetry, self.w_log, self.w_toml_file, self.w_toml_apply, self.w_tle_apply,
                self.w_method]

    def show(self, session):
        """The session's method, and its bundled case in the picker (a case loaded another
        way, e.g. from a session file, may be one)."""
        self.w_method.value = session.case.method
        method = session.method()
        tumbler = method.attitude_frame != "orbital"
        # the free tumbler: no method radio (its frame chooses it) and no orbit to paste
        self.w_method.visible = self.method_help.visible = not tumbler
        self.w_tle_text.visible = self.w_tle_apply.visible = not tumbler
        self.tumbler_method.visible = tumbler
        self.w_log.visible = self.log_help.visible = method.name == "solar+gnss"
        self.tumbler_method.object = TUMBLER_HELP.format(letter=method.letter, label=html.escape(method.label))
        name = Path(session.case.base_dir).name
        if name in self.w_case.options and self.w_case.value != name and \
                Path(session.case.base_dir).resolve() == (Path(self.data_dir) / name).resolve():
            self._showing = True
            try:
                self.w_case.value = name
            finally:
                self._showing = False

    def show_telemetry(self, session):
        """The session's telemetry in one line."""
        self.telemetry_info.object = html.escape(session.telemetry_summary())

    def _on_telemetry_upload(self, event):
        if event.new is None:
            return
        name = self.w_telemetry.filename or "upload.csv"
        self.on_load(lambda: self.session.load_telemetry(event.new, name))

    def _on_log_upload(self, event):
        if event.new is None:
            return
        name = self.w_log.filename or "gnss_log.csv"
        self.on_load(lambda: self.session.load_log(event.new, name))

    def _on_method(self, event):
        # the radio showing the case's own method is no switch
        if self.session.base_case is None or event.new == self.session.case.method:
            return
        self.on_load(lambda: self.session.set_method(event.new))

    def _on_toml_upload(self, event):
        if event.new is None:
            return
        name = self.w_toml_file.filename or "case.toml"
        self.on_load(lambda: self.session.load_case_text(event.new, name))
