"""The spacecraft's environment along an arc: Sun, shadow, geomagnetic field, air.

Every function is vectorised over the n times of an arc and works offline
(JPL DE421 and skyfield's built-in Earth-orientation tables from the
skyfield-data / skyfield packages, IGRF-14 coefficients shipped with ppigrf).
Vectors are GCRS ("ECI"), SI units (m, s, rad, tesla, kg/m^3). An arc is an
epoch (aware UTC datetime, see :func:`workbench.core.orbit.datetime_utc`) plus an
array ``t_s`` of elapsed seconds.

Public functions
----------------
ephemeris, sun_position_eci, illuminated_fraction, geodetic_position,
geomagnetic_field_eci, dipole_coefficients, atmosphere_density,
relative_velocity_eci.
"""

from __future__ import annotations

import functools
import warnings
from datetime import datetime
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from workbench.core.constants import OMEGA_EARTH, R_EARTH_MEAN, R_SUN
from workbench.core.errors import InputError
from workbench.core.orbit import datetime_utc, skyfield_loader, skyfield_times

if TYPE_CHECKING:
    from skyfield.jpllib import SpiceKernel

#: IGRF reference radius (km), the "a" of the Gauss coefficients.
IGRF_RADIUS_KM = 6371.2
_NT = 1e-9  # tesla per nanotesla


# ---------------------------------------------------------------------------
# Sun and shadow
# ---------------------------------------------------------------------------

@functools.lru_cache(maxsize=1)
def ephemeris() -> SpiceKernel:
    """The cached JPL DE421 ephemeris shipped with skyfield-data (offline).

    Returns
    -------
    skyfield.jpllib.SpiceKernel
        Covers 1899-07-29 to 2053-10-09.
    """
    with warnings.catch_warnings():
        # skyfield keeps the kernel file open for the life of the process.
        warnings.simplefilter("ignore", ResourceWarning)
        return skyfield_loader()("de421.bsp")


def sun_position_eci(epoch: datetime | str, t_s: ArrayLike) -> NDArray[np.float64]:
    """Geocentric position of the Sun in GCRS.

    Geometric vector ``(sun - earth).at(t)`` of JPL DE421 (Folkner et al.
    2008, IPN Progress Report 42-178) through skyfield. Light time and
    aberration (about 20 arcsec, a 0.1 s shift of shadow edges in LEO) are
    not applied.

    Parameters
    ----------
    epoch : datetime.datetime or str
        Arc start, UTC.
    t_s : array_like, shape (n,)
        Seconds from ``epoch``.

    Returns
    -------
    ndarray, shape (n, 3)
        Sun position, m.
    """
    t = skyfield_times(epoch, t_s)
    eph = ephemeris()
    _check_ephemeris_span(t, epoch)
    pos = (eph["sun"] - eph["earth"]).at(t).position.m
    return np.asarray(pos, dtype=float).reshape(3, -1).T


def _check_ephemeris_span(t, epoch):
    # DE421 covers JD 2414864.5 .. 2471184.5 (1899-07-29 .. 2053-10-09).
    jd = np.atleast_1d(t.tt)
    if jd.min() < 2414865.0 or jd.max() > 2471184.0:
        raise InputError(
            f"the arc starting {datetime_utc(epoch).isoformat()} is outside the "
            "DE421 ephemeris (1899-07-29 to 2053-10-09)")


