"""3-D attitude view with viser: the spacecraft in the orbital frame.

The world frame of the scene is the orbital frame O of ``docs/design.md``, section 2
(``X_o`` zenith, ``Y_o`` along track, ``Z_o`` orbit normal); one scene unit is
the bus edge length. Node names (``root`` is ``""`` unless given, so the
spacecraft is ``/spacecraft``):

==============================  ===============================================
``{root}/spacecraft``           frame node; its ``wxyz`` is the body -> O
                                rotation, i.e. the attitude ``q`` itself
``{root}/spacecraft/bus``       the bus (grey box, :data:`BUS_RGB`)
``{root}/spacecraft/panel_{i}`` panel ``i`` (a thin plate on the face whose
                                normal is ``case.panels[i]``), coloured by its
                                current on the viridis colormap, 0 .. imax
``{root}/spacecraft/axes``      body axes, arrows coloured :data:`AXIS_RGB`
                                (red X_b, green Y_b, blue Z_b)
``{root}/orbital_axes``         orbital-frame axes, fixed, the paler
                                :data:`ORBITAL_AXIS_RGB` (the free tumbler:
                                ``{root}/sun_frame_axes``, its Sun frame's)
``{root}/sun``                  arrow along ``sun_O`` at the cursor time
                                (yellow when sunlit, grey in eclipse)
``{root}/nadir``                arrow along nadir ``(-1, 0, 0)`` (not in the
                                free tumbler's Sun frame, nor the Earth)
``{root}/trail``                line segments through the body-axis tips over
                                the last :data:`TRAIL_S` s (fading with age)
``{root}/earth``                the Earth, a smooth shaded sphere toward nadir
                                whose apparent angular radius seen from the
                                origin is ``asin(R_E / |r|)`` (scaled distance)
``{root}/spacecraft/antenna``   methods G and S+G: the GNSS antenna axis (body axes)
``{root}/spacecraft/antenna_cone`` methods G and S+G: its visibility cone (translucent)
``{root}/gnss_los``             methods G and S+G: lines of sight to the GNSS
                                satellites at the log epoch nearest the
                                cursor, green tracked, grey not tracked
``{root}/gnss_los_hidden``      methods G and S+G: those hidden behind the Earth (red)
==============================  ===============================================

The free tumbler (``frame = "inertial-sun"``, :attr:`SceneData.frame`) has
no orbit: its world frame is the Sun frame I of ``docs/design.md``,
section 7 (the Sun fixed on ``+Y_I``; the rotation about the Sun line is
not observable, fixed by ``psi = 0``). Its scene draws the Sun-frame axes
(``{root}/sun_frame_axes``, the orbital axes' colours) and the Sun on
``+Y`` instead of the orbital axes, and no nadir and no Earth, which would
claim an orientation the fit does not have.

Rotation convention: :func:`workbench.core.frames.attitude_matrix` gives ``A(q)``
with ``v_B = A v_O``, so the body axes in O are the rows of ``A`` and the
body -> O rotation matrix is ``A.T``, which is the *active* rotation matrix
of ``q``. viser's ``wxyz`` is the active rotation from the node's local frame
to its parent (three.js convention), so the spacecraft node's ``wxyz`` is
``q`` (scalar first in both). ``tests/test_viz3d.py`` checks it against the
rows of ``A(q)``.

The server is a process-wide singleton (:func:`get_server`), bound to
127.0.0.1 unless ``WORKBENCH_VISER_HOST`` / ``WORKBENCH_VISER_PORT`` say
otherwise. :func:`view` is the one-call notebook helper (live server);
:func:`export_html` records a self-contained page for exported notebooks.

Every colour drawn is a constant of this module, and :func:`legend_entries`
names what a scene draws with those same constants, so the app's legend
cannot drift from the scene. :func:`camera_preset` gives the camera poses
("sun", "nadir", "earth") that :meth:`SessionView.set_camera` applies.
"""

import math
import os
import threading
from dataclasses import dataclass

import numpy as np

from workbench.core.constants import R_EARTH_MEAN
from workbench.core.frames import attitude_matrix, quaternion_normalize
from workbench.io.atomic import write_text_atomic
from workbench.methods.joint import currents_part, log_part
from workbench.methods.registry import TUMBLER, method_of_result
from workbench.methods.tumbler import SUN_I

#: viridis (matplotlib's table, as in Bokeh's Viridis256) at entries 0, 16, ..., 240, 255
_VIRIDIS_AT = np.array(list(range(0, 256, 16)) + [255], float) / 255.0
_VIRIDIS = np.array([
    [68, 1, 84], [71, 24, 106], [71, 44, 123], [66, 64, 133], [58, 82, 139], [50, 98, 141],
    [44, 114, 142], [38, 129, 142], [32, 144, 140], [30, 159, 136], [40, 174, 127],
    [62, 188, 115], [94, 201, 97], [131, 211, 75], [173, 220, 48], [215, 226, 25],
    [253, 231, 36]], float)
#: colour of a panel without a value (missing measurement)
NO_DATA_RGB = (128, 128, 128)
SUNLIT_RGB = (255, 200, 0)
ECLIPSE_RGB = (110, 110, 110)
NADIR_RGB = (0, 160, 255)
ANTENNA_RGB = (230, 120, 20)
TRACKED_RGB = (40, 180, 60)
UNTRACKED_RGB = (150, 150, 150)
#: a line of sight hidden behind the Earth (the sky plots' red)
HIDDEN_RGB = (214, 39, 40)
BUS_RGB = (170, 170, 175)
EARTH_RGB = (40, 90, 170)
#: three.js icosahedron detail of the Earth (20 (d + 1)^2 faces): a smooth
#: limb although the Earth fills much of the view at LEO
EARTH_DETAIL = 48
#: lengths (scene units) of the antenna arrow, its cone and the lines of sight
ANTENNA_LENGTH = 1.5
CONE_LENGTH = 1.2
LOS_LENGTH = 3.0
#: the Earth's nearest surface point is this far from the spacecraft (scene units)
EARTH_CLEARANCE = 2.5
BUS_SIZE = 1.0
PLATE_THICKNESS = 0.02
PLATE_FRACTION = 0.8
SOURCES = ("model", "measured")
#: The trail shows where the body-axis tips were over the last TRAIL_S seconds.
TRAIL_S = 600.0
AXIS_RGB = np.array([(220, 40, 40), (40, 180, 40), (40, 80, 220)], float)
#: the fixed orbital axes: the body-axis colours, paler (half way to white)
ORBITAL_AXIS_RGB = np.rint(AXIS_RGB + 0.5 * (255.0 - AXIS_RGB))
#: older trail points fade this far toward white
TRAIL_FADE = 0.8


