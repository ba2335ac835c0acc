"""The Result tab, the one results table, the result header and the figures.

In-process: results of small fits of the bundled samples (computed once per
module) are shown in :class:`workbench.app.result_tab.ResultTab` and built
into the figures and the HTML report. One browser test runs a short fit of
the sample in the served app and compares a plot's width at two window
sizes.

Truths used: the case file's ``[truth]`` read with ``tomllib`` (not the
workbench loader), angle differences worked out by hand, the registry's
``Method.J_unit``, the parameter table's ``meaning`` strings and the
geometry of a sky plot (elevation above the antenna's horizon = 90 deg -
the off-axis angle).
"""

import dataclasses
import math
import re
import threading
import time
import tomllib
from datetime import UTC, datetime
from html import escape as html_escape
from html import unescape as html_unescape
from pathlib import Path

import numpy as np
import panel as pn
import pytest
from bokeh.models import Div, HoverTool, Legend, Plot

from workbench.app import ReconApp
from workbench.app.help_tab import HelpTab, glossary_html
from workbench.app.result_tab import ResultTab
from workbench.core.parameters import PARAMETERS, TUMBLER_PARAMETERS
from workbench.fit.noise_floor import ACCEPT_P
from workbench.io.case import load_case
from workbench.methods import method_of_result, reconstruct
from workbench.viz.figures import (
    SIGMA_HEADING,
    attitude_figures,
    convergence_figure,
    currents_figures,
    gnss_data_figures,
    parameter_table,
    parameter_table_html,
    result_layout,
    sky_figure,
    summary_html,
    wrap_deg,
)

ROOT = Path(__file__).resolve().parent.parent
SOLAR_CASE = ROOT / "data" / "aist-like" / "case.toml"
GNSS_CASE = ROOT / "data" / "gnss-demo" / "case.toml"
#: A small DE (the fit's quality is not what is tested here).
SMALL_DE = {"population": 20, "max_generations": 15, "min_generations": 0, "restarts": 1, "patience": 8}


def _small(case, **de):
    return case.replace(de=dataclasses.replace(case.de, **{**SMALL_DE, **de}))


class _Session:
    """What the tab's downloads call (the session's texts)."""

    def result_json(self):
        return "{}"

    history_csv = case_toml = aem_text = result_json


@pytest.fixture(scope="module")
def results():
    """A finished method-S result (25-minute arc, the default Sun-vector start), a
    stopped one (DE alone) and a method-G one."""
    solar = _small(load_case(SOLAR_CASE).replace(duration_s=1500.0))
    stop = threading.Event()
    stop.set()      # set before the start: the DE search ends after its first generation
    return {"S": reconstruct(solar), "S stopped": reconstruct(_small(solar, start="de"), cancel=stop),
            "G": reconstruct(_small(load_case(GNSS_CASE)))}


def _truth_case_units(path):
    """The case file's ``[truth]`` in its own units (tomllib, not the workbench loader)."""
    return tomllib.loads(path.read_text())["truth"]


def _tab(r, **kw):
    tab = ResultTab(_Session())
    tab.show(r, **kw)
    return tab


def _texts(tab):
    """Every text of the tab: its panes and its figures' titles, axis labels, legends and tooltips."""
    out = []
    for o in tab.result_pane.select(pn.pane.HTML) + tab.result_pane.select(pn.pane.Markdown):
        out.append(str(o.object))
    for p in tab.result_pane.select(pn.pane.Bokeh):
        for f in p.object.select({"type": Plot}):
            out.append(f.title.text if f.title else "")
            out += [a.axis_label or "" for a in f.axis]
            out += [str(it.label) for lg in f.select({"type": Legend}) for it in lg.items]
            out += [str(h.tooltips) for h in f.select({"type": HoverTool})]
    return out


def _figures(tab):
    return [f for p in tab.result_pane.select(pn.pane.Bokeh) for f in p.object.select({"type": Plot})]


# --------------------------------------------------------------------------
# the one results table


