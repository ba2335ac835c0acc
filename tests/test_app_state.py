"""The Panel app's state model, driven without a browser.

:class:`workbench.app.FitSession` (the state of one browser session) and
:class:`workbench.app.ReconApp` (the Panel ``Viewer`` of its page) are
driven directly: widgets are set from Python, the fit runs in its worker
thread and the page updates are applied synchronously (there is no Bokeh
document outside ``panel serve``).

Truths used: the case file's own text (read with ``tomllib``, not the
workbench loader), ``math.radians`` for unit conversion, the greedy
selection of differential evolution (the best J never increases), the
result's own history (what was streamed must equal it) and the workbench's
command-line loader reading the downloaded files back.
"""

import io
import json
import math
import threading
import time
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import panel as pn
import pytest
from helpers import assert_same_parameters, set_fit_widgets

from workbench.app import FitSession, ReconApp, bundled_cases
from workbench.core.errors import InputError
from workbench.io.case import load_case
from workbench.methods import reconstruct, sun_vector_comparison
from workbench.viz.scene import SceneData

ROOT = Path(__file__).resolve().parent.parent
CASE = ROOT / "data" / "aist-like" / "case.toml"

#: Small, fast fit settings (the DE budget is not what is tested here).
FAST_DE = {"population": 20, "max_generations": 25, "min_generations": 0, "patience": 8, "tol": 0.0,
           "restarts": 1, "strategy": "published", "polish": False, "seed": 2, "start": "de"}
SHORT_ARC = {"duration_s": 1200.0, "step_s": 20.0}




@pytest.fixture()
def session():
    s = FitSession()
    s.load_bundled("aist-like")
    return s


def _fast_settings(s, **de):
    """Apply FAST_DE and SHORT_ARC through FitSession.apply."""
    return s.apply(de={**FAST_DE, **de}, arc=SHORT_ARC)


# --------------------------------------------------------------------------
# loading and editing (no fit)


def test_bundled_case_table_equals_case_file_exactly():
    # truth: the case file parsed with tomllib (bounds in case units), not the workbench loader
    doc = tomllib.loads(CASE.read_text())
    s = FitSession()
    s.load_bundled("aist-like")
    frame = s.parameter_frame().set_index("parameter")
    for name, entry in doc["parameters"].items():
        if "bounds" in entry:
            assert bool(frame.loc[name, "estimate"])
            assert frame.loc[name, "lower"] == pytest.approx(entry["bounds"][0], abs=1e-12)
            assert frame.loc[name, "upper"] == pytest.approx(entry["bounds"][1], abs=1e-12)
        else:
            assert not bool(frame.loc[name, "estimate"])
            assert frame.loc[name, "value"] == pytest.approx(entry["value"], abs=1e-12)
    assert s.de_settings()["population"] == doc["de"]["population"]
    assert s.model_settings()["albedo"] == doc["model"]["albedo"]
    assert list(s.panel_frame()["column"]) == doc["spacecraft"]["panel_columns"]


def test_parameter_edits_reach_the_case_in_si_rel_1e_12(session):
    # truth: math.radians for deg -> rad; a fixed parameter has no bounds
    frame = session.parameter_frame()
    frame.loc[frame.parameter == "wx", "upper"] = 1.5
    frame.loc[frame.parameter == "psi", ["lower", "upper"]] = [10.0, 200.0]
    frame.loc[frame.parameter == "A", ["estimate", "value"]] = [False, 0.25]
    case = session.apply(parameters=frame, de={"population": 24}, model={"albedo": "none"})
    assert case.parameters["wx"].bounds == pytest.approx((math.radians(-2.0), math.radians(1.5)), rel=1e-12)
    assert case.parameters["psi"].bounds == pytest.approx((math.radians(10.0), math.radians(200.0)), rel=1e-12)
    assert case.parameters["A"].fixed and case.parameters["A"].value == pytest.approx(0.25, rel=1e-12)
    assert "A" not in case.free_names
    assert case.de.population == 24 and case.albedo == "none"
    # the loaded case itself is untouched (edits start from it every time)
    assert not session.base_case.parameters["A"].fixed