def map_colors(values, vmin, vmax):
    """RGB colours (0-255 ints) of ``values`` on the viridis colormap.

    Viridis (van der Walt & Smith 2015, matplotlib) is perceptually uniform
    with monotonically increasing lightness, so a brighter plate means a
    larger current. NaN values get :data:`NO_DATA_RGB`.

    Parameters
    ----------
    values : array_like, shape (k,)
    vmin, vmax : float
        The range mapped to the ends of the colormap (clipped outside).

    Returns
    -------
    ndarray (k, 3) of uint8
    """
    v = np.asarray(values, dtype=float)
    span = max(float(vmax) - float(vmin), 1e-12)
    s = np.clip((np.nan_to_num(v, nan=vmin) - vmin) / span, 0.0, 1.0)
    rgb = np.stack([np.interp(s, _VIRIDIS_AT, _VIRIDIS[:, c]) for c in range(3)], axis=-1)
    rgb = np.rint(rgb).astype(np.uint8)
    rgb[~np.isfinite(v)] = NO_DATA_RGB
    return rgb


def quaternion_z_to(n):
    """Scalar-first quaternion of the shortest active rotation taking +Z to ``n``.

    Half-angle form of the axis-angle rotation (axis ``z x n``, angle
    ``acos(z . n)``): ``q = (1 + c, z x n) / |.|`` (e.g. Shoemake 1985).
    """
    n = np.asarray(n, float) / np.linalg.norm(n)
    c = n[2]
    if c < -1.0 + 1e-12:
        return np.array([0.0, 1.0, 0.0, 0.0])      # 180 deg about X
    q = np.array([1.0 + c, -n[1], n[0], 0.0])
    return q / np.linalg.norm(q)


def interpolate_attitude(t, q, t_s):
    """Attitude at ``t_s`` by normalised linear interpolation of the history.

    Between neighbouring grid points (tens of seconds, a few degrees apart)
    nlerp differs from slerp by far less than the drawing resolution. Times
    outside the arc are clamped to its ends.

    Parameters
    ----------
    t : ndarray (n,), s
    q : ndarray (n, 4), scalar first
    t_s : float

    Returns
    -------
    ndarray (4,), unit, ``q0 >= 0``
    """
    i, f = _bracket(t, t_s)
    a, b = q[i], q[min(i + 1, len(q) - 1)]
    if np.dot(a, b) < 0.0:      # q and -q are one attitude: take the short way
        b = -b
    return quaternion_normalize((1.0 - f) * a + f * b)


def _bracket(t, t_s):
    t = np.asarray(t, float)
    if len(t) == 1 or t_s <= t[0]:
        return 0, 0.0
    if t_s >= t[-1]:
        return len(t) - 1, 0.0
    i = int(np.searchsorted(t, t_s, side="right") - 1)
    return i, float((t_s - t[i]) / (t[i + 1] - t[i]))


def _lerp_rows(t, x, t_s):
    i, f = _bracket(t, t_s)
    j = min(i + 1, len(x) - 1)
    return (1.0 - f) * np.asarray(x[i], float) + f * np.asarray(x[j], float)


@dataclass
class SceneData:
    """The arrays a scene draws, all on one time grid.

    Attributes
    ----------
    t : (n,) s; q : (n, 4) attitude B rel. O, scalar first;
    sun_O : (n, 3) unit Sun direction in O; r_norm : (n,) m, |r|;
    illum : (n,) sunlit fraction 0..1; panels : (k, 3) body normals;
    imax_a : (k,) A; model : (n, k) A; measured : (n, k) A (NaN = missing).
    """

    t: np.ndarray
    q: np.ndarray
    sun_O: np.ndarray
    r_norm: np.ndarray
    illum: np.ndarray
    panels: np.ndarray
    imax_a: np.ndarray
    model: np.ndarray
    measured: np.ndarray
    #: methods G and S+G (None otherwise): antenna axis (3,) in body axes, cone half-angle,
    #: log epochs (m,), lines of sight (m, s, 3) in O, tracked and usable (m, s)
    antenna_B: np.ndarray = None
    half_angle_deg: float = 90.0
    los_t: np.ndarray = None
    los_O: np.ndarray = None
    los_tracked: np.ndarray = None
    los_usable: np.ndarray = None
    #: the world frame: ``"orbital"`` (O) or ``"inertial-sun"`` (the free
    #: tumbler's Sun frame; no nadir, no Earth)
    frame: str = "orbital"

    @property
    def sun_frame(self):
        """Whether the world frame is the free tumbler's Sun frame (no orbit: no nadir, no Earth)."""
        return self.frame == TUMBLER.attitude_frame

    @classmethod
    def from_result(cls, result):
        """Take the arrays from a :class:`workbench.methods.solar.SolarResult` (or a result of
        method G, S+G or the free tumbler)."""
        if method_of_result(result) is TUMBLER:
            return scene_data_from_tumbler(result)
        # methods S, G and S+G: the arrays of the result's problem, its fitted attitude and currents
        return scene_data_from_problem(result.problem, result.q, getattr(result, "model_grid", None))


