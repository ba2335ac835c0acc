"""Success rate of the default reconstruction on random synthetic truths.

Draws truths uniformly inside the published search box (``docs/design.md``, section 1:
angles 0..360 deg, rates +-2 deg/s per axis, lambda 0.7..1.5, mu -0.5..0.5,
A 0..1, p -100..100 A s/kg; only physical inertia), simulates the sample
case's telemetry for each (0.01 A noise, 60 s sampling) and fits it with the
case's default settings (``--start de``: the DE search alone instead of the
Sun-vector start). Two verdicts per truth:

* ``fixed``: the recovery tolerances of the sample case: rates within
  0.005 deg/s, attitude at t0 within 1 deg, lambda and mu within 0.02.
* ``sigma``: the noise floor is reached, every estimated parameter is within
  3 of its own reported sigma of the truth (angles wrapped), and each fixed
  tolerance is met unless the reported sigma itself forbids it (the error is
  then within 3 sigma). Fast tumblers sampled every 60 s rotate up to 200 deg
  between samples; their Cramer-Rao bound on the rates reaches 0.003-0.006
  deg/s, so no estimator can meet 0.005 deg/s on them.

* ``joint``: the noise floor is reached and the error vector ``e`` of all
  the estimated parameters lies inside the reported covariance's 3-sigma
  region: ``e^T C^-1 e`` at most the 99.73 % point of chi-square with
  ``n_free`` degrees of freedom (26.9 for 10); for sigmas from a bootstrap
  of K refits (``bootstrap_draws``), Hotelling's T^2 point (41.3 for 50).
  With honest sigmas 0.27 % of fits miss it, where ``sigma``, a 3-sigma test
  of each of the 10 parameters on its own, is missed by about 2.7 % (it
  takes 3 sigma for bootstrap sigmas too, where Student's t of K degrees of
  freedom would be a little wider).

Prints one line per truth and the totals (overall and for |w| <= 1 deg/s,
the published Monte Carlo range); every miss should be flagged by the
result itself (the noise floor not reached, or its sigmas not described by
its sigma check, ``SolarResult.sigmas_described``). ``--out FILE.csv``
keeps the rows.

    python benchmarks/recovery_study.py --truths 100 --seed 2026 --out recovery.csv

A study split into parts (``--first 50 --out part2.csv``) gives the same
rows; ``python benchmarks/recovery_study.py --summarise part1.csv part2.csv``
prints the totals of the parts together.
"""

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from workbench.core.frames import wrap_angle  # noqa: E402
from workbench.fit.statistics import LEVEL_3SIGMA, region_level  # noqa: E402
from workbench.io.case import load_case  # noqa: E402
from workbench.io.telemetry import Telemetry  # noqa: E402
from workbench.methods import covariance_distance, reconstruct, recovery_errors  # noqa: E402
from workbench.simulation import random_truth, simulate  # noqa: E402

FIXED_TOL = {"rate_deg_s": 0.005, "attitude_deg": 1.0, "lambda": 0.02, "mu": 0.02}


def verdicts(res, truth, q0_true):
    """The errors of one fit and its two verdicts (see the module docstring)."""
    err = recovery_errors(res, truth, q0_true)
    fixed = all(err[k] < tol for k, tol in FIXED_TOL.items() if k in err)
    z = {}
    for n in res.names:
        d = res.values[n] - truth[n]
        if n in ("psi", "phi"):
            d = float(wrap_angle(d))
        z[n] = abs(d) / res.sigma[n] if res.sigma[n] > 0 else math.inf
    # 3 sigma of the body rates and of the attitude (largest angle sigma)
    s_rate = max(res.sigma.get(n, 0.0) for n in ("wx", "wy", "wz"))
    s_att = max(res.sigma.get(n, 0.0) for n in ("psi", "alpha", "phi"))
    allowed = {"rate_deg_s": max(FIXED_TOL["rate_deg_s"], 3 * math.degrees(s_rate)),
               "attitude_deg": max(FIXED_TOL["attitude_deg"], 3 * math.degrees(s_att)),
               "lambda": max(FIXED_TOL["lambda"], 3 * res.sigma.get("lambda", 0.0)),
               "mu": max(FIXED_TOL["mu"], 3 * res.sigma.get("mu", 0.0))}
    sigma_ok = res.floor_reached and max(z.values()) <= 3.0 and \
        all(err[k] < allowed[k] for k in allowed if k in err)
    return err, fixed, sigma_ok, max(z.values()), 3 * math.degrees(s_rate)


