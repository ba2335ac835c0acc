"""The Panel app in a real browser: headless Debian chromium driven by playwright.

A real ``workbench serve`` (``panel serve apps/recon.py``) runs on a free
127.0.0.1 port (fixture ``panel_server`` in conftest.py). Screenshots of
each step (1280 x 800) go to ``test-artifacts/``. Bokeh renders into shadow
DOM: locators (``get_by_role``, ``get_by_text``, CSS) pierce open shadow
roots.

What is checked: the page opens with the sample case; a telemetry file is
uploaded through the file input; Run streams the convergence plot (the
plot's data source, read in the page, is seen at three or more lengths) and
Stop ends that run; a second run to its end lists every parameter in its
result table; a malformed CSV and an
over-limit file show an error and the page keeps working. Pages fitting at
once on one server are tests/test_load.py; Stop on one of two sessions
leaving the other running is tests/test_app_state.py. The small fit
settings are typed into the widgets.
"""

import json
import math
import re
import time
from pathlib import Path

import pytest
from helpers import ARTIFACTS, CHROMIUM, CHROMIUM_ARGS, open_app, shot  # noqa: F401 - other modules import them from here

pytestmark = pytest.mark.browser

ROOT = Path(__file__).resolve().parent.parent
PARAMETER_NAMES = ("wx", "wy", "wz", "psi", "alpha", "phi", "A", "lambda", "mu", "p", "k_a")
#: A fit that lasts a few seconds on the full sample arc (typed into the widgets).
FAST = {"Population": 40, "Max generations": 300, "Min generations": 0, "Tolerance, A²": 0,
        "Restarts": 1, "Seed": 3}
#: The status line of a running fit.
RUNNING = re.compile(r"Run 1 · generation \d+")


@pytest.fixture(scope="module")
def telemetry_csv(tmp_path_factory):
    """Synthetic telemetry of the sample case (the simulator, seed 7)."""
    from workbench.io.case import load_case
    from workbench.io.telemetry import write_telemetry_csv
    from workbench.simulation import simulate
    case = load_case(ROOT / "data" / "aist-like" / "case.toml")
    sim = simulate(case, seed=7, noise_sigma=0.01)
    d = tmp_path_factory.mktemp("upload")
    path = d / "aist_upload.csv"
    write_telemetry_csv(path, sim.t_s, sim.currents, sim.columns, sim.epoch)
    lines = path.read_text().splitlines()
    cells = lines[5].split(",")
    cells[3] = "0.3x"
    lines[5] = ",".join(cells)
    (d / "malformed.csv").write_text("\n".join(lines) + "\n")
    (d / "huge.csv").write_text(path.read_text() * 400)  # > the 1 MB limit of the fixture
    return path








def upload(pg, path, expect):
    pg.locator("input[type=file][accept='.csv,.txt']").set_input_files(str(path))
    pg.get_by_text(expect).first.wait_for(timeout=30000)


def open_card(pg, title):
    pg.get_by_text(title).first.click()


def type_number(pg, label, value):
    box = pg.get_by_label(label, exact=True)
    box.fill(str(value))
    box.press("Enter")


def set_polish(pg, on):
    """Tick or untick the local polish in the open 'Fit settings' card (its label wraps no input)."""
    pg.locator(".bk-Checkbox", has_text="Local polish (least squares)").locator("input[type=checkbox]").set_checked(on)


def fast_settings(pg, start="de", polish=None, **overrides):
    """Type the small fit settings into the 'Fit settings' card; ``start``:
    the method-S start (``"de"``: DE's generations, streamed; None: the default);
    ``polish``: tick or untick the local polish (None: the case's own)."""
    open_card(pg, "3 · Fit settings")
    for label, value in {**FAST, **overrides}.items():
        type_number(pg, label, value)
    pg.get_by_label("Strategy", exact=True).select_option("published")
    if start is not None:
        pg.get_by_label("Start (method S)", exact=True).select_option(start)
    if polish is not None:
        set_polish(pg, polish)
    open_card(pg, "3 · Fit settings")  # fold it again


