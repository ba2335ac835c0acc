"""Method S+G: the currents and the GNSS log in one fit (``workbench.methods.joint``)."""

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import assert_same_numbers

from workbench.core.errors import InputError
from workbench.core.frames import attitude_matrix
from workbench.fit.attitude import initial_quaternion
from workbench.fit.statistics import LEVEL_3SIGMA, region_level
from workbench.io.case import load_case
from workbench.methods import covariance_distance, method_of, reconstruct
from workbench.methods.joint import JointData, build_joint_problem, joint_rotations, joint_turn_words
from workbench.simulation import simulate

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "data" / "joint-demo" / "case.toml"


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "workbench", *map(str, args)], capture_output=True, text=True,
                          timeout=600)


def alone(case, method):
    """The sample case fitted by one method: its own data only."""
    if method == "solar":
        return case.replace(method="solar", gnss_log=None)
    return case.replace(method="gnss", telemetry_file=case.gnss_log, gnss_log=None)


def test_the_sample_is_reproducible_by_the_documented_command(tmp_path):
    # data/joint-demo holds what the command of its case.toml writes: both files from one truth
    r = run_cli("simulate", DEMO, "--out", tmp_path, "--seed", "1", "--noise", "0.01")
    assert r.returncode == 0, r.stderr
    for name in ("telemetry.csv", "gnss_log.csv"):
        assert (tmp_path / name).read_bytes() == (DEMO.parent / name).read_bytes(), name
    truth = json.loads((tmp_path / "truth.json").read_text())
    assert_same_numbers(truth, json.loads((DEMO.parent / "truth.json").read_text()))
    assert truth["synthetic"] is True and truth["method"] == "solar+gnss"
    assert "SYNTHETIC" in DEMO.read_text()


def test_the_joint_chi_square_is_the_sum_of_each_methods_own():
    # truth: each method's own statistic at the simulator's truth: method S's
    # sum (r / sigma)^2 over the currents it uses, method G's
    # sum |zeta - eta|^2 / (sigma_a^2 / 2) with its bootstrap axis error, here over
    # the variance factor c of the axis errors' correlation
    case = load_case(DEMO)
    pr = build_joint_problem(case)
    x = pr.pmap.vector(case.truth)
    pr.weigh_axes(x)
    s = pr.solar
    r = s.raw_currents(x[None, :])[0] - s.y_raw
    chi2_s = float(np.nansum(np.where(s.use, r, np.nan) ** 2 / pr.sigma_s[None, :] ** 2))
    ra = pr.gnss.axis_residuals(pr.gnss.zeta(x[None, :]))[0]
    chi2_g = float(ra @ ra) / (0.5 * pr.sigma_axis ** 2) / pr.axis_variance
    assert float(pr.objective(x[None, :])[0]) == pytest.approx(chi2_s + chi2_g, rel=1e-12)
    # both parts at their noise: about one per degree of freedom
    assert 0.6 < chi2_s / s.use.sum() < 1.4 and 0.5 < chi2_g / (2 * pr.gnss.valid.sum()) < 1.5


def test_the_log_key_is_read_and_refused_for_other_methods(tmp_path):
    case = load_case(DEMO)
    assert method_of(case).letter == "S+G" and case.gnss_log == DEMO.parent / "gnss_log.csv"
    text = DEMO.read_text()
    bad = tmp_path / "case.toml"
    bad.write_text(text.replace('method = "solar+gnss"', 'method = "solar"'))
    with pytest.raises(InputError, match=r"\[gnss\]\.log"):
        load_case(bad)
    bad.write_text(text.replace('log = "gnss_log.csv"\n', ""))
    with pytest.raises(InputError, match=r"\[gnss\]\.log"):
        build_joint_problem(load_case(bad))


def test_simulated_data_are_fitted_without_the_files():
    case = load_case(DEMO)
    sim = simulate(case, seed=4, noise_sigma=0.01)
    data = sim.telemetry()
    assert isinstance(data, JointData)
    pr = build_joint_problem(case, data)
    assert pr.gnss.pmap is pr.solar.pmap and len(pr.gnss.t_obs) == 121


@pytest.mark.slow
def test_each_method_alone_is_ambiguous_on_the_sample_and_the_joint_fit_is_not():
    # truth: the simulator's [truth] of data/joint-demo. Method S sees 17 lit samples
    # with weak albedo and no magnetic torque: turns about the Sun line fit as well.
    # Method G's log cannot tell the motion from its exact twin. The joint fit has
    # neither, and its error lies inside its covariance's 3-sigma region
    case = load_case(DEMO)
    s = reconstruct(alone(case, "solar"))
    assert s.floor_reached
    assert any("Sun line" in p["source"] for p in s.ambiguities["partners"])
    g = reconstruct(alone(case, "gnss"))
    assert g.floor_reached
    assert any("antenna axis" in p["source"] for p in g.ambiguities["partners"])
    j = reconstruct(case)
    assert j.floor_reached and j.search_path == "sun-vector"
    # the Sun-line turns and the antenna twin were compared (those a polish brings back
    # to the best count once), and none fits as well
    assert j.ambiguities["examined"] >= 1 and j.ambiguities["partners"] == []
    assert covariance_distance(j, case.truth) <= region_level(LEVEL_3SIGMA, len(j.names))
    # each part at its own noise floor
    assert j.parts["currents"]["noise_floor_p"] >= 1e-3 and j.parts["gnss_axes"]["noise_floor_p"] >= 1e-3
    doc = j.to_json()
    assert doc["method"] == "solar+gnss" and math.isfinite(doc["axis_expected_error_deg"])


