"""Telemetry and GNSS log files (``docs/formats.md``) and the preprocessing of method S
(``docs/design.md``, section 5: smoothing spline, uniform grid, gaps).

Truths used: the text written into the test files (every validation case
must name file, row and column); scipy's own smoothing spline
(``make_smoothing_spline``) and its dense hat matrix for the spline
arithmetic; and, for the smoothing quality, a noise-free panel-current
signal plus white noise of known sigma generated here (the truth is the
signal and the noise we added).
"""

import io
import os
from datetime import UTC, datetime, timedelta

import numpy as np
import pytest
from scipy.interpolate import make_smoothing_spline
from scipy.spatial.transform import Rotation

from workbench.core.constellations import normalize_satellite_id
from workbench.core.errors import InputError
from workbench.io.gnss_log import read_gnss_log, write_gnss_log
from workbench.io.smoothing import (
    _SmoothingProblem,
    estimate_noise_sigma_differences,
    smooth_and_resample,
    smooth_spline,
)
from workbench.io.telemetry_csv import Telemetry, read_telemetry_csv, write_telemetry_csv

EPOCH = datetime(2013, 5, 16, 21, 13, tzinfo=UTC)
COLS = ["I1", "I2", "I3", "I4", "I5", "I6"]


def iso(seconds):
    return (EPOCH + timedelta(seconds=seconds)).strftime("%Y-%m-%dT%H:%M:%SZ")


def table(rows, header="time,I1,I2,I3,I4,I5,I6"):
    return header + "\n" + "\n".join(rows) + "\n"


GOOD_ROWS = [f"{iso(60 * i)},0.{i},0.5,{'' if i % 2 else '0.3'},"
             f"{'NaN' if i % 2 else '0.4'},0.02,-0.01" for i in range(1, 5)]


def write(tmp_path, name, text, encoding="utf-8"):
    path = tmp_path / name
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_bytes(text.encode(encoding))
    return path


def error_of(path, **kwargs):
    with pytest.raises(InputError) as info:
        read_telemetry_csv(path, **kwargs)
    message = str(info.value)
    assert "\n" not in message
    return message


# ---------------------------------------------------------------------------
# Telemetry CSV: reading good files
# ---------------------------------------------------------------------------

def test_read_good_file_blank_and_nan_cells_are_missing_samples(tmp_path):
    # Truth: the cells written above. Times exact to 1 us, values exact.
    path = write(tmp_path, "good.csv", table(GOOD_ROWS))
    tel = read_telemetry_csv(path)
    assert isinstance(tel, Telemetry)
    assert tel.columns == COLS and tel.source == str(path)
    assert tel.epoch == EPOCH + timedelta(seconds=60)          # first sample
    np.testing.assert_array_equal(tel.t_s, [0.0, 60.0, 120.0, 180.0])
    np.testing.assert_array_equal(tel.currents[:, 0], [0.1, 0.2, 0.3, 0.4])
    # I3 blank and I4 "NaN" (odd rows) are missing, I6 = -0.01 is noise
    # within the tolerance and kept as it is
    np.testing.assert_array_equal(tel.currents[:, 2], [np.nan, 0.3, np.nan, 0.3])
    np.testing.assert_array_equal(tel.currents[:, 3], [np.nan, 0.4, np.nan, 0.4])
    assert tel.currents[0, 5] == -0.01
    frame = tel.to_frame()
    assert list(frame.columns) == COLS and frame.index.name == "t_s"
    assert frame.attrs["epoch"] == tel.epoch
    np.testing.assert_array_equal(frame.index.to_numpy(), tel.t_s)
    assert str(tel.utc()[2]) == "2013-05-16T21:16:00.000000"


def test_all_nan_column_is_an_error_but_partly_blank_is_not(tmp_path):
    rows = [f"{iso(60 * i)},0.1,0.2,0.3,{'' if i else '0.4'},0.5,0.6" for i in range(3)]
    tel = read_telemetry_csv(write(tmp_path, "part.csv", table(rows)))
    assert np.isnan(tel.currents[1:, 3]).all() and tel.currents[0, 3] == 0.4


