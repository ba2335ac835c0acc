"""The app walked through as a new analyst would, in a real browser.

Headless Debian chromium (playwright) on the served app (fixture
``panel_server``), one page walked through by the tests in their order.
What is checked, each as a state waited for with a generous deadline
(never a timing):

* Run disables itself in the browser at the click (a double click starts
  one fit and raises no error), the progress bar and line appear, and the
  time from the click to each is printed (a figure for the log, not an
  assertion);
* three bad fields typed at once are all marked, listed with their labels,
  and Run is disabled with the reason; fixing them clears it all;
* in a method-G view no method-S control is shown;
* after a case switch the last run's result is not shown as the new case's;
* the tabs are keyboard tabs (``role="tab"``, Enter picks one);
* the dark-theme switch reloads the page dark and the session (case and
  the run) comes back, the plots drawn on the dark background.

Screenshots of every tab at 1280 x 800 and 1920 x 1080 go to
``test-artifacts/`` (looked at, not compared); at both sizes no tab is
wider than the window.
"""

import re
import time

import pytest
from helpers import active_tab, app_page
from test_app_browser import (
    fast_settings,
    open_card,
    set_polish,
    shot,
    type_number,
    wait_text,
)

pytestmark = pytest.mark.browser

RUNNING = re.compile(r"Run 1 · generation \d+")


@pytest.fixture(scope="module")
def page(browser, panel_server):
    """One page walked through by every test here, in order (each leaves its cards folded)."""
    ctx, pg = app_page(browser, panel_server["url"])
    yield pg
    ctx.close()
    assert panel_server["proc"].poll() is None, "the server died"
TABS = ("Data", "Fit (live)", "Result", "3-D view", "Campaign", "Runs", "Help")




def every_tab_at_1280_and_1920(page):
    """Screenshots of every tab at both sizes; each fits the window's width."""
    main_height = """() => {
        function* walk(r) {
            for (const e of r.querySelectorAll('*')) { yield e; if (e.shadowRoot) yield* walk(e.shadowRoot); } }
        // the main area: of the wide elements that scroll themselves, the tallest content
        let h = -1;
        for (const e of walk(document)) {
            const y = getComputedStyle(e).overflowY;
            if ((y === 'auto' || y === 'scroll') && e.getBoundingClientRect().width > 600)
                h = Math.max(h, e.scrollHeight);
        }
        return h; }"""
    # nothing shown in the main area reaches past its right edge (Bokeh's renderer
    # placeholders, empty boxes the tabs clip, do not count)
    past_main = """() => {
        function* walk(r) {
            for (const e of r.querySelectorAll('*')) { yield e; if (e.shadowRoot) yield* walk(e.shadowRoot); } }
        let main = null;
        for (const e of walk(document))
            if (String(e.className).includes('scrollable-vertical') && e.getBoundingClientRect().width > 600) main = e;
        const right = main.getBoundingClientRect().right, out = [];
        for (const e of walk(main)) {
            const r = e.getBoundingClientRect();
            if (r.width > 0 && r.right > right + 1 && getComputedStyle(e).visibility === 'visible'
                && !String(e.className).includes('bk-GlyphRenderer'))
                out.push(`${String(e.className).slice(0, 60)} (${Math.round(r.right - right)} px)`);
        }
        return out.slice(0, 3); }"""
    tabs_height = """() => {
        function* walk(r) {
            for (const e of r.querySelectorAll('*')) { yield e; if (e.shadowRoot) yield* walk(e.shadowRoot); } }
        for (const e of walk(document))
            if (String(e.className).includes('bk-panel-models-tabs-Tabs')) return e.getBoundingClientRect().height;
        return -1; }"""
    for width, height in ((1280, 800), (1920, 1080)):
        page.set_viewport_size({"width": width, "height": height})
        heights, own = {}, {}
        for i, name in enumerate(TABS):
            page.get_by_role("tab", name=name).click()
            active_tab(page, name)
            # the layout settled for the picture and the measures: they read the same twice
            layout_settled(page, f"() => [document.documentElement.scrollWidth, ({main_height})(), "
                                 f"({tabs_height})(), ({past_main})().length]")
            shot(page, f"walk_tab{i}_{re.sub(r'[^a-z0-9]+', '_', name.lower())}_{width}")
            # the page fits the window's width: no horizontal scrolling in any tab
            overflow = page.evaluate("() => document.documentElement.scrollWidth - window.innerWidth")
            assert overflow <= 1, f"{name} at {width} px is {overflow} px wider than the window"
            past = page.evaluate(past_main)
            assert not past, f"{name} at {width} px: past the main area's right edge: {past}"
            heights[name] = page.evaluate(main_height)
            own[name] = round(page.evaluate(tabs_height))
        print(f"main area's height per tab at {width} px: {heights}; the tabs' own: {own}")
        # each tab as tall as its content, not as the tallest one (Bokeh's stacked tabs would
        # give them all one height)
        assert min(own.values()) < 0.8 * max(own.values()), own

    page.set_viewport_size({"width": 1280, "height": 800})


