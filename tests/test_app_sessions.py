"""The run history, the comparison of two runs and the session file.

In-process: the :class:`workbench.app.ReconApp` of one session runs two
small fits of the sample (the sidebar's widgets set as a user would); the
history, the comparison, the session file's round trip and its refusals are
checked on them. Truths used: the order and outcome of the runs as made
here, hand-computed differences, the saved file's own numbers (its JSON read
with :mod:`json`), the original run's model currents and the telemetry bytes
as uploaded.

In the browser (marked ``browser``): a short fit, the session saved through
the download, the page reloaded, the file loaded, the run back in the Runs
tab and in the Result tab.
"""

import copy
import dataclasses
import json
import math
import re
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import panel as pn
import pytest
from bokeh.models import Plot
from helpers import active_tab, open_app, set_fit_widgets, shot

from workbench.app import FitSession, ReconApp
from workbench.app.run_history import (
    FAILED,
    FINISHED,
    NOT_AT_FLOOR,
    STOPPED,
    Run,
    RunHistory,
    comparable,
    compare_parameters,
    residual_series,
)
from workbench.app.session_file import read_session
from workbench.core.errors import InputError
from workbench.io.case import dump_case, load_case

ROOT = Path(__file__).resolve().parent.parent
CASE = ROOT / "data" / "aist-like" / "case.toml"


#: Small fits (the DE budget is not what is tested here), set through the sidebar's widgets.
FAST_DE = {"population": 20, "max_generations": 25, "min_generations": 0, "patience": 8, "tol": 0.0,
           "restarts": 1, "strategy": "published", "polish": True, "seed": 2, "start": "de"}
SHORT_ARC = {"duration_s": 1200.0, "step_s": 20.0}


def _set_fast(app, **de):
    set_fit_widgets(app, {**FAST_DE, **de}, SHORT_ARC)


def _run(app):
    app.w_run.clicks += 1
    assert app.session.wait(240)
    assert app.session.status == "done", app.session.error


@pytest.fixture(scope="module")
def two_runs(telemetry_bytes):
    """A page that ran the sample twice (seeds 2 and 3) on an uploaded file."""
    app = ReconApp()
    app.w_telemetry.filename = "short.csv"
    app.w_telemetry.value = telemetry_bytes
    _set_fast(app)
    _run(app)
    app.w_seed.value = 3
    _run(app)
    assert not app.alert.visible, app.alert.object
    return app


# --------------------------------------------------------------------------
# the history


def test_the_history_lists_the_runs_in_order_with_their_status(two_runs):
    h = two_runs.runs_tab.history
    a, b = h.runs
    # truth: the two runs made above, in that order, with their seeds and outcome
    assert [r.number for r in h] == [1, 2]
    assert [r.result.case.de.seed for r in h] == [2, 3]
    for r in h:
        assert r.case_name == "aist-like" and r.method == "solar"
        assert r.status == (FINISHED if r.result.floor_reached else NOT_AT_FLOOR)
        assert r.J == r.result.J and r.wall_s == r.result.wall_s
        assert load_case(r.case_toml, base_dir=CASE.parent).de.seed == r.result.case.de.seed
        assert r.started_utc.tzinfo is not None and r.started_utc <= datetime.now(UTC)
    assert a.started_utc < b.started_utc
    frame = two_runs.runs_tab.runs_table.value
    assert list(frame["run"]) == [1, 2] and list(frame["plots"]) == ["yes", "yes"]
    # the page compares the last two runs, residuals overlaid one figure per panel
    assert (two_runs.runs_tab.w_a.value, two_runs.runs_tab.w_b.value) == (1, 2)
    titles = [f.object.title.text for f in two_runs.runs_tab.residual_pane.select(pn.pane.Bokeh)]
    assert len(titles) == 6 and all("measured - model" in t for t in titles)
    # ticking rows of the table picks the runs to compare (A the earlier)
    two_runs.runs_tab.runs_table.selection = [1, 0]
    assert (two_runs.runs_tab.w_a.value, two_runs.runs_tab.w_b.value) == (1, 2)
    two_runs.runs_tab.runs_table.selection = [1]
    assert two_runs.runs_tab.w_a.value == 2 and "same run" in two_runs.runs_tab.compare_note.object
    two_runs.runs_tab.w_a.value = 1


