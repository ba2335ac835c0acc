"""The ``workbench`` command line as a user meets it: usage, help, the exit
statuses and the one-line refusals of bad options and paths.

The truths: argparse's own output (usage, help), the case reader's verdict
on the same settings in a case file (the options' ranges), the result JSON's
own noise-floor verdict (exit status 0 or 3) and the result JSON's attitude
history (the ``--history`` CSV). Fits are tiny (one generation of five
members, one run) so each test takes seconds.
"""

import argparse
import json
import tempfile
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import tomli_w

import workbench.methods
from workbench import cli
from workbench.cli import main
from workbench.core.errors import InputError
from workbench.io.case import load_case
from workbench.methods.tumbler import settings_from_case

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "data" / "aist-like" / "case.toml"
#: One DE generation of five members, no restart: seconds, not minutes.
TINY = ("--max-generations", "1", "--population", "5", "--restarts", "0", "--quiet")
#: The same for method S, whose Sun-vector start would need no DE at all.
TINY_DE = (*TINY, "--start", "de")


def run(capsys, *argv):
    """``workbench ARGV`` in this process: (exit status, stdout, stderr lines)."""
    rc = main([str(a) for a in argv])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err.strip().splitlines()


def sample_case_file(tmp_path, **de):
    """The sample case in ``tmp_path`` (its telemetry by absolute path), with ``[de]`` keys changed."""
    doc = tomllib.loads(SAMPLE.read_text())
    doc["telemetry"]["file"] = str(SAMPLE.parent / "telemetry.csv")
    doc["de"].update(de)
    path = tmp_path / "case.toml"
    path.write_text(tomli_w.dumps(doc))
    return path


class FitStarted(Exception):
    """Raised by the stand-in of the fit: the command got past its checks."""


@pytest.fixture()
def no_fit(monkeypatch):
    """Replace the fit by a stand-in that records the case it was given and stops."""
    seen = []

    def fake(case, **kwargs):
        seen.append(case)
        raise FitStarted

    monkeypatch.setattr(workbench.methods, "reconstruct", fake)
    return seen


@pytest.fixture()
def no_case_read(monkeypatch):
    """Fail the test if the command reads its case (the first step of any work)."""
    def fail(*a, **k):
        raise AssertionError("the command read its case before checking its paths")
    monkeypatch.setattr(cli, "load_case", fail)


def unwritable_folder():
    """A folder where not even root may create a file: Linux's /sys (the project's CI and
    development machines are Linux; elsewhere the test fails rather than pass unchecked)."""
    try:
        fd, p = tempfile.mkstemp(dir="/sys")
    except OSError:
        return Path("/sys")
    Path(p).unlink()
    pytest.fail("/sys accepts new files here: this test needs a folder no user may write to")


# ---------------------------------------------------------------- usage and help

def test_workbench_alone_prints_its_usage_and_exits_2(capsys):
    rc, out, err = run(capsys)
    assert rc == 2 and out == ""
    text = "\n".join(err)
    assert err[0].startswith("usage: workbench")
    for command in ("simulate", "reconstruct", "montecarlo", "report", "serve", "samples"):
        assert f"    {command}" in text, command


def _commands():
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return list(sub.choices)


@pytest.mark.parametrize("command", _commands())
def test_every_command_help_ends_with_an_example(capsys, command):
    with pytest.raises(SystemExit) as e:
        main([command, "--help"])
    assert e.value.code == 0
    lines = capsys.readouterr().out.rstrip().splitlines()
    # the last paragraph: "example:" / "examples:" and indented command lines of this command
    head = max(i for i, line in enumerate(lines) if line in ("example:", "examples:"))
    body = lines[head + 1:]
    assert body and all(line.startswith(f"  workbench {command}") for line in body), lines[head:]


def test_reconstruct_help_gives_the_exit_statuses(capsys):
    with pytest.raises(SystemExit):
        main(["reconstruct", "--help"])
    out = capsys.readouterr().out
    for line in ("  0    the fit reached the noise floor", "  2    bad input",
                 "  3    the fit did not reach the noise floor (the result is still written)", "  130  interrupted"):
        assert line in out


# ---------------------------------------------------------------- paths, before any work

