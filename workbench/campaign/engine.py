"""The campaign engine: runs on dask.distributed, rows written as they finish, resume.

A ``LocalCluster`` with one single-threaded worker process per core by
default, or an existing cluster by its scheduler address; the rows of the
runs finished are appended as they finish, a batch at a time, one Parquet
part file per batch, and compacted into the one Parquet file at the end
(:mod:`workbench.campaign.store`); a rerun resumes, a tqdm bar shows the
progress. Each run (:func:`run_one`) is shipped to a worker with
cloudpickle, by its module path: the workers import ``workbench``.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from workbench.campaign.draws import draw_initial_state
from workbench.campaign.store import (
    NOISE_FLOOR_TEST,
    UNRECORDED_FLOOR_TEST,
    CampaignWriter,
    campaign_meta,
    parts_folder,
    read_results,
    write_results,
)
from workbench.campaign.studies import check_variants, study_case, study_for
from workbench.core.errors import InputError


def run_one(case, run, seed, variants=None, noise_sigma=0.0, study=None):
    """One campaign run (the unit of work sent to a Dask worker).

    Draws the state of ``(seed, run)`` and calls the run function of
    ``study`` (default: the registered study of ``case.method``; the engine
    sends the study object itself, so a study registered only in the
    client process runs on the workers too).

    Returns
    -------
    list of dict
        One row per variant.
    """
    study = study or study_for(case)
    names = tuple(variants or study.default_variants)
    state = draw_initial_state(seed, run, study.max_rate_deg_s)
    return study.run(case, state, [study.variants[n] for n in names], run=run, seed=seed,
                     noise_sigma=noise_sigma)


@dataclass
class CampaignProgress:
    """What a caller sees after each finished run."""

    done: int           # runs finished (including those found in the file)
    total: int
    new_rows: list      # rows of the run just finished
    elapsed_s: float
    dashboard: str | None
    failed: int = 0
    # the engine's list of every row and how many of them are this progress's
    all_rows: list = field(default_factory=list, repr=False)
    n_rows: int = 0

    @functools.cached_property
    def rows(self):
        """pandas.DataFrame of every row so far (made when first asked for: the engine itself needs none)."""
        import pandas as pd
        return pd.DataFrame(self.all_rows[:self.n_rows])


@contextlib.contextmanager
def _workers_ignore_sigint():
    """Start worker processes with SIGINT ignored (they inherit SIG_IGN through exec).

    Ctrl-C in a terminal signals the whole process group: the client stops
    the campaign and closes the cluster (``workbench montecarlo``), while
    workers that took it themselves would die with a KeyboardInterrupt
    traceback each. Only in the main thread (where signals can be set).
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    prev = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, prev if prev is not None else signal.SIG_DFL)


#: A batch of finished runs is written once its first run waited this long (s) ...
FLUSH_S = 1.0
#: ... or once it holds this many runs.
FLUSH_RUNS = 1000


