"""A live Monte Carlo campaign of one browser session (no widgets).

Runs :func:`workbench.campaign.run_campaign` (the library call of
``workbench montecarlo``) as a :class:`~workbench.app.jobs.BackgroundJob`
on a local Dask cluster; the state so far is handed over through a
lock-protected slot (:meth:`CampaignSession.drain`). The results of the
last campaign that produced rows are kept (and downloadable) until the next
one has rows of its own, so a campaign stopped before any run finished
loses nothing.
"""

import dataclasses
import os
import shutil
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from workbench.app.jobs import BackgroundJob
from workbench.campaign import campaign_meta, check_variants, dask_client, run_campaign, study_case, write_results
from workbench.core.errors import InputError

#: The largest campaign the tab runs.
MAX_RUNS = 400


def quick_campaign_case(case):
    """The case on a 15-minute arc with a small DE (population 30, 25 generations,
    one DE run): a campaign that shows its histograms within minutes."""
    de = dataclasses.replace(case.de, population=30, max_generations=25, min_generations=5,
                             patience=10, restarts=1)
    return case.replace(duration_s=min(case.duration_s or 900.0, 900.0), de=de)


@dataclasses.dataclass(frozen=True)
class CampaignResults:
    """The rows of one campaign and its settings (the Parquet file's metadata)."""

    rows: Any           # pandas.DataFrame
    meta: dict

    @property
    def runs(self):
        return int(self.rows["run"].nunique()) if len(self.rows) else 0

    def parquet_bytes(self):
        """These rows as a campaign Parquet file (what ``workbench montecarlo`` writes)."""
        with tempfile.TemporaryDirectory(prefix="workbench-download-") as d:
            path = Path(d) / "campaign.parquet"
            write_results(self.rows, path, self.meta)
            return path.read_bytes()


@dataclasses.dataclass(frozen=True)
class CampaignState:
    """What the page shows of a campaign (:meth:`CampaignSession.drain`).

    ``phase`` is one of ``idle``, ``starting`` (the cluster coming up),
    ``running``, ``stopping``, ``stopped``, ``finished``, ``failed``.
    ``results`` are the rows shown: this campaign's once it has any
    (``new``), else the previous campaign's (or None).
    """

    phase: str
    done: int           # runs of this campaign finished
    total: int
    elapsed_s: float
    eta_s: float | None  # None until a run has finished
    dashboard: str | None
    error: str
    results: CampaignResults | None
    new: bool

    @property
    def over(self):
        return self.phase in ("stopped", "finished", "failed")


def _whole_number(value, label, low, high):
    """``value`` as an int in ``low .. high``, else an InputError naming ``label``."""
    try:
        n = int(value)
    except (TypeError, ValueError):
        n = None
    if n is None or n != value or not low <= n <= high:
        raise InputError(f"give a whole number from {low} to {high} (got {value!r})", label)
    return n


class CampaignSession(BackgroundJob):
    """A Monte Carlo campaign run in a daemon thread, its state read with :meth:`drain`."""

    thread_name = "workbench-campaign"
    label = "campaign"

    def __init__(self):
        super().__init__()
        self._lock = threading.Lock()
        self.client = None          # a distributed.Client to use instead of a new cluster (tests)
        self.out = None             # this campaign's file (the engine appends its finished runs as parts)
        self._results = None
        self._meta: dict = {}
        self._started = False
        self._reset()

    def _reset(self, total=0):
        with self._lock:
            self._done = 0
            self._total = total
            self._new = False
            self._dashboard = None
            self._ended = False
            self._stopped = False
            self._error = ""
            self._t_start = time.monotonic()
            self._t_running = None      # the cluster up, the runs submitted
            self._t_last = None         # the latest run finished
            self._t_end = None

    def start(self, case, runs, variants, workers=2, quick=True, notify=None):
        """Check the settings, then run the campaign in the background; returns the thread.

        Raises
        ------
        InputError
            Naming the setting by its label in the tab (``runs``, ``worker
            processes``, ``variants``) or the case.
        """
        if self.running:
            raise InputError("a campaign is running: press Stop first", "Run campaign")
        if case is None:
            raise InputError("no case loaded", "case")
        runs = _whole_number(runs, "runs", 1, MAX_RUNS)
        workers = _whole_number(workers, "worker processes", 1, os.cpu_count() or 1)
        if not variants:
            raise InputError("tick at least one model variant", "variants")
        case = quick_campaign_case(case) if quick else case
        run_case = study_case(case)
        try:
            variants = check_variants(case, variants)
        except InputError as e:
            raise InputError(e.message, "variants") from None
        self._drop_file()
        self._reset(runs)
        self._started = True
        # the engine's own metadata of a new file, so the rows shown download without reading it
        self._meta = campaign_meta(run_case, run_case.de.seed, 0.0, variants)
        self.out = Path(tempfile.mkdtemp(prefix="workbench-campaign-")) / "campaign.parquet"
        return self.launch(self._campaign, case, runs, variants, workers, notify=notify)

    def _drop_file(self):
        # the previous campaign is over and its rows are kept in memory
        if self.out is not None:
            shutil.rmtree(self.out.parent, ignore_errors=True)
            self.out = None

    def _campaign(self, case, runs, variants, workers, cancel):
        def on_progress(p):
            with self._lock:
                self._done = p.done
                self._t_last = time.monotonic()
                self._results = CampaignResults(p.rows, self._meta)
                self._new = True
            self.ping()

        with dask_client(self.client, n_workers=workers, dashboard_address="127.0.0.1:0") as client:
            if cancel.is_set():
                return None         # stopped while the cluster came up: nothing written
            with self._lock:
                self._t_running = time.monotonic()
                self._dashboard = getattr(client, "dashboard_link", None) or None
            self.ping()
            return run_campaign(case, runs, self.out, variants=variants, progress=False,
                                on_progress=on_progress, cancel=cancel, client=client)

    def on_error(self, message):
        with self._lock:
            self._error = message

    def on_end(self):
        with self._lock:
            self._ended = True
            self._stopped = self._cancel.is_set()     # a Stop pressed later changes nothing
            self._t_end = time.monotonic()

    def _phase(self):
        if not self._started:
            return "idle"
        if self._ended:
            if self._error:
                return "failed"
            return "stopped" if self._stopped and self._done < self._total else "finished"
        if self._cancel.is_set():
            return "stopping"
        return "running" if self._t_running is not None else "starting"

    def _eta(self, now):
        """Seconds left at the rate of the runs finished so far (None before the first)."""
        if self._t_last is None or self._t_running is None or not self._done:
            return None
        per_run = (self._t_last - self._t_running) / self._done
        return max(0.0, (self._total - self._done) * per_run - (now - self._t_last))

    def drain(self):
        """The latest state (:class:`CampaignState`)."""
        with self._lock:
            now = time.monotonic()
            end = self._t_end if self._t_end is not None else now
            phase = self._phase()
            return CampaignState(phase=phase, done=self._done, total=self._total,
                                 elapsed_s=end - self._t_start if self._started else 0.0,
                                 eta_s=self._eta(now) if phase == "running" else None,
                                 dashboard=self._dashboard, error=self._error, results=self._results,
                                 new=self._new)