#: (command line before the path, where the path is, its name, why it is refused)
PATH_CASES = [
    (["reconstruct", SAMPLE, "--out"], "missing", "r.json", "does not exist"),
    (["reconstruct", SAMPLE, "--report"], "missing", "r.html", "does not exist"),
    (["reconstruct", SAMPLE, "--history"], "missing", "h.csv", "does not exist"),
    (["reconstruct", SAMPLE, "--out"], "read-only", "r.json", "not writable"),
    (["reconstruct", SAMPLE, "--history"], "read-only", "h.csv", "not writable"),
    (["reconstruct", SAMPLE, "--out"], "/dev/null", "r.json", "not a folder"),
    (["reconstruct", SAMPLE, "--out"], "tmp", "", "is a folder"),
    (["simulate", SAMPLE, "--out"], "read-only", "sim", "not writable"),
    (["simulate", SAMPLE, "--out"], "/dev/null", "sim", "not a folder"),
    (["montecarlo", SAMPLE, "--runs", "1", "--out"], "missing", "mc.parquet", "does not exist"),
    (["montecarlo", SAMPLE, "--runs", "1", "--out"], "read-only", "mc.parquet", "not writable"),
    (["report", "mc.parquet", "--out"], "read-only", "report", "not writable"),
]


@pytest.mark.parametrize("argv, where, name, why", PATH_CASES,
                         ids=[f"{c[0][0]}-{c[0][-1]}-{c[1]}" for c in PATH_CASES])
def test_an_unwritable_output_is_refused_first_naming_the_option_and_path(tmp_path, capsys, no_case_read,
                                                                          no_fit, argv, where, name, why):
    folder = {"missing": tmp_path / "no-such-folder", "/dev/null": Path("/dev/null"), "tmp": tmp_path}.get(where)
    path = folder / name if folder is not None else unwritable_folder() / name
    option = argv[-1]
    rc, out, err = run(capsys, *argv, path)
    assert rc == 2 and len(err) == 1, err
    # the path as the user gave it, never the temporary file of the atomic write
    assert err[0].startswith(f"workbench: error: {option} {path}: ") and why in err[0], err[0]
    assert ".tmp" not in err[0] and "write-test" not in err[0]
    assert not no_fit


def test_a_missing_telemetry_file_names_the_option(tmp_path, capsys, no_fit):
    nope = tmp_path / "nope.csv"
    rc, out, err = run(capsys, "reconstruct", SAMPLE, "--telemetry", nope, "--out", tmp_path / "r.json")
    assert rc == 2 and err == [f"workbench: error: --telemetry {nope}: no such file"]
    assert not no_fit


# ---------------------------------------------------------------- search options

@pytest.mark.parametrize("option, key, given, case_value", [
    ("--population", "population", 4, 4), ("--population", "population", 0, 0),
    ("--population", "population", 5, 5),
    ("--max-generations", "max_generations", 0, 0), ("--max-generations", "max_generations", 1, 1),
    ("--seed", "seed", -1, -1), ("--seed", "seed", 0, 0),
    # N further runs after the first: the case key counts every run
    ("--restarts", "restarts", -1, 0), ("--restarts", "restarts", 0, 1),
])
def test_option_ranges_are_the_case_files_and_errors_name_the_option(tmp_path, capsys, no_fit, option, key,
                                                                     given, case_value):
    # truth: the case reader's verdict on the same setting in a case file
    try:
        load_case(sample_case_file(tmp_path, **{key: case_value}))
        valid = True
    except InputError:
        valid = False
    argv = ["reconstruct", SAMPLE, option, str(given), "--out", tmp_path / "r.json", "--quiet"]
    if valid:
        with pytest.raises(FitStarted):
            main([str(a) for a in argv])
        assert getattr(no_fit[0].de, key) == case_value
    else:
        rc, out, err = run(capsys, *argv)
        assert rc == 2 and len(err) == 1 and err[0].startswith(f"workbench: error: {option} {given}: "), err
        assert "[de]" not in err[0]
        assert not no_fit


def test_search_options_set_the_case(tmp_path, no_fit):
    with pytest.raises(FitStarted):
        main(["reconstruct", str(SAMPLE), "--population", "7", "--max-generations", "3", "--restarts", "0",
              "--seed", "9", "--out", str(tmp_path / "r.json")])
    de = no_fit[0].de
    assert (de.population, de.max_generations, de.restarts, de.seed) == (7, 3, 1, 9)


def test_the_start_option_sets_the_case_and_a_bad_one_is_named(tmp_path, capsys, no_fit):
    with pytest.raises(FitStarted):
        main(["reconstruct", str(SAMPLE), "--start", "de", "--out", str(tmp_path / "r.json")])
    assert no_fit[0].de.start == "de"
    with pytest.raises(SystemExit) as e:        # argparse's own refusal of a choice
        main(["reconstruct", str(SAMPLE), "--start", "sunvector", "--out", str(tmp_path / "r.json")])
    err = capsys.readouterr().err
    assert e.value.code == 2 and "--start" in err and "sun-vector" in err, err
    for sample in ("birds-uguisu", "gnss-demo"):       # the free tumbler and method G have no such start
        rc, out, err = run(capsys, "reconstruct", sample, "--start", "de", "--out", tmp_path / "r.json")
        assert rc == 2 and len(err) == 1 and err[0].startswith("workbench: error: --start de: "), err
    assert len(no_fit) == 1


