"""Benchmark of the Sun-vector start of method S against the DE search alone.

Reconstructs the sample case ``data/aist-like`` in one run with
``[de] start = "sun-vector"`` (the default) and ``"de"`` (the DE search
alone, the published way and the former default), each ``--repeat`` times
after a warm-up fit (numba compilation and caches), and prints side by
side: search path, wall time (median and fastest of the repeats), CPU time
of the process, model evaluations, DE generations, reduced chi-square and
p-value of the noise-floor test, and the largest difference between the two
estimates in units of the DE fit's sigmas.

Wall time on a shared machine includes time stolen by other jobs; the
evaluations are the machine-independent measure.

With ``--truths N`` it also fits N random truths with the Sun-vector start
(seed 2026: |w| <= 1 deg/s uniform in the ball, psi and phi in [0, 2 pi),
alpha in [0, pi), the sample case's orbit, arc, panels and model parameters,
currents simulated with 0.01 A noise, noise seed 100 + i) and prints for each
the search path, evaluations, the noise-floor verdict and the errors at t0.

Run: ``.venv/bin/python benchmarks/sun_vector_start.py [--out DIR] [--truths N] [--repeat K]``
(``--out`` also writes ``sun_vector_start.txt`` and ``.json`` there).
"""

import argparse
import dataclasses
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from workbench.core.frames import quaternion_from_euler  # noqa: E402
from workbench.io.case import load_case  # noqa: E402
from workbench.methods.solar import reconstruct_solar, recovery_errors  # noqa: E402
from workbench.simulation import simulate  # noqa: E402


def run(case, start):
    c = case.replace(de=dataclasses.replace(case.de, start=start))
    cpu0 = time.process_time()
    t0 = time.perf_counter()
    r = reconstruct_solar(c)
    return r, time.perf_counter() - t0, time.process_time() - cpu0


def random_truths(case, n, seed=2026):
    """Lines of the Sun-vector start on ``n`` random truths (see the module docstring)."""
    rng = np.random.default_rng(seed)
    lines = [f"random truths (seed {seed}), [de] start = \"sun-vector\":",
             f"{'truth':>5} {'|w| deg/s':>9} {'search path':<40} {'evaluations':>11} {'floor':>5} "
             f"{'att. err deg':>12} {'rate err deg/s':>14}"]
    for i in range(n):
        d = rng.normal(size=3)
        w = d / np.linalg.norm(d) * math.radians(1.0) * rng.uniform() ** (1 / 3)
        truth = dict(case.truth, wx=w[0], wy=w[1], wz=w[2], psi=rng.uniform(0, 2 * math.pi),
                     alpha=rng.uniform(0, math.pi), phi=rng.uniform(0, 2 * math.pi))
        c = case.replace(truth=truth, de=dataclasses.replace(case.de, start="sun-vector"))
        sim = simulate(c, seed=100 + i, noise_sigma=0.01)
        r = reconstruct_solar(c, telemetry=sim.telemetry())
        e = recovery_errors(r, truth, quaternion_from_euler(truth["psi"], truth["alpha"], truth["phi"]))
        lines.append(f"{i:>5} {math.degrees(float(np.linalg.norm(w))):>9.3f} {r.search_path:<40} "
                     f"{r.evaluations:>11} {str(r.floor_reached):>5} {e['attitude_deg']:>12.2f} "
                     f"{e['rate_deg_s']:>14.4f}")
        print(lines[-1], flush=True)
    return lines


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, help="directory for the text and JSON output")
    ap.add_argument("--truths", type=int, default=0, help="also fit this many random truths")
    ap.add_argument("--repeat", type=int, default=3, help="fits of each start (median and fastest wall time)")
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
        runs = [run(case, start) for _ in range(max(args.repeat, 1))]
        r = runs[0][0]
        walls = sorted(w for _, w, _ in runs)
        wall, cpu = float(np.median(walls)), float(np.median([c for _, _, c in runs]))
        rows[start] = {"search_path": r.search_path, "wall_s": wall, "wall_s_fastest": walls[0], "cpu_s": cpu,
                       "repeats": len(runs), "evaluations": r.evaluations,
                       "generations": r.generations, "chi2_reduced": r.chi2, "noise_floor_p": r.floor_p,
                       "noise_floor_reached": r.floor_reached, "values": r.values, "sigma": r.sigma}
    de, sv = rows["de"], rows["sun-vector"]
    diff = max(abs(sv["values"][n] - de["values"][n]) / de["sigma"][n] for n in de["sigma"])
    lines = [f"sample case data/aist-like, {os.cpu_count()} cores, Python {platform.python_version()}",
             f"{'[de] start':<24} {'de':>26} {'sun-vector':>26}"]
    for key, fmt in (("search_path", "{}"), ("repeats", "{}"), ("wall_s", "{:.2f}"), ("wall_s_fastest", "{:.2f}"),
                     ("cpu_s", "{:.2f}"), ("evaluations", "{}"),
                     ("generations", "{}"), ("chi2_reduced", "{:.3f}"), ("noise_floor_p", "{:.3g}"),
                     ("noise_floor_reached", "{}")):
        lines.append(f"{key:<24} {fmt.format(de[key]):>26} {fmt.format(sv[key]):>26}")
    lines.append(f"evaluations ratio de / sun-vector: {de['evaluations'] / sv['evaluations']:.1f}")
    lines.append(f"wall-time ratio de / sun-vector: {de['wall_s'] / sv['wall_s']:.1f}")
    lines.append(f"largest estimate difference: {diff:.2f} sigma (of the de fit)")
    print("\n".join(lines), flush=True)
    if args.truths:
        lines += [""] + random_truths(case, args.truths)
    text = "\n".join(lines)
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "sun_vector_start.txt").write_text(text + "\n")
        (args.out / "sun_vector_start.json").write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
