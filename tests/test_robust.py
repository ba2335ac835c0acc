"""Method S is robust to the shadow edge and to single bad samples.

The truth is the simulator run with known parameters: data made with
another Earth radius than the fit's (the equatorial 6378.137 km against the
model's 6371 km) or with a few currents spiked by +0.3 A. A correct fit must
still reach the noise floor, find the spikes and keep its estimate within
its sigmas. The fits are small: the sample case with a box of a few sigma
about the truth and a short DE run, which the polish finishes.
"""

import math
from datetime import timedelta

import numpy as np
import pytest

from workbench.core.constants import R_EARTH_EQ, R_EARTH_MEAN
from workbench.core.environment import SHADOW_RADIUS_BAND_M, illuminated_fraction, shadow_edge
from workbench.fit.outliers import OUTLIER_FALSE_ALARM, find_outliers
from workbench.io.case import load_case
from workbench.io.samples import sample_case
from workbench.methods import build_problem, reconstruct, recovery_errors
from workbench.methods.restore import restore_result
from workbench.simulation import box_about_truth, simulate

#: Half-width of the search box about the truth (SI): rates 0.05 deg/s,
#: angles 30 deg, inertia ratios 0.1, albedo 0.1, p 30 A s/kg; many sigma wide.
HALF_BOX = {"wx": math.radians(0.05), "wy": math.radians(0.05), "wz": math.radians(0.05),
            "psi": math.radians(30.0), "alpha": math.radians(30.0), "phi": math.radians(30.0),
            "A": 0.1, "lambda": 0.1, "mu": 0.1, "p": 30.0}

#: Shift of the sample case's start, s: then the 60 s sample at 23 min falls
#: inside the penumbra, where the two Earth radii give currents up to 0.3 A apart.
START_SHIFT_S = 33.0

#: An estimate agrees with the truth within this many of its sigmas.
N_SIGMA = 3.0


@pytest.fixture(scope="module")
def case():
    c = load_case(sample_case("aist-like"))
    c = box_about_truth(c.replace(start=c.start + timedelta(seconds=START_SHIFT_S)), HALF_BOX)
    c.de.population, c.de.max_generations, c.de.restarts, c.de.min_generations = 20, 40, 1, 0
    c.de.start = "de"       # the short DE run of benchmarks/robust_study.py
    return c


def fit(case, sim):
    res = reconstruct(case, telemetry=sim.telemetry())
    return res, recovery_errors(res, sim.truth, sim.q[0])


def assert_within_sigmas(res, truth):
    for n in res.names:
        assert abs(res.values[n] - truth[n]) < N_SIGMA * res.sigma[n], (n, res.values[n], truth[n], res.sigma[n])


# --------------------------------------------------------------------------
# the pieces


def test_shadow_edge_band_lasts_as_the_cylinder_geometry_says():
    # truth: a circular orbit in the plane of a distant Sun enters the
    # cylindrical shadow of radius R at orbit angle pi - asin(R / r), so
    # the band R +- b lasts (asin((R + b) / r) - asin((R - b) / r)) / n
    r = R_EARTH_MEAN + 600e3
    n = math.sqrt(3.986004418e14 / r ** 3)
    dt = 0.05
    t = np.arange(0.0, 2.0 * math.pi / n, dt)
    r_eci = r * np.column_stack([np.cos(n * t), np.sin(n * t), np.zeros_like(t)])
    sun = np.array([1.496e11, 0.0, 0.0])
    edge = shadow_edge(r_eci, sun, model="cylindrical")
    b = SHADOW_RADIUS_BAND_M
    want = (math.asin((R_EARTH_MEAN + b) / r) - math.asin((R_EARTH_MEAN - b) / r)) / n
    # two edges (entry and exit), each measured to one time step at either end
    assert edge.sum() * dt / 2 == pytest.approx(want, abs=2 * dt)
    print(f"edge band: {want:.1f} s per edge at 600 km, Sun in the orbit plane")


