"""Are the reported sigmas honest? Spread of estimates over noise draws.

Method S (default): the truth of the sample case ``data/aist-like``
simulated N times (``workbench.simulation.simulate``, 0.01 A noise, seeds
``seed .. seed + N - 1``), each draw fitted

* ``--start truth`` (default): by the library's own final polish and
  covariance (``workbench.fit.search.final_estimate``, 40 evaluations on the
  raw samples) started at the truth: the local estimator whose covariance
  is reported, without the search;
* ``--start search``: by the full reconstruction with the DE search alone
  (``[de] start = "de"``, as when the committed rows were made: DE, restarts,
  Sun-line scan, polish); a draw whose search ends in another minimum shows
  up as an outlier.

Per free parameter it reports ``std(estimate - truth) / rms(sigma)``, the
RMS error over the median sigma, and the same with the noise taken as the
simulated 0.01 A instead of estimated from the residuals, each with its
95 % interval from the chi-square law of the sample variance; and the
Mahalanobis distance ``e^T C^-1 e`` of the 10 parameters (chi-square with
10 dof if C is right).

    python benchmarks/sigma_honesty.py --draws 500 --out benchmarks/results/sigma-solar
        # about 11 min on this 2-core machine under load
    python benchmarks/sigma_honesty.py --draws 50 --start search \
        --out benchmarks/results/sigma-solar/search
    python benchmarks/sigma_honesty.py --from-rows benchmarks/results/sigma-solar/rows.parquet

Method G (``--method gnss``): the truth of ``data/gnss-demo`` simulated N
times (``workbench.simulation.simulate_gnss``) and each log fitted by the
final least-squares polish from the truth (the covariance is what is
tested, not the search), in the variants

* ``axis-noise``: the true antenna-axis series turned at each epoch by an
  independent Gaussian 5 deg rotation (the published experiment), two-step fit;
* ``cone`` / ``lsq``: the simulated tracked-satellite log through the
  per-epoch cone or least-squares axis estimator, two-step fit;
* ``visibility``: the same log, direct visibility objective.

The per-epoch estimators' errors are set by the constellation geometry in
view, so one draw is a start epoch drawn uniformly over a day (same truth
in the orbital frame) with its own loss-of-lock and axis-noise draws.
Per parameter it reports ``spread / median(sigma)`` (spread: standard
deviation of the estimates, ddof = 1) with its 95 % interval from the
chi-square law of the sample variance, for the reported sigma and, for the
two-step fit, the earlier covariances (3 degrees of freedom per axis
residual; 2 without the correlation term).

    python benchmarks/sigma_honesty.py --method gnss --draws 200 --workers 2 \
        --out benchmarks/results/sigma-gnss      # about 8 min on this 2-core machine
    python benchmarks/sigma_honesty.py --from-rows benchmarks/results/sigma-gnss/rows.parquet
"""

import argparse
import datetime
import math
import sys
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.stats import chi2

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from workbench.campaign.draws import perturb_axes  # noqa: E402
from workbench.core.frames import wrap_angle  # noqa: E402
from workbench.fit.polish import polish, steps  # noqa: E402
from workbench.fit.search import Search, final_estimate  # noqa: E402
from workbench.fit.statistics import central_jacobian, covariance  # noqa: E402
from workbench.io.case import PARAMETERS, load_case  # noqa: E402
from workbench.io.telemetry import Telemetry  # noqa: E402
from workbench.methods import build_gnss_problem, reconstruct  # noqa: E402
from workbench.methods.solar import build_problem, find_sample_outliers, solar_minimum  # noqa: E402
from workbench.simulation import simulate, simulate_gnss  # noqa: E402

SOLAR_CASE = ROOT / "data" / "aist-like" / "case.toml"
#: The simulated current noise of method S, A (the case's own ``noise_sigma_a``).
SOLAR_NOISE_A = 0.01
GNSS_CASE = ROOT / "data" / "gnss-demo" / "case.toml"
GNSS_VARIANTS = ("axis-noise", "cone", "lsq", "visibility")
#: 1-sigma of the axis-noise variant's rotation: the published 3 sigma = 15 deg.
AXIS_NOISE_DEG = 5.0
#: The sigmas compared: the reported one, the one reported before (two-step:
#: i.i.d. residuals, 3 degrees of freedom per axis residual; direct: the
#: unscaled Gauss-Newton information) and, for the two-step fit, the i.i.d.
#: one with 2 degrees of freedom per axis residual.
SIGMAS = ("sigma", "sigma_before", "sigma_iid_2dof")


