"""The event loop of one served browser session.

Bokeh models may only be changed on the session's loop (its document
locked); worker threads therefore schedule their page updates here. Outside
``panel serve`` (tests) there is no document and the work runs at once.
"""

import panel as pn
from panel.io.state import set_curdoc


class SessionLoop:
    """Run page updates on the loop of ``doc`` (at once when ``doc`` is None)."""

    def __init__(self, doc=None):
        self.doc = doc

    @classmethod
    def of_current_session(cls):
        """The loop of the session being built (none when not served)."""
        doc = pn.state.curdoc if (pn.state.curdoc and pn.state.curdoc.session_context) else None
        return cls(doc)

    @property
    def served(self):
        return self.doc is not None

    def request_host(self, default="127.0.0.1"):
        """The host name the browser used to reach this page (``default`` when unknown)."""
        try:
            h = self.doc.session_context.request.headers.get("Host", "")
            return h.rsplit(":", 1)[0].strip("[]") or default
        except Exception:  # noqa: BLE001 - no request headers: keep the default host
            return default

    def schedule(self, fn):
        """Run ``fn`` in the next tick of the loop (now when not served)."""
        doc = self.doc
        if doc is None:
            fn()  # not served (tests): no Bokeh document to protect
            return

        def run():
            with set_curdoc(doc):
                fn()
        doc.add_next_tick_callback(run)

    def later(self, fn, delay_s):
        """Run ``fn`` on the loop after ``delay_s`` seconds (served sessions only)."""
        doc = self.doc

        def run():
            with set_curdoc(doc):
                fn()
        doc.add_timeout_callback(run, int(delay_s * 1000) + 1)
