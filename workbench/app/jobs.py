"""One background job of a browser session: a daemon thread the page can stop.

The fit (:class:`~workbench.app.fit_session.FitSession`) and the Monte Carlo
campaign (:class:`~workbench.app.campaign_session.CampaignSession`) both run
as a :class:`BackgroundJob`: the thread start, the cancel event, the running
flag, the notification after each piece of progress and the capture of the
result or of the exception are here; what the job computes and what it hands
over to the page is the subclass's.
"""

import threading
import time
import traceback

from workbench.app.serving import app_logger
from workbench.core.errors import InputError

log = app_logger()


class BackgroundJob:
    """A job run in a daemon thread, stopped through a cancel event.

    Subclasses call :meth:`launch` with the work function and implement
    :meth:`on_result`, :meth:`on_error` and :meth:`on_end` (each called from
    the worker thread). ``notify`` (given to :meth:`launch`) is called from the
    worker after each :meth:`ping` and at the end; it must only schedule work,
    never touch the page.
    """

    #: The worker thread's name (tests look threads up by it).
    thread_name = "workbench-job"
    #: What the log and an unexpected exception's message call the job.
    label = "job"
    #: Put before the message of an unexpected exception.
    failure_prefix = ""

    def __init__(self):
        self._thread = None
        self._cancel = threading.Event()
        self._notify = None
        self._stop_t = None
        self.stop_latency_s = None

    @property
    def running(self):
        return self._thread is not None and self._thread.is_alive()

    def launch(self, work, *args, notify=None):
        """Run ``work(*args, cancel)`` in a new daemon thread; returns the thread."""
        self._notify = notify
        self._cancel = threading.Event()
        self._stop_t = None
        self.stop_latency_s = None
        self._thread = threading.Thread(target=self._body, args=(work, args, self._cancel),
                                        name=self.thread_name, daemon=True)
        self._thread.start()
        return self._thread

    def _body(self, work, args, cancel):
        try:
            self.on_result(work(*args, cancel))
        except InputError as e:
            self.on_error(str(e))
        except Exception as e:  # noqa: BLE001 - a failed job must not kill the server
            log.error("%s failed:\n%s", self.label, traceback.format_exc())
            self.on_error(f"{self.failure_prefix}{type(e).__name__}: {e}")
        finally:
            if self._stop_t is not None:
                self.stop_latency_s = time.monotonic() - self._stop_t
            self.on_end()
            self.ping()

    def on_result(self, result):
        """The work returned ``result`` (worker thread)."""

    def on_error(self, message):
        """The work raised; ``message`` says what (worker thread)."""

    def on_end(self):
        """The work is over, whatever the outcome (worker thread)."""

    def ping(self):
        """Tell the page there is something new (the ``notify`` of :meth:`launch`)."""
        cb = self._notify
        if cb is not None:
            try:
                cb()
            except Exception:  # noqa: BLE001 - e.g. the session is gone
                log.exception("progress notification failed")

    def stop(self):
        """Ask the running job to stop (the work sees its cancel event set)."""
        if self.running and not self._cancel.is_set():
            self._stop_t = time.monotonic()
        self._cancel.set()

    def wait(self, timeout=None):
        """Wait for the job to end; True when it has."""
        t = self._thread
        if t is not None:
            t.join(timeout)
        return not self.running
