"""GNSS constellations for method G: satellites from TLE files or nominal slot tables, propagated along an arc.

Frames and units as in :mod:`workbench.core.orbit` (GCRS, metres, SGP4 through
skyfield offline); the satellite identifiers are RINEX-style (``G05``, ``R12``)
(``docs/design.md``, section 6).

Public functions
----------------
normalize_satellite_id, gnss_id_from_name, read_constellation_tle,
walker_elements, nominal_constellation, load_constellations,
propagate_constellation.
"""

from __future__ import annotations

import datetime as _dt
import math
import os
import re as _re
from collections.abc import Iterable
from dataclasses import dataclass as _dataclass
from dataclasses import field as _field
from typing import cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from workbench.core.constants import MU_EARTH
from workbench.core.errors import InputError
from workbench.core.orbit import DAY_S, datetime_utc, parse_tle, skyfield_times, timescale

_UTC = _dt.UTC


@_dataclass
class GnssSatellite:
    """One GNSS satellite of a constellation file or of a nominal constellation.

    Attributes
    ----------
    id : str
        ``G05``, ``R720``, ``E11``, ``C30``... (``docs/formats.md``, satellite ids).
    name : str
        The name line of the TLE (or the nominal slot, ``"GPS slot A1"``).
    line1, line2 : str or None
        TLE lines (None for a nominal satellite).
    elements : tuple or None
        Nominal circular orbit ``(a_m, inclination_rad, raan_rad, arg_lat_rad)``
        at the arc epoch (None for a TLE satellite).
    """

    id: str
    name: str
    line1: str | None = None
    line2: str | None = None
    elements: tuple[float, float, float, float] | None = None


@_dataclass
class Constellation:
    """GNSS satellites and, once propagated, their GCRS positions.

    Attributes
    ----------
    satellites : list of GnssSatellite
    skipped : list of (str, str)
        (name, reason) of the entries of the files that carry no usable id.
    """

    satellites: list[GnssSatellite]
    skipped: list[tuple[str, str]] = _field(default_factory=list)

    @property
    def ids(self) -> list[str]:
        return [s.id for s in self.satellites]

    def __add__(self, other: Constellation) -> Constellation:
        ids = set(self.ids)
        dup = [s.id for s in other.satellites if s.id in ids]
        if dup:
            raise InputError(f"satellite {dup[0]} appears in two constellation files")
        return Constellation(self.satellites + other.satellites, self.skipped + other.skipped)


_SAT_ID = _re.compile(r"^([A-Z])0*(\d+)([A-Z]?)$")


def normalize_satellite_id(text: str) -> str:
    """Normalise a GNSS satellite id (``docs/formats.md``, "GNSS log CSV").

    ``G``, ``E``, ``C`` + PRN get two digits (``G5`` -> ``G05``); ``R`` keeps
    the GLONASS number as written (``R720``, ``R702K``). Letters are made
    upper case.

    Raises
    ------
    ValueError
        When ``text`` is not an id of that form.
    """
    token = text.strip().upper()
    match = _SAT_ID.match(token)
    if not match:
        raise ValueError(f"not a satellite id: {text!r}")
    system, number, suffix = match.groups()
    if system in "GEC":
        if suffix or not 1 <= int(number) <= 99:
            raise ValueError(f"not a satellite id: {text!r} ({system} + PRN 1..99)")
        return f"{system}{int(number):02d}"
    if system == "R":
        # _SAT_ID matched: "R" and digits always follow
        digits = cast(_re.Match[str], _re.match(r"^R(\d+)", token)).group(1)
        if int(digits) == 0:
            raise ValueError(f"not a satellite id: {text!r}")
        return f"R{digits}{suffix}"
    raise ValueError(f"not a satellite id: {text!r} (systems are G, R, E, C)")


_PAREN = _re.compile(r"\(([^()]*)\)\s*$")


def gnss_id_from_name(name: str) -> str | None:
    """The id (``docs/formats.md``) of a GNSS satellite from its CelesTrak name line.

    ``GPS BIIR-2  (PRN 13)`` -> ``G13``; ``COSMOS 2433 (720)`` -> ``R720``
    (the GLONASS number in the parentheses); ``GSAT0101 (PRN E11)`` ->
    ``E11``; ``BEIDOU-3 M1 (C19)`` -> ``C19``.

    Returns
    -------
    str or None
        None when the name has no number in parentheses (CelesTrak lists a
        few new satellites so before a PRN is assigned).
    """
    m = _PAREN.search(name.strip())
    if not m:
        return None
    inner = m.group(1).strip().upper()
    inner = _re.sub(r"^PRN\s*", "", inner)
    if inner[:1] in ("G", "R", "E", "C") and inner[1:2].isdigit():
        token = inner
    elif inner[:1].isdigit():
        upper = name.upper()
        if "COSMOS" in upper or "GLONASS" in upper:
            token = "R" + inner
        elif "GPS" in upper or "NAVSTAR" in upper:
            token = "G" + inner
        else:
            return None
    else:
        return None
    try:
        return normalize_satellite_id(token)
    except ValueError:
        return None