def solar_draw(args):
    """One method-S draw: the rows (one per free parameter) of its fit."""
    draw, seed, start = args
    case = load_case(SOLAR_CASE)
    case.de.start = "de"        # --start search: the DE search alone (module docstring)
    sim = simulate(case, seed=seed + draw, noise_sigma=SOLAR_NOISE_A)
    tel = Telemetry(t_s=sim.t_s, currents=sim.currents, columns=sim.columns, epoch=sim.epoch,
                    source=f"draw {draw}")
    t0 = time.perf_counter()
    pr = build_problem(case, tel)
    x_true = pr.pmap.vector(case.truth)
    if start == "truth":
        # the library's own final polish and covariance, started at the truth
        search = Search(minima=[solar_minimum(pr, x_true, "truth")], history=[], generations=0,
                        message="", report=lambda *_: None)
        cancel = threading.Event()
        est = final_estimate(pr, search, cancel, solar_minimum, "polish", on="raw")
        # as reconstruct_solar: polished again without the residuals the outlier test leaves out
        est, outliers = find_sample_outliers(pr, search, est, cancel)
        x, jac, res, cov, chi2_red = est.x, est.jac, est.res, est.cov, est.final.chi2
    else:
        fit = reconstruct(case, problem=pr)
        x = fit.x
        sig = np.array([fit.sigma[n] for n in fit.names])
        cov = fit.correlation * np.outer(sig, sig)
        res = pr.raw_residuals(x[None, :])[0]
        jac = central_jacobian(pr.raw_residuals, x, steps(pr.pmap))
        chi2_red = fit.chi2
        outliers = fit.outliers
    n_free = pr.pmap.n_free
    # the covariance with the noise given, not estimated from the residuals
    s2 = float(res @ res) / (len(res) - n_free)
    c_given = cov * SOLAR_NOISE_A ** 2 / s2
    e = x - x_true
    for j, n in enumerate(pr.pmap.free):
        if n in ("psi", "phi"):
            e[j] = wrap_angle(e[j])
    d2 = float(e @ np.linalg.solve(cov, e))
    d2_given = float(e @ np.linalg.solve(c_given, e))
    # the Gauss-Newton step left at the end, in sigmas: ~0 when the polish has converged
    gn = np.linalg.lstsq(jac, -res, rcond=None)[0] / np.sqrt(np.diag(cov))
    wall = time.perf_counter() - t0
    return [{"start": start, "draw": draw, "noise_seed": seed + draw, "parameter": n, "error_si": float(e[j]),
             "sigma": float(math.sqrt(cov[j, j])), "sigma_given": float(math.sqrt(c_given[j, j])),
             "mahalanobis": d2, "mahalanobis_given": d2_given, "chi2_reduced": chi2_red,
             "s_over_given": math.sqrt(s2) / SOLAR_NOISE_A, "gn_step_max": float(np.max(np.abs(gn))),
             "n_points": len(res), "n_free": n_free,
             "n_edge": int(pr.edge.sum()) if pr.edge is not None else 0,
             "n_outliers": int(outliers.excluded) if outliers is not None else 0,
             "wall_s": round(wall, 3)}
            for j, n in enumerate(pr.pmap.free)]


def _by_parameter(rows):
    """Each parameter's rows in turn: (name, its rows, estimate - truth in SI, the SI factor of its unit)."""
    for n in dict.fromkeys(r["parameter"] for r in rows):
        pr = [r for r in rows if r["parameter"] == n]
        yield n, pr, np.array([r["error_si"] for r in pr]), PARAMETERS[n].to_si


def _error_cells(n, e, f):
    """The first cells of a parameter's table row: name, unit, RMS error, bias / std."""
    return (f"| {n} | {PARAMETERS[n].unit} | {math.sqrt(np.mean(e ** 2)) / f:.4g} | "
            f"{np.mean(e) / np.std(e, ddof=1):+.2f} | ")