def scene_data_from_tumbler(result):
    """A free-tumbler result (:class:`~workbench.methods.tumbler.TumblerResult`) as
    :class:`SceneData`, at the sample times.

    The world frame is the Sun frame I itself (``frame = "inertial-sun"``):
    the Sun fixed on ``+Y``, the attitude known up to a rotation about it
    (fixed by ``psi = 0``). The albedo nadir the fit used is a nuisance
    direction, not an orbit: it is not drawn. The arc is sunlit; panels
    without data stay grey.
    """
    f = result.fit
    n = len(f.t)
    seen = np.isfinite(f.y).any(axis=0)
    model = np.where(seen, f.model, np.nan)
    imax = np.array([f.values[f"imax_{c}"] for c in f.columns], dtype=float)
    imax = np.where(np.isfinite(imax) & (imax > 0), imax, 0.0)
    return SceneData(t=np.asarray(f.t, float), q=np.asarray(f.q, float), sun_O=np.tile(SUN_I, (n, 1)),
                     r_norm=np.full(n, R_EARTH_MEAN + result.settings.altitude_m), illum=np.ones(n),
                     panels=np.asarray(result.session.normals_B, float),
                     imax_a=imax if imax.max() > 0 else np.full(len(imax), 0.5),
                     model=model, measured=np.asarray(f.y, float), frame=TUMBLER.attitude_frame)


def scene_data_from_problem(problem, q, model):
    """:class:`SceneData` of a prepared problem (before a Result exists, e.g. mid-fit).

    Method G's panels have no currents (grey) and method S's no antenna; method
    S+G draws both: the panels by the model currents and the antenna, its cone
    and the lines of sight of its log.

    Parameters
    ----------
    problem : workbench.methods.solar.Problem, GnssProblem or JointProblem
    q : (n, 4) attitude on ``problem.arc.t``
    model : (n, k) model currents on the same grid (None for method G)
    """
    arc, case = problem.arc, problem.case
    k = len(case.panels)
    gnss = log_part(problem)
    solar = currents_part(problem)
    if solar is None:
        model = np.full((len(arc.t), k), np.nan)
        measured = model.copy()
    else:
        measured = solar.y
    antenna = {}
    if gnss is not None:
        antenna = dict(antenna_B=np.asarray(case.antenna_axis, float),
                       half_angle_deg=float(case.antenna_half_angle_deg),
                       los_t=np.asarray(gnss.t_obs, float), los_O=np.asarray(gnss.g_O, float),
                       los_tracked=np.asarray(gnss.tracked, bool), los_usable=np.asarray(gnss.usable, bool))
    return SceneData(t=np.asarray(arc.t, float), q=np.asarray(q, float),
                     sun_O=np.asarray(arc.sun_O, float),
                     r_norm=np.linalg.norm(np.asarray(arc.r_eci, float), axis=-1),
                     illum=np.asarray(arc.illum, float), panels=np.asarray(case.panels, float),
                     imax_a=np.broadcast_to(np.asarray(case.imax_a, float), (k,)).copy(),
                     model=np.asarray(model, float), measured=np.asarray(measured, float), **antenna)


