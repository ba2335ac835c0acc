r"""The published studies run the published way: which factor moves our figures towards the papers'.

The runs are ordinary campaigns of the registered studies, on the same seed
as the 400-run studies (run k has the same initial state, noise and DE seed
in every variant and every campaign), with the published-way variants of
``workbench.campaign.solar_study`` and ``workbench.campaign.gnss_study``::

    workbench montecarlo data/aist-like/montecarlo.toml --runs 100 --seed 1 \
        --variants published published-polish published-fixed published-collapse \
        --out published-solar.parquet
    workbench montecarlo data/gnss-demo/montecarlo.toml --runs 50 --seed 1 \
        --variants axis-noise-published axis-noise-published-collapse \
                   axis-noise-published-collapse-free --out published-gnss.parquet

This script puts them beside the workbench's own fits of the same runs (the
rows of the 400-run studies) and prints, per variant: the runs, the fits at
their noise floor, the fits more than 10 deg from the truth and how many of
those the result does not flag, and the 3 sigma (ddof = 1) of the rate and
angle errors over all runs, over the fits within 10 deg of the truth (the
search found the right basin) and over the fits at the floor::

    python benchmarks/published_way.py \
        --rows published-solar.parquet benchmarks/results/mc-solar-400-sun-vector/mc-solar.parquet \
        --rows published-gnss.parquet benchmarks/results/mc-gnss-400/mc-gnss.parquet \
        --variants published published-polish published-fixed published-collapse no-albedo \
                   axis-noise axis-noise-published axis-noise-published-collapse \
                   axis-noise-published-collapse-free \
        --out benchmarks/results/published-way

Only the runs present in every file of a ``--rows`` group are compared.
"""

import argparse
import sys
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from workbench.campaign import read_results  # noqa: E402

#: A fit this far from the truth (quaternion distance at t0, deg) is a miss.
MISS_DEG = 10.0
RATES = ("wx_err_deg_s", "wy_err_deg_s", "wz_err_deg_s")
ANGLES = ("psi_err_deg", "alpha_err_deg", "phi_err_deg")


def three_sigma(rows, columns):
    """Largest 3 sigma (ddof = 1) over ``columns``; NaN with fewer than 2 rows."""
    if len(rows) < 2:
        return float("nan")
    return float(max(3.0 * rows[c].std(ddof=1) for c in columns))


def summarise(df):
    """One row per variant: counts and 3 sigma over all runs, the right basin and the floor."""
    out = []
    for variant, g in df.groupby("variant", sort=False):
        near = g[g.att_t0_deg <= MISS_DEG]
        floor = g[g.floor_reached]
        missed = g.att_t0_deg > MISS_DEG
        out.append({
            "variant": variant, "runs": len(g), "at_floor": int(g.floor_reached.sum()),
            "off_over_10deg": int(missed.sum()), "off_unflagged": int((missed & g.floor_reached).sum()),
            "att_t0_median_deg": float(g.att_t0_deg.median()),
            "rate_3sigma_all": three_sigma(g, RATES), "rate_3sigma_near": three_sigma(near, RATES),
            "rate_3sigma_floor": three_sigma(floor, RATES),
            "angle_3sigma_all": three_sigma(g, ANGLES), "angle_3sigma_near": three_sigma(near, ANGLES),
            "angle_3sigma_floor": three_sigma(floor, ANGLES),
            "generations_median": float(g.generations.median()), "wall_median_s": float(g.wall_s.median()),
        })
    return pd.DataFrame(out)


def group_rows(paths):
    """The rows of several campaigns of one study, on the runs they all have."""
    frames = [read_results(p)[0] for p in paths]
    runs = set.intersection(*(set(f.run) for f in frames))
    df = pd.concat([f[f.run.isin(runs)] for f in frames], ignore_index=True)
    return df, len(runs)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rows", nargs="+", action="append", required=True,
                    help="the campaign files of one study (repeat for another study)")
    ap.add_argument("--out", type=Path, help="folder for summary.csv")
    ap.add_argument("--variants", nargs="+", help="only these variants (default: all in the files)")
    args = ap.parse_args(argv)
    tables = []
    for paths in args.rows:
        df, n = group_rows(paths)
        if args.variants:
            df = df[df.variant.isin(args.variants)]
        if df.empty:
            print(f"no rows of these variants in {', '.join(str(p) for p in paths)}")
            continue
        table = summarise(df)
        table.insert(0, "method", df.method.iloc[0])
        tables.append(table)
        print(f"{df.method.iloc[0]}: {n} runs common to {', '.join(str(p) for p in paths)}")
    summary = pd.concat(tables, ignore_index=True)
    with pd.option_context("display.width", 250, "display.max_columns", 30,
                           "display.float_format", lambda v: f"{v:.4g}"):
        print(summary.to_string(index=False))
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        summary.to_csv(args.out / "summary.csv", index=False, float_format="%.6g")
        print(f"wrote {args.out / 'summary.csv'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
