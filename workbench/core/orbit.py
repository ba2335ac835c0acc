"""Orbit of the spacecraft along an arc: TLE + SGP4, or a J2/J4 numerical orbit.

Frames and units (``docs/design.md``, sections 2 and 3): positions and
velocities are in GCRS (as skyfield gives it), metres and m/s; times are an epoch (a
timezone-aware UTC :class:`datetime.datetime`) plus an array ``t_s`` of
elapsed SI seconds.

Everything works offline: the skyfield timescale is built from the data that
ships with skyfield (``builtin=True``) through a loader pointed at the
skyfield-data package, so nothing is downloaded at run time.

Public functions
----------------
skyfield_loader, timescale, datetime_utc, skyfield_times, parse_tle,
propagate_tle, zonal_acceleration, propagate_state, tle_for_circular_orbit.
The GNSS constellations are in :mod:`workbench.core.constellations`.
"""

from __future__ import annotations

import datetime as _dt
import functools
import warnings
from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.integrate import solve_ivp

if TYPE_CHECKING:
    from skyfield.iokit import Loader
    from skyfield.timelib import Time, Timescale

from workbench.core.constants import J2, J4, MU_EARTH, R_EARTH_EQ
from workbench.core.errors import InputError

DAY_S = 86400.0
_UTC = _dt.UTC
# sgp4init counts its epoch in days from 1949 December 31 00:00 UT.
_SGP4_EPOCH0 = _dt.datetime(1949, 12, 31, tzinfo=_UTC)


# ---------------------------------------------------------------------------
# Time
# ---------------------------------------------------------------------------

def skyfield_loader() -> Loader:
    """Offline skyfield :class:`~skyfield.iokit.Loader` on skyfield-data's files.

    Silences only skyfield-data's "finals2000A.all has expired" warning: we
    use skyfield's built-in Earth-orientation table, not that file.
    """
    import skyfield_data
    from skyfield.api import Loader

    with warnings.catch_warnings():
        warnings.filterwarnings(
            "ignore", message=r".*finals2000A\.all has expired.*",
            category=RuntimeWarning)
        path = skyfield_data.get_skyfield_data_path()
    return Loader(path, expire=False, verbose=False)


@functools.lru_cache(maxsize=1)
def timescale() -> Timescale:
    """The cached, offline skyfield :class:`~skyfield.timelib.Timescale`.

    Returns
    -------
    skyfield.timelib.Timescale
        Built with ``load.timescale(builtin=True)`` (leap seconds and UT1
        from the tables bundled with skyfield; no download).
    """
    with warnings.catch_warnings():
        warnings.filterwarnings(
            "ignore", message=r".*finals2000A\.all has expired.*",
            category=RuntimeWarning)
        return skyfield_loader().timescale(builtin=True)


def datetime_utc(value: _dt.datetime | str, source: str | None = "time", where: str | None = None) -> _dt.datetime:
    """Parse an ISO 8601 string or a datetime into an aware UTC datetime.

    Parameters
    ----------
    value : str or datetime.datetime
        ``"2013-05-16T21:13:00Z"``, ``"2013-05-16T21:13:00+03:00"``,
        ``"2013-05-16 21:13:00"`` (no offset: taken as UTC, as
        ``docs/formats.md`` says times are UTC) or a datetime (naive: taken as UTC;
        aware: converted to UTC). A ``pandas.Timestamp`` is a datetime.
    source, where : str, optional
        Named in the error message.

    Returns
    -------
    datetime.datetime
        Timezone-aware, ``tzinfo = timezone.utc``.

    Raises
    ------
    InputError
        When ``value`` is not a datetime nor an ISO 8601 string; the message
        quotes the offending text.
    """
    if isinstance(value, _dt.datetime):
        out = value
    elif isinstance(value, str):
        text = value.strip()
        try:
            # Python 3.11 fromisoformat reads "Z", offsets and "T" or " ".
            out = _dt.datetime.fromisoformat(text)
        except ValueError:
            raise InputError(
                f"not an ISO 8601 date and time: {value!r} "
                "(expected e.g. 2013-05-16T21:13:00Z)",
                source, where) from None
    else:
        raise InputError(
            f"not a date and time: {value!r} (expected an ISO 8601 string)",
            source, where)
    if out.tzinfo is None or out.utcoffset() is None:
        return out.replace(tzinfo=_UTC)
    return out.astimezone(_UTC)


