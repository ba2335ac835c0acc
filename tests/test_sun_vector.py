"""The Sun-vector start of method S (``[de] start = "sun-vector"``).

Truths: the simulator's own attitude (``workbench.simulation.simulate``, the
true attitude history and noisy currents) for the Sun directions the currents
give; linear algebra for the rank test; the default DE search of the same
case for the number of model evaluations.
"""

import dataclasses
import math
import threading
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from workbench.cli import format_result
from workbench.core.errors import InputError
from workbench.core.frames import attitude_matrix
from workbench.core.sun_vector import lit_rank_ok, sun_line_family, tangent_whitening
from workbench.fit.noise_floor import ACCEPT_P
from workbench.fit.search import final_estimate, start_minima
from workbench.fit.statistics import LEVEL_3SIGMA, region_level
from workbench.fit.sun_vector_start import fit_sun_series, rate_starts, sun_vector_series
from workbench.io.case import Parameter, load_case
from workbench.methods import solar
from workbench.methods.solar import (
    BOOTSTRAP_DRAWS,
    HALF_ARC_RATIO,
    SEARCH_PATHS,
    build_problem,
    covariance_distance,
    reconstruct_solar,
    solar_minimum,
    sun_line_rotations,
    sun_vector_comparison,
)
from workbench.simulation import random_truth, simulate

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "data" / "aist-like" / "case.toml"

#: The normalised errors of estimates within their stated uncertainty have an
#: RMS of 1; over 2 x ~40 components its sampling spread is about +-0.11
#: (1 sigma), so 0.7..1.4 is a ~3 sigma band.
RMS_BAND = (0.7, 1.4)


def normalised_errors(case, seed):
    """Whitened errors (2 n,) of the Sun-vector series on simulated currents of ``case``."""
    sim = simulate(case, seed=seed, noise_sigma=0.01)
    problem = build_problem(case, sim.telemetry())
    series = sun_vector_series(problem)
    # the simulator's true attitude at the sample times (which fall on its grid)
    k = np.rint(problem.samples.t[series.index] / case.step_s).astype(int)
    assert np.allclose(sim.t_grid[k], problem.samples.t[series.index])
    sun_true = np.einsum("nij,nj->ni", attitude_matrix(sim.q[k]), problem.samples.sun_O[series.index])
    e = np.einsum("nij,nj->ni", series.whiten, sun_true - series.sun_B)
    return e.ravel(), series


def test_sun_vector_is_within_its_uncertainty_without_albedo():
    case = load_case(SAMPLE).replace(albedo="none")
    e, series = normalised_errors(case, seed=11)
    assert series.n >= 20
    rms = float(np.sqrt(np.mean(e ** 2)))
    assert RMS_BAND[0] < rms < RMS_BAND[1], rms


def test_sun_vector_is_within_its_uncertainty_with_albedo_corrected():
    # the sample case's Lambertian albedo with A = 0.102: its current on the
    # lit panels is corrected by iteration, A estimated from the unlit ones
    case = load_case(SAMPLE)
    e, series = normalised_errors(case, seed=12)
    assert series.n >= 20
    rms = float(np.sqrt(np.mean(e ** 2)))
    assert RMS_BAND[0] < rms < RMS_BAND[1], rms
    # the unlit panels' albedo current moves A from the start guess (mid-box,
    # 0.5) towards the truth, 0.102 (measured over seeds 10..17: 0.065..0.106;
    # the average over the turn about the Sun line biases it low)
    assert abs(series.albedo - 0.102) < 0.1


def test_coplanar_lit_normals_fail_the_rank_test():
    n = np.array([[1, 0, 0], [0, 1, 0], [-1, 0, 0], [0.6, 0.8, 0], [0, 0, 1]], dtype=float)
    lit = np.array([[1, 1, 1, 1, 0],       # all in the z = 0 plane
                    [1, 1, 0, 0, 1],       # three orthogonal normals
                    [1, 0, 0, 0, 1]], dtype=bool)   # two only
    assert lit_rank_ok(n, lit).tolist() == [False, True, False]


def test_sun_line_family_keeps_the_sun_direction_and_whitening_inverts_the_covariance():
    rng = np.random.default_rng(3)
    sB = rng.normal(size=(4, 3))
    sB /= np.linalg.norm(sB, axis=1, keepdims=True)
    sO = rng.normal(size=(4, 3))
    sO /= np.linalg.norm(sO, axis=1, keepdims=True)
    A = sun_line_family(sB, sO, np.radians([0.0, 90.0, 200.0]))
    assert np.allclose(np.einsum("amij,mj->ami", A, sO), sB[None], atol=1e-12)
    assert np.allclose(A @ np.swapaxes(A, -1, -2), np.eye(3), atol=1e-12)
    # a tangent covariance: W C W^T is the identity
    P = np.eye(3) - sB[:, :, None] * sB[:, None, :]
    C = P @ np.diag([1e-4, 4e-4, 9e-4]) @ P
    W = tangent_whitening(sB, C)
    assert np.allclose(W @ C @ np.swapaxes(W, -1, -2), np.eye(2), atol=1e-9)


