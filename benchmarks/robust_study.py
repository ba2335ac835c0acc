"""Method S at the shadow edge and with spiked samples, over many seeds.

The sample case (``data/aist-like``) with its start moved by a random 0-60 s
(so that a 60 s sample falls into the penumbra on some seeds), fitted in a
box of a few sigma about the truth with a short DE run (the fits of
``tests/test_robust.py``). Three scenarios per seed, simulated with 0.01 A
noise:

* ``equatorial``: the shadow cast by the equatorial Earth (6378.137 km)
  while the model uses the mean radius (6371 km);
* ``spikes``: three currents of lit samples spiked by +0.3 A;
* ``clean``: neither (the false-alarm check of the outlier test).

Per fit: the verdict, the reduced chi-square as reported and over every
sample at the same estimate (what one sample would have done to it), the
samples weighted out at the shadow edge, the residuals left out, whether
those are exactly the spikes, the attitude error and the largest
``|estimate - truth| / sigma``. Writes the rows and a summary:

    python benchmarks/robust_study.py --seeds 15 --out benchmarks/results/robust

About 3 s per fit on a busy 2-core machine (15 seeds: 45 fits, 2-3 minutes).
"""

import argparse
import math
import sys
import time
from datetime import timedelta
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from workbench.core.constants import R_EARTH_EQ  # noqa: E402
from workbench.core.frames import wrap_angle  # noqa: E402
from workbench.io.case import load_case  # noqa: E402
from workbench.methods import reconstruct, recovery_errors  # noqa: E402
from workbench.simulation import box_about_truth, simulate  # noqa: E402

#: Half-width of the search box about the truth (SI), as in tests/test_robust.py.
HALF_BOX = {"wx": math.radians(0.05), "wy": math.radians(0.05), "wz": math.radians(0.05),
            "psi": math.radians(30.0), "alpha": math.radians(30.0), "phi": math.radians(30.0),
            "A": 0.1, "lambda": 0.1, "mu": 0.1, "p": 30.0}

SCENARIOS = {"equatorial": {"shadow_radius_m": R_EARTH_EQ}, "spikes": {"spikes": 3, "spike_a": 0.3},
             "clean": {}}


def small_case(shift_s):
    c = load_case(ROOT / "data" / "aist-like" / "case.toml")
    c = box_about_truth(c.replace(start=c.start + timedelta(seconds=shift_s)), HALF_BOX)
    c.de.population, c.de.max_generations, c.de.restarts, c.de.min_generations = 20, 40, 1, 0
    c.de.start = "de"       # the DE run alone, as when the committed rows were made
    return c


def one(scenario, seed, shift_s):
    case = small_case(shift_s)
    sim = simulate(case, seed=seed, noise_sigma=0.01, **SCENARIOS[scenario])
    res = reconstruct(case, telemetry=sim.telemetry())
    pr = res.problem
    err = recovery_errors(res, sim.truth, sim.q[0])
    z = []
    for n in res.names:
        d = res.values[n] - sim.truth[n]
        if n in ("psi", "phi"):
            d = float(wrap_angle(d))
        z.append(abs(d) / res.sigma[n])
    found = sorted(map(tuple, np.argwhere(res.outliers.mask)))
    return {"scenario": scenario, "seed": seed, "shift_s": shift_s, "floor_reached": res.floor_reached,
            "chi2": res.chi2, "chi2_every_sample": pr.chi2(res.model_raw - pr.y_raw, np.isfinite(pr.y_raw)),
            "edge_samples": int(pr.edge.sum()), "excluded": res.outliers.excluded,
            "beyond_threshold": res.outliers.candidates,
            "spikes_found": found == sorted(sim.spikes) if sim.spikes else None,
            "attitude_deg": err["attitude_deg"], "max_z": max(z)}


def summary(df):
    lines = []
    for sc, g in df.groupby("scenario", sort=False):
        lines.append(
            f"{sc}: {len(g)} fits; at the floor {int(g.floor_reached.sum())}; chi2 {g.chi2.min():.2f}-"
            f"{g.chi2.max():.2f} (over every sample {g.chi2_every_sample.min():.2f}-{g.chi2_every_sample.max():.2f},"
            f" above 1.5 on {int((g.chi2_every_sample > 1.5).sum())}); edge samples {g.edge_samples.min()}-"
            f"{g.edge_samples.max()}; fits with residuals left out {int((g.excluded > 0).sum())}"
            + (f"; spikes found exactly {int(g.spikes_found.astype(bool).sum())}" if sc == "spikes" else "")
            + f"; attitude error max {g.attitude_deg.max():.2f} deg; max |z| {g.max_z.max():.2f}"
            f" (> 3 on {int((g.max_z > 3).sum())})")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=15)
    ap.add_argument("--seed", type=int, default=2026, help="seed of the first fit and of the start shifts")
    ap.add_argument("--out", type=Path, default=None, help="folder for robust.csv and summary.txt")
    args = ap.parse_args(argv)
    shifts = np.random.default_rng(args.seed).uniform(0.0, 60.0, args.seeds).round(1)
    rows = []
    t0 = time.perf_counter()
    for i, shift in enumerate(shifts):
        for sc in SCENARIOS:
            r = one(sc, args.seed + i, float(shift))
            rows.append(r)
            print(" ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}" for k, v in r.items()),
                  flush=True)
    df = pd.DataFrame(rows)
    text = summary(df) + f"\n{len(df)} fits in {time.perf_counter() - t0:.0f} s\n"
    print(text)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        df.to_csv(args.out / "robust.csv", index=False)
        (args.out / "summary.txt").write_text(
            f"python benchmarks/robust_study.py --seeds {args.seeds} --seed {args.seed}\n" + text)


if __name__ == "__main__":
    main()