def test_inverted_bounds_are_refused_and_the_case_kept(session):
    before = session.case.parameters["wx"].bounds
    frame = session.parameter_frame()
    frame.loc[frame.parameter == "wx", ["lower", "upper"]] = [3.0, 2.0]
    with pytest.raises(InputError, match=r"\[parameters\]\.wx"):
        session.apply(parameters=frame)
    assert session.case.parameters["wx"].bounds == before


def test_de_settings_are_validated_like_a_case_file(session):
    with pytest.raises(InputError, match=r"\[de\]\.population"):
        session.apply(de={"population": 3})
    with pytest.raises(InputError, match=r"\[de\]\.crossover"):
        session.apply(de={"crossover": 1.5})


def test_panel_normals_are_normalised_and_zero_refused_exact(session):
    frame = session.panel_frame()
    frame.loc[0, ["nx", "ny", "nz"]] = [3.0, 0.0, 4.0]
    frame.loc[1, "Imax_A"] = 0.8
    case = session.apply(panels=frame)
    # truth: (3, 0, 4) / 5
    np.testing.assert_allclose(case.panels[0], [0.6, 0.0, 0.8], rtol=0, atol=1e-15)
    assert case.imax_a[1] == pytest.approx(0.8, rel=1e-15)
    frame.loc[2, ["nx", "ny", "nz"]] = [0.0, 0.0, 0.0]
    with pytest.raises(InputError, match=r"\[spacecraft\]\.panels"):
        session.apply(panels=frame)


def test_malformed_csv_names_row_and_keeps_the_old_telemetry(session, telemetry_bytes):
    session.load_telemetry(telemetry_bytes, "short.csv")
    good = session.telemetry
    bad = telemetry_bytes.decode().splitlines()
    cells = bad[3].split(",")
    cells[2] = "abc"
    bad[3] = ",".join(cells)
    with pytest.raises(InputError) as info:
        session.load_telemetry("\n".join(bad).encode(), "bad.csv")
    # the spreadsheet row of the 3rd data line is row 4
    assert "bad.csv" in str(info.value) and "row 4" in str(info.value)
    assert session.telemetry is good


def test_renaming_a_column_rereads_the_telemetry(session, telemetry_bytes):
    session.load_telemetry(telemetry_bytes, "short.csv")
    frame = session.panel_frame()
    frame.loc[0, "column"] = "Ia"
    with pytest.raises(InputError, match="Ia"):
        session.apply(panels=frame)
    assert session.telemetry is None
    frame.loc[0, "column"] = "I1"
    session.apply(panels=frame)
    assert session.telemetry is not None and session.telemetry.columns[0] == "I1"


def test_upload_larger_than_the_limit_is_refused():
    s = FitSession(max_upload_mb=0.001)
    s.load_bundled("aist-like")
    with pytest.raises(InputError, match="upload limit"):
        s.load_telemetry(b"time,I1\n" + b"0" * 5000, "big.csv")


@pytest.mark.parametrize("key, value", [
    ("[telemetry]\nfile", "/etc/passwd"),
    ("[telemetry]\nfile", "../../../../../../etc/hostname"),
    ("[orbit]\ntle_file", "/etc/passwd"),
])
def test_a_case_cannot_make_the_server_read_outside_the_allowed_folders(session, key, value):
    # the served app reads only data/ (and folders in WORKBENCH_ALLOWED_DIRS):
    # a pasted case naming a system file is refused before it is read, and the
    # message does not echo the file's content
    text = CASE.read_text()
    table, k = key.split("\n")
    if table == "[orbit]":
        i = text.index("tle = [")
        j = text.index("]", i) + 1
        text = text[:i] + f"{k} = {value!r}" + text[j:]
    else:
        text = text.replace('file = "telemetry.csv"', f"{k} = {value!r}")
    with pytest.raises(InputError, match="outside the folders") as e:
        session.load_case_text(text, "pasted TOML")
    assert "root:" not in str(e.value)
    assert session.case.name == "aist-like"      # the old case is kept


def test_pasted_text_that_looks_like_a_path_is_not_read_as_one(session):
    # a pasted "…/pyproject.toml" is TOML text (bad TOML), never a file to open
    with pytest.raises(InputError, match="invalid TOML") as e:
        session.load_case_text(str(ROOT / "pyproject.toml"), "pasted TOML")
    assert "build-system" not in str(e.value)
    assert session.case.name == "aist-like"