def small_search(case, **changes):
    """``case`` with a short DE (the path is under test, not the search) and
    lambda, mu, A and p fixed at the truth (shorter polishes)."""
    params = dict(case.parameters)
    for n in ("A", "lambda", "mu", "p"):
        params[n] = Parameter(n, value=case.truth[n])
    return case.replace(parameters=params, **changes,
                        de=dataclasses.replace(case.de, start="sun-vector", population=10, max_generations=3,
                                               min_generations=0, restarts=1))


def test_panels_on_two_faces_fall_back_to_de_and_say_so():
    # four panels on two faces: no sample has three non-coplanar lit normals
    case = load_case(SAMPLE)
    case = small_search(case, panels=np.array([[1.0, 0, 0], [1.0, 0, 0], [0, 1.0, 0], [0, 1.0, 0]]),
                        panel_columns=["I1", "I2", "I3", "I4"], imax_a=np.full(4, 0.95), duration_s=600.0,
                        noise_sigma_a=np.full(4, 0.01))
    sim = simulate(case, seed=5)
    result = reconstruct_solar(case, telemetry=sim.telemetry())
    assert result.search_path == SEARCH_PATHS["no-sun"]
    assert result.search_path.startswith("differential evolution: fewer than three non-coplanar")
    assert result.generations > 0
    assert result.to_json()["search_path"] == result.search_path
    assert result.message.endswith(f"search path: {result.search_path}")


def test_a_start_that_misses_the_noise_floor_falls_back_to_de_and_says_so():
    # currents simulated with 0.01 A noise but declared 0.001 A: no fit can
    # reach the floor (reduced chi-square about 100), so DE must run after the start
    case = load_case(SAMPLE)
    case = small_search(case, duration_s=600.0, noise_sigma_a=np.full(6, 0.001))
    # a psi box short of the full turn: no scan about the Sun line (one polish per path)
    case.parameters["psi"] = Parameter("psi", bounds=(0.0, np.radians(350.0)))
    sim = simulate(case, seed=6, noise_sigma=0.01)
    seen = []
    result = reconstruct_solar(case, telemetry=sim.telemetry(), on_generation=seen.append)
    assert not result.floor_reached
    assert result.search_path == "sun-vector, then differential evolution"
    assert result.generations > 0
    # the progress names each stage, and DE's generations say they are the fallback
    stages = [p.stage for p in seen]
    first_de = stages.index("de")
    assert stages[0].startswith("dynamics fitted to") and "sun-vector scan" in stages[:first_de]
    assert all(p.fallback for p in seen[first_de:] if p.stage == "de")
    assert not any(p.fallback for p in seen[:first_de])
    assert sum(p.stage == "de" for p in seen) == result.generations
    assert f"search path: {result.search_path}" in format_result(result)


@pytest.mark.parametrize("width_deg_s", [0.03, 0.05, 0.07, 0.1, 0.13, 0.17])
def test_rate_boxes_of_a_fraction_of_the_grid_step_give_starts_inside_them(width_deg_s):
    # truth: the box itself. Boxes about the truth of 0.4-2 of the kinematic
    # grid's step (10 deg over the first window, about 0.08 deg/s here): a
    # grid of whole steps from the lower bound once ran past the upper one,
    # and the least-squares start there was refused
    case = load_case(SAMPLE).replace(duration_s=600.0)
    series = sun_vector_series(build_problem(case, simulate(case, seed=3, noise_sigma=0.01).telemetry()))
    w = np.array([case.truth[n] for n in ("wx", "wy", "wz")])
    half = np.radians(width_deg_s) / 2
    box = SimpleNamespace(free=["wx", "wy", "wz"], lower=w - half, upper=w + half, fixed={})
    omegas, _ = rate_starts(series, box)
    assert len(omegas) >= 1 and np.all((omegas >= box.lower - 1e-12) & (omegas <= box.upper + 1e-12))


def test_bad_start_is_refused_naming_the_key():
    text = SAMPLE.read_text().replace("seed = 1\n", 'seed = 1\nstart = "sunvector"\n')
    with pytest.raises(InputError) as e:
        load_case(text, base_dir=SAMPLE.parent)
    assert "[de].start" in str(e.value) and "sun-vector" in str(e.value)


@pytest.mark.slow
def test_sample_case_reaches_the_floor_with_few_evaluations_from_the_sun_vector():
    # truth: the DE search alone of the same case (it reaches the floor too)
    case = load_case(SAMPLE)
    sv = reconstruct_solar(case)
    de = reconstruct_solar(case.replace(de=dataclasses.replace(case.de, start="de")))
    print(f"evaluations: sun-vector {sv.evaluations}, de {de.evaluations}")
    assert sv.search_path == "sun-vector" and sv.generations == 0
    assert de.search_path == "differential evolution"
    assert sv.floor_reached and de.floor_reached
    assert 5 * sv.evaluations <= de.evaluations
    # the same minimum: within 3 sigma of each other in every parameter
    for n in de.names:
        assert abs(sv.values[n] - de.values[n]) < 3 * de.sigma[n], n
    # what the Result tab shows: the currents' Sun directions scatter about the
    # fitted one within their own uncertainty (the angle of a 2-D error has
    # E[angle^2] = trace C), and the fit's direction at the samples is its
    # direction on the model grid at the same times
    c = sun_vector_comparison(sv)
    assert len(c.t) >= 20
    rms = float(np.sqrt(np.mean((c.angle_deg / c.sigma_deg) ** 2)))
    assert RMS_BAND[0] < rms < RMS_BAND[1], rms
    k = np.rint(c.t / case.step_s).astype(int)
    assert np.allclose(c.t_grid[k], c.t)
    np.testing.assert_allclose(c.model_grid[k], c.model, atol=1e-9)


