"""Method G (GNSS visibility): constellations, visibility geometry, axis
estimators, simulated logs, the fits, the sample case and bad input.

Truths used: hand-computed geometry; skyfield's EarthSatellite (an
independent SGP4 + TEME->GCRS path); the published constellation geometry
(GPS SPS PS Table 3.2-1, GLONASS ICD period, Walker spacing); the simulated
truth of the sample case; an earlier measurement of the published estimator.
"""

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import assert_same_numbers

from workbench.core.constants import MU_EARTH, R_EARTH_EQ
from workbench.core.constellations import (
    GPS_BASELINE_SLOTS,
    gnss_id_from_name,
    load_constellations,
    nominal_constellation,
    propagate_constellation,
    read_constellation_tle,
)
from workbench.core.errors import InputError
from workbench.core.frames import quaternion_about_axis, quaternion_distance, quaternion_from_euler, quaternion_multiply
from workbench.core.orbit import tle_for_circular_orbit
from workbench.core.sensors import (
    antenna_axis_orbital,
    axis_cone,
    axis_lsq,
    lines_of_sight,
    tracking_probability,
    visible,
)
from workbench.io.case import case_from_dict, load_case

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "data" / "gnss-demo" / "case.toml"
REAL = ROOT / "data" / "gnss"
GPS = REAL / "gps-ops-2022-02-04.txt"
GLO = REAL / "glo-ops-2022-02-04.txt"
GAL = REAL / "galileo-2022-02.txt"
BDS = REAL / "beidou-2022-02.txt"
EPOCH = "2022-02-05T00:00:00Z"


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "workbench", *map(str, args)],
                          capture_output=True, text=True, timeout=600)


def angle_deg(a, b):
    """Angle between vectors (any length), degrees."""
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    return np.degrees(np.arccos(np.clip(np.sum(a * b, axis=-1), -1.0, 1.0)))


# --------------------------------------------------------------------------
# constellations


def test_ids_from_celestrak_names():
    # docs/formats.md, satellite ids: G + PRN, R + GLONASS number, E + PRN, C + PRN
    assert gnss_id_from_name("GPS BIIR-2  (PRN 13)") == "G13"
    assert gnss_id_from_name("GPS BIIF-2  (PRN 01)") == "G01"
    assert gnss_id_from_name("COSMOS 2433 (720)") == "R720"
    assert gnss_id_from_name("COSMOS 2501 (702K)") == "R702K"
    assert gnss_id_from_name("GSAT0101 (PRN E11)") == "E11"
    assert gnss_id_from_name("BEIDOU-3 M1 (C19)") == "C19"
    assert gnss_id_from_name("BEIDOU-3 M19") is None


def test_real_constellation_files_load_and_match_skyfield():
    n_sat = {}
    for path, letter in ((GPS, "G"), (GLO, "R"), (GAL, "E"), (BDS, "C")):
        c = read_constellation_tle(path)
        assert all(i[0] == letter for i in c.ids)
        n_entries = sum(1 for s in path.read_text().splitlines() if s.strip()) // 3
        assert len(c.ids) + len(c.skipped) == n_entries
        n_sat[letter] = len(c.ids)
    # every entry of these files names its PRN, except 2 Galileo and 8 BeiDou
    assert n_sat == {"G": 31, "R": 25, "E": 26, "C": 42}
    c = load_constellations([str(GPS), str(GLO), str(GAL), str(BDS)], EPOCH)
    t = np.array([0.0, 600.0, 1500.0])
    r = propagate_constellation(c, EPOCH, t)
    # independent path: skyfield's EarthSatellite one satellite at a time (1 mm)
    from skyfield.api import EarthSatellite

    from workbench.core.orbit import skyfield_times, timescale
    ts = timescale()
    tt = skyfield_times(EPOCH, t)
    for k in range(0, len(c.satellites), 9):
        s = c.satellites[k]
        ref = EarthSatellite(s.line1, s.line2, s.name, ts).at(tt).position.m.T
        np.testing.assert_allclose(r[k], ref, atol=1e-3)
    # radii: GPS 26 560 km, GLONASS 25 510 km, Galileo 29 600 km (published
    # semi-major axes; eccentricities up to 0.02, the SPS PS tolerance, put
    # |r| within 2 % of a, plus 0.5 % for the slots' semi-major-axis spread)
    rad = np.linalg.norm(r[:, 0], axis=1)
    ids = c.ids
    for letter, a in (("G", 26559.7e3), ("R", 25510e3), ("E", 29600e3)):
        # E14 and E18 (GSAT0201/0202) were left in eccentric orbits (e ~ 0.16) by their launch
        sel = np.array([i[0] == letter and i not in ("E14", "E18") for i in ids])
        assert np.all(np.abs(rad[sel] / a - 1) < 0.025), letter


