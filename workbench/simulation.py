"""Synthetic telemetry from a case's truth (``workbench simulate``).

The simulator is the forward model of the fit (same arc, integrator and
sensor model) run once for the truth, sampled at the telemetry rate, with
Gaussian noise. Its output is labelled synthetic.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from workbench.core.arc import arc_grid, prepare_arc
from workbench.core.errors import InputError
from workbench.core.forward import attitude_histories, check_inertia, model_currents, truth_values
from workbench.core.frames import euler_from_quaternion
from workbench.core.gnss import gnss_geometry
from workbench.core.sensors import antenna_axis_orbital, visible
from workbench.io.atomic import write_json_atomic
from workbench.io.case import PARAMETERS, Parameter
from workbench.io.telemetry import (
    BIRDS_PANELS,
    BirdsTelemetry,
    GnssLog,
    Telemetry,
    write_gnss_log,
    write_telemetry_csv,
)
from workbench.methods import method_of
from workbench.methods.tumbler import (
    attitude_from_sun_angles,
    nadir_direction,
    panel_bases,
    tumbler_histories,
    water_fill,
)


@dataclass
class Simulation:
    """A simulated telemetry set and its truth."""

    case_name: str
    epoch: object
    t_s: np.ndarray            # telemetry sample times, s from epoch
    currents: np.ndarray       # (m, k) noisy currents, A
    currents_true: np.ndarray  # (m, k) noise-free
    columns: list
    truth: dict                # SI values of every parameter
    t_grid: np.ndarray         # model grid
    q: np.ndarray              # (n, 4) true attitude on the grid
    omega_B: np.ndarray        # (n, 3) true body rate on the grid, rad/s
    seed: int | None
    noise_sigma: float
    #: (sample, column) of each spike added (``simulate(spikes=...)``)
    spikes: tuple = ()
    spike_a: float = 0.0
    #: radius of the Earth that cast the simulated shadow, m (None: the model's)
    shadow_radius_m: float | None = None

    def telemetry(self, source=None):
        """The noisy currents as :class:`~workbench.io.telemetry.Telemetry`.

        What :func:`workbench.methods.reconstruct` takes as ``telemetry``
        (the same object ``read_telemetry_csv`` returns for the written CSV,
        without the round trip through a file).
        """
        return Telemetry(t_s=np.array(self.t_s), currents=np.array(self.currents),
                         columns=list(self.columns), epoch=self.epoch,
                         source=source or f"simulated {self.case_name}")

    def truth_json(self):
        """The ``truth.json`` document."""
        extra = {
            "synthetic": True,
            "note": "made by `workbench simulate` from the case's [truth]; not real telemetry",
            "case": self.case_name,
            "epoch": self.epoch.isoformat().replace("+00:00", "Z"),
            "seed": self.seed,
            "noise_sigma_a": self.noise_sigma,
        }
        if self.shadow_radius_m is not None:
            extra["shadow_radius_m"] = self.shadow_radius_m
        if self.spikes:
            extra["spikes"] = [{"t_s": float(self.t_s[i]), "column": self.columns[j], "added_a": self.spike_a}
                               for i, j in self.spikes]
        extra["history"] = {"t_s": self.t_grid.tolist(), "q": self.q.tolist(),
                            "omega_rad_s": self.omega_B.tolist()}
        return truth_document(self.truth, self.q[0], self.omega_B[0], extra=extra)


#: The published search box (``docs/design.md``, section 1), case-file units.
PUBLISHED_BOX = {"wx": (-2, 2), "wy": (-2, 2), "wz": (-2, 2), "psi": (0, 360), "alpha": (0, 180),
                 "phi": (0, 360), "A": (0, 1), "lambda": (0.7, 1.5), "mu": (-0.5, 0.5),
                 "p": (-100, 100)}


def random_truth(rng, box=None):
    """A truth (SI) drawn uniformly inside ``box`` (case units) with physical inertia.

    Parameters
    ----------
    rng : numpy.random.Generator
    box : dict, optional
        name -> (lo, hi) in case-file units; default :data:`PUBLISHED_BOX`.
    """
    box = box or PUBLISHED_BOX
    while True:
        t = {n: rng.uniform(*b) * PARAMETERS[n].to_si for n, b in box.items()}
        if "lambda" not in t or check_inertia(t["lambda"], t.get("mu", 0.0)):
            return t


def truth_document(values, q0, omega0, extra=None):
    """Parameters, Euler angles, q0 and rates in the result-JSON layout."""
    psi, alpha, phi = (float(a) for a in euler_from_quaternion(q0))
    w = np.asarray(omega0, dtype=float)
    doc = {
        "parameters": {n: {"value": float(v), "unit": PARAMETERS[n].si_unit} for n, v in values.items()},
        "euler_deg": {"psi": math.degrees(psi), "alpha": math.degrees(alpha), "phi": math.degrees(phi)},
        "q0": [float(x) for x in q0],
        "omega0_deg_s": [math.degrees(x) for x in w],
        "omega_norm_deg_s": math.degrees(float(np.linalg.norm(w))),
    }
    doc.update(extra or {})
    return doc


def simulate(case, seed=None, noise_sigma=0.01, sampling_s=None, shadow_radius_m=None, spikes=0,
             spike_a=0.3, loss_of_lock=None):
    """Simulate the case's telemetry from its ``[truth]``.

    Parameters
    ----------
    case : workbench.io.case.Case
    seed : int, optional
        Seed of the noise generator (``None``: the case's ``[de].seed``).
    noise_sigma : float
        Standard deviation of the additive Gaussian current noise, A.
    sampling_s : float, optional
        Telemetry sampling interval; default ``case.sampling_s`` (60 s).
    shadow_radius_m : float, optional
        Radius of the Earth sphere casting the shadow, m, when it is not the
        fit's (e.g. the equatorial ``R_EARTH_EQ`` of other tools: the data
        then disagree with the model at the shadow edge).
    spikes : int
        Number of spiked currents: ``spike_a`` added to that many distinct
        (sample, panel) cells drawn at random among the lit samples, after
        the noise (so the noise of a seed is the same with or without them).
    spike_a : float
        Size of a spike, A.
    loss_of_lock : float, optional
        Method G and S+G: overrides ``[gnss].loss_of_lock``.

    Returns
    -------
    Simulation
    """
    if noise_sigma < 0 or not math.isfinite(noise_sigma):
        raise InputError(f"noise sigma must be a finite number >= 0, got {noise_sigma}", "--noise")
    if shadow_radius_m is not None and not 6.0e6 <= shadow_radius_m <= 6.5e6:
        raise InputError(f"shadow radius must be 6000 to 6500 km, got {shadow_radius_m / 1e3:g} km",
                         "--shadow-radius-km")
    if spikes < 0:
        raise InputError(f"the number of spikes must be >= 0, got {spikes}", "--spikes")
    if not math.isfinite(spike_a):
        raise InputError(f"spike size must be a finite number, got {spike_a}", "--spike-size")
    if method_of(case).letter == "G":
        return simulate_gnss(case, seed=seed, sampling_s=sampling_s, loss_of_lock=loss_of_lock)
    if method_of(case).letter == "S+G":
        return simulate_joint(case, seed=seed, noise_sigma=noise_sigma, sampling_s=sampling_s,
                              shadow_radius_m=shadow_radius_m, spikes=spikes, spike_a=spike_a,
                              loss_of_lock=loss_of_lock)
    values = truth_values(case)
    if case.duration_s is None:
        raise InputError("give [case].duration_s to simulate", case.source, "key [case].duration_s")
    sampling = float(sampling_s or case.sampling_s)
    # integrate on a grid that contains every sample time
    sub = max(1, math.ceil(sampling / case.step_s - 1e-9))
    step = sampling / sub
    t = arc_grid(case.duration_s, step)
    arc = prepare_arc(case, t=t, shadow_radius_m=shadow_radius_m)
    P = {n: np.array([v]) for n, v in values.items()}
    q, w = attitude_histories(arc, case, P)
    cur = model_currents(arc, case, P, q=q)[0]
    idx = np.arange(0, len(t), sub)
    rng = np.random.default_rng(case.de.seed if seed is None else seed)
    # recorded to 1 uA, like a telemetry channel (far below any panel's noise)
    noisy = cur[idx] + rng.normal(0.0, noise_sigma, size=cur[idx].shape)
    cells = ()
    if spikes:
        lit = np.flatnonzero(arc.illum[idx] >= 1.0)
        if spikes > len(lit) * noisy.shape[1]:
            raise InputError(f"{spikes} spikes do not fit in the {len(lit) * noisy.shape[1]} lit currents",
                             "--spikes")
        flat = rng.choice(len(lit) * noisy.shape[1], size=int(spikes), replace=False)
        cells = tuple((int(lit[f // noisy.shape[1]]), int(f % noisy.shape[1])) for f in np.sort(flat))
        for i, j in cells:
            noisy[i, j] += spike_a
    noisy = np.round(noisy, 6)
    return Simulation(case_name=case.name, epoch=case.start, t_s=t[idx], currents=noisy,
                      currents_true=cur[idx], columns=list(case.panel_columns), truth=values,
                      t_grid=t, q=q[0], omega_B=w[0], seed=seed if seed is not None else case.de.seed,
                      noise_sigma=noise_sigma, spikes=cells, spike_a=float(spike_a) if spikes else 0.0,
                      shadow_radius_m=shadow_radius_m)


def write_simulation(sim, out_dir):
    """Write ``telemetry.csv`` (method G: ``gnss_log.csv``; method S+G: both) and
    ``truth.json`` into ``out_dir``. Returns the data file (S+G: both, a tuple) and the truth."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if isinstance(sim, JointSimulation):
        c = sim.currents
        write_telemetry_csv(out / "telemetry.csv", c.t_s, c.currents, c.columns, c.epoch)
        write_gnss_log(out / GNSS_LOG_NAME, sim.gnss.t_s, sim.gnss.tracked, sim.gnss.epoch)
        write_json_atomic(out / "truth.json", sim.truth_json())
        return (out / "telemetry.csv", out / GNSS_LOG_NAME), out / "truth.json"
    if isinstance(sim, GnssSimulation):
        write_gnss_log(out / GNSS_LOG_NAME, sim.t_s, sim.tracked, sim.epoch)
        write_json_atomic(out / "truth.json", sim.truth_json())
        return out / GNSS_LOG_NAME, out / "truth.json"
    write_telemetry_csv(out / "telemetry.csv", sim.t_s, sim.currents, sim.columns, sim.epoch)
    write_json_atomic(out / "truth.json", sim.truth_json())
    return out / "telemetry.csv", out / "truth.json"


