"""The attitude relative to GCRS with UTC time tags, and the CCSDS Attitude
Ephemeris Message (AEM, KVN, CCSDS 504.0-B-2) the workbench writes.

Truths used:

* an independent AEM reader, the ``ccsds-ndm-py`` package (its own KVN parser
  and its CCSDS 504.0-B-2 validation), gives back the numbers of the result JSON;
* an independent frame chain: skyfield's ``EarthSatellite`` (SGP4) GCRS
  position and velocity at the file's UTC tags build the orbital frame of
  ``docs/design.md`` (X radial, Z along r x v), and scipy's ``Rotation``
  composes it with the orbital-frame quaternion;
* the rotation between consecutive attitudes of that chain, over the time
  between them, is the body rate (first order in the step).

The fits are deliberately small (a 10-minute arc, 5 DE generations, no
polish): their quality is not what is tested.
"""

import json
import math
from pathlib import Path

import ccsds_ndm
import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from skyfield.api import EarthSatellite, load

from workbench.app.result_tab import ResultTab
from workbench.cli import main
from workbench.core.frames import quaternion_continuous
from workbench.io.case import load_case
from workbench.methods import reconstruct

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "data" / "aist-like" / "case.toml"
BIRDS = ROOT / "data" / "birds-uguisu" / "case.toml"
#: The numbers are written with 16 significant digits: read back they agree far better than this.
ROUND_TRIP = 1e-12
#: Attitude agreement with the independent frame chain, deg.
CHAIN_DEG = 0.01


def _small_case_file(tmp):
    """The sample case, cut to a 10-minute arc and a 5-generation DE alone without polish (seconds)."""
    text = SAMPLE.read_text()
    for old, new in (("duration_s = 4080", "duration_s = 600"), ('albedo = "lambert"', 'albedo = "none"'),
                     ("population = 140", "population = 20"),
                     ("max_generations = 2000", 'max_generations = 5\nmin_generations = 0\n'
                                               'strategy = "published"\nstart = "de"'),
                     ("restarts = 8", "restarts = 1"),
                     ("patience = 30", "patience = 3"), ("polish = true", "polish = false"),
                     ('file = "telemetry.csv"', f'file = "{SAMPLE.parent / "telemetry.csv"}"')):
        assert old in text, old
        text = text.replace(old, new)
    p = tmp / "case.toml"
    p.write_text(text)
    return p


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """``workbench reconstruct --out --aem`` of the small case (in-process), and the files it wrote."""
    tmp = tmp_path_factory.mktemp("aem")
    case = _small_case_file(tmp)
    rc = main(["reconstruct", str(case), "--out", str(tmp / "r.json"), "--aem", str(tmp / "r.aem"), "--quiet"])
    assert rc == 3          # five generations stay above the noise floor: exit 3, the files written all the same
    return {"dir": tmp, "case": case, "doc": json.loads((tmp / "r.json").read_text()), "aem": tmp / "r.aem"}


@pytest.fixture(scope="module")
def tumbler_doc():
    """A free-tumbler result JSON of a 1-minute BIRDS arc (a small search)."""
    case = load_case(BIRDS).replace(window_s=(4400.0, 4460.0))
    case.tumbler = {**case.tumbler, "restarts": 1, "population": 10, "max_generations": 5, "continuation_s": [30.0]}
    return reconstruct(case).to_json()


def _read(path):
    """The AEM's one segment through the independent reader, validated against 504.0-B-2."""
    aem = ccsds_ndm.from_file(str(path))
    assert isinstance(aem, ccsds_ndm.Aem)
    aem.validate()
    assert aem.version == "2.0" and len(aem.segments) == 1
    return aem, aem.segments[0]


def _scalar_first(states):
    """Rows ``Q1 Q2 Q3 QC ...`` of the reader as the workbench's scalar-first quaternions."""
    return np.column_stack([states[:, 3], states[:, :3]])


# --------------------------------------------------------------------------
# round trip through the independent reader


