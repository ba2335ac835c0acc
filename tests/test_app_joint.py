"""Method S+G (panel currents and the GNSS log fitted together) in the app.

In-process, as ``tests/test_app_state.py``: :class:`workbench.app.ReconApp`
is driven from Python with the bundled ``joint-demo`` sample and small DE
settings; one browser test sees the two uploads and both kinds of Data
plots in the served page.

Truths used: the sample's two CSV files read with the standard ``csv``
module and its case file with ``tomllib`` (not the workbench readers), the
angle between two unit vectors worked out by hand, and a fit's own result
(the residuals drawn must be the measured samples minus its model).
"""

import csv
import math
import re
import time
import tomllib
from pathlib import Path

import numpy as np
import panel as pn
import pytest
from bokeh.models import GlyphRenderer, Plot
from helpers import set_fit_widgets

from workbench.app import FitSession, ReconApp, bundled_cases
from workbench.app.case_card import method_options
from workbench.app.run_history import residual_series
from workbench.methods.joint import JointData, JointResult
from workbench.viz.scene import SceneData, has_panel_currents, legend_entries, scene_data_from_problem

ROOT = Path(__file__).resolve().parent.parent
DEMO = ROOT / "data" / "joint-demo"
#: Small, fast fit settings (as tests/test_app_state.py's: the DE budget is not what is tested).
FAST_DE = {"population": 20, "max_generations": 25, "min_generations": 0, "patience": 8, "tol": 0.0,
           "restarts": 1, "strategy": "published", "polish": False, "seed": 2, "start": "de"}
ARC = {"duration_s": 1200.0, "step_s": 20.0}


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _figures(pane):
    return [f for p in pane.select(pn.pane.Bokeh) for f in p.object.select({"type": Plot})]


def _named(figs, name):
    found = [f for f in figs if f.name == name]
    assert len(found) == 1, [f.name for f in figs]
    return found[0]


def _series(fig, name):
    """The ``y`` data of the renderer ``name`` of ``fig``."""
    r = [g for g in fig.select({"type": GlyphRenderer}) if g.name == name]
    assert len(r) == 1, name
    return np.asarray(r[0].data_source.data["y"], dtype=float)


@pytest.fixture(scope="module")
def fitted():
    """The page after a small S+G fit of the sample (its log uploaded as the user's own file)."""
    app = ReconApp(case_name="joint-demo")
    app.case_card.w_log.filename = "my_log.csv"
    app.case_card.w_log.value = (DEMO / "gnss_log.csv").read_bytes()
    set_fit_widgets(app, FAST_DE, ARC)
    assert not app.alert.visible, app.alert.object
    app.w_run.clicks += 1
    assert app.session.wait(180)
    assert app.session.status == "done", app.session.error
    return app


def test_the_pickers_offer_method_s_g_and_its_sample_which_loads_with_both_files():
    assert "joint-demo" in bundled_cases() and "solar+gnss" in method_options().values()
    app = ReconApp(case_name="joint-demo")
    assert not app.alert.visible, app.alert.object
    s = app.session
    assert app.w_method.value == "solar+gnss" and app.w_log.visible and app.w_telemetry.visible
    assert isinstance(s.telemetry, JointData)
    # truth: the two files as the csv module reads them
    currents, log = _rows(DEMO / "telemetry.csv"), _rows(DEMO / "gnss_log.csv")
    np.testing.assert_array_equal(s.telemetry.currents.currents[:, 0], [float(r["I1"]) for r in currents])
    assert [" ".join(t) for t in s.telemetry.log.tracked] == [r["tracked"] for r in log]
    assert len(app.data_table.value) == len(currents) and len(app.log_table.value) == len(log)
    assert "telemetry.csv and gnss_log.csv" in app.status.object and not app.w_run.disabled
    # the Data tab: the currents' plots and the log's sky plots and axis estimates
    text = " ".join(str(o.object) for o in app.data_plots.select(pn.pane.Markdown))
    assert "Raw samples and the smoothed series" in text and "Lines of sight around" in text
    assert "Per-epoch antenna-axis estimates" in text


def test_a_bad_log_upload_is_refused_naming_the_file_and_row_and_the_data_stay():
    app = ReconApp(case_name="joint-demo")
    before = app.session.telemetry
    n_plots = len(app.data_plots.objects)
    app.case_card.w_log.filename = "bad_log.csv"
    app.case_card.w_log.value = b"time,tracked\n2022-02-05T00:10:00Z,G19 X99\n"
    assert app.alert.visible and "bad_log.csv" in app.alert.object and "row 2" in app.alert.object
    s = app.session
    assert s.telemetry is before and s.log_name == "gnss_log.csv" and not s.log_uploaded
    assert len(app.data_plots.objects) == n_plots and not app.w_run.disabled
    # and the page goes on: a good log is taken
    app.case_card.w_log.filename = "good_log.csv"
    app.case_card.w_log.value = (DEMO / "gnss_log.csv").read_bytes()
    assert not app.alert.visible, app.alert.object
    assert s.log_name == "good_log.csv" and isinstance(s.telemetry, JointData)


def test_method_switches_keep_both_files_and_the_gnss_table():
    # S+G -> G -> S+G -> S -> S+G: each file and the [gnss] settings come back
    doc = tomllib.loads((DEMO / "case.toml").read_text())
    s = FitSession()
    s.load_bundled("joint-demo")
    s.set_method("gnss")
    assert s.telemetry_name == "gnss_log.csv" and not hasattr(s.telemetry, "currents")
    for method in ("solar+gnss", "solar", "solar+gnss"):
        s.set_method(method)
    assert isinstance(s.telemetry, JointData)
    assert (s.telemetry_name, s.log_name) == ("telemetry.csv", "gnss_log.csv")
    assert [Path(c).name for c in s.case.constellations] == [Path(c).name for c in doc["gnss"]["constellations"]]
    assert s.case.gnss_log.name == doc["gnss"]["log"]