def test_pasted_toml_and_tle_are_read_with_their_errors(session):
    text = CASE.read_text().replace('name = "aist-like"', 'name = "pasted"')
    session.load_case_text(text, "pasted TOML")
    assert session.case.name == "pasted"
    with pytest.raises(InputError, match="pasted TOML"):
        session.load_case_text("[case]\nname = 1\n", "pasted TOML")
    assert session.case.name == "pasted"
    with pytest.raises(InputError, match="TLE"):
        session.apply_tle("1 bogus\n2 bogus")


def test_downloaded_case_toml_reproduces_the_settings(session, telemetry_bytes, tmp_path):
    session.load_telemetry(telemetry_bytes, "short.csv")
    frame = session.parameter_frame()
    frame.loc[frame.parameter == "p", ["estimate", "value"]] = [False, -18.0]
    case = session.apply(parameters=frame, de={**FAST_DE}, arc=SHORT_ARC, model={"shadow": "cylindrical"})
    path = tmp_path / "case.toml"
    path.write_text(session.case_toml())
    (tmp_path / "short.csv").write_bytes(telemetry_bytes)
    # truth: the command line's loader reads the downloaded file back
    again = load_case(path)
    assert again.telemetry_file == tmp_path / "short.csv"
    assert again.de == case.de and again.shadow == "cylindrical"
    assert again.duration_s == SHORT_ARC["duration_s"] and again.step_s == SHORT_ARC["step_s"]
    assert_same_parameters(case.parameters, again.parameters)


def test_viewer_shows_a_bad_upload_and_keeps_working(telemetry_bytes):
    app = ReconApp()
    app.w_telemetry.filename = "broken.csv"
    app.w_telemetry.value = b"time;I1;I2\n1;2;3\n"
    assert app.alert.visible and "broken.csv" in app.alert.object and "row 1" in app.alert.object
    app.w_telemetry.filename = "short.csv"
    app.w_telemetry.value = telemetry_bytes
    assert not app.alert.visible
    assert app.session.telemetry is not None and "short.csv" in app.status.object
    # a bad setting typed into a widget is marked with its label, a good one clears it
    app.w_population.value = 2
    assert [p.label for p in app.problems.errors] == ["Population"] and app.w_run.disabled
    assert app.problems.form.visible and "at least 5" in app.problems.form.object
    app.w_population.value = 30
    assert not app.problems.form.visible and app.session.case.de.population == 30 and not app.w_run.disabled


def test_fixing_a_parameter_in_the_table_fills_a_value():
    app = ReconApp()
    df = app.w_params.value.copy()
    df.loc[df.parameter == "mu", "estimate"] = False
    app.w_params.value = df
    row = app.w_params.value.set_index("parameter").loc["mu"]
    # truth: the middle of the case file's bounds [-0.5, 0.5]
    assert row["value"] == 0.0
    assert app.session.case.parameters["mu"].fixed


# --------------------------------------------------------------------------
# runs (the fit itself, small settings)


def _viewer_with_fast_fit(telemetry_bytes, **de):
    app = ReconApp()
    app.w_telemetry.filename = "short.csv"
    app.w_telemetry.value = telemetry_bytes
    set_fit_widgets(app, {**FAST_DE, **de}, SHORT_ARC)
    assert not app.alert.visible, app.alert.object
    return app


def test_viewer_run_streams_every_generation_and_shows_the_result(telemetry_bytes):
    app = _viewer_with_fast_fit(telemetry_bytes)
    app.w_run.clicks += 1
    assert app.session.running and app.w_stop.disabled is False
    assert app.session.wait(180)
    assert app.session.status == "done", app.session.error
    r = app.session.result
    g = list(app.conv_source.data["generation"])
    J = np.asarray(app.conv_source.data["J"])
    # truth: the result's own history (nothing lost or duplicated) and DE's greedy
    # selection (the best J never increases)
    assert len(g) >= 3 and g == [h[0] for h in r.history]
    np.testing.assert_array_equal(J, [h[1] for h in r.history])
    assert np.all(np.diff(J) <= 0)
    assert app.n_stream_updates >= 1
    assert app.tabs.active == 2 and not app.w_run.disabled and app.w_stop.disabled
    page = "".join(str(o.object) for o in app.result_pane.select(pn.pane.HTML))
    for n in r.case.parameters:
        assert f"<td>{n}</td>" in page
    doc = json.loads(app.session.result_json())
    assert set(doc["parameters"]) == set(r.case.parameters)
    hist = pd.read_csv(io.StringIO(app.session.history_csv()))
    assert len(hist) == len(r.t) and {"t_s", "q0", "wx_deg_s"} <= set(hist.columns)
    # the quaternions of the history are unit (a property of any attitude history)
    np.testing.assert_allclose(np.linalg.norm(hist[["q0", "q1", "q2", "q3"]].to_numpy(), axis=1), 1.0,
                               atol=1e-9)