def test_the_independent_reader_gives_back_the_inertial_attitude_of_the_result(run):
    aem, seg = _read(run["aem"])
    m, h = seg.metadata, run["doc"]["attitude_history"]
    assert (m.ref_frame_a, m.ref_frame_b, m.time_system) == ("GCRF", "SC_BODY_1", "UTC")
    assert (m.attitude_type, m.angvel_frame, m.center_name) == ("QUATERNION/ANGVEL", "SC_BODY_1", "EARTH")
    assert m.object_name == "AIST-LIKE" and m.object_id == "UNKNOWN"
    assert seg.data.attitude_states_epochs == h["utc"]
    assert (m.start_time, m.stop_time) == (h["utc"][0], h["utc"][-1])
    assert h["utc"][0] == "2013-05-16T21:13:00.000000Z" and h["utc"][-1] == "2013-05-16T21:23:00.000000Z"
    states = seg.data.attitude_states_numpy
    np.testing.assert_allclose(_scalar_first(states), h["q_BI"], rtol=0, atol=ROUND_TRIP)
    np.testing.assert_allclose(states[:, 4:], np.degrees(h["omega_BI_rad_s"]), rtol=0, atol=ROUND_TRIP)
    # how it was made: the version, the method, the verdict and the sigmas
    head = " ".join(aem.header.comment)
    doc = run["doc"]
    assert f"workbench {doc['workbench_version']}" in head and "Method S (solar-panel currents)" in head
    assert ("reached the noise floor" if doc["noise_floor_reached"] else "did NOT reach the noise floor") in head
    sigma_wx = doc["parameters"]["wx"]["sigma"]
    assert f"wx {math.degrees(doc['parameters']['wx']['value']):.6g} +- {math.degrees(sigma_wx):.3g} deg/s" in head


def test_export_orbital_gives_back_the_orbital_frame_attitude(run):
    out = run["dir"] / "orbital.aem"
    assert main(["export", str(run["dir"] / "r.json"), "--aem", str(out), "--frame", "orbital"]) == 0
    _, seg = _read(out)
    h = run["doc"]["attitude_history"]
    assert seg.metadata.ref_frame_a == "RSW"
    states = seg.data.attitude_states_numpy
    np.testing.assert_allclose(_scalar_first(states), h["q"], rtol=0, atol=ROUND_TRIP)
    np.testing.assert_allclose(states[:, 4:], np.degrees(h["omega_BO_rad_s"]), rtol=0, atol=ROUND_TRIP)
    # the JSON's two rates differ by the orbital rate turned into body axes: |diff| = w_orb
    d = np.linalg.norm(np.subtract(h["omega_BI_rad_s"], h["omega_BO_rad_s"]), axis=1)
    w_orb = 2 * math.pi / (86400 / 14.99232962)      # mean motion of the case's TLE, rad/s
    np.testing.assert_allclose(d, w_orb, rtol=0.01)


def test_the_csv_carries_utc_and_the_inertial_attitude(run):
    from workbench.io.telemetry import read_telemetry_csv
    from workbench.methods.restore import restore_result

    # the saved result shown again (as the app does) writes the same history table
    case = load_case(run["case"])
    tel = read_telemetry_csv(case.telemetry_file, case.panel_columns, epoch=case.start)
    r = restore_result(case, tel, run["doc"])
    df = r.history_frame()
    h = run["doc"]["attitude_history"]
    assert list(df["utc"]) == h["utc"]
    np.testing.assert_allclose(df[[f"q_BI_{k}" for k in range(4)]].to_numpy(), h["q_BI"], atol=1e-9)
    np.testing.assert_allclose(df[["wx_deg_s", "wy_deg_s", "wz_deg_s"]].to_numpy(),
                               np.degrees(h["omega_BI_rad_s"]), atol=1e-9)


# --------------------------------------------------------------------------
# against an independent frame chain (skyfield, scipy)


