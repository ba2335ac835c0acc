"""The CSV layer shared by the workbench's telemetry formats (``docs/formats.md``).

Reading: the file's text (UTF-8, a byte-order mark accepted, a size limit),
its split into a header and data rows numbered as a spreadsheet shows them
(the header is row 1, the first data row is row 2), the time column (ISO
8601 UTC or plain seconds from an epoch) and the current cells. Writing: the
time cells. Every problem a user can fix is raised as
:class:`~workbench.core.errors.InputError` naming the file, the row and the
column.

Times inside the library are float seconds from an absolute UTC epoch
(an aware :class:`datetime.datetime`).
"""

from __future__ import annotations

import csv
import io
import math
import os
import re
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import numpy as np

from workbench.core.errors import InputError

NUMBER = re.compile(r"^[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?$")
_INF = re.compile(r"^[+-]?inf(?:inity)?$", re.IGNORECASE)
_NAN = re.compile(r"^[+-]?nan$", re.IGNORECASE)
_MICROSECOND = timedelta(microseconds=1)


def source_name(path_or_buffer, source):
    """The name messages give the input: ``source``, else the path, else the buffer's name."""
    if source:
        return str(source)
    if isinstance(path_or_buffer, (str, os.PathLike)):
        return str(path_or_buffer)
    return str(getattr(path_or_buffer, "name", None) or "<buffer>")


def max_input_bytes() -> float:
    """Largest input file the readers accept: ``$WORKBENCH_MAX_INPUT_MB`` (default 200 MB).

    A week of 1 s telemetry of six panels is about 40 MB; a larger file is
    almost surely the wrong one, and reading it would hold the machine.
    """
    return float(os.environ.get("WORKBENCH_MAX_INPUT_MB", "200")) * 2**20


def read_text(path_or_buffer, src):
    """Return the decoded text of a path or a file-like object."""
    if isinstance(path_or_buffer, (str, os.PathLike)):
        try:
            size = os.path.getsize(path_or_buffer)
            if size > max_input_bytes():
                raise InputError(f"the file is {size / 2**20:.0f} MB, more than the "
                                 f"{max_input_bytes() / 2**20:.0f} MB limit (WORKBENCH_MAX_INPUT_MB)",
                                 src)
            data = Path(path_or_buffer).read_bytes()
        except FileNotFoundError:
            raise InputError("file not found", src) from None
        except OSError as exc:
            raise InputError(f"cannot read the file ({exc.strerror or exc})", src) from None
    else:
        data = path_or_buffer.read()
    if isinstance(data, str):
        return data[1:] if data.startswith("\ufeff") else data
    data = bytes(data)
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    elif data.startswith((b"\xff\xfe", b"\xfe\xff")):
        raise InputError("the file is UTF-16 encoded; save it as UTF-8", src, "row 1")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        pos = exc.start
        row = data.count(b"\n", 0, pos) + 1
        line_start = data.rfind(b"\n", 0, pos) + 1
        col_index = data[line_start:pos].count(b",")
        first_line = data.split(b"\n", 1)[0].decode("utf-8", errors="replace")
        names = [c.strip() for c in first_line.rstrip("\r").split(",")]
        col = names[col_index] if row > 1 and col_index < len(names) else str(col_index + 1)
        bad = data[exc.start:exc.end].hex(" ")
        raise InputError(f"bytes {bad} are not valid UTF-8 (save the file as UTF-8)",
                         src, f"row {row}, column {col}") from None


