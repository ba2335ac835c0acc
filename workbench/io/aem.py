"""The CCSDS Attitude Ephemeris Message (AEM), KVN form, CCSDS 504.0-B-2: the writer.

One segment: a header (``CCSDS_AEM_VERS = 2.0``, ``CREATION_DATE``,
``ORIGINATOR``, comments), the metadata of table 4-3 and the data lines of
``ATTITUDE_TYPE = QUATERNION`` or ``QUATERNION/ANGVEL`` (table 4-4).

The quaternion "from frame A to frame B" of 504.0-B-2 (annex F2) has the
frame-transformation matrix ``X_B = M_BA X_A`` printed there; it is the
matrix ``A(q)`` of the workbench (``docs/design.md``, section 2), so the
workbench's ``q_BA = (q0, q1, q2, q3)`` is written as ``Q1 Q2 Q3 QC =
q1 q2 q3 q0`` (the scalar always last in 504.0-B-2, which dropped
504.0-B-1's ``QUATERNION_TYPE`` and ``ATTITUDE_DIR``: the direction is
A to B and the order fixed). ``ANGVEL`` is the angular velocity of B
relative to A (annex F4), deg/s, in the axes of ``ANGVEL_FRAME``.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime

import numpy as np
from numpy.typing import ArrayLike

from workbench.core.errors import InputError
from workbench.io.atomic import write_text_atomic

#: The format version of 504.0-B-2 (section 4.2.2.1.2).
AEM_VERSION = "2.0"
#: Longest KVN line the standard allows (section 6.3), characters.
MAX_LINE = 254
#: Significant digits of the numbers (the NDM's double-precision representation, 16 digits).
DIGITS = 16
_COMMENT_WIDTH = 110
_FRAME_NAME = re.compile(r"^[A-Z0-9_\-]+$")


@dataclass
class AemSegment:
    """What one AEM segment says: its metadata and its data lines.

    Attributes
    ----------
    object_name, object_id : str
        ``OBJECT_NAME``, ``OBJECT_ID`` (``UNKNOWN`` when not known).
    ref_frame_a, ref_frame_b : str
        The frames the quaternions rotate from and to (annex B3 names).
    epochs : sequence of str
        UTC time tags, ISO 8601 (``2013-05-16T21:13:00.000000Z``), increasing.
    q_BA : array_like (n, 4)
        Scalar-first quaternions of frame B relative to frame A in the
        workbench's convention (``v_B = A(q_BA) v_A``); written scalar last.
    angvel_deg_s : array_like (n, 3), optional
        Angular velocity of B relative to A, deg/s, in ``angvel_frame`` axes;
        given: ``ATTITUDE_TYPE = QUATERNION/ANGVEL``, else ``QUATERNION``.
    angvel_frame : str, optional
    center_name : str
        ``CENTER_NAME`` (the body orbited).
    comments : list of str
        ``COMMENT`` lines at the start of the metadata.
    """

    object_name: str
    object_id: str
    ref_frame_a: str
    ref_frame_b: str
    epochs: Sequence[str]
    q_BA: ArrayLike
    angvel_deg_s: ArrayLike | None = None
    angvel_frame: str | None = None
    center_name: str = "EARTH"
    comments: list[str] = field(default_factory=list)


def _number(v: float) -> str:
    """A finite number with :data:`DIGITS` significant digits (no ``-0``, which
    504.0-B-2 section 6.8.5 does not allow)."""
    if not math.isfinite(v):
        raise InputError(f"not a finite number: {v!r}", "AEM data")
    return f"{float(v) + 0.0:.{DIGITS - 1}e}"


def _ascii(text: str) -> str:
    """Text as the KVN allows it (ASCII, one line)."""
    return " ".join(str(text).encode("ascii", "replace").decode("ascii").split())


def _comments(lines: Sequence[str]) -> list[str]:
    """``COMMENT`` lines, long texts wrapped at word boundaries."""
    out = []
    for text in lines:
        words, cur = _ascii(text).split(" "), ""
        for w in words:
            if cur and len(cur) + 1 + len(w) > _COMMENT_WIDTH:
                out.append(f"COMMENT {cur}")
                cur = w
            else:
                cur = f"{cur} {w}" if cur else w
        out.append(f"COMMENT {cur}".rstrip())
    return out


def _kv(key: str, value: str) -> str:
    return f"{key:<20} = {_ascii(value)}"


def format_aem(segment: AemSegment, originator: str = "WORKBENCH", header_comments: Sequence[str] = (),
               creation_date: datetime | None = None) -> str:
    """The AEM (KVN) text of one segment.

    Parameters
    ----------
    segment : AemSegment
    originator : str
        ``ORIGINATOR``.
    header_comments : sequence of str
        ``COMMENT`` lines of the header (how the file was made).
    creation_date : datetime, optional
        ``CREATION_DATE`` (default: now, UTC).

    Returns
    -------
    str

    Raises
    ------
    InputError
        Shapes that do not agree, fewer than one time tag, a frame name
        that is not a KVN word, a non-finite number.
    """
    q = np.asarray(segment.q_BA, dtype=float)
    n = len(segment.epochs)
    if n < 1 or q.shape != (n, 4):
        raise InputError(f"expected one quaternion (4 numbers) per time tag, got {q.shape} for {n} tags",
                         "AEM data")
    rates = None if segment.angvel_deg_s is None else np.asarray(segment.angvel_deg_s, dtype=float)
    if rates is not None and rates.shape != (n, 3):
        raise InputError(f"expected 3 rates per time tag, got {rates.shape} for {n} tags", "AEM data")
    for key, name in (("REF_FRAME_A", segment.ref_frame_a), ("REF_FRAME_B", segment.ref_frame_b),
                      ("ANGVEL_FRAME", segment.angvel_frame or "SC_BODY_1")):
        if not _FRAME_NAME.match(name):
            raise InputError(f"{name!r} is not a frame name (capitals, digits, _ and -)", "AEM metadata", key)
    created = (creation_date or datetime.now(UTC)).astimezone(UTC)
    lines = [_kv("CCSDS_AEM_VERS", AEM_VERSION), *_comments(header_comments),
             _kv("CREATION_DATE", created.strftime("%Y-%m-%dT%H:%M:%S.%fZ")), _kv("ORIGINATOR", originator), "",
             "META_START", *_comments(segment.comments),
             _kv("OBJECT_NAME", segment.object_name or "UNKNOWN"), _kv("OBJECT_ID", segment.object_id or "UNKNOWN"),
             _kv("CENTER_NAME", segment.center_name),
             _kv("REF_FRAME_A", segment.ref_frame_a), _kv("REF_FRAME_B", segment.ref_frame_b),
             _kv("TIME_SYSTEM", "UTC"),
             _kv("START_TIME", segment.epochs[0]), _kv("STOP_TIME", segment.epochs[-1]),
             _kv("ATTITUDE_TYPE", "QUATERNION" if rates is None else "QUATERNION/ANGVEL")]
    if rates is not None:
        lines.append(_kv("ANGVEL_FRAME", segment.angvel_frame or "SC_BODY_1"))
    lines += ["META_STOP", "", "DATA_START"]
    for i, epoch in enumerate(segment.epochs):
        # 504.0-B-2 table 4-4: EPOCH, Q1, Q2, Q3, QC [, ANGVEL_X, ANGVEL_Y, ANGVEL_Z]
        values = [q[i, 1], q[i, 2], q[i, 3], q[i, 0]] + ([] if rates is None else list(rates[i]))
        lines.append(" ".join([_ascii(epoch), *(_number(v) for v in values)]))
    lines.append("DATA_STOP")
    long = [ln for ln in lines if len(ln) > MAX_LINE]
    if long:
        raise InputError(f"a line of {len(long[0])} characters (at most {MAX_LINE}): {long[0][:40]}...",
                         "AEM")
    return "\n".join(lines) + "\n"


def write_aem(path: str | os.PathLike[str], segment: AemSegment, originator: str = "WORKBENCH",
              header_comments: Sequence[str] = (), creation_date: datetime | None = None) -> None:
    """Write :func:`format_aem`'s text to ``path`` (atomically)."""
    write_text_atomic(path, format_aem(segment, originator, header_comments, creation_date), encoding="ascii")
