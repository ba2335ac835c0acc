"""``docs/formats.md`` and the case reader agree.

The page's case-key reference is generated from ``workbench.io.case.CASE_KEYS``
by ``scripts/make_formats_doc.py``; these tests fail when the page is stale,
when a key the reader accepts is missing from it, when an example case uses
a key outside the table, or when the table's defaults and allowed values are
not what the reader does.
"""

import importlib.util
import re
import tomllib
from dataclasses import fields
from pathlib import Path

import pytest

from workbench.core.errors import InputError
from workbench.io import case as case_module
from workbench.io.case import (
    CASE_KEYS,
    CASE_TABLES,
    PARAMETERS,
    DESettings,
    Text,
    case_from_dict,
    case_keys_markdown,
    load_case,
)

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "formats.md"
RUN = "run `.venv/bin/python scripts/make_formats_doc.py` to regenerate it"


def _script():
    spec = importlib.util.spec_from_file_location("make_formats_doc", ROOT / "scripts" / "make_formats_doc.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _block():
    return _script().split_page(PAGE.read_text(encoding="utf-8"))[1]


def _sections(block):
    """Generated block -> {table: its text}, split at the ``#### `[table]``` headings."""
    parts = re.split(r"^#### `\[(\w+)\]`$", block, flags=re.MULTILINE)
    return dict(zip(parts[1::2], parts[2::2], strict=True))


def test_generated_block_is_current():
    block = _block()
    assert block == _script().generated_block(), f"docs/formats.md's case-key reference is out of date: {RUN}"
    assert block.strip() == case_keys_markdown().strip()


def test_every_accepted_key_is_on_the_page():
    sections = _sections(_block())
    # the reader's own unknown-key check (what it accepts)
    accepted = case_module._KEYS
    assert list(sections) == list(accepted), f"tables on the page differ from the reader's: {RUN}"
    for table, names in accepted.items():
        text = sections[table]
        for name in sorted(names):
            if table == "truth":
                ok = f"`{name}`" in text
            else:
                ok = re.search(rf"^\| `{re.escape(name)}` \|", text, flags=re.MULTILINE) is not None
            assert ok, f"[{table}].{name} is accepted by the reader but not in docs/formats.md: {RUN}"


def test_the_table_is_the_reader():
    assert set(case_module._KEYS) == set(CASE_KEYS) == set(CASE_TABLES)
    for table, keys in CASE_KEYS.items():
        assert case_module._KEYS[table] == {k.name for k in keys}
        assert len({k.name for k in keys}) == len(keys), f"[{table}] lists a key twice"
        for k in keys:
            for cell in (k.name, k.type, k.unit, k.meaning, str(k.default)):
                assert "|" not in cell and "\n" not in cell, f"[{table}].{k.name} would break the Markdown table"
    assert {k.name for k in CASE_KEYS["parameters"]} == set(PARAMETERS)
    assert {k.name for k in CASE_KEYS["truth"]} == set(PARAMETERS)
    assert [k.unit for k in CASE_KEYS["parameters"]] == [spec.unit for spec in PARAMETERS.values()]


@pytest.mark.parametrize("path", sorted((ROOT / "data").glob("*/*.toml")), ids=lambda p: f"{p.parent.name}/{p.name}")
def test_example_cases_use_documented_keys(path):
    doc = tomllib.loads(path.read_text(encoding="utf-8"))
    for table, body in doc.items():
        assert table in CASE_KEYS, f"{path}: table [{table}] is not in CASE_KEYS (docs/formats.md)"
        for key in body:
            assert key in {k.name for k in CASE_KEYS[table]}, \
                f"{path}: [{table}].{key} is not in CASE_KEYS (docs/formats.md)"
    load_case(path)     # and the reader accepts them


def test_page_example_is_a_valid_case():
    text = PAGE.read_text(encoding="utf-8")
    examples = re.findall(r"```toml\n(.*?)```", text, flags=re.DOTALL)
    assert examples, "docs/formats.md has no TOML example"
    for example in examples:
        c = case_from_dict(tomllib.loads(example), base_dir=ROOT / "data" / "aist-like")
        assert c.telemetry_file == (ROOT / "data" / "aist-like" / "telemetry.csv").resolve()


def _default(table, name):
    d = next(k.default for k in CASE_KEYS[table] if k.name == name)
    assert not isinstance(d, Text) and d is not None, f"[{table}].{name} has no value default"
    return d


def test_defaults_are_what_the_reader_applies():
    c = case_from_dict({})
    got = {
        ("case", "name"): c.name, ("case", "method"): c.method, ("case", "step_s"): c.step_s,
        ("case", "frame"): c.frame,
        ("spacecraft", "imax_a"): float(c.imax_a[0]), ("spacecraft", "panels"): c.panels.tolist(),
        ("spacecraft", "antenna_axis"): c.antenna_axis.tolist(),
        ("spacecraft", "antenna_half_angle_deg"): c.antenna_half_angle_deg,
        ("spacecraft", "center_of_pressure_m"): c.center_of_pressure_m.tolist(),
        ("model", "albedo"): c.albedo, ("model", "albedo_profile"): c.albedo_profile,
        ("model", "shadow"): c.shadow, ("model", "torques"): list(c.torques),
        ("model", "magnetic_field"): c.magnetic_field,
        ("telemetry", "time_column"): c.time_column, ("telemetry", "max_gap_s"): c.max_gap_s,
        ("telemetry", "format"): c.telemetry_format, ("telemetry", "sampling_s"): c.sampling_s,
        ("gnss", "constellations"): c.constellations,
        ("gnss", "grazing_altitude_km"): c.grazing_altitude_m / 1e3, ("gnss", "loss_of_lock"): c.loss_of_lock,
        ("gnss", "axis_estimator"): c.axis_estimator, ("gnss", "objective"): c.gnss_objective,
        ("gnss", "edge_width_deg"): c.edge_width_deg,
    }
    for (table, name), value in got.items():
        assert _default(table, name) == value, \
            f"[{table}].{name}: the table says {_default(table, name)!r}, the reader applies {value!r}"
    assert c.start is None and c.duration_s is None and c.telemetry_file is None and c.window_s is None
    assert c.noise_sigma_a is None and c.tle is None and c.state is None
    assert c.panel_columns == [f"I{i}" for i in range(1, 7)]


def test_de_keys_are_the_settings():
    de = {k.name: k for k in CASE_KEYS["de"]}
    assert list(de) == [f.name for f in fields(DESettings)]
    words = {"int": "integer", "float": "number", "bool": "boolean", "str": "string"}
    for f in fields(DESettings):
        assert de[f.name].default == f.default, f"[de].{f.name}"
        assert de[f.name].type.startswith(words[f.type]), f"[de].{f.name} is {f.type}"


def test_tumbler_keys_are_the_free_tumblers():
    from workbench.methods.tumbler import settings as tumbler
    keys = {k.name: k for k in CASE_KEYS["tumbler"]}
    assert set(keys) == tumbler._TUMBLER_KEYS
    s = tumbler.TumblerSettings()
    for name, k in keys.items():
        if name in tumbler.NONLINEAR:
            lo, hi = tumbler.NONLINEAR[name].bounds
            assert f"[{lo:g}, {hi:g}]" in k.default.text, f"[tumbler].{name}"
        elif not isinstance(k.default, Text):
            want = getattr(s, name)
            assert list(want) == k.default if isinstance(want, tuple) else want == k.default, f"[tumbler].{name}"
    c = case_from_dict({"case": {"frame": "inertial-sun"}, "de": {"seed": 7}})
    assert tumbler.settings_from_case(c).seed == 7 and keys["seed"].default == Text("[de].seed")


def _read(table, name, value):
    """Read a one-key document as the reader (and, for [tumbler], the free tumbler) does."""
    from workbench.methods.tumbler import settings_from_case
    if table == "tumbler":
        return settings_from_case(case_from_dict({"case": {"frame": "inertial-sun"}, "tumbler": {name: value}}))
    return case_from_dict({table: {name: value}})


def test_allowed_values_are_the_readers():
    for table, keys in CASE_KEYS.items():
        for k in keys:
            if not k.choices:
                continue
            if k.type.startswith("list"):      # [model].torques: gravity and any of the others
                for value in k.choices:
                    _read(table, k.name, sorted({"gravity", value}))
                with pytest.raises(InputError):
                    _read(table, k.name, ["gravity", "no-such-value"])
                continue
            for value in k.choices:
                _read(table, k.name, value)
            with pytest.raises(InputError):
                _read(table, k.name, "no-such-value")
