"""Reconstruction speed, measured side by side in one run.

Prints the full reconstruction wall time of data/aist-like (10 free
parameters, N = 140; includes the compiled-code cache load of this fresh
process) and its number of objective evaluations; the per-evaluation time of
the batched objective (one generation of 140 candidates / 140) and of a
naive reference (scipy solve_ivp RK45 per candidate on the numpy right-hand
side + numpy current model, same physics), and their ratio.
Targets on the 2-core machine: reconstruction < 15 s, ratio > 300.

    python benchmarks/bench_reconstruct.py
"""

import sys
import time
from pathlib import Path

T_PROCESS = time.perf_counter()

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main():
    from workbench.core.dynamics import integrate_reference
    from workbench.core.frames import quaternion_from_euler
    from workbench.core.sensors import panel_currents
    from workbench.io.case import load_case
    from workbench.methods import build_problem, reconstruct

    case = load_case(ROOT / "data" / "aist-like" / "case.toml")
    t0 = time.perf_counter()
    res = reconstruct(case)
    wall = time.perf_counter() - t0
    print(f"reconstruction of data/aist-like: {wall:.1f} s wall ({time.perf_counter() - T_PROCESS:.1f} s "
          f"since process start, imports and cache load included), {res.evaluations} evaluations, "
          f"{res.generations} generations, reduced chi-square {res.chi2:.2f}  "
          f"target < 15 s: {'met' if wall < 15 else 'NOT met'}")

    pr = build_problem(case)
    rng = np.random.default_rng(3)
    X = rng.uniform(pr.pmap.lower, pr.pmap.upper, (140, pr.pmap.n_free))
    pr.objective(X)
    times = []
    for _ in range(20):
        t1 = time.perf_counter()
        pr.objective(X)
        times.append(time.perf_counter() - t1)
    per_eval = min(times) / 140

    P = pr.pmap.full(X[:1])
    y = np.nan_to_num(pr.y)

    def naive():
        q0 = quaternion_from_euler(P["psi"][0], P["alpha"][0], P["phi"][0])
        w0 = np.array([P["wx"][0], P["wy"][0], P["wz"][0]])
        q, _ = integrate_reference(pr.arc.env, w0, q0, P["lambda"][0], P["mu"][0], P["p"][0],
                                   P["k_a"][0], d_B=case.center_of_pressure_m, magnetic=True,
                                   aero=False, method="RK45", rtol=1e-8, atol=1e-10)
        cur = panel_currents(q, pr.arc.sun_O, pr.arc.illum, case.panels, case.imax_a, P["A"][0],
                             pr.arc.albedo_model, pr.arc.albedo_terms)
        r = (cur - y) * pr.w
        return float(np.sum(r * r))

    tn = []
    for _ in range(3):
        t1 = time.perf_counter()
        naive()
        tn.append(time.perf_counter() - t1)
    ref = min(tn)
    ratio = ref / per_eval
    print(f"batched objective: {1e3 * per_eval:.3f} ms per evaluation "
          f"({1e3 * min(times):.1f} ms per generation of 140)")
    print(f"naive reference (solve_ivp RK45 rtol 1e-8, numpy RHS): {1e3 * ref:.0f} ms per evaluation")
    print(f"ratio: {ratio:.0f}  target > 300: {'met' if ratio > 300 else 'NOT met'}")


if __name__ == "__main__":
    main()