def read_constellation_tle(path_or_text: str | os.PathLike[str], source: str | None = None) -> Constellation:
    """Read a CelesTrak three-line GNSS element file.

    Parameters
    ----------
    path_or_text : str or path-like
        A file (``gps-ops.txt``, ``glo-ops.txt``, ``galileo.txt``,
        ``beidou.txt``...) or its text (a string containing a newline).
    source : str, optional
        Named in error messages (default the path).

    Returns
    -------
    Constellation
        Satellites in file order; entries whose name has no id in
        parentheses are listed in ``skipped``.

    Raises
    ------
    InputError
        Unreadable file, a line count that is not a multiple of three, a bad
        element set (named by its line number), or an id given twice.
    """
    from pathlib import Path
    if isinstance(path_or_text, str) and "\n" in path_or_text:
        text, src = path_or_text, source or "constellation"
    else:
        p = Path(path_or_text)
        src = source or str(p)
        try:
            text = p.read_text(encoding="utf-8-sig")
        except (OSError, UnicodeDecodeError) as e:
            raise InputError(f"cannot read the constellation file ({getattr(e, 'strerror', None) or e})",
                             src) from None
    lines = [(i + 1, s.rstrip()) for i, s in enumerate(text.splitlines()) if s.strip()]
    if not lines:
        raise InputError("the constellation file is empty", src)
    if len(lines) % 3:
        raise InputError(f"a three-line element file has a multiple of 3 lines, found {len(lines)} "
                         "(name, line 1, line 2 per satellite)", src)
    sats: list[GnssSatellite] = []
    skipped: list[tuple[str, str]] = []
    seen: dict[str, int] = {}
    for k in range(0, len(lines), 3):
        (n0, name), (n1, l1), (n2, l2) = lines[k:k + 3]
        if name.lstrip().startswith(("1 ", "2 ")):
            raise InputError("expected a name line, found an element line", src, f"line {n0}")
        try:
            # three lines given: the name is a str
            name, l1, l2 = cast("tuple[str, str, str]", parse_tle([name, l1, l2], source=src))
        except InputError as e:
            raise InputError(e.message, src, f"lines {n0}-{n2} ({e.where or 'element set'})") from None
        sid = gnss_id_from_name(name)
        if sid is None:
            skipped.append((name, "no PRN or GLONASS number in parentheses"))
            continue
        if sid in seen:
            raise InputError(f"satellite {sid} is listed twice (lines {seen[sid]} and {n0})", src,
                             f"line {n0}")
        seen[sid] = n0
        sats.append(GnssSatellite(id=sid, name=name, line1=l1, line2=l2))
    if not sats:
        raise InputError("no satellite with an id in the constellation file", src)
    return Constellation(sats, skipped)


#: GPS baseline 24-slot constellation: slot -> (RAAN deg, argument of
#: latitude deg) at 0000Z 1 July 1993 (Greenwich hour angle 18h 36m 14.4s),
#: inclination 55 deg, semi-major axis 26 559.7 km. Source: GPS Standard
#: Positioning Service Performance Standard, 5th ed. (April 2020), Table
#: 3.2-1 (the same slots as Table 3-1 of the 2001 edition).
GPS_BASELINE_SLOTS = {
    "A1": (272.847, 268.126), "A2": (272.847, 161.786), "A3": (272.847, 11.676), "A4": (272.847, 41.806),
    "B1": (332.847, 80.956), "B2": (332.847, 173.336), "B3": (332.847, 309.976), "B4": (332.847, 204.376),
    "C1": (32.847, 111.876), "C2": (32.847, 11.796), "C3": (32.847, 339.666), "C4": (32.847, 241.556),
    "D1": (92.847, 135.226), "D2": (92.847, 265.446), "D3": (92.847, 35.156), "D4": (92.847, 167.356),
    "E1": (152.847, 197.046), "E2": (152.847, 302.596), "E3": (152.847, 66.066), "E4": (152.847, 333.686),
    "F1": (212.847, 238.886), "F2": (212.847, 345.226), "F3": (212.847, 105.206), "F4": (212.847, 135.346),
}
_GPS_EPOCH = _dt.datetime(1993, 7, 1, tzinfo=_UTC)
_GPS_GHA_DEG = (18 + 36 / 60 + 14.4 / 3600) * 15.0
_GPS_A_M = 26559.7e3

