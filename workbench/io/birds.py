"""BIRDS-3 solar-panel telemetry (``docs/formats.md``, "BIRDS CSV"): the
export reader, its panel layout, and what the free tumbler reads from it
before a fit (eclipse mask, sunlit arcs, zero offsets, dead channels).
"""

from __future__ import annotations

import csv
import io
import math
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import IO, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from workbench.core.errors import InputError
from workbench.io.csv_table import NUMBER, parse_current, read_text, source_name
from workbench.io.telemetry_csv import Telemetry

#: BIRDS panel name -> (current column in the export, body-axis normal).
#: Five panels on a 1U cube, no -Y panel (data/README.md;
#: BIRDS open-source bus). Currents are in mA in the file and A in the library.
BIRDS_PANELS = {
    "Ipy": ("Ipy (mA)", (0.0, 1.0, 0.0)),
    "Ipx": ("Ipx (mA)", (1.0, 0.0, 0.0)),
    "Imz": ("Imz (mA)", (0.0, 0.0, -1.0)),
    "Imx": ("Imx (mA)", (-1.0, 0.0, 0.0)),
    "Ipz": ("Ipz (mA)", (0.0, 0.0, 1.0)),
}
BIRDS_TIME_COLUMN = "Time Stamp"
#: Current quantisation step of the LMP8640 channel as exported (raw count
#: 1 = 4.66 mA), A.
BIRDS_QUANTUM_A = 4.66e-3
#: Sampling interval of the high-sampling sessions, s.
BIRDS_SAMPLING_S = 5.0
_MONTHS = {m: i + 1 for i, m in enumerate(
    ("jan", "feb", "mar", "apr", "may", "jun", "jul", "aug", "sep", "oct", "nov", "dec"))}


@dataclass
class BirdsTelemetry(Telemetry):
    """A BIRDS session: :class:`Telemetry` plus what the export tells.

    Attributes
    ----------
    normals_B : ndarray (k, 3)
        Body-axis normals of the columns (:data:`BIRDS_PANELS`).
    session_date : datetime or None
        Date in the file name (00:00 UTC). ``epoch`` is this date: the
        export has relative time only, so absolute times are nominal.
    dropped_rows : list of int
        Spreadsheet rows without a time stamp (their samples cannot be
        placed in time and are left out).
    """

    normals_B: np.ndarray | None = None
    session_date: datetime | None = None
    dropped_rows: list[int] = field(default_factory=list)

    @property
    def sampling_s(self) -> float:
        return float(np.median(np.diff(self.t_s)))


def session_date_from_name(name: str | os.PathLike[str]) -> datetime | None:
    """Date (00:00 UTC) of a session from a file name like ``BIRDS_UGUISU_23_October_2020``.

    Returns None when the name carries no date.
    """
    m = re.search(r"(\d{1,2})[_ -]([A-Za-z]{3,9})[_ -](\d{4})", Path(str(name)).stem)
    if not m or m.group(2)[:3].lower() not in _MONTHS:
        return None
    try:
        return datetime(int(m.group(3)), _MONTHS[m.group(2)[:3].lower()], int(m.group(1)),
                        tzinfo=UTC)
    except ValueError:
        return None