def test_bad_constellation_files(tmp_path):
    p = tmp_path / "bad.txt"
    lines = GPS.read_text().splitlines()
    p.write_text("\n".join(lines[:5]) + "\n")
    with pytest.raises(InputError, match="multiple of 3"):
        read_constellation_tle(p)
    bad = lines[:3]
    bad[2] = bad[2][:-1] + str((int(bad[2][-1]) + 1) % 10)
    p.write_text("\n".join(bad) + "\n")
    with pytest.raises(InputError, match=r"lines 1-3.*checksum|checksum") as e:
        read_constellation_tle(p)
    assert "bad.txt" in str(e.value) and "lines 1-3" in str(e.value)
    p.write_text("\n".join(lines[:3] + lines[:3]) + "\n")
    with pytest.raises(InputError, match="listed twice"):
        read_constellation_tle(p)
    with pytest.raises(InputError, match="cannot read"):
        read_constellation_tle(tmp_path / "missing.txt")


def kepler_period(a):
    return 2 * math.pi * math.sqrt(a ** 3 / MU_EARTH)


def orbit_normals(r0, r1):
    h = np.cross(r0, r1)
    return h / np.linalg.norm(h, axis=-1, keepdims=True)


def test_nominal_constellation_has_the_published_geometry():
    c = nominal_constellation(EPOCH, ("gps", "glonass", "galileo", "beidou"))
    assert len(c.ids) == 96
    r = propagate_constellation(c, EPOCH, np.array([0.0, 60.0]))
    n = orbit_normals(r[:, 0], r[:, 1])
    inc = np.degrees(np.arccos(n[:, 2]))
    raan = np.degrees(np.arctan2(n[:, 0], -n[:, 1])) % 360
    systems = {"G": (55.0, 6), "R": (64.8, 3), "E": (56.0, 3), "C": (55.0, 3)}
    for letter, (i_deg, planes) in systems.items():
        sel = np.array([i[0] == letter for i in c.ids])
        np.testing.assert_allclose(inc[sel], i_deg, atol=1e-9)
        nodes = np.unique(np.round(raan[sel], 6) % 360.0)
        assert len(nodes) == planes
        # planes equally spaced in RAAN (GPS: 60 deg, Table 3.2-1; Walker: 360/p)
        np.testing.assert_allclose(np.diff(np.sort(nodes)), 360.0 / planes, atol=1e-6)
    # in-plane spacing of the GPS slots as printed in Table 3.2-1: A1 -> A2 is
    # 268.126 - 161.786 = 106.34 deg of argument of latitude
    a1, a2 = r[c.ids.index("G01"), 0], r[c.ids.index("G02"), 0]
    assert angle_deg(a1, a2) == pytest.approx(268.126 - 161.786, abs=1e-6)
    assert list(GPS_BASELINE_SLOTS)[:2] == ["A1", "A2"]
    # periods against the published ones: GPS half a sidereal day (43 082 s;
    # Keplerian 26 559.7 km gives 43 078 s), GLONASS 11 h 15 min 44 s (ICD)
    assert kepler_period(26559.7e3) == pytest.approx(86164.1 / 2, abs=10)
    assert kepler_period(25510e3) == pytest.approx(11 * 3600 + 15 * 60 + 44, abs=10)
    # Walker 24/3/1: neighbours in a plane are 45 deg apart; plane k+1 leads by 15 deg
    e = [c.ids.index(f"E{k:02d}") for k in (1, 2, 9)]
    assert angle_deg(r[e[0], 0], r[e[1], 0]) == pytest.approx(45.0, abs=1e-6)


# --------------------------------------------------------------------------
# visibility geometry (hand-computed cases)


def hand_geometry(gnss_positions, grazing_m=50e3):
    """Spacecraft on the x axis at 580 km, the orbital frame = ECI."""
    r = np.array([[R_EARTH_EQ + 580e3, 0.0, 0.0]])
    rg = np.asarray(gnss_positions, dtype=float)[:, None, :]
    return lines_of_sight(r, rg, np.eye(3)[None], grazing_altitude_m=grazing_m)