def test_a_stopped_failed_and_unconverged_run_get_their_status_and_the_oldest_is_dropped(two_runs):
    r = two_runs.runs_tab.history.runs[0].result
    h = RunHistory(limit=3)
    now = datetime.now(UTC)
    h.add(dataclasses.replace(r, floor_reached=True, cancelled=False), now, "")
    h.add(dataclasses.replace(r, cancelled=True), now, "")
    h.add(None, now, "", error="the fit failed: boom", case_name="aist-like", method="solar")
    h.add(dataclasses.replace(r, floor_reached=False, cancelled=False), now, "")
    assert [x.number for x in h] == [2, 3, 4]
    assert [x.status for x in h] == [STOPPED, FAILED, NOT_AT_FLOOR]
    assert "Run #1 was dropped" in h.note and "last 3" in h.note
    assert h.get(3).message == "the fit failed: boom" and math.isnan(h.get(3).J)
    assert h.frame()["plots"].tolist() == ["yes", "none (failed)", "yes"]


# --------------------------------------------------------------------------
# the comparison


def _run_with(number, parameters, case="c", method="solar"):
    return Run(number=number, case_name=case, method=method, started_utc=datetime.now(UTC), status=FINISHED,
               J=1.0, wall_s=1.0, case_toml="", result_doc={"parameters": parameters})


def test_the_comparison_columns_equal_hand_computation():
    a = _run_with(1, {"wx": {"value": math.radians(0.20), "sigma": math.radians(0.03)},
                      "lambda": {"value": 0.8, "fixed": True},
                      "k_a": {"value": 0.0, "fixed": True}})
    b = _run_with(2, {"wx": {"value": math.radians(0.25), "sigma": math.radians(0.04)},
                      "lambda": {"value": 0.9, "sigma": 0.05},
                      "k_a": {"value": 0.0, "fixed": True}})
    t = compare_parameters(a, b).set_index("parameter")
    # wx in deg/s: 0.25 - 0.20 = 0.05 over sqrt(0.03^2 + 0.04^2) = 0.05 -> 1
    assert t.loc["wx", "A"] == pytest.approx(0.20, rel=1e-12) and t.loc["wx", "unit"] == "deg/s"
    assert t.loc["wx", "sigma B"] == pytest.approx(0.04, rel=1e-12)
    assert t.loc["wx", "B - A"] == pytest.approx(0.05, rel=1e-12)
    assert t.loc["wx", "(B - A) / sigma"] == pytest.approx(1.0, rel=1e-12)
    # lambda fixed in A (sigma 0): 0.1 / 0.05 = 2
    assert math.isnan(t.loc["lambda", "sigma A"])
    assert t.loc["lambda", "(B - A) / sigma"] == pytest.approx(2.0, rel=1e-12)
    # fixed in both: no sigma to compare by
    assert t.loc["k_a", "B - A"] == 0.0 and math.isnan(t.loc["k_a", "(B - A) / sigma"])
    assert list(t.index) == ["wx", "lambda", "k_a"]


def test_runs_of_different_cases_or_methods_are_compared_by_parameters_only():
    p = {"wx": {"value": 0.0, "sigma": 1.0}}
    ok, note = comparable(_run_with(1, p, case="a"), _run_with(2, p, case="b"))
    assert not ok and "Different cases" in note and "parameters only" in note
    ok, note = comparable(_run_with(1, p, method="solar"), _run_with(2, p, case="c", method="gnss"))
    assert not ok and "Different methods" in note


# --------------------------------------------------------------------------
# the session file


