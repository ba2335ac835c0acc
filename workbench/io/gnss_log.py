"""The GNSS log CSV of method G (``docs/formats.md``, "GNSS log CSV").

A ``time`` column and a ``tracked`` column with the space-separated ids of
the satellites the receiver tracked at that epoch; UTF-8, comma separated,
with a header row. Ids are normalised (``G05``, ``R720``, ``E11``...) by
:func:`workbench.core.constellations.normalize_satellite_id`. The writer is atomic.
"""

from __future__ import annotations

import csv
import io
import os
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from datetime import datetime
from typing import IO, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from workbench.core.constellations import normalize_satellite_id
from workbench.core.errors import InputError
from workbench.io.atomic import write_text_atomic
from workbench.io.csv_table import (
    as_utc,
    check_times,
    format_times,
    parse_times,
    read_table,
    source_name,
    utc_datetime64,
)


@dataclass
class GnssLog:
    """Tracked-satellite log read from a GNSS log CSV.

    Attributes
    ----------
    t_s : ndarray, shape (m,)
        Epochs, s from ``epoch``, strictly increasing.
    tracked : list of list of str
        Normalised ids tracked at each epoch (``G05``, ``R720``, ``E11``...),
        possibly empty.
    epoch : datetime
        Absolute time of ``t_s = 0`` (aware, UTC).
    source : str
    """

    t_s: np.ndarray
    tracked: list[list[str]]
    epoch: datetime
    source: str

    def ids(self) -> list[str]:
        """Sorted list of every id that appears in the log."""
        return sorted({i for row in self.tracked for i in row})

    def utc(self) -> NDArray[np.datetime64]:
        """Epochs as ``numpy.datetime64[us]`` (UTC, naive)."""
        return utc_datetime64(self.epoch, self.t_s)



def read_gnss_log(path_or_buffer: str | os.PathLike[str] | IO[Any], time_column: str = "time",
                  epoch: datetime | str | np.datetime64 | None = None, known_ids: Iterable[str] | None = None,
                  source: str | None = None, *, tracked_column: str = "tracked") -> GnssLog:
    """Read a method-G GNSS log CSV (``docs/formats.md``, "GNSS log CSV").

    Parameters
    ----------
    path_or_buffer : str, path-like or file-like
    time_column : str
        ISO 8601 UTC times, or plain seconds from ``epoch``.
    epoch : datetime or str, optional
        Time origin of the result (default: the first row's time); required
        for plain seconds.
    known_ids : iterable of str, optional
        The ids the constellation files define; an id outside them is an
        error.
    source : str, optional
        Name used in messages.
    tracked_column : str
        Name of the column with the space-separated tracked ids.

    Returns
    -------
    GnssLog

    Raises
    ------
    InputError
        Malformed ids, unknown ids, unsorted or duplicate times, an empty
        file, or a log in which no row tracks any satellite.
    """
    src = source_name(path_or_buffer, source)
    epoch = as_utc(epoch)
    known = None
    if known_ids is not None:
        known = {normalize_satellite_id(i) for i in known_ids}
    names, rows, _ = read_table(path_or_buffer, src, [time_column, tracked_column])
    index = {name: j for j, name in enumerate(names)}
    t_s, epoch = parse_times(rows, index[time_column], time_column, epoch, src)
    tracked = []
    jt = index[tracked_column]
    for number, cells in rows:
        where = f"row {number}, column {tracked_column}"
        ids = []
        for token in cells[jt].split():
            try:
                sat = normalize_satellite_id(token)
            except ValueError:
                hint = " (separate ids with spaces)" if re.search(r"[,;]", token) else ""
                raise InputError(f"{token!r} is not a satellite id like G05, R720, E11, "
                                 f"C30{hint}", src, where) from None
            if known is not None and sat not in known:
                raise InputError(f"unknown satellite {sat} (not in the constellation files)",
                                 src, where)
            if sat in ids:
                raise InputError(f"satellite {sat} is listed twice", src, where)
            ids.append(sat)
        tracked.append(ids)
    if not any(tracked):
        raise InputError("no row tracks any satellite (every cell is empty)", src,
                         f"column {tracked_column}, rows {rows[0][0]}-{rows[-1][0]}")
    return GnssLog(t_s=t_s, tracked=tracked, epoch=epoch, source=src)


def write_gnss_log(path: str | os.PathLike[str], t_s: ArrayLike, tracked: Sequence[Iterable[str]],
                   epoch: datetime | str | np.datetime64 | None, time_format: str = "iso") -> None:
    """Write a GNSS log CSV (columns ``time``, ``tracked``), atomically.

    Parameters
    ----------
    path : str or path-like
    t_s : array_like, shape (m,)
        Strictly increasing epochs, s from ``epoch``.
    tracked : sequence of sequence of str
        Ids tracked at each epoch (normalised on writing).
    epoch : datetime or str
    time_format : {"iso", "seconds"}
    """
    t_s = check_times(t_s)
    if len(tracked) != t_s.size:
        raise ValueError(f"tracked has {len(tracked)} rows, t_s has {t_s.size}")
    times = format_times(t_s, epoch, time_format)
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(["time", "tracked"])
    for stamp, ids in zip(times, tracked, strict=True):
        writer.writerow([stamp, " ".join(normalize_satellite_id(i) for i in ids)])
    write_text_atomic(path, out.getvalue())

