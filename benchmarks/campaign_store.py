"""Campaign store: the cost of writing one finished run, appended as a part vs the whole table rewritten.

Stand-in rows with the columns of a method-S campaign row (the two
variants ``albedo`` and ``no-albedo`` per run; the column list is checked
against the committed 400-run study, ``benchmarks/results/mc-solar-400``)
are written one run at a time, in this one process, two ways:

* **parts** (the store): :class:`workbench.campaign.store.CampaignWriter`
  appends each run as its own part file (the engine's worst case: a batch
  of one run, ``flush_s=0``), for real up to ``--real-rows`` (10,000), then
  the read of the parts, their compaction into the one file and a read of
  that ("in order"); then every row count again ("interleaved", so that a
  shared machine's drifting load falls on all alike): a folder per row
  count filled with the part files the earlier runs would have left (hard
  links to one part, so the folder holds as many entries; the writer holds
  as many (run, variant) pairs; ``os.sync`` after the fill), then
  ``--window`` real writes to each folder in turn;
* **rewrite** (the store before parts, kept verbatim below): the whole table
  rewritten atomically after every run, for real as long as its total stays
  under ``--rewrite-budget`` seconds ("in order"); then the one write it
  makes at each row count, timed ``--repeats`` times ("one write"). Its
  total up to the last row count is extrapolated: the line through the
  one-write medians (a rewrite is linear in the rows), summed over every
  write.

Per row count (100, 1,000, 10,000, 100,000) it prints the median and the
90th percentile of the last ``--window`` writes up to that count. Every
write goes through ``replace_atomic`` (fsync, ``os.replace``), both ways,
into a temporary folder on the disk of ``--dir`` (default: the system's).

    python benchmarks/campaign_store.py
    python benchmarks/campaign_store.py --rows 20000 --rewrite-budget 20   # quicker
"""

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from workbench.campaign import draw_initial_state, row_head  # noqa: E402
from workbench.campaign.store import (  # noqa: E402
    META_KEY,
    CampaignWriter,
    parts_folder,
    read_results,
    write_results,
)
from workbench.io.atomic import replace_atomic  # noqa: E402
from workbench.io.case import load_case  # noqa: E402

STUDY = ROOT / "benchmarks" / "results" / "mc-solar-400" / "mc-solar.parquet"
MARKS = (100, 1_000, 10_000, 100_000)
VARIANTS = ("albedo", "no-albedo")
# what a method-S run adds after row_head (workbench/campaign/solar_study.py, run_solar)
RESULT_FLOATS = ("psi_err_deg", "alpha_err_deg", "phi_err_deg", "wx_err_deg_s", "wy_err_deg_s",
                 "wz_err_deg_s", "att_t0_deg", "att_arc_max_deg", "att_arc_rms_deg", "rate_err_max_deg_s",
                 "A_est", "A_err", "lambda_est", "lambda_err", "mu_est", "mu_err", "p_est", "p_err",
                 "J", "chi2")