def test_time_zones_naive_and_offsets(tmp_path):
    # Truth: 23:14 at +02:00 is 21:14 UTC; a naive time is UTC.
    rows = ["2013-05-16T21:13:00Z,1,1,1,1,1,1",
            "2013-05-16T23:14:00+02:00,1,1,1,1,1,1",
            "2013-05-16 21:15:00.250,1,1,1,1,1,1",
            "2013-05-16T21:16:00+00:00,1,1,1,1,1,1"]
    tel = read_telemetry_csv(write(tmp_path, "tz.csv", table(rows)), epoch="2013-05-16T21:00:00Z")
    np.testing.assert_array_equal(tel.t_s, [780.0, 840.0, 900.25, 960.0])
    assert tel.epoch == datetime(2013, 5, 16, 21, tzinfo=UTC)


def test_plain_seconds_need_an_epoch(tmp_path):
    path = write(tmp_path, "secs.csv", table(["0,1,1,1,1,1,1", "10.5,1,1,1,1,1,1"]))
    tel = read_telemetry_csv(path, epoch=EPOCH)
    np.testing.assert_array_equal(tel.t_s, [0.0, 10.5])
    assert tel.epoch == EPOCH
    message = error_of(path)
    assert "secs.csv" in message and "row 2, column time" in message and "epoch" in message


def test_utf8_bom_is_accepted(tmp_path):
    path = write(tmp_path, "bom.csv", b"\xef\xbb\xbf" + table(GOOD_ROWS).encode())
    tel = read_telemetry_csv(path)
    assert tel.t_s.size == 4


def test_buffers_and_custom_columns():
    text = "t,Ipx,Imx\n0,0.1,0.2\n5,0.3,0.4\n"
    tel = read_telemetry_csv(io.StringIO(text), columns=["Ipx", "Imx"], time_column="t",
                             epoch=EPOCH, source="upload")
    assert tel.source == "upload" and tel.columns == ["Ipx", "Imx"]
    np.testing.assert_array_equal(tel.currents, [[0.1, 0.2], [0.3, 0.4]])
    tel = read_telemetry_csv(io.BytesIO(text.encode()), columns=["Ipx", "Imx"],
                             time_column="t", epoch=EPOCH)
    assert tel.source == "<buffer>"


# ---------------------------------------------------------------------------
# Telemetry CSV: every validation case names file, row and column
# ---------------------------------------------------------------------------

BAD_CASES = {
    # name: (file text, substrings the message must contain)
    "empty": ("", ["row 1", "empty"]),
    "header_only": ("time,I1,I2,I3,I4,I5,I6\n", ["row 2", "no data rows"]),
    "missing_columns": (table([f"{iso(0)},1,1,1,1"], "time,I1,I2,I3,I4"),
                        ["row 1", "missing column(s) I5, I6"]),
    "unknown_columns": (table([f"{iso(0)},1,1,1,1,1,1,1,2"], "time,I1,I2,I3,I4,I5,I6,Ibat,T1"),
                        ["row 1", "column Ibat", "unknown column(s) Ibat, T1"]),
    "bad_time": (table([f"{iso(0)},1,1,1,1,1,1", "2013-05-16T25:61:00Z,1,1,1,1,1,1"]),
                 ["row 3, column time", "'2013-05-16T25:61:00Z'"]),
    "unsorted": (table([f"{iso(t)},1,1,1,1,1,1" for t in (0, 60, 120, 90, 30)]),
                 ["row 5, column time", "goes back before row 4"]),
    "duplicate": (table([f"{iso(t)},1,1,1,1,1,1" for t in (0, 60, 60)]),
                  ["row 4, column time", "duplicate time", "row 3"]),
    "non_numeric": (table([f"{iso(0)},1,1,1,1,1,1", f"{iso(60)},1,1,0.3A,1,1,1"]),
                    ["row 3, column I3", "'0.3A'"]),
    "decimal_comma": (table([f'{iso(0)},1,1,1,1,"0,5",1']),
                      ["row 2, column I5", "'0,5'", "decimal point"]),
    "inf": (table([f"{iso(0)},1,1,1,1,1,1", f"{iso(60)},1,-inf,1,1,1,1"]),
            ["row 3, column I2", "infinite"]),
    "negative": (table([f"{iso(0)},1,1,1,1,1,1", f"{iso(60)},1,1,1,1,1,-0.06"]),
                 ["row 3, column I6", "-0.06", "negative"]),
    "all_blank_channel": (table([f"{iso(t)},1,1,1,,1,1" for t in (0, 60)]),
                          ["column I4", "rows 2-3", "no samples"]),
    "semicolons": ("time;I1;I2;I3;I4;I5;I6\n" + f"{iso(0)};1;1;1;1;1;1\n",
                   ["row 1", "expected comma-separated columns"]),
    "short_row": (table([f"{iso(0)},1,1,1,1,1,1", f"{iso(60)},1,1,1,1"]),
                  ["row 3, column I5", "5 cells"]),
    "empty_time": (table([f"{iso(0)},1,1,1,1,1,1", ",1,1,1,1,1,1"]),
                   ["row 3, column time", "empty"]),
}