#: Node spacing (s) of the tabulated IAU 2000A nutation angles.
_NUTATION_STEP_S = 600.0


@functools.lru_cache(maxsize=16)
def _cached_times(epoch, t_bytes):
    from skyfield.nutationlib import iau2000a_radians

    ts = timescale()
    t_s = np.frombuffer(t_bytes, dtype=float)
    t0 = ts.from_datetime(epoch)
    # Elapsed SI seconds: add them on the TAI scale (no leap-second jumps).
    t = ts.tai_jd(t0.whole + np.zeros_like(t_s), t0.tai_fraction + t_s / DAY_S)
    n_nodes = int(np.ceil((t_s.max() - t_s.min()) / _NUTATION_STEP_S)) + 2
    if t_s.size > 2 * n_nodes:
        # IAU 2000A nutation (1365 terms) costs ~0.1 ms per time and rules
        # the cost of a 1 s arc. Its shortest periods are days (the CIP
        # excludes periods under 2 days), so linear interpolation between
        # 10-minute nodes is exact to ~1e-11 rad. Skyfield supports setting
        # the angles on a Time (timelib.Time._nutation_angles; almanac.py
        # does the same with IAU 2000B).
        nodes_s = np.linspace(t_s.min(), t_s.max(), n_nodes)
        tn = ts.tai_jd(t0.whole + np.zeros_like(nodes_s),
                       t0.tai_fraction + nodes_s / DAY_S)
        d_psi, d_eps = iau2000a_radians(tn)
        t._nutation_angles_radians = (np.interp(t_s, nodes_s, d_psi),
                                      np.interp(t_s, nodes_s, d_eps))
    return t


def skyfield_times(epoch: _dt.datetime | str, t_s: ArrayLike) -> Time:
    """Skyfield :class:`~skyfield.timelib.Time` array for ``epoch + t_s``.

    The same (epoch, t_s) pair returns the same cached object, so the
    precession-nutation matrices skyfield caches on it are computed once per
    arc even when several functions of the workbench need them.

    Parameters
    ----------
    epoch : datetime.datetime or str
        Arc start (UTC; see :func:`datetime_utc`).
    t_s : array_like, shape (n,)
        Elapsed SI seconds from ``epoch``.

    Returns
    -------
    skyfield.timelib.Time
        Shape (n,).
    """
    epoch = datetime_utc(epoch)
    t_s = np.ascontiguousarray(np.atleast_1d(np.asarray(t_s, dtype=float)))
    if t_s.ndim != 1:
        raise InputError("times must be a one-dimensional array of seconds")
    return _cached_times(epoch, t_s.tobytes())


def utc_iso(epoch: _dt.datetime | str, t_s: ArrayLike, places: int = 6) -> list[str]:
    """ISO 8601 UTC time tags of ``epoch + t_s``, e.g. ``2013-05-16T21:13:00.000000Z``.

    The seconds are added on the TAI scale like every time of an arc
    (:func:`skyfield_times`), so a tag inside a leap second reads ``:60``
    (skyfield's ``Time.utc_iso`` [Sky19]).

    Parameters
    ----------
    epoch : datetime.datetime or str
        Arc start (UTC).
    t_s : array_like, shape (n,)
        Elapsed SI seconds from ``epoch``.
    places : int
        Decimal places of the seconds.

    Returns
    -------
    list of str
    """
    tags = skyfield_times(epoch, t_s).utc_iso(places=places)
    return [str(tags)] if isinstance(tags, str) else [str(s) for s in tags]


# ---------------------------------------------------------------------------
# TLE
# ---------------------------------------------------------------------------

