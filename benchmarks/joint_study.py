"""Methods S, G and S+G on the same random draws: accuracy, twins and Cramer-Rao bounds.

Each draw (seed ``--seed``): a truth drawn uniformly (rates +-1.5 deg/s per
axis, any attitude, weak albedo A in 0..0.2, physical inertia) on the orbit
of ``data/joint-demo`` with the arc starting anywhere in the first orbit and
lasting 10, 15, 20 or 30 minutes, so that some arcs lie mostly in the
Earth's shadow; both files simulated from it (0.01 A current noise, 2 %
loss of lock) and fitted three times with the sample case's settings: the
currents alone (method S), the log alone (method G) and both (S+G). Per
variant the row has the attitude error at t0 (deg; for methods G and S+G
also modulo method G's exact twin, and whether the ambiguity report names
that twin), the largest rate error (deg/s), the noise-floor verdict,
whether the ambiguity report names a partner, ``e^T C^-1 e`` of the error
under the reported covariance, and the Cramer-Rao bound of the attitude
angles and rates at the truth (``(J^T J)^-1`` of the whitened residuals at
the truth, :func:`workbench.methods.joint.cramer_rao_bounds`: the smallest
covariance an unbiased estimator can have; inf for a parameter the data do
not determine, such as any attitude angle of method S on an arc wholly in
eclipse).

    python benchmarks/joint_study.py --draws 100 --out joint.csv
    python benchmarks/joint_study.py --summarise joint.csv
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

from workbench.campaign.joint_study import twin_reported  # noqa: E402
from workbench.core.errors import InputError  # noqa: E402
from workbench.io.case import load_case  # noqa: E402
from workbench.methods import covariance_distance, reconstruct, recovery_errors, twin_recovery_errors  # noqa: E402
from workbench.methods.joint import build_joint_problem, cramer_rao_bounds  # noqa: E402
from workbench.simulation import random_truth, simulate  # noqa: E402

BOX = {"wx": (-1.5, 1.5), "wy": (-1.5, 1.5), "wz": (-1.5, 1.5), "psi": (0, 360), "alpha": (0, 180),
       "phi": (0, 360), "A": (0, 0.2), "lambda": (0.7, 1.5), "mu": (-0.5, 0.5)}
DURATIONS_S = (600.0, 900.0, 1200.0, 1800.0)
ORBIT_S = 5770.0
#: Variant label -> its entry of :func:`workbench.methods.joint.cramer_rao_bounds`.
BOUND_OF = {"S": "solar", "G": "gnss", "S+G": "solar+gnss"}


def variants(case):
    """The three fits of one draw: the currents alone, the log alone, both."""
    return {"S": case.replace(method="solar", gnss_log=None),
            "G": case.replace(method="gnss", telemetry_file=case.gnss_log, gnss_log=None),
            "S+G": case}


def draw(base, rng, seed):
    """One draw's case (truth and arc) and its simulated data."""
    truth = random_truth(rng, BOX)
    truth.update(p=0.0, k_a=0.0)
    offset = float(rng.uniform(0.0, ORBIT_S))
    duration = float(rng.choice(DURATIONS_S))
    # the sample's arc starts 600 s after its TLE epoch: from that epoch on, anywhere in the first orbit
    case = base.replace(truth=truth, start=base.start + timedelta(seconds=offset - 600.0), duration_s=duration)
    sim = simulate(case, seed=seed, noise_sigma=0.01)
    return case, sim


