"""The telemetry CSV of method S (``docs/formats.md``, "Telemetry CSV").

A ``time`` column and one column of panel current (A) per panel; UTF-8
(a byte-order mark is accepted), comma separated, with a header row. The
reader raises :class:`~workbench.core.errors.InputError` naming the file,
the row as a spreadsheet shows it and the column; the writer is atomic (a
temporary file in the target folder renamed over the target with
:func:`os.replace`).
"""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from datetime import datetime
from typing import IO, TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from workbench.core.errors import InputError
from workbench.io.atomic import write_text_atomic
from workbench.io.csv_table import (
    as_utc,
    check_times,
    format_times,
    parse_current,
    parse_times,
    read_table,
    source_name,
    utc_datetime64,
)

if TYPE_CHECKING:
    import pandas as pd

DEFAULT_COLUMNS = ("I1", "I2", "I3", "I4", "I5", "I6")


@dataclass
class Telemetry:
    """Panel currents read from a telemetry CSV.

    Attributes
    ----------
    t_s : ndarray, shape (m,)
        Sample times, s from ``epoch``, strictly increasing.
    currents : ndarray, shape (m, k)
        Currents in A, NaN where a cell was blank or NaN.
    columns : list of str
        The k current columns, in the order of ``currents``.
    epoch : datetime
        Absolute time of ``t_s = 0`` (aware, UTC).
    source : str
        The file the data came from (for messages).
    """

    t_s: np.ndarray
    currents: np.ndarray
    columns: list[str]
    epoch: datetime
    source: str

    def to_frame(self) -> pd.DataFrame:
        """The currents as a pandas DataFrame indexed by ``t_s`` (float s).

        ``frame.attrs`` holds ``epoch`` and ``source``.
        """
        import pandas as pd

        frame = pd.DataFrame(self.currents, index=pd.Index(self.t_s, name="t_s"),
                             columns=list(self.columns))
        frame.attrs["epoch"] = self.epoch
        frame.attrs["source"] = self.source
        return frame

    def utc(self) -> NDArray[np.datetime64]:
        """Sample times as ``numpy.datetime64[us]`` (UTC, naive)."""
        return utc_datetime64(self.epoch, self.t_s)


def read_telemetry_csv(path_or_buffer: str | os.PathLike[str] | IO[Any], columns: Iterable[str] = DEFAULT_COLUMNS,
                       time_column: str = "time", epoch: datetime | str | np.datetime64 | None = None,
                       source: str | None = None, *, negative_tolerance_a: float = 0.05,
                       max_current_a: float | Sequence[float] | None = None) -> Telemetry:
    """Read a method-S telemetry CSV (``docs/formats.md``, "Telemetry CSV").

    Parameters
    ----------
    path_or_buffer : str, path-like or file-like
        A file name, or an open text or binary file.
    columns : sequence of str
        The panel current columns expected (default ``I1``..``I6``); the file
        must have exactly these plus ``time_column`` (in any order).
    time_column : str
        Name of the time column: ISO 8601 UTC timestamps (``Z`` or
        ``+00:00``; naive ones are taken as UTC, other offsets converted), or
        plain seconds from ``epoch``.
    epoch : datetime or str, optional
        Time origin of the result. Default: the first sample's time.
        Required when the times are plain seconds.
    source : str, optional
        Name used in messages (default: the path, or the buffer's name).
    negative_tolerance_a : float
        Currents below ``-negative_tolerance_a`` (A) are errors; smaller
        negative values are noise around zero and are kept as they are.
    max_current_a : float or sequence of float, optional
        Largest physically possible current of each column (A); larger
        values are errors (a unit or transmission error, not a measurement).

    Returns
    -------
    Telemetry

    Raises
    ------
    InputError
        For every problem in the file, naming the file, row and column.
    """
    columns = [str(c) for c in columns]
    src = source_name(path_or_buffer, source)
    epoch = as_utc(epoch)
    required = [time_column] + columns
    if len(set(required)) != len(required):
        raise InputError(f"the expected columns repeat a name: {', '.join(required)}", src)
    names, rows, _ = read_table(path_or_buffer, src, required)
    index = {name: j for j, name in enumerate(names)}
    t_s, epoch = parse_times(rows, index[time_column], time_column, epoch, src)
    currents = np.empty((len(rows), len(columns)))
    col_index = [index[c] for c in columns]
    for i, (number, cells) in enumerate(rows):
        for k, (j, name) in enumerate(zip(col_index, columns, strict=True)):
            currents[i, k] = parse_current(cells[j], number, name, negative_tolerance_a, src)
    if max_current_a is not None:
        limit = np.broadcast_to(np.asarray(max_current_a, dtype=float), (len(columns),))
        over = np.argwhere(np.nan_to_num(currents) > limit[None, :])
        if over.size:
            i, k = (int(v) for v in over[0])
            raise InputError(f"current {currents[i, k]:g} A is beyond what the panel can give "
                             f"({limit[k]:g} A: twice its imax_a, direct sunlight plus albedo); "
                             "a unit or transmission error?", src,
                             f"row {rows[i][0]}, column {columns[k]}")
    empty = np.flatnonzero(np.all(np.isnan(currents), axis=0))
    if empty.size:
        name = columns[int(empty[0])]
        raise InputError("the channel has no samples (every cell is blank or NaN)", src,
                         f"column {name}, rows {rows[0][0]}-{rows[-1][0]}")
    return Telemetry(t_s=t_s, currents=currents, columns=columns, epoch=epoch, source=src)


def write_telemetry_csv(path: str | os.PathLike[str], t_s: ArrayLike, currents: ArrayLike, columns: Iterable[str],
                        epoch: datetime | str | np.datetime64 | None, time_format: str = "iso") -> None:
    """Write a telemetry CSV in the format of ``docs/formats.md``, atomically.

    Parameters
    ----------
    path : str or path-like
    t_s : array_like, shape (m,)
        Strictly increasing sample times, s from ``epoch``.
    currents : array_like, shape (m, k)
        Currents in A; NaN is written as a blank cell.
    columns : sequence of str
        k column names.
    epoch : datetime or str
        Absolute time of ``t_s = 0`` (naive = UTC).
    time_format : {"iso", "seconds"}
        ISO 8601 UTC with ``Z`` (millisecond precision, microseconds when a
        time needs them), or plain seconds from the epoch (the reader then
        needs the epoch).
    """
    t_s = check_times(t_s)
    currents = np.asarray(currents, dtype=float)
    if currents.ndim == 1:
        currents = currents[:, None]
    columns = [str(c) for c in columns]
    if currents.shape != (t_s.size, len(columns)):
        raise ValueError(f"currents has shape {currents.shape}, expected "
                         f"({t_s.size}, {len(columns)})")
    if np.any(np.isinf(currents)):
        raise ValueError("currents must not be infinite")
    times = format_times(t_s, epoch, time_format)
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(["time"] + columns)
    for stamp, row in zip(times, currents, strict=True):
        writer.writerow([stamp] + ["" if math.isnan(v) else repr(float(v)) for v in row])
    write_text_atomic(path, out.getvalue())

