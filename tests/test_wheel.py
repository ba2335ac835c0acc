"""The installed wheel, run outside the checkout.

Truth: pip's own build and install of the wheel (``pip wheel .``, then
``pip install`` into a fresh venv in a temporary folder), and the same
reconstruction run from the checkout. The fresh venv borrows the test
venv's third-party packages through a ``.pth`` line (no download; such a
line adds a folder to ``sys.path`` but runs none of its ``.pth`` files, so
the checkout's editable install stays out) and gets the workbench only
from the wheel.
"""

import json
import os
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest
from helpers import ROOT, free_port, served_app
from playwright.sync_api import sync_playwright
from test_app_browser import CHROMIUM, CHROMIUM_ARGS, open_app

from workbench.io.case import load_case
from workbench.methods import reconstruct

pytestmark = pytest.mark.slow

SAMPLES = sorted(p.parent.name for p in (ROOT / "data").glob("*/case.toml"))


def _run(cmd, cwd, timeout=600, ok=(0,), **kw):
    proc = subprocess.run([str(c) for c in cmd], cwd=cwd, capture_output=True, text=True, timeout=timeout,
                          **kw)
    assert proc.returncode in ok, f"{' '.join(map(str, cmd))} exited {proc.returncode}:\n{proc.stderr[-3000:]}"
    return proc


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """A fresh venv with the wheel of this checkout installed: ``(venv, outside)``,
    ``outside`` an empty folder far from the checkout to run in."""
    tmp = tmp_path_factory.mktemp("wheel")
    _run([sys.executable, "-m", "pip", "wheel", ROOT, "--no-deps", "-q", "-w", tmp / "dist"], cwd=tmp)
    (wheel,) = (tmp / "dist").glob("*.whl")
    venv = tmp / "venv"
    _run([sys.executable, "-m", "venv", venv], cwd=tmp)
    (site,) = (venv / "lib").glob("python*/site-packages")
    (site / "test-venv-packages.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    _run([venv / "bin" / "python", "-m", "pip", "install", "--no-deps", "-q", wheel], cwd=tmp)
    outside = tmp / "elsewhere"
    outside.mkdir()
    return venv, outside


def _environ():
    """Our environment without anything that would put the checkout on the path."""
    return {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}


def test_the_wheel_carries_the_samples_and_the_app_and_imports_from_the_venv(installed):
    venv, outside = installed
    out = _run([venv / "bin" / "python", "-c",
                "import json, workbench, workbench.io.samples as s, workbench.app.page as p; "
                "print(json.dumps([workbench.__file__, sorted(s.sample_cases()), p.__file__]))"],
               cwd=outside, env=_environ()).stdout
    module, samples, page = json.loads(out)
    assert Path(module).is_relative_to(venv) and Path(page).is_relative_to(venv)
    assert samples == SAMPLES


def test_workbench_reconstruct_of_a_bundled_sample_equals_the_checkouts_run(installed):
    venv, outside = installed
    out = outside / "aist-like.json"
    # the default search (the Sun vector first; DE, if it runs, of 60 generations) on both
    # sides: what is compared is the arithmetic
    _run([venv / "bin" / "workbench", "reconstruct", "aist-like", "--max-generations", "60", "--out", out,
          "--quiet"], cwd=outside, env=_environ(), ok=(0, 3))
    doc = json.loads(out.read_text())
    case = load_case(ROOT / "data" / "aist-like" / "case.toml")
    case.de.max_generations = 60
    ours = reconstruct(case).to_json()
    # the same code on the same seed: the same arithmetic, so the same numbers
    assert doc["q0"] == ours["q0"]
    assert doc["J"] == ours["J"]
    assert doc["parameters"] == ours["parameters"]


@pytest.mark.browser
def test_workbench_serve_from_the_wheel_serves_the_app_with_its_sample(installed, tmp_path):
    venv, outside = installed
    env = dict(_environ(), WORKBENCH_VISER_PORT=str(free_port()))
    # a fresh install compiles its bytecode on the first start: a generous deadline
    with served_app(tmp_path / "serve.log", env=env, workbench=venv / "bin" / "workbench", cwd=outside,
                    timeout=180) as server:
        # the page itself is built over the websocket: open it in the browser
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
            try:
                pg = browser.new_page()
                open_app(pg, server["url"])
                # the bundled sample, read from the installed package, is loaded
                pg.get_by_text("aist-like").first.wait_for(timeout=60000)
            finally:
                browser.close()