def test_error_column_is_estimate_minus_truth_and_error_over_sigma_their_ratio(results):
    r = results["S"]
    truth = _truth_case_units(SOLAR_CASE)
    rows = {row.name: row for row in parameter_table(r)}
    assert list(rows) == list(r.case.parameters)
    for n, t in truth.items():
        row = rows[n]
        est = math.degrees(r.values[n]) if PARAMETERS[n].unit.startswith("deg") else r.values[n]
        assert row.estimate == pytest.approx(est, rel=1e-12)
        assert row.truth == pytest.approx(t, rel=1e-12)
        diff = est - t
        if PARAMETERS[n].unit == "deg":       # hand wrapping into (-180, 180]
            diff = (diff + 180.0) % 360.0 - 180.0
            diff = 180.0 if diff == -180.0 else diff
        assert row.error == pytest.approx(diff, rel=1e-9, abs=1e-9), n
        if r.case.parameters[n].fixed:
            assert row.sigma is None and row.ratio is None
        else:
            assert row.ratio == pytest.approx(row.error / row.sigma, rel=1e-12), n
    page = parameter_table_html(r)
    for heading in ("estimate", "truth", "error (estimate - truth)", "error / sigma", "unit"):
        assert f"<th>{heading}</th>" in page or f">{heading}</th>" in page


def test_an_angle_error_across_0_360_deg_is_wrapped_by_hand(results):
    r = results["S"]
    # psi estimated at 359 deg with truth 1 deg is 2 deg short; phi at 1 deg with truth 359 deg 2 deg past
    values = {**r.values, "psi": math.radians(359.0), "phi": math.radians(1.0)}
    truth = {**r.case.truth, "psi": math.radians(1.0), "phi": math.radians(359.0)}
    moved = dataclasses.replace(r, values=values, case=r.case.replace(truth=truth))
    rows = {row.name: row for row in parameter_table(moved)}
    assert rows["psi"].error == pytest.approx(-2.0, abs=1e-9)
    assert rows["phi"].error == pytest.approx(2.0, abs=1e-9)
    # the half-open interval (-180, 180]: half a turn either way is +180
    # by hand, to float precision (the wrap is core.frames.wrap_angle, in radians)
    for d, w in ((180.0, 180.0), (-180.0, 180.0), (190.0, -170.0), (-540.0, 180.0), (359.0, -1.0), (0.0, 0.0)):
        assert wrap_deg(d) == pytest.approx(w, abs=1e-9), d


def test_each_parameter_row_carries_its_meaning_as_tooltip(results):
    page = parameter_table_html(results["S"])
    for n in results["S"].case.parameters:
        assert re.search(f"<tr title='([^']*)'[^>]*><td>{re.escape(n)}</td>", page).group(1) == \
            PARAMETERS[n].meaning.replace("'", "&#x27;"), n


def test_numbers_use_one_format_per_kind_angles_fixed_decimals(results):
    page = parameter_table_html(results["S"])
    cells = re.findall(r"<td>(psi|alpha|phi)</td><td[^>]*>([^<]*)</td>", page)
    assert len(cells) == 3 and all(re.fullmatch(r"-?\d+\.\d{3}", v) for _, v in cells)


# --------------------------------------------------------------------------
# status: stopped or off the noise floor, everywhere


def test_a_stopped_run_is_marked_in_the_header_the_table_and_the_report(results):
    r = results["S stopped"]
    assert r.cancelled
    tab = _tab(r)
    head = tab.result_pane.objects[0].object
    assert "stopped by the user" in head and r.message in head
    page = " ".join(_texts(tab))
    assert SIGMA_HEADING["stopped"] == "1-sigma (stopped run: not a converged fit)"
    assert SIGMA_HEADING["stopped"] in page and "not a converged fit" in summary_html(r)
    # the sigma cells are grey
    assert re.search(r"<td>wx</td><td[^>]*>[^<]*</td><td style='[^']*color:#8a8a8a", page)
    report = " ".join(d.text for d in result_layout(r).select({"type": Div}))
    assert "stopped by the user" in report and SIGMA_HEADING["stopped"] in report