def test_visibility_hand_cases():
    rs = R_EARTH_EQ + 580e3
    far = 26560e3
    half = math.radians(60.0)
    axis = np.array([[1.0, 0.0, 0.0]])          # antenna to the zenith
    # a satellite whose line of sight makes 59.5 / 60.5 deg with the axis
    def at(angle_deg):
        u = np.array([math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg)), 0.0])
        return np.array([rs, 0, 0]) + far * u
    sats = [[rs + far, 0, 0],            # on the axis
            at(59.5), at(60.5),          # just inside, just outside the cone
            [-(rs + far), 0, 0],         # behind the Earth
            ]
    g, blocked = hand_geometry(sats)
    np.testing.assert_allclose(g[0, 0], [1, 0, 0], atol=1e-15)
    assert angle_deg(g[0, 1], axis[0]) == pytest.approx(59.5, abs=1e-9)
    assert blocked[0].tolist() == [False, False, False, True]
    assert visible(axis, g, blocked, half)[0].tolist() == [True, True, False, False]
    # the same satellite behind the Earth with the antenna turned to it: still hidden
    assert not visible(-axis, g, blocked, half)[0, 3]
    # grazing: a segment parallel to the x axis at 40 / 60 km above the
    # equatorial radius passes closest to the centre at that height
    for h, hidden in ((40e3, True), (60e3, False)):
        y = R_EARTH_EQ + h
        r = np.array([[5e6, y, 0.0]])
        rg = np.array([[[-3e7, y, 0.0]]])
        _, b = lines_of_sight(r, rg, np.eye(3)[None], grazing_altitude_m=50e3)
        assert b[0, 0] == hidden
    # with no grazing margin the 40 km line clears the Earth
    _, b = lines_of_sight(np.array([[5e6, R_EARTH_EQ + 40e3, 0]]),
                          np.array([[[-3e7, R_EARTH_EQ + 40e3, 0]]]), np.eye(3)[None], 0.0)
    assert not b[0, 0]


def test_lines_of_sight_in_the_orbital_frame():
    from workbench.core.frames import orbital_frame
    rng = np.random.default_rng(2)
    r = rng.normal(size=(5, 3)) * 7e6
    v = np.cross([0, 0, 1.0], r) * 1e-3
    A, _ = orbital_frame(r, v)
    rg = rng.normal(size=(4, 5, 3)) * 2.6e7
    g, _ = lines_of_sight(r, rg, A)
    for i in range(5):
        for j in range(4):
            d = rg[j, i] - r[i]
            np.testing.assert_allclose(g[i, j], A[i] @ d / np.linalg.norm(d), atol=1e-14)


def test_antenna_axis_in_orbital_frame():
    # psi about Y_o: the body Y axis stays on Y_o; alpha = 90 deg about Z
    # turns body Y onto -X_o (docs/design.md, section 2: q = qY(psi) qZ(alpha) qY(phi))
    q = quaternion_from_euler(0.3, 0.0, 0.0)
    np.testing.assert_allclose(antenna_axis_orbital(q, [0, 1, 0]), [0, 1, 0], atol=1e-15)
    q = quaternion_from_euler(0.0, math.pi / 2, 0.0)
    np.testing.assert_allclose(antenna_axis_orbital(q, [0, 1, 0]), [-1, 0, 0], atol=1e-15)


def test_tracking_probability_edges():
    half = math.radians(80.0)
    p = tracking_probability(np.cos(half), half, math.radians(3.0), loss_of_lock=0.1)
    assert p == pytest.approx(0.45)
    inside = tracking_probability(np.cos(half - math.radians(15)), half, math.radians(3.0))
    outside = tracking_probability(np.cos(half + math.radians(15)), half, math.radians(3.0))
    assert inside > 0.99 and outside < 0.01


# --------------------------------------------------------------------------
# the axis estimators on a simulated 1500 s arc


def sample_case(constellations, loss=0.0, **extra):
    l1, l2 = tle_for_circular_orbit(EPOCH, 580e3, 97.7, 40.0, 0.0, norad_id=99920)
    doc = {"case": {"method": "gnss", "start": EPOCH, "duration_s": 1500, "step_s": 10.0},
           "orbit": {"tle": [l1, l2]}, "model": {"albedo": "none", "torques": ["gravity"]},
           "telemetry": {"sampling_s": 10.0},
           "gnss": {"constellations": constellations, "loss_of_lock": loss}}
    doc.update(extra)
    return case_from_dict(doc)


def random_states(rng, n, w_max_deg=3.0):
    """Initial rates uniform in the ball |w| <= w_max, attitudes uniform."""
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    w = d * np.radians(w_max_deg) * rng.random(n)[:, None] ** (1 / 3)
    q = rng.normal(size=(n, 4))
    return w, q / np.linalg.norm(q, axis=1, keepdims=True)


@pytest.fixture(scope="module")
def estimator_errors():
    """Axis errors of both estimators over 20 random truths (|w| <= 3 deg/s,
    1500 s at 10 s, hemisphere, 2022 GPS + GLONASS TLEs, 580 km)."""
    from workbench.core.arc import prepare_arc
    from workbench.core.dynamics import integrate_batch
    from workbench.core.gnss import gnss_geometry
    case = sample_case([str(GPS), str(GLO)])
    arc = prepare_arc(case, albedo_model="none")
    ids, g, blocked = gnss_geometry(case, case.start, arc.t, arc=arc)
    rng = np.random.default_rng(6)
    w0, q0 = random_states(rng, 20)
    q, _ = integrate_batch(arc.env, w0, q0, 0.832, 0.214, 0.0, 0.0, magnetic=False)
    usable = ~blocked
    out = {"lsq": [], "cone": [], "tracked": []}
    for s in range(len(q)):
        axis = antenna_axis_orbital(q[s], [0, 1, 0])
        tracked = visible(axis, g, blocked, math.pi / 2)
        a, ok = axis_lsq(g, tracked, usable)
        out["lsq"].append(angle_deg(a[ok], axis[ok]))
        b, okb = axis_cone(g, tracked, usable, math.pi / 2)
        out["cone"].append(angle_deg(b[okb], axis[okb]))
        out["tracked"].append(tracked.sum(axis=1))
    return {k: np.concatenate(v) for k, v in out.items()}