def test_penumbra_of_the_equatorial_earth_is_inside_the_band(case):
    # truth: the conical shadow of the equatorial sphere (illuminated_fraction,
    # Montenbruck & Gill eqs. 3.87-3.94), every second of the sample arc
    from workbench.core.arc import prepare_arc
    arc = prepare_arc(case, t=np.arange(0.0, 4081.0, 1.0))
    f_eq = illuminated_fraction(arc.r_eci, arc.sun_eci, radius_m=R_EARTH_EQ)
    differs = (f_eq != arc.illum) | ((arc.illum > 0) & (arc.illum < 1))
    edge = shadow_edge(arc.r_eci, arc.sun_eci)
    assert differs.any() and np.all(edge[differs])
    # and the band is two windows about the entry and the exit, not the
    # shadow: at this beta angle (56 deg) each edge is crossed obliquely, the
    # 20 s penumbra plus the band's +-30 km take about 70 s; under 2 minutes
    starts = np.flatnonzero(np.diff(edge.astype(int)) == 1)
    ends = np.flatnonzero(np.diff(edge.astype(int)) == -1)
    assert len(starts) == len(ends) == 2
    assert np.all(ends - starts < 120), ends - starts


def test_outlier_false_alarm_rate_is_the_stated_one():
    # truth: for n independent standard normal residuals the chance that any
    # passes the Bonferroni threshold is 1 - (1 - alpha / n)^n (about alpha);
    # 4000 draws of 420: expected 39.8, and [18, 62] holds the count with
    # probability > 0.999 (binomial, +-3.5 sd)
    rng = np.random.default_rng(20)
    n, draws = 420, 4000
    hits = sum(find_outliers(rng.normal(size=n)).excluded > 0 for _ in range(draws))
    p = 1.0 - (1.0 - OUTLIER_FALSE_ALARM / n) ** n
    assert 18 <= hits <= 62, (hits, p * draws)


def test_few_spikes_are_left_out_and_a_misfit_is_not():
    # truth: constructed residuals, three spikes of 30 sigma among Gaussian
    # noise; then 30 residuals of 6 sigma (a misfit, more than the 2 % cap)
    rng = np.random.default_rng(21)
    z = rng.normal(size=(70, 6))
    z[3, 1] = z[40, 2] = z[66, 5] = 30.0
    z[10, :] = np.nan                      # not tested
    out = find_outliers(z)
    assert sorted(map(tuple, np.argwhere(out.mask))) == [(3, 1), (40, 2), (66, 5)]
    assert out.tested == 414 and out.cap == 8
    z[20:25, :] = 6.0
    out = find_outliers(z)
    assert out.candidates == 33 and out.excluded == 0


def test_simulated_spikes_and_shadow_radius_change_only_their_samples(case):
    # truth: the same seed without the options (the spikes are drawn after the noise)
    plain = simulate(case, seed=5, noise_sigma=0.01)
    spiked = simulate(case, seed=5, noise_sigma=0.01, spikes=3, spike_a=0.3)
    d = spiked.currents - plain.currents
    cells = sorted(map(tuple, np.argwhere(np.abs(d) > 1e-9)))
    assert cells == sorted(spiked.spikes) and len(cells) == 3
    np.testing.assert_allclose(d[tuple(np.array(cells).T)], 0.3, atol=2e-6)
    assert [s["column"] for s in spiked.truth_json()["spikes"]] == [case.panel_columns[j] for _, j in spiked.spikes]
    eq = simulate(case, seed=5, noise_sigma=0.01, shadow_radius_m=R_EARTH_EQ)
    rows = np.flatnonzero(np.any(np.abs(eq.currents - plain.currents) > 1e-9, axis=1))
    assert rows.tolist() == [23]          # the one sample in the penumbra
    assert np.abs(eq.currents - plain.currents).max() > 0.25
    assert eq.truth_json()["shadow_radius_m"] == R_EARTH_EQ


# --------------------------------------------------------------------------
# fits


def test_another_shadow_radius_does_not_flag_a_correct_fit(case):
    sim = simulate(case, seed=1, noise_sigma=0.01, shadow_radius_m=R_EARTH_EQ)
    res, err = fit(case, sim)
    pr = res.problem
    # the penumbra sample is weighted out as a shadow-edge sample (not as an outlier)
    assert pr.edge[23] and res.outliers.excluded == 0
    assert res.floor_reached, res.message
    assert "at the shadow edge" in res.message
    assert err["attitude_deg"] < 2.0
    assert_within_sigmas(res, sim.truth)
    # the sample would have decided the verdict: the chi-square over every
    # sample at the same estimate is far above the floor
    everything = np.isfinite(pr.y_raw)
    assert pr.chi2(res.model_raw - pr.y_raw, everything) > 3.0
    doc = res.to_json()
    assert sim.t_s[23] in doc["shadow_edge"]["t_s"]
    assert doc["n_points"] == int(everything.sum()) - 6 * int(pr.edge.sum())