def cone_mesh(axis, half_angle_deg, length, n=48):
    """Vertices and faces of a cone with apex at the origin around ``axis``.

    The rim is the circle of points at ``length`` from the apex making
    ``half_angle_deg`` with the axis (a flat disc at 90 deg, a cone opening
    backwards beyond 90 deg); the mesh is the lateral surface.

    Returns
    -------
    vertices : (n + 1, 3) float32; faces : (n, 3) int32
    """
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    helper = np.array([1.0, 0, 0]) if abs(a[0]) < 0.9 else np.array([0, 1.0, 0])
    e1 = np.cross(a, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(a, e1)
    al = np.radians(half_angle_deg)
    ph = np.linspace(0, 2 * np.pi, n, endpoint=False)
    rim = length * (np.cos(al) * a + np.sin(al) * (np.cos(ph)[:, None] * e1 + np.sin(ph)[:, None] * e2))
    v = np.vstack([np.zeros(3), rim]).astype(np.float32)
    i = np.arange(n)
    f = np.stack([np.zeros(n, int), 1 + i, 1 + (i + 1) % n], axis=1).astype(np.int32)
    return v, f


def _axis_arrows(length):
    """Three arrows (3, 2, 3) from the origin along X, Y, Z."""
    return np.stack([np.zeros((3, 3)), length * np.eye(3)], axis=1)


def earth_geometry(r_norm, clearance=EARTH_CLEARANCE):
    """Centre distance and radius (scene units) of the drawn Earth.

    A sphere of radius ``rho`` at distance ``D`` is seen from the origin
    under the angular radius ``asin(rho / D)``; the true Earth is seen under
    ``asin(R_E / |r|)`` (spherical Earth, mean radius). Keeping ``rho / D =
    R_E / |r|`` and placing the surface ``clearance`` from the spacecraft
    (``D - rho = clearance``) gives ``D = clearance / (1 - R_E / |r|)``.

    Returns
    -------
    (D, rho) : floats
    """
    s = R_EARTH_MEAN / float(r_norm)
    D = clearance / (1.0 - s)
    return D, D * s


def has_panel_currents(data):
    """Whether the panels of ``data`` (:class:`SceneData`) have currents to colour them
    by (method G's have none)."""
    return bool(np.isfinite(data.model).any() or np.isfinite(data.measured).any())


@dataclass(frozen=True)
class LegendEntry:
    """One line of the 3-D view's legend.

    Attributes
    ----------
    key : str
        What it names (e.g. ``"sun"``, ``"panels"``, ``"los_hidden"``).
    label : str
    colors : tuple of (r, g, b)
        One swatch each; for a colour scale its stops, low to high.
    scale : bool
        ``colors`` is a continuous colour scale from ``low`` to ``high``.
    low, high : str
        The ends of the scale.
    """

    key: str
    label: str
    colors: tuple
    scale: bool = False
    low: str = ""
    high: str = ""


def _rgb(c):
    return tuple(int(round(float(v))) for v in c)


#: The legend's words for the free tumbler's world axes: only the Sun line is a real direction.
SUN_FRAME_AXES_LABEL = ("Sun-frame axes x, y (toward the Sun), z: the rotation about the Sun line is not "
                        "observable (fixed at psi = 0), so x and z are a convention, no Earth or orbit "
                        "direction")
#: What the world frame of a scene is, for a caption beside it (by :attr:`SceneData.frame`).
FRAME_CAPTIONS = {
    "orbital": "Orbital frame: x zenith, y along track, z orbit normal.",
    "inertial-sun": ("Sun frame of the free tumbler: the Sun fixed on +y over the arc. The rotation about the "
                     "Sun line is not observable (the currents see only the Sun in body axes), so the scene "
                     "shows one of the attitudes that fit equally well, turned about the Sun line; it has no "
                     "orbit, so neither nadir nor the Earth is drawn."),
}
#: The camera presets that need an orbit (nadir and the Earth): not for the Sun frame.
ORBITAL_PRESETS = ("nadir", "earth")


def legend_entries(data, source="model"):
    """What a scene of ``data`` draws, with the colours it draws them in.

    Only what this scene draws: the eclipse colour of the Sun arrow if the
    arc has an eclipse, the panels' colour scale (``source`` current, 0 to
    the largest ``imax``) when they have currents (not method G's), the
    antenna and the lines of sight for methods G and S+G; for the free tumbler's
    Sun frame the Sun-frame axes, saying that the rotation about the Sun
    line is not observable, and no nadir or Earth.

    Parameters
    ----------
    data : SceneData
    source : {"model", "measured"}

    Returns
    -------
    list of LegendEntry
    """
    if source not in SOURCES:
        raise ValueError(f"source must be one of {SOURCES}, got {source!r}")
    illum = np.asarray(data.illum, float)
    out = []
    if data.sun_frame:
        out += [LegendEntry("sun", "Sun direction: +Y of the Sun frame, fixed over the arc", (SUNLIT_RGB,)),
                LegendEntry("body_axes", "body axes x, y, z", tuple(_rgb(c) for c in AXIS_RGB)),
                LegendEntry("sun_frame_axes", SUN_FRAME_AXES_LABEL, tuple(_rgb(c) for c in ORBITAL_AXIS_RGB))]
    else:
        if (illum > 0.5).any():
            out.append(LegendEntry("sun", "Sun direction", (SUNLIT_RGB,)))
        if (illum <= 0.5).any():
            out.append(LegendEntry("sun_eclipse", "Sun direction, in eclipse", (ECLIPSE_RGB,)))
        out += [LegendEntry("nadir", "nadir (toward the Earth's centre)", (NADIR_RGB,)),
                LegendEntry("earth", "Earth, at its apparent size from the orbit", (EARTH_RGB,)),
                LegendEntry("body_axes", "body axes x, y, z", tuple(_rgb(c) for c in AXIS_RGB)),
                LegendEntry("orbital_axes", "orbital axes: zenith, along track, orbit normal",
                            tuple(_rgb(c) for c in ORBITAL_AXIS_RGB))]
    out += [LegendEntry("trail", f"trail of the body-axis tips, last {TRAIL_S / 60:.0f} min (fading)",
                        tuple(_rgb(c + (255.0 - c) * TRAIL_FADE * 0.5) for c in AXIS_RGB)),
            LegendEntry("bus", "bus", (BUS_RGB,))]
    if has_panel_currents(data):
        imax = float(np.max(data.imax_a))
        stops = map_colors(np.linspace(0.0, imax, 9), 0.0, imax)
        out.append(LegendEntry("panels", f"solar panels: {source} current", tuple(_rgb(c) for c in stops),
                               scale=True, low="0 A", high=f"{imax:.2f} A"))
        series = data.model if source == "model" else data.measured
        if not np.isfinite(series).all():
            out.append(LegendEntry("panels_no_data", "solar panel without a value", (NO_DATA_RGB,)))
    else:
        out.append(LegendEntry("panels_no_data", "solar panels (no currents in this method)",
                               (NO_DATA_RGB,)))
    if data.antenna_B is not None:
        out += [LegendEntry("antenna", "antenna axis", (ANTENNA_RGB,)),
                LegendEntry("antenna_cone", f"antenna cone, half-angle {data.half_angle_deg:g}°",
                            (ANTENNA_RGB,))]
    if data.los_t is not None:
        tracked, usable = np.asarray(data.los_tracked, bool), np.asarray(data.los_usable, bool)
        for key, label, rgb, present in (
                ("los_tracked", "line of sight to a GNSS satellite: tracked", TRACKED_RGB, tracked & usable),
                ("los_untracked", "line of sight: not tracked", UNTRACKED_RGB, ~tracked & usable),
                ("los_hidden", "line of sight: behind the Earth", HIDDEN_RGB, ~usable)):
            if present.any():
                out.append(LegendEntry(key, label, (rgb,)))
    return out


#: the camera presets (:func:`camera_preset`) and their button labels
CAMERA_PRESETS = {"sun": "Sun view", "nadir": "Nadir view", "earth": "Whole Earth"}
#: camera distance (scene units) from the body of the Sun and nadir views
VIEW_DISTANCE = 6.0
#: the body's reach (scene units) that the whole-Earth view keeps in the picture
BODY_REACH = 2.5
#: vertical field of view assumed when the client has not reported its own
DEFAULT_FOV_RAD = math.radians(50.0)


def camera_preset(name, sun_O, r_norm, fov_rad=DEFAULT_FOV_RAD):
    """Camera pose of a preset view, in the scene (orbital) frame.

    * ``"sun"``: from the Sun side, on the Sun direction from the body
      (:data:`VIEW_DISTANCE` away), looking at the body, orbit normal up;
    * ``"nadir"``: from above (zenith, ``+X_o``), looking down at the body
      and the Earth below it, orbit normal up;
    * ``"earth"``: from the orbit-normal side, far enough that the sphere
      holding the drawn Earth (:func:`earth_geometry`) and the body
      (:data:`BODY_REACH`) fits in the vertical field of view with a margin,
      zenith up.

    Parameters
    ----------
    name : {"sun", "nadir", "earth"}
    sun_O : (3,) Sun direction in O
    r_norm : float, m, the spacecraft's distance from the Earth's centre
    fov_rad : float, the camera's vertical field of view

    Returns
    -------
    (position, look_at, up) : three ndarrays (3,)
    """
    z_o, x_o = np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0])
    if name == "sun":
        s = np.asarray(sun_O, float) / np.linalg.norm(sun_O)
        up = z_o if abs(s[2]) < 0.9 else x_o        # the up vector must not lie along the view
        return VIEW_DISTANCE * s, np.zeros(3), up
    if name == "nadir":
        return VIEW_DISTANCE * x_o, np.zeros(3), z_o
    if name == "earth":
        D, rho = earth_geometry(r_norm)
        # the segment from the Earth's far side (-D - rho) to the body's reach on X
        centre = np.array([0.5 * (BODY_REACH - D - rho), 0.0, 0.0])
        radius = 0.5 * (BODY_REACH + D + rho)
        dist = 1.15 * radius / math.sin(0.5 * float(fov_rad))
        return centre + dist * z_o, centre, x_o
    raise ValueError(f"camera preset must be one of {tuple(CAMERA_PRESETS)}, got {name!r}")