def test_the_s_g_scene_draws_the_panel_currents_and_the_antenna_cone():
    s = FitSession()
    s.load_bundled("joint-demo")
    pr = s.prepare()
    x = 0.5 * (pr.pmap.lower + pr.pmap.upper)
    q, _ = pr.histories(x[None, :])
    model = pr.solar.grid_currents(x[None, :])[0]
    d = scene_data_from_problem(pr, q[0], model)
    doc = tomllib.loads((DEMO / "case.toml").read_text())["spacecraft"]
    assert has_panel_currents(d) and np.isfinite(d.model).all()
    np.testing.assert_array_equal(d.antenna_B, doc["antenna_axis"])
    assert d.half_angle_deg == doc["antenna_half_angle_deg"]
    assert len(d.los_t) == len(_rows(DEMO / "gnss_log.csv"))
    keys = {e.key for e in legend_entries(d)}
    assert {"panels", "antenna", "antenna_cone", "los_tracked", "sun"} <= keys


def test_a_short_s_g_fit_shows_both_residual_views_and_a_scene_of_both(fitted):
    app = fitted
    r = app.session.result
    assert isinstance(r, JointResult) and app.tabs.active == 2
    figs = _figures(app.result_pane)
    # the currents' residuals: the measured samples (csv module) minus the fit's model
    res = _named(figs, "wb-residuals")
    rows = _rows(DEMO / "telemetry.csv")
    for j, col in enumerate(r.case.panel_columns):
        measured = np.array([float(row[col]) for row in rows])
        np.testing.assert_allclose(_series(res, col), measured - r.model_raw[:, j], atol=1e-12)
    # the antenna axis's: the angle between each estimate and the fitted axis, by hand
    gnss = r.problem.gnss
    eta, zeta = gnss.eta[gnss.valid], r.axis_fit[gnss.valid]
    by_hand = [math.degrees(math.acos(min(1.0, float(a @ b)))) for a, b in zip(eta, zeta, strict=True)]
    angle = _series(_named(figs, "wb-axis-residuals"), "angle between estimate and fit")
    np.testing.assert_allclose(angle[gnss.valid], by_hand, atol=1e-9)
    assert _named(figs, "wb-antenna-axis") is not None
    # the Fit tab drew the currents live; the 3-D view has the panels and the antenna
    assert app.fit_tab.live_heading.visible
    d = app.view3d.data
    assert isinstance(d, SceneData) and has_panel_currents(d) and d.antenna_B is not None
    np.testing.assert_allclose(d.model, r.model_grid)


def test_a_s_g_run_saved_with_its_uploaded_log_is_shown_again_from_the_session_file(fitted):
    text = fitted.session.session_file(fitted.runs_tab.history)
    again = ReconApp()
    again.runs_tab.load(text.encode(), "joint.wbsession.json")
    s = again.session
    assert (s.case.method, s.log_name, s.log_uploaded) == ("solar+gnss", "my_log.csv", True)
    run = again.runs_tab.history.runs[-1]
    assert run.has_plots and isinstance(run.result, JointResult)
    r = fitted.session.result
    np.testing.assert_allclose(run.result.model_grid, r.model_grid, atol=1e-12)
    np.testing.assert_allclose(run.result.axis_fit, r.axis_fit, atol=1e-12)
    # the Runs tab compares it with the run it came from: the currents' residuals overlaid
    series = residual_series(run.result)
    assert series.channels == list(r.case.panel_columns) and series.unit == "A"
    np.testing.assert_allclose(series.values[0], residual_series(r).values[0], atol=1e-12)


def test_a_s_g_fit_stops_with_its_best_so_far():
    app = ReconApp(case_name="joint-demo")
    set_fit_widgets(app, {**FAST_DE, "max_generations": 5000, "patience": 5000}, ARC)
    app.w_run.clicks += 1
    s = app.session
    deadline = time.monotonic() + 120.0
    while len(app.conv_source.data["generation"]) < 2 and time.monotonic() < deadline and s.running:
        time.sleep(0.1)
    assert len(app.conv_source.data["generation"]) >= 2
    app.w_stop.clicks += 1
    assert s.wait(120)
    assert s.status == "cancelled" and s.result.cancelled, s.error
    # the stopped fit reports the best it had: the lowest joint chi-square of its history
    assert s.result.J == pytest.approx(min(J for _, J in s.result.history), rel=1e-9)


@pytest.mark.browser
def test_the_joint_sample_in_the_browser_shows_both_uploads_and_both_kinds_of_data_plots(page):
    page.get_by_label("Bundled case", exact=True).select_option("joint-demo")
    page.get_by_text(re.compile(r"telemetry\.csv and gnss_log\.csv")).first.wait_for(timeout=120000)
    # the second upload appears with the method's widgets: wait for each state, not an instant
    page.locator("input[type=file][accept='.csv,.txt']").wait_for(state="visible", timeout=60000)
    page.locator("input[type=file][accept='.csv,.log,.txt']").wait_for(state="visible", timeout=60000)
    page.get_by_text("Raw samples and the smoothed series").first.wait_for(timeout=60000)
    page.get_by_text("Lines of sight around the estimated antenna axis").first.wait_for(timeout=60000)
