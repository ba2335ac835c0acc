"""The app's Campaign tab: progress, Stop, the results kept, the download, its messages.

In-process: a :class:`~workbench.app.campaign_tab.CampaignTab` on a tiny
method-S case (5-minute arc, 6 free parameters, a DE of 4 generations) runs
on a one-worker local Dask cluster through the ``CampaignSession.client``
hook; outside ``panel serve`` the page updates run at once in the campaign
thread, so each state the tab shows can be recorded. The cluster's start-up
is held on an event where a test needs to press Stop during it. In a
browser (``browser``): a 2-run quick campaign, then a second one stopped at
once, on the served app.
"""

import contextlib
import io
import re
import threading
from pathlib import Path

import pandas as pd
import pytest
from helpers import shrunk_study_case_text

from workbench.app import campaign_session
from workbench.app.campaign_tab import CampaignTab
from workbench.app.session_loop import SessionLoop
from workbench.campaign import read_results
from workbench.io.case import load_case

ROOT = Path(__file__).resolve().parent.parent
ARTIFACTS = ROOT / "test-artifacts"
#: How long a state may take to come on a loaded machine (s).
DEADLINE_S = 300
KEY = ["run", "variant"]


@pytest.fixture(scope="module")
def tiny_case(tmp_path_factory):
    p = tmp_path_factory.mktemp("app-campaign") / "tiny.toml"
    p.write_text(shrunk_study_case_text(300, population=12, patience=2, max_generations=4, min_generations=2,
                                        polish=False))
    return load_case(p)


@pytest.fixture(scope="module")
def client():
    from distributed import Client, LocalCluster
    cluster = LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                           dashboard_address=":0", env={"NUMBA_NUM_THREADS": "1"})
    c = Client(cluster)
    yield c
    c.close()
    cluster.close()


def make_tab(case, client, runs):
    """A Campaign tab (not served) on ``case``: ``runs`` runs of the variant albedo, the case's own DE."""
    tab = CampaignTab(lambda: case, SessionLoop())
    tab.session.client = client
    tab.w_runs.value = runs
    tab.w_workers.value = 1
    tab.w_variants.value = ["albedo"]
    tab.w_quick.value = False
    return tab


def record_states(tab):
    """Record (phase, runs done, status line) after each page update of ``tab``."""
    seen = []
    refresh = tab.refresh

    def recording():
        refresh()
        st = tab.session.drain()
        seen.append((st.phase, st.done, tab.status.object))
    tab.refresh = recording
    return seen


def run_to_end(tab):
    tab.w_start.clicks += 1
    assert not tab.message.visible, tab.message.object
    assert tab.session.wait(DEADLINE_S), "the campaign did not end"
    tab.refresh()


def downloaded(tab, folder):
    """The rows and settings of the tab's Parquet download."""
    data = tab._download().read()
    assert data[:4] == b"PAR1"
    path = folder / "downloaded.parquet"
    path.write_bytes(data)
    return read_results(path)


@contextlib.contextmanager
def held_start_up(monkeypatch, fail=None):
    """The campaign's cluster comes up only when the yielded event is set (then raises ``fail`` if given)."""
    release = threading.Event()
    real = campaign_session.dask_client

    @contextlib.contextmanager
    def slow_cluster(client=None, **kw):
        assert release.wait(DEADLINE_S)
        if fail is not None:
            raise fail
        with real(client, **kw) as c:
            yield c
    monkeypatch.setattr(campaign_session, "dask_client", slow_cluster)
    try:
        yield release
    finally:
        release.set()       # never leave the campaign thread waiting


@pytest.fixture(scope="module")
def finished(tiny_case, client):
    """A tab that ran a finished 2-run campaign, with the states it showed on the way."""
    tab = make_tab(tiny_case, client, 2)
    seen = record_states(tab)
    run_to_end(tab)
    return {"tab": tab, "seen": seen, "rows": tab.session.drain().results.rows.copy()}


def test_time_left_is_estimated_once_a_run_has_finished(finished):
    seen = finished["seen"]
    running = [(done, text) for phase, done, text in seen if phase == "running"]
    assert any(done == 0 for done, _ in running), seen
    for done, text in running:
        if done == 0:
            assert "time left: estimating..." in text, text
        else:
            assert re.search(r"time left: about \d+:\d\d", text), text
    assert any(done == 1 for done, _ in running), seen
    phase, done, text = seen[-1]
    assert phase == "finished" and "**Finished**: 2 of 2 runs done" in text and "elapsed" in text
    tab = finished["tab"]
    assert tab.progress.value == 2 and tab.progress.max == 2