def plotted_points(pg):
    """Length of the convergence plot's data source, read in the page (debug hook)."""
    return pg.evaluate("""() => {
        for (const doc of Bokeh.documents) {
            const m = doc.get_model_by_name('wb-convergence');
            if (m) return m.data.generation.length;
        }
        return -1; }""")


def edit_cell(cell, value, timeout=120):
    """Type ``value`` into a Tabulator cell's editor. A click while the server still sends the
    table of an earlier change re-renders it and closes the editor: click again until the
    editor is there (a state, waited for up to ``timeout`` s)."""
    from playwright.sync_api import TimeoutError as PlaywrightTimeout

    editor = cell.locator("input")
    deadline = time.monotonic() + timeout
    while True:
        cell.click()
        try:
            editor.wait_for(state="visible", timeout=5000)
            editor.fill(value)
            editor.press("Enter")
            return
        except PlaywrightTimeout:
            if time.monotonic() > deadline:
                raise


def wait_text(pg, pattern, timeout=120):
    pg.get_by_text(pattern).first.wait_for(timeout=timeout * 1000)


def test_page_opens_with_the_sample_case(page):
    t0 = time.monotonic()
    wait_text(page, "Attitude reconstruction workbench")
    wait_text(page, re.compile(r"Case aist-like"))
    for name in ("wx", "psi", "lambda", "k_a"):
        assert page.get_by_role("gridcell", name=name, exact=True).count() >= 1
    for tab in ("Data", "Fit (live)", "Result"):
        assert page.get_by_text(tab, exact=True).count() >= 1
    shot(page, "01_opened")
    print(f"page ready in {time.monotonic() - t0:.1f} s after load")


def test_upload_stream_and_stop_a_run_then_a_run_to_its_end_and_its_result(page, telemetry_csv):
    upload(page, telemetry_csv, re.compile(r"aist_upload\.csv: 69 samples"))
    wait_text(page, re.compile(r"telemetry aist_upload\.csv \(69 samples"))
    wait_text(page, "Raw samples and the smoothed series")
    time.sleep(1.0)
    shot(page, "02_uploaded")
    # a run that cannot end by itself (100 000 generations, tolerance 0): the
    # page is watched until it has shown three plot lengths, however fast the
    # fit or slow the browser, then stopped
    fast_settings(page, **{"Max generations": 100_000})
    page.get_by_role("button", name="▶ Run fit").click()
    seen = []  # distinct lengths of the plot's data source seen in the page
    deadline = time.monotonic() + 180
    while len(seen) < 3:
        assert time.monotonic() < deadline, f"the plot did not grow three times in 180 s: lengths seen {seen}"
        n = plotted_points(page)
        if n > 0 and (not seen or n != seen[-1]):
            seen.append(n)
        time.sleep(0.1)
    print(f"lengths seen {seen}")
    # the plot was streamed in several updates, each longer than the last
    assert seen == sorted(seen)
    shot(page, "03_running")
    # the main area scrolled back to the top for the Fit tab
    assert page.get_by_text(RUNNING).first.is_visible()
    t1 = time.monotonic()
    page.get_by_role("button", name="■ Stop").click()
    wait_text(page, re.compile(r"Stopped after \d+ generations"), timeout=60)
    text = page.get_by_text(re.compile(r"Stopped after \d+ generations")).first.inner_text()
    server_s = float(re.search(r"ended ([0-9.]+) s after Stop", text).group(1))
    # a figure for the log, not a check: the time depends on the machine
    print(f"stop shown {time.monotonic() - t1:.2f} s after the click; the fit ended {server_s:.2f} s "
          "after the server got Stop")
    wait_text(page, "Stopped by the user")
    stopped_points = plotted_points(page)
    assert seen[-1] <= stopped_points < 100_000
    shot(page, "07_stopped")

    # a second run of 120 generations, to its end: its own plot (not the stopped run's
    # continued: one point per generation), result table and JSON
    first_gens = 120
    fast_settings(page, **{"Max generations": first_gens})
    t0 = time.monotonic()
    page.get_by_role("button", name="▶ Run fit").click()
    wait_text(page, re.compile(r"Finished after \d+ generations"), timeout=180)
    run_s = time.monotonic() - t0
    # the status line can come before the plot's last update reaches the page
    deadline = time.monotonic() + 60
    while (points := plotted_points(page)) != first_gens and time.monotonic() < deadline:
        time.sleep(0.2)
    print(f"second run {run_s:.1f} s, {points} points (the stopped run had {stopped_points})")
    assert points == first_gens
    wait_text(page, "Estimated parameters")
    # the stopped run's table is replaced by this run's: wait for each row, not a count at one instant
    for name in PARAMETER_NAMES:
        page.get_by_role("cell", name=name, exact=True).first.wait_for(timeout=60000)
    time.sleep(1.0)
    shot(page, "04_result")
    # the result JSON downloads and names every parameter
    with page.expect_download(timeout=30000) as dl:
        page.get_by_text("Result JSON", exact=True).click()
    doc = json.loads(Path(dl.value.path()).read_text())
    assert set(doc["parameters"]) == set(PARAMETER_NAMES) and doc["generations"] == points
    assert not doc["cancelled"]
    page.mouse.move(850, 500)
    page.mouse.wheel(0, 900)
    time.sleep(0.5)
    shot(page, "05_result_plots")


