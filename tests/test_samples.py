"""The bundled samples: found from the package in a checkout (truth: the
repository's ``data/*/case.toml``), named on the command line by their name."""

import subprocess
import sys
from pathlib import Path

from helpers import ROOT

from workbench.cli import case_path
from workbench.io.samples import DATA_DIR, sample_case, sample_cases

CASES = sorted(p.parent.name for p in (ROOT / "data").glob("*/case.toml"))


def test_the_package_finds_the_repositorys_data_folder():
    assert DATA_DIR == (ROOT / "data").resolve()
    assert list(sample_cases()) == CASES
    assert sample_case("gnss-demo") == DATA_DIR / "gnss-demo" / "case.toml"


def test_an_unknown_sample_names_the_bundled_ones():
    try:
        sample_case("nosuch")
    except KeyError as e:
        assert "nosuch" in str(e) and all(name in str(e) for name in CASES)
    else:
        raise AssertionError("no KeyError")


def test_a_case_argument_is_a_file_first_then_a_sample_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert case_path("aist-like") == DATA_DIR / "aist-like" / "case.toml"
    (tmp_path / "aist-like").write_text("")       # a file of that name wins
    assert case_path("aist-like") == Path("aist-like")
    assert case_path("no/such/case.toml") == Path("no/such/case.toml")


def test_workbench_samples_lists_every_sample_with_its_method():
    out = subprocess.run([sys.executable, "-m", "workbench", "samples"], capture_output=True, text=True,
                         check=True, timeout=120).stdout.splitlines()
    assert [line.split()[0] for line in out] == CASES
    methods = dict(line.split()[:3:2] for line in out)
    assert methods == {"aist-like": "S", "birds-uguisu": "T", "gnss-demo": "G", "joint-demo": "S+G"}