@pytest.mark.parametrize("name", sorted(BAD_CASES))
def test_validation_message_names_file_row_and_column(tmp_path, name):
    # Truth: where the defect was written into the file.
    text, expected = BAD_CASES[name]
    message = error_of(write(tmp_path, f"{name}.csv", text))
    assert f"{name}.csv" in message
    for part in expected:
        assert part in message, (part, message)


def test_negative_tolerance_keyword(tmp_path):
    path = write(tmp_path, "neg.csv", table([f"{iso(0)},1,1,1,1,1,-0.06"]))
    tel = read_telemetry_csv(path, negative_tolerance_a=0.1)
    assert tel.currents[0, 5] == -0.06
    assert "row 2, column I6" in error_of(path, negative_tolerance_a=0.05)


def test_non_utf8_bytes_name_the_row_and_column(tmp_path):
    # A Latin-1 "micro" sign in row 4 (third data row), column I2.
    text = table([f"{iso(t)},1,1,1,1,1,1" for t in (0, 60)]
                 + [f"{iso(120)},1,5\u00b5,1,1,1,1"])
    message = error_of(write(tmp_path, "latin1.csv", text, encoding="latin-1"))
    assert "latin1.csv" in message and "row 4, column I2" in message and "UTF-8" in message


def test_missing_file_is_an_input_error(tmp_path):
    message = error_of(tmp_path / "nope.csv")
    assert "nope.csv" in message and "not found" in message


# ---------------------------------------------------------------------------
# Writing
# ---------------------------------------------------------------------------

def test_write_read_round_trip_iso_and_seconds(tmp_path):
    # Truth: the arrays written. ISO times carry ms (here us are needed for
    # 0.000123 s, so the writer switches to us); values round-trip exactly
    # (repr), NaN as blank.
    rng = np.random.default_rng(1)
    t = np.cumsum(rng.uniform(1, 100, 50))
    t[3] += 0.000123
    currents = rng.uniform(0, 0.95, (50, 6))
    currents[5, 2] = np.nan
    path = tmp_path / "out.csv"
    write_telemetry_csv(path, t, currents, COLS, EPOCH)
    first = path.read_text().splitlines()[1]
    assert first.startswith("2013-05-16T21:") and first.split(",")[0].endswith("Z")
    tel = read_telemetry_csv(path, epoch=EPOCH)
    np.testing.assert_allclose(tel.t_s, t, rtol=0, atol=0.6e-6)
    np.testing.assert_array_equal(tel.currents, currents)
    write_telemetry_csv(path, t, currents, COLS, EPOCH, time_format="seconds")
    tel = read_telemetry_csv(path, epoch=EPOCH)
    np.testing.assert_array_equal(tel.t_s, t)
    np.testing.assert_array_equal(tel.currents, currents)


def test_write_uses_milliseconds_when_enough(tmp_path):
    path = tmp_path / "ms.csv"
    write_telemetry_csv(path, [0.0, 10.5], [[0.1], [0.2]], ["I1"], EPOCH)
    lines = path.read_text().splitlines()
    assert lines == ["time,I1", "2013-05-16T21:13:00.000Z,0.1", "2013-05-16T21:13:10.500Z,0.2"]


