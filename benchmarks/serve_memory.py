"""The app server's memory after bursts of sessions, under three allocator setups.

The load test's steps (``tests/test_load.py``) on a server of its own: a
warm-up session fits alone, then rounds of five sessions fit at once; after
each closes (and a probe session has opened and closed, which trims the
heap) the server's RSS is read, with its resident memory split by mapping
from ``/proc/<pid>/smaps``: malloc's main heap, other anonymous memory
(Python's object arenas, malloc's other arenas, large buffers), files.
The setups:

* ``default``: the interpreter's and glibc's default allocators (what plain
  ``panel serve apps/recon.py`` gets);
* ``pymalloc-off``: ``PYTHONMALLOC=malloc`` alone;
* ``server``: all of ``workbench.serving.SERVER_ALLOCATOR_ENV``, as
  ``workbench serve`` sets them.

    python benchmarks/serve_memory.py --setup default --rounds 2
    python benchmarks/serve_memory.py --setup server --rounds 2

Needs Debian's chromium (``scripts/test.sh`` installs it); about 3 minutes
a round on the 2-core machine.
"""

import argparse
import os
import re
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from workbench.serving import SERVER_ALLOCATOR_ENV, rss_mb, server_command  # noqa: E402

SETUPS = {"default": {}, "pymalloc-off": {"PYTHONMALLOC": "malloc"}, "server": SERVER_ALLOCATOR_ENV}


def resident_by_mapping(pid):
    """Resident MB of a process by kind of mapping, from /proc/<pid>/smaps."""
    kinds = {"heap": 0, "other anonymous": 0, "files": 0}
    kind = None
    for line in Path(f"/proc/{pid}/smaps").read_text().splitlines():
        m = re.match(r"[0-9a-f]+-[0-9a-f]+ \S+ \S+ \S+ \d+\s*(.*)", line)
        if m:
            path = m.group(1).strip()
            kind = ("heap" if path == "[heap]" else "other anonymous" if not path
                    else "files" if not path.startswith("[") else None)
        elif line.startswith("Rss:") and kind:
            kinds[kind] += int(line.split()[1]) / 1024
    return kinds


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--setup", choices=SETUPS, default="server")
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args()

    from playwright.sync_api import sync_playwright
    from test_app_browser import CHROMIUM, CHROMIUM_ARGS, open_app, wait_text
    from test_load import N_SESSIONS, prepare
    from workbench.case import load_case
    from workbench.simulation import simulate
    from workbench.telemetry import write_telemetry_csv

    tmp = Path(tempfile.mkdtemp(prefix="serve_memory_"))
    case = load_case(ROOT / "data" / "aist-like" / "case.toml")
    uploads = []
    for i in range(N_SESSIONS):
        sim = simulate(case, seed=100 + i, noise_sigma=0.01)
        uploads.append(tmp / f"load_{i}.csv")
        write_telemetry_csv(uploads[-1], sim.t_s, sim.currents, sim.columns, sim.epoch)

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {k: v for k, v in os.environ.items() if k not in SERVER_ALLOCATOR_ENV}
    env.update(SETUPS[args.setup], WORKBENCH_VISER_PORT=str(port + 1))
    cmd = server_command(ROOT / "apps" / "recon.py", port=port, panel_args=[
        "--liveness", "--check-unused-sessions", "1000", "--unused-session-lifetime", "1000"])
    with open(tmp / "serve.log", "wb") as log:
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, env=env)
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                urllib.request.urlopen(f"http://127.0.0.1:{port}/liveness", timeout=5)
                break
            except OSError:
                if proc.poll() is not None or time.monotonic() > deadline:
                    raise SystemExit(f"the server did not start: see {tmp / 'serve.log'}")
                time.sleep(0.3)
        url = f"http://127.0.0.1:{port}/recon"
        print(f"setup {args.setup}: " + (" ".join(f"{k}={v}" for k, v in SETUPS[args.setup].items())
                                         or "default allocators"))
        base = None
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
            for r in range(args.rounds + 1):
                n = 1 if r == 0 else N_SESSIONS
                pages = [prepare(browser, url, uploads[i], seed=10 * r + i) for i in range(n)]
                for _, pg in pages:
                    pg.get_by_role("button", name="▶ Run fit").click()
                for _, pg in pages:
                    wait_text(pg, re.compile(r"Finished after \d+ generations"), timeout=900)
                peak = rss_mb(proc.pid)
                for ctx, _ in pages:
                    ctx.close()
                time.sleep(5)
                ctx = browser.new_context()
                open_app(ctx.new_page(), url)
                ctx.close()
                time.sleep(5)
                rss = rss_mb(proc.pid)
                base = rss if base is None else base
                parts = ", ".join(f"{k} {v:.1f}" for k, v in resident_by_mapping(proc.pid).items())
                tag = "warm-up (1 session)" if r == 0 else f"round {r} ({n} sessions)"
                print(f"{tag}: RSS as they finished {peak:.0f} MB; after they closed {rss:.0f} MB "
                      f"({rss - base:+.0f} MB on warm-up); resident MB by mapping: {parts}", flush=True)
            browser.close()
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


if __name__ == "__main__":
    main()
