"""Method G on random truths: the published two-step fit (LS or cone axis
estimates) against the direct visibility-likelihood fit.

Draws initial states with |w| <= 3 deg/s (uniform in the ball) and uniform
attitudes (the published Monte Carlo of method G, ``docs/design.md``,
section 1), simulates a 1500 s log at 10 s on the sample case's orbit (with
the 2022 GPS + GLONASS TLEs of data/gnss, or the nominal constellation with
``--nominal``) with the case's loss of lock, and fits it three ways. The
errors are taken against the truth or its exact twin (180 deg about the
antenna axis, the other two rates reversed), whichever is nearer: no data
from an antenna on a principal axis separate them.

    python benchmarks/gnss_study.py --truths 8 --seed 3
"""

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from workbench.core.frames import euler_from_quaternion, quaternion_about_axis, quaternion_distance, quaternion_multiply  # noqa: E402
from workbench.io.case import load_case  # noqa: E402
from workbench.io.telemetry import GnssLog  # noqa: E402
from workbench.methods import build_gnss_problem, reconstruct_gnss  # noqa: E402
from workbench.simulation import simulate_gnss  # noqa: E402

REAL = ROOT / "data" / "gnss"
VARIANTS = (("axis", "lsq"), ("axis", "cone"), ("visibility", "cone"))


def errors(result, q_true, w_true, axis_B):
    flip = quaternion_about_axis(np.asarray(axis_B, float), math.pi)
    keep = None
    sign = -np.ones(3)
    sign[np.argmax(np.abs(axis_B))] = 1.0
    for q, w in ((q_true, w_true), (quaternion_multiply(q_true, flip), w_true * sign)):
        att = math.degrees(float(quaternion_distance(result.q[0], q)))
        rate = math.degrees(float(np.max(np.abs(result.omega_B[0] - w))))
        if keep is None or att < keep[0]:
            keep = (att, rate)
    return keep


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--truths", type=int, default=8)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--nominal", action="store_true", help="use the nominal constellation")
    args = ap.parse_args()
    case = load_case(ROOT / "data" / "gnss-demo" / "case.toml")
    if REAL.exists() and not args.nominal:
        case.constellations = [str(REAL / "gps-ops-2022-02-04.txt"), str(REAL / "glo-ops-2022-02-04.txt")]
    case.de.restarts = 2
    rng = np.random.default_rng(args.seed)
    rows = {v: [] for v in VARIANTS}
    print(f"constellations: {', '.join(Path(c).name for c in case.constellations)}; "
          f"loss of lock {case.loss_of_lock}")
    for k in range(args.truths):
        d = rng.normal(size=3)
        w = d / np.linalg.norm(d) * math.radians(3.0) * rng.random() ** (1 / 3)
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        psi, alpha, phi = (float(a) for a in euler_from_quaternion(q))
        truth = dict(case.truth, wx=w[0], wy=w[1], wz=w[2], psi=psi, alpha=alpha, phi=phi)
        c = case.replace(truth=truth)
        sim = simulate_gnss(c, seed=k)
        log = GnssLog(t_s=sim.t_s, tracked=sim.tracked, epoch=c.start, source="simulated")
        line = [f"truth {k}: |w| {math.degrees(np.linalg.norm(w)):.2f} deg/s"]
        for obj, est in VARIANTS:
            t0 = time.perf_counter()
            cv = c.replace(gnss_objective=obj, axis_estimator=est)
            r = reconstruct_gnss(cv, problem=build_gnss_problem(cv, log))
            att, rate = errors(r, q, w, c.antenna_axis)
            rows[(obj, est)].append((att, rate, r.floor_reached, time.perf_counter() - t0))
            line.append(f"{obj}/{est}: {att:.2f} deg {rate:.3f} deg/s "
                        f"{'floor' if r.floor_reached else 'NO floor'} {time.perf_counter() - t0:.0f} s")
        print("  ".join(line), flush=True)
    print("summary (attitude at t0, largest rate component; RMS and max over the truths):")
    for v, rr in rows.items():
        a = np.array([x[0] for x in rr])
        w = np.array([x[1] for x in rr])
        ok = sum(1 for x in rr if x[0] < 15 and x[1] < 0.3)
        print(f"  {v[0]:>10}/{v[1]:<4}: attitude RMS {math.sqrt(np.mean(a**2)):.2f} max {a.max():.2f} deg; "
              f"rate RMS {math.sqrt(np.mean(w**2)):.3f} max {w.max():.3f} deg/s; "
              f"{ok}/{len(rr)} within 15 deg and 0.3 deg/s; floor {sum(x[2] for x in rr)}/{len(rr)}; "
              f"mean wall {np.mean([x[3] for x in rr]):.0f} s")


if __name__ == "__main__":
    main()