def test_write_is_atomic(tmp_path, monkeypatch):
    # A failure at the final rename leaves the old file intact and no temp file.
    path = tmp_path / "tel.csv"
    write_telemetry_csv(path, [0.0, 1.0], [[0.1], [0.2]], ["I1"], EPOCH)
    before = path.read_bytes()

    def broken_replace(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", broken_replace)
    with pytest.raises(OSError):
        write_telemetry_csv(path, [0.0, 1.0], [[0.5], [0.6]], ["I1"], EPOCH)
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tel.csv"]
    with pytest.raises(ValueError):
        write_telemetry_csv(path, [1.0, 0.0], [[0.5], [0.6]], ["I1"], EPOCH)
    assert path.read_bytes() == before


# ---------------------------------------------------------------------------
# GNSS log
# ---------------------------------------------------------------------------

def gnss_text(rows):
    return "time,tracked\n" + "\n".join(rows) + "\n"


def test_satellite_id_normalisation():
    # docs/formats.md, satellite ids: G/E/C two-digit PRN, R + GLONASS number as written.
    assert normalize_satellite_id("G5") == "G05"
    assert normalize_satellite_id("g05") == "G05"
    assert normalize_satellite_id("E011") == "E11"
    assert normalize_satellite_id("C30") == "C30"
    assert normalize_satellite_id("R720") == "R720"
    assert normalize_satellite_id("R702K") == "R702K"
    for bad in ("X12", "G100", "G0", "G5K", "R", "12", "G05,G12"):
        with pytest.raises(ValueError):
            normalize_satellite_id(bad)


def test_gnss_round_trip_and_empty_rows_allowed(tmp_path):
    path = tmp_path / "gnss.csv"
    tracked = [["G05", "G12", "R720"], [], ["E11", "C30", "R702K"]]
    write_gnss_log(path, [0.0, 10.0, 20.0], tracked, EPOCH)
    log = read_gnss_log(path)
    assert log.tracked == tracked and log.epoch == EPOCH and log.source == str(path)
    np.testing.assert_array_equal(log.t_s, [0.0, 10.0, 20.0])
    assert log.ids() == ["C30", "E11", "G05", "G12", "R702K", "R720"]


def test_gnss_reader_normalises_ids(tmp_path):
    path = write(tmp_path, "g.csv", gnss_text([f"{iso(0)},G5  g12 r720", f"{iso(10)},E5"]))
    log = read_gnss_log(path, known_ids=["G05", "G12", "R720", "E05"])
    assert log.tracked == [["G05", "G12", "R720"], ["E05"]]


GNSS_BAD = {
    "bad_id": (gnss_text([f"{iso(0)},G05 X12"]), {}, ["row 2, column tracked", "'X12'"]),
    "comma_ids": (gnss_text([f'{iso(0)},"G05,G12"']), {},
                  ["row 2, column tracked", "separate ids with spaces"]),
    "unknown_id": (gnss_text([f"{iso(0)},G05", f"{iso(10)},G05 R799"]),
                   {"known_ids": ["G05", "R720"]}, ["row 3, column tracked", "R799"]),
    "twice": (gnss_text([f"{iso(0)},G5 G05"]), {}, ["row 2, column tracked", "twice"]),
    "unsorted": (gnss_text([f"{iso(t)},G05" for t in (0, 10, 5)]), {},
                 ["row 4, column time", "goes back"]),
    "duplicate": (gnss_text([f"{iso(t)},G05" for t in (0, 10, 10)]), {},
                  ["row 4, column time", "duplicate"]),
    "empty": ("", {}, ["row 1", "empty"]),
    "all_rows_empty": (gnss_text([f"{iso(t)}," for t in (0, 10)]), {},
                       ["column tracked", "rows 2-3", "no row tracks"]),
    "extra_column": ("time,tracked,snr\n" + f"{iso(0)},G05,40\n", {},
                     ["row 1", "column snr", "unknown"]),
}


@pytest.mark.parametrize("name", sorted(GNSS_BAD))
def test_gnss_validation_names_file_row_and_column(tmp_path, name):
    text, kwargs, expected = GNSS_BAD[name]
    path = write(tmp_path, f"{name}.csv", text)
    with pytest.raises(InputError) as info:
        read_gnss_log(path, **kwargs)
    message = str(info.value)
    assert f"{name}.csv" in message
    for part in expected:
        assert part in message, (part, message)


# ---------------------------------------------------------------------------
# Smoothing spline arithmetic against scipy
# ---------------------------------------------------------------------------

def test_reinsch_spline_and_trace_match_scipy_dense_hat_matrix():
    # Truth: scipy.interpolate.make_smoothing_spline with the same lam, fed
    # the identity to get the dense hat matrix H (its trace is the dof).
    # Irregular spacing. Tolerances: values 1e-9 A, trace 1e-8 relative.
    rng = np.random.default_rng(3)
    x = np.cumsum(rng.uniform(2, 60, 80))
    y = np.sin(x / 200) + rng.normal(0, 0.1, x.size)
    problem = _SmoothingProblem(x, y)
    for lam in (1e-1, 1e3, 1e5, 1e8):
        g, rss, df = problem.fit(lam)
        ref = make_smoothing_spline(x, np.c_[y, np.eye(x.size)], lam=lam)(x)
        np.testing.assert_allclose(g, ref[:, 0], rtol=0, atol=1e-9)
        assert df == pytest.approx(np.trace(ref[:, 1:]), rel=1e-8)
        assert rss == pytest.approx(np.sum((y - ref[:, 0]) ** 2), rel=1e-8)
    spline, g, lam, df = smooth_spline(x, y, lam=1e4)
    xx = np.linspace(x[0], x[-1], 777)
    np.testing.assert_allclose(spline(xx), make_smoothing_spline(x, y, lam=1e4)(xx),
                               rtol=0, atol=1e-9)


def test_gcv_choice_is_the_brute_force_gcv_minimum():
    # Truth: GCV = m RSS / (m - tr H)^2 evaluated with scipy's dense hat
    # matrix on a fine lam grid; our lam must score within 0.5 % of the best.
    rng = np.random.default_rng(5)
    x = np.arange(120) * 20.0
    y = np.maximum(0, np.cos(x / 300)) + rng.normal(0, 0.02, x.size)
    _, _, lam, _ = smooth_spline(x, y)

    def gcv(lam_):
        fit = make_smoothing_spline(x, np.c_[y, np.eye(x.size)], lam=lam_)(x)
        return x.size * np.sum((y - fit[:, 0]) ** 2) / (x.size - np.trace(fit[:, 1:])) ** 2

    best = min(gcv(l_) for l_ in 10.0 ** np.arange(-1, 9, 0.1))
    assert gcv(lam) <= best * 1.005


def test_difference_estimator_on_pure_noise_within_5_percent():
    # Truth: the white noise added (sigma 0.02), irregular sampling,
    # m = 3000 (correlated pseudo-residuals): about 1.5 % standard error.
    rng = np.random.default_rng(8)
    t = np.cumsum(rng.uniform(1, 9, 3000))
    y = 0.3 + rng.normal(0, 0.02, t.size)
    assert estimate_noise_sigma_differences(t, y) == pytest.approx(0.02, rel=0.05)


# ---------------------------------------------------------------------------
# Smoothing quality on panel-like signals of known truth
# ---------------------------------------------------------------------------

NORMALS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)