def test_the_sun_vector_start_is_offered_for_method_s_and_its_path_is_shown(telemetry_bytes):
    # the fit takes the Start setting ([de].start) and the Result tab names the
    # path the search took (sun-vector, or DE after it when it missed the floor)
    app = _viewer_with_fast_fit(telemetry_bytes, start="sun-vector")
    assert app.w_start.visible
    app.w_run.clicks += 1
    assert app.session.wait(180)
    assert app.session.status == "done", app.session.error
    r = app.session.result
    assert r.case.de.start == "sun-vector" and r.search_path.startswith("sun-vector")
    text = " ".join(str(o.object) for o in app.result_pane.select(pn.pane.Markdown))
    assert f"search path: {r.search_path}" in text
    # the Fit tab drew the Sun directions of the data against the run's best
    # (truth: the same estimates the Result tab computes from the result)
    tab = app.fit_tab
    assert tab.sun_heading.visible
    figs = [pane.object for pane in tab.sun_pane.objects]
    assert figs[0].name == "wb-live-sun-vector"
    c = sun_vector_comparison(r)
    live = {g.name: g.data_source.data for f in figs for g in f.renderers}
    np.testing.assert_allclose(live["x estimate"]["x"], c.t / 60.0)
    for i, n in enumerate("xyz"):
        np.testing.assert_allclose(live[f"{n} estimate"]["y"], c.estimate[:, i])
    assert len(live["x fit"]["x"]) == len(r.t)
    # drawing live costs the fit nothing: the library's own fit of the same
    # case and telemetry counts the same evaluations and ends at the same J
    own = reconstruct(r.case, telemetry=app.session.telemetry)
    assert (own.evaluations, own.J) == (r.evaluations, r.J)
    assert not ReconApp(case_name="gnss-demo").w_start.visible


def test_stop_ends_the_run_and_keeps_the_best_so_far(telemetry_bytes):
    app = _viewer_with_fast_fit(telemetry_bytes, max_generations=5000, min_generations=5000)
    app.w_run.clicks += 1
    deadline = time.monotonic() + 120
    while len(app.conv_source.data["generation"]) < 3 and time.monotonic() < deadline:
        time.sleep(0.05)
    t0 = time.monotonic()
    app.w_stop.clicks += 1
    assert app.session.wait(30)
    latency = time.monotonic() - t0
    print(f"stop latency {latency:.2f} s")
    r = app.session.result
    assert app.session.status == "cancelled" and r.cancelled
    assert r.generations < 5000 and math.isfinite(r.J)
    lo, hi = app.session.case.parameters["wx"].bounds
    assert lo <= r.values["wx"] <= hi
    assert "Stopped" in app.progress.object
    # a cancelled fit leaves no running thread behind
    deadline = time.monotonic() + 10
    while any(t.name == "workbench-fit" for t in threading.enumerate()) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(t.name == "workbench-fit" and t.is_alive() for t in threading.enumerate())


def test_an_exception_in_a_run_is_shown_and_the_session_recovers(telemetry_bytes, monkeypatch):
    import workbench.methods as est

    def boom(*a, **k):
        raise RuntimeError("injected failure")

    app = _viewer_with_fast_fit(telemetry_bytes)
    monkeypatch.setattr(est, "reconstruct", boom)
    app.w_run.clicks += 1
    assert app.session.wait(60)
    assert app.session.status == "error"
    assert app.alert.visible and "injected failure" in app.alert.object
    assert not app.w_run.disabled
    monkeypatch.undo()
    app.w_run.clicks += 1
    assert app.session.wait(180) and app.session.status == "done"