# --------------------------------------------------------------------------
# method G: tracked-satellite logs

#: File name of a simulated GNSS log.
GNSS_LOG_NAME = "gnss_log.csv"


@dataclass
class GnssSimulation:
    """A simulated tracked-satellite log and its truth (method G)."""

    case_name: str
    epoch: object
    t_s: np.ndarray            # log epochs, s from epoch
    tracked: list              # ids tracked at each epoch
    visible: np.ndarray        # (m, n_sat) bool, in view of the antenna (before loss of lock)
    ids: list                  # constellation ids, columns of ``visible``
    g_O: np.ndarray            # (m, n_sat, 3) lines of sight, orbital frame
    blocked: np.ndarray        # (m, n_sat) hidden by the Earth
    axis_O: np.ndarray         # (m, 3) true antenna axis, orbital frame
    truth: dict
    t_grid: np.ndarray
    q: np.ndarray
    omega_B: np.ndarray
    seed: int | None
    loss_of_lock: float

    @property
    def tracked_mask(self):
        """(m, n_sat) bool: tracked at each epoch."""
        col = {i: j for j, i in enumerate(self.ids)}
        out = np.zeros(self.visible.shape, dtype=bool)
        for k, row in enumerate(self.tracked):
            out[k, [col[i] for i in row]] = True
        return out

    def log(self, source=None):
        """The tracked-satellite log as :class:`~workbench.io.telemetry.GnssLog`.

        What :func:`workbench.methods.build_gnss_problem` and
        :func:`workbench.methods.reconstruct` take as the log (the object
        ``read_gnss_log`` returns for the written ``gnss_log.csv``, without
        the round trip through a file).
        """
        return GnssLog(t_s=np.array(self.t_s, dtype=float), tracked=[list(r) for r in self.tracked],
                       epoch=self.epoch, source=source or f"simulated {self.case_name}")

    def truth_json(self):
        return truth_document(self.truth, self.q[0], self.omega_B[0], extra={
            "synthetic": True,
            "note": "made by `workbench simulate` from the case's [truth]; not real telemetry",
            "case": self.case_name, "method": "gnss",
            "epoch": self.epoch.isoformat().replace("+00:00", "Z"),
            "seed": self.seed, "loss_of_lock": self.loss_of_lock,
            "history": {"t_s": self.t_grid.tolist(), "q": self.q.tolist(),
                        "omega_rad_s": self.omega_B.tolist()},
        })


