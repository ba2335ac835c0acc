"""A saved result shown again: the model evaluated at its saved estimate, no search.

A result JSON (``to_json()`` of a method's result, ``docs/formats.md``)
keeps the estimate, its sigmas, the fit's verdict and its history, but not
the problem nor the model curves the plots need. :func:`restore_result`
builds the problem again from the run's case and telemetry and evaluates the
model once at the saved estimate; every number the fit reported (sigmas,
correlation, J, chi-square, the verdict and its message) is kept as saved.

Methods S, G and S+G are restored this way, and so is the free tumbler: its
result JSON keeps the whole joint vector of its polish (``joint_free``:
the nonlinear parameters, the nuisance terms and the per-panel scales and
offsets solved inside its search), at which its model is evaluated once on
the run's arc (:func:`workbench.methods.tumbler.arc_fit_at`).
"""

from __future__ import annotations

import math

import numpy as np

from workbench.core.errors import InputError
from workbench.core.sensors import antenna_axis_orbital
from workbench.fit.attitude import initial_quaternion
from workbench.fit.outliers import Outliers
from workbench.fit.search import Minimum
from workbench.methods.gnss import GnssResult, build_gnss_problem
from workbench.methods.joint import JointResult, build_joint_problem
from workbench.methods.registry import method_of
from workbench.methods.solar import SolarResult
from workbench.methods.solar import build_problem as build_solar_problem
from workbench.methods.tumbler import StageReport, arc_fit_at, build_tumbler_problem, joint_names, tumbler_result

#: ``_Doc.number``'s "read the key itself" (a list item may be None: JSON null).
_READ = object()


class _Doc:
    """Typed reads of a result JSON document; a bad entry is an :class:`InputError`
    naming ``source`` and the key (``where`` is the document's place in its file)."""

    def __init__(self, doc, source, where):
        if not isinstance(doc, dict):
            raise InputError("the saved result is not a JSON object", source, f"key {where}")
        self.doc, self.source, self.where = doc, source, where

    def fail(self, key, message):
        raise InputError(message, self.source, f"key {self.where}.{key}")

    def get(self, key):
        if key not in self.doc:
            self.fail(key, "missing")
        return self.doc[key]

    def number(self, key, value=_READ):
        """A float: ``value`` (an item of a list under ``key``), else the value of ``key``
        (JSON null: NaN, the writer's non-finite value)."""
        v = self.get(key) if value is _READ else value
        if v is None:
            return math.nan
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            self.fail(key, f"expected a number, got {type(v).__name__}")
        return float(v)

    def integer(self, key):
        v = self.get(key)
        if isinstance(v, bool) or not isinstance(v, int):
            self.fail(key, f"expected an integer, got {type(v).__name__}")
        return v

    def flag(self, key):
        v = self.get(key)
        if not isinstance(v, bool):
            self.fail(key, f"expected true or false, got {type(v).__name__}")
        return v

    def text(self, key):
        v = self.get(key)
        if not isinstance(v, str):
            self.fail(key, f"expected a string, got {type(v).__name__}")
        return v

    def listing(self, key):
        v = self.get(key)
        if not isinstance(v, list):
            self.fail(key, f"expected a list, got {type(v).__name__}")
        return v


def _estimate(d, pmap):
    """The saved free parameters as the problem's vector ``x``, and their sigmas."""
    free = d.listing("free")
    if free != list(pmap.free):
        d.fail("free", f"the saved free parameters ({', '.join(map(str, free)) or 'none'}) are not those of "
                       f"the run's case ({', '.join(pmap.free) or 'none'})")
    params = d.get("parameters")
    if not isinstance(params, dict):
        d.fail("parameters", "expected a table of parameters")
    x, sigma = [], {}
    for n in pmap.free:
        e = params.get(n)
        if not isinstance(e, dict) or "value" not in e:
            d.fail(f"parameters.{n}", "missing (or without its value)")
        x.append(d.number(f"parameters.{n}.value", e["value"]))
        sigma[n] = d.number(f"parameters.{n}.sigma", e.get("sigma"))
    x = np.array(x, dtype=float)
    if not np.all(np.isfinite(x)):
        d.fail("parameters", "a saved estimate is not a finite number")
    return x, sigma


def _correlation(d, n):
    c = d.listing("correlation")
    try:
        a = np.array([[math.nan if v is None else float(v) for v in row] for row in c], dtype=float)
    except (TypeError, ValueError):
        d.fail("correlation", "expected a square table of numbers")
    if a.shape != (n, n):
        d.fail("correlation", f"expected {n} x {n} numbers, got the shape {a.shape}")
    return a


