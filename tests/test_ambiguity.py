"""The ambiguity report: a solution the data cannot tell apart from the best fit
is listed; one they can is not.

Truths: the symmetries are exact by the model's own equations (the
antenna-axis twin of method G, the dead-panel mirror of the free tumbler),
so the partner's J equals the best's to rounding; without the symmetry (an
antenna off the principal axes, a live panel on the mirror axis) the same
transformation changes the data the model predicts. The Sun-line family of
method S is near-exact without albedo and magnetic torque (only the
gravity-gradient torque separates its members over a short arc) and broken
by the albedo term; the threshold is the 95 % point of chi-square with one
degree of freedom (3.84, Numerical Recipes, 3rd ed., Table 15.6.1).
"""

import dataclasses
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from workbench.core.frames import quaternion_about_axis, quaternion_multiply
from workbench.fit.ambiguity import HEADLINE, ambiguity_report, delta_chi2_threshold
from workbench.fit.attitude import attitude_to_params, initial_quaternion
from workbench.fit.polish import polish
from workbench.io.case import load_case
from workbench.io.telemetry import GnssLog, Telemetry
from workbench.simulation import simulate

ROOT = Path(__file__).resolve().parents[1]
AIST = ROOT / "data" / "aist-like" / "case.toml"
GNSS_DEMO = ROOT / "data" / "gnss-demo" / "case.toml"
BIRDS = ROOT / "data" / "birds-uguisu" / "case.toml"

#: "equal to rounding": the partner's J relative to the best's
ROUNDING = 1e-9


def test_threshold_is_the_tabulated_chi_square_point():
    # Numerical Recipes, 3rd ed., Table 15.6.1: 3.84 (1 dof), 12.6 (6 dof) at 95 %
    assert delta_chi2_threshold() == pytest.approx(3.84, abs=0.005)
    assert delta_chi2_threshold(6) == pytest.approx(12.6, abs=0.05)


# --------------------------------------------------------------------------
# method G: the antenna-axis twin


def small_gnss_case(**changes):
    """The demo case on a 10-minute arc with a small seeded DE (a few seconds)."""
    case = load_case(GNSS_DEMO).replace(duration_s=600.0, **changes)
    case.de.population, case.de.max_generations, case.de.restarts = 30, 60, 1
    return case


def test_gnss_twin_of_the_truth_has_the_same_J():
    # the demo log at its own truth: the twin of axis_twin gives the same J
    # and the same antenna history, so the report lists it with Delta chi2 0
    from workbench.fit.search import Minimum
    from workbench.methods import axis_twin, build_gnss_problem
    from workbench.methods.gnss import gnss_ambiguities
    case = load_case(GNSS_DEMO)
    pr = build_gnss_problem(case)
    x = pr.pmap.vector(case.truth)
    sigma_axis = pr.expected_axis_error(x)
    xt = axis_twin(pr, x)
    twin = Minimum(x=xt, J=0.0, J_raw=0.0, chi2=0.0, q0=initial_quaternion(pr.pmap, xt), source="twin")
    rep = gnss_ambiguities(pr, x, [None, twin], sigma_axis)
    assert [p["source"] for p in rep["partners"]] == ["twin"]
    p = rep["partners"][0]
    J = float(pr.objective(x[None])[0])
    assert abs(p["J"] - J) <= ROUNDING * J and abs(p["delta_chi2"]) < 1e-6
    assert p["agree"]["antenna_axis_O_max_angle_deg"] < 1e-6


@pytest.mark.slow
def test_gnss_exact_twin_is_reported_with_the_same_J():
    from workbench.cli import format_result
    from workbench.methods import reconstruct
    from workbench.viz.figures import summary_html

    r = reconstruct(small_gnss_case())
    rep = r.to_json()["ambiguities"]
    assert rep["threshold_delta_chi2"] == pytest.approx(3.8415, abs=1e-4)
    twins = [p for p in rep["partners"] if "exact twin" in p["source"]]
    assert len(twins) == 1
    p = twins[0]
    # exact by the equations of motion: the same J, the same antenna history
    assert abs(p["J"] - r.J) <= ROUNDING * r.J
    assert abs(p["delta_chi2"]) < 1e-6
    assert p["agree"]["antenna_axis_O_max_angle_deg"] < 1e-6
    a, b = p["agree"]["omega_norm_deg_s"]
    assert a == pytest.approx(b, rel=1e-12)
    # what differs: 180 deg about the antenna axis (body +Y), wx and wz reversed
    assert p["differ"]["attitude_deg"] == pytest.approx(180.0, abs=1e-6)
    w = np.degrees(r.omega_B[0])
    np.testing.assert_allclose(p["differ"]["rate_difference_deg_s"], [-2 * w[0], 0.0, -2 * w[2]], atol=1e-9)
    # shown in the command line's table, the HTML report and the app's Result tab
    assert HEADLINE in format_result(r) and HEADLINE in summary_html(r)
    import panel as pn

    from workbench.app.result_tab import ResultTab
    tab = ResultTab(SimpleNamespace(result_json=str, history_csv=str, aem_text=str, case_toml=str))
    tab.show(r)
    assert any(HEADLINE in str(o.object) for o in tab.result_pane.select(pn.pane.HTML))
    # a saved result keeps its report; one written before the key existed still loads
    from workbench.methods.restore import restore_result
    doc = r.to_json()
    assert restore_result(r.case, r.problem.log, doc).ambiguities == rep
    del doc["ambiguities"]
    assert restore_result(r.case, r.problem.log, doc).ambiguities is None