def simulate_gnss(case, seed=None, loss_of_lock=None, sampling_s=None):
    """Simulate the tracked-satellite log of a method-G case from its ``[truth]``.

    The true attitude comes from the same integrator as the fit; a
    satellite is tracked when it is visible (:func:`workbench.core.sensors.visible`)
    and the receiver does not lose it, which happens independently at each
    epoch with probability ``loss_of_lock``.

    Parameters
    ----------
    case : workbench.io.case.Case
    seed : int, optional
        Seed of the loss-of-lock draws (default ``[de].seed``).
    loss_of_lock : float, optional
        Default ``case.loss_of_lock`` (``[gnss] loss_of_lock``).
    sampling_s : float, optional
        Log interval; default ``case.sampling_s``.

    Returns
    -------
    GnssSimulation
    """
    values = truth_values(case)
    if case.duration_s is None or case.start is None:
        raise InputError("give [case].start and [case].duration_s to simulate", case.source,
                         "key [case].duration_s")
    loss = case.loss_of_lock if loss_of_lock is None else float(loss_of_lock)
    if not 0.0 <= loss < 1.0:
        raise InputError(f"loss-of-lock probability must be in [0, 1), got {loss}", "--loss-of-lock")
    sampling = float(sampling_s or case.sampling_s)
    sub = max(1, math.ceil(sampling / case.step_s - 1e-9))
    step = sampling / sub
    t = arc_grid(case.duration_s, step)
    arc = prepare_arc(case, t=t, albedo_model="none")
    P = {n: np.array([v]) for n, v in values.items()}
    q, w = attitude_histories(arc, case, P)
    idx = np.arange(0, len(t), sub)
    # the geometry at the log epochs only: a slice of the integration arc
    sub_arc = dataclasses.replace(arc, t=t[idx], r_eci=arc.r_eci[idx], A_OI=arc.A_OI[idx])
    ids, g_O, blocked = gnss_geometry(case, case.start, t[idx], arc=sub_arc)
    axis_O = antenna_axis_orbital(q[0, idx], case.antenna_axis)
    vis = visible(axis_O, g_O, blocked, math.radians(case.antenna_half_angle_deg))
    rng = np.random.default_rng(case.de.seed if seed is None else seed)
    kept = vis & (rng.random(vis.shape) >= loss)
    tracked = [[ids[j] for j in np.flatnonzero(row)] for row in kept]
    return GnssSimulation(case_name=case.name, epoch=case.start, t_s=t[idx], tracked=tracked,
                          visible=vis, ids=ids, g_O=g_O, blocked=blocked, axis_O=axis_O,
                          truth=values, t_grid=t, q=q[0], omega_B=w[0],
                          seed=seed if seed is not None else case.de.seed, loss_of_lock=loss)


