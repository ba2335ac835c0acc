"""Are method S's bootstrap sigmas honest? Spread of the errors over noise draws.

When the sigma check rejects the linearised covariance, method S reports the
covariance of a parametric bootstrap of its own refits instead
(``docs/design.md``, section 9). This script simulates a case where that
happens N times and fits each draw with the full reconstruction: the sample
case ``data/aist-like`` with its samples windowed to 2100-4080 s, so that the
attitude at t0 is carried back over 2100 s without data (the linearised
sigmas fail the check on every draw tried). Noise 0.01 A, seeds
``seed .. seed + N - 1``.

If the bootstrap covariance C of K refits is right, the error ``e`` of each
fit gives ``e^T C^-1 e`` distributed as Hotelling's T^2 of K degrees of
freedom (``workbench.fit.statistics.region_level``): the script prints the
fraction inside its 3-sigma level and the median against T^2's, and per
parameter the RMS error over the RMS reported sigma.

    python benchmarks/bootstrap_sigmas.py --draws 10 --workers 2 --out benchmarks/results/bootstrap-sigmas
    python benchmarks/bootstrap_sigmas.py --from-rows benchmarks/results/bootstrap-sigmas/rows.csv
"""

import argparse
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from workbench.fit.statistics import LEVEL_3SIGMA, region_level  # noqa: E402
from workbench.io.case import load_case  # noqa: E402
from workbench.methods import covariance_distance, reconstruct  # noqa: E402
from workbench.methods.solar import wrap_difference  # noqa: E402
from workbench.simulation import simulate  # noqa: E402

CASE = ROOT / "data" / "aist-like" / "case.toml"
WINDOW_S = (2100.0, 4080.0)
NOISE_A = 0.01


def one_draw(args):
    """The row of one noise draw's fit."""
    draw, seed = args
    case = load_case(CASE).replace(window_s=WINDOW_S)
    sim = simulate(case, seed=seed + draw, noise_sigma=NOISE_A)
    t0 = time.perf_counter()
    fit = reconstruct(case, telemetry=sim.telemetry())
    wall = time.perf_counter() - t0
    pmap = fit.problem.pmap
    e = wrap_difference(pmap, pmap.vector(fit.values) - pmap.vector(case.truth))
    check = fit.sigma_check
    row = {"draw": draw, "noise_seed": seed + draw, "floor": fit.floor_reached,
           "sigmas_described": fit.sigmas_described, "half_arc_ratio": check.get("half_arc_ratio"),
           "bootstrap_d2": check.get("bootstrap_d2"), "bootstrap_draws": check.get("bootstrap_draws", 0),
           "mahalanobis2": covariance_distance(fit, case.truth), "n_free": len(fit.names), "wall_s": wall,
           "search_path": fit.search_path}
    for j, n in enumerate(fit.names):
        row[f"error_{n}"] = float(e[j])
        row[f"sigma_{n}"] = float(fit.sigma[n])
    return row


def summarise(df):
    """Print the totals of the rows."""
    boot = df[df.bootstrap_draws > 0]
    print(f"draws: {len(df)}; at the noise floor {int(df.floor.sum())}; bootstrap sigmas {len(boot)}; "
          f"wall median {df.wall_s.median():.0f} s")
    if not len(boot):
        return
    n, k = int(boot.n_free.iloc[0]), int(boot.bootstrap_draws.iloc[0])
    level, median = region_level(LEVEL_3SIGMA, n, k), region_level(0.5, n, k)
    inside = int((boot.mahalanobis2 <= level).sum())
    print(f"e^T C^-1 e under the bootstrap covariance ({k} refits): inside the 3-sigma level {level:.1f}: "
          f"{inside}/{len(boot)} (expected {LEVEL_3SIGMA * len(boot):.1f}); median {boot.mahalanobis2.median():.1f} "
          f"against T^2's {median:.1f}; the first draw's d^T C^-1 d under the linearised covariance: "
          f"median {boot.bootstrap_d2.median():.3g}")
    names = [c[len("error_"):] for c in boot.columns if c.startswith("error_")]
    ratios = {nm: math.sqrt(float(np.mean(boot[f"error_{nm}"] ** 2))) /
              math.sqrt(float(np.mean(boot[f"sigma_{nm}"] ** 2))) for nm in names}
    print("RMS error / RMS sigma: " + ", ".join(f"{nm} {r:.2f}" for nm, r in ratios.items()))


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--draws", type=int, default=4)
    ap.add_argument("--seed", type=int, default=3100)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--out", help="folder for rows.csv")
    ap.add_argument("--from-rows", metavar="CSV", help="only print the totals of an earlier run's rows")
    a = ap.parse_args()
    if a.from_rows:
        summarise(pd.read_csv(a.from_rows))
        sys.exit(0)
    t0 = time.perf_counter()
    if a.out:
        Path(a.out).mkdir(parents=True, exist_ok=True)
    with ProcessPoolExecutor(a.workers) as pool:
        rows = []
        for row in pool.map(one_draw, [(d, a.seed) for d in range(a.draws)]):
            rows.append(row)
            print(f"draw {row['draw']:3d}: floor {row['floor']}, bootstrap refits {row['bootstrap_draws']}, "
                  f"e^T C^-1 e {row['mahalanobis2']:.1f}, {row['wall_s']:.0f} s", flush=True)
            if a.out:
                pd.DataFrame(rows).to_csv(Path(a.out) / "rows.csv", index=False)
    summarise(pd.DataFrame(rows))
    print(f"wall {time.perf_counter() - t0:.0f} s")