def _tle_checksum(line):
    """Mod-10 checksum of the first 68 columns (digits, and 1 per minus sign).

    Source: the NORAD two-line element format (e.g. CelesTrak, "NORAD
    Two-Line Element Set Format"; Vallado et al. 2006, AIAA 2006-6753).
    """
    total = 0
    for ch in line[:68]:
        if ch.isdigit():
            total += int(ch)
        elif ch == "-":
            total += 1
    return total % 10


def parse_tle(lines: str | Iterable[str], source: str | None = "TLE") -> tuple[str | None, str, str]:
    """Validate a two- or three-line element set.

    Parameters
    ----------
    lines : str or sequence of str
        Two lines (TLE lines 1 and 2) or three (a name line first). Blank
        lines are ignored; a name line may carry CelesTrak's ``"0 "`` prefix.
    source : str
        Named in error messages (a file name, ``"[orbit].tle"``, ...).

    Returns
    -------
    name : str or None
    line1, line2 : str
        The element lines, trailing blanks removed.

    Raises
    ------
    InputError
        Wrong number of lines, a line not starting with ``"1 "``/``"2 "``, a
        length other than 69 columns, a bad mod-10 checksum, different
        catalogue numbers in the two lines, or fields SGP4 cannot read. The
        error names ``source`` and the line (``"line 3 (TLE line 2)"``,
        counting the lines as given, blank ones included).
    """
    if isinstance(lines, str):
        lines = lines.splitlines()
    try:
        raw = [str(s).rstrip("\r\n").rstrip() for s in lines]
    except TypeError:
        raise InputError("a TLE must be a list of two or three lines", source) from None
    numbered = [(i + 1, s) for i, s in enumerate(raw) if s.strip()]
    if len(numbered) not in (2, 3):
        raise InputError(
            f"a TLE has two lines (or three with a name line), found {len(numbered)}",
            source)
    name = None
    if len(numbered) == 3:
        name = numbered[0][1].strip()
        if name.startswith("0 "):
            name = name[2:].strip()
        numbered = numbered[1:]
    out = []
    for expected, (lineno, text) in zip((1, 2), numbered, strict=True):
        where = f"line {lineno} (TLE line {expected})"
        text = text.lstrip()
        if not text.startswith(f"{expected} "):
            raise InputError(
                f"TLE line {expected} must start with '{expected} ', got {text[:10]!r}",
                source, where)
        if len(text) != 69:
            raise InputError(
                f"a TLE line has 69 columns, this one has {len(text)}", source, where)
        last = text[68]
        if not last.isdigit():
            raise InputError(
                f"checksum column 69 must be a digit, got {last!r}", source, where)
        want = _tle_checksum(text)
        if int(last) != want:
            raise InputError(
                f"checksum error: column 69 says {last}, the line sums to {want} (mod 10)",
                source, where)
        out.append(text)
    line1, line2 = out
    if line1[2:7] != line2[2:7]:
        raise InputError(
            f"catalogue numbers differ: {line1[2:7]!r} in line 1, {line2[2:7]!r} in line 2",
            source, f"line {numbered[1][0]} (TLE line 2)")
    from sgp4.api import Satrec

    try:
        sat = Satrec.twoline2rv(line1, line2)
    except (ValueError, RuntimeError) as exc:
        raise InputError(f"SGP4 cannot read the elements: {exc}", source) from None
    if sat.error:
        from sgp4.api import SGP4_ERRORS

        raise InputError(
            f"SGP4 rejects the elements: {SGP4_ERRORS.get(sat.error, sat.error)}",
            source)
    return name, line1, line2