# --------------------------------------------------------------------------
# method S+G: both files from one truth


@dataclass
class JointSimulation:
    """Simulated currents and a tracked-satellite log of one truth (method S+G)."""

    currents: Simulation
    gnss: GnssSimulation

    @property
    def truth(self):
        return self.currents.truth

    @property
    def q(self):
        return self.currents.q

    @property
    def omega_B(self):
        return self.currents.omega_B

    @property
    def t_grid(self):
        return self.currents.t_grid

    def telemetry(self, source=None):
        """Both data sets as :class:`workbench.methods.joint.JointData`, what
        :func:`workbench.methods.reconstruct` takes as ``telemetry``."""
        from workbench.methods.joint import JointData

        return JointData(currents=self.currents.telemetry(source), log=self.gnss.log(source))

    def truth_json(self):
        """The ``truth.json`` document: the currents' (their noise, the motion) and the log's settings."""
        doc = self.currents.truth_json()
        doc.update({"method": "solar+gnss", "gnss_seed": self.gnss.seed,
                    "loss_of_lock": self.gnss.loss_of_lock,
                    "gnss_sampling_s": float(np.median(np.diff(self.gnss.t_s))) if len(self.gnss.t_s) > 1 else None})
        return doc


def simulate_joint(case, seed=None, noise_sigma=0.01, sampling_s=None, shadow_radius_m=None, spikes=0,
                   spike_a=0.3, loss_of_lock=None):
    """Simulate both files of a method-S+G case from its ``[truth]``: the currents
    (:func:`simulate`, seed ``seed``) and the log (:func:`simulate_gnss`, seed
    ``seed + 1``, so that the loss-of-lock draws are not the noise's stream;
    interval ``[gnss].sampling_s``, default the currents'; ``loss_of_lock``
    overrides ``[gnss].loss_of_lock``)."""
    seed = case.de.seed if seed is None else seed
    cur = simulate(case.replace(method="solar"), seed=seed, noise_sigma=noise_sigma, sampling_s=sampling_s,
                   shadow_radius_m=shadow_radius_m, spikes=spikes, spike_a=spike_a)
    log = simulate_gnss(case.replace(method="gnss"), seed=seed + 1, loss_of_lock=loss_of_lock,
                        sampling_s=case.gnss_sampling_s or sampling_s or case.sampling_s)
    return JointSimulation(currents=cur, gnss=log)