def run_campaign(case, runs, out, *, variants=None, seed=None, noise_sigma=0.0, scheduler=None,
                 n_workers=None, retries=2, progress=True, on_progress=None, cancel=None,
                 dashboard_address="127.0.0.1:8787", client=None, connect_timeout="20s",
                 flush_s=FLUSH_S, flush_runs=FLUSH_RUNS):
    """Run (or resume) a Monte Carlo campaign on dask.distributed.

    Parameters
    ----------
    case : workbench.io.case.Case
    runs : int
        Runs 0 .. runs-1; those already in ``out`` (every requested variant
        present) are skipped, so a rerun resumes and a larger ``runs`` extends.
    out : str or Path
        Parquet file. While the campaign runs, the finished runs are appended
        to the folder beside it named like it plus ``.parts``
        (``mc.parquet.parts``), one part file per batch, each written
        atomically; at the end, and on a stop by ``cancel``, the parts are
        compacted into ``out``. :func:`read_results` reads either.
    variants : sequence of str, optional
        Model variants (default: the study's, for method S ``albedo`` and
        ``no-albedo``).
    seed : int, optional
        Campaign seed (default ``case.de.seed``); run k is drawn from
        ``(seed, k)``.
    noise_sigma : float
        Current noise of the simulated data, A (published: 0).
    scheduler : str, optional
        Address of an existing Dask scheduler (``tcp://host:8786``); the
        workers must be able to import ``workbench``. Default: a
        ``LocalCluster`` with ``n_workers`` single-threaded processes.
    n_workers : int, optional
        Local worker processes (default: one per core).
    retries : int
        Dask retries of a run whose worker died.
    progress : bool
        A tqdm bar on stderr (runs done, ETA, dashboard address).
    on_progress : callable, optional
        Receives a :class:`CampaignProgress` after each finished run.
    cancel : threading.Event, optional
        Set it to stop: runs in flight are dropped, finished rows are kept.
    dashboard_address : str
        Of the local cluster (``":0"`` for any free port).
    client : distributed.Client, optional
        Use this client (and leave it open).
    connect_timeout : str
        How long to try reaching ``scheduler``.
    flush_s, flush_runs : float, int
        A batch of finished runs is written as a part once its first run has
        waited ``flush_s`` seconds or it holds ``flush_runs`` runs (so a
        killed campaign loses the runs in flight and at most ``flush_s`` s of
        finished ones); 0 writes every run at once.

    Returns
    -------
    pandas.DataFrame
        Every row of the file.
    """
    import pandas as pd

    plan = _plan(case, runs, out, variants, seed, noise_sigma)
    if not plan.out.exists():
        write_results(plan.rows, plan.out, plan.meta)
    writer = CampaignWriter(plan.out, plan.meta,
                            pairs=((r["run"], r["variant"]) for r in plan.rows))
    cancel = cancel or threading.Event()
    t0 = time.perf_counter()
    if not plan.todo:
        if parts_folder(plan.out).exists():
            writer.compact()        # every run finished, the campaign killed before its compaction
        return pd.DataFrame(plan.rows) if plan.rows else pd.DataFrame()
    with dask_client(client, scheduler=scheduler, n_workers=n_workers, dashboard_address=dashboard_address,
                     connect_timeout=connect_timeout) as client:
        dash = client.dashboard_link if getattr(client, "dashboard_link", None) else None
        bar = None
        try:
            if progress:
                from tqdm import tqdm
                bar = tqdm(total=plan.total, initial=plan.done, unit="run", desc="campaign", dynamic_ncols=True,
                           smoothing=0.1)
                if dash:
                    bar.set_postfix_str(f"dashboard {dash}")
            failed = _collect(client, plan, writer, retries, cancel, bar, on_progress, dash, t0,
                              flush_s, flush_runs)
        finally:
            if bar is not None:
                bar.close()
    if failed:
        sys.stderr.write(f"campaign: {failed} run(s) failed; rerun the same command to retry them\n")
    return pd.DataFrame(plan.rows)


@dataclass
class _Plan:
    """A campaign's work: the checked settings, the rows already in the file and the runs left."""

    case: Any
    variants: tuple
    seed: int
    noise_sigma: float
    out: Path
    meta: dict
    rows: list
    todo: list          # (run, the variants it still lacks)
    total: int
    done: int


#: ``[de].start`` of a campaign file whose metadata does not record it: such
#: files were made before the key existed, by the DE search alone.
UNRECORDED_START = "de"


def _search_start(meta):
    """``[de].start`` of the case a campaign's metadata holds (:data:`UNRECORDED_START` if none)."""
    return ((meta.get("case") or {}).get("de") or {}).get("start", UNRECORDED_START)


