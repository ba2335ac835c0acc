"""Faults: a killed Dask worker, SIGINT / SIGTERM, atomic writes.

* A worker process SIGKILLed in the middle of a campaign run: the scheduler
  reschedules its runs on the surviving / restarted worker and the campaign
  ends with every (run, variant) row exactly once (a stand-in study whose
  runs sleep, so the kill lands while tasks are in flight).
* ``workbench montecarlo`` (a subprocess, a tiny method-S case) interrupted
  by SIGINT (to the process, and to its whole group as Ctrl-C does) and by
  SIGTERM: exit status 130 / 143 with one line on stderr,
  no process of its group left (the local cluster is closed), a readable
  Parquet file with whole runs only, no temporary file; a rerun resumes and
  the final table equals the uninterrupted campaign's, none lost or
  duplicated.
* The writers (Parquet rows, JSON, text) go through a temporary file and
  ``os.replace``: a writer that fails half-way leaves the old file intact and
  no temporary behind, and a reader polling while a writer rewrites the file
  never sees a partial one.
"""

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from helpers import shrunk_study_case_text

from workbench import campaign
from workbench.campaign import (
    ERROR_COLUMNS,
    Study,
    Variant,
    draw_initial_state,
    read_results,
    register_study,
    run_campaign,
    write_results,
)
from workbench.io import atomic as io_util
from workbench.io.case import load_case

ROOT = Path(__file__).resolve().parent.parent
STUDY_CASE = ROOT / "data" / "aist-like" / "montecarlo.toml"
VOLATILE = {"worker", "wall_s", "sim_wall_s"}


# --------------------------------------------------------------------------
# a worker killed mid-campaign


def _slow_run(case, state, variants, *, run, seed, noise_sigma):
    # a stand-in study: 0.6 s of "work", errors a known function of the draw
    time.sleep(0.6)
    return [dict(run=run, variant=v.name, method=case.method, seed=seed,
                 worker=f"pid:{os.getpid()}",
                 **{c: state["wx"] * (i + 1) for i, (c, _, _) in enumerate(ERROR_COLUMNS)})
            for v in variants]


@pytest.fixture()
def fault_study():
    import cloudpickle
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    study = register_study(Study(method="faults", run=_slow_run, default_variants=("a", "b"),
                                 variants={"a": Variant("a", "test", lambda c: c),
                                           "b": Variant("b", "test", lambda c: c)},
                                 max_rate_deg_s=1.0, duration_s=600.0))
    yield study
    campaign.STUDIES.pop("faults", None)
    cloudpickle.unregister_pickle_by_value(sys.modules[__name__])


def test_killed_worker_is_survived(fault_study, tmp_path):
    from distributed import Client, LocalCluster
    runs = 12
    case = load_case(STUDY_CASE).replace(method="faults")
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                           dashboard_address=":0")
    client = Client(cluster)
    killed = {}

    def on_progress(p):
        if killed or p.done < 2:
            return
        # kill a worker that is busy right now (SIGKILL: no clean-up)
        pids = client.run(os.getpid)
        busy = {w: ks for w, ks in client.processing().items() if ks}
        w = sorted(busy)[0]
        killed.update(pid=pids[w], keys=list(busy[w]))
        os.kill(pids[w], signal.SIGKILL)

    try:
        out = tmp_path / "killed-worker.parquet"
        df = run_campaign(case, runs, out, client=client, progress=False, on_progress=on_progress,
                          retries=2)
    finally:
        client.close()
        cluster.close()
    assert killed, "no worker was killed"
    final, _ = read_results(out)
    # every (run, variant) exactly once, and the values are those of the draw
    assert len(final) == 2 * runs == len(df)
    assert not final.duplicated(["run", "variant"]).any()
    assert sorted(set(final.run)) == list(range(runs))
    want = [draw_initial_state(case.de.seed, k)["wx"] for k in range(runs)]
    got = final[final.variant == "a"].sort_values("run").psi_err_deg.to_numpy()
    assert np.allclose(got, want, rtol=0, atol=0)
    # the runs the killed worker held were retried elsewhere and recorded once
    lost = {int(k.split("-")[2]) for k in killed["keys"]}
    assert lost
    redone = final[final.run.isin(lost)]
    assert len(redone) == 2 * len(lost)
    assert (redone.worker != f"pid:{killed['pid']}").all()