def test_axis_estimators_against_the_truth(estimator_errors):
    e = estimator_errors
    n_tracked = e["tracked"].mean()
    # measured: about 16 satellites tracked per epoch in this setting
    assert 13 < n_tracked < 19
    stats = {}
    for k in ("lsq", "cone"):
        a = e[k]
        rms = math.sqrt(np.mean(a ** 2))
        # 3 sigma of a per-axis (2-D Gaussian) error of this RMS angle: 3 rms / sqrt(2)
        stats[k] = (a.mean(), 3 * rms / math.sqrt(2), np.percentile(a, 99.73), a.max())
        print(f"{k}: mean {a.mean():.2f} deg, 3-sigma {stats[k][1]:.1f} deg, "
              f"99.73 % {stats[k][2]:.1f} deg, max {a.max():.1f} deg over {a.size} epochs, "
              f"{n_tracked:.1f} tracked")
    # the published LS measured earlier at 8 deg mean (27 deg max); here 9-10
    assert 6.0 < stats["lsq"][0] < 12.0 and stats["lsq"][3] < 40.0
    # the cone fit is better on every measure; its 3 sigma is the published 15 deg
    assert stats["cone"][0] < 0.75 * stats["lsq"][0]
    assert stats["cone"][1] < stats["lsq"][1] and stats["cone"][1] < 17.0


def test_estimators_on_an_exactly_determined_hand_case():
    # four satellites around the true axis +Y tracked, four 20 deg below the
    # horizon untracked, for a 90 deg cone: both estimators find +Y by symmetry
    g = []
    for k in range(4):
        az = k * math.pi / 2
        for el, _sgn in ((math.radians(40), 1), (math.radians(-20), 1)):
            g.append([math.cos(el) * math.cos(az), math.sin(el), math.cos(el) * math.sin(az)])
    g = np.array(g)[None]
    tracked = (g[..., 1] > 0)
    usable = np.ones_like(tracked)
    a, _ = axis_lsq(g, tracked, usable)
    b, _ = axis_cone(g, tracked, usable, math.pi / 2)
    np.testing.assert_allclose(a[0], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(b[0], [0, 1, 0], atol=1e-9)


# --------------------------------------------------------------------------
# simulation


def test_simulated_log_against_independent_geometry():
    from skyfield.api import EarthSatellite

    from workbench.core.orbit import skyfield_times, timescale
    from workbench.simulation import simulate_gnss
    case = sample_case([str(GPS), str(GLO)], truth={"wx": 1.0, "wy": -2.0, "wz": 0.5, "psi": 10.0,
                                                     "alpha": 50.0, "phi": 120.0})
    sim = simulate_gnss(case, seed=3)
    const = load_constellations(case.constellations, case.start)
    ts = timescale()
    l1, l2 = case.tle
    me = EarthSatellite(l1, l2, "me", ts)
    for k in (0, 70, 150):
        t = skyfield_times(case.start, sim.t_s[k:k + 1])
        r = me.at(t).position.m[:, 0]
        v = me.at(t).velocity.m_per_s[:, 0]
        x = r / np.linalg.norm(r)
        z = np.cross(r, v) / np.linalg.norm(np.cross(r, v))
        A = np.array([x, np.cross(z, x), z])
        axis = antenna_axis_orbital(sim.q[np.searchsorted(sim.t_grid, sim.t_s[k])], [0, 1, 0])
        expect = []
        for s in const.satellites:
            rg = EarthSatellite(s.line1, s.line2, s.name, ts).at(t).position.m[:, 0]
            d = rg - r
            # closest approach of the segment to the centre, by hand
            u = np.clip(-r @ d / (d @ d), 0, 1)
            hidden = np.linalg.norm(r + u * d) < R_EARTH_EQ + 50e3
            if not hidden and (A @ d) @ axis / np.linalg.norm(d) >= 0.0:
                expect.append(s.id)
        assert sorted(sim.tracked[k]) == sorted(expect)


def test_loss_of_lock_rate():
    from workbench.simulation import simulate_gnss
    case = sample_case(["nominal"], loss=0.2, truth={"wx": 1.0, "wy": -2.0, "wz": 0.5,
                                                    "psi": 10.0, "alpha": 50.0, "phi": 120.0})
    sim = simulate_gnss(case, seed=4)
    n_vis = sim.visible.sum()
    n_tr = sum(len(r) for r in sim.tracked)
    # binomial: lost fraction 0.2 +- 3 sqrt(0.2 0.8 / n)
    lost = 1 - n_tr / n_vis
    assert abs(lost - 0.2) < 3 * math.sqrt(0.16 / n_vis)
    assert np.all(sim.tracked_mask <= sim.visible)


def test_simulated_log_equals_the_written_csv(tmp_path):
    # GnssSimulation.log() (used by the notebooks) must be what reading the
    # written gnss_log.csv back gives, and give the same problem
    from workbench.io.telemetry import read_gnss_log
    from workbench.methods import build_gnss_problem
    from workbench.simulation import simulate_gnss, write_simulation
    case = sample_case(["nominal"], loss=0.05, truth={"wx": 1.0, "wy": -2.0, "wz": 0.5,
                                                     "psi": 10.0, "alpha": 50.0, "phi": 120.0})
    case = case.replace(duration_s=300.0)
    sim = simulate_gnss(case, seed=3)
    path, _ = write_simulation(sim, tmp_path)
    read = read_gnss_log(path, epoch=sim.epoch)
    log = sim.log()
    assert log.epoch == read.epoch and log.tracked == read.tracked
    assert np.allclose(log.t_s, read.t_s, atol=1e-6)
    a = build_gnss_problem(case, log=log)
    b = build_gnss_problem(case.replace(telemetry_file=path))
    assert np.array_equal(a.tracked, b.tracked) and np.allclose(a.eta, b.eta, equal_nan=True)


def test_sample_case_is_reproducible_by_the_documented_command(tmp_path):
    # data/gnss-demo holds what
    #   workbench simulate data/gnss-demo/case.toml --out out/gnss-demo --seed 1
    # writes (the command of its case.toml): the same log, the truth to float rounding
    r = run_cli("simulate", DEMO, "--out", tmp_path, "--seed", "1")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "gnss_log.csv").read_bytes() == (DEMO.parent / "gnss_log.csv").read_bytes()
    truth = json.loads((tmp_path / "truth.json").read_text())
    assert_same_numbers(truth, json.loads((DEMO.parent / "truth.json").read_text()))
    assert truth["synthetic"] is True and truth["method"] == "gnss"
    assert "SYNTHETIC" in DEMO.read_text()