def solar_summary(rows, draws, seed, wall, command):
    """The summary (markdown) of the method-S rows."""
    took = f", {wall / 60:.1f} min on 2 processes" if math.isfinite(wall) else ""
    start = rows[0]["start"]
    how = ("the library's final polish (`final_estimate`: 40 evaluations on the raw samples; again "
           "without the residuals the outlier test leaves out) started at the truth, and its covariance"
           if start == "truth" else
           "the full reconstruction with the DE search alone (DE, restarts, Sun-line scan, polish)")
    first = [r for r in rows if r["parameter"] == rows[0]["parameter"]]
    k = int(first[0]["n_free"])
    d2 = np.array([r["mahalanobis"] for r in first])
    d2g = np.array([r["mahalanobis_given"] for r in first])
    s = np.array([r["s_over_given"] for r in first])
    lines = [f"# Sigma honesty, method S: {draws} draws, seed {seed}{took}", "",
             f"    {command}", "",
             f"`data/aist-like` simulated {draws} times (`simulate`, noise {SOLAR_NOISE_A} A, seeds "
             f"{seed}..{seed + draws - 1}); each fitted by {how}.", "",
             "ratio = spread / sigma with its [95 % interval] from the chi-square law of the sample "
             "variance (the sigma taken as exact). `std / rms sigma`: the standard deviation of "
             "estimate - truth (ddof = 1) over the RMS of the reported sigmas; `RMS / median sigma`: "
             "the RMS of estimate - truth over the median reported sigma (as for method G); "
             "`given noise`: the sigma with the noise taken as the simulated 0.01 A instead of "
             "estimated from the residuals.", "",
             f"Residual scale s / 0.01 A: median {np.median(s):.3f} (range {s.min():.3f}-{s.max():.3f}); "
             f"reduced chi-square: median {np.median([r['chi2_reduced'] for r in first]):.3f}; "
             f"largest Gauss-Newton step left after the polish: "
             f"{max(r['gn_step_max'] for r in first):.1e} sigma; Mahalanobis distance "
             f"over its expectation {k}: mean {np.mean(d2) / k:.2f}, median "
             f"{np.median(d2) / chi2.ppf(0.5, k):.2f} (over the chi-square median), "
             f"with the given noise: mean {np.mean(d2g) / k:.2f}, median {np.median(d2g) / chi2.ppf(0.5, k):.2f}"
             + (f"; samples at the shadow edge weighted out: {first[0]['n_edge']}, residuals left out by "
                f"the outlier test: {sum(r['n_outliers'] for r in first)} in all"
                if "n_edge" in first[0] else ""), "",
             "| parameter | unit | RMS error | bias / std | rms sigma | std / rms sigma | "
             "RMS / median sigma | std / rms sigma, given noise |",
             "|---|---|---|---|---|---|---|---|"]
    for n, pr, e, f in _by_parameter(rows):
        sig = np.array([r["sigma"] for r in pr])
        cells = [ratio_interval(e, sig, about_truth=False, sigma_stat="rms"),
                 ratio_interval(e, sig, about_truth=True),
                 ratio_interval(e, np.array([r["sigma_given"] for r in pr]), about_truth=False, sigma_stat="rms")]
        lines.append(_error_cells(n, e, f) + f"{math.sqrt(np.mean(sig ** 2)) / f:.4g} | "
                     + " | ".join(f"{r:.2f} [{lo:.2f}, {hi:.2f}]" for r, lo, hi in cells) + " |")
    lines.append("")
    return "\n".join(lines)