def _birds_from_rows(header, rows, src, panels, negative_tolerance_a):
    """Parse BIRDS rows (row number, cells) into :class:`BirdsTelemetry`."""
    index = {name.strip(): j for j, name in enumerate(header)}
    need = [BIRDS_TIME_COLUMN] + [BIRDS_PANELS[p][0] for p in panels]
    missing = [c for c in need if c not in index]
    if missing:
        raise InputError(f"missing BIRDS column(s) {', '.join(repr(c) for c in missing)}; "
                         f"the header has {len(header)} columns starting {', '.join(header[:4])}",
                         src, "row 1 (header)")
    jt = index[BIRDS_TIME_COLUMN]
    times, values, numbers, dropped = [], [], [], []
    for number, cells in rows:
        cells = list(cells) + [""] * (len(header) - len(cells))
        text = cells[jt].strip()
        if not text:
            dropped.append(number)
            continue
        if not NUMBER.match(text):
            raise InputError(f"time stamp is not a number of seconds: {text!r}", src,
                             f"row {number}, column {BIRDS_TIME_COLUMN}")
        row = []
        for p in panels:
            col = BIRDS_PANELS[p][0]
            mA = parse_current(cells[index[col]].strip(), number, col,
                                negative_tolerance_a * 1e3, src)
            row.append(mA * 1e-3)
        times.append(float(text))
        values.append(row)
        numbers.append(number)
    if not times:
        raise InputError("no data rows with a time stamp", src, "row 2")
    t = np.array(times)
    d = np.diff(t)
    bad = np.flatnonzero(d <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        what = "repeats" if d[i - 1] == 0 else "goes back in time"
        raise InputError(f"time stamp {times[i]:g} s {what} (previous {times[i - 1]:g} s)", src,
                         f"row {numbers[i]}, column {BIRDS_TIME_COLUMN}")
    cur = np.array(values)
    empty = np.flatnonzero(np.all(np.isnan(cur), axis=0))
    if empty.size:
        col = BIRDS_PANELS[panels[int(empty[0])]][0]
        raise InputError("the channel has no samples (every cell is blank)", src, f"column {col}")
    date = session_date_from_name(src)
    epoch = date or datetime(2000, 1, 1, tzinfo=UTC)
    return BirdsTelemetry(t_s=t, currents=cur, columns=list(panels), epoch=epoch, source=src,
                          normals_B=np.array([BIRDS_PANELS[p][1] for p in panels]),
                          session_date=date, dropped_rows=dropped)


def read_birds_csv(path_or_buffer: str | os.PathLike[str] | IO[Any], panels: Sequence[str] = tuple(BIRDS_PANELS),
                   source: str | None = None, *, negative_tolerance_a: float = 0.005) -> BirdsTelemetry:
    """Read a BIRDS-3 "high sampling" session exported as CSV.

    The export (BIRDSOpenSource/EPS_dataset, one CSV per session) has a
    ``Time Stamp`` column (s from the session start) and, per panel, raw
    counts and engineering values of temperature, voltage and current. Only
    the time and the ``I.. (mA)`` columns are used; the mapping of panels
    to body normals is :data:`BIRDS_PANELS` (``Ipy`` +Y, ``Ipx`` +X, ``Imz``
    -Z, ``Imx`` -X, ``Ipz`` +Z). Currents are converted from mA to A; blank
    cells are missing samples (NaN); rows with a blank time stamp are left
    out and listed in ``dropped_rows``.

    Parameters
    ----------
    path_or_buffer : str, path-like or file-like
    panels : sequence of str
        Which of :data:`BIRDS_PANELS` to read, in this order.
    source : str, optional
        Name for messages (and for the session date).
    negative_tolerance_a : float
        Currents below ``-negative_tolerance_a`` (A) are errors.

    Returns
    -------
    BirdsTelemetry

    Raises
    ------
    InputError
        Naming the file, the spreadsheet row (header = row 1) and column.
    """
    src = source_name(path_or_buffer, source)
    unknown = [p for p in panels if p not in BIRDS_PANELS]
    if unknown:
        raise InputError(f"unknown BIRDS panel(s) {', '.join(unknown)}; known: {', '.join(BIRDS_PANELS)}",
                         src)
    if isinstance(path_or_buffer, (str, os.PathLike)) and \
            Path(path_or_buffer).suffix.lower() in (".xlsx", ".xlsm", ".xls", ".ods"):
        return read_birds_spreadsheet(path_or_buffer, panels=panels, source=source,
                                      negative_tolerance_a=negative_tolerance_a)
    text = read_text(path_or_buffer, src)
    reader = csv.reader(io.StringIO(text, newline=""))
    records = []
    try:
        for number, cells in enumerate(reader, start=1):
            if any(c.strip() for c in cells):
                records.append((number, cells))
    except csv.Error as exc:
        raise InputError(f"malformed CSV ({exc})", src, f"row {reader.line_num}") from None
    if len(records) < 2:
        raise InputError("the file has no data rows" if records else "the file is empty", src, "row 1")
    header = [c.strip() for c in records[0][1]]
    return _birds_from_rows(header, records[1:], src, list(panels), negative_tolerance_a)


def read_birds_spreadsheet(path: str | os.PathLike[str], sheet: int | str = 0,
                           panels: Sequence[str] = tuple(BIRDS_PANELS), source: str | None = None, *,
                           negative_tolerance_a: float = 0.005) -> BirdsTelemetry:
    """Read a BIRDS session from the original spreadsheet (``.xlsx``).

    The EPS_dataset repository ships one workbook per satellite; a sheet
    with the columns of :func:`read_birds_csv` (``Time Stamp``, ``I.. (mA)``)
    is read through :func:`pandas.read_excel`, which needs the ``openpyxl``
    package for ``.xlsx``. Rows are numbered as the spreadsheet shows them.

    Parameters
    ----------
    path : str or path-like
    sheet : int or str
        Sheet index or name.
    """
    src = str(source or path)
    import pandas as pd
    try:
        frame = pd.read_excel(path, sheet_name=sheet, dtype=str, header=0)
    except ImportError as exc:
        raise InputError(f"reading a spreadsheet needs an extra package ({exc}); "
                         "install openpyxl or export the sheet as CSV", src) from None
    except FileNotFoundError:
        raise InputError("file not found", src) from None
    except (ValueError, KeyError, OSError) as exc:
        raise InputError(f"cannot read the spreadsheet ({exc})", src) from None
    header = [str(c).strip() for c in frame.columns]
    rows = [(i + 2, ["" if (isinstance(v, float) and math.isnan(v)) or v is None else str(v)
                     for v in r]) for i, r in enumerate(frame.itertuples(index=False))]
    return _birds_from_rows(header, rows, src, list(panels), negative_tolerance_a)


def eclipse_mask(currents: ArrayLike, quantum_a: float = BIRDS_QUANTUM_A, levels: float = 2.0,
                 min_samples: int = 36) -> NDArray[np.bool_]:
    """Samples in eclipse: every channel at its dark level for a long run.

    A sample is dark when each channel is within ``levels`` quantisation
    steps of that channel's low quantile (its zero offset; the 2nd
    percentile, since an eclipse is a third of an orbit); a dark run shorter
    than ``min_samples`` (3 minutes at 5 s) is a sunlit moment with the Sun
    on the missing -Y face, not an eclipse.

    Parameters
    ----------
    currents : ndarray (m, k), A, NaN where missing
    quantum_a : float
    levels : float
    min_samples : int

    Returns
    -------
    ndarray of bool (m,)
    """
    cur = np.asarray(currents, dtype=float)
    base = np.nanpercentile(cur, 2, axis=0)
    near = np.abs(cur - base[None, :]) <= levels * quantum_a + 1e-12
    dark = np.all(near | np.isnan(cur), axis=1) & ~np.all(np.isnan(cur), axis=1)
    # keep only long runs (isolated bright samples inside an eclipse, such as
    # a single spike, do not split it: close gaps of up to 2 samples first)
    m = len(dark)
    closed = dark.copy()
    idx = np.flatnonzero(dark)
    if idx.size > 1:
        gaps = np.flatnonzero((np.diff(idx) > 1) & (np.diff(idx) <= 3))
        for g in gaps:
            closed[idx[g]:idx[g + 1]] = True
    out = np.zeros(m, dtype=bool)
    start = None
    for i in range(m + 1):
        on = i < m and closed[i]
        if on and start is None:
            start = i
        elif not on and start is not None:
            if i - start >= min_samples:
                out[start:i] = True
            start = None
    return out


def zero_offsets(currents: ArrayLike, eclipse: ArrayLike) -> NDArray[np.float64]:
    """Per-channel zero offset (A): the mean current in eclipse.

    The mean of quantised samples estimates the offset below one
    quantisation step when the noise dithers the reading; NaN for a channel
    without eclipse samples.
    """
    cur = np.asarray(currents, dtype=float)[np.asarray(eclipse, dtype=bool)]
    with np.errstate(invalid="ignore"):
        return np.array([np.nanmean(c) if np.isfinite(c).any() else np.nan for c in cur.T])


def sunlit_arcs(t_s: ArrayLike, eclipse: ArrayLike, margin_s: float = 30.0,
                min_length_s: float = 60.0) -> list[tuple[float, float]]:
    """Sunlit spans ``[(t_start, t_end), ...]`` between eclipses.

    Each span is shrunk by ``margin_s`` at an eclipse boundary (the
    penumbra at 400 km lasts about 10 s and the detection is good to one
    sample), not at the session's ends.
    """
    t = np.asarray(t_s, dtype=float)
    lit = ~np.asarray(eclipse, dtype=bool)
    out = []
    i, m = 0, len(t)
    while i < m:
        if not lit[i]:
            i += 1
            continue
        j = i
        while j + 1 < m and lit[j + 1]:
            j += 1
        a = t[i] + (margin_s if i > 0 else 0.0)
        b = t[j] - (margin_s if j < m - 1 else 0.0)
        if b - a >= min_length_s:
            out.append((float(a), float(b)))
        i = j + 1
    return out


def dead_channels(currents: ArrayLike, offsets: ArrayLike, quantum_a: float = BIRDS_QUANTUM_A,
                  levels: float = 3.0) -> NDArray[np.bool_]:

    """Channels whose 99th percentile stays within ``levels`` quanta of their offset.

    (A percentile, not the maximum: isolated spikes occur even in eclipse.)
    """
    cur = np.asarray(currents, dtype=float)
    return np.nanpercentile(cur, 99, axis=0) - np.nan_to_num(offsets) <= levels * quantum_a