def _two_sessions(telemetry_bytes, **de):
    """Two sessions of the bundled case on the short telemetry, fast settings, seeds 5 and 6."""
    a, b = FitSession(), FitSession()
    for s, seed in ((a, 5), (b, 6)):
        s.load_bundled("aist-like")
        s.load_telemetry(telemetry_bytes, "short.csv")
        _fast_settings(s, seed=seed, **de)
    return a, b


def test_two_sessions_run_at_once_without_sharing_state(telemetry_bytes):
    a, b = _two_sessions(telemetry_bytes)
    a.start()
    b.start()
    assert a.running and b.running
    assert a.wait(240) and b.wait(240)
    assert a.status == b.status == "done"
    assert a.result is not b.result and a.result.case.de.seed == 5 and b.result.case.de.seed == 6
    ha, hb = a.drain().history, b.drain().history
    assert len(ha) == a.result.generations and len(hb) == b.result.generations


def _generations_seen(s, deadline_s=120):
    """Generation of ``s``'s newest progress report, waiting (up to a deadline) for a new one."""
    deadline = time.monotonic() + deadline_s
    while time.monotonic() < deadline:
        snap = s.drain()
        if snap.history:
            return snap.history[-1][0]
        time.sleep(0.05)
    raise AssertionError(f"no new generation in {deadline_s} s (status {s.status})")


def test_stopping_one_session_leaves_the_other_running_to_its_own_stop(telemetry_bytes):
    # neither run can end by itself (tolerance 0, no collapse test, 100 000
    # generations): the order of the checks is set by Stop, not by timing
    a, b = _two_sessions(telemetry_bytes, max_generations=100_000)
    a.start()
    b.start()
    g_a, g_b = _generations_seen(a), _generations_seen(b)
    assert _generations_seen(a) > g_a and _generations_seen(b) > g_b      # both advance
    b.stop()
    assert b.wait(60) and b.status == "cancelled" and b.result.cancelled
    assert a.running
    g_a = _generations_seen(a)
    assert _generations_seen(a) > g_a and a.running                      # A goes on after B ended
    a.stop()
    assert a.wait(60) and a.status == "cancelled"
    assert a.result.case.de.seed == 5 and b.result.case.de.seed == 6


def test_run_without_telemetry_or_free_parameters_is_refused(session):
    session.telemetry = None
    with pytest.raises(InputError, match="no telemetry"):
        session.start()


# --------------------------------------------------------------------------
# method G in the app


def test_gnss_case_runs_in_the_viewer_and_shows_the_axis_fit():
    from workbench.viz.figures import antenna_sky
    app = ReconApp(case_name="gnss-demo")
    assert not app.alert.visible, app.alert.object
    assert app.w_method.value == "gnss" and "epochs of tracked GNSS satellites" in app.status.object
    # the Data tab: the log table, sky plots and the axis estimates
    assert list(app.data_table.value.columns) == ["time (UTC)", "n tracked", "tracked"]
    assert len(app.data_plots.objects) == 5
    # a line of sight along the axis sits at the centre of the sky plot, one
    # perpendicular to it on the 90 deg ring (hand-computed)
    th, _ = antenna_sky(np.array([[0, 1.0, 0], [1.0, 0, 0]]), np.array([0, 1.0, 0]))
    np.testing.assert_allclose(th, [0.0, 90.0])
    fast = {"population": 30, "max_generations": 20, "min_generations": 0, "restarts": 1, "polish": True}
    for k, v in fast.items():
        {"population": app.w_population, "max_generations": app.w_max_gen, "min_generations": app.w_min_gen,
         "restarts": app.w_restarts, "polish": app.w_polish}[k].value = v
    app.w_run.clicks += 1
    assert app.session.wait(300)
    assert app.session.status == "done", app.session.error
    r = app.session.result
    doc = json.loads(app.session.result_json())
    assert doc["method"] == "gnss" and len(doc["axis_series"]["fit_O"]) == len(r.problem.t_obs)
    titles = [getattr(o.object, "title", None) for o in app.result_pane.select(pn.pane.Bokeh)]
    assert any(t is not None and "antenna axis" in t.text for t in titles)


