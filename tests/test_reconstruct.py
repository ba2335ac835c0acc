"""Reconstruction (method S) end to end on the synthetic sample case, and the
pieces that make it trustworthy. The truth is the case's [truth] table, from
which data/aist-like/telemetry.csv was simulated with 0.01 A noise."""

import json
import math
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
from helpers import short_sample_case

from workbench.core.frames import attitude_matrix, quaternion_from_euler, rotate
from workbench.fit.noise_floor import ACCEPT_P
from workbench.fit.polish import polish
from workbench.fit.statistics import covariance
from workbench.io.case import load_case
from workbench.io.telemetry import Telemetry
from workbench.methods import build_problem, reconstruct, recovery_errors, sun_line_rotations
from workbench.simulation import simulate

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "data" / "aist-like" / "case.toml"
TRUTH = json.loads((SAMPLE.parent / "truth.json").read_text())


@pytest.fixture(scope="module")
def case():
    return load_case(SAMPLE)


@pytest.fixture(scope="module")
def fit(case):
    return reconstruct(case)


@pytest.fixture(scope="module")
def de_fit(case):
    """A small DE search alone (``[de] start = "de"``): a history and several minima."""
    small = case.replace()
    small.de.start, small.de.population, small.de.max_generations, small.de.restarts = "de", 20, 15, 1
    return reconstruct(small)


def test_sample_case_truth_is_recovered(case, fit):
    # recovery tolerances: rates 0.005 deg/s, attitude at t0 1 deg,
    # lambda and mu 0.02, every estimated parameter within 3 of its own sigma
    err = recovery_errors(fit, case.truth, np.array(TRUTH["q0"]))
    assert err["rate_deg_s"] < 0.005
    assert err["attitude_deg"] < 1.0
    assert err["lambda"] < 0.02 and err["mu"] < 0.02
    for n in fit.names:
        assert abs(fit.values[n] - case.truth[n]) < 3 * fit.sigma[n], n
    # sigma_fit is close to the simulated noise (414 samples: +-7 % at 2 sigma)
    assert 0.0085 < fit.sigma_fit < 0.0115
    assert fit.floor_reached and fit.floor_p >= ACCEPT_P


def test_result_json_has_the_documented_fields(fit, de_fit):
    doc = fit.to_json()
    for key in ("parameters", "euler_deg", "q0", "omega0_deg_s", "omega_norm_deg_s", "J",
                "n_points", "sigma_fit", "sigma_rel", "generations", "evaluations", "wall_s",
                "history"):
        assert key in doc
    assert doc["parameters"]["wx"]["unit"] == "rad/s" and "sigma" in doc["parameters"]["wx"]
    assert doc["parameters"]["k_a"] == {"value": 0.0, "unit": "1/kg", "fixed": True}
    assert doc["sigma_rel"] == pytest.approx(doc["sigma_fit"] / 0.95)
    assert doc["omega_norm_deg_s"] == pytest.approx(np.linalg.norm(doc["omega0_deg_s"]))
    assert doc["search_path"] == "sun-vector" and doc["generations"] == 0 == len(doc["history"])
    json.dumps(doc, allow_nan=False)      # strictly valid JSON
    de = de_fit.to_json()
    g = [h[0] for h in de["history"]]
    assert g == sorted(g) and len(g) == de["generations"] == 15
    # the runner-up minimum is reported with its J (docs/design.md, section 8)
    assert de["minima"] and de["minima"][0]["J"] > de["J"]


def test_albedo_none_gives_worse_fit_and_biased_angles(case, fit):
    # The data contain albedo (A = 0.102). Dropping the term is a nested model
    # with A fixed at 0, so J must rise by about (A / sigma_A)^2 noise variances
    # (likelihood-ratio test; sigma_A is about 0.012 here, so ~70): demand more
    # than 25 (5 sigma). The angles absorb part of the missing albedo: the
    # attitude error grows (published: ~12 deg 3-sigma in noise-free Monte Carlo).
    no_alb = reconstruct(case.replace(albedo="none"))
    assert (no_alb.J - fit.J) / 0.01 ** 2 > 25.0
    e_none = recovery_errors(no_alb, case.truth, np.array(TRUTH["q0"]))
    e_alb = recovery_errors(fit, case.truth, np.array(TRUTH["q0"]))
    assert e_none["attitude_deg"] > e_alb["attitude_deg"]


