"""Test tiers and shared fixtures.

``pytest`` alone runs the fast tier: every test not marked ``browser``,
``notebook`` or ``slow``. ``pytest --full`` (what ``bash scripts/test.sh``
and CI run) runs them all. The fixture below is a real app server
(``workbench serve``) for the browser tests.
"""

import os

import pytest
from helpers import CHROMIUM, CHROMIUM_ARGS, app_page, served_app

#: Markers of the tests that only the full suite runs.
FULL_ONLY = ("browser", "notebook", "slow")


def pytest_addoption(parser):
    parser.addoption("--full", action="store_true",
                     help="run the whole suite: also the browser, notebook and slow tests")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--full"):
        return
    fast, later = [], []
    for item in items:
        (later if any(m in item.keywords for m in FULL_ONLY) else fast).append(item)
    if later:
        config.hook.pytest_deselected(items=later)
        items[:] = fast


@pytest.fixture(scope="session")
def panel_server(tmp_path_factory):
    """``apps/recon.py`` served by ``workbench serve`` on a free 127.0.0.1 port:
    ``{"url", "proc", "port", "log"}``.

    The upload limit is set to 1 MB (``WORKBENCH_MAX_UPLOAD_MB``) so the
    refusal of a larger file can be tested. Bokeh's own session lifetimes:
    a shorter one can discard a session whose page has not yet connected
    (a loaded machine), and a theme switch's new page loses the session
    it takes over.
    """
    log = tmp_path_factory.mktemp("panel") / "serve.log"
    env = dict(os.environ, WORKBENCH_MAX_UPLOAD_MB="1", BOKEH_LOG_LEVEL="info")
    with served_app(log, env) as server:
        yield server


@pytest.fixture(scope="module")
def browser():
    """Headless Debian chromium driven by playwright (one per test module)."""
    if not CHROMIUM.exists():
        pytest.fail("Debian's chromium is missing: scripts/test.sh installs it with apt-get")
    from playwright.sync_api import sync_playwright
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture(scope="session")
def telemetry_bytes(tmp_path_factory):
    """Synthetic telemetry of the sample case over 25 minutes (``workbench simulate``, seed 3)."""
    from workbench.io.case import load_case
    from workbench.io.samples import sample_case
    from workbench.io.telemetry import write_telemetry_csv
    from workbench.simulation import simulate
    case = load_case(sample_case("aist-like")).replace(duration_s=1500.0)
    sim = simulate(case, seed=3, noise_sigma=0.01)
    path = tmp_path_factory.mktemp("tel") / "short.csv"
    write_telemetry_csv(path, sim.t_s, sim.currents, sim.columns, sim.epoch)
    return path.read_bytes()


@pytest.fixture()
def page(browser, panel_server):
    """A 1280 x 800 page of the served app, its Run button up."""
    ctx, pg = app_page(browser, panel_server["url"])
    yield pg
    ctx.close()
    assert panel_server["proc"].poll() is None, "the server died"


@pytest.fixture(scope="session")
def tumbler_result():
    """A small free-tumbler fit of the bundled BIRDS-3 case (one restart, population 20,
    15 generations a stage: its quality is not what the tests that use it check)."""
    import tomllib

    from workbench.io.case import case_from_dict
    from workbench.io.samples import sample_case
    from workbench.methods import reconstruct
    path = sample_case("birds-uguisu")
    doc = tomllib.loads(path.read_text())
    doc["tumbler"].update(population=20, restarts=1, max_generations=15)
    return reconstruct(case_from_dict(doc, source=str(path), base_dir=path.parent))