def _draws(draw, tasks, workers, t0):
    """The rows of ``draw`` over ``tasks``, on at most 2 processes, the progress on stderr every 10 draws."""
    rows = []
    with ProcessPoolExecutor(max_workers=max(1, min(workers, 2))) as ex:
        for k, r in enumerate(ex.map(draw, tasks)):
            rows += r
            if (k + 1) % 10 == 0:
                print(f"{k + 1} draws, {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    return rows


def solar(a):
    t0 = time.perf_counter()
    tasks = [(i, a.seed, a.start) for i in range(a.draws)]
    rows = _draws(solar_draw, tasks, a.workers, t0)
    command = (f"python benchmarks/sigma_honesty.py --draws {a.draws} --seed {a.seed} --start {a.start}"
               + (f" --out {a.out}" if a.out else ""))
    write(rows, a.out, solar_summary(rows, a.draws, a.seed, time.perf_counter() - t0, command))


def write(rows, out, text):
    """Print the summary; with ``out``, write it and the rows there."""
    print(text)
    if out:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        pd.DataFrame(rows).to_parquet(out / "rows.parquet", index=False)
        (out / "summary.md").write_text(text + "\n")


def gnss_draw(args):
    """One draw: the rows (one per variant and free parameter) of its fits."""
    draw, seed, variants, max_nfev = args
    base = load_case(GNSS_CASE)
    rng = np.random.default_rng([seed, draw])
    offset_s = float(rng.uniform(0.0, 86400.0))
    case = base.replace(start=base.start + datetime.timedelta(seconds=offset_s))
    sim = simulate_gnss(case, seed=int(rng.integers(0, 2**31 - 1)))
    log = sim.log(source=f"draw {draw}")
    rows = []
    for v in variants:
        t0 = time.perf_counter()
        if v == "axis-noise":
            pr = build_gnss_problem(case, log, objective="axis", estimator="cone")
            eta, _ = perturb_axes(sim.axis_O, math.radians(AXIS_NOISE_DEG), np.random.default_rng([seed, draw, 7]))
            pr.eta, pr.valid = eta, np.ones(len(eta), dtype=bool)
        elif v in ("cone", "lsq"):
            pr = build_gnss_problem(case, log, objective="axis", estimator=v)
        else:
            pr = build_gnss_problem(case, log, objective="visibility")
        x0 = pr.pmap.vector(case.truth)
        x, jac, res = polish(pr, x0, on="raw", max_nfev=max_nfev)
        cov, _ = pr.estimate_covariance(x, jac, res)
        sig = {"sigma": np.sqrt(np.diag(cov))}
        c_iid, _ = covariance(jac, res, pr.pmap.n_free)
        c_2dof = covariance(jac, res, pr.pmap.n_free, n_data=pr.n_dof)[0]
        if pr.objective_kind == "axis":
            # before: s^2 over 3 components per axis residual, residuals independent
            sig["sigma_before"] = np.sqrt(np.diag(c_iid))
            sig["sigma_iid_2dof"] = np.sqrt(np.diag(c_2dof))
            # residual autocorrelation of the axis errors at one epoch's lag
            r = res.reshape(-1, 3)
            rho1 = float(np.sum(r[1:] * r[:-1]) / np.sum(r * r))
        else:
            # before: the unscaled Gauss-Newton information of the square-root deviance residuals
            s2 = float(res @ res) / (len(res) - pr.pmap.n_free)
            sig["sigma_before"] = np.sqrt(np.diag(c_iid) / s2)
            sig["sigma_iid_2dof"] = np.full(len(x), math.nan)
            rho1 = math.nan
        e = x - x0
        for j, n in enumerate(pr.pmap.free):
            if n in ("psi", "phi"):
                e[j] = wrap_angle(e[j])
        # the joint test: Mahalanobis distances, chi-square with n_free dof if C is right
        d2 = float(e @ np.linalg.solve(cov, e))
        d2_iid = float(e @ np.linalg.solve(c_2dof, e)) if pr.objective_kind == "axis" else math.nan
        wall = time.perf_counter() - t0
        for j, n in enumerate(pr.pmap.free):
            rows.append({"variant": v, "draw": draw, "start_offset_s": round(offset_s, 3), "parameter": n,
                         "error_si": float(e[j]), **{k: float(s[j]) for k, s in sig.items()},
                         "mahalanobis": d2, "mahalanobis_iid_2dof": d2_iid, "rho_lag1": rho1,
                         "n_points": pr.n_points, "sigma_method": pr.sigma_method,
                         "wall_s": round(wall, 3)})
    return rows


def ratio_interval(errors, sigmas, about_truth=True, level=0.95, sigma_stat="median"):
    """``spread(errors) / median(sigmas)`` (or their RMS) with its ``level`` interval.

    The spread is the RMS of the errors about the truth (``about_truth``;
    ``N s^2 / sigma^2 ~ chi2(N)`` for unbiased Gaussian errors) or their
    standard deviation (ddof = 1, ``(N - 1) s^2 / sigma^2 ~ chi2(N - 1)``);
    the interval is that chi-square law's, the median (``sigma_stat``
    "median") or RMS ("rms") sigma taken as exact.
    """
    n = len(errors)
    dof = n if about_truth else n - 1
    spread = math.sqrt(np.mean(np.square(errors))) if about_truth else np.std(errors, ddof=1)
    ref = np.median(sigmas) if sigma_stat == "median" else math.sqrt(np.mean(np.square(sigmas)))
    r = float(spread / ref)
    lo = r * math.sqrt(dof / chi2.ppf(0.5 + level / 2, dof))
    hi = r * math.sqrt(dof / chi2.ppf(0.5 - level / 2, dof))
    return r, lo, hi


def gnss_summary(rows, draws, seed, wall, command):
    """The summary (markdown) of the method-G rows."""
    took = f", {wall / 60:.1f} min on 2 processes" if math.isfinite(wall) else ""
    lines = [f"# Sigma honesty, method G: {draws} draws, seed {seed}{took}", "",
             f"    {command}", "",
             "ratio = spread / median(sigma) with its [95 % interval] from the chi-square law of the "
             "sample variance. Spread: RMS of estimate - truth (`RMS`) or the standard deviation of "
             "the estimates (`std`, ddof = 1). `reported`: the sigma the fit reports now; `before`: "
             "the one it reported before (two-step: s^2 over 3 components per axis residual, "
             "residuals independent; direct: the unscaled Gauss-Newton information); `iid 2 dof`: "
             "2 components per axis residual, residuals independent.", ""]
    variants = list(dict.fromkeys(r["variant"] for r in rows))
    for v in variants:
        sub = [r for r in rows if r["variant"] == v]
        rho = np.array([r["rho_lag1"] for r in sub if r["parameter"] == sub[0]["parameter"]])
        head = f"sigma method: {sub[0]['sigma_method']}"
        if np.isfinite(rho).all():
            head += f"; lag-1 (10 s) autocorrelation of the axis residuals: median {np.median(rho):.2f}"
        first = [r for r in sub if r["parameter"] == sub[0]["parameter"]]
        k = sum(1 for r in sub if r["draw"] == sub[0]["draw"])
        d2 = np.array([r["mahalanobis"] for r in first])
        head += (f"; Mahalanobis distance over its expectation {k}: mean {np.mean(d2) / k:.2f}, "
                 f"median {np.median(d2) / chi2.ppf(0.5, k):.2f} (over the chi-square median)")
        d_iid = np.array([r["mahalanobis_iid_2dof"] for r in first])
        if np.isfinite(d_iid).all():
            head += (f"; the same with iid 2 dof: mean {np.mean(d_iid) / k:.2f}, "
                     f"median {np.median(d_iid) / chi2.ppf(0.5, k):.2f}")
        lines += [f"## {v}", "", head, "",
                  "| parameter | unit | RMS error | bias / std | median sigma | RMS / sigma, reported "
                  "| std / sigma, reported | RMS / sigma, before | RMS / sigma, iid 2 dof |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for n, pr, e, f in _by_parameter(sub):
            cells = []
            for k, about in (("sigma", True), ("sigma", False), ("sigma_before", True), ("sigma_iid_2dof", True)):
                s = np.array([r[k] for r in pr])
                if np.isfinite(s).all():
                    r_, lo, hi = ratio_interval(e, s, about_truth=about)
                    cells.append(f"{r_:.2f} [{lo:.2f}, {hi:.2f}]")
                else:
                    cells.append("")
            lines.append(_error_cells(n, e, f) + f"{np.median([r['sigma'] for r in pr]) / f:.4g} | "
                         + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def gnss(a):
    t0 = time.perf_counter()
    tasks = [(i, a.seed, tuple(a.variants), a.max_nfev) for i in range(a.draws)]
    rows = _draws(gnss_draw, tasks, a.workers, t0)
    command = ("python benchmarks/sigma_honesty.py --method gnss " +
               f"--draws {a.draws} --seed {a.seed} --variants {' '.join(a.variants)} --max-nfev {a.max_nfev}"
               + (f" --out {a.out}" if a.out else ""))
    write(rows, a.out, gnss_summary(rows, a.draws, a.seed, time.perf_counter() - t0, command))


def from_rows(a):
    """The summary again from committed rows (no fits); the method from the columns."""
    rows = pd.read_parquet(a.from_rows).to_dict("records")
    draws = len({r["draw"] for r in rows})
    command = f"python benchmarks/sigma_honesty.py --from-rows {a.from_rows}"
    if "variant" in rows[0]:
        print(gnss_summary(rows, draws, a.seed, math.nan, command))
    else:
        seed = min(r["noise_seed"] - r["draw"] for r in rows)
        print(solar_summary(rows, draws, seed, math.nan, command))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--method", choices=("solar", "gnss"), default="solar")
    ap.add_argument("--draws", type=int, default=20)
    ap.add_argument("--seed", type=int, default=500)
    ap.add_argument("--variants", nargs="+", choices=GNSS_VARIANTS, default=list(GNSS_VARIANTS),
                    help="method G only")
    ap.add_argument("--start", choices=("truth", "search"), default="truth",
                    help="method S only: polish from the truth, or the full reconstruction")
    ap.add_argument("--workers", type=int, default=2, help="processes (at most 2)")
    ap.add_argument("--max-nfev", type=int, default=40, help="method G only: polish evaluations")
    ap.add_argument("--out", help="directory for rows.parquet and summary.md")
    ap.add_argument("--from-rows", help="print the summary of a rows.parquet, no fits")
    a = ap.parse_args()
    if a.from_rows:
        from_rows(a)
    else:
        (gnss if a.method == "gnss" else solar)(a)


if __name__ == "__main__":
    main()