def propagate_tle(line1: str, line2: str, epoch: _dt.datetime | str, t_s: ArrayLike,
                  source: str | None = "TLE") -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Position and velocity from a TLE through SGP4, in GCRS.

    Uses skyfield's :class:`~skyfield.sgp4lib.EarthSatellite` (sgp4 library,
    WGS 72 constants as in the TLE standard; TEME rotated to GCRS by
    skyfield), following Vallado, Crawford, Hujsak & Kelso, "Revisiting
    Spacetrack Report #3", AIAA 2006-6753.

    Parameters
    ----------
    line1, line2 : str
        TLE lines (validated with :func:`parse_tle`).
    epoch : datetime.datetime or str
        Arc start, UTC.
    t_s : array_like, shape (n,)
        Seconds from ``epoch``.
    source : str
        Named in error messages.

    Returns
    -------
    r_eci : ndarray, shape (n, 3)
        GCRS position, m.
    v_eci : ndarray, shape (n, 3)
        GCRS velocity, m/s.

    Raises
    ------
    InputError
        Invalid TLE, or SGP4 reports an error (decayed satellite, eccentricity
        out of range, ...) at some time of the arc.
    """
    from skyfield.api import EarthSatellite

    _, line1, line2 = parse_tle([line1, line2], source)
    t = skyfield_times(epoch, t_s)
    sat = EarthSatellite(line1, line2, ts=timescale())
    pos = sat.at(t)
    messages = pos.message if isinstance(pos.message, list) else [pos.message]
    bad = [i for i, m in enumerate(messages) if m]
    r_eci = np.asarray(pos.position.m, dtype=float).reshape(3, -1).T
    v_eci = np.asarray(pos.velocity.m_per_s, dtype=float).reshape(3, -1).T
    if not bad:
        finite = np.isfinite(r_eci).all(axis=1) & np.isfinite(v_eci).all(axis=1)
        bad = list(np.flatnonzero(~finite))
        msg = "non-finite SGP4 output"
    else:
        msg = messages[bad[0]]
    if bad:
        i = bad[0]
        t_bad = np.atleast_1d(np.asarray(t_s, dtype=float))[i]
        raise InputError(
            f"SGP4 propagation failed at t = {t_bad:g} s after "
            f"{datetime_utc(epoch).isoformat()} ({len(bad)} of {len(messages)} "
            f"times): {msg}", source)
    return r_eci, v_eci


# ---------------------------------------------------------------------------
# Numerical orbit with zonal harmonics
# ---------------------------------------------------------------------------

def zonal_acceleration(r_eci: ArrayLike, zonal: Sequence[int] = (2, 4)) -> NDArray[np.float64]:
    """Gravitational acceleration of a point-mass Earth plus J2 and J4.

    From the zonal potential (Vallado, Fundamentals of Astrodynamics and
    Applications, 4th ed., sec. 8.6.1, eq. 8-17 to 8-19; Montenbruck & Gill,
    Satellite Orbits, sec. 3.2)::

        U = mu/r [1 - J2 (R/r)^2 P2(z/r) - J4 (R/r)^4 P4(z/r)],  a = grad U

        a_J2 = -3/2 J2 mu R^2 / r^5 * ( x (1 - 5 z^2/r^2),
                                         y (1 - 5 z^2/r^2),
                                         z (3 - 5 z^2/r^2) )
        a_J4 = 15/8 J4 mu R^4 / r^7 * ( x (1 - 14 z^2/r^2 + 21 z^4/r^4),
                                         y (1 - 14 z^2/r^2 + 21 z^4/r^4),
                                         z (5 - 70/3 z^2/r^2 + 21 z^4/r^4) )

    with R = R_EARTH_EQ and J2, J4 of EGM96 (:mod:`workbench.core.constants`).

    Approximation: GCRS z is taken as the Earth's rotation axis. The true
    axis (the CIP) is off GCRS z by precession-nutation, about 0.19 deg in
    2014; the zonal field is then mis-tilted by that angle, an along-orbit
    error of a few metres over a 68-minute arc, far below what attitude
    reconstruction needs.

    Parameters
    ----------
    r_eci : array_like, shape (..., 3)
        Position, m.
    zonal : tuple of int
        Zonal degrees to include, any of 2 and 4; ``()`` is two-body.

    Returns
    -------
    ndarray, shape (..., 3)
        Acceleration, m/s^2.
    """
    r_eci = np.asarray(r_eci, dtype=float)
    x, y, z = r_eci[..., 0], r_eci[..., 1], r_eci[..., 2]
    r2 = x * x + y * y + z * z
    r = np.sqrt(r2)
    acc = -MU_EARTH / (r2 * r)[..., None] * r_eci
    s2 = z * z / r2  # (z/r)^2
    if 2 in zonal:
        k = -1.5 * J2 * MU_EARTH * R_EARTH_EQ ** 2 / (r2 * r2 * r)
        fxy = k * (1.0 - 5.0 * s2)
        acc = acc + np.stack([fxy * x, fxy * y, k * (3.0 - 5.0 * s2) * z], axis=-1)
    if 4 in zonal:
        k = 1.875 * J4 * MU_EARTH * R_EARTH_EQ ** 4 / (r2 * r2 * r2 * r)
        fxy = k * (1.0 - 14.0 * s2 + 21.0 * s2 * s2)
        fz = k * (5.0 - 70.0 / 3.0 * s2 + 21.0 * s2 * s2)
        acc = acc + np.stack([fxy * x, fxy * y, fz * z], axis=-1)
    return acc


def propagate_state(r0_eci: ArrayLike, v0_eci: ArrayLike, t_s: ArrayLike, zonal: Iterable[int] = (2, 4),
                    rtol: float = 1e-11, atol: float = 1e-6) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Numerical orbit from a state vector with the J2 and J4 zonal harmonics.

    Integrates ``r'' = a(r)`` (:func:`zonal_acceleration`) with scipy's
    ``solve_ivp`` DOP853 (Hairer, Norsett & Wanner, Solving ODEs I) at
    ``rtol = 1e-11``, ``atol = 1e-6`` (m and m/s) and samples the dense
    output at ``t_s``.

    Parameters
    ----------
    r0_eci, v0_eci : array_like, shape (3,)
        GCRS state at ``t = 0`` (m, m/s).
    t_s : array_like, shape (n,)
        Output times, seconds from the state epoch, any order and sign
        (``t_s[0]`` is usually 0).
    zonal : tuple of int
        Subset of (2, 4); ``()`` gives the Keplerian orbit.
    rtol, atol : float
        Integrator tolerances.

    Returns
    -------
    r_eci : ndarray, shape (n, 3)
        Position, m.
    v_eci : ndarray, shape (n, 3)
        Velocity, m/s.
    """
    zonal = tuple(int(k) for k in zonal)
    unknown = [k for k in zonal if k not in (2, 4)]
    if unknown:
        raise InputError(f"zonal harmonics available: 2 and 4, not {unknown}")
    r0 = np.asarray(r0_eci, dtype=float).reshape(3)
    v0 = np.asarray(v0_eci, dtype=float).reshape(3)
    if not (np.isfinite(r0).all() and np.isfinite(v0).all()):
        raise InputError("the orbit state vector has non-finite components")
    if np.linalg.norm(r0) <= R_EARTH_EQ * 0.99:
        raise InputError(
            f"the orbit state vector is inside the Earth (|r| = {np.linalg.norm(r0):.0f} m)")
    t_s = np.atleast_1d(np.asarray(t_s, dtype=float))
    y0 = np.concatenate([r0, v0])

    def rhs(_t: float, y: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.concatenate([y[3:], zonal_acceleration(y[:3], zonal)])

    out = np.empty((t_s.size, 6))
    for sign in (1.0, -1.0):
        mask = (t_s >= 0.0) if sign > 0 else (t_s < 0.0)
        if not mask.any():
            continue
        t_end = float(t_s[mask].max() if sign > 0 else t_s[mask].min())
        if t_end == 0.0:
            out[mask] = y0
            continue
        sol = solve_ivp(rhs, (0.0, t_end), y0, method="DOP853", rtol=rtol,
                        atol=atol, dense_output=True)
        if not sol.success:
            raise InputError(f"orbit integration failed: {sol.message}")
        out[mask] = sol.sol(t_s[mask]).T
    return out[:, :3], out[:, 3:]


# ---------------------------------------------------------------------------
# Synthetic TLE
# ---------------------------------------------------------------------------

def tle_for_circular_orbit(epoch: _dt.datetime | str, altitude_m: float, inclination_deg: float,
                           raan_deg: float = 0.0, arg_lat_deg: float = 0.0, norad_id: int = 99999,
                           name: str = "SYNTHETIC", eccentricity: float = 1e-4,
                           bstar: float = 0.0) -> tuple[str, str]:
    """A TLE for a near-circular orbit, written by sgp4's own exporter.

    Builds a :class:`sgp4.api.Satrec` with ``sgp4init`` (WGS 72, improved
    mode, the constants TLEs are made for) and writes it with
    :func:`sgp4.exporter.export_tle`. The mean motion is chosen so that the
    SGP4 orbit's time-averaged geocentric distance over the first period is
    ``R_EARTH_EQ + altitude_m``: starting from Kepler's third law, the
    Kozai mean motion is corrected a few times by ``(r_mean / r_target)^1.5``
    (this absorbs the Kozai/Brouwer conversion and the J2 short-period
    radius offset of SGP4, about 2 km at 570 km, 65 deg).

    Parameters
    ----------
    epoch : datetime.datetime or str
        TLE epoch (UTC).
    altitude_m : float
        Mean altitude above the equatorial radius, m (mean |r| - R_EARTH_EQ).
    inclination_deg, raan_deg, arg_lat_deg : float
        Mean inclination, right ascension of the ascending node (TEME of
        epoch) and argument of latitude at epoch, degrees. The argument of
        perigee is 0, so the mean anomaly is ``arg_lat_deg``.
    norad_id : int
        Catalogue number, 0..99999.
    name : str
        Satellite name, used in error messages (a TLE's two lines carry no
        name; write it as a third line if wanted).
    eccentricity : float
        Small mean eccentricity (default 1e-4).
    bstar : float
        SGP4 drag term, 1/earth radii (default 0: no drag).

    Returns
    -------
    line1, line2 : str
    """
    from sgp4.api import WGS72, Satrec
    from sgp4.exporter import export_tle

    epoch = datetime_utc(epoch)
    if not 0.0 <= inclination_deg <= 180.0:
        raise InputError(f"inclination must be within 0..180 deg, got {inclination_deg}", name)
    if not 0.0 <= eccentricity < 0.1:
        raise InputError(f"eccentricity must be small (0 <= e < 0.1), got {eccentricity}", name)
    if not 0 <= int(norad_id) <= 99999:
        raise InputError(f"catalogue number must be within 0..99999, got {norad_id}", name)
    if altitude_m < 100e3:
        raise InputError(f"altitude below 100 km is not an orbit: {altitude_m} m", name)
    r_target = R_EARTH_EQ + float(altitude_m)
    days = (epoch - _SGP4_EPOCH0).total_seconds() / DAY_S
    incl = np.radians(inclination_deg)
    raan = np.radians(raan_deg) % (2 * np.pi)
    mean_anom = np.radians(arg_lat_deg) % (2 * np.pi)
    n_rad_min = np.sqrt(MU_EARTH / r_target ** 3) * 60.0  # rad/min, Kepler

    def make(n):
        sat = Satrec()
        sat.sgp4init(WGS72, "i", int(norad_id), days, float(bstar), 0.0, 0.0,
                     float(eccentricity), 0.0, incl, mean_anom, n, raan)
        return sat

    for _ in range(6):
        sat = make(n_rad_min)
        period_min = 2 * np.pi / n_rad_min
        tsince = np.linspace(0.0, period_min, 181)[:-1]
        jd = np.full(tsince.shape, sat.jdsatepoch)
        fr = sat.jdsatepochF + tsince / 1440.0
        err, r_km, _ = sat.sgp4_array(jd, fr)
        if np.any(err):
            raise InputError("SGP4 cannot propagate this orbit (too low?)", name)
        r_mean = np.linalg.norm(r_km, axis=1).mean() * 1e3
        ratio = r_mean / r_target
        n_rad_min *= ratio ** 1.5
        if abs(ratio - 1.0) < 1e-8:
            break
    sat = make(n_rad_min)
    sat.classification = "U"
    line1, line2 = export_tle(sat)
    return line1, line2
