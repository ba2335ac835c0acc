"""Assertions and fixtures' building blocks used by several test files."""

import importlib
import os
import socket
import subprocess
import sys
import time
import urllib.request
from contextlib import contextmanager
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
#: The method-S Monte Carlo case (data/aist-like/montecarlo.toml).
STUDY_CASE = ROOT / "data" / "aist-like" / "montecarlo.toml"


def free_port():
    """A TCP port free on 127.0.0.1 now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def environ_without_allocator_settings():
    """Our environment less `workbench.app.serving.SERVER_ALLOCATOR_ENV`'s names."""
    from workbench.app.serving import SERVER_ALLOCATOR_ENV
    return {k: v for k, v in os.environ.items() if k not in SERVER_ALLOCATOR_ENV}


def process_environ(pid):
    """The environment a process started with (``/proc/<pid>/environ``), as a dict."""
    raw = Path(f"/proc/{pid}/environ").read_bytes().decode(errors="replace")
    return dict(e.split("=", 1) for e in raw.split("\0") if "=" in e)


@contextmanager
def served_app(log, env=None, panel_args=("--liveness",), port=None, plain_panel=False, workbench=None,
               cwd=ROOT, timeout=60):
    """``workbench serve`` (the app as README starts it) on a free 127.0.0.1
    port, its output in ``log``; yields ``{"url", "proc", "port", "log"}``
    once its liveness endpoint answers (which creates no app session; so
    ``panel_args`` must keep ``--liveness``) and stops it afterwards.
    ``env`` replaces the environment (default: ours). ``plain_panel``: run
    its ``panel serve`` command directly instead, with ``env`` exactly as
    given (no allocator settings added). ``workbench``: the ``workbench``
    command to run instead of this interpreter's (an installed one), in
    ``cwd``. ``timeout``: how long it may take to answer (s)."""
    from workbench.app.serving import server_command
    port = port or free_port()
    env = dict(os.environ if env is None else env)
    env.setdefault("WORKBENCH_VISER_PORT", str(port + 1))
    if plain_panel:
        cmd = server_command(ROOT / "apps" / "recon.py", port=port, panel_args=panel_args)
    else:
        command = [str(workbench)] if workbench else [sys.executable, "-m", "workbench"]
        cmd = [*command, "serve", "--port", str(port), "--", *panel_args]
    with open(log, "wb") as out:
        proc = subprocess.Popen(cmd, cwd=cwd, stdout=out, stderr=subprocess.STDOUT, env=env)
    try:
        deadline = time.monotonic() + timeout
        while True:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/liveness", timeout=5):
                    break
            except OSError:
                if proc.poll() is not None or time.monotonic() > deadline:
                    pytest.fail(f"the app server did not start: {Path(log).read_text()[-2000:]}")
                time.sleep(0.3)
        yield {"url": f"http://127.0.0.1:{port}/recon", "proc": proc, "port": port, "log": Path(log)}
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def load_app_module(name=None):
    """The app's package, :mod:`workbench.app` (``apps/recon.py`` only serves its
    page); ``name`` is not used (it named the script's module once)."""
    return importlib.import_module("workbench.app")


def shrunk_study_case_text(duration_s, population, patience, max_generations, min_generations,
                           polish=True, start="de"):
    """The method-S study case made small for tests: a shorter arc, the inertia
    and magnetic parameters fixed at their true values (6 free: the initial
    state) and a small DE of one run, by default without the Sun-vector start."""
    text = STUDY_CASE.read_text()
    edits = [("duration_s = 4080", f"duration_s = {duration_s}"),
             ('start = "sun-vector"', f'start = "{start}"'),
             ("lambda = { bounds = [0.7, 1.5] }", "lambda = { value = 0.832 }"),
             ("mu = { bounds = [-0.5, 0.5] }", "mu = { value = 0.214 }"),
             ("p = { bounds = [-100.0, 100.0] }", "p = { value = -18.0 }"),
             ("population = 140", f"population = {population}"),
             ("patience = 30", f"patience = {patience}"),
             ("max_generations = 700", f"max_generations = {max_generations}\n"
                                       f"min_generations = {min_generations}\nrestarts = 1")]
    if not polish:
        edits.append(("polish = true", "polish = false"))
    for old, new in edits:
        assert old in text, old
        text = text.replace(old, new)
    return text