#: Walker constellations t/p/f: (total, planes, phasing, inclination deg,
#: semi-major axis m, id letter). GLONASS: 3 planes x 8 slots 45 deg apart,
#: 64.8 deg, 25 510 km, planes shifted by 15 deg in argument of latitude
#: (GLONASS ICD, Edition 5.1, 2008, section 3.5: a Walker 24/3/1); Galileo:
#: Walker 24/3/1, 56 deg, 29 600 km (Galileo OS SIS ICD v2.0, 2021,
#: section 3.1 / Annex on the reference constellation); BeiDou MEO: Walker
#: 24/3/1, 55 deg, 27 906 km (BeiDou SIS ICD Open Service B1C, 2017,
#: section 3: 21 528 km altitude).
WALKER = {
    "glonass": (24, 3, 1, 64.8, 25510e3, "R"),
    "galileo": (24, 3, 1, 56.0, 29600e3, "E"),
    "beidou": (24, 3, 1, 55.0, 27906e3, "C"),
}
#: What ``"nominal"`` stands for: the published method's GPS and GLONASS.
NOMINAL_SYSTEMS = ("gps", "glonass")


def walker_elements(total: int, planes: int, phasing: int, inclination_deg: float, a_m: float,
                    raan0_deg: float = 0.0, u0_deg: float = 0.0) -> list[tuple[float, float, float, float]]:
    """Circular-orbit elements of a Walker delta constellation t/p/f.

    Walker, J. G., "Satellite constellations", J. Br. Interplanet. Soc. 37
    (1984) 559-572: plane k (0..p-1) at RAAN ``360 k / p``, satellite j
    (0..t/p-1) at argument of latitude ``360 j p / t + 360 f k / t``.

    Returns
    -------
    list of (a_m, inclination_rad, raan_rad, arg_lat_rad)
    """
    s = total // planes
    out = []
    for k in range(planes):
        for j in range(s):
            raan = raan0_deg + 360.0 * k / planes
            u = u0_deg + 360.0 * j / s + 360.0 * phasing * k / total
            out.append((a_m, math.radians(inclination_deg), math.radians(raan % 360.0),
                        math.radians(u % 360.0)))
    return out


def nominal_constellation(epoch: _dt.datetime | str, systems: Iterable[str] = NOMINAL_SYSTEMS) -> Constellation:
    """The built-in nominal GNSS constellation at ``epoch``.

    GPS: the 24 baseline slots of :data:`GPS_BASELINE_SLOTS`, carried from
    the 1993 reference epoch to ``epoch`` by the repeat ground track (the
    orbits keep their longitude of the ascending node and make two
    revolutions per sidereal day: RAAN grows with Greenwich mean sidereal
    time, the argument of latitude twice as fast). GLONASS, Galileo and
    BeiDou MEO: Walker 24/3/1 geometry (:data:`WALKER`) with the first
    plane's node at RAAN 0 at ``epoch`` (their absolute phase is arbitrary
    here; only the geometry is nominal).

    Ids: ``G01``..``G24`` (slots A1..F4 in order), ``R1``..``R24`` (the
    GLONASS slot numbers, plane 1 = slots 1-8), ``E01``..``E24``,
    ``C01``..``C24``. They are slot labels, not the PRNs of real satellites.

    Parameters
    ----------
    epoch : datetime or str
    systems : sequence of {"gps", "glonass", "galileo", "beidou"}

    Returns
    -------
    Constellation
    """
    epoch = datetime_utc(epoch)
    sats = []
    for system in systems:
        if system == "gps":
            ts = timescale()
            gmst_now = ts.from_datetime(epoch).gmst * 15.0
            d_theta = gmst_now - _GPS_GHA_DEG
            for i, (slot, (raan, u)) in enumerate(GPS_BASELINE_SLOTS.items()):
                el = (_GPS_A_M, math.radians(55.0), math.radians((raan + d_theta) % 360.0),
                      math.radians((u + 2.0 * d_theta) % 360.0))
                sats.append(GnssSatellite(id=f"G{i + 1:02d}", name=f"GPS slot {slot}", elements=el))
        elif system in WALKER:
            t_, p_, f_, inc, a, letter = WALKER[system]
            for i, el in enumerate(walker_elements(t_, p_, f_, inc, a)):
                sid = f"R{i + 1}" if letter == "R" else f"{letter}{i + 1:02d}"
                sats.append(GnssSatellite(id=sid, name=f"{system} nominal slot {i + 1}", elements=el))
        else:
            raise InputError(f"unknown nominal constellation {system!r} (gps, glonass, galileo, beidou)",
                             "constellations")
    return Constellation(sats)