def read_table(path_or_buffer, src, required):
    """Split a CSV into a header and data rows with spreadsheet row numbers.

    Returns
    -------
    header : list of str
        Column names (stripped), unnamed all-blank columns removed.
    rows : list of (int, list of str)
        Row number (header = its own row, usually 1) and stripped cells,
        aligned with ``header``. Blank rows are skipped.
    header_row : int
    """
    text = read_text(path_or_buffer, src)
    reader = csv.reader(io.StringIO(text, newline=""))
    records = []
    try:
        for number, cells in enumerate(reader, start=1):
            cells = [c.strip() for c in cells]
            if any(cells):
                records.append((number, cells))
    except csv.Error as exc:
        raise InputError(f"malformed CSV ({exc})", src, f"row {reader.line_num}") from None
    if not records:
        raise InputError("the file is empty (no header row)", src, "row 1")
    header_row, header = records[0]
    data = records[1:]
    if len(header) == 1:
        for delim, name in ((";", "semicolons"), ("\t", "tabs"), ("|", "bars")):
            if delim in header[0]:
                raise InputError(
                    f"expected comma-separated columns, but the header is a single "
                    f"column separated by {name}: {header[0]!r}", src, f"row {header_row}")
    # Unnamed columns whose cells are all blank (trailing commas) are ignored.
    keep = []
    for j, name in enumerate(header):
        if name:
            keep.append(j)
            continue
        col_cells = [cells[j] for _, cells in data if j < len(cells)]
        if any(col_cells):
            raise InputError(f"column {j + 1} has data but no name in the header",
                             src, f"row {header_row}, column {j + 1}")
    names = [header[j] for j in keep]
    seen: dict[str, int] = {}
    for j, name in zip(keep, names, strict=True):
        if name in seen:
            raise InputError(f"column {name!r} appears twice (columns {seen[name] + 1} "
                             f"and {j + 1})", src, f"row {header_row}, column {name}")
        seen[name] = j
    missing = [c for c in required if c not in seen]
    extra = [c for c in names if c not in required]
    if missing:
        hint = ""
        lower = {c.lower(): c for c in names}
        near = [f"{lower[m.lower()]!r} for {m!r}" for m in missing if m.lower() in lower]
        if near:
            hint = f" (names are case-sensitive: found {', '.join(near)})"
        raise InputError(f"missing column(s) {', '.join(missing)}{hint}; "
                         f"the header has {', '.join(names)}", src,
                         f"row {header_row} (header)")
    if extra:
        raise InputError(f"unknown column(s) {', '.join(extra)}; expected exactly "
                         f"{', '.join(required)} (name the panel columns in the case file)",
                         src, f"row {header_row} (header), column {extra[0]}")
    width = len(header)
    rows = []
    for number, cells in data:
        if len(cells) < width:
            j = len(cells)
            missing_col = header[j] if header[j] else str(j + 1)
            raise InputError(f"the row has {len(cells)} cells but the header has {width}",
                             src, f"row {number}, column {missing_col}")
        if len(cells) > width:
            if any(cells[width:]):
                raise InputError(f"the row has {len(cells)} cells but the header has {width}",
                                 src, f"row {number}, column {width + 1}")
            cells = cells[:width]
        rows.append((number, [cells[j] for j in keep]))
    if not rows:
        raise InputError("the file has a header but no data rows", src,
                         f"row {header_row + 1}")
    return names, rows, header_row


def as_utc(value, what="epoch"):
    """An aware UTC datetime from a datetime or an ISO 8601 string."""
    if value is None:
        return None
    if isinstance(value, str):
        try:
            value = datetime.fromisoformat(value.strip())
        except ValueError:
            raise InputError(f"cannot read {what} {value!r} as an ISO 8601 time",
                             what) from None
    if isinstance(value, np.datetime64):
        us = value.astype("datetime64[us]").astype(np.int64)
        value = datetime(1970, 1, 1) + timedelta(microseconds=int(us))
    if not isinstance(value, datetime):
        raise TypeError(f"{what} must be a datetime or an ISO 8601 string, got {value!r}")
    if value.tzinfo is None:
        return value.replace(tzinfo=UTC)
    return value.astimezone(UTC)