def assert_same_parameters(a, b):
    """Two parameter dicts (name -> Parameter) agree: fixed flags, values, bounds."""
    assert set(a) == set(b)
    for n, p in a.items():
        q = b[n]
        assert q.fixed == p.fixed, n
        if p.fixed:
            assert q.value == pytest.approx(p.value, rel=1e-11), n
        else:
            assert q.bounds == pytest.approx(p.bounds, rel=1e-11), n


#: Float rounding differs between machines (libm, BLAS, CPU): it moved the
#: bundled numbers by about 1e-14; a real change of the simulator moves
#: currents by the 0.01 A noise or more. 1e-12 (relative, absolute for zeros)
#: separates the two by ten orders of magnitude.
REPRODUCE_RTOL = 1e-12


def assert_same_numbers(made, kept, where="truth.json"):
    """Equal structure, equal strings, floats within REPRODUCE_RTOL."""
    if isinstance(kept, dict):
        assert made.keys() == kept.keys(), where
        for k in kept:
            assert_same_numbers(made[k], kept[k], f"{where}.{k}")
    elif isinstance(kept, list):
        assert len(made) == len(kept), where
        for i, (m, k) in enumerate(zip(made, kept, strict=True)):
            assert_same_numbers(m, k, f"{where}[{i}]")
    elif isinstance(kept, float):
        assert made == pytest.approx(kept, rel=REPRODUCE_RTOL, abs=REPRODUCE_RTOL), where
    else:
        assert made == kept, where


#: Debian's chromium (never a downloaded browser) and its headless flags.
CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-quic"]
#: Where the browser tests' screenshots go (git-ignored; CI keeps them as artifacts).
ARTIFACTS = ROOT / "test-artifacts"


def open_app(pg, url):
    """Open the served app in a playwright page and wait for its Run button."""
    # a loaded 2-core machine can take long for any step (screenshots, clicks)
    pg.set_default_timeout(90000)
    pg.goto(url, timeout=120000)
    pg.get_by_role("button", name="▶ Run fit").wait_for(timeout=120000)


def active_tab(pg, name):
    """Wait until the page's active tab is ``name`` (a generous deadline: a loaded machine)."""
    pg.locator(".bk-tab.bk-active", has_text=name).first.wait_for(timeout=120000)


def shot(pg, name):
    """A screenshot of the page as ``test-artifacts/app_NAME.png``."""
    ARTIFACTS.mkdir(exist_ok=True)
    pg.screenshot(path=str(ARTIFACTS / f"app_{name}.png"))


def app_page(browser, url):
    """A new 1280 x 800 browser context and page of the served app at ``url``, Run up."""
    ctx = browser.new_context(viewport={"width": 1280, "height": 800})
    pg = ctx.new_page()
    open_app(pg, url)
    return ctx, pg


def set_fit_widgets(app, de, arc):
    """Type the DE settings ``de`` and the arc ``arc`` (duration_s, step_s) into a ReconApp's widgets."""
    widgets = {"population": app.w_population, "max_generations": app.w_max_gen,
               "min_generations": app.w_min_gen, "patience": app.w_patience, "restarts": app.w_restarts,
               "strategy": app.w_strategy, "start": app.w_start, "polish": app.w_polish, "seed": app.w_seed,
               "tol": app.w_tol}
    for k, v in de.items():
        widgets[k].value = v
    app.w_duration.value = arc["duration_s"]
    app.w_step.value = arc["step_s"]


#: The method-S sample case (data/aist-like/case.toml).
SAMPLE_CASE = ROOT / "data" / "aist-like" / "case.toml"


def short_sample_case(tmp_path, population, max_generations, extra_de=""):
    """The sample case with a small DE of one run and no Sun-vector start written
    to ``tmp_path / "case.toml"`` (its telemetry file named by absolute path);
    returns the path. ``extra_de``: more ``[de]`` lines, e.g. ``"min_generations = 0"``."""
    text = SAMPLE_CASE.read_text()
    edits = [("population = 140", f"population = {population}"),
             ("max_generations = 2000", f"max_generations = {max_generations}\nstart = \"de\""
                                        + (f"\n{extra_de}" if extra_de else "")),
             ("restarts = 8", "restarts = 1"),
             ('file = "telemetry.csv"', f'file = "{SAMPLE_CASE.parent / "telemetry.csv"}"')]
    for old, new in edits:
        assert old in text, old
        text = text.replace(old, new)
    p = tmp_path / "case.toml"
    p.write_text(text)
    return p