@pytest.mark.slow
def test_a_narrow_valley_is_flagged_and_the_arc_continuation_reaches_the_truth_within_bootstrap_sigmas():
    # truth: the simulator's motion of truth 39 of the seed-2026 recovery study (a
    # 1.55 deg/s tumbler, about 6,300 deg of rotation over the 68-minute arc). The
    # Sun-vector start, polished, ends in a narrow valley beside the truth's whose
    # chi-square alone passes (p = 0.043) but whose residuals are not white; the
    # fit must flag it and follow the true valley from a short arc instead
    rng = np.random.default_rng(2026)
    for _ in range(40):
        truth = random_truth(rng)
    case = load_case(SAMPLE).replace(truth=truth)
    sim = simulate(case, seed=2026 + 39, noise_sigma=0.01)
    problem = build_problem(case, sim.telemetry())
    cancel = threading.Event()
    x, _ = fit_sun_series(problem, problem.sun_series(), cancel)
    scan = start_minima(problem, x, 0.0, 0, None, cancel, solar_minimum, lambda v: sun_line_rotations(problem, v),
                        "the Sun line", "start", "scan", until_floor=True)
    beside = final_estimate(problem, scan, cancel, solar_minimum, "polish", on="raw").final
    assert beside.chi2_p > ACCEPT_P and beside.whiteness_p < ACCEPT_P and not beside.at_floor
    result = reconstruct_solar(case, telemetry=sim.telemetry())
    assert result.search_path == SEARCH_PATHS["continuation"] and result.floor_reached
    # the true valley is as narrow: its linearised sigmas are thousands of times smaller
    # than its error (e^T C^-1 e = 2.6e9), which a new noise draw shows; the spread of
    # BOOTSTRAP_DRAWS refits replaces them, and the simulator's truth lies inside its
    # 3-sigma region (Hotelling's T^2 level for a covariance of that many draws;
    # measured 9.2 against 41.3)
    check = result.sigma_check
    assert check["half_arc_ratio"] > HALF_ARC_RATIO and check["bootstrap_p"] < ACCEPT_P
    assert "the linearised sigmas do NOT describe this fit" in result.message
    assert check["bootstrap_draws"] == BOOTSTRAP_DRAWS and not result.sigmas_described
    n = len(result.names)
    assert covariance_distance(result, truth) <= region_level(LEVEL_3SIGMA, n, BOOTSTRAP_DRAWS)


def test_sigmas_of_a_regular_motion_pass_the_sigma_check():
    # truth: the sample case (0.31 deg/s) is a regular motion: the first half of its arc
    # gives sigmas some times larger than the whole arc's (11 measured, through the
    # correlations of the angles with the rates and inertia), not the thousands of a
    # chaotic tumble, and no bootstrap is needed
    result = reconstruct_solar(load_case(SAMPLE))
    assert 2.0 < result.sigma_check["half_arc_ratio"] < HALF_ARC_RATIO
    assert np.isnan(result.sigma_check["bootstrap_p"]) and result.sigmas_described
    doc = result.to_json()
    assert doc["sigma_check"]["sigmas_described"] is True


def test_the_sigma_check_splits_the_samples_span_of_a_windowed_arc_and_the_bootstrap_replaces_its_sigmas(
        monkeypatch):
    # a window that starts late leaves the arc's first half without a sample (the check
    # took no rows there and failed); it splits the samples' own span instead. Here that
    # first half lies mostly in eclipse, so the ratio is large and the bootstrap runs.
    # The t0 attitude is carried back over 2100 s without data: the first draw rejects
    # the linearised sigmas and the bootstrap replaces them (12 refits here, 1 s each,
    # instead of BOOTSTRAP_DRAWS)
    monkeypatch.setattr(solar, "BOOTSTRAP_DRAWS", 12)
    case = load_case(SAMPLE).replace(window_s=(2100.0, 4080.0))
    result = reconstruct_solar(case)
    check = result.sigma_check
    assert check["half_arc_ratio"] > 1.0
    assert np.isfinite(check["bootstrap_p"])
    assert check["bootstrap_p"] < ACCEPT_P and check["bootstrap_draws"] == 12 and not result.sigmas_described
    assert "the sigmas reported are the spread of 12 such refits" in result.message
    # replaced: the carried-back attitude's sigmas are degrees, the linearised ones
    # (some hundred times smaller, docs/validation.md) would not be
    assert all(math.degrees(result.sigma[n]) > 0.05 for n in ("psi", "alpha", "phi"))