def test_a_run_off_the_noise_floor_is_marked_and_a_finished_one_is_not(results):
    r = dataclasses.replace(results["S"], floor_reached=False, cancelled=False)
    tab = _tab(r)
    assert "did not reach the noise floor" in tab.result_pane.objects[0].object
    assert SIGMA_HEADING["not-at-floor"] in " ".join(_texts(tab))
    good = dataclasses.replace(results["S"], floor_reached=True, cancelled=False)
    page = summary_html(good)
    assert "<th>1-sigma</th>" in page and "wb-warning" not in page
    assert ">finished<" in _tab(good).result_pane.objects[0].object


def test_the_header_names_case_method_start_status_and_quality(results):
    r = results["S"]
    start = datetime(2026, 3, 1, 12, 34, 56, 789000, tzinfo=UTC)
    head = _tab(r, started_utc=start).result_pane.objects[0].object
    m = method_of_result(r)
    for text in (r.case.name, m.label, "2026-03-01 12:34:56", f"{r.J:.5g} A<sup>2</sup>",
                 f"reduced chi-square {r.chi2:.3f}", f"p = {r.floor_p:.2g} at {r.floor_dof} dof"):
        assert text in head, text
    g = results["G"]
    head = _tab(g).result_pane.objects[0].object
    assert method_of_result(g).label in head and "axis residual" in head and "started" not in head
    assert f"p = {g.floor_p:.2g} at {g.floor_dof} dof" in head


# --------------------------------------------------------------------------
# stale and cleared states


def test_mark_stale_clear_and_show_move_the_state_and_the_downloads(results):
    r = results["S"]
    tab = ResultTab(_Session())
    downloads = (tab.w_dl_json, tab.w_dl_csv, tab.w_dl_aem, tab.w_dl_toml)
    assert tab.state == "empty" and all(w.disabled for w in downloads)
    tab.mark_stale("population 20 -> 40")        # nothing to mark
    assert tab.state == "empty" and not tab.banner.visible
    tab.show(r)
    assert tab.state == "current" and not any(w.disabled for w in downloads)
    assert not tab.banner.visible and "previous run" not in " ".join(w.label for w in downloads)
    shown = list(tab.result_pane.objects)
    tab.mark_stale("population 20 -> 40")
    assert tab.state == "stale" and tab.banner.visible
    assert "Settings changed since this run" in tab.banner.object and "population 20 -&gt; 40" in tab.banner.object
    assert "Run the fit again" in tab.banner.object
    assert tab.result_pane.objects == shown                  # the result stays visible
    assert all("previous run" in w.label and not w.disabled for w in downloads)
    tab.show(r)
    assert tab.state == "current" and not tab.banner.visible
    assert all("previous run" not in w.label for w in downloads)
    tab.clear("Another case was loaded: run a fit.")
    assert tab.state == "empty" and all(w.disabled for w in downloads) and not tab.banner.visible
    assert [o.object for o in tab.result_pane.objects] == ["Another case was loaded: run a fit."]


# --------------------------------------------------------------------------
# method-specific views and figures


def test_a_method_g_result_tab_has_nothing_of_method_s(results):
    tab = _tab(results["G"])
    text = " ".join(_texts(tab))
    for word in ("A^2", "A²", "A<sup>2</sup>", "current", "panel I"):
        assert word.lower() not in text.lower(), word
    assert "J (dimensionless)" in text and "antenna axis" in text


def test_a_method_s_result_tab_has_nothing_of_method_g(results):
    text = " ".join(_texts(_tab(results["S"]))).lower()
    for word in ("antenna", "satellite", "gnss", "sky"):
        assert word not in text, word
    assert "j, a²" in text


def test_a_method_s_result_shows_the_currents_sun_directions_against_the_fit(results):
    # the Sun direction in body axes that the lit panels give per sample,
    # beside the fitted motion's (workbench.methods.sun_vector_comparison),
    # and the search path that gave the estimate
    tab = _tab(results["S"])
    names = [f.name for f in _figures(tab)]
    assert "wb-sun-vector" in names
    text = " ".join(_texts(tab))
    assert results["S"].search_path == "sun-vector"
    assert "Sun direction in body axes" in text and "search path: sun-vector" in text
    assert "angle between estimate and fit" in text
    assert "wb-sun-vector" not in [f.name for f in _figures(_tab(results["G"]))]


