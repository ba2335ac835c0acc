"""Monte Carlo campaigns (workbench.campaign): draws, engine, Parquet, resume, report.

A seeded 8-run campaign on a 12-minute arc with a small DE (6 free
parameters, population 24, at most 20 generations, one DE run) runs once on a local Dask cluster of two
workers; the report's numbers are checked against a direct computation from
the Parquet rows (numpy on the file read back by pyarrow), and a campaign
killed mid-way (SIGKILL of the whole process group) and resumed must give
the same rows, none lost and none duplicated.
"""

import dataclasses
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from helpers import free_port, load_app_module, shrunk_study_case_text
from scipy import stats

from workbench import campaign
from workbench.campaign import (
    ERROR_COLUMNS,
    GNSS_VARIANTS,
    SOLAR_VARIANTS,
    Study,
    Variant,
    comparison,
    draw_initial_state,
    read_results,
    register_study,
    run_campaign,
    summarise,
)
from workbench.cli import main
from workbench.core.errors import InputError
from workbench.core.frames import euler_from_quaternion, quaternion_about_axis, quaternion_multiply
from workbench.io.case import load_case
from workbench.simulation import simulate_gnss
from workbench.viz.figures import campaign_report, histogram_counts

ROOT = Path(__file__).resolve().parent.parent
STUDY_CASE = ROOT / "data" / "aist-like" / "montecarlo.toml"
RUNS = 8
# columns that differ between two executions of the same run
VOLATILE = {"worker", "wall_s", "sim_wall_s"}


def small_case_text():
    """The study case on a 12-minute arc, 6 free parameters, a small DE."""
    return shrunk_study_case_text(720, population=24, patience=8, max_generations=20, min_generations=5)


@pytest.fixture(scope="module")
def small_case_path(tmp_path_factory):
    p = tmp_path_factory.mktemp("mc") / "small.toml"
    p.write_text(small_case_text())
    return p


@pytest.fixture(scope="module")
def client():
    from distributed import Client, LocalCluster
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                           dashboard_address=":0", env={"NUMBA_NUM_THREADS": "1"})
    c = Client(cluster)
    yield c
    c.close()
    cluster.close()


@pytest.fixture(scope="module")
def seeded(small_case_path, client, tmp_path_factory):
    """The uninterrupted seeded campaign of 8 runs."""
    out = tmp_path_factory.mktemp("mc") / "seeded.parquet"
    seen = []
    df = run_campaign(load_case(small_case_path), RUNS, out, client=client, progress=False,
                      on_progress=seen.append)
    return {"out": out, "df": df, "progress": seen}


# --------------------------------------------------------------------------
# the draw


def test_initial_states_uniform_in_the_ball_and_reproducible():
    # truth: for a uniform distribution in the ball of radius R,
    # P(|w| <= r) = (r / R)^3 (so (|w|/R)^3 is uniform on [0, 1]) and each
    # component has variance R^2 / 5; psi, phi uniform on [0, 2 pi), alpha on [0, pi)
    n = 3000
    s = [draw_initial_state(5, k, max_rate_deg_s=1.0) for k in range(n)]
    w = np.degrees([[d["wx"], d["wy"], d["wz"]] for d in s])
    r = np.linalg.norm(w, axis=1)
    assert r.max() <= 1.0
    assert stats.kstest(r ** 3, "uniform").pvalue > 1e-3
    # component variance R^2/5 = 0.2; its sampling sigma is about 0.2 * sqrt(0.75 / n)
    assert np.var(w, axis=0) == pytest.approx([0.2] * 3, abs=0.015)
    for name, hi in (("psi", 2 * math.pi), ("alpha", math.pi), ("phi", 2 * math.pi)):
        x = np.array([d[name] for d in s])
        assert x.min() >= 0 and x.max() < hi
        assert stats.kstest(x / hi, "uniform").pvalue > 1e-3, name
    # run k depends on (seed, k) only, whatever order or subset is drawn
    assert draw_initial_state(5, 17) == s[17]
    assert draw_initial_state(6, 17) != s[17]
    # method G draws up to 3 deg/s
    g = np.degrees([[d["wx"], d["wy"], d["wz"]] for d in
                    (draw_initial_state(5, k, max_rate_deg_s=3.0) for k in range(500))])
    assert np.linalg.norm(g, axis=1).max() <= 3.0 and np.linalg.norm(g, axis=1).max() > 2.5


# --------------------------------------------------------------------------
# the seeded campaign