def _skyfield_attitude(doc, utc):
    """Body relative to GCRS from skyfield's SGP4 orbit at ``utc`` and the orbital-frame quaternions."""
    ts = load.timescale(builtin=True)
    line1, line2 = doc["case"]["orbit"]["tle"]
    sat = EarthSatellite(line1, line2, ts=ts)
    y, mo, d, hh, mi, ss = zip(*[(int(u[:4]), int(u[5:7]), int(u[8:10]), int(u[11:13]), int(u[14:16]),
                                  float(u[17:-1])) for u in utc], strict=True)
    g = sat.at(ts.utc(list(y), list(mo), list(d), list(hh), list(mi), list(ss)))
    r, v = g.position.m.T, g.velocity.m_per_s.T
    x = r / np.linalg.norm(r, axis=1, keepdims=True)
    z = np.cross(r, v)
    z /= np.linalg.norm(z, axis=1, keepdims=True)
    R_IO = np.stack([x, np.cross(z, x), z], axis=2)          # columns: the orbital axes in GCRS
    q = np.asarray(doc["attitude_history"]["q"])
    R_OB = Rotation.from_quat(np.column_stack([q[:, 1:], q[:, 0]]))   # the body axes in O (docs/design.md: A = R^T)
    return Rotation.from_matrix(R_IO) * R_OB


def test_inertial_attitude_matches_skyfields_orbital_frame(run):
    _, seg = _read(run["aem"])
    states = seg.data.attitude_states_numpy
    want = _skyfield_attitude(run["doc"], seg.data.attitude_states_epochs)
    got = Rotation.from_quat(states[:, :4])                   # scalar last, as 504.0-B-2 writes it
    err_deg = np.degrees((want.inv() * got).magnitude())
    assert err_deg.max() < CHAIN_DEG, err_deg.max()


def test_inertial_rates_match_the_rotation_between_consecutive_attitudes(run):
    # the body rate in body axes is the rotation vector of R_k^-1 R_k+1 over the step; it
    # matches the mean of the written rates at both ends up to terms in the change of the
    # rate over a step (tolerance: a tenth of its largest change, 0.0056 deg/s here, against
    # 0.0015 deg/s measured). Rates relative to the orbital frame instead would be off by
    # the orbital rate, 0.063 deg/s.
    _, seg = _read(run["aem"])
    states = seg.data.attitude_states_numpy
    R = _skyfield_attitude(run["doc"], seg.data.attitude_states_epochs)
    step = np.diff(run["doc"]["attitude_history"]["t_s"])
    w_chain = np.degrees((R[:-1].inv() * R[1:]).as_rotvec()) / step[:, None]
    w_file = 0.5 * (states[:-1, 4:] + states[1:, 4:])
    tolerance = 0.1 * np.abs(np.diff(states[:, 4:], axis=0)).max()
    assert np.abs(w_chain - w_file).max() < tolerance


def test_consecutive_inertial_quaternions_do_not_jump_sign(run):
    # truth: q and -q are one attitude; a component-wise interpolation needs neighbours on one side
    q = np.asarray(run["doc"]["attitude_history"]["q_BI"])
    assert np.all(np.einsum("ij,ij->i", q[1:], q[:-1]) > 0)
    flipped = q * np.where(np.arange(len(q)) % 3 == 1, -1.0, 1.0)[:, None]
    np.testing.assert_allclose(quaternion_continuous(flipped), q, atol=0)


# --------------------------------------------------------------------------
# the free tumbler: no absolute inertial orientation


def test_tumbler_result_says_it_has_no_inertial_orientation(tumbler_doc):
    h = tumbler_doc["attitude_history"]
    assert h["q_frame"] == "inertial-sun" and h["q_BI"] is None and h["absolute_inertial_orientation"] is False
    assert "no absolute inertial orientation" in h["note"] and h["utc_nominal"] is True
    # a BIRDS export has relative times: the session's date at 00:00 UTC plus the session's seconds
    assert h["utc"][0] == "2020-10-23T01:13:20.000000Z"