def layout_settled(page, measure, timeout=60):
    """Wait until ``measure`` (a JS function of the layout) gives the same value twice, 0.3 s apart."""
    deadline = time.monotonic() + timeout
    last = page.evaluate(measure)
    while True:
        page.wait_for_timeout(300)
        now = page.evaluate(measure)
        if now == last:
            return
        assert time.monotonic() < deadline, f"the layout did not settle in {timeout} s: {last} then {now}"
        last = now


def run_button(pg):
    return pg.get_by_role("button", name="▶ Run fit")


def wait_gone(pg, pattern, timeout=60):
    """Wait until no element shows ``pattern`` (a state, polled)."""
    deadline = time.monotonic() + timeout
    while pg.get_by_text(pattern).count():
        assert time.monotonic() < deadline, f"{pattern!r} still shown after {timeout} s"
        time.sleep(0.2)


def test_run_disables_itself_at_the_click_and_progress_shows_at_once(page):
    wait_text(page, re.compile(r"Case aist-like"))
    # a run that cannot end by itself: it is still running when its state is read
    fast_settings(page, **{"Max generations": 100_000, "Min generations": 100_000})
    # the click's time, read in the page (clicks are composed events: they reach the document)
    page.evaluate("""() => document.addEventListener('click',
        () => { if (window.__wb_click === undefined) window.__wb_click = performance.now(); }, true)""")
    t0 = time.monotonic()
    run_button(page).dblclick()
    page.wait_for_function("""() => {
        for (const doc of Bokeh.documents) for (const m of doc.all_models)
            if (m.label === '▶ Run fit') return m.disabled;
        return false; }""", timeout=60000)
    t_disabled = time.monotonic() - t0
    page.wait_for_function("""() => {
        for (const doc of Bokeh.documents) for (const m of doc.all_models)
            if (String(m.type).endsWith('Progress') && m.visible) return true;
        return false; }""", timeout=60000)
    t_bar = time.monotonic() - t0
    # in the page: from the click to a drawn progress bar (a <progress> element with a size)
    bar_ms = page.wait_for_function("""() => {
        function* walk(r) {
            for (const e of r.querySelectorAll('*')) { yield e; if (e.shadowRoot) yield* walk(e.shadowRoot); } }
        for (const e of walk(document))
            if (e.tagName === 'PROGRESS' && e.getBoundingClientRect().height > 0)
                return performance.now() - window.__wb_click;
        return false; }""", timeout=60000).json_value()
    wait_text(page, re.compile(r"Preparing the data|Differential evolution starting|Run 1 · generation"), 60)
    t_first = time.monotonic() - t0
    wait_text(page, RUNNING, timeout=120)
    t_gen = time.monotonic() - t0
    print(f"in the page: click -> progress bar drawn {bar_ms:.0f} ms; seen by the test: Run disabled "
          f"{t_disabled:.2f} s, bar {t_bar:.2f} s, first progress text {t_first:.2f} s, first generation "
          f"{t_gen:.2f} s after the double click began")
    # one fit, no "a fit is running" error from the second click
    assert page.get_by_text("a fit is running").count() == 0
    assert page.get_by_text(re.compile(r"^Problem:")).count() == 0
    assert page.get_by_text("convergence plot:").count() == 0      # no debug readout
    assert page.locator(".bk-progress, progress").count() >= 1
    page.get_by_role("button", name="■ Stop").click()
    wait_text(page, re.compile(r"Stopped after \d+ generations"), timeout=90)
    page.wait_for_function("""() => {
        for (const doc of Bokeh.documents) for (const m of doc.all_models)
            if (m.label === '▶ Run fit') return !m.disabled;
        return false; }""", timeout=60000)


def test_three_bad_fields_are_marked_at_once_and_run_says_why_it_is_off(page):
    open_card(page, "3 · Fit settings")
    for label, value in {"Population": 0, "F (mutation)": -3, "Crossover CR": 7}.items():
        type_number(page, label, value)
    wait_text(page, "Run is disabled: 3 settings to fix", timeout=60)
    for label in ("Population", "F (mutation)", "Crossover CR"):
        assert page.locator("li", has_text=label).count() >= 1, label
    assert page.locator(".wb-error").count() == 3
    assert run_button(page).is_disabled()
    shot(page, "walk_02_three_bad_fields")
    for label, value in {"Population": 40, "F (mutation)": 0.5, "Crossover CR": 0.9}.items():
        type_number(page, label, value)
    wait_gone(page, "Run is disabled")
    assert page.locator(".wb-error").count() == 0 and not run_button(page).is_disabled()
    open_card(page, "3 · Fit settings")       # folded again