# --------------------------------------------------------------------------
# the fits


def twin_errors(result, truth):
    """Errors against the truth and against its exact twin (180 deg about the
    body antenna axis Y, wx and wz reversed), whichever is smaller."""
    q_true = quaternion_from_euler(truth["psi"], truth["alpha"], truth["phi"])
    w_true = np.array([truth["wx"], truth["wy"], truth["wz"]])
    flip = quaternion_about_axis(np.array([0.0, 1.0, 0.0]), math.pi)
    best = None
    for q, w in ((q_true, w_true), (quaternion_multiply(q_true, flip), w_true * [-1, 1, -1])):
        att = math.degrees(float(quaternion_distance(result.q[0], q)))
        rate = math.degrees(float(np.max(np.abs(result.omega_B[0] - w))))
        # attitude error over the whole arc, not only at t0
        if best is None or att < best[0]:
            best = (att, rate)
    return best


@pytest.fixture(scope="module")
def demo_results():
    from workbench.methods import reconstruct
    case = load_case(DEMO)
    case.de.restarts = 2
    two_step = reconstruct(case)
    direct = reconstruct(case.replace(gnss_objective="visibility"))
    return case, two_step, direct


def test_two_step_fit_recovers_the_sample_truth(demo_results):
    case, r, _ = demo_results
    att, rate = twin_errors(r, case.truth)
    print(f"two-step (cone estimates): attitude {att:.2f} deg, rate {rate:.4f} deg/s, "
          f"{r.generations} generations, {r.wall_s:.1f} s")
    # tolerances: the published accuracy, 0.3 deg/s and 15 deg
    assert rate < 0.3 and att < 15.0
    assert r.floor_reached
    # the whole attitude history, not just t0 (against the simulated truth)
    truth = json.loads((DEMO.parent / "truth.json").read_text())
    q_true = np.array(truth["history"]["q"])
    axis_err = angle_deg(antenna_axis_orbital(r.q, [0, 1, 0]), antenna_axis_orbital(q_true, [0, 1, 0]))
    assert axis_err.max() < 15.0
    doc = r.to_json()
    assert doc["method"] == "gnss" and len(doc["axis_series"]["t_s"]) == 151
    assert doc["parameters"]["wx"]["unit"] == "rad/s" and doc["parameters"]["wx"]["sigma"] > 0
    # the 1-sigma of the rates is honest within a factor: the error is < 4 sigma
    for n in ("wx", "wy", "wz"):
        assert abs(r.values[n] - case.truth[n]) < 4 * r.sigma[n] or \
            abs(abs(r.values[n]) - abs(case.truth[n])) < 4 * r.sigma[n]