def panel_currents(t, rate_deg_s, imax=0.95):
    """Noise-free currents of six panels of a body spinning at a constant
    rate about a fixed inertial axis, Sun fixed: Imax max(0, n . S_B)
    (``docs/design.md``, section 5, without albedo; |cos| shapes clipped at zero)."""
    axis = np.array([0.3, 0.5, 0.81])
    axis /= np.linalg.norm(axis)
    body_to_inertial = Rotation.from_rotvec(np.radians(rate_deg_s) * t[:, None] * axis)
    sun = np.array([1.0, 0.2, -0.1])
    sun /= np.linalg.norm(sun)
    sun_B = body_to_inertial.inv().apply(sun)
    return imax * np.maximum(0.0, sun_B @ NORMALS.T)


def noisy(t, rate_deg_s, sigma, seed):
    truth = panel_currents(t, rate_deg_s)
    return truth, truth + np.random.default_rng(seed).normal(0, sigma, truth.shape)


def test_5s_sampling_rms_reduced_1p8x_and_sigma_within_20_percent():
    # Aist-like rate (0.35 deg/s, docs/design.md, section 1) sampled every 5 s over
    # 68 min, noise 0.01 A. Truth: the signal and the noise added here.
    # Measured: grid RMS error 0.42 sigma (2.4x below the raw noise), sigma
    # estimates within 8 % per channel over 10 noise realisations.
    sigma = 0.01
    t = np.arange(0.0, 4080.0 + 1e-9, 5.0)
    truth, y = noisy(t, 0.35, sigma, seed=11)
    res = smooth_and_resample(t, y)
    assert res.mask.all() and res.resolved.all()
    err = res.values - panel_currents(res.t_grid, 0.35)
    assert np.sqrt(np.mean(err ** 2)) < sigma / 1.8
    np.testing.assert_allclose(res.noise_sigma, sigma, rtol=0.2)