def test_seeded_campaign_rows(seeded):
    df, meta = read_results(seeded["out"])
    assert len(df) == 2 * RUNS
    assert sorted(set(zip(df.run, df.variant, strict=True))) == sorted(
        (k, v) for k in range(RUNS) for v in ("albedo", "no-albedo"))
    assert meta["seed"] == 1 and meta["method"] == "solar" and meta["noise_sigma_a"] == 0.0
    # the rows hold the drawn states (truth columns from the draw itself)
    for k in range(RUNS):
        st = draw_initial_state(meta["seed"], k)
        row = df[df.run == k].iloc[0]
        assert row.wx_true_deg_s == pytest.approx(math.degrees(st["wx"]), rel=1e-12)
        assert row.alpha_true_deg == pytest.approx(math.degrees(st["alpha"]), rel=1e-12)
        assert row.w_norm_deg_s <= 1.0
    # both workers took runs; the progress callback saw every run once
    assert df.worker.nunique() == 2
    assert [p.done for p in seeded["progress"]] == list(range(1, RUNS + 1))
    # noise-free data fitted with the simulation's own model: wherever the
    # search found the global minimum (noise floor reached), the attitude is
    # recovered to far better than a degree (truth: the simulated attitude)
    good = df[(df.variant == "albedo") & df.floor_reached]  # floor: 1e-4 A (EXACT_FLOOR_A)
    assert len(good) >= 1
    assert good.att_t0_deg.max() < 0.1
    assert good.chi2.max() < 1e-3
    # without albedo the fit cannot match the data exactly: J > 0 at every run
    # (truth: the albedo term of the simulation, A = 0.102, is nonzero)
    nalb = df[df.variant == "no-albedo"].set_index("run").J
    alb = df[df.variant == "albedo"].set_index("run").J
    assert (nalb[good.run] > 100 * alb[good.run]).all()