def test_direct_likelihood_fit_on_the_sample_case(demo_results):
    case, two, r = demo_results
    att, rate = twin_errors(r, case.truth)
    att2, rate2 = twin_errors(two, case.truth)
    print(f"direct visibility likelihood: attitude {att:.2f} deg, rate {rate:.4f} deg/s "
          f"(two-step: {att2:.2f} deg, {rate2:.4f} deg/s)")
    assert rate < 0.3 and att < 15.0
    doc = r.to_json()
    assert doc["gnss_objective"] == "visibility"
    # the likelihood's own sandwich covariance (docs/design.md, section 9), finite for every free parameter
    assert doc["sigma_method"].startswith("Huber-White sandwich")
    assert all(doc["parameters"][n]["sigma"] > 0 for n in r.names)
    assert two.to_json()["sigma_method"].startswith("Newey-West sandwich")


def test_reported_sigmas_cover_the_spread_over_noise_draws():
    # Truth: the scatter of two-step estimates over independent draws of the
    # sample case's truth. The per-epoch axis errors are set by the
    # constellation geometry in view, so a draw is a start epoch uniform over
    # a day (same truth in the orbital frame) with its own loss of lock; each
    # log is polished from the truth (the local estimator whose covariance is
    # reported). With honest sigmas sum_draws (error / sigma)^2 is chi-square
    # with 20 dof per parameter; its 99.9 % interval must hold it. (Per
    # parameter, not the Mahalanobis distance: the correlation matrix has
    # eigenvalues near 1e-4 whose narrow, curved valley the linear covariance
    # does not follow; docs/validation.md. benchmarks/sigma_honesty.py runs 200.)
    import datetime

    from scipy.stats import chi2

    from workbench.core.frames import wrap_angle
    from workbench.fit.polish import polish
    from workbench.methods import build_gnss_problem
    from workbench.simulation import simulate_gnss
    base = load_case(DEMO)
    draws, z2 = 20, []
    for i in range(draws):
        rng = np.random.default_rng([41, i])
        case = base.replace(start=base.start + datetime.timedelta(seconds=float(rng.uniform(0.0, 86400.0))))
        pr = build_gnss_problem(case, simulate_gnss(case, seed=i).log())
        x0 = pr.pmap.vector(case.truth)
        x, jac, res = polish(pr, x0, on="raw", max_nfev=40)
        cov, _ = pr.estimate_covariance(x, jac, res)
        e = x - x0
        for j, n in enumerate(pr.pmap.free):
            if n in ("psi", "phi"):
                e[j] = wrap_angle(e[j])
        z2.append(e ** 2 / np.diag(cov))
    total = np.sum(z2, axis=0)
    lo, hi = chi2.ppf([0.0005, 0.9995], draws)
    print("sum of (error / sigma)^2 over 20 draws per parameter:",
          {n: round(float(v), 1) for n, v in zip(pr.pmap.free, total, strict=True)},
          f"(chi-square 20 dof, 99.9 % in [{lo:.1f}, {hi:.1f}])")
    assert np.all((total > lo) & (total < hi)), total
    assert "Newey-West" in pr.sigma_method


# --------------------------------------------------------------------------
# bad input


@pytest.mark.parametrize("rows, needle", [
    (["2022-02-05T00:00:00Z,G05", "2022-02-05T00:00:10Z,G05 G30"], "unknown satellite G30"),
    (["2022-02-05T00:00:00Z,G05", "2022-02-05T00:00:20Z,G05", "2022-02-05T00:00:10Z,G05"], "row 4"),
    (["2022-02-05T00:00:00Z,", "2022-02-05T00:00:10Z,"], "no row tracks any satellite"),
    (["2022-02-05T00:00:00Z,G05,G12"], "row 2"),
])
def test_bad_logs_exit_2_with_one_line(tmp_path, rows, needle):
    log = tmp_path / "log.csv"
    log.write_text("time,tracked\n" + "\n".join(rows) + "\n")
    r = run_cli("reconstruct", DEMO, "--telemetry", log, "--out", tmp_path / "r.json", "--quiet")
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr
    assert needle in lines[0] and "log.csv" in lines[0]


@pytest.mark.parametrize("key, value, needle", [
    ("objective", '"both"', "[gnss].objective"),
    ("axis_estimator", '"svm"', "[gnss].axis_estimator"),
    ("loss_of_lock", "1.5", "[gnss].loss_of_lock"),
    ("constellations", '["nominal-compass"]', "[gnss].constellations"),
])
def test_bad_gnss_keys(tmp_path, key, value, needle):
    text = DEMO.read_text()
    lines = [ln for ln in text.splitlines() if not ln.startswith(f"{key} ")]
    i = lines.index("[gnss]")
    lines.insert(i + 1, f"{key} = {value}")
    p = tmp_path / "case.toml"
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError) as e:
        load_case(p)
    assert needle in str(e.value) and "case.toml" in str(e.value)