def run(n_truths, seed, case_path, noise, out=None, first=0, verbose=True, start=None):
    base = load_case(case_path)
    if start is not None:
        base.de.start = start
    rng = np.random.default_rng(seed)
    rows = []
    for i in range(n_truths):
        truth = random_truth(rng)
        if i < first:       # the same truths as a full run, so a study can be split
            continue
        case = base.replace(truth=truth)
        sim = simulate(case, seed=seed + i, noise_sigma=noise)
        tel = Telemetry(t_s=sim.t_s, currents=sim.currents, columns=sim.columns, epoch=sim.epoch,
                        source=f"truth {i}")
        t0 = time.perf_counter()
        res = reconstruct(case, telemetry=tel)
        wall = time.perf_counter() - t0
        err, fixed, sigma_ok, zmax, rate3s = verdicts(res, truth, sim.q[0])
        d2 = covariance_distance(res, truth)
        # a bootstrap covariance of K refits has the wider region of Hotelling's T^2
        draws = res.sigma_check.get("bootstrap_draws") or None
        joint = bool(res.floor_reached and d2 <= region_level(LEVEL_3SIGMA, len(res.names), draws))
        wn = math.degrees(math.sqrt(truth["wx"] ** 2 + truth["wy"] ** 2 + truth["wz"] ** 2))
        rows.append(dict(truth=i, w_norm_deg_s=wn, fixed=fixed, sigma=sigma_ok, joint=joint, mahalanobis2=d2,
                         floor=res.floor_reached, sigmas_described=res.sigmas_described,
                         half_arc_ratio=res.sigma_check.get("half_arc_ratio"),
                         bootstrap_d2=res.sigma_check.get("bootstrap_d2"),
                         bootstrap_draws=res.sigma_check.get("bootstrap_draws", 0), chi2=res.chi2, zmax=zmax,
                         rate_3sigma_deg_s=rate3s, generations=res.generations, wall_s=wall,
                         evaluations=res.evaluations, search_path=res.search_path,
                         **{k: v for k, v in err.items()}))
        if out:
            pd.DataFrame(rows).to_csv(out, index=False)
        if verbose:
            print(f"truth {i:3d} |w| {wn:5.2f} deg/s: fixed {'ok ' if fixed else 'MISS'} "
                  f"sigma {'ok ' if sigma_ok else 'MISS'} joint {'ok ' if joint else 'MISS'} "
                  f"floor {'reached' if res.floor_reached else 'NOT reached'} "
                  f"chi2 {res.chi2:8.2f} att {err['attitude_deg']:7.2f} deg rate {err['rate_deg_s']:.4f} "
                  f"(3 sigma {rate3s:.4f}) deg/s lambda {err['lambda']:.3f} mu {err['mu']:.3f} "
                  f"max|err/sigma| {zmax:.1f} {res.generations} gens {res.evaluations} evaluations "
                  f"{wall:.1f} s, {res.search_path}", flush=True)
    if rows:
        summarise(pd.DataFrame(rows))
    return rows


def summarise(df):
    """Print the totals of a table of :func:`run` rows."""
    for label, d in (("all truths", df), ("|w| <= 1 deg/s", df[df.w_norm_deg_s <= 1.0])):
        if not len(d):
            continue
        # flagged: the noise floor not reached, or (rows with the check) sigmas not described
        flagged = ~d.floor
        if "sigmas_described" in d:
            flagged = flagged | ~d.sigmas_described.astype(bool)
        misses = d[~d.sigma]
        joint = ""
        if "joint" in d:
            jm = d.joint.astype(bool)
            joint = (f"at the floor and inside the joint 3-sigma region {int(jm.sum())}, its misses "
                     f"flagged {int(flagged[~jm].sum())}/{int((~jm).sum())}; ")
        print(f"{label}: {len(d)}; within the fixed tolerances {int(d.fixed.sum())}; "
              f"within the sigma-aware tolerances {int(d.sigma.sum())}; sigma-aware misses flagged "
              f"{int(flagged[~d.sigma].sum())}/{len(misses)}; {joint}"
              f"recovered but flagged {int((d.sigma & flagged).sum())}; "
              f"mean wall {d.wall_s.mean():.1f} s, max {d.wall_s.max():.0f} s")
        if "search_path" in d:
            paths = ", ".join(f"{k}: {v}" for k, v in d.search_path.value_counts().items())
            print(f"  search paths: {paths}; evaluations median {d.evaluations.median():.0f}, "
                  f"max {d.evaluations.max():.0f}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--truths", type=int, default=10)
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--noise", type=float, default=0.01)
    ap.add_argument("--out", help="CSV file for the per-truth rows")
    ap.add_argument("--first", type=int, default=0,
                    help="skip the truths before this index (split a study into parts)")
    ap.add_argument("--case", default=str(ROOT / "data" / "aist-like" / "case.toml"))
    ap.add_argument("--start", choices=("de", "sun-vector"), help="[de].start (default: the case's)")
    ap.add_argument("--summarise", nargs="+", metavar="CSV",
                    help="only print the totals of earlier runs' CSV files")
    a = ap.parse_args()
    if a.summarise:
        summarise(pd.concat([pd.read_csv(f) for f in a.summarise]).drop_duplicates("truth"))
        sys.exit(0)
    run(a.truths, a.seed, a.case, a.noise, out=a.out, first=a.first, start=a.start)