# --------------------------------------------------------------------------
# SIGINT / SIGTERM through the CLI

TINY_RUNS = 10


def tiny_case_text():
    """The method-S study case on a 5-minute arc with a tiny DE (a run takes
    about a second once numba's cache is warm)."""
    return shrunk_study_case_text(300, population=12, patience=2, max_generations=4, min_generations=2,
                                  polish=False)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    d = tmp_path_factory.mktemp("faults")
    p = d / "tiny.toml"
    p.write_text(tiny_case_text())
    from distributed import Client, LocalCluster
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                           dashboard_address=":0", env={"NUMBA_NUM_THREADS": "1"})
    client = Client(cluster)
    ref = d / "ref.parquet"
    df = run_campaign(load_case(p), TINY_RUNS, ref, variants=["albedo"], client=client, progress=False)
    yield {"case": p, "client": client, "ref": df}
    client.close()
    cluster.close()


def _rows(df):
    df = df.drop(columns=[c for c in VOLATILE if c in df]).sort_values(["run", "variant"])
    return df.reset_index(drop=True)


def _group_alive(pgid):
    try:
        os.killpg(pgid, 0)
        return True
    except ProcessLookupError:
        return False


@pytest.mark.slow
@pytest.mark.parametrize("sig, code, name, group", [
    (signal.SIGINT, 130, "SIGINT", False),     # kill -INT PID
    (signal.SIGINT, 130, "SIGINT", True),      # Ctrl-C in a terminal: the whole process group
    (signal.SIGTERM, 143, "SIGTERM", False),
])
def test_interrupted_campaign_exits_cleanly_and_resumes(tiny, tmp_path, sig, code, name, group):
    out = tmp_path / f"{name}.parquet"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    cmd = [sys.executable, "-m", "workbench", "montecarlo", str(tiny["case"]), "--runs", str(TINY_RUNS),
           "--variants", "albedo", "--workers", "1", "--out", str(out), "--quiet", "--dashboard", ":0"]
    # its own process group, so the test can see that no worker outlives it
    proc = subprocess.Popen(cmd, env=env, cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    deadline = time.monotonic() + 180
    try:
        while not (out.exists() and len(read_results(out)[0]) >= 1):
            assert proc.poll() is None, "the campaign ended before the signal: " + proc.stderr.read()
            assert time.monotonic() < deadline, "no rows after 180 s"
            time.sleep(0.1)
        if group:
            # the workers get it too: they start with SIGINT ignored and must
            # not print a traceback each
            os.killpg(proc.pid, sig)
        else:
            proc.send_signal(sig)       # to the CLI process only, as `kill` would
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)
    assert proc.returncode == code, stderr
    lines = [ln for ln in stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith(f"workbench: {name}: campaign stopped"), stderr
    assert "Traceback" not in stderr
    # the local cluster went down with it: nothing of its process group is left
    t = time.monotonic()
    while _group_alive(proc.pid) and time.monotonic() - t < 20:
        time.sleep(0.2)
    assert not _group_alive(proc.pid), "a worker process outlived the campaign"
    before, _ = read_results(out)
    assert 1 <= len(before) < TINY_RUNS and not before.duplicated(["run", "variant"]).any()
    assert not [f for f in os.listdir(tmp_path) if f.endswith(".tmp")]
    # the rows kept are the uninterrupted campaign's rows
    ref = _rows(tiny["ref"])
    pd.testing.assert_frame_equal(_rows(before), ref[ref.run.isin(before.run)].reset_index(drop=True),
                                  check_exact=False, rtol=1e-9, atol=1e-12)
    # rerun: only the missing runs are computed; nothing lost or duplicated
    seen = []
    run_campaign(load_case(tiny["case"]), TINY_RUNS, out, variants=["albedo"], client=tiny["client"],
                 progress=False, on_progress=seen.append)
    assert len(seen) == TINY_RUNS - len(before)
    final, _ = read_results(out)
    assert len(final) == TINY_RUNS and not final.duplicated(["run", "variant"]).any()
    pd.testing.assert_frame_equal(_rows(final), ref, check_exact=False, rtol=1e-9, atol=1e-12)


# --------------------------------------------------------------------------
# atomic writes


def _table(n):
    return pd.DataFrame({"run": np.arange(n), "variant": ["a"] * n, "x": np.linspace(0, 1, n)})


def test_failed_parquet_write_leaves_the_old_file(tmp_path, monkeypatch):
    import pyarrow.parquet as pq
    out = tmp_path / "c.parquet"
    write_results(_table(5), out, {"method": "solar"})
    real = pq.write_table

    def half_then_fail(table, where, **kw):
        # write a truncated file where the writer was pointed, then die
        real(table, where, **kw)
        with open(where, "r+b") as f:
            f.truncate(os.path.getsize(where) // 2)
        raise OSError("disk full (simulated)")

    monkeypatch.setattr(pq, "write_table", half_then_fail)
    with pytest.raises(OSError, match="disk full"):
        write_results(_table(500), out, {"method": "solar"})
    monkeypatch.undo()
    df, meta = read_results(out)
    assert len(df) == 5 and meta == {"method": "solar"}
    assert os.listdir(tmp_path) == ["c.parquet"]


def test_failed_json_write_leaves_the_old_file(tmp_path, monkeypatch):
    out = tmp_path / "result.json"
    io_util.write_json_atomic(out, {"J": 1.0})

    # a document that cannot be serialised half-way: the target is untouched
    with pytest.raises(ValueError):
        io_util.write_json_atomic(out, {"J": 2.0, "bad": float("nan")})
    assert json.loads(out.read_text()) == {"J": 1.0}
    assert os.listdir(tmp_path) == ["result.json"]
    # and a write interrupted before the swap (a signal between write and
    # rename) likewise: the temporary is removed
    def interrupted(*a, **kw):
        raise KeyboardInterrupt
    monkeypatch.setattr(io_util.os, "replace", interrupted)
    with pytest.raises(KeyboardInterrupt):
        io_util.write_json_atomic(out, {"J": 3.0})
    monkeypatch.undo()
    assert json.loads(out.read_text()) == {"J": 1.0}
    assert os.listdir(tmp_path) == ["result.json"]


def test_reader_never_sees_a_partial_file(tmp_path):
    # a writer rewrites the file with growing tables while a reader polls it:
    # every read is a complete table of one of the written sizes
    out = tmp_path / "c.parquet"
    js = tmp_path / "r.json"
    write_results(_table(1), out, {"method": "solar"})
    io_util.write_json_atomic(js, {"n": 0, "pad": [0] * 10})
    stop = threading.Event()
    errors = []

    def writer():
        try:
            for n in range(2, 400, 3):
                write_results(_table(n), out, {"method": "solar", "n": n})
                io_util.write_json_atomic(js, {"n": n, "pad": list(range(20 * n))})
        except BaseException as e:  # noqa: BLE001 - any failure of the thread is reported below  # pragma: no cover
            errors.append(e)
        finally:
            stop.set()

    th = threading.Thread(target=writer)
    th.start()
    reads = 0
    while not stop.is_set():
        df, meta = read_results(out)
        assert len(df) == meta.get("n", 1)
        doc = json.loads(js.read_text())
        assert len(doc["pad"]) == (20 * doc["n"] if doc["n"] else 10)
        reads += 1
    th.join()
    assert not errors and reads > 5
    assert sorted(os.listdir(tmp_path)) == ["c.parquet", "r.json"]