def test_reported_sigmas_match_the_spread_over_noise_draws(case):
    # Truth: the scatter of estimates over independent noise draws. Each draw
    # is polished from the truth (the local estimator whose covariance is
    # reported). With honest covariances C the Mahalanobis distance
    # e^T C^-1 e of each draw is chi-square with 10 dof, so the sum over 12
    # draws is chi-square with 120 dof: mean 120, and [76, 173] holds it with
    # 99.9 % probability. (benchmarks/sigma_honesty.py measures it per parameter over
    # 500 draws, and over full fits with --start search.)
    d2 = []
    for seed in range(12):
        sim = simulate(case, seed=100 + seed, noise_sigma=0.01)
        tel = Telemetry(t_s=sim.t_s, currents=sim.currents, columns=sim.columns, epoch=sim.epoch,
                        source="draw")
        pr = build_problem(case, tel)
        x0 = pr.pmap.vector(case.truth)
        x, jac, res = polish(pr, x0, on="raw", max_nfev=40)
        cov, _ = covariance(jac, res, pr.pmap.n_free)
        e = x - x0
        for j, n in enumerate(pr.pmap.free):
            if n in ("psi", "phi"):
                e[j] = (e[j] + math.pi) % (2 * math.pi) - math.pi
        d2.append(float(e @ np.linalg.solve(cov, e)))
    print(f"sum of Mahalanobis distances over 12 draws: {sum(d2):.1f} (chi-square 120 dof)")
    assert 76.0 < sum(d2) < 173.0, d2


def test_sun_line_rotation_keeps_the_sun_in_body_axes(case):
    # the Sun-line near-ambiguity (docs/design.md, section 8): turning the body
    # about the Sun line leaves the Sun direction in body axes, hence every direct current, unchanged
    pr = build_problem(case)
    x = pr.pmap.vector(case.truth)
    cands = sun_line_rotations(pr, x)
    assert len(cands) == 12
    sun_B = []
    for c in cands:
        v = pr.pmap.values(c)
        q = quaternion_from_euler(v["psi"], v["alpha"], v["phi"])
        sun_B.append(rotate(attitude_matrix(q), pr.arc.sun_O[0]))
    np.testing.assert_allclose(sun_B, np.broadcast_to(sun_B[0], (12, 3)), atol=1e-12)


def test_cancel_returns_the_best_so_far(case):
    cancel = threading.Event()
    seen = []

    def on_gen(p):
        seen.append(p.generation)
        if p.generation == 5:
            cancel.set()

    de = case.replace()
    de.de.start = "de"
    res = reconstruct(de, on_generation=on_gen, cancel=cancel)
    assert res.cancelled and res.generations == 5
    assert np.isfinite(res.J) and "cancelled" in res.message


@pytest.mark.parametrize("start", ["sun-vector", "de"])
def test_fit_is_bit_for_bit_repeatable(case, start):
    small = case.replace()
    small.de.start = start
    small.de.population = 20
    small.de.max_generations = 15
    small.de.restarts = 1
    a = reconstruct(small).to_json()
    b = reconstruct(small).to_json()
    for d in (a, b):
        d.pop("wall_s")
    assert a == b


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "workbench", *map(str, args)],
                          capture_output=True, text=True, timeout=600)


GOOD = SAMPLE.parent / "telemetry.csv"


def bad_telemetry(kind):
    lines = GOOD.read_text().splitlines()
    if kind == "unsorted":
        lines[5], lines[6] = lines[6], lines[5]
    elif kind == "duplicate":
        lines[6] = lines[5]
    elif kind == "text":
        cells = lines[8].split(",")
        cells[3] = "n/a?"
        lines[8] = ",".join(cells)
    elif kind == "missing":
        lines = [",".join(r.split(",")[:-1]) for r in lines]
    elif kind == "empty":
        lines = []
    elif kind == "all-nan":
        lines = [lines[0]] + [",".join(r.split(",")[:2] + [""] + r.split(",")[3:]) for r in lines[1:]]
    elif kind == "negative":
        cells = lines[9].split(",")
        cells[4] = "-0.7"
        lines[9] = ",".join(cells)
    return "\n".join(lines) + ("\n" if lines else "")