def test_save_then_load_gives_the_same_case_telemetry_and_results(two_runs, telemetry_bytes):
    src = two_runs.session
    text = src.session_file(two_runs.runs_tab.history)
    saved = json.loads(text)
    shown = []
    app = ReconApp(case_name="gnss-demo")      # another case: all of it must be replaced
    page_show = app.runs_tab.on_show
    app.runs_tab.on_show = lambda r, started: (shown.append(r), page_show(r, started))
    app.runs_tab.w_load.filename = "mine.wbsession.json"
    app.runs_tab.w_load.value = text.encode()
    assert not app.alert.visible, app.alert.object
    s = app.session
    assert dump_case(s.case) == dump_case(src.case)
    assert s.telemetry_bytes == telemetry_bytes and s.telemetry_name == "short.csv" and s.telemetry_uploaded
    assert app.w_population.value == FAST_DE["population"]     # the cards show the loaded case
    runs = app.runs_tab.history.runs
    assert [r.number for r in runs] == [1, 2]
    for run, orig, doc in zip(runs, two_runs.runs_tab.history.runs, saved["runs"], strict=True):
        r, o = run.result, orig.result
        assert run.loaded and run.status == orig.status and run.case_toml == orig.case_toml
        # truth: the file's own numbers
        for n, e in doc["result"]["parameters"].items():
            assert r.values[n] == pytest.approx(e["value"], rel=1e-12, abs=1e-15), n
            if not e.get("fixed"):
                assert r.sigma[n] == pytest.approx(e["sigma"], rel=1e-12), n
        assert r.message == o.message and r.floor_reached == o.floor_reached and r.J == o.J
        # truth: the original run's model (evaluated at the same estimate, no search)
        np.testing.assert_allclose(r.model_raw, o.model_raw, rtol=0, atol=1e-9)
        np.testing.assert_allclose(r.model_grid, o.model_grid, rtol=0, atol=1e-9)
        np.testing.assert_allclose(r.q, o.q, rtol=0, atol=1e-9)
    # a loaded run is shown again in the Result tab, and its downloads are of it
    app.runs_tab.w_show_b.clicks += 1
    assert shown == [runs[1].result] and app.tabs.active == 2
    assert json.loads(s.result_json())["parameters"] == saved["runs"][1]["result"]["parameters"]
    assert "seed = 3" in s.case_toml()