def _history(d):
    out = []
    for i, h in enumerate(d.listing("history")):
        if not (isinstance(h, list) and len(h) == 2):
            d.fail(f"history[{i}]", "expected [generation, J]")
        out.append((int(d.number(f"history[{i}]", h[0])), d.number(f"history[{i}]", h[1])))
    return out


def _floor_test(d):
    """The saved noise-floor test: p-value, dof, the noise estimate's dof.

    Results saved before the test was a p-value have none of its keys: NaN,
    0 and ``inf`` then (the verdict is still ``noise_floor_reached``)."""
    p = d.number("noise_floor_p") if "noise_floor_p" in d.doc else math.nan
    dof = d.doc.get("noise_floor_dof")
    if dof is not None and (isinstance(dof, bool) or not isinstance(dof, int)):
        d.fail("noise_floor_dof", f"expected an integer, got {type(dof).__name__}")
    nu = d.doc.get("noise_floor_noise_dof")
    nu = math.inf if nu is None else d.number("noise_floor_noise_dof")
    return p, int(dof or 0), nu


def _minima(d, pmap, x, J, chi2, floor_test):
    """The saved estimate first (with its noise-floor test, :func:`_floor_test`), then the
    other distinct minima the fit reported."""
    p, dof, nu = floor_test
    out = [Minimum(x=x, J=J, J_raw=J, chi2=chi2, q0=initial_quaternion(pmap, x), source="the saved estimate",
                   p=p, dof=dof, noise_dof=nu)]
    for i, m in enumerate(d.listing("minima")):
        md = _Doc(m, d.source, f"{d.where}.minima[{i}]")
        vals = md.get("values")
        if not isinstance(vals, dict) or any(n not in vals for n in pmap.free):
            md.fail("values", "expected a value of every free parameter")
        xm = np.array([md.number(f"values.{n}", vals[n]) for n in pmap.free], dtype=float)
        Jm = md.number("J")
        out.append(Minimum(x=xm, J=Jm, J_raw=Jm, chi2=md.number("chi2_reduced"),
                           q0=initial_quaternion(pmap, xm), source=md.text("source"),
                           p=md.number("noise_floor_p") if "noise_floor_p" in m else math.nan))
    return out


def _ambiguities(d):
    """The saved ambiguity report as saved (a dict), or None (older results have none)."""
    a = d.doc.get("ambiguities")
    if a is not None and not isinstance(a, dict):
        d.fail("ambiguities", "expected a table")
    return a


def _common(d, problem):
    """The fields of :class:`~workbench.fit.results.FitResult` from the document,
    the motion from the model at the saved estimate."""
    pmap = problem.pmap
    x, sigma = _estimate(d, pmap)
    J, chi2 = d.number("J"), d.number("chi2_reduced")
    p, dof, nu = floor_test = _floor_test(d)
    q, w = problem.histories(x[None, :])
    return x, dict(
        case=problem.case, names=list(pmap.free), x=x, values=pmap.values(x), sigma=sigma,
        correlation=_correlation(d, pmap.n_free), J=J, n_points=d.integer("n_points"),
        sigma_fit=d.number("sigma_fit"), chi2=chi2, floor_reached=d.flag("noise_floor_reached"),
        generations=d.integer("generations"), evaluations=d.integer("evaluations"),
        wall_s=d.number("wall_s"), history=_history(d), minima=_minima(d, pmap, x, J, chi2, floor_test),
        t=problem.arc.t, q=q[0], omega_B=w[0], cancelled=d.flag("cancelled"), message=d.text("message"),
        problem=problem, floor_p=p, floor_dof=dof, floor_noise_dof=nu, ambiguities=_ambiguities(d))


def _outliers(d, problem):
    """The saved outlier test (None in older results), its residuals left out of ``problem`` again."""
    saved = d.doc.get("outlier_test")
    if saved is None:
        return None
    od = _Doc(saved, d.source, f"{d.where}.outlier_test")
    mask = np.zeros(problem.y_raw.shape, dtype=bool)
    columns = list(problem.case.panel_columns)
    for i, row in enumerate(od.listing("excluded")):
        rd = _Doc(row, d.source, f"{d.where}.outlier_test.excluded[{i}]")
        k = np.flatnonzero(np.abs(problem.samples.t - rd.number("t_s")) < 1e-6)
        if len(k) != 1 or rd.get("column") not in columns:
            rd.fail("t_s", "no such sample and panel in the run's telemetry")
        mask[k[0], columns.index(rd.get("column"))] = True
    problem.outliers = mask
    return Outliers(mask=mask, candidates=od.integer("beyond_threshold"), threshold=od.number("threshold_sigma"),
                    tested=od.integer("tested"), cap=od.integer("max_excluded"))