def test_stop_during_start_up_keeps_the_previous_results_and_their_download(finished, monkeypatch, tmp_path):
    tab, before = finished["tab"], finished["rows"]
    table = tab.table.object
    with held_start_up(monkeypatch) as release:
        tab.w_start.clicks += 1
        assert tab.session.drain().phase == "starting"
        assert "**Starting**" in tab.status.object and tab.progress.value == -1
        # the previous campaign's rows stay on screen and downloadable meanwhile
        assert tab.table.object == table and not tab.w_download.disabled
        assert tab.results_note.visible
        tab.w_stop.clicks += 1
        assert "**Stopping**" in tab.status.object and tab.w_stop.disabled
        release.set()
        assert tab.session.wait(DEADLINE_S)
    tab.refresh()
    assert tab.status.object == ("**Stopped before any run finished**: nothing new; "
                                 "the previous results are kept.")
    assert tab.table.object == table and not tab.w_download.disabled and not tab.w_start.disabled
    df, meta = downloaded(tab, tmp_path)
    assert len(df) == 2 and meta["variants"] == ["albedo"]
    pd.testing.assert_frame_equal(df.sort_values(KEY).reset_index(drop=True),
                                  before.sort_values(KEY).reset_index(drop=True), check_dtype=False)


def test_stopped_campaign_says_stopped_with_the_runs_kept(tiny_case, client, tmp_path):
    tab = make_tab(tiny_case, client, 3)
    notify = tab._notify

    def stop_after_the_first_run():
        # in the campaign thread, right after the first row arrived: no other run can be kept
        notify()
        if tab.session.drain().done >= 1:
            tab.session.stop()
    tab._notify = stop_after_the_first_run
    run_to_end(tab)
    st = tab.session.drain()
    assert st.phase == "stopped" and st.done == 1
    assert tab.status.object.startswith("**Stopped: 1 of 3 runs kept**"), tab.status.object
    assert "Finished" not in tab.status.object
    assert tab.progress.value == 1 and tab.progress.max == 3
    df, _ = downloaded(tab, tmp_path)
    assert len(df) == 1 and list(df.run) == list(st.results.rows.run)
    assert "albedo (1 runs)" in tab.plots.objects[0][0].object


def test_download_is_disabled_while_there_are_no_rows(tiny_case, client, monkeypatch):
    tab = make_tab(tiny_case, client, 2)
    assert tab.w_download.disabled and tab._download().read() == b""
    with held_start_up(monkeypatch) as release:
        tab.w_start.clicks += 1
        assert tab.w_download.disabled
        tab.w_stop.clicks += 1
        release.set()
        assert tab.session.wait(DEADLINE_S)
    tab.refresh()
    assert tab.status.object == "**Stopped before any run finished**: nothing new; no results."
    assert tab.w_download.disabled and tab._download().read() == b""


def test_a_failed_campaign_is_reported_in_the_tab_and_the_results_are_kept(finished, monkeypatch):
    tab = finished["tab"]
    with held_start_up(monkeypatch, fail=OSError("no room for the workers")) as release:
        tab.w_start.clicks += 1
        release.set()
        assert tab.session.wait(DEADLINE_S)
    tab.refresh()
    assert tab.session.drain().phase == "failed"
    assert tab.status.object.startswith("**Failed**") and "the previous results are kept" in tab.status.object
    assert tab.message.visible and tab.message.object == "The campaign failed: OSError: no room for the workers"
    assert not tab.w_download.disabled and not tab.w_start.disabled


@pytest.mark.parametrize("setting, value, words", [
    ("w_runs", None, "runs: give a whole number from 1 to 400 (got None)"),
    ("w_runs", 0, "runs: give a whole number from 1 to 400 (got 0)"),
    ("w_workers", 0, "worker processes: give a whole number from 1 to"),
    ("w_variants", [], "variants: tick at least one model variant"),
])
def test_bad_settings_are_one_line_in_the_tab_naming_the_field(tiny_case, setting, value, words):
    tab = make_tab(tiny_case, None, 2)
    getattr(tab, setting).value = value
    tab.w_start.clicks += 1
    assert tab.message.visible and tab.message.object.startswith(words), tab.message.object
    assert "\n" not in tab.message.object and not tab.session.running and not tab.w_start.disabled


def test_a_case_without_a_study_disables_run_and_says_why(tiny_case):
    tab = make_tab(tiny_case, None, 2)
    tab.show_case(load_case(ROOT / "data" / "birds-uguisu" / "case.toml"))
    assert tab.w_start.disabled and tab.message.visible
    assert "no Monte Carlo study for the free-tumbler model" in tab.message.object
    tab.show_case(tiny_case)
    assert not tab.w_start.disabled and not tab.message.visible