def illuminated_fraction(r_eci: ArrayLike, sun_eci: ArrayLike, model: str = "conical",
                         radius_m: float = R_EARTH_MEAN) -> NDArray[np.float64]:
    """Fraction of the solar disc seen from the spacecraft (Earth shadow).

    * ``"cylindrical"``: 0 when the spacecraft is behind the Earth
      (``r . s < 0``) and within ``radius_m`` of the Earth-Sun line, else 1
      (Montenbruck & Gill, Satellite Orbits, sec. 3.4.2, eq. 3.86; Vallado,
      Fundamentals of Astrodynamics, sec. 5.3).
    * ``"conical"``: umbra, penumbra and annular phases from the apparent
      radii of the Sun ``a = asin(R_sun / |s - r|)`` and the Earth
      ``b = asin(radius_m / |r|)`` and their separation
      ``c = acos(-r . (s - r) / (|r| |s - r|))``; in partial occultation the
      occulted area of the solar disc is
      ``A = a^2 acos(x/a) + b^2 acos((c - x)/b) - c y`` with
      ``x = (c^2 + a^2 - b^2) / (2c)``, ``y = sqrt(a^2 - x^2)`` and the
      fraction is ``1 - A / (pi a^2)`` (Montenbruck & Gill, Satellite Orbits,
      sec. 3.4.2, eq. 3.87 to 3.94).

    The Earth is a sphere of radius ``radius_m``: ``R_EARTH_MEAN`` (6371 km)
    by default, used for both models (the flattening moves shadow edges by a
    few seconds; no atmosphere is modelled).

    Parameters
    ----------
    r_eci : array_like, shape (n, 3)
        Spacecraft position, m.
    sun_eci : array_like, shape (n, 3)
        Geocentric Sun position, m (:func:`sun_position_eci`).
    model : {"conical", "cylindrical"}
    radius_m : float
        Radius of the occulting Earth sphere.

    Returns
    -------
    ndarray, shape (n,)
        Illuminated fraction in [0, 1] (1 in full sunlight).
    """
    r = np.asarray(r_eci, dtype=float)
    s = np.asarray(sun_eci, dtype=float)
    r, s = np.broadcast_arrays(r, s)
    if model == "cylindrical":
        s_hat = s / np.linalg.norm(s, axis=-1, keepdims=True)
        along = np.sum(r * s_hat, axis=-1)
        perp = np.linalg.norm(r - along[..., None] * s_hat, axis=-1)
        return np.where((along < 0.0) & (perp < radius_m), 0.0, 1.0)
    if model != "conical":
        raise InputError(
            f"unknown shadow model {model!r}: use 'cylindrical' or 'conical'",
            "case", "[model].shadow")
    d = s - r  # spacecraft to Sun
    r_norm = np.linalg.norm(r, axis=-1)
    d_norm = np.linalg.norm(d, axis=-1)
    a = np.arcsin(np.clip(R_SUN / d_norm, -1.0, 1.0))
    b = np.arcsin(np.clip(radius_m / r_norm, -1.0, 1.0))
    cos_c = -np.sum(r * d, axis=-1) / (r_norm * d_norm)
    c = np.arccos(np.clip(cos_c, -1.0, 1.0))
    frac = np.ones_like(c)
    # Annular phase (Sun disc larger than Earth's, Earth fully inside it).
    annular = c < a - b
    frac = np.where(annular, 1.0 - (b * b) / (a * a), frac)
    umbra = c <= b - a
    frac = np.where(umbra, 0.0, frac)
    partial = (c < a + b) & (c > np.abs(a - b))
    if np.any(partial):
        ap, bp, cp = a[partial], b[partial], c[partial]
        x = (cp * cp + ap * ap - bp * bp) / (2.0 * cp)
        y = np.sqrt(np.maximum(ap * ap - x * x, 0.0))
        area = (ap * ap * np.arccos(np.clip(x / ap, -1.0, 1.0))
                + bp * bp * np.arccos(np.clip((cp - x) / bp, -1.0, 1.0))
                - cp * y)
        frac[partial] = 1.0 - area / (np.pi * ap * ap)
    return np.clip(frac, 0.0, 1.0)


#: Half-width (m) of the band of Earth radii over which the shadow edge is
#: uncertain (:func:`shadow_edge`). The limb that casts the shadow lies between
#: the polar and the equatorial radius (6357 to 6378 km, -14 to +7 km from the
#: mean), and the atmosphere dims grazing sunlight: with an 8 km scale height
#: the path through the air at tangent height ``h`` is about
#: ``sqrt(2 pi R / H) = 70`` times the vertical one, so a vertical optical depth
#: of about 0.3 becomes 1 near ``h = 8 km * ln(70 * 0.3) = 24 km``. 30 km holds
#: both (``docs/design.md``, section 4).
SHADOW_RADIUS_BAND_M = 30.0e3


def shadow_edge(r_eci: ArrayLike, sun_eci: ArrayLike, model: str = "conical",
                radius_m: float = R_EARTH_MEAN,
                band_m: float = SHADOW_RADIUS_BAND_M) -> NDArray[np.bool_]:
    """Times at which the shadow model is uncertain: the illuminated fraction
    would differ for some Earth radius within ``radius_m +- band_m``.

    The fraction does not increase with the radius of the occulting sphere
    and strictly decreases with it in partial occultation, so a time is at the
    edge exactly when ``f(radius_m - band_m) > f(radius_m + band_m)``
    (:func:`illuminated_fraction`): inside the penumbra of any radius of the
    band, or lit for one radius and in umbra for another. *Derived here*; the
    band is a radius, not a time, so the window follows the geometry (about
    +-10 s at 600 km with the Sun in the orbit plane, longer at a high beta
    angle, where the edge is crossed obliquely).

    Parameters
    ----------
    r_eci : array_like, shape (n, 3)
        Spacecraft position, m.
    sun_eci : array_like, shape (n, 3)
        Geocentric Sun position, m.
    model : {"conical", "cylindrical"}
    radius_m : float
        Radius of the modelled Earth sphere, m.
    band_m : float
        Half-width of the uncertain radius band, m.

    Returns
    -------
    ndarray of bool, shape (n,)
    """
    lit = illuminated_fraction(r_eci, sun_eci, model=model, radius_m=radius_m - band_m)
    dark = illuminated_fraction(r_eci, sun_eci, model=model, radius_m=radius_m + band_m)
    return np.asarray(lit - dark > 1e-12)


