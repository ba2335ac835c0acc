"""Load: browser sessions fitting at once on one app server.

A dedicated server started as README says, ``workbench serve`` (``panel
serve apps/recon.py`` with the allocator settings of
``workbench.app.serving.SERVER_ALLOCATOR_ENV``; its memory is this test's
alone), with short session clean-up times. N headless-chromium pages each
upload their own telemetry (the sample case simulated with N noise
realisations), type the same small fit settings and run at the same time. Checked:
every run finishes; each page's Result JSON names its own upload and equals,
bit for bit, the library's own fit of that file with the settings recorded in
the JSON (so no session saw another's data); after the pages close, the
server destroys the N sessions: a probe session finds itself the only
app session alive (after each round of N), and the server's
memory, both in use (malloc's bytes) and resident (RSS), is back at its
level after a warm-up session. The figures, with the per-session fit time
against a single session, go to test-artifacts/load_figures.txt.

The suite runs two sessions in one round; the full load test, five
sessions in two rounds (a leak per session would also show as growth from
one round to the next), is
``WORKBENCH_LOAD_SESSIONS=5 WORKBENCH_LOAD_ROUNDS=2 pytest --full tests/test_load.py``.
"""

import json
import os
import re
import time
import urllib.request
from pathlib import Path

import pytest
from helpers import process_environ, served_app
from test_app_browser import ARTIFACTS, CHROMIUM, CHROMIUM_ARGS, fast_settings, upload, wait_text

from workbench.app.serving import allocator_differences, rss_mb

pytestmark = pytest.mark.browser

ROOT = Path(__file__).resolve().parents[1]
#: Sessions at once, and rounds of them (the full test: 5 and 2).
N_SESSIONS = int(os.environ.get("WORKBENCH_LOAD_SESSIONS", "2"))
N_ROUNDS = int(os.environ.get("WORKBENCH_LOAD_ROUNDS", "1"))
#: Short fits (the default Sun-vector start; DE, if it falls back, of 40
#: generations): each must only finish (any verdict), so that the results can be
#: compared with the library's own fits of the same settings.
SETTINGS = {"Max generations": 40}


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    log = tmp_path_factory.mktemp("load") / "serve.log"
    env = dict(os.environ, BOKEH_LOG_LEVEL="info", WORKBENCH_LOG_LEVEL="info")
    with served_app(log, env, panel_args=["--liveness", "--check-unused-sessions", "1000",
                                          "--unused-session-lifetime", "1000"]) as srv:
        yield srv


def write_uploads(folder):
    """The sessions' telemetry: the sample case simulated with N_SESSIONS noise realisations."""
    from workbench.io.case import load_case
    from workbench.io.telemetry import write_telemetry_csv
    from workbench.simulation import simulate
    case = load_case(ROOT / "data" / "aist-like" / "case.toml")
    paths = []
    for i in range(N_SESSIONS):
        sim = simulate(case, seed=100 + i, noise_sigma=0.01)
        paths.append(Path(folder) / f"load_{i}.csv")
        write_telemetry_csv(paths[-1], sim.t_s, sim.currents, sim.columns, sim.epoch)
    return paths


@pytest.fixture(scope="module")
def uploads(tmp_path_factory):
    return write_uploads(tmp_path_factory.mktemp("uploads"))


def prepare(browser, url, paths, seed0):
    """A page per upload, each with its telemetry and the fit settings typed in (seeds from
    ``seed0``); the pages load at once, then each is set up in turn."""
    pages = []
    for _ in paths:
        ctx = browser.new_context(viewport={"width": 1280, "height": 800})
        pg = ctx.new_page()
        pg.set_default_timeout(90000)
        pg.goto(url, timeout=120000, wait_until="commit")
        pages.append((ctx, pg))
    for i, ((_, pg), path) in enumerate(zip(pages, paths, strict=True)):
        pg.get_by_role("button", name="▶ Run fit").wait_for(timeout=120000)
        upload(pg, path, re.compile(re.escape(path.name) + r": 69 samples"))
        fast_settings(pg, start=None, Seed=seed0 + i, **SETTINGS)      # the default start: each fit in seconds
    return pages


def result_json(pg):
    with pg.expect_download(timeout=60000) as dl:
        pg.get_by_text("Result JSON", exact=True).click()
    return json.loads(Path(dl.value.path()).read_text())


def run_round(browser, url, uploads, seed0):
    """The pages (one per upload) start their fits at once; returns (pages, start time)."""
    pages = prepare(browser, url, uploads, seed0)
    t0 = time.monotonic()
    for _, pg in pages:
        pg.get_by_role("button", name="▶ Run fit").click()
    return pages, t0


MEMORY_LINE = re.compile(r"new session: (?P<alive>\d+) app sessions alive; memory: RSS (?P<rss>[\d.]+) MB, "
                         r"malloc used (?P<used>[\d.]+) MB, malloc free (?P<free>[\d.]+) MB")


def probe(server, timeout=120):
    """A probe session, made again until it finds itself the only app session alive; its
    memory line. The probe is the app's page fetched over HTTP: the server builds the
    session (no browser connects, so its 1 s lifetime ends it), and the app, on that new
    session, collects garbage, trims the heap and logs how many app sessions are alive and
    its memory (``workbench.app.serving.memory_figures``) at that moment. A closed session
    left alive keeps the count above one, up to the deadline."""
    url = f"http://127.0.0.1:{server['port']}/recon"
    deadline = time.monotonic() + timeout
    while True:
        # a closed session lasts 1 s unused and is ended by the check every 1 s (and so is
        # an earlier probe)
        time.sleep(2.5)
        before = len(MEMORY_LINE.findall(server["log"].read_text(errors="replace")))
        with urllib.request.urlopen(url, timeout=120) as r:
            r.read()
        lines = list(MEMORY_LINE.finditer(server["log"].read_text(errors="replace")))
        assert len(lines) > before, "the probe session logged no memory line"
        if int(lines[-1]["alive"]) == 1 or time.monotonic() > deadline:
            return lines[-1]