def test_report_numbers_match_the_parquet_rows(seeded, tmp_path):
    out_dir = tmp_path / "rep"
    assert main(["report", str(seeded["out"]), "--out", str(out_dir)]) == 0
    # the truth: the rows as pyarrow reads them, reduced with numpy
    raw = pq.read_table(seeded["out"]).to_pandas()
    summary = pd.read_csv(out_dir / "summary.csv")
    for variant in ("albedo", "no-albedo"):
        d = raw[raw.variant == variant]
        for col, _, _ in ERROR_COLUMNS:
            x = d[col].to_numpy(float)
            r = summary[(summary.variant == variant) & (summary.quantity == col)].iloc[0]
            assert r.n == len(x) == RUNS
            assert r.M == pytest.approx(x.sum() / len(x), rel=1e-9, abs=1e-15)
            s = math.sqrt(((x - x.mean()) ** 2).sum() / (len(x) - 1))
            assert r.sigma == pytest.approx(s, rel=1e-9, abs=1e-15)
            assert r.three_sigma == pytest.approx(3 * s, rel=1e-9, abs=1e-15)
    comp = pd.read_csv(out_dir / "comparison.csv").set_index("variant")
    d = raw[raw.variant == "no-albedo"]
    assert comp.loc["no-albedo", "attitude_3sigma_deg"] == pytest.approx(
        3 * max(d[c].std(ddof=1) for c in ("psi_err_deg", "alpha_err_deg", "phi_err_deg")), rel=1e-9)
    assert comp.loc["no-albedo", "rate_3sigma_deg_s"] == pytest.approx(
        3 * max(d[c].std(ddof=1) for c in ("wx_err_deg_s", "wy_err_deg_s", "wz_err_deg_s")), rel=1e-9)
    # and over the fits that reached their noise floor (the ones an analyst keeps)
    good = d[d.floor_reached]
    assert comp.loc["no-albedo, floor reached", "n"] == len(good) >= 2
    assert comp.loc["no-albedo, floor reached", "attitude_3sigma_deg"] == pytest.approx(
        3 * max(good[c].std(ddof=1) for c in ("psi_err_deg", "alpha_err_deg", "phi_err_deg")), rel=1e-9)
    assert comp.loc["no-albedo, floor reached", "published_attitude_3sigma_deg"] == 12.0
    # the published values stand next to ours (docs/design.md, section 1)
    assert comp.loc["no-albedo", "published_attitude_3sigma_deg"] == 12.0
    assert comp.loc["no-albedo", "published_rate_3sigma_deg_s"] == 0.075
    # figures: real PNGs, and an HTML report that loads nothing from the network
    for v in ("albedo", "no-albedo"):
        assert (out_dir / f"histograms_{v}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    html = (out_dir / "report.html").read_text()
    assert "<script src=\"http" not in html and "cdn.bokeh.org" not in html
    assert "Bokeh" in html and "no-albedo" in html


def test_histogram_counts_are_probabilities():
    x = np.array([0.0, 1.0, 1.0, 2.0, np.nan])
    edges, prob, M, s = histogram_counts(x, bins=2)
    assert prob.sum() == pytest.approx(1.0)
    assert M == pytest.approx(1.0) and s == pytest.approx(math.sqrt(2 / 3))


# --------------------------------------------------------------------------
# resume


def _rows(df):
    df = df.drop(columns=[c for c in VOLATILE if c in df]).sort_values(["run", "variant"])
    return df.reset_index(drop=True)


def test_killed_campaign_resumes_without_loss_or_duplicates(seeded, small_case_path, client, tmp_path):
    out = tmp_path / "killed.parquet"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    cmd = [sys.executable, "-m", "workbench", "montecarlo", str(small_case_path), "--runs", str(RUNS),
           "--workers", "1", "--out", str(out), "--quiet", "--dashboard", ":0"]
    # its own process group: SIGKILL takes the workers down too, like a crash
    proc = subprocess.Popen(cmd, env=env, cwd=tmp_path, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    k_rows = 2      # one finished run
    deadline = time.monotonic() + 180
    try:
        while True:
            n = 0
            if out.exists():
                n = len(read_results(out)[0])
            if n >= k_rows:
                break
            assert proc.poll() is None, "the campaign ended before it could be killed"
            assert time.monotonic() < deadline, "no rows after 180 s"
            time.sleep(0.2)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(30)
    before, _ = read_results(out)           # never half-written
    assert k_rows <= len(before) < 2 * RUNS
    # rerun: only the missing runs are computed, the result equals the
    # uninterrupted campaign row for row
    seen = []
    after = run_campaign(load_case(small_case_path), RUNS, out, client=client, progress=False,
                         on_progress=seen.append)
    assert len(seen) == RUNS - before.run.nunique()
    final, _ = read_results(out)
    assert len(final) == 2 * RUNS
    assert not final.duplicated(["run", "variant"]).any()
    a, b = _rows(final), _rows(seeded["df"])
    pd.testing.assert_frame_equal(a, b, check_exact=False, rtol=1e-9, atol=1e-12)
    assert len(after) == len(final)
    # a finished campaign reruns as a no-op
    again = run_campaign(load_case(small_case_path), RUNS, out, client=client, progress=False)
    assert len(again) == 2 * RUNS


def test_resume_refuses_other_settings(seeded, small_case_path, client):
    with pytest.raises(InputError, match="seed"):
        run_campaign(load_case(small_case_path), RUNS, seeded["out"], seed=2, client=client,
                     progress=False)
    # rows of one variant must come from one search: the file's runs used DE alone
    case = load_case(small_case_path)
    sv = case.replace(de=dataclasses.replace(case.de, start="sun-vector"))
    with pytest.raises(InputError, match=r"\[de\]\.start = 'de'"):
        run_campaign(sv, RUNS, seeded["out"], client=client, progress=False)


def test_a_file_without_its_search_start_counts_as_made_by_de_alone(tmp_path, client):
    # truth: the committed DE-only study, made before [de].start was recorded;
    # the study case as committed starts from the Sun vector, so a resume must
    # be refused before any run (a copy: nothing may touch the committed rows)
    out = tmp_path / "mc-solar.parquet"
    shutil.copy(ROOT / "benchmarks" / "results" / "mc-solar-400" / "mc-solar.parquet", out)
    before = out.read_bytes()
    case = load_case(ROOT / "data" / "aist-like" / "montecarlo.toml")
    assert case.de.start == "sun-vector"
    with pytest.raises(InputError, match=r"\[de\]\.start = 'de'"):
        run_campaign(case, 400, out, client=client, progress=False)
    assert out.read_bytes() == before


def test_a_method_s_file_judged_by_the_chi_square_alone_is_not_resumed(tmp_path, client):
    # truth: a file as the workbench wrote it before the whiteness test joined the
    # noise-floor verdict (the committed Sun-vector study without its noise_floor_test
    # record, which files of that time lack); its rows and new ones would be judged by
    # two tests
    out = tmp_path / "mc-solar.parquet"
    table = pq.read_table(ROOT / "benchmarks" / "results" / "mc-solar-400-sun-vector" / "mc-solar.parquet")
    md = dict(table.schema.metadata)
    meta = json.loads(md[b"workbench.campaign"])
    assert meta.pop("noise_floor_test") == "chi-square and residual whiteness"
    md[b"workbench.campaign"] = json.dumps(meta).encode()
    pq.write_table(table.replace_schema_metadata(md), out)
    before = out.read_bytes()
    case = load_case(ROOT / "data" / "aist-like" / "montecarlo.toml")
    with pytest.raises(InputError, match="noise-floor test 'chi-square'"):
        run_campaign(case, 400, out, client=client, progress=False)
    assert out.read_bytes() == before


def test_method_g_campaigns_resume_whatever_their_search_start(tmp_path, client):
    # method G does not read [de].start: a file recorded with start "de" (the
    # committed published-way study) resumes under today's default as a no-op
    out = tmp_path / "published-gnss.parquet"
    shutil.copy(ROOT / "benchmarks" / "results" / "published-way" / "published-gnss.parquet", out)
    old, meta = read_results(out)
    assert meta["case"]["de"]["start"] == "de"
    case = load_case(ROOT / "data" / "gnss-demo" / "montecarlo.toml")
    assert case.de.start == "sun-vector"
    again = run_campaign(case, int(old.run.nunique()), out, variants=meta["variants"], client=client,
                         progress=False)
    assert len(again) == len(old)


# --------------------------------------------------------------------------
# the method registry (method G plugs in here)


def _fake_run(case, state, variants, *, run, seed, noise_sigma):
    # a stand-in study: the "errors" are a known function of the drawn state
    return [dict(run=run, variant=v.name, method=case.method, seed=seed,
                 **{c: state["wx"] * (i + 1) for i, (c, _, _) in enumerate(ERROR_COLUMNS)})
            for v in variants]


def test_a_registered_study_runs_on_the_engine(small_case_path, client, tmp_path):
    import cloudpickle
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    case = load_case(small_case_path).replace(method="gnss")
    saved = campaign.STUDIES.pop("gnss", None)
    try:
        register_study(Study(method="gnss", run=_fake_run, default_variants=("axis",),
                             variants={"axis": Variant("axis", "test", lambda c: c)},
                             max_rate_deg_s=3.0, duration_s=1500.0))
        df = run_campaign(case, 5, tmp_path / "g.parquet", client=client, progress=False)
        meta = read_results(tmp_path / "g.parquet")[1]
        assert meta["duration_s"] == 1500.0 and meta["max_rate_deg_s"] == 3.0
        want = [draw_initial_state(1, k, 3.0)["wx"] for k in range(5)]
        assert df.sort_values("run").psi_err_deg.tolist() == pytest.approx(want)
        assert comparison(df, "gnss").n.tolist() == [5]
    finally:
        campaign.STUDIES.pop("gnss", None)
        if saved is not None:
            campaign.STUDIES["gnss"] = saved
        cloudpickle.unregister_pickle_by_value(sys.modules[__name__])


def test_the_study_fits_by_the_sun_vector_first_and_its_row_says_so(tmp_path):
    # the study case as committed (start = "sun-vector") on a 12-minute arc:
    # noise-free currents fitted with the simulation's own model are recovered
    # to the integrator's accuracy (truth: the simulated attitude; the 400-run
    # study's median is 2e-5 deg) without the DE search
    from workbench.campaign.solar_study import run_solar

    p = tmp_path / "sv.toml"
    p.write_text(shrunk_study_case_text(720, population=24, patience=8, max_generations=20, min_generations=5,
                                        start="sun-vector"))
    row, = run_solar(load_case(p), draw_initial_state(1, 0), [SOLAR_VARIANTS["albedo"]], run=0, seed=1)
    assert row["search_path"] == "sun-vector" and row["generations"] == 0
    assert row["floor_reached"] and row["att_t0_deg"] < 0.01


@pytest.mark.parametrize("name, fixed", [("published", ()), ("published-polish", ()),
                                         ("published-fixed", ("lambda", "mu", "p")),
                                         ("published-collapse", ())])
def test_published_way_variants_set_the_published_search(name, fixed):
    case = load_case(STUDY_CASE)
    fit = SOLAR_VARIANTS[name].fit_case(case)
    assert fit.albedo == "none" and fit.de.strategy == "published" and fit.de.start == "de"
    assert fit.de.polish == (name == "published-polish")
    assert fit.de.stop_rule == ("collapse" if name == "published-collapse" else "stall")
    assert {n for n, q in fit.parameters.items() if q.fixed} == {n for n, q in case.parameters.items()
                                                                 if q.fixed} | set(fixed)
    for n in fixed:     # fixed at the study's truth, the value the data are simulated with
        assert fit.parameters[n].value == pytest.approx(case.truth[n])


def test_summarise_ignores_nan_rows():
    df = pd.DataFrame({"run": [0, 1, 2], "variant": ["a"] * 3, "psi_err_deg": [1.0, np.nan, 3.0]})
    s = summarise(df).set_index("quantity")
    assert s.loc["psi_err_deg", "n"] == 2 and s.loc["psi_err_deg", "M"] == 2.0


# --------------------------------------------------------------------------
# bad input: one line, exit status 2


@pytest.mark.parametrize("args, words", [
    (["--runs", "3", "--variants", "sideways"], "unknown variant 'sideways'"),
    (["--runs", "0"], "--runs"),
    (["--runs", "2", "--noise", "-1"], "--noise"),
])
def test_montecarlo_bad_arguments(small_case_path, tmp_path, capsys, args, words):
    code = main(["montecarlo", str(small_case_path), "--out", str(tmp_path / "x.parquet"), *args])
    err = capsys.readouterr().err
    assert code == 2 and words in err and len(err.strip().splitlines()) == 1


def test_method_without_a_study_is_an_input_error(small_case_path, tmp_path, capsys):
    text = small_case_path.read_text().replace('method = "solar"', 'method = "gnss"')
    p = tmp_path / "g.toml"
    p.write_text(text)
    saved = campaign.STUDIES.pop("gnss", None)
    try:
        code = main(["montecarlo", str(p), "--runs", "2", "--out", str(tmp_path / "g.parquet")])
    finally:
        if saved is not None:
            campaign.STUDIES["gnss"] = saved
    err = capsys.readouterr().err
    assert code == 2 and "no Monte Carlo study for method 'gnss'" in err


def test_free_tumbler_case_has_no_study_and_nothing_is_written(tmp_path, capsys):
    out = tmp_path / "b.parquet"
    code = main(["montecarlo", str(ROOT / "data" / "birds-uguisu" / "case.toml"), "--runs", "2",
                 "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert "key [case].frame" in err and "case.toml" in err
    assert not out.exists()


def test_report_of_a_foreign_file(tmp_path, capsys):
    p = tmp_path / "other.parquet"
    pd.DataFrame({"a": [1, 2]}).to_parquet(p)
    assert main(["report", str(p)]) == 2
    assert "not a workbench campaign file" in capsys.readouterr().err
    (tmp_path / "junk.parquet").write_text("not parquet")
    assert main(["report", str(tmp_path / "junk.parquet")]) == 2
    assert "not a readable Parquet file" in capsys.readouterr().err


# --------------------------------------------------------------------------
# the app's Campaign tab (same library call)


def _load_app():
    return load_app_module("recon_app_campaign_test")


def test_app_campaign_tab_fills_histograms(client, small_case_path):
    recon = _load_app()
    app = recon.ReconApp()
    tab = app.campaign
    # the sample case loaded; its inertia and magnetic parameters fixed (6 free) to keep this short
    app.session.case = load_case(small_case_path)
    assert "Campaign" in app.tabs._names
    # no variant ticked: a message, the session goes on
    tab.w_variants.value = []
    tab.w_start.clicks += 1
    assert tab.message.visible and "variants: tick at least one model variant" in tab.message.object
    tab.session.client = client
    tab.w_variants.value = ["albedo", "no-albedo"]
    tab.w_runs.value = 2
    tab.w_start.clicks += 1
    assert tab.session.wait(600)
    tab.refresh()
    assert not app.alert.visible and not tab.message.visible, tab.message.object
    assert "2 of 2 runs done" in tab.status.object and "Finished" in tab.status.object
    assert len(tab.plots.objects) == 2                       # one histogram grid per variant
    assert "no-albedo" in tab.table.object and "published" in tab.table.object
    df, meta = read_results(tab.session.out)                  # the library's file
    assert len(df) == 4 and meta["duration_s"] == 720.0       # the case's arc (quick look: <= 900 s)
    assert not tab.w_download.disabled and not tab.w_start.disabled
    assert tab._download().read()[:4] == b"PAR1"


def test_unreachable_scheduler_is_an_input_error(small_case_path, tmp_path):
    port = free_port()                   # a port nobody listens on
    with pytest.raises(InputError, match="cannot connect to the Dask scheduler"):
        run_campaign(load_case(small_case_path), 1, tmp_path / "x.parquet",
                     scheduler=f"tcp://127.0.0.1:{port}", connect_timeout="2s", progress=False)


# --------------------------------------------------------------------------
# method G: the published study of the second paper

GNSS_STUDY_CASE = ROOT / "data" / "gnss-demo" / "montecarlo.toml"
GNSS_RUNS = 4


def small_gnss_case_text():
    """The method-G study case with a small DE (6 free parameters, population
    24, at most 30 generations, one DE run). The arc is the study's 1500 s
    (the Study fixes it)."""
    text = GNSS_STUDY_CASE.read_text()
    for old, new in (("population = 140", "population = 24"),
                     ("patience = 30", "patience = 8"),
                     ("max_generations = 2000", "max_generations = 30\nmin_generations = 5\nrestarts = 1")):
        assert old in text
        text = text.replace(old, new)
    return text


@pytest.fixture(scope="module")
def gnss_seeded(client, tmp_path_factory):
    d = tmp_path_factory.mktemp("mcg")
    p = d / "small_gnss.toml"
    p.write_text(small_gnss_case_text())
    out = d / "gnss.parquet"
    df = run_campaign(load_case(p), GNSS_RUNS, out, client=client, progress=False)
    return {"case_path": p, "out": out, "df": df}


def test_axis_perturbation_has_the_published_law():
    # truth: the construction of perturb_axes (a rotation about an axis
    # normal to a, angle theta ~ N(0, 5 deg)): the angle between eta and a is
    # |theta|, so P(angle <= 15 deg) = P(|Z| <= 3) = 0.9973 (the published
    # "3 sigma = 15 deg"), the deflection direction is uniform about a, and
    # E|eta - a|^2 = 2 (1 - exp(-sigma^2 / 2)) (normal characteristic function)
    rng = np.random.default_rng(3)
    n = 20000
    a = rng.normal(size=(n, 3))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    sigma = math.radians(campaign.AXIS_ERROR_3SIGMA_DEG / 3)
    eta, theta = campaign.perturb_axes(a, sigma, rng)
    assert np.allclose(np.linalg.norm(eta, axis=1), 1.0, atol=1e-12)
    ang = np.arccos(np.clip(np.sum(eta * a, axis=1), -1, 1))
    assert np.allclose(ang, np.abs(theta), atol=1e-7)
    # binomial sigma of the fraction: sqrt(0.0027 * 0.9973 / n) = 3.7e-4
    assert np.mean(ang <= math.radians(15.0)) == pytest.approx(0.9973, abs=0.0015)
    assert stats.kstest(theta / sigma, "norm").pvalue > 1e-3
    rms = campaign.axis_noise_rms(sigma)
    assert np.mean(np.sum((eta - a) ** 2, axis=1)) == pytest.approx(rms ** 2, rel=0.03)
    # direction of the deflection about a: uniform azimuth in a's normal plane
    ref = np.where(np.abs(a[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
    u = np.cross(a, ref)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(a, u)
    d = eta - np.sum(eta * a, axis=1, keepdims=True) * a
    az = np.mod(np.arctan2(np.sum(d * v, axis=1), np.sum(d * u, axis=1)), 2 * math.pi)
    assert stats.kstest(az / (2 * math.pi), "uniform").pvalue > 1e-3


def test_gnss_errors_score_the_exact_twin_as_the_truth():
    # truth: the symmetry of the dynamics (docs/design.md, section 3) with the antenna
    # and the centre of pressure on +Y: the motion turned 180 deg about Y_c with
    # wx, wz reversed is itself a solution with the same antenna-axis history
    # (simulated independently here, then compared)
    from types import SimpleNamespace

    case = load_case(GNSS_STUDY_CASE).replace(duration_s=600.0)
    st = draw_initial_state(1, 3, max_rate_deg_s=3.0)
    truth = dict(case.truth, **{n: st[n] for n in ("wx", "wy", "wz", "psi", "alpha", "phi")})
    sim = simulate_gnss(case.replace(truth=truth), seed=0)
    qt = quaternion_multiply(sim.q[0], quaternion_about_axis([0, 1, 0], math.pi))
    psi, alpha, phi = (float(x) for x in euler_from_quaternion(qt))
    twin = dict(truth, wx=-truth["wx"], wz=-truth["wz"], psi=psi, alpha=alpha, phi=phi)
    sim_t = simulate_gnss(case.replace(truth=twin), seed=0)
    assert np.degrees(np.max(np.arccos(np.clip(np.sum(sim.axis_O * sim_t.axis_O, 1), -1, 1)))) < 1e-4
    fake = SimpleNamespace(euler=(psi, alpha, phi), omega_B=sim_t.omega_B, t=sim_t.t_grid, q=sim_t.q,
                           values={})
    row = campaign.gnss_errors(fake, sim, case.antenna_axis, case.center_of_pressure_m, case.torques)
    assert row["twin"] == 1.0
    assert row["att_t0_deg"] < 1e-6 and row["att_arc_max_deg"] < 1e-4
    assert max(abs(row[c]) for c in campaign.RATE_ERRORS) < 1e-8
    # the truth itself scores as the truth; with the antenna off the axes no twin is sought
    same = SimpleNamespace(euler=tuple(float(x) for x in euler_from_quaternion(sim.q[0])),
                           omega_B=sim.omega_B, t=sim.t_grid, q=sim.q, values={})
    assert campaign.gnss_errors(same, sim, case.antenna_axis)["twin"] == 0.0
    off = campaign.gnss_errors(fake, sim, [0.6, 0.8, 0.0])
    assert off["twin"] == 0.0 and off["att_t0_deg"] == pytest.approx(180.0, abs=1e-4)


def test_seeded_gnss_campaign(gnss_seeded, client, tmp_path):
    df, meta = read_results(gnss_seeded["out"])
    assert meta["method"] == "gnss" and meta["duration_s"] == 1500.0
    assert sorted(set(zip(df.run, df.variant, strict=True))) == sorted(
        (k, v) for k in range(GNSS_RUNS) for v in ("axis-noise", "cone", "lsq"))
    for col, _, _ in ERROR_COLUMNS:      # the method-S columns, so `workbench report` works
        assert np.isfinite(df[col]).all(), col
    # the published draw: |w| <= 3 deg/s (the study's bound), the rows hold it
    for k in range(GNSS_RUNS):
        st = draw_initial_state(meta["seed"], k, max_rate_deg_s=3.0)
        row = df[df.run == k].iloc[0]
        assert row.wz_true_deg_s == pytest.approx(math.degrees(st["wz"]), rel=1e-12)
    assert (df.w_norm_deg_s <= 3.0).all()
    # axis-noise: the series the fit saw has the drawn error law: the RMS angle
    # over all epochs is sigma = 5 deg (truth: perturb_axes' law; 4 x 151 draws,
    # sampling sigma of the RMS about 5 / sqrt(2 * 604) = 0.14 deg)
    an = df[df.variant == "axis-noise"]
    rms = math.sqrt(np.mean(an.axis_meas_rms_deg ** 2))
    assert rms == pytest.approx(5.0, abs=0.6)
    # the log variants: the simulated log gives an axis estimate at most epochs
    # (about 16 satellites tracked per epoch, as measured in tests/test_gnss.py)
    for v in ("cone", "lsq"):
        d = df[df.variant == v]
        assert (d.axis_valid_fraction > 0.9).all() and (d.n_tracked_mean > 5).all()
    # the fit itself: even this small DE (30 generations) recovers the
    # attitude to within 20 deg where it reached its noise floor (truth: the
    # simulated motion, or its exact twin)
    good = df[df.floor_reached]
    assert len(good) >= 1
    assert good.att_t0_deg.median() < 20.0
    # the report works unchanged and puts the published sigmas (x3) beside ours
    rep = campaign_report(gnss_seeded["out"], tmp_path / "rep")
    comp = rep["comparison"].set_index("variant")
    assert comp.loc["axis-noise", "published_attitude_3sigma_deg"] == 15.0
    assert comp.loc["axis-noise", "published_rate_3sigma_deg_s"] == pytest.approx(0.36)
    assert comp.loc["lsq", "attitude_3sigma_deg"] == pytest.approx(
        3 * max(df[df.variant == "lsq"][c].std(ddof=1) for c in campaign.ANGLE_ERRORS), rel=1e-9)
    # a run is reproducible from (seed, run) alone: run 1 again, on its own
    case = campaign.study_case(load_case(gnss_seeded["case_path"]))
    again = client.submit(campaign.run_one, case, 1, meta["seed"], ["axis-noise"], 0.0,
                          campaign.study_for(case), pure=False).result()
    row = df[(df.run == 1) & (df.variant == "axis-noise")].iloc[0]
    for c in ("att_t0_deg", "psi_err_deg", "wx_err_deg_s", "J", "axis_meas_rms_deg"):
        assert again[0][c] == pytest.approx(row[c], rel=1e-9, abs=1e-12), c


def test_gnss_campaign_refuses_a_current_noise(tmp_path, capsys):
    code = main(["montecarlo", str(GNSS_STUDY_CASE), "--runs", "2", "--noise", "0.01",
                 "--out", str(tmp_path / "g.parquet")])
    err = capsys.readouterr().err
    assert code == 2 and "--noise" in err and len(err.strip().splitlines()) == 1


def test_app_campaign_tab_offers_the_variants_of_the_loaded_method():
    # method S case: the albedo variants; the GNSS demo case: the method-G ones
    recon = _load_app()
    app = recon.ReconApp()
    tab = app.campaign
    assert list(tab.w_variants.options) == list(SOLAR_VARIANTS)
    app.w_case.value = "gnss-demo"
    assert not app.alert.visible, app.alert.object
    assert list(tab.w_variants.options) == list(GNSS_VARIANTS)
    assert tab.w_variants.value == ["axis-noise", "cone", "lsq"]
    assert "|w| <= 3 deg/s" in tab.intro.object
    app.w_case.value = "aist-like"
    assert list(tab.w_variants.options) == list(SOLAR_VARIANTS)
    assert tab.w_variants.value == ["albedo", "no-albedo"]


# --------------------------------------------------------------------------
# method S+G: the currents alone, the log alone and both, on the same draws

JOINT_CASE = ROOT / "data" / "joint-demo" / "case.toml"
JOINT_RUNS = 2


def test_the_joint_cramer_rao_bound_is_never_above_either_data_set_alone():
    # truth: the Fisher informations of independent data add, I = I_S + I_G, so
    # (I_S + I_G)^-1 <= I_S^-1 and <= I_G^-1 in every diagonal entry (Kay 1993,
    # sec. 3.7); and a parameter the log cannot see (the albedo A) has no bound of its own
    from workbench.methods.joint import build_joint_problem, cramer_rao_bounds

    case = load_case(JOINT_CASE)
    pr = build_joint_problem(case)
    x = pr.pmap.vector(case.truth)
    pr.weigh_axes(x)
    b = cramer_rao_bounds(pr, x)
    assert b["gnss"]["A"] == math.inf and math.isfinite(b["solar+gnss"]["A"])
    for n in pr.pmap.free:
        assert b["solar+gnss"][n] <= min(b["solar"][n], b["gnss"][n]) * (1 + 1e-9), n
    # the sample's point: 17 lit samples leave the attitude of the currents alone weak
    assert math.degrees(max(b["solar"][n] for n in ("psi", "alpha", "phi"))) > 10.0
    assert math.degrees(max(b["solar+gnss"][n] for n in ("psi", "alpha", "phi"))) < 5.0


@pytest.fixture(scope="module")
def joint_seeded(client, tmp_path_factory):
    """The method-S+G study of the sample case, two runs, a small DE (population 24,
    at most 40 generations, one DE run)."""
    text = JOINT_CASE.read_text()
    for old, new in (("population = 140", "population = 24"), ("patience = 30", "patience = 8"),
                     ("max_generations = 2000", "max_generations = 40\nrestarts = 1")):
        assert old in text
        text = text.replace(old, new)
    d = tmp_path_factory.mktemp("mcj")
    # the case's relative paths point into data/joint-demo
    shutil.copytree(JOINT_CASE.parent, d / "joint-demo")
    shutil.copytree(ROOT / "data" / "gnss", d / "gnss")
    p = d / "joint-demo" / "small.toml"
    p.write_text(text)
    out = d / "joint.parquet"
    df = run_campaign(load_case(p), JOINT_RUNS, out, client=client, progress=False)
    return {"out": out, "df": df, "case_path": p}


def test_joint_study_fits_each_draw_three_ways(joint_seeded, tmp_path):
    df, meta = read_results(joint_seeded["out"])
    assert meta["method"] == "solar+gnss" and meta["noise_sigma_a"] == 0.01      # the case's noise
    assert sorted(set(zip(df.run, df.variant, strict=True))) == sorted(
        (k, v) for k in range(JOINT_RUNS) for v in ("solar", "gnss", "solar+gnss"))
    for k in range(JOINT_RUNS):
        d = df[df.run == k]
        # the same draw for the three: the state of (seed, run), the same bound-carrying data
        st = draw_initial_state(meta["seed"], k, max_rate_deg_s=1.5)
        assert np.allclose(d.wx_true_deg_s, math.degrees(st["wx"]), rtol=1e-12)
        assert d.lit_fraction.nunique() == 1
        by = d.set_index("variant")
        # the informations add (the test above): the joint bound is the smallest
        assert by.loc["solar+gnss", "crb_att_deg"] <= min(by.loc["solar", "crb_att_deg"],
                                                         by.loc["gnss", "crb_att_deg"]) * (1 + 1e-9)
    for col, _, _ in ERROR_COLUMNS:
        assert np.isfinite(df[col]).all(), col
    # the currents never score the twin; the others say which they are nearer
    assert (df[df.variant == "solar"].twin == 0.0).all() and df.twin.isin([0.0, 1.0]).all()
    # the report: the bounds table is the rows' medians, and `workbench report` prints it
    rep = campaign_report(joint_seeded["out"], tmp_path / "rep")
    b = rep["bounds"].set_index("variant")
    for v in ("solar", "gnss", "solar+gnss"):
        d = df[df.variant == v]
        assert b.loc[v, "crb_att_median_deg"] == pytest.approx(d.crb_att_deg.median(), rel=1e-12)
        finite = np.isfinite(d.crb_att_deg)
        assert b.loc[v, "bound_finite"] == pytest.approx(np.mean(finite))
        if finite.any():
            assert b.loc[v, "within_bound"] == pytest.approx(
                np.mean(d.att_t0_deg[finite] <= 3 * d.crb_att_deg[finite]))
    assert (tmp_path / "rep" / "bounds.csv").is_file()
    assert "Cramer-Rao" in (tmp_path / "rep" / "report.html").read_text()
    assert "solar+gnss" in campaign.format_bounds(rep["bounds"])