class AttitudeScene:
    """The spacecraft, its panels, the Sun, nadir and the Earth in one scene.

    Parameters
    ----------
    scene_api : viser SceneApi
        ``server.scene`` (every client) or ``client.scene`` (one browser).
    data : Result or SceneData
    source : {"model", "measured"}
        Which currents colour the panels.
    root : str
        Prefix of every node name (e.g. ``"/s1"``); ``""`` for the names in
        the module docstring.
    """

    def __init__(self, scene_api, data, source="model", root=""):
        self.scene = scene_api
        self.data = data if isinstance(data, SceneData) else SceneData.from_result(data)
        if source not in SOURCES:
            raise ValueError(f"source must be one of {SOURCES}, got {source!r}")
        self.source = source
        self.root = root.rstrip("/")
        self.t_s = float(self.data.t[0])
        self._lock = threading.Lock()
        self.handles = {}
        self._build()
        self.set_time(self.t_s)

    # -- names -------------------------------------------------------------
    def name(self, key):
        """Full node name of ``key`` (e.g. ``"spacecraft/panel_0"``)."""
        return f"{self.root}/{key}"

    @property
    def node_names(self):
        """Names of every node this scene owns."""
        return sorted(h.name for h in self.handles.values())

    # -- building ----------------------------------------------------------
    def _build(self):
        sc, d = self.scene, self.data
        h = self.handles
        if self.root:
            # an explicit root, so that remove() leaves nothing behind
            h["root"] = sc.add_frame(self.root, show_axes=False)
        # axes as arrows, not viser frames, so that their colours are this module's
        world = "sun_frame_axes" if d.sun_frame else "orbital_axes"
        h[world] = sc.add_arrows(self.name(world), _axis_arrows(2.0), ORBITAL_AXIS_RGB.astype(np.uint8),
                                 shaft_radius=0.012, head_radius=0.04, head_length=0.1)
        h["spacecraft"] = sc.add_frame(self.name("spacecraft"), show_axes=False)
        h["bus"] = sc.add_box(self.name("spacecraft/bus"), color=BUS_RGB, dimensions=(BUS_SIZE,) * 3)
        h["body_axes"] = sc.add_arrows(self.name("spacecraft/axes"), _axis_arrows(1.2 * BUS_SIZE),
                                       AXIS_RGB.astype(np.uint8), shaft_radius=0.03, head_radius=0.07,
                                       head_length=0.14)
        half = 0.5 * BUS_SIZE
        for i, n in enumerate(d.panels):
            n = n / np.linalg.norm(n)
            # support distance of the cube along n: the face (or edge) it touches
            depth = half * np.abs(n).sum() if np.max(np.abs(n)) < 1 - 1e-9 else half
            h[f"panel_{i}"] = sc.add_box(
                self.name(f"spacecraft/panel_{i}"), color=NO_DATA_RGB,
                dimensions=(PLATE_FRACTION * BUS_SIZE, PLATE_FRACTION * BUS_SIZE, PLATE_THICKNESS),
                wxyz=quaternion_z_to(n), position=n * (depth + 0.5 * PLATE_THICKNESS + 1e-3))
        if not d.sun_frame:     # the Sun frame has no orbit: no nadir, no Earth
            h["nadir"] = sc.add_arrows(self.name("nadir"), np.array([[[0, 0, 0], [-1.6, 0, 0]]], float),
                                       NADIR_RGB, shaft_radius=0.03, head_radius=0.07, head_length=0.15)
            D, rho = earth_geometry(d.r_norm[0])
            h["earth"] = sc.add_icosphere(self.name("earth"), radius=rho, color=EARTH_RGB,
                                          subdivisions=EARTH_DETAIL, position=(-D, 0.0, 0.0),
                                          cast_shadow=False, receive_shadow=False)
        self._sun_key = None
        self.trail_points = np.zeros((0, 2, 3))
        self._los_key = None
        if d.antenna_B is not None:
            a = d.antenna_B / np.linalg.norm(d.antenna_B)
            h["antenna"] = sc.add_arrows(self.name("spacecraft/antenna"),
                                         np.array([[np.zeros(3), ANTENNA_LENGTH * a]]), ANTENNA_RGB,
                                         shaft_radius=0.03, head_radius=0.08, head_length=0.15)
            v, f = cone_mesh(a, d.half_angle_deg, CONE_LENGTH)
            h["antenna_cone"] = sc.add_mesh_simple(self.name("spacecraft/antenna_cone"), v, f,
                                                   color=ANTENNA_RGB, opacity=0.2, side="double",
                                                   cast_shadow=False, receive_shadow=False)

    def _draw_trail(self, t_s):
        """Body-axis tips over the last :data:`TRAIL_S` seconds, fading out."""
        d = self.data
        past = (d.t >= t_s - TRAIL_S - 1e-9) & (d.t < t_s)
        ts = np.concatenate([d.t[past], [t_s]])
        if len(ts) < 2:
            pts, rgb = np.zeros((0, 2, 3)), np.zeros((0, 2, 3))
        else:
            q = np.vstack([d.q[past], interpolate_attitude(d.t, d.q, t_s)[None, :]])
            A = attitude_matrix(q / np.linalg.norm(q, axis=1, keepdims=True))   # (m, 3, 3)
            # rows of A are the body axes in the orbital (scene) frame
            tips = 1.2 * BUS_SIZE * A                                    # (m, axis, 3)
            pts = np.stack([tips[:-1], tips[1:]], axis=2).reshape(-1, 2, 3)
            # older segments fade to white
            age = np.repeat(np.linspace(1.0, 0.0, len(ts) - 1), 3)[:, None, None]
            base = np.tile(AXIS_RGB, (len(ts) - 1, 1))[:, None, :]
            rgb = np.broadcast_to(base + (255.0 - base) * TRAIL_FADE * age, pts.shape)
        self.trail_points = pts
        self.handles["trail"] = self.scene.add_line_segments(
            self.name("trail"), pts.astype(np.float32), rgb.astype(np.uint8), thickness=0.015)

    def _draw_los(self, t_s):
        """Lines of sight of the log epoch nearest ``t_s`` (replaced when it changes)."""
        d = self.data
        k = int(np.argmin(np.abs(d.los_t - t_s)))
        if k == self._los_key:
            return
        self._los_key = k
        finite = np.isfinite(d.los_O[k]).all(axis=1)
        show = d.los_usable[k] & finite
        g = d.los_O[k][show]
        pts = np.stack([np.zeros_like(g), LOS_LENGTH * g], axis=1)
        rgb = np.where(d.los_tracked[k][show][:, None], np.array(TRACKED_RGB), np.array(UNTRACKED_RGB))
        cols = np.repeat(rgb[:, None, :], 2, axis=1).astype(np.uint8)
        self.handles["gnss_los"] = self.scene.add_line_segments(
            self.name("gnss_los"), pts.astype(np.float32), cols, thickness=0.02)
        # the Earth-hidden ones, thinner, in a node of their own
        g = d.los_O[k][~d.los_usable[k] & finite]
        pts = np.stack([np.zeros_like(g), LOS_LENGTH * g], axis=1)
        cols = np.broadcast_to(np.array(HIDDEN_RGB, np.uint8), pts.shape)
        self.handles["gnss_los_hidden"] = self.scene.add_line_segments(
            self.name("gnss_los_hidden"), pts.astype(np.float32), np.ascontiguousarray(cols),
            thickness=0.01)

    def _draw_sun(self, sun_O, sunlit):
        # arrows cannot be re-pointed through props: replace the node
        key = (tuple(np.round(sun_O, 4)), sunlit)
        if key == self._sun_key:
            return
        self._sun_key = key
        pts = np.array([[np.zeros(3), 2.2 * np.asarray(sun_O, float)]])
        self.handles["sun"] = self.scene.add_arrows(
            self.name("sun"), pts, SUNLIT_RGB if sunlit else ECLIPSE_RGB,
            shaft_radius=0.04, head_radius=0.09, head_length=0.2)

    # -- state -------------------------------------------------------------
    def currents(self):
        """The current series (n, k) that colours the panels."""
        return self.data.model if self.source == "model" else self.data.measured

    def set_source(self, source):
        """Colour by ``"model"`` or ``"measured"`` currents."""
        if source not in SOURCES:
            raise ValueError(f"source must be one of {SOURCES}, got {source!r}")
        self.source = source
        self.set_time(self.t_s)

    def attitude_at(self, t_s):
        """Attitude quaternion (4,) drawn at ``t_s``."""
        return interpolate_attitude(self.data.t, self.data.q, t_s)

    def currents_at(self, t_s):
        """Panel currents (k,) drawn at ``t_s`` (A, NaN = missing)."""
        return _lerp_rows(self.data.t, self.currents(), t_s)

    def set_time(self, t_s):
        """Show the state at ``t_s`` (s): attitude, panel colours, Sun, Earth."""
        with self._lock:
            d = self.data
            self.t_s = float(t_s)
            self.handles["spacecraft"].wxyz = self.attitude_at(t_s)
            rgb = map_colors(self.currents_at(t_s), 0.0, float(np.max(d.imax_a)))
            for i in range(len(d.panels)):
                self.handles[f"panel_{i}"].color = tuple(int(c) for c in rgb[i])
            sun = _lerp_rows(d.t, d.sun_O, t_s)
            sun = sun / np.linalg.norm(sun)
            self._draw_sun(sun, float(_lerp_rows(d.t, d.illum, t_s)) > 0.5)
            if "earth" in self.handles:
                D, rho = earth_geometry(float(_lerp_rows(d.t, d.r_norm, t_s)))
                self.handles["earth"].position = (-D, 0.0, 0.0)
                self.handles["earth"].radius = rho
            self._draw_trail(self.t_s)
            if d.los_t is not None:
                self._draw_los(t_s)

    def set_attitude_history(self, t, q, currents=None):
        """Replace the attitude (and model currents) drawn, e.g. the current best of a fit.

        Parameters
        ----------
        t : (n,) s, the arc's grid (the same as the scene's)
        q : (n, 4)
        currents : (n, k), optional, model currents of that attitude
        """
        t = np.asarray(t, float)
        if len(t) != len(self.data.t) or not np.allclose(t, self.data.t):
            raise ValueError("set_attitude_history: t must be the scene's time grid")
        self.data.q = np.asarray(q, float)
        if currents is not None:
            self.data.model = np.asarray(currents, float)
        self.set_time(self.t_s)

    def remove(self):
        """Remove every node of this scene."""
        # children first: removing a parent takes its children with it
        for h in sorted(self.handles.values(), key=lambda h: -h.name.count("/")):
            h.remove()
        self.handles.clear()