# --------------------------------------------------------------------------
# BIRDS-like sessions for the free-tumbler model (``docs/design.md``, section 7)

#: A BIRDS-like truth (SI): 3 deg/s per axis, near-cubic inertia, the
#: panel scales of UGUISU (+Z about half), a dead +Y panel, offsets of 5 and
#: 9 mA, a little albedo and a 0.45 A current ceiling.
BIRDS_LIKE_TRUTH = {
    "wx": math.radians(3.0), "wy": math.radians(-3.0), "wz": math.radians(3.0),
    "alpha": math.radians(70.0), "phi": math.radians(130.0),
    "lambda": 1.05, "mu": 0.04,
    "A": 0.15, "nadir_theta": math.radians(150.0), "nadir_az": math.radians(40.0),
    "isat": 0.45,
}
#: Load the power system draws when the battery is full (the panels share
#: it, :func:`workbench.methods.tumbler.water_fill`), A.
BIRDS_LIKE_LOAD_A = 0.30
BIRDS_LIKE_IMAX = (0.0, 0.50, 0.44, 0.50, 0.25)       # Ipy dead, Ipx, Imz, Imx, Ipz; A
BIRDS_LIKE_OFFSETS = (0.005, 0.005, 0.009, 0.005, 0.0005)


@dataclass
class BirdsSimulation:
    """Synthetic BIRDS-like telemetry and its truth."""

    telemetry: object          # workbench.io.telemetry.BirdsTelemetry
    truth: dict                # nonlinear parameters (SI) of the sunlit arc
    imax: np.ndarray
    offsets: np.ndarray
    t_sunlit: tuple            # (start, end) of the simulated sunlit span, s
    q: np.ndarray              # true attitude at the samples of the sunlit span
    omega_B: np.ndarray
    currents_true: np.ndarray  # noise-free, unquantised