def test_search_options_set_the_free_tumblers_own_keys(tmp_path, no_fit):
    # truth: the free tumbler's reader of [tumbler] (the bundled case gives restarts and seed there)
    with pytest.raises(FitStarted):
        main(["reconstruct", "birds-uguisu", "--population", "7", "--max-generations", "3", "--restarts", "1",
              "--seed", "9", "--out", str(tmp_path / "r.json")])
    s = settings_from_case(no_fit[0])
    assert (s.population, s.max_generations, s.restarts, s.seed) == (7, 3, 2, 9)


def test_restarts_with_the_one_run_strategy_is_refused(tmp_path, capsys, no_fit):
    case = sample_case_file(tmp_path, strategy="published")
    rc, out, err = run(capsys, "reconstruct", case, "--restarts", "2", "--out", tmp_path / "r.json")
    assert rc == 2 and len(err) == 1 and err[0].startswith("workbench: error: --restarts 2: "), err
    assert not no_fit


# ---------------------------------------------------------------- exit status of a fit

def test_a_fit_above_the_noise_floor_exits_3_and_writes_its_result(tmp_path, capsys):
    # one generation of five members (one run, no polish) cannot find the
    # minimum: the result's own verdict is "not reached"
    case = sample_case_file(tmp_path, strategy="published", polish=False)
    out, hist = tmp_path / "r.json", tmp_path / "attitude.csv"
    rc, stdout, err = run(capsys, "reconstruct", case, *TINY_DE, "--out", out, "--history", hist)
    doc = json.loads(out.read_text())
    assert doc["noise_floor_reached"] is False and doc["noise_floor_p"] < doc["noise_floor_level"]
    assert doc["generations"] == 1 and doc["case"]["de"]["restarts"] == 1
    assert rc == 3
    assert len(err) == 1 and "noise floor" in err[0] and str(out) in err[0], err
    # the history CSV is the result's attitude history (truth: the result JSON)
    table = pd.read_csv(hist)
    np.testing.assert_allclose(table["t_s"], doc["attitude_history"]["t_s"], rtol=1e-12)
    np.testing.assert_allclose(table[["q0", "q1", "q2", "q3"]], doc["attitude_history"]["q"], rtol=1e-12)


def test_a_fit_at_the_noise_floor_exits_0(tmp_path, capsys):
    # the sample telemetry was simulated from [truth] with its noise_sigma_a:
    # with every parameter at the truth and wx in a 1e-4 deg/s box about it,
    # the residuals are the noise and the fit is at the floor
    doc = tomllib.loads(SAMPLE.read_text())
    truth = doc["truth"]
    doc["parameters"] = {n: {"value": v} for n, v in truth.items()}
    doc["parameters"]["wx"] = {"bounds": [truth["wx"] - 1e-4, truth["wx"] + 1e-4]}
    doc["telemetry"]["file"] = str(SAMPLE.parent / "telemetry.csv")
    doc["de"].update(strategy="published", polish=False)
    case = tmp_path / "case.toml"
    case.write_text(tomli_w.dumps(doc))
    out = tmp_path / "r.json"
    rc, stdout, err = run(capsys, "reconstruct", case, *TINY_DE, "--out", out)
    result = json.loads(out.read_text())
    assert result["noise_floor_reached"] is True and result["noise_floor_p"] >= result["noise_floor_level"]
    assert rc == 0 and err == []


@pytest.mark.parametrize("sample, reached", [
    # method G takes about 5 s (its scan about the antenna axis): the full tier
    pytest.param("gnss-demo", lambda doc: doc["noise_floor_reached"], marks=pytest.mark.slow, id="gnss"),
    # the free tumbler's floor: its residuals at the telemetry's quantisation noise
    pytest.param("birds-uguisu", lambda doc: doc["noise_floor_p"] >= doc["noise_floor_level"], id="tumbler"),
])
def test_methods_g_and_the_free_tumbler_exit_3_above_their_floor(tmp_path, capsys, sample, reached):
    out = tmp_path / "r.json"
    rc, stdout, err = run(capsys, "reconstruct", sample, *TINY, "--out", out)
    assert reached(json.loads(out.read_text())) is False
    assert rc == 3 and len(err) == 1 and "noise floor" in err[0]