def test_spiked_samples_are_found_and_left_out(case):
    sim = simulate(case, seed=2, noise_sigma=0.01, spikes=3, spike_a=0.3)
    res, err = fit(case, sim)
    assert sorted(map(tuple, np.argwhere(res.outliers.mask))) == sorted(sim.spikes)
    assert res.floor_reached and res.chi2 < 1.5, res.message
    assert "3 outlying residuals" in res.message
    assert err["attitude_deg"] < 2.0
    assert_within_sigmas(res, sim.truth)
    rows = res.to_json()["outlier_test"]["excluded"]
    assert [(r["t_s"], r["column"]) for r in rows] == [
        (float(sim.t_s[i]), case.panel_columns[j]) for i, j in sorted(sim.spikes)]
    assert all(r["residual_a"] == pytest.approx(-0.3, abs=0.06) for r in rows)
    # a saved result shown again leaves the same residuals out (its JSON is the same)
    doc = res.to_json()
    back = restore_result(case, sim.telemetry(), doc)
    np.testing.assert_array_equal(back.problem.outliers, res.outliers.mask)
    assert back.to_json()["outlier_test"] == doc["outlier_test"]
    assert back.problem.n_raw == doc["n_points"]


@pytest.mark.slow
@pytest.mark.parametrize("seed", [11, 12, 13, 14])
def test_without_spikes_nothing_is_left_out(case, seed):
    # at a false-alarm probability of 0.01 per fit, four seeds
    sim = simulate(case, seed=seed, noise_sigma=0.01)
    res, err = fit(case, sim)
    assert res.outliers.excluded == 0 and res.outliers.candidates == 0
    assert res.floor_reached and err["attitude_deg"] < 2.0
    assert_within_sigmas(res, sim.truth)


def test_problem_weights_out_the_edge_samples_of_the_sample_case():
    # the bundled sample case: 60 s sampling, a shadow from minute 23.5 to 47.2
    pr = build_problem(load_case(sample_case("aist-like")))
    t_edge = pr.samples.t[pr.edge]
    assert len(t_edge) == 2
    assert abs(t_edge[0] - 23.5 * 60) < 120 and abs(t_edge[1] - 47.2 * 60) < 120
    assert pr.n_raw == int(np.isfinite(pr.y_raw).sum()) - 6 * 2
    assert pr.raw_residuals(pr.pmap.vector(pr.case.truth)[None, :]).shape[1] == pr.n_raw


@pytest.mark.slow
def test_cli_simulate_takes_the_shadow_radius_and_spikes(tmp_path):
    # three processes (each imports and compiles the workbench): the full tier
    import json
    import subprocess
    import sys
    case = tmp_path / "case.toml"
    case.write_text(sample_case("aist-like").read_text().replace("duration_s = 4080", "duration_s = 900"))

    def run(*args):
        return subprocess.run([sys.executable, "-m", "workbench", "simulate", case, "--out", tmp_path / "sim",
                               *map(str, args)], capture_output=True, text=True, timeout=600)

    r = run("--shadow-radius-km", "6378.137", "--spikes", "2", "--spike-size", "0.25")
    assert r.returncode == 0, r.stderr
    assert "2 spikes of 0.25 A" in r.stdout
    truth = json.loads((tmp_path / "sim" / "truth.json").read_text())
    assert truth["shadow_radius_m"] == pytest.approx(R_EARTH_EQ)
    assert len(truth["spikes"]) == 2 and all(s["added_a"] == 0.25 for s in truth["spikes"])
    for args, option in ((("--spikes", "-1"), "--spikes"), (("--shadow-radius-km", "637"), "--shadow-radius-km")):
        r = run(*args)
        err = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(err) == 1 and option in err[0], r.stderr
