"""The light/dark theme switch, keeping the session across the page reload it needs.

Panel sets a page's theme once, from the URL (``?theme=dark``): switching
means loading the page again, which would lose the session. The switch
(:class:`ThemeSwitch`) therefore parks the session's file (case, telemetry and runs: the *Save
session* file) in :data:`PARKED` under a random token, reloads the page
with ``?theme=...&restore=TOKEN``, and the new page takes it back
(:func:`take_parked`). A parked session is held until taken, for at most
:data:`PARK_S` seconds (and :data:`MAX_PARKED` at once): the server keeps no
closed session for longer.
"""

import secrets
import threading
import time
from urllib.parse import urlencode

import panel as pn

from workbench.core.errors import InputError

#: How long a parked session waits for its page (s), and how many may wait at once.
PARK_S = 120.0
MAX_PARKED = 16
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
        while len(PARKED) >= MAX_PARKED:
            del PARKED[next(iter(PARKED))]        # the oldest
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
    """A button for the page's header that switches to the other theme.

    Parameters
    ----------
    snapshot : callable
        ``snapshot()`` -> the session file to carry over the reload (or None
        when there is nothing to keep); an InputError (a job is running)
        stops the switch.
    show_error : callable
        Shows that error (the page's).
    """

    def __init__(self, snapshot, show_error, **params):
        super().__init__(**params)
        self.snapshot = snapshot
        self.show_error = show_error
        dark = current_theme() == "dark"
        self.w_theme = pn.widgets.Button(label="☀ Light theme" if dark else "☾ Dark theme", width=140,
                                         margin=(10, 10, 0, 10), color="light",
                                         description="Reload the page in the other theme; the session is kept")
        self.w_theme.on_click(lambda e: self.switch("default" if dark else "dark"))
        # the browser loads the page again when this hidden field gets the new query
        # (Panel's Location changes the address without loading it)
        self._goto = pn.widgets.TextInput(value="", visible=False)
        self._goto.jscallback(value="if (source.value) window.location.search = source.value")
        self._layout = pn.Row(self.w_theme, self._goto, margin=0)

    def __panel__(self):
        return self._layout

    def switch(self, theme):
        """Park the session and load the page again in ``theme``."""
        query = {"theme": theme}
        try:
            data = self.snapshot()
        except InputError as e:
            self.show_error(str(e))
            return
        if data is not None:
            query["restore"] = park(data)
        self._goto.value = "?" + urlencode(query)