def load_constellations(sources: Iterable[str | os.PathLike[str]], epoch: _dt.datetime | str) -> Constellation:
    """Constellations named in a case's ``[gnss].constellations``.

    Parameters
    ----------
    sources : sequence of str
        TLE file paths, ``"nominal"`` (GPS + GLONASS), or ``"nominal-gps"``,
        ``"nominal-glonass"``, ``"nominal-galileo"``, ``"nominal-beidou"``.
    epoch : datetime or str
        Arc start (the nominal geometry is placed at it).

    Returns
    -------
    Constellation
    """
    total = Constellation([])
    for s in sources:
        s = str(s)
        if s == "nominal":
            c = nominal_constellation(epoch)
        elif s.startswith("nominal-"):
            c = nominal_constellation(epoch, (s[len("nominal-"):],))
        else:
            c = read_constellation_tle(s)
        try:
            total = total + c
        except InputError as e:
            raise InputError(e.message, s) from None
    return total


def _circular_positions(elements, t_s):
    """GCRS positions (m) of circular two-body orbits, shape (n_sat, n, 3)."""
    el = np.asarray(elements, dtype=float)
    a, inc, raan, u0 = el.T
    n = np.sqrt(MU_EARTH / a ** 3)
    u = u0[:, None] + n[:, None] * np.asarray(t_s, dtype=float)[None, :]
    # r = a (cos u P + sin u Q): P the node direction, Q 90 deg ahead in the plane
    P = np.stack([np.cos(raan), np.sin(raan), np.zeros_like(raan)], -1)
    Q = np.stack([-np.sin(raan) * np.cos(inc), np.cos(raan) * np.cos(inc), np.sin(inc)], -1)
    return a[:, None, None] * (np.cos(u)[..., None] * P[:, None] + np.sin(u)[..., None] * Q[:, None])


def propagate_constellation(constellation: Constellation, epoch: _dt.datetime | str,
                            t_s: ArrayLike) -> NDArray[np.float64]:

    """GCRS positions of every satellite of a constellation on ``epoch + t_s``.

    TLE satellites go through SGP4 as one vectorised
    :class:`sgp4.api.SatrecArray` call (Vallado et al., AIAA 2006-6753), the
    TEME output rotated to GCRS with skyfield's ``TEME.rotation_at`` (what
    :class:`skyfield.sgp4lib.EarthSatellite` does for one satellite);
    nominal satellites follow circular two-body orbits.

    Parameters
    ----------
    constellation : Constellation
    epoch : datetime or str
    t_s : array_like, shape (n,)

    Returns
    -------
    ndarray, shape (n_sat, n, 3)
        Positions, m, in the constellation's satellite order.

    Raises
    ------
    InputError
        When SGP4 fails for a satellite (named by its id).
    """
    from sgp4.api import SGP4_ERRORS, Satrec, SatrecArray
    from skyfield.sgp4lib import TEME

    t_s = np.atleast_1d(np.asarray(t_s, dtype=float))
    sats = constellation.satellites
    out = np.empty((len(sats), t_s.size, 3))
    tle = [i for i, s in enumerate(sats) if s.line1 is not None]
    nom = [i for i, s in enumerate(sats) if s.line1 is None]
    if nom:
        out[nom] = _circular_positions([sats[i].elements for i in nom], t_s)
    if tle:
        t = skyfield_times(epoch, t_s)
        arr = SatrecArray([Satrec.twoline2rv(sats[i].line1, sats[i].line2) for i in tle])
        # UTC Julian date as skyfield's EarthSatellite passes it (TLE epochs are UTC)
        jd = np.asarray(t.whole, dtype=float) * np.ones(t_s.size)
        fr = np.asarray(t.tai_fraction - t._leap_seconds() / DAY_S, dtype=float) * np.ones(t_s.size)
        err, r_km, _ = arr.sgp4(jd, fr)
        bad = np.argwhere(err != 0)
        if bad.size:
            i, j = bad[0]
            raise InputError(f"SGP4 fails for {sats[tle[i]].id} at t = {t_s[j]:g} s: "
                             f"{SGP4_ERRORS.get(int(err[i, j]), err[i, j])}", sats[tle[i]].name)
        R = TEME.rotation_at(t)                          # GCRS -> TEME, (3, 3, n)
        R = np.broadcast_to(R if R.ndim == 3 else R[..., None], (3, 3, t_s.size))
        # r_gcrs = R^T r_teme
        out[tle] = np.einsum("jin,snj->sni", R, r_km) * 1e3
    return out