@pytest.mark.slow
def test_the_command_line_fits_both_files_and_reports_both_views(tmp_path):
    r = run_cli("reconstruct", DEMO, "--out", tmp_path / "r.json", "--report", tmp_path / "r.html")
    assert r.returncode == 0, r.stderr
    assert "currents: reduced chi-square" in r.stdout and "GNSS axes: reduced chi-square" in r.stdout
    doc = json.loads((tmp_path / "r.json").read_text())
    assert doc["method"] == "solar+gnss" and doc["noise_floor_reached"] is True
    assert set(doc["parts"]) == {"currents", "gnss_axes"}
    page = (tmp_path / "r.html").read_text()
    assert "GNSS axes: reduced chi-square" in page and "solar-panel currents and GNSS visibility" in page


def test_in_shadow_the_joint_fit_is_method_gs_fit_polished_on_both_data():
    # truth: method G's own fit of the same log. The sample's first 10 minutes lie wholly in
    # the Earth's shadow: the currents fix no attitude, so the joint search starts from
    # method G's search (same seeds, same free parameters) and the currents only confirm
    # the eclipse. Every candidate is scored under one axis weight (finite J), the albedo
    # the log cannot see stays inside its box, and the attitude is method G's, or its exact
    # twin (which the log and the dark panels cannot tell apart), to 0.5 deg.
    from workbench.core.frames import quaternion_about_axis, quaternion_distance, quaternion_multiply
    from workbench.methods.joint import JOINT_PATHS

    case = load_case(DEMO).replace(duration_s=600.0)
    joint = reconstruct(case)
    assert joint.search_path in (JOINT_PATHS["no-sun"], JOINT_PATHS["no-sun fallback"])
    assert all(math.isfinite(m.J) for m in joint.minima)
    lo, hi = case.parameters["A"].bounds
    assert lo <= joint.values["A"] <= hi
    g = reconstruct(alone(case, "gnss"))
    twin = quaternion_multiply(g.q[0], quaternion_about_axis(case.antenna_axis, math.pi))
    off = min(float(quaternion_distance(joint.q[0], q)) for q in (g.q[0], twin))
    assert math.degrees(off) < 0.5
    assert any("180 deg about the antenna axis" in p["source"] for p in joint.ambiguities["partners"])


def test_each_search_candidate_is_labelled_with_the_turn_that_made_it():
    # truth: the geometry of each candidate's t0 attitude against the start's: a turn
    # by the labelled angle about the Sun line (rotation angle from the trace of
    # A_i A_x^T, its axis the Sun line), or for an antenna twin the same antenna
    # axis in the orbital frame as the candidate it was made from
    case = load_case(DEMO)
    pr = build_joint_problem(case)
    x = pr.pmap.vector(case.truth)
    cands = joint_rotations(pr, x)
    n_turns = len(cands) // 2
    assert len(cands) == 2 * n_turns and n_turns == 12     # the demo's antenna lies on a body axis
    describe = joint_turn_words(n_turns)
    sun_O = pr.solar.arc.sun_O[0]
    A_x = attitude_matrix(initial_quaternion(pr.pmap, x))
    for i in range(1, len(cands)):
        words = describe(i)
        parent = cands[i % n_turns]
        A_p = attitude_matrix(initial_quaternion(pr.pmap, parent))
        turn = float(words.split()[1]) if words.startswith("turned") else 0.0
        # A_p = A_x R^T with R the turn about sun_O (body turned in the orbital frame)
        R = A_p.T @ A_x
        angle = math.degrees(math.acos(np.clip((np.trace(R) - 1) / 2, -1, 1)))
        assert angle == pytest.approx(min(turn, 360 - turn), abs=1e-6), words
        if turn:
            assert np.allclose(R @ sun_O, sun_O, atol=1e-9), words
        assert words.endswith("its antenna twin") == (i >= n_turns)
        if i >= n_turns:
            zeta = pr.gnss.zeta(np.array([cands[i], parent]))[:, 0]
            assert np.allclose(zeta[0], zeta[1], atol=1e-9), words
            assert not np.allclose(cands[i], parent)
    assert max(float(describe(i).split()[1]) for i in range(1, len(cands)) if describe(i).startswith("turned")) == 330