# -- the process-wide server ------------------------------------------------
_server = None
_server_lock = threading.Lock()


def get_server(host=None, port=None):
    """The process-wide viser server, started on first call.

    ``host`` defaults to ``$WORKBENCH_VISER_HOST`` or 127.0.0.1, ``port`` to
    ``$WORKBENCH_VISER_PORT`` or 8080 (viser moves to the next free port if
    it is taken: read the real one from ``server.get_port()``). Later calls
    return the same server whatever they pass.
    """
    global _server
    with _server_lock:
        if _server is None:
            import viser
            host = host or os.environ.get("WORKBENCH_VISER_HOST", "127.0.0.1")
            port = int(port or os.environ.get("WORKBENCH_VISER_PORT", 8080))
            _server = viser.ViserServer(host=host, port=port, verbose=False)
        return _server


def server_url(server=None, hostname=None):
    """``http://host:port/`` of the server (``hostname`` overrides the bind address)."""
    server = server or get_server()
    host = hostname or server.get_host()
    if host in ("0.0.0.0", "::", ""):  # noqa: S104 - a wildcard bind address is not a URL host
        host = "127.0.0.1"
    return f"http://{host}:{server.get_port()}/"


def view(result, source="model", server=None):
    """Show ``result`` in the common server's scene, with a time slider.

    For notebooks: open the returned URL (or ``IFrame(url, 900, 600)``).

    Returns
    -------
    (AttitudeScene, url)
    """
    server = server or get_server()
    scene = AttitudeScene(server.scene, result, source=source)
    t = scene.data.t
    step = float(np.min(np.diff(t))) if len(t) > 1 else 1.0
    slider = server.gui.add_slider("t, s", min=float(t[0]), max=float(t[-1]), step=step,
                                   initial_value=float(t[0]))
    choice = server.gui.add_dropdown("currents", SOURCES, initial_value=source)
    slider.on_update(lambda _ev: scene.set_time(slider.value))
    choice.on_update(lambda _ev: scene.set_source(choice.value))
    scene.gui = (slider, choice)
    return scene, server_url(server)


