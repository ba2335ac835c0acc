"""The attitude-independent part of an arc, computed once per arc.

``docs/design.md``, section 3: the orbital frame, r, the orbital rate, the
Sun direction, the shadow, the geomagnetic field and the albedo source terms do not depend
on the attitude, so a reconstruction computes them once on the model grid and
every objective call only integrates the attitude and turns vectors.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime, timedelta
from typing import TYPE_CHECKING, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from workbench.core import albedo as albedo_mod
from workbench.core.constants import MU_EARTH
from workbench.core.dynamics import Environment
from workbench.core.environment import (
    atmosphere_density,
    geodetic_position,
    geomagnetic_field_eci,
    illuminated_fraction,
    relative_velocity_eci,
    sun_position_eci,
)
from workbench.core.errors import InputError
from workbench.core.frames import orbital_frame, rotate
from workbench.core.orbit import propagate_state, propagate_tle

if TYPE_CHECKING:
    from workbench.io.case import Case


@dataclass
class Arc:
    """Attitude-independent arrays on the model grid ``t`` (s from ``epoch``).

    Attributes
    ----------
    epoch : datetime
        UTC time of ``t = 0``.
    t : ndarray (n,)
    r_eci, v_eci : ndarray (n, 3)
        GCRS position (m) and velocity (m/s).
    A_OI : ndarray (n, 3, 3)
        ECI -> orbital frame.
    sun_O : ndarray (n, 3)
        Unit Sun direction from the spacecraft, orbital frame.
    sun_eci : ndarray (n, 3)
        Geocentric Sun position, m.
    illum : ndarray (n,)
        Illuminated fraction (0 in umbra).
    b_O : ndarray (n, 3)
        Geomagnetic field, tesla, orbital frame.
    env : workbench.core.dynamics.Environment
        What the integrator needs (nu, w_orb, b_O, rho, vrel_O).
    albedo_model : str
    albedo_terms : object
        Per-time albedo terms for :mod:`workbench.core.sensors`.
    """

    epoch: datetime
    t: np.ndarray
    r_eci: np.ndarray
    v_eci: np.ndarray
    A_OI: np.ndarray
    sun_O: np.ndarray
    sun_eci: np.ndarray
    illum: np.ndarray
    b_O: np.ndarray
    env: Environment
    albedo_model: str
    albedo_terms: tuple[NDArray[np.float64], NDArray[np.float64]] | NDArray[np.float64] | None
    latitude: np.ndarray
    longitude: np.ndarray
    altitude: np.ndarray

    @property
    def times_utc(self) -> list[datetime]:
        return [self.epoch + timedelta(seconds=float(s)) for s in self.t]


def arc_grid(duration_s: float, step_s: float) -> NDArray[np.float64]:
    """Uniform grid ``0, step, ..., <= duration`` (s)."""
    if duration_s <= 0:
        raise InputError(f"arc duration {duration_s} s must be positive")
    n = int(np.floor(duration_s / step_s + 1e-9)) + 1
    if n < 3:
        raise InputError(f"arc of {duration_s} s at step {step_s} s has fewer than 3 points")
    return cast("NDArray[np.float64]", np.arange(n) * step_s)


def orbit_on_grid(case: Case, epoch: datetime,
                  t: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """GCRS position and velocity of the case's orbit on ``epoch + t``."""
    if case.tle is not None:
        return propagate_tle(case.tle[0], case.tle[1], epoch, t)
    if case.state is not None:
        s = case.state
        dt0 = (epoch - s["epoch"]).total_seconds()
        tt = t + dt0
        if dt0 == 0:
            return propagate_state(s["r_m"], s["v_m_s"], tt)
        # propagate from the state epoch through the arc (backwards if needed)
        grid = np.concatenate([[0.0], tt])
        r, v = propagate_state(s["r_m"], s["v_m_s"], grid)
        return r[1:], v[1:]
    raise InputError("the case has no orbit: give [orbit] tle, tle_file or state", case.source, "key [orbit]")


