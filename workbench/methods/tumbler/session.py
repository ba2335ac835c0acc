"""From telemetry to arcs: a :class:`Session` and the :class:`ArcProblem` of a case.

Eclipse, zero offsets, dead channels and sunlit spans of a telemetry
session (:mod:`workbench.io.telemetry`); the arcs inside its sunlit spans;
and the case-file entry point :func:`build_tumbler_problem`
(``docs/design.md``, section 7, ``frame = "inertial-sun"``).
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime

import numpy as np

from workbench.core.errors import InputError
from workbench.io.telemetry import (
    BIRDS_PANELS,
    BIRDS_QUANTUM_A,
    BirdsTelemetry,
    dead_channels,
    eclipse_mask,
    read_birds_csv,
    read_telemetry_csv,
    sunlit_arcs,
    zero_offsets,
)
from workbench.methods.tumbler.problem import ArcProblem
from workbench.methods.tumbler.settings import settings_from_case


@dataclass
class Session:
    """A telemetry session prepared for free-tumbler fits."""

    t_s: np.ndarray
    currents: np.ndarray           # A, dead channels NaN
    columns: list
    normals_B: np.ndarray
    eclipse: np.ndarray
    offsets: np.ndarray
    dead: np.ndarray
    sunlit: list
    source: str
    epoch: datetime | None = None    # UTC of t_s = 0 (nominal for a BIRDS export: its date at 00:00)


def prepare_session(telemetry, normals_B=None, quantum_a=None, columns=None):
    """Eclipse, zero offsets, dead channels and sunlit spans of a session.

    Parameters
    ----------
    telemetry : workbench.io.telemetry.Telemetry (or BirdsTelemetry)
    normals_B : ndarray (k, 3), optional
        Default ``telemetry.normals_B``.
    """
    q = quantum_a or BIRDS_QUANTUM_A
    normals = np.asarray(normals_B if normals_B is not None else telemetry.normals_B, dtype=float)
    cur = np.array(telemetry.currents, dtype=float)
    ecl = eclipse_mask(cur, q)
    if not ecl.any():
        raise InputError("no eclipse found (needed for the zero offsets): every sample has some "
                         "panel above its dark level", telemetry.source)
    off = zero_offsets(cur, ecl)
    dead = dead_channels(cur, off, q)
    cur[:, dead] = np.nan
    return Session(t_s=np.asarray(telemetry.t_s, float), currents=cur,
                   columns=list(columns or telemetry.columns), normals_B=normals, eclipse=ecl,
                   offsets=off, dead=dead, sunlit=sunlit_arcs(telemetry.t_s, ecl),
                   source=telemetry.source, epoch=getattr(telemetry, "epoch", None))


def arc_problem(session, t_start, duration_s, settings):
    """The :class:`ArcProblem` of ``[t_start, t_start + duration_s]`` of a session."""
    t = session.t_s
    keep = (t >= t_start - 1e-9) & (t <= t_start + duration_s + 1e-9)
    if keep.sum() < 8:
        raise InputError(f"only {int(keep.sum())} samples in {t_start:g}..{t_start + duration_s:g} s",
                         session.source)
    tt = t[keep]
    return ArcProblem(t=tt - tt[0], y=session.currents[keep], normals_B=session.normals_B,
                      settings=settings, offsets=session.offsets, columns=session.columns,
                      t0_s=float(tt[0]))


def session_arcs(session, duration_s=180.0, step_s=None):
    """Start times of the arcs of ``duration_s`` inside every sunlit span.

    ``step_s`` (default ``duration_s``): spacing of the starts; smaller
    values give overlapping arcs.
    """
    step = step_s or duration_s
    out = []
    for a, b in session.sunlit:
        s = a
        while s + duration_s <= b + 1e-9:
            out.append(float(s))
            s += step
    return out


def read_case_telemetry(case):
    """The case's telemetry as :class:`~workbench.io.telemetry.BirdsTelemetry`.

    ``format = "birds"`` reads the BIRDS export (:func:`read_birds_csv`);
    ``"csv"`` the telemetry CSV of ``docs/formats.md`` with the case's panel
    normals.
    """
    f = case.telemetry_file
    if f is None:
        raise InputError("no telemetry: give [telemetry].file or --telemetry", case.source, "key [telemetry].file")
    if not f.exists():
        raise InputError("telemetry file not found", str(f), "key [telemetry].file")
    if case.telemetry_format == "birds":
        unknown = [c for c in case.panel_columns if c not in BIRDS_PANELS]
        if unknown:
            raise InputError(f"BIRDS panels are named {', '.join(BIRDS_PANELS)}; got {unknown[0]!r}",
                             case.source, "key [spacecraft].panel_columns")
        tel = read_birds_csv(f, panels=case.panel_columns)
        tel.normals_B = np.asarray(case.panels, dtype=float)
        return tel
    t = read_telemetry_csv(f, case.panel_columns, time_column=case.time_column, epoch=case.start,
                           source=str(f))
    return BirdsTelemetry(t_s=t.t_s, currents=t.currents, columns=t.columns, epoch=t.epoch,
                          source=t.source, normals_B=np.asarray(case.panels, dtype=float))


def build_tumbler_problem(case, telemetry=None):
    """Session and arc problem of a free-tumbler case.

    The arc is ``[telemetry].window_s`` (s from the first sample); by
    default the first ``[tumbler].arc_s`` (180 s) of the first sunlit span.

    Returns
    -------
    (Session, ArcProblem)
    """
    settings = settings_from_case(case)
    tel = telemetry if telemetry is not None else read_case_telemetry(case)
    if getattr(tel, "normals_B", None) is None:
        tel = BirdsTelemetry(t_s=tel.t_s, currents=tel.currents, columns=tel.columns, epoch=tel.epoch,
                             source=tel.source, normals_B=np.asarray(case.panels, dtype=float))
    session = prepare_session(tel)
    if case.window_s is not None:
        a = float(session.t_s[0]) + case.window_s[0]
        length = case.window_s[1] - case.window_s[0]
    else:
        if not session.sunlit:
            raise InputError("no sunlit span of at least 60 s found", tel.source)
        a, b = session.sunlit[0]
        length = min(settings.arc_s, b - a)
    return session, arc_problem(session, a, length, settings)