def export_html(result, path=None, source="model", n_frames=120, frame_s=0.1):
    """A self-contained HTML page that plays the attitude through the arc.

    For exported notebooks: the scene is recorded on a private, short-lived
    viser server (127.0.0.1, a free port) at ``n_frames`` times spread over
    the arc, ``frame_s`` seconds of playback apart, and embedded in viser's
    offline client (``StateSerializer.as_html``); no server is needed to view
    it. Display in a notebook with ``IPython.display.HTML`` or an iframe.

    Returns
    -------
    str, the HTML (also written to ``path`` when given)
    """
    import socket

    import viser
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as so:
        so.bind(("127.0.0.1", 0))
        port = so.getsockname()[1]
    srv = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
    try:
        sc = AttitudeScene(srv.scene, result, source=source)
        rec = srv.get_scene_serializer()
        t = sc.data.t
        for t_s in np.linspace(t[0], t[-1], max(int(n_frames), 1)):
            sc.set_time(t_s)
            rec.insert_sleep(frame_s)
        doc = rec.as_html()
    finally:
        srv.stop()
    if path is not None:
        write_text_atomic(path, doc)
    return doc


# -- one scene per browser session -------------------------------------------
#: query parameter of the websocket URL that names the session
TOKEN_PARAM = "s"  # noqa: S105 - a query-parameter name, not a secret


def websocket_request_path(server, client):
    """The path (with query) of the websocket request a viser client connected
    with, or None.

    viser has no public API for it: this reads the server's live connection
    (``ViserServer._websock_server._live_connections[client_id].request``, a
    ``websockets`` ``ServerConnection``), the one private access to viser in
    the workbench. The viser versions it works with are pinned in
    ``pyproject.toml``; ``tests/test_viz3d.py``
    (``test_viser_contract_live_connection_request_path``) guards it.
    """
    conn = server._websock_server._live_connections.get(client.client_id)
    request = getattr(conn, "request", None)
    return None if request is None else request.path


def client_token(server, client):
    """The session token a viser client connected with, or None.

    The iframe opens ``http://host:port/?websocket=ws://host:port/?s=TOKEN``
    (viser's client takes its websocket URL from the ``websocket`` query
    parameter), so the token is in the path of the websocket request.
    """
    from urllib.parse import parse_qs, urlsplit
    path = websocket_request_path(server, client)
    if path is None:
        return None
    vals = parse_qs(urlsplit(path).query).get(TOKEN_PARAM)
    return vals[0] if vals else None