def test_tumbler_aem_is_in_its_own_frame_never_gcrf(tumbler_doc, tmp_path, capsys):
    p = tmp_path / "t.json"
    p.write_text(json.dumps(tumbler_doc))
    assert main(["export", str(p), "--aem", str(tmp_path / "t.aem")]) == 0
    aem, seg = _read(tmp_path / "t.aem")
    assert seg.metadata.ref_frame_a == "INERTIAL_SUN"
    comments = " ".join(seg.metadata.comment)
    assert "NOT GCRF" in comments and "no absolute inertial orientation" in comments and "NOMINAL" in comments
    np.testing.assert_allclose(_scalar_first(seg.data.attitude_states_numpy), tumbler_doc["attitude_history"]["q"],
                               rtol=0, atol=ROUND_TRIP)
    capsys.readouterr()
    for frame in ("gcrs", "orbital"):
        assert main(["export", str(p), "--aem", str(tmp_path / "x.aem"), "--frame", frame]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--frame" in err[0] and "INERTIAL_SUN" in err[0], err
    assert not (tmp_path / "x.aem").exists()


# --------------------------------------------------------------------------
# the command line: one line naming the file or the option, exit 2


def _one_line_error(capsys, argv):
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        raise SystemExit(main(argv))
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 2 and len(err) == 1 and "Traceback" not in err[0], err
    return err[0]


def test_export_of_a_missing_result_names_the_file(tmp_path, capsys):
    line = _one_line_error(capsys, ["export", str(tmp_path / "nope.json"), "--aem", str(tmp_path / "a.aem")])
    assert "nope.json" in line and "not found" in line


def test_export_with_a_bad_frame_names_the_option(run, tmp_path, capsys):
    line = _one_line_error(capsys, ["export", str(run["dir"] / "r.json"), "--aem", str(tmp_path / "a.aem"),
                                    "--frame", "itrf"])
    assert "--frame" in line and "itrf" in line


def test_export_of_an_old_result_without_time_tags_names_the_key(run, tmp_path, capsys):
    doc = json.loads((run["dir"] / "r.json").read_text())
    del doc["attitude_history"]["utc"]
    p = tmp_path / "old.json"
    p.write_text(json.dumps(doc))
    line = _one_line_error(capsys, ["export", str(p), "--aem", str(tmp_path / "a.aem")])
    assert "old.json" in line and "attitude_history.utc" in line


@pytest.mark.parametrize("command", ["export", "reconstruct"])
def test_an_aem_in_a_missing_folder_is_refused_before_any_work(run, tmp_path, capsys, command):
    target = tmp_path / "no-such-folder" / "a.aem"
    first = str(run["dir"] / "r.json") if command == "export" else str(run["case"])
    out = tmp_path / "r.json"
    extra = ["--out", str(out), "--quiet"] if command == "reconstruct" else []
    line = _one_line_error(capsys, [command, first, "--aem", str(target), *extra])
    assert "--aem" in line and str(target) in line and "does not exist" in line
    assert not out.exists()         # refused before the fit


# --------------------------------------------------------------------------
# the app's download


class _Session:
    """The session texts the Result tab's downloads call."""

    def __init__(self, doc=None):
        self.doc = doc

    def result_json(self):
        return "{}"

    history_csv = case_toml = result_json

    def aem_text(self):
        from workbench.methods.export import result_aem
        return result_aem(self.doc)


def test_the_result_tab_offers_the_aem_beside_the_other_downloads(run):
    r = reconstruct(load_case(run["case"]))
    tab = ResultTab(_Session(r.to_json()))
    assert tab.w_dl_aem.disabled and tab.w_dl_aem.label.startswith("Attitude AEM")
    assert tab.w_dl_aem in tab._layout.select(type(tab.w_dl_aem))
    tab.show(r)
    assert not tab.w_dl_aem.disabled and tab.w_dl_aem.filename == "aist-like.aem"
    text = tab.w_dl_aem.callback().getvalue()
    aem = ccsds_ndm.Aem.from_str(text)
    assert aem.segments[0].metadata.ref_frame_a == "GCRF"
    tab.mark_stale("population 20 -> 40")
    assert not tab.w_dl_aem.disabled and "previous run" in tab.w_dl_aem.label
    tab.clear()
    assert tab.w_dl_aem.disabled


def test_object_id_is_the_international_designator_of_the_tle(run):
    # truth: BEESAT-3 (NORAD 39134) flew from the Bion-M No. 1 launch, COSPAR 2013-015E
    from workbench.methods.export import result_aem
    lines = (ROOT / "data" / "orbits" / "somp-39134-2014-01-30.tle").read_text().splitlines()
    doc = json.loads(json.dumps(run["doc"]))
    doc["case"]["orbit"]["tle"] = [ln for ln in lines if ln[:2] in ("1 ", "2 ")]
    aem = ccsds_ndm.Aem.from_str(result_aem(doc))
    assert aem.segments[0].metadata.object_id == "2013-015E"