def test_the_j_axis_carries_the_methods_unit(results):
    for key, label in (("S", "J, A²"), ("G", "J (dimensionless)")):
        r = results[key]
        f = convergence_figure(r.history, J_unit=method_of_result(r).J_unit)
        assert f.yaxis[0].axis_label == label
    # the default (the fit tab's call) keeps method S's unit
    assert convergence_figure([]).yaxis[0].axis_label == "J, A²"


def test_sky_figures_carry_labelled_elevation_rings_where_a_satellite_of_that_elevation_sits():
    axis = np.array([1.0, 0.0, 0.0])
    # lines of sight at 60, 30 and 0 deg elevation above the antenna's horizon (90 - off-axis angle)
    los = np.array([[math.cos(math.radians(90 - e)), math.sin(math.radians(90 - e)), 0.0] for e in (60, 30, 0)])
    f = sky_figure(los, [True] * 3, [True] * 3, axis, 65.0, ids=["a", "b", "c"])
    points = next(r for r in f.renderers if r.name == "tracked").data_source.data
    radius = np.hypot(points["x"], points["y"])
    for e, rad in zip((60, 30, 0), radius, strict=True):
        ring = next(r for r in f.renderers if r.name == f"elevation {e} deg").data_source.data
        np.testing.assert_allclose(np.hypot(ring["x"], ring["y"]), rad, atol=1e-9)
        label = next(r for r in f.renderers if r.name == f"elevation {e} deg label").data_source.data
        assert label["text"][0].startswith(f"{e}°")
    # the legend is outside the data area
    assert not [m for m in f.center if isinstance(m, Legend)] and [m for m in f.below if isinstance(m, Legend)]


def test_every_result_sky_plot_has_the_rings(results):
    sky, _ = gnss_data_figures(results["G"].problem, result=results["G"])
    assert sky and all({"elevation 0 deg", "elevation 30 deg", "elevation 60 deg"} <=
                       {r.name for r in f.renderers} for f in sky)


def test_tracked_counts_and_angles_are_on_separate_axes(results):
    g = results["G"]
    _, (fc, fn) = gnss_data_figures(g.problem, result=g)
    angle = next(r for r in fn.renderers if r.name == "angle between estimate and fit")
    count = next(r for r in fn.renderers if r.name == "satellites tracked")
    assert angle.y_range_name == "angle" and count.y_range_name == "default"
    assert fn.yaxis[0].axis_label == "satellites tracked"
    assert [a.axis_label for a in fn.right if hasattr(a, "axis_label")] == ["angle, deg"]


# --------------------------------------------------------------------------
# the free tumbler: its result in the tab and in the HTML report


def _residual_plot(plots):
    """The residual figure among ``plots``, its points by legend label (the channel)."""
    (res,) = [p for p in plots if p.title is not None and p.title.text == "residuals, measured - model"]
    return {r.name: np.asarray(r.data_source.data["y"], float) for r in res.renderers}


def _tumbler_truth(r):
    """Measured - model at the arc's samples, per channel, from the result's own fit (its
    ArcFit's samples and model), and the channels without a sample in the arc (dead)."""
    f = r.fit
    dead = [c for j, c in enumerate(f.columns) if not np.isfinite(f.y[:, j]).any()]
    return {c: f.y[:, j] - f.model[:, j] for j, c in enumerate(f.columns)}, dead