class SessionView:
    """The 3-D view of one app session: its own scene in each of its viser clients.

    Every viser client (browser tab / iframe) that connects with this view's
    token gets an :class:`AttitudeScene` in its own ``client.scene``, so two
    sessions never see each other's spacecraft. :meth:`set_data`,
    :meth:`set_time`, :meth:`set_source` and :meth:`set_attitude_history`
    reach every client of the session; a client that connects later is built
    from the latest state. Each client's viser control panel starts minimised
    (:func:`configure_client`): the app has its own controls and legend.
    """

    def __init__(self, server=None, token=None):
        import secrets
        self.server = server or get_server()
        self.token = token or secrets.token_urlsafe(12)
        self.data = None
        self.t_s = None
        self.source = "model"
        self.scenes = {}          # client_id -> AttitudeScene
        self._lock = threading.RLock()
        _install_hooks(self.server)
        _views[self.token] = self

    def url(self, hostname=None):
        """The iframe URL (``hostname`` as the browser sees the server)."""
        base = server_url(self.server, hostname)
        ws = base.replace("http://", "ws://", 1) + f"?{TOKEN_PARAM}={self.token}"
        from urllib.parse import quote
        return f"{base}?websocket={quote(ws, safe='')}"

    def attach(self, client):
        """A client of this session connected: its panel, its camera and its scene."""
        configure_client(client)
        try:
            # a view from outside the Earth's side, Z_o (orbit normal) up
            client.camera.up_direction = (0.0, 0.0, 1.0)
            client.camera.position = (4.0, 6.0, 3.5)
            client.camera.look_at = (0.0, 0.0, 0.0)
        except Exception:  # noqa: BLE001, S110 - the camera is cosmetic
            pass
        self._build_for(client)

    def _build_for(self, client):
        with self._lock:
            if self.data is None:
                self.scenes[client.client_id] = None
                return
            sc = AttitudeScene(client.scene, self._copy(), source=self.source)
            if self.t_s is not None:
                sc.set_time(self.t_s)
            self.scenes[client.client_id] = sc

    def detach(self, client):
        with self._lock:
            self.scenes.pop(client.client_id, None)

    def _copy(self):
        d = self.data
        return SceneData(**{k: np.array(v) if isinstance(v, np.ndarray) else v
                            for k, v in ((k, getattr(d, k)) for k in d.__dataclass_fields__)})

    def set_data(self, data):
        """Show a result (or :class:`SceneData`) in every client of the session."""
        with self._lock:
            self.data = data if isinstance(data, SceneData) else SceneData.from_result(data)
            if self.t_s is None or not (self.data.t[0] <= self.t_s <= self.data.t[-1]):
                self.t_s = float(self.data.t[0])
            clients = self.server.get_clients()
            for cid in list(self.scenes):
                old = self.scenes[cid]
                if old is not None:
                    old.remove()
                if cid in clients:
                    self._build_for(clients[cid])
                else:
                    self.scenes.pop(cid)

    def clear(self):
        """Empty the scene of every client (they stay attached for the next data)."""
        with self._lock:
            self.data = None
            self.t_s = None
            for cid, sc in self.scenes.items():
                if sc is not None:
                    try:
                        sc.remove()
                    except Exception:  # noqa: BLE001, S110 - e.g. the client just left
                        pass
                self.scenes[cid] = None

    def set_camera(self, preset):
        """Put every client's camera at a preset view (:func:`camera_preset`) of the
        state drawn; returns ``{client_id: (position, look_at, up)}``."""
        if preset not in CAMERA_PRESETS:
            raise ValueError(f"camera preset must be one of {tuple(CAMERA_PRESETS)}, got {preset!r}")
        poses: dict = {}
        with self._lock:
            d = self.data
            if d is None or (d.sun_frame and preset in ORBITAL_PRESETS):    # no nadir, no Earth to look at
                return poses
            sun = _lerp_rows(d.t, d.sun_O, self.t_s)
            r = float(_lerp_rows(d.t, d.r_norm, self.t_s))
            clients = self.server.get_clients()
            for cid in self.scenes:
                client = clients.get(cid)
                if client is None:
                    continue
                try:
                    fov = float(client.camera.fov) or DEFAULT_FOV_RAD
                except AssertionError:        # the client has not reported its camera yet
                    fov = DEFAULT_FOV_RAD
                pos, look, up = camera_preset(preset, sun, r, fov)
                with client.atomic():
                    client.camera.up_direction = tuple(up)
                    # position moves look_at along with it: set look_at after it
                    client.camera.position = tuple(pos)
                    client.camera.look_at = tuple(look)
                poses[cid] = (pos, look, up)
        return poses

    def _each(self, fn):
        with self._lock:
            for sc in self.scenes.values():
                if sc is not None:
                    try:
                        fn(sc)
                    except Exception:  # noqa: BLE001, S110 - e.g. the client just left
                        pass

    def set_time(self, t_s):
        self.t_s = float(t_s)
        self._each(lambda sc: sc.set_time(t_s))

    def set_source(self, source):
        self.source = source
        self._each(lambda sc: sc.set_source(source))

    def set_attitude_history(self, t, q, currents=None):
        with self._lock:
            if self.data is not None:
                self.data.q = np.asarray(q, float)
                if currents is not None:
                    self.data.model = np.asarray(currents, float)
        self._each(lambda sc: sc.set_attitude_history(t, q, currents))

    def close(self):
        """Forget the session (its clients keep nothing of it)."""
        _views.pop(self.token, None)
        self._each(lambda sc: sc.remove())
        with self._lock:
            self.scenes.clear()


def configure_client(client):
    """viser's own control panel of ``client`` minimised to its title bar (the
    user can still open it), without viser's logo and share button."""
    client.gui.configure_theme(show_logo=False, show_share_button=False, control_width="small")
    client.gui.main_panel.minimize()


_views = {}
_hooked = set()


def _install_hooks(server):
    with _server_lock:
        if id(server) in _hooked:
            return
        _hooked.add(id(server))

    def on_connect(client):
        view_ = _views.get(client_token(server, client))
        if view_ is not None:
            view_.attach(client)

    def on_disconnect(client):
        for view_ in list(_views.values()):
            view_.detach(client)

    server.on_client_connect(on_connect)
    server.on_client_disconnect(on_disconnect)