def test_bad_files_show_an_error_and_the_page_keeps_working(page, telemetry_csv):
    bad = telemetry_csv.parent / "malformed.csv"
    upload(page, bad, re.compile(r"malformed\.csv: row 6, column I3"))
    assert page.get_by_text("not a number").count() >= 1
    shot(page, "08_malformed")
    huge = telemetry_csv.parent / "huge.csv"
    upload(page, huge, re.compile(r"upload limit is 1 MB"))
    shot(page, "09_too_large")
    upload(page, telemetry_csv, re.compile(r"aist_upload\.csv: 69 samples"))
    assert page.get_by_text(re.compile(r"^Problem:")).count() == 0
    # edit the parameter table: the upper bound of wx, in deg/s
    cell = page.locator(".tabulator-row").first.locator(".tabulator-cell[tabulator-field=upper]")
    edit_cell(cell, "1.5")
    # no local polish: the run only has to end (the page keeps working), not to fit well
    fast_settings(page, polish=False, **{"Max generations": 20})
    page.get_by_role("button", name="▶ Run fit").click()
    wait_text(page, re.compile(r"Finished after \d+ generations"), timeout=120)
    wait_text(page, "Estimated parameters")
    # the downloaded case TOML carries the edits (truth: the workbench loader, radians)
    with page.expect_download(timeout=30000) as dl:
        page.get_by_text("Case TOML (reproduce)", exact=True).click()
    from workbench.io.case import load_case
    case = load_case(Path(dl.value.path()).read_text(), base_dir=telemetry_csv.parent)
    assert case.parameters["wx"].bounds[1] == pytest.approx(math.radians(1.5), rel=1e-12)
    assert case.de.max_generations == 20 and case.de.population == FAST["Population"]
    assert case.telemetry_file.name == "aist_upload.csv"
    shot(page, "10_after_errors_run")


def test_gnss_demo_in_the_browser_switch_sky_plot_and_fit(page):
    # method G: pick the bundled GNSS case, see the method switch and the sky
    # plots, run a small fit and see the axis comparison in the Result tab
    page.get_by_label("Bundled case", exact=True).select_option("gnss-demo")
    wait_text(page, re.compile(r"epochs of tracked GNSS satellites"))
    wait_text(page, "Lines of sight around the estimated antenna axis", timeout=60)
    assert page.get_by_text("G · GNSS visibility").count() >= 1
    shot(page, "gnss_01_data")
    open_card(page, "3 · Fit settings")
    for label, value in {"Population": 30, "Max generations": 20, "Min generations": 0, "Restarts": 1}.items():
        type_number(page, label, value)
    # no local polish: the result's plots are checked, not the fit's quality
    set_polish(page, False)
    open_card(page, "3 · Fit settings")
    page.get_by_role("button", name="▶ Run fit").click()
    wait_text(page, re.compile(r"Finished after"), timeout=300)
    wait_text(page, "Antenna axis: per-epoch estimates vs the fitted motion", timeout=60)
    shot(page, "gnss_02_result")


