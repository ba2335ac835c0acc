"""Property-based bad input: hypothesis mutates valid files.

Whatever the mutation, a reader either returns a result or raises
:class:`workbench.core.errors.InputError` whose message names the source and the
place; any other exception (a traceback for the user) fails the test.
Derandomised so CI sees the same examples every run.
"""

import copy
import io
import tomllib
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from workbench.core.errors import InputError
from workbench.io.case import case_from_dict
from workbench.io.gnss_log import read_gnss_log
from workbench.io.telemetry_csv import read_telemetry_csv

ROOT = Path(__file__).resolve().parents[1]
SAMPLE_CSV = (ROOT / "data" / "aist-like" / "telemetry.csv").read_text().splitlines()[:15]
SAMPLE_CASE = tomllib.loads((ROOT / "data" / "aist-like" / "case.toml").read_text())
COLUMNS = [f"I{i}" for i in range(1, 7)]
GNSS_LOG = ["time,tracked"] + [f"2022-02-04T00:{m:02d}:00Z,G05 G12 R720 E11" for m in range(10)]
PLACE = ("row", "column", "key", "line", "byte", "empty", "file")

SETTINGS = settings(max_examples=150, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow])

cells = st.one_of(
    st.sampled_from(["", "nan", "NaN", "inf", "-inf", "1e999", "-0.5", "1200", "0,5", "abc",
                     "2013-05-16T21:13:00Z", "2013-05-16T21:13:00+03:00", "\x00", "ü", "1;2",
                     '"', "  ", "0x10", "1_0", "+", "e5", "--1"]),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.text(max_size=8))


@st.composite
def mutated_lines(draw, lines):
    """A list of lines with a few random edits: cells, rows, bytes."""
    lines = list(lines)
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.sampled_from(["cell", "drop", "dup", "swap", "insert", "truncate", "sep"]))
        i = draw(st.integers(0, len(lines) - 1))
        if kind == "cell":
            parts = lines[i].split(",")
            j = draw(st.integers(0, len(parts) - 1))
            parts[j] = draw(cells)
            lines[i] = ",".join(parts)
        elif kind == "drop" and len(lines) > 1:
            del lines[i]
        elif kind == "dup":
            lines.insert(i, lines[i])
        elif kind == "swap":
            k = draw(st.integers(0, len(lines) - 1))
            lines[i], lines[k] = lines[k], lines[i]
        elif kind == "insert":
            lines.insert(i, draw(st.text(max_size=30)))
        elif kind == "truncate":
            lines[i] = lines[i][:draw(st.integers(0, len(lines[i])))]
        elif kind == "sep":
            lines[i] = lines[i].replace(",", draw(st.sampled_from([";", "\t", " ", ",,"])))
    return lines


def check_message(e, source):
    msg = str(e)
    assert "\n" not in msg.strip(), msg
    assert msg.startswith(source), msg
    assert any(w in msg.lower() for w in PLACE) or len(msg) > len(source) + 10, msg


@SETTINGS
@given(mutated_lines(SAMPLE_CSV), st.sampled_from(["utf-8", "utf-8-sig", "latin-1", "utf-16"]))
def test_mutated_telemetry_reads_or_raises_input_error(lines, encoding):
    data = "\n".join(lines).encode(encoding, errors="replace")
    try:
        tel = read_telemetry_csv(io.BytesIO(data), COLUMNS, source="mutated.csv",
                                 max_current_a=2.0)
    except InputError as e:
        check_message(e, "mutated.csv")
        return
    # accepted: then it is what the contract promises
    assert tel.currents.shape == (len(tel.t_s), 6)
    assert (tel.t_s[1:] > tel.t_s[:-1]).all()


@SETTINGS
@given(mutated_lines(GNSS_LOG))
def test_mutated_gnss_log_reads_or_raises_input_error(lines):
    data = "\n".join(lines).encode()
    try:
        read_gnss_log(io.BytesIO(data), source="mutated_log.csv")
    except InputError as e:
        check_message(e, "mutated_log.csv")


values = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6), st.floats(),
                   st.text(max_size=6), st.lists(st.floats(), max_size=4),
                   st.dictionaries(st.text(max_size=5), st.integers(), max_size=2))


@st.composite
def mutated_case(draw):
    doc = copy.deepcopy(SAMPLE_CASE)
    for _ in range(draw(st.integers(1, 3))):
        table = draw(st.sampled_from(sorted(doc) + ["bogus"]))
        if table not in doc or not isinstance(doc[table], dict):
            doc[table] = draw(values) if draw(st.booleans()) else {}
            continue
        keys = sorted(doc[table]) + ["bogus_key"]
        key = draw(st.sampled_from(keys))
        if draw(st.integers(0, 4)) == 0:
            doc[table].pop(key, None)
        elif table == "parameters" and key in doc[table] and draw(st.booleans()):
            doc[table][key] = {draw(st.sampled_from(["bounds", "value", "valu"])): draw(values)}
        else:
            doc[table][key] = draw(values)
    return doc


@SETTINGS
@given(mutated_case())
def test_mutated_case_loads_or_raises_input_error(doc):
    try:
        case = case_from_dict(doc, source="mutated.toml", base_dir=ROOT / "data" / "aist-like")
    except InputError as e:
        check_message(e, "mutated.toml")
        return
    # accepted: every free parameter has a non-empty box
    for p in case.parameters.values():
        assert p.fixed or p.bounds[0] < p.bounds[1]