def _plan(case, runs, out, variants, seed, noise_sigma):
    """Check the settings against the study and the file, and list the runs left (:class:`_Plan`)."""
    case = study_case(case)
    variants = check_variants(case, variants)
    if not isinstance(runs, int) or runs < 1:
        raise InputError(f"--runs must be a positive integer, got {runs!r}", "--runs")
    seed = case.de.seed if seed is None else int(seed)
    out = Path(out)
    if not out.parent.is_dir():
        raise InputError("the output folder does not exist", str(out))
    if noise_sigma and not study_for(case).current_noise:
        raise InputError(f"--noise (a current noise, A) does not apply to method {case.method!r}",
                         "--noise")
    study = study_for(case)
    if not noise_sigma and study.noise_default is not None:
        noise_sigma = study.noise_default(case)
    meta = campaign_meta(case, seed, noise_sigma, variants)
    rows = []
    if out.exists() or parts_folder(out).exists():
        old, old_meta = read_results(out)
        for k in ("method", "seed", "noise_sigma_a", "case_name", "duration_s"):
            if old_meta.get(k) != meta[k]:
                raise InputError(f"was made with {k} = {old_meta.get(k)!r}, this campaign has "
                                 f"{meta[k]!r}: resume with the same settings or use another --out",
                                 str(out))
        if case.method == "solar" and _search_start(old_meta) != case.de.start:
            # rows of one variant name must come from one search (only method S reads the key)
            raise InputError(f"was made with [de].start = {_search_start(old_meta)!r}, this campaign has "
                             f"{case.de.start!r}: resume with the same settings or use another --out",
                             str(out))
        if case.method == "solar" and old_meta.get("noise_floor_test", UNRECORDED_FLOOR_TEST) != NOISE_FLOOR_TEST:
            # rows of one file must share one verdict
            raise InputError(f"was made with the noise-floor test "
                             f"{old_meta.get('noise_floor_test', UNRECORDED_FLOOR_TEST)!r}, this workbench "
                             f"tests {NOISE_FLOOR_TEST!r}: resume with the version that made it or use another "
                             "--out", str(out))
        meta["variants"] = list(dict.fromkeys(old_meta.get("variants", []) + list(variants)))
        rows = old.to_dict("records")
    have = {}
    for r in rows:
        have.setdefault(int(r["run"]), set()).add(r["variant"])
    todo = [(k, tuple(v for v in variants if v not in have.get(k, ())))
            for k in range(runs)]
    todo = [(k, v) for k, v in todo if v]
    return _Plan(case=case, variants=variants, seed=seed, noise_sigma=noise_sigma, out=out, meta=meta,
                 rows=rows, todo=todo, total=runs, done=runs - len(todo))


@contextlib.contextmanager
def dask_client(client=None, *, scheduler=None, n_workers=None, dashboard_address="127.0.0.1:8787",
                connect_timeout="20s"):
    """The Dask client a campaign runs on (the options of :func:`run_campaign`).

    ``client`` itself when given (left open); else a client of the scheduler
    at ``scheduler``, or of a new ``LocalCluster`` of ``n_workers``
    single-threaded processes: those are closed on leaving.
    """
    from distributed import Client, LocalCluster  # heavy: only a running campaign needs it

    if client is not None:
        yield client
        return
    own_cluster = own_client = None
    try:
        if scheduler:
            try:
                own_client = Client(scheduler, timeout=connect_timeout)
            except (OSError, TimeoutError) as e:
                raise InputError(f"cannot connect to the Dask scheduler {scheduler!r} ({e})",
                                 "--scheduler") from None
        else:
            n = n_workers or os.cpu_count() or 1
            # one thread per process: numba's own threads would oversubscribe the cores
            # silence_logs: the workers' warnings (a run cancelled on Ctrl-C, ...)
            # would break the progress bar and the one-line messages
            with _workers_ignore_sigint():
                own_cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                           host="127.0.0.1", dashboard_address=dashboard_address,
                                           silence_logs=logging.ERROR,
                                           env={"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"})
            own_client = Client(own_cluster)
        yield own_client
    finally:
        if own_client is not None:
            own_client.close()
        if own_cluster is not None:
            own_cluster.close()