def simulate_birds(seed=0, truth=None, imax=BIRDS_LIKE_IMAX, offsets=BIRDS_LIKE_OFFSETS,
                   sunlit_s=600.0, eclipse_s=600.0, sampling_s=5.0, quantum_a=4.66e-3,
                   noise_a=1.0e-3, blank_fraction=0.01, outlier_fraction=0.01,
                   altitude_m=400e3, power="share", load_a=BIRDS_LIKE_LOAD_A):
    """A session that looks like the BIRDS exports: an eclipse, then a sunlit span.

    The sunlit span follows the free-tumbler model of :mod:`workbench.methods.tumbler`
    (torque-free, Sun fixed in inertial space, albedo nuisance term, current
    power-limited share of a load ``load_a`` with ``power = "share"``, or a
    current ceiling ``truth["isat"]`` with ``"ceiling"``) from ``truth`` at
    its first sample; then Gaussian noise
    ``noise_a``, the offsets, quantisation to ``quantum_a`` (as the 8-bit
    channel: ``round(I / q) q``), blank cells (``blank_fraction``) and
    outliers (``outlier_fraction`` of the samples replaced by a uniform
    draw in 0..0.3 A, like the spikes of the real data).

    Returns
    -------
    BirdsSimulation
    """
    rng = np.random.default_rng(seed)
    tr = dict(BIRDS_LIKE_TRUTH if truth is None else truth)
    cols = list(BIRDS_PANELS)
    normals = np.array([BIRDS_PANELS[c][1] for c in cols])
    n_e = int(round(eclipse_s / sampling_s))
    n_s = int(round(sunlit_s / sampling_s)) + 1
    t_sun = np.arange(n_s) * sampling_s
    q, w = tumbler_histories(t_sun, np.array([[tr["wx"], tr["wy"], tr["wz"]]]),
                             attitude_from_sun_angles(np.array([tr["alpha"]]), np.array([tr["phi"]])),
                             tr["lambda"], tr["mu"])
    basis = panel_bases(q, normals, np.array([tr["A"]]),
                        nadir_direction(np.array([tr["nadir_theta"]]), np.array([tr["nadir_az"]])),
                        altitude_m)[0]
    imax, offsets = np.asarray(imax, float), np.asarray(offsets, float)
    light = imax * basis
    if power == "share":
        sun = np.maximum(light - water_fill(light[None], np.full(len(light), load_a))[0][:, None], 0.0)
    elif power == "ceiling":
        sun = np.minimum(light, tr["isat"])
    else:
        sun = light
    cur_true = np.vstack([np.zeros((n_e, len(cols))), sun]) + offsets
    noisy = cur_true + rng.normal(0.0, noise_a, cur_true.shape)
    meas = np.maximum(np.round(noisy / quantum_a), 0) * quantum_a
    out = rng.random(meas.shape) < outlier_fraction
    out[:n_e] = False
    meas[out] = np.round(rng.uniform(0, 0.3, out.sum()) / quantum_a) * quantum_a
    meas[rng.random(meas.shape) < blank_fraction] = np.nan
    t = np.arange(n_e + n_s) * sampling_s
    tel = BirdsTelemetry(t_s=t, currents=meas, columns=cols, epoch=datetime(2021, 2, 13, tzinfo=UTC),
                         source=f"simulate_birds(seed={seed})", normals_B=normals, session_date=None)
    return BirdsSimulation(telemetry=tel, truth=tr, imax=imax, offsets=offsets,
                           t_sunlit=(float(t[n_e]), float(t[-1])), q=q[0], omega_B=w[0],
                           currents_true=cur_true)


def box_about_truth(case, half_widths):
    """A copy of ``case`` with the parameters of ``half_widths`` free in
    ``truth +- half width`` (SI; from ``[truth]``).

    The small fits of robustness checks: a box a few sigma wide, known to
    hold the truth, which a short DE run and the polish finish.
    """
    c = case.replace()
    for n, h in half_widths.items():
        v = c.truth[n]
        c.parameters[n] = Parameter(n, bounds=(v - h, v + h))
    return c