# --------------------------------------------------------------------------
# the free tumbler (frame "inertial-sun", real BIRDS-3 telemetry) in the app

BIRDS_CASE = ROOT / "data" / "birds-uguisu" / "case.toml"
BIRDS_CSV = ROOT / "data" / "birds" / "BIRDS_UGUISU_23_October_2020.csv"
#: A quick free-tumbler fit through the sidebar's fit settings (the DE budget is not tested here).
BIRDS_QUICK = {"population": 20, "restarts": 1, "max_generations": 40}


def _birds_viewer(**settings):
    app = ReconApp(case_name="birds-uguisu")
    widgets = {"population": app.w_population, "restarts": app.w_restarts, "max_generations": app.w_max_gen,
               "patience": app.w_patience, "seed": app.w_seed}
    for k, v in settings.items():
        widgets[k].value = v
    assert not app.alert.visible, app.alert.object
    return app


def test_the_birds_case_is_bundled_and_loads_its_telemetry_without_an_alert():
    import csv
    assert "birds-uguisu" in bundled_cases()
    app = ReconApp(case_name="birds-uguisu")
    assert app.w_case.value == "birds-uguisu" and "birds-uguisu" in app.w_case.options
    assert not app.alert.visible, app.alert.object
    assert app.frame_note.visible and "Free-tumbler" in app.frame_note.object
    # truth: the CSV read with the csv module (rows with a time stamp; mA -> A)
    with BIRDS_CSV.open(newline="", encoding="utf-8") as fh:
        rows = [r for r in csv.DictReader(fh) if r["Time Stamp"].strip()]
    table = app.data_table.value
    assert len(table) == len(rows) == len(app.session.telemetry.t_s)
    ipx = [float(r["Ipx (mA)"]) / 1000.0 if r["Ipx (mA)"].strip() else math.nan for r in rows]
    np.testing.assert_allclose(table["Ipx"].to_numpy(float), ipx, rtol=1e-12, atol=0)
    assert f"{len(rows)} samples x 5 panels" in app.status.object
    # the Data tab: one figure per panel, the fitted arc ([telemetry].window_s) named
    grid = app.data_plots.objects[-1]
    assert len(grid.objects) == 5
    lo, hi = tomllib.loads(BIRDS_CASE.read_text())["telemetry"]["window_s"]
    assert f"({lo:.0f} .. {hi:.0f} s from the first sample" in app.data_plots.objects[0].object


def test_the_birds_parameter_table_is_the_free_tumblers_with_psi_fixed():
    # truth: the case file parsed with tomllib; psi is fixed at 0 by the frame, p and k_a have no role
    doc = tomllib.loads(BIRDS_CASE.read_text())
    s = FitSession()
    s.load_bundled("birds-uguisu")
    frame = s.parameter_frame().set_index("parameter")
    assert not bool(frame.loc["psi", "estimate"]) and frame.loc["psi", "value"] == 0.0
    assert "p" not in frame.index and "k_a" not in frame.index
    for name, entry in doc["parameters"].items():
        assert bool(frame.loc[name, "estimate"])
        assert (frame.loc[name, "lower"], frame.loc[name, "upper"]) == pytest.approx(entry["bounds"], abs=1e-12)
    # alpha and phi (not in the file) are searched over the whole sphere
    assert (frame.loc["alpha", "lower"], frame.loc["alpha", "upper"]) == pytest.approx((0.0, 180.0), abs=1e-12)
    assert (frame.loc["phi", "lower"], frame.loc["phi", "upper"]) == pytest.approx((0.0, 360.0), abs=1e-12)
    assert s.free_names() == ["wx", "wy", "wz", "alpha", "phi", "A", "lambda", "mu"]
    # the table as it is applies: psi stays fixed
    case = s.apply(parameters=s.parameter_frame())
    assert case.parameters["psi"].fixed and case.parameters["psi"].value == 0.0
    # the fit settings the tumbler takes are those of [tumbler]
    de = s.de_settings()
    assert de["restarts"] == doc["tumbler"]["restarts"] and de["seed"] == doc["tumbler"]["seed"]