class _Batches:
    """The rows of the runs finished since the last part, written by count or by age (thread-safe).

    The loop over finished runs adds to it; a watcher thread writes a batch
    whose first run has waited ``flush_s`` while no further run came in.
    """

    def __init__(self, writer, flush_s, flush_runs):
        self.writer = writer
        self.flush_s = flush_s
        self.flush_runs = max(int(flush_runs), 1)
        self._lock = threading.Lock()
        self._rows = []
        self._runs = 0
        self._since = None      # when the batch's first run came in

    def add(self, rows):
        with self._lock:
            if self._since is None:
                self._since = time.monotonic()
            self._rows.extend(rows)
            self._runs += 1
            if self._runs >= self.flush_runs or time.monotonic() - self._since >= self.flush_s:
                self._flush()

    def flush_if_old(self):
        with self._lock:
            if self._since is not None and time.monotonic() - self._since >= self.flush_s:
                self._flush()

    def flush(self):
        with self._lock:
            self._flush()

    def _flush(self):
        if self._rows:
            self.writer.append(self._rows)
        self._rows, self._runs, self._since = [], 0, None


def _collect(client, plan, writer, retries, cancel, bar, on_progress, dash, t0, flush_s, flush_runs):
    """Submit the runs left and write the rows as they finish; the number of runs that failed.

    The rows go to the campaign's parts a batch at a time (:class:`_Batches`);
    the parts are compacted into the file when every run is done or ``cancel``
    stops the campaign; on any other way out (an error, a second Ctrl-C) the
    batch is written and the parts are left for the next run to continue.
    ``cancel`` set: the runs in flight are dropped, the finished rows are kept.
    """
    from distributed import as_completed  # heavy: only a running campaign needs it

    study = study_for(plan.case)
    seed = plan.seed
    futures = [client.submit(run_one, plan.case, k, seed, v, plan.noise_sigma, study,
                             key=f"mc-{seed}-{k}-{'+'.join(v)}-{time.time_ns()}",
                             pure=False, retries=retries) for k, v in plan.todo]
    finished = threading.Event()
    batches = _Batches(writer, flush_s, flush_runs)
    failed = 0
    try:
        ac = as_completed(futures, with_results=False)

        def watch():
            # Stop must not wait for the run in flight: cancelling the futures
            # wakes the loop below; a batch must not wait for the next run
            # to be written
            while not finished.wait(min(0.25, max(flush_s, 0.01))):
                if cancel.is_set():
                    client.cancel(futures)
                    return
                # a write that fails keeps its batch: the loop's next write (or its last)
                # raises the error; this thread goes on watching for Stop
                with contextlib.suppress(Exception):
                    batches.flush_if_old()
        threading.Thread(target=watch, name="campaign-watch", daemon=True).start()
        for fut in ac:
            if cancel.is_set() or fut.status == "cancelled":
                break
            try:
                new = fut.result()
            except InputError:
                raise
            except Exception as e:  # noqa: BLE001 - a run that fails keeps failing: report, go on
                failed += 1
                sys.stderr.write(f"\ncampaign: {fut.key} failed: {type(e).__name__}: {e}\n")
                continue
            plan.rows.extend(new)
            batches.add(new)
            plan.done += 1
            if bar is not None:
                bar.update(1)
            if on_progress is not None:
                on_progress(CampaignProgress(done=plan.done, total=plan.total, new_rows=new,
                                             elapsed_s=time.perf_counter() - t0, dashboard=dash,
                                             failed=failed, all_rows=plan.rows, n_rows=len(plan.rows)))
        if cancel.is_set():
            client.cancel(futures)
    finally:
        finished.set()
        batches.flush()
    writer.compact()
    return failed