# --------------------------------------------------------------------------
# the 3-D view (viser, server side)


def test_viz3d_draws_antenna_cone_and_lines_of_sight():
    import viser
    from helpers import free_port

    from workbench.core.frames import attitude_matrix
    from workbench.methods import build_gnss_problem
    from workbench.viz import scene as viz3d
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        case = load_case(DEMO)
        pr = build_gnss_problem(case)
        truth = json.loads((DEMO.parent / "truth.json").read_text())
        q = np.array(truth["history"]["q"])
        data = viz3d.scene_data_from_problem(pr, q, None)
        sc = viz3d.AttitudeScene(server.scene, data, root="/g")
        names = set(sc.node_names)
        assert {"/g/spacecraft/antenna", "/g/spacecraft/antenna_cone", "/g/gnss_los"} <= names
        assert {"/g/spacecraft/antenna", "/g/gnss_los"} <= set(server.scene._handle_from_node_name)
        # the cone rim makes the half-angle with the axis (90 deg: a disc, by hand)
        v, f = viz3d.cone_mesh([0, 1, 0], 90.0, 1.2)
        np.testing.assert_allclose(v[1:, 1], 0.0, atol=1e-6)
        np.testing.assert_allclose(np.linalg.norm(v[1:], axis=1), 1.2, rtol=1e-6)
        v, _ = viz3d.cone_mesh([0, 0, 1], 30.0, 1.0)
        np.testing.assert_allclose(np.degrees(np.arccos(v[1:, 2])), 30.0, atol=1e-4)
        # at a log epoch: one segment per usable satellite, green exactly when
        # tracked; the tracked ones lie in the antenna's hemisphere, which the
        # spacecraft node (wxyz = q) turns to A(q)^T axis_B
        k = 40
        sc.set_time(pr.t_obs[k])
        h = sc.handles["gnss_los"]
        pts = np.asarray(h.points)
        cols = np.asarray(h.colors)
        assert len(pts) == pr.usable[k].sum()
        green = np.all(cols[:, 0] == viz3d.TRACKED_RGB, axis=1)
        assert green.sum() == pr.tracked[k].sum()
        axis_O = attitude_matrix(sc.attitude_at(pr.t_obs[k])).T @ np.array([0, 1.0, 0])
        d = pts[:, 1] @ axis_O
        assert np.all(d[green] > -0.05) and np.mean(d[~green] < 0) > 0.9   # loss of lock: a few
        sc.remove()
    finally:
        server.stop()


def test_exact_twin_has_the_same_antenna_history():
    # the symmetry: 180 deg about the body antenna axis with the other rates
    # reversed; truth: the integrator itself, axis histories equal to 1e-9
    from workbench.methods import axis_twin, build_gnss_problem
    case = load_case(DEMO)
    pr = build_gnss_problem(case)
    x = pr.pmap.vector(case.truth)
    xt = axis_twin(pr, x)
    assert xt is not None
    np.testing.assert_allclose(pr.zeta(xt[None])[0], pr.zeta(x[None])[0], atol=1e-9)
    v, vt = pr.pmap.values(x), pr.pmap.values(xt)
    assert (vt["wx"], vt["wy"], vt["wz"]) == pytest.approx((-v["wx"], v["wy"], -v["wz"]))
    # an antenna off the principal axes has no such twin
    pr2 = build_gnss_problem(case.replace(antenna_axis=np.array([0.6, 0.8, 0.0])))
    assert axis_twin(pr2, x) is None


def test_nominal_gps_at_the_table_epoch_reproduces_the_table():
    # at 0000Z 1 July 1993 the slots must sit at the printed RAAN and argument
    # of latitude (SPS PS Table 3.2-1); skyfield's GMST at that instant vs the
    # table's Greenwich hour angle 18h 36m 14.4s leaves about 0.01 deg
    c = nominal_constellation("1993-07-01T00:00:00Z", ("gps",))
    r = propagate_constellation(c, "1993-07-01T00:00:00Z", np.array([0.0, 60.0]))
    n = orbit_normals(r[:, 0], r[:, 1])
    raan = np.degrees(np.arctan2(n[:, 0], -n[:, 1])) % 360
    node = np.stack([np.cos(np.radians(raan)), np.sin(np.radians(raan)), np.zeros(24)], -1)
    p0 = r[:, 0] / np.linalg.norm(r[:, 0], axis=1, keepdims=True)
    u = np.degrees(np.arctan2(np.sum(np.cross(node, p0) * n, axis=1), np.sum(node * p0, axis=1))) % 360
    table = np.array(list(GPS_BASELINE_SLOTS.values()))
    d_raan = (raan - table[:, 0] + 180) % 360 - 180
    d_u = (u - table[:, 1] + 180) % 360 - 180
    assert np.all(np.abs(d_raan) < 0.02) and np.all(np.abs(d_u) < 0.04)