def test_estimating_psi_of_the_free_tumbler_is_refused_with_the_frames_message():
    app = ReconApp(case_name="birds-uguisu")
    before = app.session.case
    df = app.w_params.value.copy()
    df.loc[df.parameter == "psi", ["estimate", "lower", "upper"]] = [True, 0.0, 360.0]
    app.w_params.value = df
    assert app.alert.visible and "Parameters: psi" in app.alert.object
    assert app.session.case is before and app.session.model_parameters()["psi"].fixed   # the case kept


def test_a_bad_tumbler_table_is_refused_at_load_and_the_case_kept():
    s = FitSession()
    s.load_bundled("birds-uguisu")
    text = BIRDS_CASE.read_text().replace("restarts = 3", "restarts = 3\npopulation = 2")
    with pytest.raises(InputError, match=r"\[tumbler\]\.population"):
        s.load_case_text(text, "pasted TOML")
    assert s.case_label == "bundled case birds-uguisu"


def test_the_birds_case_runs_in_the_viewer_and_shows_its_result(tmp_path):
    from workbench.core.frames import attitude_matrix
    from workbench.methods.tumbler import settings_from_case
    app = _birds_viewer(**BIRDS_QUICK)
    app.w_run.clicks += 1
    assert app.session.wait(600)
    assert app.session.status == "done", app.session.error
    r = app.session.result
    assert app.tabs.active == 2 and not app.w_run.disabled and app.w_stop.disabled
    # what was streamed (one point per continuation stage) is the result's own history
    assert list(app.conv_source.data["generation"]) == [h[0] for h in r.history]
    np.testing.assert_array_equal(app.conv_source.data["J"], [h[1] for h in r.history])
    assert "continuation stage" in app.conv_fig.title.text
    # the parameters on the page, psi among them fixed at 0
    page = "".join(str(o.object) for o in app.result_pane.select(pn.pane.HTML))
    for n in r.case.parameters:
        assert f"<td>{n}</td>" in page
    assert r.case.parameters["psi"].fixed and r.values["psi"] == 0.0
    # the RMS in the message: the result's own residuals (truth: its model and samples)
    res = (r.fit.model - r.fit.y)[np.isfinite(r.fit.y)]
    assert r.fit.rms_a == pytest.approx(float(np.sqrt(np.mean(res ** 2))), rel=1e-12)
    head = app.result_pane.objects[0].object
    assert f"RMS {1e3 * r.fit.rms_a:.1f} mA over {res.size} samples" in head
    # the measured-vs-model figures, one per panel, and the attitude history
    titles = [getattr(o.object, "title", None) for o in app.result_pane.select(pn.pane.Bokeh)]
    texts = [t.text for t in titles if t is not None]
    assert sum(t.split(" ")[0] in r.case.panel_columns for t in texts) == len(r.case.panel_columns)
    assert "residuals, measured - model" in texts and "body rates" in texts
    # the result JSON is what the result says
    doc = json.loads(app.session.result_json())
    assert set(doc["parameters"]) == set(r.case.parameters)
    for n, p in r.case.parameters.items():
        assert doc["parameters"][n]["value"] == pytest.approx(r.values[n], rel=1e-12, abs=1e-300)
        assert doc["parameters"][n].get("fixed", False) == p.fixed
    assert doc["parameters"]["psi"] == {"value": 0.0, "unit": "rad", "fixed": True}
    assert doc["rms_mA"] == pytest.approx(1e3 * r.fit.rms_a, rel=1e-12)
    # the history CSV: unit quaternions (a property of any attitude history)
    hist = pd.read_csv(io.StringIO(app.session.history_csv()))
    assert len(hist) == len(r.t)
    np.testing.assert_allclose(np.linalg.norm(hist[["q0", "q1", "q2", "q3"]].to_numpy(), axis=1), 1.0,
                               atol=1e-9)
    # the 3-D view's scene: the fitted Sun direction in body axes (the Sun is +Y of the fit's frame)
    scene = SceneData.from_result(r)
    np.testing.assert_allclose(np.einsum("mij,mj->mi", attitude_matrix(scene.q), scene.sun_O),
                               attitude_matrix(r.q)[:, :, 1], atol=1e-12)
    np.testing.assert_array_equal(app.view3d.times, r.t)
    # the downloaded case reproduces the run's settings (truth: the command line's loader)
    (tmp_path / "case.toml").write_text(app.session.case_toml())
    (tmp_path / BIRDS_CSV.name).symlink_to(BIRDS_CSV)
    again = load_case(tmp_path / "case.toml")
    st = settings_from_case(again)
    assert (st.population, st.restarts, st.max_generations) == (20, 1, 40)
    assert again.parameters["psi"].fixed and again.window_s == tuple(
        tomllib.loads(BIRDS_CASE.read_text())["telemetry"]["window_s"])


