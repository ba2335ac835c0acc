"""Are the reported sigmas honest? Spread of estimates over noise draws.

Simulates the sample case's truth with N independent noise draws (0.01 A),
fits each with the full default reconstruction (DE + restarts + polish), and
compares, per parameter, the standard deviation of the estimates around the
truth with the median reported 1-sigma. Honest sigmas give a ratio near 1
(for N = 20 the ratio's own 2-sigma band is about 0.7..1.3).

    python benchmarks/sigma_honesty.py --draws 20
"""

import argparse
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from workbench.core.frames import wrap_angle  # noqa: E402
from workbench.io.case import PARAMETERS, load_case  # noqa: E402
from workbench.io.telemetry import Telemetry  # noqa: E402
from workbench.methods import reconstruct  # noqa: E402
from workbench.simulation import simulate  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--draws", type=int, default=20)
    ap.add_argument("--seed", type=int, default=500)
    a = ap.parse_args()
    case = load_case(ROOT / "data" / "aist-like" / "case.toml")
    errs, sigs, floors = [], [], 0
    for i in range(a.draws):
        sim = simulate(case, seed=a.seed + i, noise_sigma=0.01)
        tel = Telemetry(t_s=sim.t_s, currents=sim.currents, columns=sim.columns, epoch=sim.epoch,
                        source=f"draw {i}")
        res = reconstruct(case, telemetry=tel)
        floors += res.floor_reached
        e = np.array([res.values[n] - case.truth[n] for n in res.names])
        for j, n in enumerate(res.names):
            if n in ("psi", "phi"):
                e[j] = wrap_angle(e[j])
        errs.append(e)
        sigs.append([res.sigma[n] for n in res.names])
        print(f"draw {i:2d}: chi2 {res.chi2:.2f} " + " ".join(
            f"{n} {e[j] / res.sigma[n]:+.2f}" for j, n in enumerate(res.names)), flush=True)
    errs, sigs = np.array(errs), np.array(sigs)
    print(f"{a.draws} draws, noise floor reached in {floors}")
    print(f"{'parameter':<8} {'spread':>12} {'median sigma':>14} {'ratio':>7}  unit (case file)")
    for j, n in enumerate(res.names):
        f = PARAMETERS[n].to_si
        spread = math.sqrt(np.mean(errs[:, j] ** 2))
        med = float(np.median(sigs[:, j]))
        print(f"{n:<8} {spread / f:12.4g} {med / f:14.4g} {spread / med:7.2f}  {PARAMETERS[n].unit}")


if __name__ == "__main__":
    main()