def run(n_draws, seed, out=None, first=0, only=None):
    base = load_case(ROOT / "data" / "joint-demo" / "case.toml")
    base.de.restarts = 2
    rng = np.random.default_rng(seed)
    rows = []
    for i in range(n_draws):
        case, sim = draw(base, rng, seed + i)
        if i < first or (only is not None and i not in only):
            continue
        data = sim.telemetry(f"draw {i}")
        problem = build_joint_problem(case, data)
        x_true = problem.pmap.vector(case.truth)
        problem.weigh_axes(x_true)
        bounds = cramer_rao_bounds(problem, x_true)
        lit = float(np.mean(problem.solar.samples.illum > 0.5))
        row = {"draw": i, "duration_min": case.duration_s / 60.0, "lit_fraction": lit,
               "w_norm_deg_s": math.degrees(math.sqrt(sum(case.truth[n] ** 2 for n in ("wx", "wy", "wz"))))}
        for label, c in variants(case).items():
            tel = data.currents if label == "S" else data.log if label == "G" else data
            t0 = time.perf_counter()
            try:
                res = reconstruct(c, telemetry=tel)
            except InputError as e:      # a variant without data enough (e.g. S with too few samples)
                row[f"{label}_error"] = f"{type(e).__name__}: {e}"
                continue
            wall = time.perf_counter() - t0
            err = recovery_errors(res, case.truth, sim.q[0])
            row.update({
                f"{label}_att_deg": err["attitude_deg"], f"{label}_rate_deg_s": err["rate_deg_s"],
                f"{label}_floor": res.floor_reached,
                f"{label}_partners": len((res.ambiguities or {}).get("partners", [])),
                f"{label}_d2": covariance_distance(res, case.truth),
                f"{label}_n_free": len(res.names), f"{label}_wall_s": wall,
                f"{label}_crb_att_deg": math.degrees(max(bounds[BOUND_OF[label]][n] for n in ("psi", "alpha", "phi"))),
                f"{label}_crb_rate_deg_s": math.degrees(max(bounds[BOUND_OF[label]][n] for n in ("wx", "wy", "wz")))})
            if label in ("G", "S+G"):
                # method G's exact twin: a fit of the log alone is right if it is either
                tw = twin_recovery_errors(res, case.truth, sim.q[0], axis_B=case.antenna_axis)
                row[f"{label}_att_twin_deg"], row[f"{label}_is_twin"] = tw["attitude_deg"], bool(tw["twin"])
                row[f"{label}_twin_reported"] = any(twin_reported(p["source"]) for p in
                                                    (res.ambiguities or {}).get("partners", []))
        rows.append(row)
        print(" ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()), flush=True)
        if out:
            pd.DataFrame(rows).to_csv(out, index=False)
    if rows:
        summarise(pd.DataFrame(rows))
    return rows


def summarise(df):
    """Print the medians and counts of a table of :func:`run` rows."""
    def line(d, label):
        parts = [f"{label}: {len(d)} draws"]
        for v in ("S", "G", "S+G"):
            a = d.get(f"{v}_att_deg")
            if a is None or a.dropna().empty:
                continue
            floor = d[f"{v}_floor"].astype(bool)
            if v == "G":
                a = d["G_att_twin_deg"]      # modulo its exact twin
            parts.append(f"{v}: median attitude error {a.median():.2f} deg (90 % {a.quantile(0.9):.2f}), "
                         f"median CRB {d[f'{v}_crb_att_deg'].median():.2f} deg, at the floor "
                         f"{int(floor.sum())}, a partner reported {int((d[f'{v}_partners'] > 0).sum())}")
        if "S+G_att_deg" in d and "S_att_deg" in d and "G_att_twin_deg" in d:
            # the better single method, each judged as it can be: G modulo its twin; the joint
            # modulo the twin only where its own report names the twin as a partner
            better = np.fmin(d["S_att_deg"].fillna(np.inf), d["G_att_twin_deg"].fillna(np.inf))
            joint = np.where(d["S+G_twin_reported"].astype(bool), d["S+G_att_twin_deg"], d["S+G_att_deg"])
            worse = joint > better + 1.0
            flagged = worse & ~d["S+G_floor"].astype(bool)
            parts.append(f"joint more than 1 deg worse than the better single method: {int(worse.sum())} "
                         f"({int(flagged.sum())} of them flagged, not at the floor); joint twin unresolved "
                         f"(reported) {int(d['S+G_twin_reported'].astype(bool).sum())}, G twin reported "
                         f"{int(d['G_twin_reported'].astype(bool).sum())}")
        print("; ".join(parts))
    line(df, "all draws")
    line(df[df.duration_min <= 15], "arcs of 15 min or less")
    line(df[df.lit_fraction < 0.5], "arcs mostly in eclipse")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--draws", type=int, default=10)
    ap.add_argument("--seed", type=int, default=2027)
    ap.add_argument("--first", type=int, default=0, help="skip the draws before this index")
    ap.add_argument("--only", help="comma-separated draw indices: only these (of the first --draws)")
    ap.add_argument("--out", help="CSV file for the per-draw rows")
    ap.add_argument("--summarise", nargs="+", metavar="CSV", help="only print the totals of earlier runs")
    a = ap.parse_args()
    if a.summarise:
        summarise(pd.concat([pd.read_csv(f) for f in a.summarise]).drop_duplicates("draw"))
        sys.exit(0)
    run(a.draws, a.seed, out=a.out, first=a.first,
        only=None if a.only is None else {int(i) for i in a.only.split(",")})