def _restore_solar(case, telemetry, d):
    problem = build_solar_problem(case, telemetry)
    if d.doc.get("shadow_edge") is None:
        # a fit without the shadow-edge weighting (saved before it, or by a problem
        # without an edge) used every sample: restored as it ran, so that no
        # shadow_edge block it never used is written again
        problem.edge = None
    outliers = _outliers(d, problem)
    x, common = _common(d, problem)
    noise = [d.number("noise_sigma_a", v) for v in d.listing("noise_sigma_a")]
    if len(noise) != len(case.panel_columns):
        d.fail("noise_sigma_a", f"expected {len(case.panel_columns)} numbers (one per panel)")
    return SolarResult(
        **common, J_smoothed=d.number("J_smoothed"), n_smoothed=d.integer("n_smoothed"),
        sigma_rel=d.number("sigma_rel"), noise_sigma=np.array(noise, dtype=float),
        model_error_sigma=_model_error(d, len(noise)),
        model_grid=problem.grid_currents(x[None, :])[0], model_raw=problem.raw_currents(x[None, :])[0],
        outliers=outliers, search_path=_search_path(d), floor_chi2_p=_optional_number(d, "noise_floor_chi2_p"),
        whiteness_p=_optional_number(d, "residual_whiteness_p"), sigma_check=_sigma_check(d))


def _sigma_check(d):
    """The saved check of the sigmas (empty when saved before it)."""
    saved = d.doc.get("sigma_check")
    if saved is None:
        return {}
    if not isinstance(saved, dict):
        d.fail("sigma_check", f"expected a table, got {saved!r}")
    sd = _Doc(saved, d.source, f"{d.where}.sigma_check")
    check = {k: math.nan if saved.get(k) is None else sd.number(k)
             for k in ("half_arc_ratio", "bootstrap_d2", "bootstrap_p")}
    # saved before the bootstrap covariance: the linearised sigmas were reported
    check["bootstrap_draws"] = 0 if saved.get("bootstrap_draws") is None else sd.integer("bootstrap_draws")
    return check


def _optional_number(d, key):
    """A number the result may lack (saved before it was written, or null): NaN then."""
    return math.nan if d.doc.get(key) is None else d.number(key)


def _search_path(d):
    """The saved search path (an older result has none: it was DE)."""
    v = d.doc.get("search_path")
    if v is None:
        return "differential evolution"
    if not isinstance(v, str):
        d.fail("search_path", f"expected a string, got {v!r}")
    return v


def _sigma_method(d):
    """How the saved sigmas were computed ("" in results saved before the key)."""
    return d.text("sigma_method") if "sigma_method" in d.doc else ""


def _model_error(d, k):
    """The saved model-error sigmas of a fit without albedo (None: none, or an older result)."""
    v = d.doc.get("model_error_sigma_a")
    if v is None:
        return None
    vals = [d.number("model_error_sigma_a", x) for x in d.listing("model_error_sigma_a")]
    if len(vals) != k:
        d.fail("model_error_sigma_a", f"expected {k} numbers (one per panel)")
    return np.array(vals, dtype=float)


def _restore_gnss(case, telemetry, d):
    problem = build_gnss_problem(case, telemetry)
    x, common = _common(d, problem)
    # the noise floor of the axis residual as the fit measured it (a bootstrap)
    problem.sigma_axis = math.radians(d.number("axis_expected_error_deg"))
    # older results have none: their test assumed independent axis errors
    if "axis_variance_factor" in d.doc:
        problem.axis_variance_factor = d.number("axis_variance_factor")
    return GnssResult(
        **common, axis_model_O=antenna_axis_orbital(common["q"], problem.axis_B),
        axis_fit=problem.zeta(x[None, :])[0], axis_noise_rad=float(problem.sigma_axis),
        axis_variance_factor=float(problem.axis_variance_factor),
        misclassified=d.number("misclassified_fraction"),
        sigma_method=_sigma_method(d))


def _parts(d):
    """The saved floor test of each data type of a method-S+G fit, as saved (a table)."""
    parts = d.get("parts")
    if not isinstance(parts, dict) or any(not isinstance(parts.get(k), dict) for k in ("currents", "gnss_axes")):
        d.fail("parts", "expected a table with the tests of the currents and of the GNSS axes")
    return parts