def test_gnss_antenna_off_the_principal_axes_has_no_twin():
    # the same turn (180 deg about the antenna axis, the rates across it reversed)
    # is no symmetry when the antenna is not on a principal axis: its antenna
    # history differs and the data reject it
    from workbench.methods import build_gnss_problem
    from workbench.methods.gnss import gnss_candidate
    from workbench.simulation import simulate_gnss

    axis = np.array([0.6, 0.8, 0.0])
    case = small_gnss_case(antenna_axis=axis)
    sim = simulate_gnss(case, seed=1)
    log = GnssLog(t_s=sim.t_s, tracked=sim.tracked, epoch=sim.epoch, source="simulated")
    pr = build_gnss_problem(case, log)
    x = pr.pmap.vector(case.truth)
    sigma_axis = pr.expected_axis_error(x)      # the expected axis error the chi-square uses
    qt = quaternion_multiply(initial_quaternion(pr.pmap, x), quaternion_about_axis(axis, math.pi))
    xt = attitude_to_params(pr.pmap, x, qt)
    for n in ("wx", "wz"):
        xt[pr.pmap.free.index(n)] *= -1
    best, turned = gnss_candidate(pr, x, "truth", sigma_axis), gnss_candidate(pr, xt, "turned", sigma_axis)
    assert turned.chi2 - best.chi2 > 10 * delta_chi2_threshold()
    assert ambiguity_report(best, [turned])["partners"] == []


# --------------------------------------------------------------------------
# method S: the Sun-line family


def solar_fit_at_truth(duration_s, weak):
    """A short arc of the sample case simulated (seed 3, 0.01 A), the truth
    polished on the raw samples: (problem, x, residuals)."""
    from workbench.methods import build_problem
    case = load_case(AIST).replace(duration_s=duration_s)
    if weak:
        case = case.replace(albedo="none", torques=["gravity"])
    sim = simulate(case, seed=3, noise_sigma=0.01)
    tel = Telemetry(t_s=sim.t_s, currents=sim.currents, columns=sim.columns, epoch=sim.epoch, source="simulated")
    pr = build_problem(case, tel)
    x = polish(pr, pr.pmap.vector(case.truth), on="raw")[0]
    return pr, x, pr.raw_currents(x[None])[0] - pr.y_raw


@pytest.mark.slow
def test_solar_without_albedo_reports_the_sun_line_family():
    # sunlit 20-minute arc, no albedo, no magnetic torque: the attitude turned
    # 180 deg about the Sun line keeps the Sun in body axes, so every current;
    # only gravity gradient tells it apart, too little over 20 minutes
    from workbench.methods.solar import solar_ambiguities
    pr, x, r = solar_fit_at_truth(1200.0, weak=True)
    rep = solar_ambiguities(pr, x, [None], r)
    sun = [p for p in rep["partners"] if "180 deg about the Sun line" in p["source"]]
    assert len(sun) == 1
    p = sun[0]
    assert p["delta_chi2"] < rep["threshold_delta_chi2"]
    assert p["differ"]["attitude_deg"] > 150.0
    # what the family keeps: the Sun in body axes and |w| (tolerances: the
    # polish lets the gravity-gradient motion differ by about a degree, 1 %)
    assert p["agree"]["sun_B_max_angle_deg"] < 3.0
    a, b = p["agree"]["omega_norm_deg_s"]
    assert b == pytest.approx(a, rel=0.02)