@pytest.mark.parametrize("kind, needles", [
    ("unsorted", ["row 7"]), ("duplicate", ["row 7"]), ("text", ["row 9", "I3"]),
    ("missing", ["I6"]), ("empty", ["empty"]), ("all-nan", ["I2"]), ("negative", ["row 10", "I4"]),
])
def test_bad_telemetry_exits_2_with_one_line(tmp_path, kind, needles):
    p = tmp_path / "bad.csv"
    p.write_text(bad_telemetry(kind))
    r = run_cli("reconstruct", SAMPLE, "--telemetry", p, "--out", tmp_path / "r.json", "--quiet")
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr
    assert "bad.csv" in lines[0]
    for n in needles:
        assert n in lines[0], lines[0]
    assert not (tmp_path / "r.json").exists()


def test_cli_reconstruct_writes_result_and_offline_report(tmp_path):
    # a deliberately short fit: the point is the command's outputs
    p = short_sample_case(tmp_path, population=20, max_generations=10)
    r = run_cli("reconstruct", p, "--out", tmp_path / "r.json", "--report", tmp_path / "r.html",
                "--quiet")
    # ten generations do not reach the noise floor: exit status 3, the outputs still written
    assert r.returncode == 3, r.stderr
    for name in ("wx", "psi", "lambda", "p", "k_a", "Euler angles", "|w| at t0", "sigma_fit"):
        assert name in r.stdout
    doc = json.loads((tmp_path / "r.json").read_text())
    assert doc["generations"] == 10 and doc["case"]["de"]["population"] == 20
    assert doc["noise_floor_reached"] is False
    html = (tmp_path / "r.html").read_text()
    # self-contained: Bokeh inlined, nothing fetched from a server
    assert "Bokeh" in html and "<script src=\"http" not in html and "cdn.bokeh" not in html


@pytest.mark.slow
@pytest.mark.parametrize("i", [0, 1, 2])
def test_random_truths_in_the_published_box_reach_the_noise_floor(case, i):
    # a small seeded version of benchmarks/recovery_study.py (which runs 10 or
    # 100): truths drawn in the published search box, |w| up to 3.5 deg/s,
    # 60 s sampling. The global minimum must be found (noise floor reached)
    # and the estimate must agree with the truth within its own sigmas.
    from workbench.simulation import random_truth
    rng = np.random.default_rng(7)
    truth = [random_truth(rng) for _ in range(i + 1)][i]
    c = case.replace(truth=truth)
    sim = simulate(c, seed=7 + i, noise_sigma=0.01)
    tel = Telemetry(t_s=sim.t_s, currents=sim.currents, columns=sim.columns, epoch=sim.epoch,
                    source=f"truth {i}")
    res = reconstruct(c, telemetry=tel)
    assert res.floor_reached and res.floor_p >= ACCEPT_P
    err = recovery_errors(res, truth, sim.q[0])
    assert err["attitude_deg"] < 2.0
    for n in res.names:
        if n not in ("psi", "phi"):
            assert abs(res.values[n] - truth[n]) < 3.5 * res.sigma[n], n


def test_covariance_matches_linear_least_squares_and_flags_blind_parameters():
    # truth: for a linear model y = J x + e the covariance of the least-squares
    # estimate is s^2 (J^T J)^-1 exactly (Gauss-Markov)
    rng = np.random.default_rng(4)
    jac = rng.normal(size=(50, 3))
    res = rng.normal(size=50)
    cov, corr = covariance(jac, res, 3)
    want = (res @ res / 47) * np.linalg.inv(jac.T @ jac)
    np.testing.assert_allclose(cov, want, rtol=1e-10)
    np.testing.assert_allclose(np.diag(corr), 1.0)
    # a parameter the data do not touch is undetermined: infinite sigma
    jac[:, 1] = 0.0
    cov, _ = covariance(jac, res, 3)
    assert np.isinf(cov[1, 1]) and np.all(np.isfinite(np.delete(np.diag(cov), 1)))


def test_parameters_the_model_does_not_use_are_fixed(case):
    pr = build_problem(case.replace(albedo="none"))
    assert pr.case.parameters["A"].fixed and pr.case.parameters["A"].value == 0.0
    assert "A" not in pr.pmap.free and len(pr.pmap.free) == 9
    # the caller's case is untouched
    assert not case.parameters["A"].fixed


def test_unwritable_output_exits_2(tmp_path):
    r = run_cli("simulate", SAMPLE, "--out", "/dev/null/sub")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "--out /dev/null/sub: " in r.stderr
