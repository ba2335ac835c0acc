"""Benchmark of the Sun-vector start of method S against the default DE search.

Reconstructs the sample case ``data/aist-like`` twice in one run, with
``[de] start = "de"`` (the default) and ``"sun-vector"``, after a warm-up fit
(numba compilation and caches), and prints side by side: search path, wall
time, CPU time of the process, model evaluations, DE generations, reduced
chi-square and p-value of the noise-floor test, and the largest difference
between the two estimates in units of the DE fit's sigmas.

Wall time on a shared machine includes time stolen by other jobs; the
evaluations are the machine-independent measure.

Run: ``.venv/bin/python benchmarks/sun_vector_start.py [--out DIR]``
(``--out`` also writes ``sun_vector_start.txt`` and ``.json`` there).
"""

import argparse
import dataclasses
import json
import os
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from workbench.io.case import load_case  # noqa: E402
from workbench.methods.solar import reconstruct_solar  # noqa: E402


def run(case, start):
    c = case.replace(de=dataclasses.replace(case.de, start=start))
    cpu0 = time.process_time()
    t0 = time.perf_counter()
    r = reconstruct_solar(c)
    return r, time.perf_counter() - t0, time.process_time() - cpu0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, help="directory for the text and JSON output")
    args = ap.parse_args(argv)
    case = load_case(ROOT / "data" / "aist-like" / "case.toml")
    # warm-up: compile the kernels on a short run of both paths
    short = case.replace(duration_s=600.0)
    for start in ("sun-vector", "de"):
        w = short.replace(de=dataclasses.replace(short.de, start=start, max_generations=2, min_generations=0,
                                                 restarts=1))
        reconstruct_solar(w)
    rows = {}
    for start in ("de", "sun-vector"):
        r, wall, cpu = run(case, start)
        rows[start] = {"search_path": r.search_path, "wall_s": wall, "cpu_s": cpu, "evaluations": r.evaluations,
                       "generations": r.generations, "chi2_reduced": r.chi2, "noise_floor_p": r.floor_p,
                       "noise_floor_reached": r.floor_reached, "values": r.values, "sigma": r.sigma}
    de, sv = rows["de"], rows["sun-vector"]
    diff = max(abs(sv["values"][n] - de["values"][n]) / de["sigma"][n] for n in de["sigma"])
    lines = [f"sample case data/aist-like, {os.cpu_count()} cores, Python {platform.python_version()}",
             f"{'[de] start':<24} {'de':>26} {'sun-vector':>26}"]
    for key, fmt in (("search_path", "{}"), ("wall_s", "{:.2f}"), ("cpu_s", "{:.2f}"), ("evaluations", "{}"),
                     ("generations", "{}"), ("chi2_reduced", "{:.3f}"), ("noise_floor_p", "{:.3g}"),
                     ("noise_floor_reached", "{}")):
        lines.append(f"{key:<24} {fmt.format(de[key]):>26} {fmt.format(sv[key]):>26}")
    lines.append(f"evaluations ratio de / sun-vector: {de['evaluations'] / sv['evaluations']:.1f}")
    lines.append(f"wall-time ratio de / sun-vector: {de['wall_s'] / sv['wall_s']:.1f}")
    lines.append(f"largest estimate difference: {diff:.2f} sigma (of the de fit)")
    text = "\n".join(lines)
    print(text)
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "sun_vector_start.txt").write_text(text + "\n")
        (args.out / "sun_vector_start.json").write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