def test_solar_with_albedo_and_magnetic_torque_tells_the_sun_line_partners_apart():
    # the sample case's model (Lambert albedo, magnetic torque) over 25 minutes:
    # the albedo currents depend on the Earth direction in body axes, which
    # the turn about the Sun line changes
    from workbench.methods.solar import solar_ambiguities, solar_candidate, sun_line_rotations
    pr, x, r = solar_fit_at_truth(1500.0, weak=False)
    rep = solar_ambiguities(pr, x, [None], r)
    assert rep["examined"] >= 1
    assert not [p for p in rep["partners"] if "Sun line" in p["source"]]
    # unpolished, the turned attitudes are rejected outright
    sigma = pr.effective_noise(r)
    best = solar_candidate(pr, x, "best", sigma)
    for c in sun_line_rotations(pr, x, step_deg=90.0)[1:]:
        assert solar_candidate(pr, c, "turned", sigma).chi2 - best.chi2 > 10 * rep["threshold_delta_chi2"]


# --------------------------------------------------------------------------
# the free tumbler: the dead-panel mirror


@pytest.fixture(scope="module")
def birds_problem():
    from workbench.methods.tumbler import build_tumbler_problem
    return build_tumbler_problem(load_case(BIRDS))


def random_state(problem, seed):
    rng = np.random.default_rng(seed)
    X = problem.lower + rng.random(len(problem.free)) * (problem.upper - problem.lower)
    return {n: float(v) for n, v in zip(problem.free, X, strict=True)}


def cost(problem, values):
    return float(problem.objective(np.array([[values[n] for n in problem.free]]))[0])


def test_birds_dead_panel_mirror_twin_fits_exactly_as_well(birds_problem):
    from workbench.methods.tumbler import mirror_ambiguities, mirror_axes, mirror_parameters
    session, pr = birds_problem
    live = session.normals_B[pr.valid.any(axis=0)]
    axes = mirror_axes(live)
    assert len(axes) == 1 and np.allclose(axes[0], [0, 1, 0])       # the +Y panel is dead
    for seed in (1, 2):
        v = random_state(pr, seed)
        twin = mirror_parameters(v, axes[0])
        # exact: the same robust cost to rounding
        assert abs(cost(pr, twin) - cost(pr, v)) <= ROUNDING * cost(pr, v)
        # the albedo term needs the mirrored nadir too: without it the twin is not exact
        assert abs(cost(pr, dict(twin, nadir_az=v["nadir_az"])) - cost(pr, v)) > 1e-3 * cost(pr, v)
        rep = mirror_ambiguities(pr, SimpleNamespace(values=v, rms_a=0.01), session.normals_B)
        assert len(rep["partners"]) == 1
        p = rep["partners"][0]
        assert abs(p["delta_chi2"]) < 1e-6
        assert p["agree"]["sun_B_panel_plane_max_angle_deg"] < 1e-6
        assert p["differ"]["rate_difference_deg_s"][1] == pytest.approx(0.0, abs=1e-9)


def test_birds_with_every_panel_live_has_no_mirror(birds_problem):
    # synthetic currents on all five panels (the +Y one too) from the model
    # itself: the reflection about Y changes the +Y current, and no mirror axis exists
    from workbench.methods.tumbler import ArcProblem, mirror_ambiguities, mirror_axes, mirror_parameters
    from workbench.methods.tumbler.model import attitude_from_sun_angles, nadir_direction, panel_bases
    session, pr = birds_problem
    settings = dataclasses.replace(pr.settings, power="none", offset=np.zeros(len(pr.columns)))
    v = random_state(pr, 3)
    P = {n: np.array([x]) for n, x in v.items()}
    P["isat"] = np.array([10.0])
    from workbench.methods.tumbler.model import tumbler_histories
    q, _ = tumbler_histories(pr.grid, np.array([[v["wx"], v["wy"], v["wz"]]]),
                             attitude_from_sun_angles(P["alpha"], P["phi"]), P["lambda"], P["mu"])
    k = np.rint(pr.t / pr.h).astype(int)
    basis = panel_bases(q[:, k], session.normals_B, P["A"], nadir_direction(P["nadir_theta"], P["nadir_az"]),
                        settings.altitude_m)[0]
    full = ArcProblem(t=pr.t, y=0.5 * basis, normals_B=session.normals_B, settings=settings,
                      offsets=np.zeros(len(pr.columns)), columns=pr.columns)
    assert mirror_axes(session.normals_B) == []
    assert mirror_ambiguities(full, SimpleNamespace(values=v, rms_a=0.01), session.normals_B) is None
    # the reflection a dead +Y panel would allow now costs: the +Y panel sees it
    twin = mirror_parameters(v, np.array([0.0, 1.0, 0.0]))
    assert cost(full, v) < 1e-12 and cost(full, twin) > 1e-3


def test_the_largest_angle_of_no_directions_is_not_a_number():
    # an arc wholly in eclipse keeps no Sun direction: the comparison is empty, not an error
    from workbench.fit.ambiguity import max_angle_deg
    assert math.isnan(max_angle_deg(np.zeros((0, 3)), np.zeros((0, 3))))
    assert max_angle_deg([[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]]) == pytest.approx(90.0)