def rewrite_results(rows, path, meta):
    """The store before parts, verbatim: the whole table rewritten atomically after every run."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    path = Path(path)
    df = rows if isinstance(rows, pd.DataFrame) else pd.DataFrame(rows)
    if len(df):
        df = df.sort_values(["run", "variant"], kind="stable").reset_index(drop=True)
    table = pa.Table.from_pandas(df, preserve_index=False)
    table = table.replace_schema_metadata({**(table.schema.metadata or {}),
                                           META_KEY: json.dumps(meta).encode()})
    replace_atomic(path, lambda tmp: pq.write_table(table, tmp))


def stand_in_run(case, run, rng):
    """The two rows of run ``run``: its drawn state, random errors (the values do not matter)."""
    state = draw_initial_state(1, run)
    rows = []
    for v in VARIANTS:
        row = row_head(case, run, 1, v, state)
        row.update({c: float(x) for c, x in zip(RESULT_FLOATS, rng.normal(size=len(RESULT_FLOATS)), strict=True)})
        row.update({"floor_reached": bool(rng.random() < 0.9), "generations": int(rng.integers(50, 400)),
                    "evaluations": int(rng.integers(7000, 60000)), "wall_s": float(rng.uniform(2, 8)),
                    "sim_wall_s": 0.3, "noise_sigma_a": 0.0, "floor_sigma_a": 1e-4})
        rows.append(row)
    return rows


def median_p90(costs):
    """The median and the 90th percentile of ``costs``."""
    return float(np.median(costs)), float(np.percentile(costs, 90))


def at_marks(counts, costs, marks, window):
    """{mark: (median, p90) of the last ``window`` costs up to ``mark`` rows} for the marks reached."""
    out = {}
    for m in marks:
        i = int(np.searchsorted(counts, m, side="right"))
        if i and counts[i - 1] == m:
            out[m] = median_p90(costs[max(0, i - window):i])
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rows", type=int, default=100_000, help="rows the parts store goes up to")
    ap.add_argument("--real-rows", type=int, default=10_000,
                    help="rows the parts store appends one run at a time for real (beyond: filled folder)")
    ap.add_argument("--rewrite-budget", type=float, default=60.0,
                    help="seconds the rewrite store may take in all before it stops")
    ap.add_argument("--repeats", type=int, default=5, help="rewrites timed at each row count")
    ap.add_argument("--window", type=int, default=50, help="writes per figure (the last before each count)")
    ap.add_argument("--dir", default=None, help="folder for the temporary files (default: the system's)")
    a = ap.parse_args()
    case = load_case(ROOT / "data" / "aist-like" / "montecarlo.toml")
    rng = np.random.default_rng(0)
    runs = [stand_in_run(case, k, rng) for k in range(a.rows // len(VARIANTS))]
    if STUDY.exists():
        import pyarrow.parquet as pq
        want = pq.read_schema(STUDY).names
        if list(runs[0][0]) != want:
            raise SystemExit("the stand-in rows do not have the columns of a method-S row")
    meta = {"method": "solar", "seed": 1, "note": "stand-in rows"}
    marks = tuple(m for m in MARKS if m <= a.rows)
    print(f"campaign store: {a.rows} stand-in rows ({len(runs[0][0])} columns, {len(VARIANTS)} per run), "
          f"one run per write; load average {os.getloadavg()[0]:.2f}; pyarrow "
          f"{__import__('pyarrow').__version__}")
    work = Path(tempfile.mkdtemp(prefix="campaign-store-", dir=a.dir))
    try:
        # parts, for real: one part per run up to --real-rows
        out = work / "parts.parquet"
        write_results([], out, meta)
        writer = CampaignWriter(out, meta, pairs=())
        costs, counts = [], []
        t_all = time.perf_counter()
        n_real = min(a.real_rows, a.rows) // len(VARIANTS)
        for k, rows in enumerate(runs[:n_real]):
            t = time.perf_counter()
            writer.append(rows)
            costs.append(time.perf_counter() - t)
            counts.append((k + 1) * len(VARIANTS))
        parts_total = time.perf_counter() - t_all
        n_parts = len(os.listdir(parts_folder(out)))
        t = time.perf_counter()
        df_read, _ = read_results(out)
        read_parts_s = time.perf_counter() - t
        t = time.perf_counter()
        writer.compact()
        compact_s = time.perf_counter() - t
        t = time.perf_counter()
        df_file, _ = read_results(out)
        read_file_s = time.perf_counter() - t
        if not (len(df_read) == len(df_file) == counts[-1]) or parts_folder(out).exists():
            raise SystemExit("the compacted campaign does not hold every row")
        pd.testing.assert_frame_equal(df_read, df_file)
        # every mark again, interleaved (the load of a shared machine drifts): a folder per
        # mark filled with the part files the earlier runs would have left (hard links to
        # one part: the same directory entries), a writer holding as many (run, variant)
        # pairs, then --window real writes to each folder in turn
        writers, icosts = {}, {m: [] for m in marks}
        for m in marks:
            out = work / f"filled-{m}.parquet"
            write_results([], out, meta)
            n_fill = m // len(VARIANTS) - a.window
            template = CampaignWriter(out, meta, pairs=()).append(runs[-1])
            for i in range(2, n_fill + 1):
                os.link(template, parts_folder(out) / f"part-{i:08d}.parquet")
            writers[m] = (CampaignWriter(out, meta, pairs=[(-i, v) for i in range(n_fill) for v in VARIANTS]),
                          n_fill)
        # the fill was not fsynced part by part as the store's writes are: put it on disk
        # first, so the timed writes do not pay for its writeback
        os.sync()
        for j in range(a.window):
            for m in marks:
                writer, n_fill = writers[m]
                t = time.perf_counter()
                writer.append(runs[n_fill + j])
                icosts[m].append(time.perf_counter() - t)
        inter = {m: median_p90(c) for m, c in icosts.items()}
        for m in marks:
            shutil.rmtree(parts_folder(work / f"filled-{m}.parquet"))
        parts = at_marks(np.array(counts), np.array(costs), marks, a.window)

        # rewrite: the whole table after every run, for real within the budget
        out = work / "rewrite.parquet"
        all_rows, rcosts, rcounts = [], [], []
        t_all = time.perf_counter()
        for k, rows in enumerate(runs):
            all_rows.extend(rows)
            t = time.perf_counter()
            rewrite_results(all_rows, out, meta)
            rcosts.append(time.perf_counter() - t)
            rcounts.append((k + 1) * len(VARIANTS))
            if time.perf_counter() - t_all > a.rewrite_budget:
                break
        rewrite_total = time.perf_counter() - t_all
        # and the one write it makes at each row count: --repeats rewrites of that many rows
        # (the fsync's jitter hides the growth below a few thousand rows)
        at_mark = {}
        all_rows = [r for rows in runs for r in rows]
        for m in marks:
            c = []
            for _ in range(a.repeats):
                t = time.perf_counter()
                rewrite_results(all_rows[:m], out, meta)
                c.append(time.perf_counter() - t)
            at_mark[m] = (float(np.median(c)), float(np.max(c)))
    finally:
        shutil.rmtree(work, ignore_errors=True)
    rc, rk = np.array(rcounts), np.array(rcosts)
    rewrite = at_marks(rc, rk, marks, a.window)
    # a rewrite is linear in the rows: the line through the medians at the row counts,
    # summed over every write up to the last count, is the total it would take
    slope, icpt = np.polyfit(np.array(marks, float), np.array([at_mark[m][0] for m in marks]), 1)
    all_counts = np.arange(1, len(runs) + 1) * len(VARIANTS)
    rewrite_total_est = float(np.sum(icpt + slope * all_counts))

    print(f"\nper write of one run (2 rows), ms: median (90th percentile) of the last {a.window} writes "
          "up to each row count")
    print(f"{'rows':>8} | {'parts, in order':>16} | {'parts, interleaved':>18} | {'rewrite, in order':>18} | "
          f"{'rewrite, one write':>18}")

    def cell(x, w):
        return f"{1e3 * x[0]:7.2f} ({1e3 * x[1]:6.2f})".rjust(w) if x else "not reached".rjust(w)
    for m in marks:
        print(f"{m:>8} | {cell(parts.get(m), 16)} | {cell(inter[m], 18)} | {cell(rewrite.get(m), 18)} | "
              f"{cell(at_mark[m], 18)}")
    print(f"(rewrite, one write: median (largest) of {a.repeats} rewrites of that many rows)")
    print(f"\nparts: {n_real} writes up to {n_real * len(VARIANTS)} rows, {parts_total:.1f} s in all; "
          f"then, at {n_parts} part files: read of the parts {read_parts_s:.1f} s, compaction {compact_s:.1f} s, "
          f"read of the compacted file {read_file_s:.2f} s")
    print(f"parts, interleaved: a folder per row count filled with hard links to one part file, "
          f"then {a.window} real writes to each in turn")
    stop = f"stopped at the {a.rewrite_budget:.0f} s budget" if rcounts[-1] < all_counts[-1] else "all rows"
    print(f"rewrite, in order: {len(rcosts)} writes up to {rcounts[-1]} rows in {rewrite_total:.1f} s ({stop})")
    print(f"rewrite, extrapolated: line through the one-write medians {1e3 * icpt:.2f} ms + "
          f"{1e6 * slope:.2f} ms per 1,000 rows; summed over the {len(all_counts)} writes up to "
          f"{all_counts[-1]} rows: {rewrite_total_est:.0f} s ({rewrite_total_est / 3600:.1f} h), against "
          f"{len(all_counts)} x {1e3 * np.median(icosts[marks[-1]]):.1f} ms = "
          f"{len(all_counts) * float(np.median(icosts[marks[-1]])):.0f} s for the parts")

if __name__ == "__main__":
    main()