def test_birds_sample_fits_to_the_end_and_shows_its_result_residuals_and_sun_frame_scene(page):
    # the free tumbler on real BIRDS-3 telemetry: pick the bundled case, run a small fit to its
    # end, then its Result tab (header, per-panel scales, the residual plot with the dead channel
    # named) and its 3-D view in the Sun frame (no nadir or Earth presets, the caption saying
    # what cannot be seen). Truth for the dead channel: data/README.md (UGUISU's +Y panel).
    page.get_by_label("Bundled case", exact=True).select_option("birds-uguisu")
    wait_text(page, re.compile(r"Method T · free tumbler"), timeout=60)
    wait_text(page, "The session as read; shaded: the arc the fit sees", timeout=60)
    assert not page.get_by_text("Orbit TLE").first.is_visible()
    # a small DE: what is checked is the result's layout and its stage count, not the fit's quality
    open_card(page, "3 · Fit settings")
    for label, value in {"Population": 10, "Max generations": 4, "Restarts": 1}.items():
        type_number(page, label, value)
    open_card(page, "3 · Fit settings")
    page.get_by_role("button", name="▶ Run fit").click()
    wait_text(page, re.compile(r"Finished after \d+ generations"), timeout=300)
    wait_text(page, "Per-panel peak currents", timeout=90)
    wait_text(page, re.compile(r"free tumbler: RMS [\d.]+ mA over \d+ samples"), timeout=60)
    # the residual plot, drawn, one series per panel: the dead one named, with no points
    page.wait_for_function("(n) => { for (const d of Bokeh.documents) { const m = d.get_model_by_name(n);"
                           " if (m) { const v = Bokeh.index.find_one(m);"
                           " if (v && v.el.getBoundingClientRect().width > 0) return true; } }"
                           " return false; }", arg="wb-residuals", timeout=90000)
    series = page.evaluate("""() => { for (const d of Bokeh.documents) { const m = d.get_model_by_name('wb-residuals');
        if (m) return m.renderers.map(r => [r.name, Array.from(r.data_source.data.y).filter(Number.isFinite).length]); }
        return null; }""")
    counts = dict(series)
    assert set(counts) == {"Ipy (dead channel: not fitted)", "Ipx", "Imz", "Imx", "Ipz"}
    assert counts["Ipy (dead channel: not fitted)"] == 0 and min(counts[c] for c in ("Ipx", "Imz", "Imx", "Ipz")) > 0
    # the convergence plot has one point per continuation stage (each stage one J)
    stages = page.evaluate("""() => { for (const d of Bokeh.documents) {
        const m = d.get_model_by_name('wb-convergence'); if (m) return m.data.generation.length; }
        return -1; }""")
    assert stages == 4        # one run: heads of 30, 60 and 110 s and the whole arc (not one per generation)
    shot(page, "tumbler_result_1280")
    page.mouse.move(900, 500)
    page.mouse.wheel(0, 900)
    shot(page, "tumbler_result_plots_1280")
    page.get_by_role("tab", name="3-D view").click()
    wait_text(page, "Sun frame of the free tumbler", timeout=60)
    wait_text(page, re.compile(r"rotation about the Sun line is not observable"), timeout=60)
    assert page.get_by_role("button", name="Nadir view").is_disabled()
    assert page.get_by_role("button", name="Whole Earth").is_disabled()
    assert page.get_by_role("button", name="Sun view").is_enabled()
    assert page.get_by_text(re.compile(r"^nadir \(toward")).count() == 0
    page.get_by_role("button", name="Sun view").click()
    page.get_by_text("Sun frame of the free tumbler").first.scroll_into_view_if_needed()
    shot(page, "tumbler_3d_1280")
    page.get_by_text("Legend", exact=True).first.scroll_into_view_if_needed()
    shot(page, "tumbler_3d_legend_1280")
