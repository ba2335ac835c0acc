"""Telemetry files (``docs/formats.md``) and their preprocessing
(``docs/design.md``, section 5): the readers' names in one place.

Each format and step is a module of its own:

* :mod:`workbench.io.telemetry_csv`: the **telemetry CSV** of method S (a
  ``time`` column and one column of panel current, A, per panel), read into
  :class:`Telemetry`;
* :mod:`workbench.io.gnss_log`: the **GNSS log CSV** of method G (a ``time``
  column and a ``tracked`` column with the space-separated ids of the
  tracked satellites), read into :class:`GnssLog`;
* :mod:`workbench.io.birds`: the **BIRDS-3 export** (``Time Stamp`` and the
  ``I.. (mA)`` columns) and what the free tumbler takes from it (eclipse
  mask, sunlit arcs, zero offsets, dead channels);
* :mod:`workbench.io.smoothing`: the preprocessing of method S, a cubic
  smoothing spline per channel on a uniform grid and the noise estimate;
* :mod:`workbench.io.csv_table`: the reading helpers they share (decoding,
  spreadsheet row numbers, time columns, current cells).

Every problem a user can fix is raised as
:class:`~workbench.core.errors.InputError` naming the file, the row as a
spreadsheet shows it (the header is row 1, the first data row is row 2) and
the column. Writers are atomic. Times inside the library are float seconds
from an absolute UTC epoch (an aware :class:`datetime.datetime`).
"""

from __future__ import annotations

from workbench.core.constellations import normalize_satellite_id
from workbench.io.birds import (
    BIRDS_PANELS,
    BIRDS_QUANTUM_A,
    BIRDS_SAMPLING_S,
    BIRDS_TIME_COLUMN,
    BirdsTelemetry,
    dead_channels,
    eclipse_mask,
    read_birds_csv,
    read_birds_spreadsheet,
    session_date_from_name,
    sunlit_arcs,
    zero_offsets,
)
from workbench.io.csv_table import max_input_bytes
from workbench.io.gnss_log import GnssLog, read_gnss_log, write_gnss_log
from workbench.io.smoothing import (
    MIN_RESIDUAL_DOF_FRACTION,
    MIN_SEGMENT_POINTS,
    Resampled,
    estimate_noise_sigma_differences,
    smooth_and_resample,
    smooth_spline,
)
from workbench.io.telemetry_csv import DEFAULT_COLUMNS, Telemetry, read_telemetry_csv, write_telemetry_csv

__all__ = [
    "BIRDS_PANELS", "BIRDS_QUANTUM_A", "BIRDS_SAMPLING_S", "BIRDS_TIME_COLUMN", "DEFAULT_COLUMNS",
    "MIN_RESIDUAL_DOF_FRACTION", "MIN_SEGMENT_POINTS", "BirdsTelemetry", "GnssLog", "Resampled", "Telemetry",
    "dead_channels", "eclipse_mask", "estimate_noise_sigma_differences", "max_input_bytes",
    "normalize_satellite_id", "read_birds_csv", "read_birds_spreadsheet", "read_gnss_log", "read_telemetry_csv",
    "session_date_from_name", "smooth_and_resample", "smooth_spline", "sunlit_arcs", "write_gnss_log",
    "write_telemetry_csv", "zero_offsets",
]
