"""The report's numbers: per-variant error statistics and the comparison with the published figures.

:func:`workbench.viz.figures.campaign_report` writes them with the figures;
``workbench report`` prints :func:`format_comparison`.
"""

from __future__ import annotations

import math

import numpy as np

from workbench.campaign.studies import ANGLE_ERRORS, ERROR_COLUMNS, RATE_ERRORS, STUDIES


def summarise(df):
    """Mean M, standard deviation sigma and 3 sigma of every error, per variant.

    sigma is the sample standard deviation (``ddof=1``), as for the
    published histograms' "sigma".

    Returns
    -------
    pandas.DataFrame
        Columns ``variant, quantity, label, unit, n, M, sigma, three_sigma,
        rms, max_abs``.
    """
    import pandas as pd
    out = []
    for variant, d in df.groupby("variant", sort=False):
        for col, label, unit in ERROR_COLUMNS:
            if col not in d:
                continue
            x = d[col].to_numpy(dtype=float)
            x = x[np.isfinite(x)]
            n = len(x)
            s = float(np.std(x, ddof=1)) if n > 1 else math.nan
            out.append({"variant": variant, "quantity": col, "label": label, "unit": unit, "n": n,
                        "M": float(np.mean(x)) if n else math.nan, "sigma": s, "three_sigma": 3 * s,
                        "rms": float(np.sqrt(np.mean(x * x))) if n else math.nan,
                        "max_abs": float(np.max(np.abs(x))) if n else math.nan})
    return pd.DataFrame(out)


def comparison(df, method="solar"):
    """Our 3-sigma attitude and rate errors next to the published ones.

    Attitude: the largest 3 sigma of the three Euler-angle errors; rate:
    the largest 3 sigma of the three rate components (the published figures
    give M and sigma per angle and per component; the text quotes one 3-sigma
    value for each kind). Each variant has a row over all its runs and one
    over the runs whose fit reached its noise floor (``"<variant>, floor
    reached"``): a fit that did not is flagged to the analyst as a miss (a
    local minimum), so the second row is the accuracy of the fits one would
    accept.

    Returns
    -------
    pandas.DataFrame
        ``variant, n, attitude_3sigma_deg, rate_3sigma_deg_s,
        att_t0_3sigma_deg, published_attitude_3sigma_deg,
        published_rate_3sigma_deg_s``.
    """
    import pandas as pd
    pub = STUDIES[method].published if method in STUDIES else {}
    groups = list(df.groupby("variant", sort=False))
    parts = [(v, v, d) for v, d in groups]
    if "floor_reached" in df:
        parts += [(f"{v}, floor reached", v, d[d.floor_reached.astype(bool)]) for v, d in groups]
    rows = []
    for label, variant, d in parts:
        by = summarise(d).set_index("quantity") if len(d) else None

        def three(cols, by=by):
            return float(by.loc[list(cols), "three_sigma"].max()) if by is not None else math.nan
        rows.append({
            "variant": label, "n": int(len(d)),
            "attitude_3sigma_deg": three(ANGLE_ERRORS),
            "rate_3sigma_deg_s": three(RATE_ERRORS),
            "att_t0_3sigma_deg": three(["att_t0_deg"]),
            "published_attitude_3sigma_deg": pub.get(variant, {}).get("attitude_3sigma_deg", math.nan),
            "published_rate_3sigma_deg_s": pub.get(variant, {}).get("rate_3sigma_deg_s", math.nan),
        })
    return pd.DataFrame(rows)


#: Multiple of the Cramer-Rao bound within which :func:`bounds` counts an attitude error.
BOUND_MULTIPLE = 3.0


def bounds(df):
    """The Cramer-Rao bounds of a study whose rows carry them (the method-S+G study),
    beside the errors reached: per variant, medians over its runs.

    Returns
    -------
    pandas.DataFrame or None
        ``variant, n, bound_finite, crb_att_median_deg, att_t0_median_deg, within_bound,
        crb_rate_median_deg_s, floor_reached, twin, twin_reported`` (``bound_finite``:
        the fraction of runs whose attitude is determined at all, a finite
        bound; ``within_bound``: of those, the fraction whose attitude error
        at t0 is at most :data:`BOUND_MULTIPLE` times their bound (the
        quaternion distance against the largest angle's bound: a loose
        comparison); ``twin``: nearer the antenna twin than the truth). None
        when the rows have no bounds.
    """
    import pandas as pd
    if "crb_att_deg" not in df:
        return None
    rows = []
    for variant, d in df.groupby("variant", sort=False):
        crb = d.crb_att_deg.to_numpy(dtype=float)
        finite = np.isfinite(crb)
        err = d.att_t0_deg.to_numpy(dtype=float)
        rows.append({"variant": variant, "n": int(len(d)), "bound_finite": float(np.mean(finite)),
                     "crb_att_median_deg": float(np.median(crb)),
                     "att_t0_median_deg": float(d.att_t0_deg.median()),
                     "within_bound": float(np.mean(err[finite] <= BOUND_MULTIPLE * crb[finite]))
                     if finite.any() else math.nan,
                     "crb_rate_median_deg_s": float(d.crb_rate_deg_s.median()),
                     "floor_reached": float(d.floor_reached.astype(bool).mean()),
                     "twin": float(d.twin.astype(float).mean()) if "twin" in d else math.nan,
                     "twin_reported": float(d.twin_reported.astype(bool).mean()) if "twin_reported" in d
                     else math.nan})
    return pd.DataFrame(rows)


def format_bounds(table):
    """The :func:`bounds` table as text (printed by ``workbench report``)."""
    within = f"<= {BOUND_MULTIPLE:g} CRB"
    lines = [f"{'variant':<12} {'runs':>5} {'finite':>7} {'CRB att':>9} {'att err':>9} {within:>9} "
             f"{'CRB rate':>9} {'floor':>6} {'twin':>6} {'twin rep':>8}",
             f"{'':<12} {'':>5} {'':>7} {'deg':>9} {'deg':>9} {'':>9} {'deg/s':>9} {'':>6} {'':>6} {'':>8}"]
    for r in table.itertuples():
        lines.append(f"{r.variant:<12} {r.n:>5} {r.bound_finite:>7.0%} {r.crb_att_median_deg:>9.3g} "
                     f"{r.att_t0_median_deg:>9.3g} {r.within_bound:>9.0%} {r.crb_rate_median_deg_s:>9.3g} "
                     f"{r.floor_reached:>6.0%} {r.twin:>6.0%} {r.twin_reported:>8.0%}")
    return "medians over the runs (Cramer-Rao bounds at the truth)\n" + "\n".join(lines)


def format_comparison(comp):
    """The comparison table as text (printed by ``workbench report``)."""
    lines = [f"{'variant':<26} {'runs':>5} {'attitude 3s':>12} {'published':>10} "
             f"{'rate 3s':>10} {'published':>10} {'q-dist 3s':>10}",
             f"{'':<26} {'':>5} {'deg':>12} {'deg':>10} {'deg/s':>10} {'deg/s':>10} {'deg':>10}"]
    for r in comp.itertuples():
        def f(x, p):
            return "-" if not np.isfinite(x) else f"{x:.{p}f}"
        lines.append(f"{r.variant:<26} {r.n:>5} {f(r.attitude_3sigma_deg, 3):>12} "
                     f"{f(r.published_attitude_3sigma_deg, 1):>10} {f(r.rate_3sigma_deg_s, 5):>10} "
                     f"{f(r.published_rate_3sigma_deg_s, 3):>10} {f(r.att_t0_3sigma_deg, 3):>10}")
    return "\n".join(lines)
