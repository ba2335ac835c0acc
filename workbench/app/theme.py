"""The light/dark theme switch, keeping the session across the page reload it needs.

Panel sets a page's theme once, from the URL (``?theme=dark``): switching
means loading the page again, which would lose the session. The switch
therefore parks the session's file (case, telemetry and runs: the *Save
session* file) in :data:`PARKED` under a random token, reloads the page
with ``?theme=...&restore=TOKEN``, and the new page takes it back
(:func:`take_parked`). A parked session is held until taken, for at most
:data:`PARK_S` seconds: the server keeps no closed session for longer.
"""

import secrets
import threading
import time

import panel as pn

#: How long a parked session waits for its page (s).
PARK_S = 120.0
_lock = threading.Lock()
#: token -> (time parked, session file): the sessions between a theme switch and their new page.
PARKED: dict[str, tuple[float, bytes | str]] = {}


def park(data):
    """Hold a session file for the page that is about to load; returns its token."""
    token = secrets.token_urlsafe(16)
    now = time.monotonic()
    with _lock:
        for k in [k for k, (t, _) in PARKED.items() if now - t > PARK_S]:
            del PARKED[k]
        PARKED[token] = (now, data)
    return token


def take_parked(token):
    """The session file parked under ``token`` (removed), or None."""
    with _lock:
        entry = PARKED.pop(str(token), None)
    if entry is None or time.monotonic() - entry[0] > PARK_S:
        return None
    return entry[1]


def current_theme():
    """``"dark"`` or ``"default"``: this page's theme (from the URL)."""
    return "dark" if pn.config.theme == "dark" else "default"


class ThemeSwitch(pn.viewable.Viewer):
    """A *Dark theme* switch for the page's header.

    Parameters
    ----------
    snapshot : callable
        ``snapshot()`` -> the session file to carry over the reload (or None
        when there is nothing to keep).
    """

    def __init__(self, snapshot, **params):
        super().__init__(**params)
        self.snapshot = snapshot
        self.w_dark = pn.widgets.Switch(value=current_theme() == "dark", label="Dark theme", width=150,
                                        margin=(14, 10, 0, 10),
                                        stylesheets=[":host, label { color: white; white-space: nowrap; }"])
        self.w_dark.param.watch(self._switch, "value")
        self._layout = self.w_dark

    def __panel__(self):
        return self._layout

    def _switch(self, event):
        theme = "dark" if event.new else "default"
        query = {"theme": theme}
        data = self.snapshot()
        if data is not None:
            query["restore"] = park(data)
        loc = pn.state.location
        if loc is None:
            return
        loc.reload = True
        loc.update_query(**query)