def test_60s_sampling_slow_tumble_rms_reduced_and_sigma_within_20_percent():
    # 60 s sampling over 68 min (69 samples per panel) of a 0.1 deg/s tumble,
    # noise 0.01 A. Truth: the signal and the noise added. With ~40 residual
    # dof per channel a sigma estimate scatters by 1/sqrt(2*40) = 11 %, so
    # the 20 % bound is applied to the six-channel RMS and 45 % per channel.
    # Measured over 10 noise realisations: six-channel mean 0.90-1.03 sigma, grid RMS
    # error at most 0.72 sigma; at the raw sample times about 0.6 sigma.
    sigma = 0.01
    t = np.arange(0.0, 4080.0 + 1e-9, 60.0)
    truth, y = noisy(t, 0.1, sigma, seed=12)
    res = smooth_and_resample(t, y)
    grid_err = res.values - panel_currents(res.t_grid, 0.1)
    assert np.sqrt(np.mean(grid_err ** 2)) < 0.85 * sigma
    at_samples = np.stack([np.interp(t, res.t_grid, res.values[:, k]) for k in range(6)], 1)
    raw_rms = np.sqrt(np.mean((y - truth) ** 2))
    assert np.sqrt(np.mean((at_samples - truth) ** 2)) < 0.85 * raw_rms
    assert np.sqrt(np.mean(res.noise_sigma ** 2)) == pytest.approx(sigma, rel=0.2)
    np.testing.assert_allclose(res.noise_sigma, sigma, rtol=0.45)


def test_known_noise_sigma_uses_unbiased_risk_and_is_returned():
    # Truth: the noise added (0.01 A). Unbiased-risk smoothing with the true
    # sigma does as well as GCV here (grid RMS < sigma / 1.8).
    sigma = 0.01
    t = np.arange(0.0, 2000.0 + 1e-9, 5.0)
    _, y = noisy(t, 0.35, sigma, seed=13)
    res = smooth_and_resample(t, y, noise_sigma=sigma)
    np.testing.assert_array_equal(res.noise_sigma, np.full(6, sigma))
    err = res.values - panel_currents(res.t_grid, 0.35)
    assert np.sqrt(np.mean(err ** 2)) < sigma / 1.8


def test_fixed_smoothing_parameter_matches_scipy():
    # Truth: make_smoothing_spline with the same lam, evaluated on the grid.
    t = np.arange(0.0, 1000.0 + 1e-9, 7.0)
    _, y = noisy(t, 0.35, 0.01, seed=14)
    res = smooth_and_resample(t, y, grid_step_s=10.0, smoothing=5e3)
    ref = make_smoothing_spline(t, y[:, 0], lam=5e3)(res.t_grid)
    np.testing.assert_allclose(res.values[:, 0], ref, rtol=0, atol=1e-9)


