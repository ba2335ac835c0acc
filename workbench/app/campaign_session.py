"""A live Monte Carlo campaign of one browser session (no widgets).

Runs :func:`workbench.campaign.run_campaign` (the library call of
``workbench montecarlo``) as a :class:`~workbench.app.jobs.BackgroundJob`
on a local Dask cluster; the rows so far are handed over through a
lock-protected slot (:meth:`CampaignSession.drain`).
"""

import dataclasses
import tempfile
import threading
from pathlib import Path

from workbench.app.jobs import BackgroundJob
from workbench.campaign import check_variants, run_campaign, study_case
from workbench.core.errors import InputError


def quick_campaign_case(case):
    """The case on a 15-minute arc with a small DE (population 30, 25 generations,
    one DE run): a campaign that shows its histograms within minutes."""
    de = dataclasses.replace(case.de, population=30, max_generations=25, min_generations=5,
                             patience=10, restarts=1)
    return case.replace(duration_s=min(case.duration_s or 900.0, 900.0), de=de)


class CampaignSession(BackgroundJob):
    """A Monte Carlo campaign run in a daemon thread, its rows read with :meth:`drain`."""

    thread_name = "workbench-campaign"
    label = "campaign"

    def __init__(self):
        super().__init__()
        self._lock = threading.Lock()
        self.client = None          # a distributed.Client to use instead of a new cluster (tests)
        self.out = None
        self._reset()

    def _reset(self):
        with self._lock:
            self._rows = None
            self._done = 0
            self._total = 0
            self._dashboard = None
            self._finished = False
            self._error = ""

    def start(self, case, runs, variants, workers=2, quick=True, notify=None):
        """Check the settings, then run the campaign in the background; returns the thread."""
        if self.running:
            raise InputError("a campaign is running: press Stop first", "campaign")
        if case is None:
            raise InputError("no case loaded", "campaign")
        case = quick_campaign_case(case) if quick else case
        study_case(case)
        if not variants:
            raise InputError("tick at least one model variant", "campaign")
        variants = check_variants(case, variants)
        if not 1 <= int(runs) <= 400:
            raise InputError(f"runs must be 1 .. 400, got {runs}", "campaign")
        self._reset()
        self._total = int(runs)
        self.out = Path(tempfile.mkdtemp(prefix="workbench-campaign-")) / "campaign.parquet"
        return self.launch(self._campaign, case, int(runs), variants, int(workers), notify=notify)

    def _campaign(self, case, runs, variants, workers, cancel):
        def on_progress(p):
            with self._lock:
                self._rows, self._done, self._dashboard = p.rows, p.done, p.dashboard
            self.ping()
        return run_campaign(case, runs, self.out, variants=variants, n_workers=workers, progress=False,
                            on_progress=on_progress, cancel=cancel, dashboard_address="127.0.0.1:0",
                            client=self.client)

    def on_error(self, message):
        with self._lock:
            self._error = message

    def on_end(self):
        with self._lock:
            self._finished = True

    def drain(self):
        """The latest rows and state: dict(rows, done, total, dashboard, finished, error)."""
        with self._lock:
            return dict(rows=self._rows, done=self._done, total=self._total, dashboard=self._dashboard,
                        finished=self._finished, error=self._error)