# --------------------------------------------------------------------------
# in a browser


#: The right edges (px) of the histograms on the page.
_RIGHTS_JS = """() => {
        const out = [];
        function walk(root) { for (const el of root.querySelectorAll('*')) {
            const r = el.classList && el.classList.contains('bk-Figure') ? el.getBoundingClientRect() : null;
            const host = el.getRootNode().host;     // the histograms' grid (a FlexBox)
            if (r && host && host.className.includes('ReactiveHTML')) out.push(Math.round(r.right));
            if (el.shadowRoot) walk(el.shadowRoot); } }
        walk(document); return out; }"""


def _figures_within_width(pg, width):
    """Every histogram lies inside the page's width (none cut off on the right)."""
    rights = pg.evaluate(_RIGHTS_JS)
    return rights, all(r <= width for r in rights)


def _wait_figures(pg, right_beyond=None):
    """Wait until the 8 histograms are on the page and, with ``right_beyond``, the
    rightmost reaches past it (the grid stretched to a wider window): a state."""
    pg.wait_for_function(f"(w) => {{ const out = ({_RIGHTS_JS})(); "
                         "return out.length >= 8 && (w === null || Math.max(...out) > w); }",
                         arg=right_beyond, timeout=DEADLINE_S * 1000)


def _shot(pg, name):
    ARTIFACTS.mkdir(exist_ok=True)
    pg.screenshot(path=str(ARTIFACTS / f"campaign_{name}.png"))


def _shot_histograms(pg, name):
    """A screenshot with the tab scrolled to the end (its histograms), then back to the top."""
    box = pg.get_by_role("button", name="Run campaign").bounding_box()
    pg.mouse.move(box["x"], box["y"] + 300)
    pg.mouse.wheel(0, 3000)
    _shot(pg, name)
    pg.mouse.wheel(0, -3000)




@pytest.mark.browser
def test_stop_at_once_keeps_the_earlier_rows_on_the_page(browser, panel_server):
    from playwright.sync_api import expect
    from test_app_browser import open_app, type_number
    ctx = browser.new_context(viewport={"width": 1280, "height": 800})
    pg = ctx.new_page()
    try:
        open_app(pg, panel_server["url"])
        pg.get_by_text("Campaign", exact=True).first.click()
        type_number(pg, "runs", 2)
        type_number(pg, "worker processes", 1)
        pg.get_by_label("no-albedo", exact=True).uncheck()
        pg.get_by_role("button", name="Run campaign").click()
        pg.get_by_text(re.compile(r"Finished: 2 of 2 runs done")).wait_for(timeout=DEADLINE_S * 1000)
        pg.get_by_text("albedo (2 runs)").wait_for(timeout=60000)
        _wait_figures(pg)        # the figures drawn
        _shot(pg, "finished_1280")
        rights, inside = _figures_within_width(pg, 1280)
        assert len(rights) == 8 and inside, rights
        _shot_histograms(pg, "histograms_1280")
        # a second campaign that cannot end by itself before Stop (400 runs), stopped at once
        type_number(pg, "runs", 400)
        pg.get_by_role("button", name="Run campaign").click()
        pg.get_by_role("button", name="Stop", exact=True).click()
        pg.get_by_text(re.compile(r"Stopped")).first.wait_for(timeout=DEADLINE_S * 1000)
        expect(pg.get_by_role("button", name="Run campaign")).to_be_enabled(timeout=60000)
        shown = pg.get_by_text(re.compile(r"albedo \((\d+) runs\)")).first.inner_text()
        n = int(re.search(r"\((\d+) runs\)", shown).group(1))
        assert pg.get_by_text("Against the published study").count() == 1
        assert "Finished" not in pg.get_by_text(re.compile(r"Stopped")).first.inner_text()
        _shot(pg, "stopped_1280")
        # the download is on and gives the rows shown
        with pg.expect_download(timeout=60000) as dl:
            pg.get_by_text("Results (Parquet)", exact=True).click()
        df = pd.read_parquet(io.BytesIO(Path(dl.value.path()).read_bytes()))
        assert len(df) == n
        pg.set_viewport_size({"width": 1920, "height": 1080})
        _wait_figures(pg, max(rights))      # the grid laid out again, wider
        _shot(pg, "stopped_1920")
        rights, inside = _figures_within_width(pg, 1920)
        assert len(rights) == 8 and inside, rights
        _shot_histograms(pg, "histograms_1920")
    finally:
        ctx.close()
    assert panel_server["proc"].poll() is None, "the server died"