def _bad_files(text):
    doc = json.loads(text)
    version = copy.deepcopy(doc)
    version["version"] = 99
    no_toml = copy.deepcopy(doc)
    del no_toml["case"]["toml"]
    no_free = copy.deepcopy(doc)
    del no_free["runs"][1]["result"]["free"]
    cut = copy.deepcopy(doc)
    cut["files"][0]["base64"] = cut["files"][0]["base64"][:-8]
    bad_case = copy.deepcopy(doc)
    bad_case["case"]["toml"] = bad_case["case"]["toml"].replace("population = 20", "population = 2")
    return [
        (text[: len(text) // 2], r"not a complete session file \(invalid JSON"),
        (json.dumps(version), r"key version: version 99 is not supported"),
        (json.dumps(no_toml), r"key case\.toml: missing"),
        (json.dumps(no_free), r"key runs\[1\]\.result\.free: missing"),
        (json.dumps(cut), r"does not match its sha256"),
        (json.dumps(bad_case), r"\[de\]\.population"),
    ]


def test_bad_session_files_are_refused_with_the_key_and_change_nothing(two_runs):
    text = two_runs.session.session_file(two_runs.runs_tab.history)
    app = two_runs
    before = (dump_case(app.session.case), app.session.telemetry_bytes,
              [r.number for r in app.runs_tab.history], app.runs_tab.runs_table.value.copy())
    for i, (bad, message) in enumerate(_bad_files(text)):
        name = f"bad{i}.wbsession.json"
        with pytest.raises(InputError, match=message):
            FitSession().load_session_file(bad.encode(), name)
        app.runs_tab.w_load.filename = name
        app.runs_tab.w_load.value = bad.encode()
        # one line naming the file and the place
        assert app.alert.visible and name in app.alert.object and "\n" not in app.alert.object
        assert re.search(message, app.alert.object), app.alert.object
        assert dump_case(app.session.case) == before[0] and app.session.telemetry_bytes == before[1]
        assert [r.number for r in app.runs_tab.history] == before[2]
        assert app.runs_tab.runs_table.value.equals(before[3])
    # the page still works: a good file loads
    app.runs_tab.w_load.filename = "good.wbsession.json"
    app.runs_tab.w_load.value = text.encode()
    assert not app.alert.visible


def test_a_session_file_is_read_with_every_run_and_the_telemetry_it_names(two_runs, telemetry_bytes):
    doc = read_session(two_runs.session.session_file(two_runs.runs_tab.history).encode(), "s.wbsession.json")
    assert doc.telemetry.data == telemetry_bytes and doc.case_folder == "aist-like"
    assert [r.number for r in doc.runs] == [1, 2] and all(r.telemetry_bytes == telemetry_bytes for r in doc.runs)


def _saved_and_loaded(app, name):
    """A fresh page that loaded ``app``'s session file (and the file's JSON)."""
    text = app.session.session_file(app.runs_tab.history)
    other = ReconApp()
    other.runs_tab.load(text.encode(), name)
    return other, json.loads(text)


def test_a_failed_run_is_listed_saved_and_loaded_with_its_message(monkeypatch):
    import workbench.methods as est

    def boom(*a, **k):
        raise RuntimeError("injected failure")

    app = ReconApp()
    _set_fast(app)
    monkeypatch.setattr(est, "reconstruct", boom)
    app.w_run.clicks += 1
    assert app.session.wait(60) and app.session.status == "error"
    run = app.runs_tab.history.runs[-1]
    assert run.status == FAILED and "injected failure" in run.message and run.result is None
    assert app.runs_tab.runs_table.value["plots"].tolist() == ["none (failed)"]
    other, saved = _saved_and_loaded(app, "failed.wbsession.json")
    assert saved["runs"][0]["result"] is None and saved["runs"][0]["J"] is None
    back = other.runs_tab.history.runs[0]
    assert back.status == FAILED and back.message == run.message and math.isnan(back.J)


def test_a_gnss_run_comes_back_with_its_axis_fit():
    app = ReconApp(case_name="gnss-demo")
    for k, v in {"w_population": 20, "w_max_gen": 10, "w_min_gen": 0, "w_restarts": 1, "w_polish": False}.items():
        getattr(app, k).value = v
    _run(app)
    other, saved = _saved_and_loaded(app, "gnss.wbsession.json")
    o, r = app.runs_tab.history.runs[0].result, other.runs_tab.history.runs[0].result
    assert other.session.case.method == "gnss" and other.session.telemetry_bytes == app.session.telemetry_bytes
    for n, e in saved["runs"][0]["result"]["parameters"].items():
        assert r.values[n] == pytest.approx(e["value"], rel=1e-12, abs=1e-15), n
        if not e.get("fixed"):
            assert r.sigma[n] == pytest.approx(e["sigma"], rel=1e-12), n
    # truth: the original run's fitted axis and its residual angles
    np.testing.assert_allclose(r.axis_fit, o.axis_fit, rtol=0, atol=1e-12)
    assert r.axis_noise_rad == pytest.approx(o.axis_noise_rad, rel=1e-12)
    assert r.sigma_method == o.sigma_method and o.sigma_method.startswith("Newey-West")
    ra, ro = residual_series(r), residual_series(o)
    assert ra.channels == ["antenna axis"] and ra.unit == "deg"
    np.testing.assert_allclose(ra.values[0], ro.values[0], rtol=0, atol=1e-9)


def test_a_free_tumbler_run_comes_back_with_its_model_currents_and_residuals():
    app = ReconApp(case_name="birds-uguisu")
    for k, v in {"w_population": 20, "w_max_gen": 20, "w_restarts": 1}.items():
        getattr(app, k).value = v
    _run(app)
    app.w_seed.value = 9
    _run(app)
    other, saved = _saved_and_loaded(app, "birds.wbsession.json")
    assert not other.alert.visible, other.alert.object
    tab = other.runs_tab
    assert tab.runs_table.value["plots"].tolist() == ["yes"] * 2
    for i in range(2):
        o, r = app.runs_tab.history.runs[i].result, tab.history.runs[i].result
        # the saved numbers, kept (truth: the file's JSON read with json)
        for n, e in saved["runs"][i]["result"]["parameters"].items():
            assert r.values[n] == pytest.approx(e["value"], rel=1e-12, abs=1e-15), n
        assert r.history == saved["runs"][i]["result"]["history"]
        # truth: the original run's model currents, attitude and residuals (the model is
        # evaluated again at the saved joint estimate: the same numbers up to rounding)
        np.testing.assert_allclose(r.fit.model, o.fit.model, rtol=0, atol=1e-12)
        np.testing.assert_allclose(r.q, o.q, rtol=0, atol=1e-12)
        assert r.fit.rms_a == pytest.approx(o.fit.rms_a, rel=1e-9)
        ra, ro = residual_series(r), residual_series(o)
        assert ra.channels == ro.channels
        for va, vo in zip(ra.values, ro.values, strict=True):
            np.testing.assert_allclose(va, vo, rtol=0, atol=1e-12)
    # the parameters are compared as for the runs made here, and a run is shown again with its plots
    assert compare_parameters(*tab.history.runs).equals(compare_parameters(*app.runs_tab.history.runs))
    tab.show_run(1)
    # run 1 had another seed than the settings shown: its result, marked as of other settings
    assert other.result_tab.state == "stale"
    assert any(f.name == "wb-residuals" for p in other.result_pane.select(pn.pane.Bokeh)
               for f in p.object.select({"type": Plot}))


# --------------------------------------------------------------------------
# in the browser (the helpers of tests/test_app_browser.py, in short)

#: A fit of a few seconds on the sample's arc (typed into the widgets).
FAST = {"Population": 20, "Max generations": 15, "Min generations": 0, "Tolerance, A²": 0, "Restarts": 1}





def wait_text(pg, pattern, timeout=120):
    pg.get_by_text(pattern).first.wait_for(timeout=timeout * 1000)


def fast_settings(pg, seed, seed_only=False):
    """Type the small fit settings into the 'Fit settings' card (``seed_only``: they are
    there from an earlier call, only the seed changes)."""
    pg.get_by_text("3 · Fit settings").first.click()
    for label, value in {**({} if seed_only else FAST), "Seed": seed}.items():
        box = pg.get_by_label(label, exact=True)
        box.fill(str(value))
        box.press("Enter")
    if not seed_only:
        pg.get_by_label("Strategy", exact=True).select_option("published")
        pg.get_by_label("Start (method S)", exact=True).select_option("de")     # DE's generations, streamed
    pg.get_by_text("3 · Fit settings").first.click()


@pytest.mark.browser
def test_a_saved_session_comes_back_after_a_reload(browser, panel_server, tmp_path):
    t0 = time.monotonic()
    ctx = browser.new_context(viewport={"width": 1280, "height": 800}, accept_downloads=True)
    pg = ctx.new_page()
    open_app(pg, panel_server["url"])
    wait_text(pg, re.compile(r"Case aist-like"))
    for k, seed in enumerate((3, 4), start=1):
        fast_settings(pg, seed, seed_only=k > 1)
        pg.get_by_role("button", name="▶ Run fit").click()
        wait_text(pg, re.compile(r"Finished after \d+ generations"), timeout=120)
        # the run is kept (its Runs tab, hidden, names it run B), then the Result tab
        # comes up, which is the last thing the page does for a run
        pg.get_by_text(re.compile(rf"B = #{k} aist-like")).first.wait_for(state="attached", timeout=120000)
        active_tab(pg, "Result")
        wait_text(pg, "Estimated parameters")
    pg.get_by_text("Runs", exact=True).first.click()
    active_tab(pg, "Runs")
    wait_text(pg, "Residuals, measured - model current: A and B")
    with pg.expect_download(timeout=60000) as dl:
        pg.get_by_text("Save session", exact=True).click()
    path = tmp_path / "saved.wbsession.json"
    dl.value.save_as(path)
    saved = json.loads(path.read_text())
    assert [r["number"] for r in saved["runs"]] == [1, 2]

    pg.reload()
    pg.get_by_role("button", name="▶ Run fit").wait_for(timeout=120000)
    pg.get_by_text("Runs", exact=True).first.click()
    active_tab(pg, "Runs")
    wait_text(pg, "No runs yet")
    pg.locator("input[type=file][accept='.json']").set_input_files(str(path))
    wait_text(pg, "Residuals, measured - model current: A and B")
    # both runs are back in the runs table
    pg.locator(".tabulator-row").filter(has_text="aist-like").nth(1).wait_for(timeout=120000)
    assert pg.get_by_text(re.compile(r"^Problem:")).count() == 0
    # the comparison at the top of the view
    pg.get_by_text("Compare two runs").first.evaluate("e => e.scrollIntoView({block: 'start'})")
    time.sleep(1.0)
    shot(pg, "sessions_runs_compare_1280")
    pg.set_viewport_size({"width": 1920, "height": 1080})
    time.sleep(1.0)
    shot(pg, "sessions_runs_compare_1920")
    pg.get_by_text("Residuals, measured - model current: A and B").first.scroll_into_view_if_needed()
    time.sleep(1.0)
    shot(pg, "sessions_runs_residuals_1920")
    pg.set_viewport_size({"width": 1280, "height": 800})
    pg.get_by_role("button", name="Show B in the Result tab").click()
    active_tab(pg, "Result")
    wait_text(pg, "Estimated parameters")
    wait_text(pg, "Measured vs model currents per panel")
    time.sleep(1.0)
    shot(pg, "sessions_result_of_loaded_run")
    ctx.close()
    print(f"saved, reloaded and loaded in {time.monotonic() - t0:.1f} s")
