"""The reconstruction methods, registered by name.

Every consumer above the methods layer (the command line, the simulator,
campaigns, reports and the app) asks this registry which method a case uses
and calls that method's entry points instead of branching on the case's
strings (campaign studies are looked up by ``[case].method``, the key they
are registered under). A new method is one new module under :mod:`workbench.methods`
that builds a :class:`Method`, and one line in :data:`REGISTERED` below.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from workbench.core.errors import InputError
from workbench.methods.gnss import GnssResult, build_gnss_problem, reconstruct_gnss
from workbench.methods.joint import JointResult, build_joint_problem, reconstruct_joint
from workbench.methods.solar import SolarResult, reconstruct_solar
from workbench.methods.solar import build_problem as build_solar_problem
from workbench.methods.tumbler import TumblerResult, build_tumbler_problem, reconstruct_tumbler


@dataclass(frozen=True)
class Method:
    """One reconstruction method and its entry points.

    Attributes
    ----------
    name : str
        The registry key (``"solar"``, ``"gnss"``, ``"solar+gnss"``, ``"tumbler"``).
    letter : str
        The short name used in reports and the app (``"S"``, ``"G"``, ``"S+G"``, ``"T"``).
    label : str
        A one-line human name.
    data : str
        What telemetry the method reads, for messages and the app.
    build_problem : callable
        ``build_problem(case, telemetry=None)``: read and preprocess the data.
    reconstruct : callable
        ``reconstruct(case, telemetry=None, on_generation=None, cancel=None,
        problem=None)``: the fit, returning ``result_type``.
    result_type : type
        The class of the result it returns.
    attitude_frame : str
        The reference frame of the attitude it reconstructs: ``"orbital"``
        or ``"inertial-sun"`` (the Sun on +Y; no absolute inertial
        orientation).
    J_unit : str
        The unit of its objective ``J`` (for axes and reports).
    reads : tuple of str
        The case settings besides ``[de]`` that its model reads (the app
        shows only these): ``albedo``, ``albedo_profile``, ``shadow``,
        ``torques``, ``duration_s``, ``step_s``, ``max_gap_s``, ``panels``
        (normals and telemetry columns), ``imax``.
    unused_parameters : tuple of str
        Parameters of the case's table its model does not contain.
    """

    name: str
    letter: str
    label: str
    data: str
    build_problem: Callable
    reconstruct: Callable
    result_type: type
    attitude_frame: str
    J_unit: str
    reads: tuple[str, ...] = ()
    unused_parameters: tuple[str, ...] = ()


def _reconstruct_tumbler(case, telemetry=None, on_generation=None, cancel=None, problem=None):
    """:func:`workbench.methods.tumbler.reconstruct_tumbler` with the common signature:
    the free tumbler builds its own problem and refuses one given."""
    if problem is not None:
        raise ValueError("reconstruct: the free-tumbler model builds its own problem; "
                         "pass problem=None")
    return reconstruct_tumbler(case, telemetry, on_generation=on_generation, cancel=cancel)


SOLAR = Method(
    name="solar", letter="S", label="solar-panel currents", data="panel currents",
    build_problem=build_solar_problem, reconstruct=reconstruct_solar,
    result_type=SolarResult, attitude_frame="orbital", J_unit="A^2",
    reads=("albedo", "albedo_profile", "shadow", "torques", "duration_s", "step_s", "max_gap_s", "panels", "imax"))

GNSS = Method(
    name="gnss", letter="G", label="GNSS visibility", data="tracked GNSS satellites",
    build_problem=build_gnss_problem, reconstruct=reconstruct_gnss,
    result_type=GnssResult, attitude_frame="orbital", J_unit="",
    # the lines of sight are geometry: no albedo, shadow or panels
    reads=("torques", "duration_s", "step_s"), unused_parameters=("A",))

JOINT = Method(
    name="solar+gnss", letter="S+G", label="solar-panel currents and GNSS visibility together",
    data="panel currents and tracked GNSS satellites", build_problem=build_joint_problem,
    reconstruct=reconstruct_joint, result_type=JointResult, attitude_frame="orbital",
    J_unit="chi-square", reads=SOLAR.reads)

TUMBLER = Method(
    name="tumbler", letter="T", label="free tumbler (Sun fixed in inertial space)",
    data="panel currents with relative times (BIRDS export)",
    build_problem=build_tumbler_problem, reconstruct=_reconstruct_tumbler,
    result_type=TumblerResult, attitude_frame="inertial-sun", J_unit="A^2",
    # torque-free on its own arc; the panel scale factors are solved per candidate
    reads=("albedo", "panels"))

#: The registered methods, by name. A new method is added here.
REGISTERED: dict[str, Method] = {m.name: m for m in (SOLAR, GNSS, JOINT, TUMBLER)}


def method_of(case) -> Method:
    """The method that reconstructs ``case``.

    The free-tumbler model is chosen by ``[case].frame = "inertial-sun"``
    (its data are method-S currents, so only with ``method = "solar"``; method
    G refuses that frame itself); otherwise ``[case].method`` names it.
    """
    if case.frame == TUMBLER.attitude_frame and case.method == SOLAR.name:
        return TUMBLER
    if case.method not in REGISTERED:
        raise InputError(f"method {case.method!r} is not available; registered: {', '.join(REGISTERED)}",
                         case.source, "key [case].method")
    return REGISTERED[case.method]


def method_of_result(result) -> Method:
    """The registered method whose result type ``result`` is."""
    for m in REGISTERED.values():
        if isinstance(result, m.result_type):
            return m
    raise TypeError(f"{type(result).__name__} is not the result of a registered method")


def build_problem(case, telemetry=None, **options):
    """Read and preprocess the data of ``case`` for its method (:func:`method_of`).

    ``options`` go to the method's ``build_problem`` (method S:
    ``albedo_model``).
    """
    return method_of(case).build_problem(case, telemetry, **options)


def reconstruct(case, telemetry=None, on_generation=None, cancel=None, problem=None):
    """Reconstruct the attitude motion of ``case`` with its method (:func:`method_of`).

    Parameters
    ----------
    case : workbench.io.case.Case
    telemetry : optional
        Already-read data (telemetry or GNSS log) instead of ``case.telemetry_file``.
    on_generation : callable, optional
        Receives a :class:`workbench.fit.progress.Progress` per generation
        (and per polish or continuation stage).
    cancel : threading.Event, optional
        Set it to stop; the best solution so far is returned (``cancelled``).
    problem : optional
        A prepared problem of :func:`build_problem` (skips reading and
        preprocessing); the free tumbler builds its own and refuses one.

    Returns
    -------
    The method's ``result_type``.
    """
    return method_of(case).reconstruct(case, telemetry, on_generation=on_generation, cancel=cancel,
                                       problem=problem)
