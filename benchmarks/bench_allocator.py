"""What the server's allocator settings cost: the same work with and without them.

``workbench serve`` starts the app with ``workbench.app.serving.SERVER_ALLOCATOR_ENV``
(PYTHONMALLOC=malloc, a fixed mmap threshold, two malloc arenas) so that the
memory closed sessions freed goes back to the OS (``tests/test_load.py``).
Python's own small-object allocator is faster than malloc, so this measures
the price, side by side in one run: fresh child processes, alternating
between the default environment and the server's, each timing

* a fit of the sample case (``data/aist-like``, with the load test's
  settings), after an untimed first fit that loads the compiled code;
* building one app session's page (``ReconApp().template()``) and its
  Bokeh document serialised to JSON, the Python-heavy part of a session.

The medians over the repeats and their ratio are printed.

    python benchmarks/bench_allocator.py --repeats 3
"""

import argparse
import json
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from helpers import environ_without_allocator_settings  # noqa: E402

from workbench.app.serving import SERVER_ALLOCATOR_ENV, server_environment  # noqa: E402

CHILD = r"""
import json, sys, time
sys.path.insert(0, {root!r}); sys.path.insert(0, {tests!r})
from dataclasses import replace
from workbench.io.case import load_case
from workbench.methods import reconstruct
case = load_case({case!r})
# the browser tests' small fit settings (tests/test_app_browser.py FAST), 150 generations
case = replace(case, de=replace(case.de, population=40, max_generations=150, min_generations=0,
                                tol=0.0, restarts=1, seed=3, strategy="published"))
reconstruct(case)                          # loads the compiled code
t = time.perf_counter(); reconstruct(case); fit = time.perf_counter() - t
from helpers import load_app_module
recon = load_app_module("recon_bench")
import panel as pn
from bokeh.document import Document
from bokeh.embed.util import standalone_docs_json
recon.ReconApp().template()                # first page: imports and caches
t = time.perf_counter()
doc = Document()
recon.ReconApp().template().server_doc(doc)
json.dumps(standalone_docs_json([doc]))
page = time.perf_counter() - t
print(json.dumps({{"fit_s": fit, "page_s": page}}))
"""


def run_child(env):
    code = CHILD.format(root=str(ROOT), tests=str(ROOT / "tests"),
                        case=str(ROOT / "data" / "aist-like" / "case.toml"))
    out = subprocess.run([sys.executable, "-c", code], env=env, cwd=ROOT, capture_output=True,
                         text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    default = environ_without_allocator_settings()
    envs = {"default allocators": default, "server settings": server_environment(default)}
    times = {name: [] for name in envs}
    for i in range(args.repeats):
        for name, env in envs.items():
            times[name].append(run_child(env))
            print(f"repeat {i + 1}, {name}: fit {times[name][-1]['fit_s']:.2f} s, "
                  f"page {times[name][-1]['page_s']:.2f} s", flush=True)
    med = {name: {k: statistics.median(r[k] for r in rows) for k in ("fit_s", "page_s")}
           for name, rows in times.items()}
    print(" ".join(f"{k}={v}" for k, v in SERVER_ALLOCATOR_ENV.items()))
    for name, m in med.items():
        print(f"{name:>20}: fit {m['fit_s']:.2f} s, page {m['page_s']:.2f} s (medians of {args.repeats})")
    a, b = med["default allocators"], med["server settings"]
    print(f"server / default: fit {b['fit_s'] / a['fit_s']:.2f}x, page {b['page_s'] / a['page_s']:.2f}x")


if __name__ == "__main__":
    main()