def test_every_tab_fits_the_window_then_a_method_g_view_has_no_method_s_control_nor_the_old_result(page):
    fast_settings(page, **{"Max generations": 15})
    run_button(page).click()
    wait_text(page, re.compile(r"Finished after \d+ generations"), timeout=180)
    wait_text(page, re.compile(r"Last run .*Finished"), timeout=60)
    active_tab(page, "Result")      # the page's own last step of a run (a tab clicked before is undone)
    every_tab_at_1280_and_1920(page)
    page.get_by_role("tab", name="Data").click()
    page.get_by_label("Bundled case", exact=True).select_option("gnss-demo")
    wait_text(page, re.compile(r"epochs of tracked GNSS satellites"), timeout=60)
    # the solar run is not shown as the GNSS case's
    assert page.get_by_text(re.compile(r"Last run")).count() == 0
    page.get_by_role("tab", name="Result").click()
    wait_text(page, "No result for case gnss-demo yet", timeout=60)
    assert page.get_by_role("button", name="Result JSON").is_disabled()
    for card in ("3 · Fit settings", "4 · Model and arc"):
        open_card(page, card)
    # the cards are open and drawn before anything is read as hidden
    page.get_by_label("Arc length, s", exact=True).wait_for(timeout=60000)
    page.get_by_label("Tolerance (of J)", exact=True).wait_for(timeout=60000)
    for label in ("Albedo model", "Albedo profile", "Earth shadow", "Max gap, s", "Tolerance, A²"):
        assert not page.get_by_label(label, exact=True).is_visible(), label
    assert page.get_by_label("Tolerance (of J)", exact=True).is_visible()
    assert page.get_by_text("5 · Spacecraft panels").count() == 0 or \
        not page.get_by_text("5 · Spacecraft panels").first.is_visible()
    assert page.get_by_role("gridcell", name="A", exact=True).count() == 0
    shot(page, "walk_03_gnss_controls")
    for card in ("3 · Fit settings", "4 · Model and arc"):
        open_card(page, card)      # folded again


def test_tabs_are_keyboard_tabs(page):
    tab = page.get_by_role("tab", name="Result")
    tab.wait_for(timeout=60000)
    assert page.get_by_role("tab").count() >= len(TABS)
    tab.focus()
    page.keyboard.press("Enter")
    page.wait_for_function("""() => {
        function* walk(r) {
            for (const e of r.querySelectorAll('*')) { yield e; if (e.shadowRoot) yield* walk(e.shadowRoot); } }
        for (const e of walk(document))
            if (e.getAttribute('role') === 'tab' && e.textContent.trim() === 'Result')
                return e.getAttribute('aria-selected') === 'true';
        return false; }""", timeout=60000)
    labelled = page.get_by_role("button", name=re.compile(r"^(Expand|Collapse) 3 · Fit settings"))
    assert labelled.count() == 1


def test_the_dark_theme_switch_keeps_the_session_and_the_plots_follow(page):
    page.get_by_label("Bundled case", exact=True).select_option("gnss-demo")
    wait_text(page, re.compile(r"epochs of tracked GNSS satellites"), timeout=60)
    open_card(page, "3 · Fit settings")
    for label, value in {"Population": 30, "Max generations": 15, "Min generations": 0, "Restarts": 1}.items():
        type_number(page, label, value)
    # no local polish: the session's return is checked, not the fit's quality
    set_polish(page, False)
    run_button(page).click()
    wait_text(page, re.compile(r"Last run .*Finished"), timeout=180)
    page.get_by_role("button", name="☾ Dark theme").click()
    page.wait_for_url(re.compile(r"theme=dark"), timeout=60000)
    run_button(page).wait_for(timeout=90000)
    # the session came back: the GNSS case and its run
    wait_text(page, re.compile(r"Case gnss-demo"), timeout=90)
    page.get_by_role("tab", name="Runs").click()
    wait_text(page, re.compile(r"not at the noise floor|finished"), timeout=60)
    page.get_by_role("tab", name="Data").click()
    background = page.wait_for_function("""() => {
        for (const doc of Bokeh.documents) for (const m of doc.all_models)
            if (m.type === 'Figure' && m.background_fill_color) return m.background_fill_color;
        return false; }""", timeout=60000).json_value()
    print(f"dark theme: figure background {background}")
    assert str(background).lower() not in ("#ffffff", "white", "#fff")
    shot(page, "walk_04_dark_theme")