def test_stop_ends_a_birds_run_with_the_best_so_far():
    # a budget no run finishes in a test (5000 generations per stage): Stop ends it
    app = _birds_viewer(population=20, restarts=3, max_generations=5000, patience=5000)
    app.w_run.clicks += 1
    assert app.session.running
    app.w_stop.clicks += 1
    assert app.session.wait(600)
    r = app.session.result
    assert app.session.status == "cancelled" and r.cancelled, app.session.error
    assert "Stopped" in app.progress.object and math.isfinite(r.fit.rms_a)
    for n in ("wx", "wy", "wz"):
        lo, hi = r.case.parameters[n].bounds
        assert lo <= r.values[n] <= hi


def test_method_switch_asks_for_the_right_file(telemetry_bytes):
    app = ReconApp()
    app.w_telemetry.filename = "short.csv"
    app.w_telemetry.value = telemetry_bytes
    app.w_method.value = "gnss"
    # a current CSV is not a tracked-satellite log: said so, and the session keeps running
    assert app.alert.visible and "tracked-satellite log" in app.alert.object
    assert app.session.case.method == "gnss" and app.session.telemetry is None
    assert app.session.case.free_names == ["wx", "wy", "wz", "psi", "alpha", "phi"]
    log = (ROOT / "data" / "gnss-demo" / "gnss_log.csv").read_bytes()
    app.w_telemetry.filename = "gnss_log.csv"
    app.w_telemetry.value = log
    # the demo's start is not this case's: the log is read with its own times
    assert app.session.telemetry is not None, app.alert.object
    app.w_method.value = "solar"
    assert app.session.case.method == "solar" and app.session.telemetry is None


# ---------------------------------------------------------------- the corpus in the app

CORPUS = ROOT / "tests" / "corpus"
CORPUS_ENTRIES = tomllib.loads((CORPUS / "MANIFEST.toml").read_text())["input"]
APP_KINDS = {"telemetry": "aist-like", "gnss": "gnss-demo", "case": "aist-like", "tle": "aist-like"}


#: Not errors in the app, by design: a pasted case naming a telemetry file that
#: does not exist keeps the telemetry already loaded (the page names it).
APP_ACCEPTS = {"case/missing_telemetry.toml"}


@pytest.mark.parametrize("entry", [e for e in CORPUS_ENTRIES if e["kind"] in APP_KINDS
                                   and e["file"] not in APP_ACCEPTS], ids=lambda e: e["file"])
def test_every_corpus_input_is_an_error_message_in_the_app_and_the_session_works(entry):
    # each malformed file of tests/corpus, fed to the app's session the
    # way the page does (upload, pasted TOML or TLE), gives an InputError (what
    # the page shows) and leaves the previous case and telemetry in place
    s = FitSession()
    s.load_bundled(APP_KINDS[entry["kind"]])
    before = (s.case.name, s.telemetry_name)
    data = (CORPUS / entry["file"]).read_bytes()
    name = Path(entry["file"]).name
    load = {"telemetry": lambda: s.load_telemetry(data, name), "gnss": lambda: s.load_telemetry(data, name),
            "case": lambda: s.load_case_text(data, name),
            "tle": lambda: s.apply_tle(data.decode("utf-8", errors="replace"))}[entry["kind"]]
    try:
        load()
    except InputError as e:
        message = str(e)
        # refused at load: nothing of the old state was replaced
        assert (s.case.name, s.telemetry_name) == before
    else:
        # accepted at load (the error needs the arc): Run's first step refuses it
        with pytest.raises(InputError) as e:
            s.prepare()
        message = str(e.value)
    assert message.strip() and "\n" not in message.strip()
    # the session still works: the bundled case prepares
    s.load_bundled(APP_KINDS[entry["kind"]])
    assert s.prepare() is not None