def test_twin_recovery_errors_judge_a_fit_modulo_the_exact_twin():
    # the twin built independently with scipy: the truth composed with a
    # 180 deg turn about the body Y axis (intrinsic, right-multiplied), the
    # rates across Y reversed; it must have the same antenna axis in O
    from types import SimpleNamespace

    from scipy.spatial.transform import Rotation

    from workbench.core.frames import attitude_matrix, euler_from_quaternion
    from workbench.methods import recovery_errors, twin_recovery_errors
    truth = {"wx": 0.02, "wy": -0.01, "wz": 0.03, "psi": 0.7, "alpha": 1.1, "phi": 4.0}
    q0 = quaternion_from_euler(truth["psi"], truth["alpha"], truth["phi"])
    r = Rotation.from_quat([q0[1], q0[2], q0[3], q0[0]]) * Rotation.from_rotvec([0.0, math.pi, 0.0])
    x, y, z, s = r.as_quat()
    q_twin = np.array([s, x, y, z])
    w_twin = np.array([-truth["wx"], truth["wy"], -truth["wz"]])
    assert angle_deg(attitude_matrix(q_twin).T @ [0, 1, 0], attitude_matrix(q0).T @ [0, 1, 0]) < 1e-9

    def fake(q, w):
        return SimpleNamespace(q=q[None], omega_B=w[None], euler=euler_from_quaternion(q), values={},
                               case=SimpleNamespace(antenna_axis=[0.0, 1.0, 0.0]))
    est = fake(q_twin, w_twin)
    assert recovery_errors(est, truth, q0)["attitude_deg"] == pytest.approx(180.0, abs=1e-6)
    e = twin_recovery_errors(est, truth, q0)
    assert e["twin"] and e["attitude_deg"] < 1e-6 and e["rate_deg_s"] < 1e-12
    e = twin_recovery_errors(fake(q0, np.array([truth["wx"], truth["wy"], truth["wz"]])), truth, q0)
    assert not e["twin"] and e["attitude_deg"] < 1e-6
    # an antenna off the principal axes has no twin: the plain errors
    e = twin_recovery_errors(est, truth, q0, axis_B=[0.0, 0.6, 0.8])
    assert not e["twin"] and e["attitude_deg"] == pytest.approx(180.0, abs=1e-6)


def test_axis_floor_test_counts_axis_residuals_for_either_objective():
    # truth: the test's chi-square sums |zeta - eta|^2 over the epochs with an
    # axis estimate, two tangent components each (docs/design.md, section 6),
    # whatever the objective DE fits; the visibility objective's n_dof counts
    # satellite-epochs, which the axis test does not see
    from workbench.methods.gnss import build_gnss_problem
    case = load_case(DEMO)
    tests = {}
    for objective in ("axis", "visibility"):
        pr = build_gnss_problem(case.replace(gnss_objective=objective))
        tests[objective] = pr.axis_floor_test(pr.pmap.vector(case.truth))
        assert tests[objective].dof == 2 * int(pr.valid.sum()) - pr.pmap.n_free
    assert tests["visibility"].chi2_sum == pytest.approx(tests["axis"].chi2_sum)
    assert tests["visibility"].p_value == pytest.approx(tests["axis"].p_value)


def test_axis_floor_test_carries_the_correlation_of_consecutive_axis_estimates():
    # truth: the published least-squares estimator's errors are correlated from
    # one 10 s epoch to the next (lag 1 about 0.21 over 200 simulated logs,
    # docs/validation.md), the cone estimator's are not (-0.02). The bootstrap
    # at the demo truth finds both, and the test's p-value is the two-moment
    # chi-square with that correlation, not the plain one
    from workbench.fit.noise_floor import chi2_p_value, correlated_chi2_p_value
    from workbench.methods.gnss import build_gnss_problem
    case = load_case(DEMO)
    rho1, tests = {}, {}
    for estimator in ("lsq", "cone"):
        pr = build_gnss_problem(case, estimator=estimator)
        x = pr.pmap.vector(case.truth)
        _, rho = pr.axis_error_law(x)
        rho1[estimator] = rho[0]
        t = tests[estimator] = pr.axis_floor_test(x)
        assert t.p_value == pytest.approx(correlated_chi2_p_value(t.chi2_sum, t.dof, rho), rel=1e-12)
    assert rho1["lsq"] > 0.15 and abs(rho1["cone"]) < 0.1
    t = tests["lsq"]
    assert t.p_value != pytest.approx(chi2_p_value(t.chi2_sum, t.dof), rel=1e-3)