def _restore_joint(case, telemetry, d):
    problem = build_joint_problem(case, telemetry)
    # each data type's weight as the fit set it: the panels' noise, the axis estimator's error law
    noise = [d.number("noise_sigma_a", v) for v in d.listing("noise_sigma_a")]
    if len(noise) != len(case.panel_columns):
        d.fail("noise_sigma_a", f"expected {len(case.panel_columns)} numbers (one per panel)")
    problem.sigma_s = np.array(noise, dtype=float)
    problem.sigma_axis = math.radians(d.number("axis_expected_error_deg"))
    problem.axis_variance = d.number("axis_variance_factor")
    x, common = _common(d, problem)
    return JointResult(
        **common, model_raw=problem.solar.raw_currents(x[None, :])[0],
        model_grid=problem.solar.grid_currents(x[None, :])[0], axis_fit=problem.gnss.zeta(x[None, :])[0],
        axis_model_O=antenna_axis_orbital(common["q"], problem.gnss.axis_B), parts=_parts(d),
        search_path=_search_path(d), sigma_method=_sigma_method(d))


def _tumbler_value(d, name):
    """The saved value (SI) of one entry of the free tumbler's joint vector."""
    for prefix, key in (("imax_", "imax_a"), ("offset_", "offset_a")):
        if name.startswith(prefix):
            col = name[len(prefix):]
            panel = d.get("panels").get(col) if isinstance(d.get("panels"), dict) else None
            if not isinstance(panel, dict) or key not in panel:
                d.fail(f"panels.{col}.{key}", "missing")
            return d.number(f"panels.{col}.{key}", panel[key])
    nuisance = d.get("nuisance")
    if isinstance(nuisance, dict) and nuisance.get(name) is not None:
        return d.number(f"nuisance.{name}", nuisance[name])
    e = d.get("parameters").get(name) if isinstance(d.get("parameters"), dict) else None
    if not isinstance(e, dict) or "value" not in e:
        d.fail(f"parameters.{name}", "missing (or without its value)")
    return d.number(f"parameters.{name}.value", e["value"])


def _restore_tumbler(case, telemetry, d):
    session, problem = build_tumbler_problem(case, telemetry)
    names = d.listing("joint_free")
    if names != joint_names(problem):
        d.fail("joint_free", f"the saved joint parameters ({', '.join(map(str, names)) or 'none'}) are not those "
                             f"of the run's case ({', '.join(joint_names(problem))})")
    v = np.array([_tumbler_value(d, n) for n in names], dtype=float)
    if not np.all(np.isfinite(v)):
        d.fail("joint_free", "a saved estimate is not a finite number")
    sig = d.get("joint_sigma")
    if not isinstance(sig, dict):
        d.fail("joint_sigma", "expected a table of sigmas")
    if any(n not in sig for n in names):
        d.fail(f"joint_sigma.{next(n for n in names if n not in sig)}", "missing")
    # null: the writer's NaN (no sigma)
    sigma = [math.nan if sig[n] is None else d.number(f"joint_sigma.{n}", sig[n]) for n in names]
    stages = []
    for i, st in enumerate(d.listing("stages")):
        sd = _Doc(st, d.source, f"{d.where}.stages[{i}]")
        stages.append(StageReport(head_s=sd.number("head_s"), restart=sd.integer("restart"),
                                  generations=sd.integer("generations"), J=sd.number("J"), rms_a=sd.number("rms_a")))
    fit = arc_fit_at(problem, v, sigma, None, stages, d.number("wall_s"))
    fit.evaluations = d.integer("evaluations")
    res = tumbler_result(case, session, problem, fit, wall_s=d.number("wall_s"), cancelled=d.flag("cancelled"),
                         message=d.text("message"), history=_history(d))
    res.ambiguities = _ambiguities(d)
    return res


#: Method name -> ``restore(case, telemetry, doc)``; a method not listed keeps its saved numbers only.
RESTORERS = {"solar": _restore_solar, "gnss": _restore_gnss, "solar+gnss": _restore_joint,
             "tumbler": _restore_tumbler}


def restorable(case):
    """Whether a saved result of ``case``'s method can be shown again (:func:`restore_result`)."""
    return method_of(case).name in RESTORERS


def restore_result(case, telemetry, doc, source="result JSON", where="result"):
    """The result of a saved run, its model evaluated at the saved estimate.

    Parameters
    ----------
    case : workbench.io.case.Case
        The run's case (as it was run, before dead parameters were fixed).
    telemetry : object
        The telemetry the run fitted, as read for ``case``.
    doc : dict
        The run's result JSON (``to_json()``).
    source, where : str
        The file and the document's key in it, for messages.

    Returns
    -------
    SolarResult, GnssResult, JointResult or TumblerResult
        With the saved sigmas, correlation, J, chi-square, verdict, message
        and history; the motion and the model from the saved estimate.

    Raises
    ------
    InputError
        A missing or malformed entry (named by its key), or a method that
        cannot be restored (:func:`restorable`).
    """
    name = method_of(case).name
    if name not in RESTORERS:
        raise InputError(f"a saved result of method {name} cannot be shown again without a re-run", source,
                         f"key {where}")
    return RESTORERS[name](case, telemetry, _Doc(doc, source, where))