# ---------------------------------------------------------------------------
# Geodetic position and the geomagnetic field
# ---------------------------------------------------------------------------

def _gcrs_to_itrs(t):
    """GCRS-to-ITRS rotation matrices, shape (n, 3, 3) (skyfield framelib)."""
    from skyfield.framelib import itrs

    rot = np.asarray(itrs.rotation_at(t), dtype=float)
    if rot.ndim == 2:
        rot = rot[:, :, None]
    return np.moveaxis(rot, -1, 0)


def geodetic_position(r_eci: ArrayLike, epoch: datetime | str,
                      t_s: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """WGS 84 geodetic latitude, longitude and height of GCRS positions.

    Through skyfield's ``wgs84.geographic_position_of`` (GCRS to ITRS with
    the IAU 2000A/2006 precession-nutation and UT1 of skyfield's built-in
    tables, no polar motion; then the iterative geodetic latitude).

    Parameters
    ----------
    r_eci : array_like, shape (n, 3)
        Positions, m.
    epoch : datetime.datetime or str
    t_s : array_like, shape (n,)

    Returns
    -------
    lat_rad, lon_rad, height_m : ndarray, shape (n,)
        Geodetic latitude, east longitude in [-pi, pi), height above the
        ellipsoid.
    """
    from skyfield.constants import AU_M
    from skyfield.positionlib import Geocentric
    from skyfield.toposlib import wgs84

    r = np.asarray(r_eci, dtype=float).reshape(-1, 3)
    t = skyfield_times(epoch, t_s)
    if len(np.atleast_1d(t.tt)) != len(r):
        raise InputError(f"{len(r)} positions but {len(np.atleast_1d(t.tt))} times")
    pos = Geocentric(r.T / AU_M, t=t)
    geo = wgs84.geographic_position_of(pos)
    return (np.atleast_1d(geo.latitude.radians), np.atleast_1d(geo.longitude.radians),
            np.atleast_1d(geo.elevation.m))


def _enu_basis(lat, lon):
    """Rows: east, north, up unit vectors in ITRS at geodetic (lat, lon)."""
    sl, cl = np.sin(lat), np.cos(lat)
    so, co = np.sin(lon), np.cos(lon)
    east = np.stack([-so, co, np.zeros_like(lat)], axis=-1)
    north = np.stack([-sl * co, -sl * so, cl], axis=-1)
    up = np.stack([cl * co, cl * so, sl], axis=-1)
    return np.stack([east, north, up], axis=-2)  # (n, 3, 3)


def _naive_utc(epoch, t_s):
    """The arc's mid time as a naive UTC datetime (ppigrf's convention)."""
    import datetime as dt

    epoch = datetime_utc(epoch)
    t_s = np.atleast_1d(np.asarray(t_s, dtype=float))
    mid = 0.5 * (t_s.min() + t_s.max())
    return (epoch + dt.timedelta(seconds=float(mid))).replace(tzinfo=None)


@functools.lru_cache(maxsize=1)
def _igrf_tables():
    from ppigrf.ppigrf import read_shc

    g, h = read_shc()
    return g, h


def check_arc_epoch(epoch: datetime | str, duration_s: float | None = 0.0, igrf: bool = True) -> None:
    """Raise :class:`InputError` when an arc lies outside the models' spans.

    The Sun comes from DE421 (1899-07-29 to 2053-10-09) and, when ``igrf``,
    the field from IGRF-14 (1900 to 2030). Cheap: call it before any work.
    """
    epoch = datetime_utc(epoch)
    t = skyfield_times(epoch, np.array([0.0, float(duration_s or 0.0)]))
    _check_ephemeris_span(t, epoch)
    if igrf:
        _check_igrf_date(_naive_utc(epoch, np.array([0.0, float(duration_s or 0.0)])))


def _check_igrf_date(date):
    g, _ = _igrf_tables()
    first, last = g.index[0].to_pydatetime(), g.index[-1].to_pydatetime()
    if not first <= date <= last:
        raise InputError(
            f"IGRF-14 covers {first.date()} to {last.date()}; the arc is at {date:%Y-%m-%d}")


def dipole_coefficients(date: datetime | str) -> NDArray[np.float64]:
    """IGRF-14 degree-1 Gauss coefficients (g10, g11, h11) at a date, nT.

    Read from the IGRF-14 coefficient file shipped with ppigrf
    (``ppigrf.ppigrf.read_shc``) and interpolated linearly in time between
    the 5-yearly models, as the IGRF is defined (Alken et al. 2021, Earth
    Planets Space 73:49, eq. 2-3).

    Parameters
    ----------
    date : datetime.datetime
        Aware or naive (UTC).

    Returns
    -------
    ndarray, shape (3,)
        ``(g10, g11, h11)`` in nT.
    """
    date = datetime_utc(date).replace(tzinfo=None)
    _check_igrf_date(date)
    g, h = _igrf_tables()
    t_index = g.index.values.astype("datetime64[s]").astype(float)
    t = np.datetime64(date, "s").astype(float)
    return np.array([np.interp(t, t_index, g[(1, 0)].values),
                     np.interp(t, t_index, g[(1, 1)].values),
                     np.interp(t, t_index, h[(1, 1)].values)])


def geomagnetic_field_eci(r_eci: ArrayLike, epoch: datetime | str, t_s: ArrayLike,
                          model: str = "igrf") -> NDArray[np.float64]:
    """Geomagnetic main field at the spacecraft, in GCRS.

    * ``"igrf"``: IGRF-14 (Alken et al. 2021 for the model definition; the
      14th-generation coefficients shipped with ppigrf), evaluated by ONE
      vectorised ``ppigrf.igrf(lon, lat, h_km, date)`` call at the WGS 84
      geodetic positions (:func:`geodetic_position`) and the arc's mid date
      (the secular variation over an arc is about 0.01 nT per hour). The
      east, north, up components are rotated to ITRS with the local
      geodetic basis and to GCRS with the transpose of skyfield's
      ``itrs.rotation_at(t)``.
    * ``"dipole"``: centred tilted dipole from the degree-1 IGRF
      coefficients at the mid date (Wertz, Spacecraft Attitude Determination
      and Control, app. H; Montenbruck & Gill sec. 3.7 for the potential)::

          B = (a/r)^3 [3 (g . r^) r^ - g],   g = (g11, h11, g10) in ITRS,

      ``a = 6371.2 km`` the IGRF reference radius.

    Parameters
    ----------
    r_eci : array_like, shape (n, 3)
        Positions, m.
    epoch : datetime.datetime or str
    t_s : array_like, shape (n,)
    model : {"igrf", "dipole"}

    Returns
    -------
    ndarray, shape (n, 3)
        Field, tesla, GCRS components.
    """
    r = np.asarray(r_eci, dtype=float).reshape(-1, 3)
    t = skyfield_times(epoch, t_s)
    if len(np.atleast_1d(t.tt)) != len(r):
        raise InputError(f"{len(r)} positions but {len(np.atleast_1d(t.tt))} times")
    date = _naive_utc(epoch, t_s)
    rot = _gcrs_to_itrs(t)  # (n, 3, 3), v_itrs = rot @ v_gcrs
    if model == "igrf":
        _check_igrf_date(date)
        import ppigrf

        lat, lon, height = geodetic_position(r, epoch, t_s)
        be, bn, bu = ppigrf.igrf(np.degrees(lon), np.degrees(lat), height / 1e3, date)
        b_enu = np.stack([np.ravel(be), np.ravel(bn), np.ravel(bu)], axis=-1) * _NT
        basis = _enu_basis(lat, lon)  # rows e, n, u in ITRS
        b_itrs = np.einsum("nij,ni->nj", basis, b_enu)
    elif model == "dipole":
        g10, g11, h11 = dipole_coefficients(date)
        g = np.array([g11, h11, g10]) * _NT
        r_itrs = np.einsum("nij,nj->ni", rot, r)
        r_norm = np.linalg.norm(r_itrs, axis=-1, keepdims=True)
        r_hat = r_itrs / r_norm
        scale = (IGRF_RADIUS_KM * 1e3 / r_norm) ** 3
        b_itrs = scale * (3.0 * (r_hat @ g)[:, None] * r_hat - g)
    else:
        raise InputError(f"unknown geomagnetic model {model!r}: use 'igrf' or 'dipole'")
    return np.einsum("nji,nj->ni", rot, b_itrs)  # rot^T @ b


# ---------------------------------------------------------------------------
# Atmosphere
# ---------------------------------------------------------------------------

# Vallado, Fundamentals of Astrodynamics and Applications, 4th ed. (2013),
# Table 8-4 (exponential atmosphere, CIRA-72 based): base altitude (km),
# nominal density (kg/m^3), scale height (km).
_VALLADO_H0_KM = np.array([
    0, 25, 30, 40, 50, 60, 70, 80, 90, 100, 110, 120, 130, 140, 150, 180,
    200, 250, 300, 350, 400, 450, 500, 600, 700, 800, 900, 1000], dtype=float)
_VALLADO_RHO0 = np.array([
    1.225, 3.899e-2, 1.774e-2, 3.972e-3, 1.057e-3, 3.206e-4, 8.770e-5,
    1.905e-5, 3.396e-6, 5.297e-7, 9.661e-8, 2.438e-8, 8.484e-9, 3.845e-9,
    2.070e-9, 5.464e-10, 2.789e-10, 7.248e-11, 2.418e-11, 9.518e-12,
    3.725e-12, 1.585e-12, 6.967e-13, 1.454e-13, 3.614e-14, 1.170e-14,
    5.245e-15, 3.019e-15])
_VALLADO_H_KM = np.array([
    7.249, 6.349, 6.682, 7.554, 8.382, 7.714, 6.549, 5.799, 5.382, 5.877,
    7.263, 9.473, 12.636, 16.149, 22.523, 29.740, 37.105, 45.546, 53.628,
    53.298, 58.515, 60.828, 63.822, 71.835, 88.667, 124.64, 181.05, 268.00])
# The table's rounded scale heights leave small jumps (up to 0.04 %) at the
# layer tops; recompute each layer's scale height from its two base
# densities so the profile is continuous (the last layer keeps 268 km).
_SCALE_H_KM = np.append(
    np.diff(_VALLADO_H0_KM) / np.log(_VALLADO_RHO0[:-1] / _VALLADO_RHO0[1:]),
    _VALLADO_H_KM[-1])


def atmosphere_density(altitude_m: ArrayLike) -> NDArray[np.float64]:
    """Exponential-atmosphere density, vectorised.

    ``rho = rho0_i exp(-(h - h0_i) / H_i)`` in the layer ``h0_i <= h <
    h0_(i+1)``, with the base altitudes and base densities of Vallado,
    Fundamentals of Astrodynamics and Applications, 4th ed., Table 8-4
    (CIRA-72 based). The scale heights are recomputed from consecutive base
    densities, ``H_i = (h0_(i+1) - h0_i) / ln(rho0_i / rho0_(i+1))``, which
    makes the profile continuous (they agree with the table's rounded
    values to 0.04 %). Above 1000 km the last layer (H = 268 km)
    continues; below 0 the first one.

    Parameters
    ----------
    altitude_m : array_like
        Height above the ellipsoid (or above R_EARTH_EQ), m.

    Returns
    -------
    ndarray
        Density, kg/m^3, same shape as ``altitude_m``.
    """
    h_km = np.asarray(altitude_m, dtype=float) / 1e3
    i = np.clip(np.searchsorted(_VALLADO_H0_KM, h_km, side="right") - 1,
                0, len(_VALLADO_H0_KM) - 1)
    return _VALLADO_RHO0[i] * np.exp(-(h_km - _VALLADO_H0_KM[i]) / _SCALE_H_KM[i])


def relative_velocity_eci(r_eci: ArrayLike, v_eci: ArrayLike) -> NDArray[np.float64]:

    """Velocity relative to the co-rotating atmosphere, GCRS.

    ``V = v - omega_E x r`` with ``omega_E = (0, 0, OMEGA_EARTH)`` (Vallado,
    sec. 8.6.2, eq. 8-25), GCRS z taken as the rotation axis (0.2 deg off
    the true axis in the 2010s: negligible for drag).

    Parameters
    ----------
    r_eci, v_eci : array_like, shape (..., 3)
        m and m/s.

    Returns
    -------
    ndarray, shape (..., 3)
        m/s.
    """
    r = np.asarray(r_eci, dtype=float)
    v = np.asarray(v_eci, dtype=float)
    omega = np.array([0.0, 0.0, OMEGA_EARTH])
    return v - np.cross(omega, r)