def parse_times(rows, col_index, time_column, epoch, src):
    """Times of the rows as float s from the epoch; checks order.

    ISO 8601 cells (naive = UTC, offsets converted) or plain seconds from
    ``epoch``; the first data row decides which, and every row must agree.
    A purely numeric cell (even ``20130516``) is read as seconds.
    """
    t = np.empty(len(rows))
    mode = None
    stamps: list[Any] = []   # datetimes (iso) or None (seconds)
    for i, (number, cells) in enumerate(rows):
        text = cells[col_index]
        where = f"row {number}, column {time_column}"
        if not text:
            raise InputError("the time cell is empty", src, where)
        numeric = bool(NUMBER.match(text))
        if mode is None:
            mode = "seconds" if numeric else "iso"
            if mode == "seconds" and epoch is None:
                raise InputError(
                    "times are plain seconds, so an epoch is needed (give the arc start, "
                    "[case].start, or use ISO 8601 UTC times)", src, where)
        if mode == "seconds":
            if not numeric:
                raise InputError(f"cannot read time {text!r} as seconds like the first data "
                                 f"row", src, where)
            t[i] = float(text)
            stamps.append(None)
        else:
            try:
                if numeric:
                    raise ValueError
                stamp = datetime.fromisoformat(text)
            except ValueError:
                raise InputError(f"cannot read time {text!r} (expected ISO 8601 UTC such as "
                                 f"2013-05-16T21:13:00Z, or seconds)", src, where) from None
            stamps.append(as_utc(stamp))
    if mode == "iso":
        if epoch is None:
            epoch = stamps[0]
        # Integer microseconds keep the differences exact.
        t = np.array([(s - epoch) // _MICROSECOND for s in stamps], dtype=float) * 1e-6
    if not np.all(np.isfinite(t)):
        i = int(np.flatnonzero(~np.isfinite(t))[0])
        raise InputError(f"time {rows[i][1][col_index]!r} is not finite", src,
                         f"row {rows[i][0]}, column {time_column}")
    steps = np.diff(t)
    bad = np.flatnonzero(steps <= 0.0)
    if bad.size:
        i = int(bad[0]) + 1
        now, before = rows[i][1][col_index], rows[i - 1][1][col_index]
        where = f"row {rows[i][0]}, column {time_column}"
        if steps[i - 1] == 0.0:
            raise InputError(f"duplicate time {now!r}: the same as row {rows[i - 1][0]}",
                             src, where)
        raise InputError(f"time {now!r} goes back before row {rows[i - 1][0]} ({before!r}); "
                         f"rows must be in increasing time order", src, where)
    return t, epoch


def parse_current(text, number, column, negative_tolerance_a, src):
    """One current cell as float A (NaN when blank or NaN)."""
    if not text or _NAN.match(text):
        return math.nan
    where = f"row {number}, column {column}"
    if _INF.match(text):
        raise InputError(f"infinite value {text!r}", src, where)
    if not NUMBER.match(text):
        hint = " (use a decimal point, not a comma)" if re.match(r"^[+-]?\d+,\d+$", text) else ""
        raise InputError(f"not a number: {text!r}{hint}", src, where)
    value = float(text)
    if not math.isfinite(value):
        raise InputError(f"value {text!r} overflows a float", src, where)
    if value < -negative_tolerance_a:
        raise InputError(f"current {text} A is negative beyond the noise tolerance "
                         f"(-{negative_tolerance_a:g} A)", src, where)
    return value


def format_times(t_s, epoch, time_format):
    """Time cells: ISO 8601 with Z (ms, or us when needed) or plain seconds."""
    if time_format == "seconds":
        return [repr(float(t)) for t in t_s]
    if time_format != "iso":
        raise ValueError(f"time_format must be 'iso' or 'seconds', not {time_format!r}")
    epoch = as_utc(epoch)
    if epoch is None:
        raise ValueError("an epoch is needed to write ISO 8601 times")
    base = epoch.replace(tzinfo=None)
    stamps = [base + timedelta(microseconds=round(float(t) * 1e6)) for t in t_s]
    spec = "milliseconds" if all(s.microsecond % 1000 == 0 for s in stamps) else "microseconds"
    return [s.isoformat(timespec=spec) + "Z" for s in stamps]


def check_times(t_s):
    """``t_s`` as a float array, checked one-dimensional, finite and strictly increasing (ValueError)."""
    t_s = np.asarray(t_s, dtype=float)
    if t_s.ndim != 1:
        raise ValueError("t_s must be one-dimensional")
    if not np.all(np.isfinite(t_s)) or np.any(np.diff(t_s) <= 0):
        raise ValueError("t_s must be finite and strictly increasing")
    return t_s



def utc_datetime64(epoch, t_s):
    """Times ``t_s`` (s from the aware ``epoch``) as ``numpy.datetime64[us]`` (UTC, naive)."""
    base = np.datetime64(epoch.replace(tzinfo=None), "us")
    return base + np.round(np.asarray(t_s) * 1e6).astype("timedelta64[us]")