def test_the_tumbler_report_holds_its_residual_plot_read_back_from_the_html(tumbler_result, tmp_path):
    import json as json_

    from bokeh.document import Document

    from workbench.viz.figures import NOT_FITTED, SUN_FRAME_NOTE, write_report
    r = tumbler_result
    path = tmp_path / "report.html"
    write_report(r, path)
    text = path.read_text()
    # truth: the report's embedded document (HTML-escaped in its script tag, as Bokeh writes
    # it) read back by Bokeh's own deserializer
    (script,) = re.findall(r'<script type="application/json" id="[^"]*">\s*(.*?)\s*</script>', text, re.S)
    (doc_json,) = json_.loads(html_unescape(script)).values()
    plots = list(Document.from_json(doc_json).select({"type": Plot}))
    drawn = _residual_plot(plots)
    truth, dead = _tumbler_truth(r)
    assert dead == ["Ipy"]          # UGUISU's +Y channel is dead (data/README.md)
    assert set(drawn) == {c for c in truth if c not in dead} | {f"{c} ({NOT_FITTED})" for c in dead}
    for c, want in truth.items():
        if c in dead:
            assert np.isnan(drawn[f"{c} ({NOT_FITTED})"]).all()      # no model, no residual
        else:
            np.testing.assert_allclose(drawn[c], want, rtol=0, atol=1e-12)
    # one measured-vs-model figure per panel, the dead one says so; the header, the table and the frame
    titles = [p.title.text for p in plots if p.title is not None]
    assert sorted(t for t in titles if t.split(" ")[0] in r.fit.columns) == sorted(
        c + (f" ({NOT_FITTED})" if c in dead else "") for c in r.fit.columns)
    assert "continuation stage" in " ".join(titles)
    divs = " ".join(d.text for d in Document.from_json(doc_json).select({"type": Div}))
    assert html_escape(r.message) in divs and html_escape(SUN_FRAME_NOTE) in divs
    for n in r.case.parameters:
        assert f"<td>{n}</td>" in divs


def test_the_tumbler_result_tab_draws_no_model_for_its_dead_channel(tumbler_result):
    from workbench.viz.figures import NOT_FITTED
    r = tumbler_result
    tab = _tab(r)
    figs = _figures(tab)
    drawn = _residual_plot(figs)
    truth, dead = _tumbler_truth(r)
    for c, want in truth.items():
        got = drawn[f"{c} ({NOT_FITTED})" if c in dead else c]
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    for f in figs:
        if f.title is not None and f.title.text == f"{dead[0]} ({NOT_FITTED})":
            model = [x for x in f.renderers if x.name == "model"][0]
            assert np.isnan(np.asarray(model.data_source.data["y"], float)).all()
            break
    else:
        pytest.fail("no figure of the dead channel")
    assert any("rotation about the Sun line is not observable" in t for t in _texts(tab))


def test_hover_tools_show_time_and_value_never_an_index_or_screen_position(results):
    figs = []
    for r in results.values():
        figs += _figures(_tab(r))
        figs += list(result_layout(r).select({"type": Plot}))
    hovers = [h for f in figs for h in f.select({"type": HoverTool})]
    assert len(hovers) >= len(figs)
    for h in hovers:
        tips = str(h.tooltips)
        assert "$index" not in tips and "$sx" not in tips and "$sy" not in tips and "index" not in tips
    fa, _ = attitude_figures(results["S"].t, results["S"].q, results["S"].omega_B)
    assert fa.select({"type": HoverTool})[0].tooltips == [("", "$name"), ("time", "@x{0.0} min"),
                                                          ("angle", "@y{0.0} deg")]


def test_result_figures_stretch_with_the_pane_and_keep_legends_off_the_data(results):
    for key in ("S", "G"):
        tab = _tab(results[key])
        for f in _figures(tab):
            if f.frame_width is not None:       # the square sky plots keep their size
                continue
            assert f.sizing_mode == "stretch_width" and f.min_width <= 340 and f.max_width >= 1400, f.title.text
            assert not [m for m in f.center if isinstance(m, Legend)], f.title.text
    figs = currents_figures(np.arange(3.0), np.ones((3, 2)), ["I1", "I2"], stretch=False, width=420)
    assert figs[0].width == 420 and figs[0].sizing_mode is None


# --------------------------------------------------------------------------
# the Help tab


def test_the_help_glossary_names_every_parameter_with_unit_meaning_box_and_limits():
    shared, tumbler = glossary_html().split("Free tumbler")
    for specs, page in ((PARAMETERS, shared), (TUMBLER_PARAMETERS, tumbler)):
        for n, s in specs.items():
            if specs is TUMBLER_PARAMETERS and PARAMETERS.get(n) == s:
                continue        # the same as methods S and G's row
            m = re.search(f"<tr><td><b>{re.escape(n)}</b></td><td>([^<]*)</td><td>([^<]*)</td>"
                          f"<td>([^<]*)</td><td>([^<]*)</td></tr>", page)
            assert m, n
            assert m.group(1) == (s.unit or "-") and m.group(2) == s.meaning.replace("'", "&#x27;")
            assert m.group(3) == f"{s.bounds[0]:g} .. {s.bounds[1]:g}"
    assert "<td><b>lambda</b></td><td>-</td>" in shared and "0 .. ∞" in shared     # lambda: positive
    text = " ".join(str(o.object) for o in HelpTab().__panel__().select(pn.pane.Markdown))
    for word in ("noise floor", "p-value", f"p >= {ACCEPT_P:g}", "stopped by the user",
                 "did not reach the noise floor", "finished", "Download", "3-D view", "Campaign"):
        assert word in text, word


