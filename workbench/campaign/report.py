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