def prepare_arc(case: Case, epoch: datetime | None = None, t: ArrayLike | None = None,
                albedo_model: str | None = None, shadow_radius_m: float | None = None) -> Arc:
    """Compute everything attitude-independent for the case's arc.

    Parameters
    ----------
    case : workbench.io.case.Case
    epoch : datetime, optional
        Start of the arc; default ``case.start``.
    t : ndarray, optional
        Model grid (s from epoch); default ``0 .. case.duration_s`` at
        ``case.step_s``.
    albedo_model : str, optional
        Override ``case.albedo``.
    shadow_radius_m : float, optional
        Radius of the Earth sphere that casts the shadow, m; default the
        model's (:func:`workbench.core.environment.illuminated_fraction`).
        The simulator's option for data made with another Earth than the fit's.

    Returns
    -------
    Arc
    """
    epoch = epoch or case.start
    if epoch is None:
        raise InputError("the arc start is unknown: give [case].start or telemetry with absolute times",
                         case.source, "key [case].start")
    if t is None:
        if case.duration_s is None:
            raise InputError("the arc length is unknown: give [case].duration_s", case.source,
                             "key [case].duration_s")
        t = arc_grid(case.duration_s, case.step_s)
    t = np.asarray(t, dtype=float)
    try:
        return _prepare_arc(case, epoch, t, albedo_model, shadow_radius_m)
    except InputError as e:
        if e.source:
            raise
        # an epoch outside the ephemeris or IGRF, a decayed orbit: the case's start is to blame
        raise InputError(e.message, case.source,
                         e.where or "key [case].start") from None


def _prepare_arc(case, epoch, t, albedo_model, shadow_radius_m=None):
    r, v = orbit_on_grid(case, epoch, t)
    A_OI, w_orb = orbital_frame(r, v)
    rn = np.linalg.norm(r, axis=1)
    nu = 3.0 * MU_EARTH / rn ** 3
    sun_eci = sun_position_eci(epoch, t)
    sun_dir = sun_eci - r
    sun_O = rotate(A_OI, sun_dir / np.linalg.norm(sun_dir, axis=1, keepdims=True))
    if shadow_radius_m is None:
        illum = illuminated_fraction(r, sun_eci, model=case.shadow)
    else:
        illum = illuminated_fraction(r, sun_eci, model=case.shadow, radius_m=shadow_radius_m)
    lat, lon, h = geodetic_position(r, epoch, t)
    if "magnetic" in case.torques:
        b_O = rotate(A_OI, geomagnetic_field_eci(r, epoch, t, model=case.magnetic_field))
    else:
        b_O = np.zeros_like(r)
    rho = atmosphere_density(h) if "aero" in case.torques else np.zeros_like(rn)
    vrel_O = rotate(A_OI, relative_velocity_eci(r, v))
    env = Environment(t=t, nu=nu, w_orb=w_orb, b_O=b_O, rho=rho, vrel_O=vrel_O)
    model = albedo_model or case.albedo
    terms = albedo_terms(model, r, sun_eci, A_OI, case.albedo_profile)
    return Arc(epoch=epoch, t=t, r_eci=r, v_eci=v, A_OI=A_OI, sun_O=sun_O, sun_eci=sun_eci,
               illum=illum, b_O=b_O, env=env, albedo_model=model, albedo_terms=terms,
               latitude=lat, longitude=lon, altitude=h)


def albedo_terms(model: str, r_eci: ArrayLike, sun_eci: ArrayLike, A_OI: ArrayLike, profile: str = "uniform",
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64]] | NDArray[np.float64] | None:
    """Per-time albedo source terms for :func:`workbench.core.sensors.panel_currents`."""
    if model == "none":
        return None
    if model == "view-factor":
        return albedo_mod.view_factor_terms(r_eci, sun_eci)
    return albedo_mod.lambert_coefficients(r_eci, sun_eci, A_OI, profile=profile)


def with_albedo(arc: Arc, model: str, profile: str = "uniform") -> Arc:

    """The same arc with another albedo model (shares every other array)."""
    import dataclasses
    return dataclasses.replace(arc, albedo_model=model,
                               albedo_terms=albedo_terms(model, arc.r_eci, arc.sun_eci, arc.A_OI, profile))