def close_and_probe(server, pages):
    """Close the pages, then probe until the probe session is the only one alive: its
    figures, the server's RSS among them (read by the app with the heap just trimmed,
    the probe session the only one alive), at that state."""
    for ctx, _ in pages:
        ctx.close()
    m = probe(server)
    return {"alive": int(m["alive"]), "rss_mb": float(m["rss"]),
            "malloc_used_mb": float(m["used"]), "malloc_free_mb": float(m["free"])}


def test_sessions_fit_at_once_each_with_its_own_result_and_the_memory_comes_back(server, uploads, tmp_path):
    from playwright.sync_api import sync_playwright

    from workbench.io.case import case_from_dict
    from workbench.io.telemetry import read_telemetry_csv
    from workbench.methods import reconstruct

    if not CHROMIUM.exists():
        pytest.fail("Debian's chromium is missing: scripts/test.sh installs it with apt-get")
    pid = server["proc"].pid
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            # warm-up: one session alone (compiles, fills caches); its fit time is the reference
            ((ctx, pg),) = prepare(browser, server["url"], uploads[:1], seed0=1)
            t0 = time.monotonic()
            pg.get_by_role("button", name="▶ Run fit").click()
            wait_text(pg, re.compile(r"Finished after \d+ generations"), timeout=300)
            single_s = time.monotonic() - t0
            warm = close_and_probe(server, [(ctx, pg)])

            # round 1: all at once, each result checked below
            pages, t0 = run_round(browser, server["url"], uploads, seed0=10)
            peak_mb = rss_mb(pid)
            docs = []
            for i, (_, pg) in enumerate(pages):
                try:
                    wait_text(pg, re.compile(r"Finished after \d+ generations"), timeout=900)
                except Exception:
                    # what the page showed instead (only then: a busy page takes long to draw)
                    ARTIFACTS.mkdir(exist_ok=True)
                    pg.screenshot(path=str(ARTIFACTS / f"load_session_{i}.png"))
                    raise
                peak_mb = max(peak_mb, rss_mb(pid))
                docs.append(result_json(pg))
            all_s = time.monotonic() - t0
            probes = {"warm-up": warm, "round 1": close_and_probe(server, pages)}

            # further rounds: a leak per session would show as growth from round to round
            for k in range(2, N_ROUNDS + 1):
                pages, _ = run_round(browser, server["url"], uploads, seed0=10 * k)
                for _, pg in pages:
                    wait_text(pg, re.compile(r"Finished after \d+ generations"), timeout=900)
                peak_mb = max(peak_mb, rss_mb(pid))
                probes[f"round {k}"] = close_and_probe(server, pages)
        finally:
            browser.close()
    figures = (f"single session fit {single_s:.1f} s; {N_SESSIONS} at once: {all_s:.1f} s in all, "
               f"{all_s / N_SESSIONS:.1f} s per session; server RSS peak {peak_mb:.0f} MB; after "
               + "; ".join(f"{k} closed: RSS {v['rss_mb']:.0f} MB, malloc used {v['malloc_used_mb']:.1f} MB, "
                           f"malloc free {v['malloc_free_mb']:.1f} MB, "
                           f"app sessions alive {v['alive']}" for k, v in probes.items()))
    print(figures)
    ARTIFACTS.mkdir(exist_ok=True)
    (ARTIFACTS / "load_figures.txt").write_text(figures + "\n")
    assert server["proc"].poll() is None, "the server died"
    for path, doc in zip(uploads, docs, strict=True):
        assert doc["case"]["telemetry"]["file"] == path.name
        # the library's own fit of this file with the settings the JSON records
        case = case_from_dict(doc["case"], source="result", base_dir=path.parent)
        tel = read_telemetry_csv(path, case.panel_columns, epoch=case.start)
        own = reconstruct(case, telemetry=tel)
        assert own.J == doc["J"], (path.name, own.J, doc["J"])
    assert len({d["J"] for d in docs}) == N_SESSIONS
    # every closed session's app object was released (the registry lives in
    # workbench.app.serving, imported once per server process, so it sees them all)
    assert [v["alive"] for v in probes.values()] == [1] * (N_ROUNDS + 1), "closed sessions still alive"
    # the session-destroyed callbacks ran (Bokeh clears the app script's
    # globals before calling them; a failing one is only logged)
    failed = [ln for ln in server["log"].read_text(errors="replace").splitlines()
              if "on_session_destroyed callback" in ln]
    assert not failed, failed[0]
    # What the closed sessions made is all given back. In use: malloc's
    # bytes (under PYTHONMALLOC=malloc every Python object and numpy buffer)
    # within 3 MB of the warm-up level (five open sessions hold some 27 MB
    # more, measured). Resident: within 10 MB (4-5 MB measured after either
    # round; with the default allocators 47-53 MB, with PYTHONMALLOC alone
    # 14-21 MB: memory freed but kept mapped by the allocators;
    # benchmarks/serve_memory.py).
    assert not allocator_differences(process_environ(pid)), \
        "the server runs without workbench serve's allocator settings"
    for k in [k for k in probes if k != "warm-up"]:
        grown = probes[k]["malloc_used_mb"] - warm["malloc_used_mb"]
        assert grown < 3.0, f"{grown:.1f} MB more malloc'd memory in use after {k} closed"
        grown = probes[k]["rss_mb"] - warm["rss_mb"]
        assert grown < 10.0, f"the server's RSS is {grown:.1f} MB above warm-up after {k} closed"