def test_spikes_do_not_inflate_sigma_beyond_20_percent():
    # Five 0.2 A (20 sigma) spikes in one channel; the trimmed residual
    # estimate stays within 20 % of the noise added.
    sigma = 0.01
    t = np.arange(0.0, 4080.0 + 1e-9, 5.0)
    _, y = noisy(t, 0.35, sigma, seed=15)
    y[[100, 250, 400, 600, 700], 0] += 0.2
    res = smooth_and_resample(t, y)
    assert res.noise_sigma[0] == pytest.approx(sigma, rel=0.2)


def test_coarse_sampling_of_a_fast_tumble_is_flagged():
    # Aist-like rate at 60 s sampling: 21 deg of rotation between samples
    # with kinks at every shadow edge; no smoothing can separate noise from
    # signal. Expected behaviour: most channels flagged unresolved and their
    # sigma (the difference estimator) is an upper bound, not an
    # underestimate. Truth: the noise added (0.01 A).
    sigma = 0.01
    t = np.arange(0.0, 4080.0 + 1e-9, 60.0)
    _, y = noisy(t, 0.35, sigma, seed=16)
    res = smooth_and_resample(t, y)
    assert (~res.resolved).sum() >= 3
    assert np.all(res.noise_sigma[~res.resolved] >= sigma)


# ---------------------------------------------------------------------------
# Gaps and spans
# ---------------------------------------------------------------------------

def test_gaps_longer_than_max_gap_are_not_bridged_shorter_ones_are():
    # Channel 0 loses 600 s (> max_gap 300 s), channel 1 loses 200 s
    # (< 300 s), the others are complete. Truth: the gaps we cut.
    t = np.arange(0.0, 3000.0 + 1e-9, 20.0)
    _, y = noisy(t, 0.35, 0.01, seed=17)
    long_gap = (t > 1000) & (t < 1600)
    short_gap = (t > 2000) & (t < 2200)
    y[long_gap, 0] = np.nan
    y[short_gap, 1] = np.nan
    res = smooth_and_resample(t, y, grid_step_s=10.0, max_gap_s=300.0)
    inside_long = (res.t_grid > 1000) & (res.t_grid < 1600)
    assert not res.mask[inside_long, 0].any() and np.isnan(res.values[inside_long, 0]).all()
    assert res.mask[inside_long, 1:].all()
    inside_short = (res.t_grid > 2000) & (res.t_grid < 2200)
    assert res.mask[inside_short, 1].all()
    assert res.segments[0] == [(0.0, 1000.0), (1600.0, 3000.0)]
    assert res.segments[1] == [(0.0, 3000.0)]
    assert np.array_equal(res.mask, np.isfinite(res.values))


def test_no_grid_point_outside_the_measured_span():
    # Channel 2 starts late and ends early (NaN at both ends); a 3-sample
    # island in channel 3 is too short to smooth and is dropped.
    t = np.arange(0.0, 2000.0 + 1e-9, 15.0)
    _, y = noisy(t, 0.35, 0.01, seed=18)
    y[(t < 333) | (t > 1500), 2] = np.nan
    y[(t > 600) & (t < 1400), 3] = np.nan
    y[[50, 51, 52], 3] = 0.5                      # island at 750-780 s
    res = smooth_and_resample(t, y, grid_step_s=10.0, max_gap_s=120.0)
    assert res.t_grid[0] == 0.0 and res.t_grid[-1] <= t[-1]
    np.testing.assert_allclose(np.diff(res.t_grid), 10.0)
    for k in range(6):
        valid_t = t[np.isfinite(y[:, k])]
        tg = res.t_grid[res.mask[:, k]]
        assert tg.min() >= valid_t.min() - 1e-6 and tg.max() <= valid_t.max() + 1e-6
        covered = np.zeros(res.t_grid.size, bool)
        for lo, hi in res.segments[k]:
            covered |= (res.t_grid >= lo - 1e-6) & (res.t_grid <= hi + 1e-6)
        assert np.array_equal(covered, res.mask[:, k])
    assert res.dropped[3] == [(750.0, 780.0, 3)]
    assert not res.mask[(res.t_grid >= 740) & (res.t_grid <= 790), 3].any()
    assert res.segments[2] == [(345.0, 1500.0)]