def test_the_page_has_a_help_tab_last():
    app = ReconApp()
    names = list(app.tabs._names)
    assert names[-1] == "Help" and names.index("Campaign") < names.index("Help")
    assert app.tabs[-1] is app.help_tab.__panel__()


# --------------------------------------------------------------------------
# in a browser: the header, the table, plots that grow with the window


def _figure_width(pg, name):
    """The on-screen width (px) of the Bokeh figure named ``name``, or -1 while it is not drawn."""
    return pg.evaluate("""(name) => {
        for (const doc of Bokeh.documents) {
            const m = doc.get_model_by_name(name);
            if (m) { const v = Bokeh.index.find_one(m); if (v) return v.el.getBoundingClientRect().width; }
        }
        return -1; }""", name)


@pytest.mark.browser
def test_result_header_table_and_plots_that_grow_with_the_window(panel_server):
    from playwright.sync_api import sync_playwright
    from test_app_browser import CHROMIUM, CHROMIUM_ARGS, fast_settings, open_app, shot, wait_text
    t0 = time.monotonic()
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            pg = b.new_context(viewport={"width": 1280, "height": 800}).new_page()
            open_app(pg, panel_server["url"])
            fast_settings(pg, polish=False, **{"Max generations": 10})  # no polish: the fit's quality is not checked
            pg.get_by_role("button", name="▶ Run fit").click()
            wait_text(pg, re.compile(r"Finished after \d+ generations"), timeout=120)
            wait_text(pg, "fit quality", timeout=90)
            pg.get_by_text("error / sigma", exact=True).first.wait_for(state="visible", timeout=60000)
            assert pg.get_by_text(re.compile(r"^S · solar-panel currents$")).first.is_visible()
            pg.wait_for_function("(n) => { for (const d of Bokeh.documents) { const m = d.get_model_by_name(n);"
                                 " if (m) { const v = Bokeh.index.find_one(m);"
                                 " if (v && v.el.getBoundingClientRect().width > 0) return true; } }"
                                 " return false; }", arg="wb-residuals", timeout=90000)
            narrow = _figure_width(pg, "wb-residuals")
            shot(pg, "results_1280x800")
            pg.set_viewport_size({"width": 1920, "height": 1080})
            # a state, not a timing: the plot is re-laid out wider than at 1280 px
            pg.wait_for_function("([n, w]) => { for (const d of Bokeh.documents) { const m = d.get_model_by_name(n);"
                                 " if (m) { const v = Bokeh.index.find_one(m);"
                                 " if (v && v.el.getBoundingClientRect().width > w + 300) return true; } }"
                                 " return false; }", arg=["wb-residuals", narrow], timeout=90000)
            wide = _figure_width(pg, "wb-residuals")
            shot(pg, "results_1920x1080")
            pg.mouse.move(1100, 600)
            pg.mouse.wheel(0, 700)
            pg.get_by_text("Measured vs model currents per panel").first.wait_for(state="visible")
            shot(pg, "results_plots_1920x1080")
            pg.set_viewport_size({"width": 1280, "height": 800})
            pg.get_by_text("Help", exact=True).first.click()
            pg.get_by_text("Parameters (methods S and G)").first.wait_for(state="visible", timeout=60000)
            shot(pg, "help_1280x800")
        finally:
            b.close()
    print(f"residual plot {narrow:.0f} px wide at 1280 px, {wide:.0f} px at 1920 px; "
          f"{time.monotonic() - t0:.1f} s")
    assert panel_server["proc"].poll() is None
