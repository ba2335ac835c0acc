"""Plots of telemetry and fits (Bokeh), used by the report, app and notebooks.

Each function returns a Bokeh model built from library objects only
(:class:`~workbench.methods.solar.SolarResult`, telemetry, resampled series), so the
HTML report, the Panel app and the notebooks show the same figures.

The time-series figures stretch with their container (``stretch=True``,
``width`` then their minimum width), keep their legends outside the data
area and carry a hover tool that reads time (min) and value with its unit.
"""

from __future__ import annotations

import html
import math
from dataclasses import dataclass
from datetime import UTC
from pathlib import Path

import numpy as np
from bokeh.layouts import column, gridplot
from bokeh.models import (
    BasicTicker,
    ColumnDataSource,
    CustomJSTickFormatter,
    DataRange1d,
    Div,
    HoverTool,
    LinearAxis,
    Range1d,
    Title,
)
from bokeh.models.annotations import Legend
from bokeh.palettes import Category10_10
from bokeh.plotting import figure

from workbench import campaign
from workbench.core.errors import InputError
from workbench.core.forward import attitude_at
from workbench.core.frames import attitude_matrix, euler_from_quaternion, wrap_angle
from workbench.fit.ambiguity import HEADLINE, ambiguity_line
from workbench.fit.noise_floor import describe
from workbench.io.atomic import write_text_atomic
from workbench.io.case import PARAMETERS, TUMBLER_PARAMETERS
from workbench.methods.registry import GNSS, JOINT, TUMBLER, method_of_result

PANEL_COLORS = Category10_10
#: The tools of the time-series figures (each adds its own hover tool).
TOOLS = "pan,box_zoom,wheel_zoom,reset,save"
#: Widest a stretching figure grows (px): wider lines are hard to read.
MAX_WIDTH = 1800
#: Narrowest a stretching figure shrinks (px), whatever its ``width``.
MIN_WIDTH = 300
#: Colour of numbers that must not be read as a converged fit's.
GREY = "#8a8a8a"


def _minutes(t):
    return np.asarray(t, dtype=float) / 60.0


def _figure(width, height, stretch, **kw):
    """A figure that stretches with its container (``width`` its minimum) or has ``width``."""
    if stretch:
        return figure(sizing_mode="stretch_width", height=height, min_width=min(width, MIN_WIDTH),
                      max_width=MAX_WIDTH, **kw)
    return figure(width=width, height=height, **kw)


def _time_hover(f, value, unit, fmt="0.000", renderers="auto"):
    """Hover: the series, its time in min and its value with ``unit`` (no index, no screen position)."""
    suffix = f" {unit}" if unit else ""
    tip = [("", "$name"), ("time", "@x{0.0} min"), (value, f"@y{{{fmt}}}{suffix}")]
    f.add_tools(HoverTool(tooltips=tip, renderers=renderers))


def _legend_outside(f, place="right", orientation="vertical"):
    """Move the figure's legend from the data area to its side ``place``."""
    items = [it for lg in f.legend for it in lg.items]
    f.center = [c for c in f.center if not isinstance(c, Legend)]
    if items:
        f.add_layout(Legend(items=items, click_policy="hide", orientation=orientation,
                            label_text_font_size="8pt", location="center" if place in ("right", "left")
                            else "top_left"), place)


def _j_label(unit):
    """The J axis label for a method's ``J_unit`` (``""``: dimensionless)."""
    unit = unit.replace("^2", "²")
    return f"J, {unit}" if unit else "J (dimensionless)"


def currents_figures(t_raw, y_raw, columns, t_grid=None, y_smooth=None, t_model=None,
                     y_model=None, width=420, height=220, title_prefix="", stretch=True):
    """One figure per panel: raw samples, smoothed series and the model.

    Like the published Figs. 4 (raw and smoothed) and 5 (measured vs model).

    Parameters
    ----------
    t_raw : ndarray (m,)
        Sample times, s from the arc start.
    y_raw : ndarray (m, k)
    columns : list of str
    t_grid, y_smooth : ndarray, optional
        Smoothed series on the model grid.
    t_model, y_model : ndarray, optional
        Model currents.
    width, height : int
        Minimum width with ``stretch`` (else the width) and height, px.
    stretch : bool
        Stretch with the container.

    Returns
    -------
    list of bokeh figures
    """
    figs = []
    for j, name in enumerate(columns):
        f = _figure(width, height, stretch, title=f"{title_prefix}{name}", min_border_left=60,
                    x_axis_label="time from start, min", y_axis_label="current, A", tools=TOOLS)
        if y_smooth is not None:
            f.line(_minutes(t_grid), y_smooth[:, j], color="#999999", line_width=2,
                   legend_label="smoothed", name="smoothed")
        if y_model is not None:
            f.line(_minutes(t_model), y_model[:, j], color=PANEL_COLORS[j % 10], line_width=2,
                   legend_label="model", name="model")
        # dark dots with a light rim: seen on the light and on the dark theme's background
        f.scatter(_minutes(t_raw), y_raw[:, j], size=5, fill_color="black", line_color="white",
                  line_width=0.6, alpha=0.8, legend_label="measured", name="measured")
        _time_hover(f, "current", "A")
        _legend_outside(f, "below", "horizontal")
        figs.append(f)
    return figs


def residual_figure(t_raw, residuals, columns, width=860, height=240, stretch=True):
    """Residuals (measured - model) at the samples, all panels."""
    f = _figure(width, height, stretch, title="residuals, measured - model",
                x_axis_label="time from start, min", y_axis_label="residual current, A", tools=TOOLS)
    for j, name in enumerate(columns):
        f.scatter(_minutes(t_raw), residuals[:, j], size=4, color=PANEL_COLORS[j % 10],
                  legend_label=name, name=name)
    _time_hover(f, "residual", "A", "0.0000")
    _legend_outside(f)
    return f


#: The convergence plot's title and x axis: per DE generation, or (the free tumbler) per continuation stage.
CONVERGENCE_TITLES = {False: ("convergence: best J per generation", "generation"),
                      True: ("convergence: J at the end of each continuation stage", "stage")}


#: What a free-tumbler plot of a channel without data says (UGUISU's +Y panel is dead).
NOT_FITTED = "dead channel: not fitted"
#: The free tumbler's attitude frame, in words (``docs/design.md``, section 7).
SUN_FRAME_NOTE = ("body relative to the Sun frame: the Sun on +Y, fixed in inertial space over the arc; "
                  "the rotation about the Sun line is not observable and is fixed at psi = 0")


def tumbler_currents(result):
    """A free-tumbler fit's arc as its plots show it: ``(t, y, model, no_data)``.

    ``t`` (m,) s from the arc start; ``y`` (m, k) the samples as read, A
    (NaN where missing: a dead channel is NaN throughout); ``model`` the
    fitted currents at the samples, NaN for a channel without data (its
    scale is not fitted, so the model there would only be its zero offset);
    ``no_data`` (k,) those channels.
    """
    f = result.fit
    y = np.asarray(f.y, dtype=float)
    no_data = ~np.isfinite(y).any(axis=0)
    return np.asarray(f.t, dtype=float), y, np.where(no_data, np.nan, np.asarray(f.model, float)), no_data


def tumbler_figures(result, width=420, height=220, stretch=True):
    """Measured vs model currents per panel and the residuals of a free-tumbler result.

    A channel without data (:func:`tumbler_currents`) says
    :data:`NOT_FITTED` in its title and in the residual legend, and draws
    neither a model nor residuals.

    Returns
    -------
    (list of figures, residual figure)
    """
    t, y, model, no_data = tumbler_currents(result)
    cols = list(result.fit.columns)
    figs = currents_figures(t, y, cols, t_model=t, y_model=model, width=width, height=height, stretch=stretch)
    labels = []
    for f, c, missing in zip(figs, cols, no_data, strict=True):
        if missing:
            f.title.text += f" ({NOT_FITTED})"
        labels.append(f"{c} ({NOT_FITTED})" if missing else c)
    return figs, residual_figure(t, y - model, labels, stretch=stretch)


def panel_scales_html(panels):
    """The free tumbler's per-panel scale factors and offsets (``to_json()["panels"]``)."""
    def ma(v):
        return "" if v is None or not math.isfinite(v) else f"{1e3 * v:.1f}"
    rows = "".join(
        f"<tr><td>{html.escape(c)}</td><td style='text-align:right'>{ma(p.get('imax_a'))}</td>"
        f"<td style='text-align:right'>{ma(p.get('sigma_imax_a'))}</td>"
        f"<td style='text-align:right'>{ma(p.get('offset_a'))}</td><td>{'dead' if p.get('dead') else ''}</td></tr>"
        for c, p in panels.items())
    return ("<p style='margin-top:0'>Per-panel peak currents (scale factors, solved with each candidate) "
            "and zero offsets, mA:</p><table style='border-collapse:collapse' border='1' cellpadding='4'>"
            f"<tr><th>panel</th><th>imax</th><th>1-sigma</th><th>offset</th><th></th></tr>{rows}</table>")


def convergence_figure(history=None, width=860, height=260, source=None, J_unit="A^2", stretch=True,
                       per_stage=False):
    """Best J per generation on a log scale (like the published Fig. 6).

    ``J_unit`` labels the axis (the method's ``Method.J_unit``; ``""`` for
    a dimensionless J). ``per_stage``: one point per continuation stage
    (the free tumbler's history).
    """
    if source is None:
        g = [h[0] for h in history or []]
        j = [h[1] for h in history or []]
        source = ColumnDataSource({"generation": g, "J": j})
    title, x_label = CONVERGENCE_TITLES[bool(per_stage)]
    f = _figure(width, height, stretch, y_axis_type="log", title=title,
                x_axis_label=x_label, y_axis_label=_j_label(J_unit), tools=TOOLS)
    f.line("generation", "J", source=source, line_width=2)
    unit = J_unit.replace("^2", "²")
    f.add_tools(HoverTool(tooltips=[(x_label, "@generation"),
                                    ("best J", "@J{%0.5g}" + (f" {unit}" if unit else ""))],
                          formatters={"@J": "printf"}, mode="vline"))
    return f


def attitude_figures(t, q, omega_B, width=860, height=240, stretch=True):
    """Euler angles (deg) and body rates (deg/s) along the arc."""
    psi, alpha, phi = (np.degrees(a) for a in euler_from_quaternion(q))
    tm = _minutes(t)
    fa = _figure(width, height, stretch, title="attitude: psi, alpha, phi",
                 x_axis_label="time from start, min", y_axis_label="angle, deg", tools=TOOLS)
    for a, name, c in ((psi, "psi", PANEL_COLORS[0]), (alpha, "alpha", PANEL_COLORS[1]),
                       (phi, "phi", PANEL_COLORS[2])):
        fa.scatter(tm, a, size=3, color=c, legend_label=name, name=name)
    _time_hover(fa, "angle", "deg", "0.0")
    fw = _figure(width, height, stretch, title="body rates", x_axis_label="time from start, min",
                 y_axis_label="rate, deg/s", x_range=fa.x_range, tools=TOOLS)
    for i, name in enumerate(("wx", "wy", "wz")):
        fw.line(tm, np.degrees(omega_B[:, i]), color=PANEL_COLORS[i], line_width=2, legend_label=name,
                name=name)
    _time_hover(fw, "rate", "deg/s", "0.0000")
    for f in (fa, fw):
        _legend_outside(f)
    return fa, fw


# --------------------------------------------------------------------------
# the result in numbers: one parameter table, the status and the fit quality


def wrap_deg(d):
    """An angle difference in deg wrapped to (-180, 180] (docs/design.md, per-angle errors)."""
    return math.degrees(float(wrap_angle(math.radians(float(d))))) + 0.0      # + 0.0: no "-0.000"


@dataclass(frozen=True)
class ParameterRow:
    """One parameter of a result in the case file's units.

    ``sigma`` is None for a fixed parameter (NaN where the fit has none);
    ``truth``, ``error`` (estimate - truth, angles wrapped to (-180, 180]
    deg) and ``ratio`` (error / sigma) are None without a ``[truth]``.
    """

    name: str
    estimate: float
    sigma: float | None
    truth: float | None
    error: float | None
    ratio: float | None
    unit: str
    meaning: str

    @property
    def is_angle(self):
        return self.unit == "deg"


def parameter_table(result):
    """The :class:`ParameterRow` of each parameter of ``result``'s case, in its order."""
    specs = TUMBLER_PARAMETERS if method_of_result(result) is TUMBLER else {}
    truth = result.case.truth or {}
    rows = []
    for n, p in result.case.parameters.items():
        spec = specs.get(n, PARAMETERS[n])
        f = spec.to_si
        v = result.values[n] / f
        s = None if p.fixed else result.sigma.get(n, math.nan) / f
        t = truth[n] / f if n in truth else None
        e = r = None
        if t is not None:
            e = wrap_deg(v - t) if spec.unit == "deg" else v - t
            r = e / s if s is not None and math.isfinite(s) and s > 0 else None
        rows.append(ParameterRow(n, v, s, t, e, r, spec.unit, spec.meaning or PARAMETERS[n].meaning))
    return rows


def parameter_rows(result):
    """Rows (name, value, sigma, unit) in the case file's units."""
    return [(r.name, r.estimate, r.sigma, r.unit) for r in parameter_table(result)]


def result_status(result):
    """``(key, words)``: ``"stopped"``, ``"not-at-floor"`` or ``"finished"`` and how the app says it."""
    if result.cancelled:
        return "stopped", "stopped by the user"
    if not result.floor_reached:
        return "not-at-floor", "did not reach the noise floor"
    return "finished", "finished"


#: The 1-sigma column's heading by status: never confident-looking sigmas without a warning.
SIGMA_HEADING = {"stopped": "1-sigma (stopped run: not a converged fit)",
                 "not-at-floor": "1-sigma (noise floor not reached: not to be trusted)",
                 "finished": "1-sigma"}


def format_number(v, angle):
    """One format per kind of number: fixed decimals for angles, 4 significant digits otherwise
    (blank for none, ``n/a`` when not finite)."""
    if v is None:
        return ""
    if not math.isfinite(v):
        return "n/a"
    return f"{v:.3f}" if angle else f"{v:.4g}"


def format_ratio(v):
    """A ratio in sigmas (error / sigma), signed, two decimals (blank for none)."""
    return "" if v is None or not math.isfinite(v) else f"{v:+.2f}"


def parameter_table_html(result):
    """The one results table: estimate, 1-sigma, truth, error, error/sigma, unit.

    Truth, error and error/sigma appear when the case has a ``[truth]``.
    Each row's tooltip (``title``) is the parameter's meaning. For a stopped
    run or one off the noise floor the 1-sigma heading says so and the
    sigma and error/sigma columns are grey.
    """
    rows = parameter_table(result)
    key, _ = result_status(result)
    with_truth = bool(result.case.truth)
    weak = key != "finished"
    grey = f";color:{GREY};background:#f2f2f2" if weak else ""
    num = "style='text-align:right;font-variant-numeric:tabular-nums{}'"
    head = ["parameter", "estimate", SIGMA_HEADING[key]]
    if with_truth:
        head += ["truth", "error (estimate - truth)", "error / sigma"]
    head.append("unit")
    th = "".join(f"<th style='color:{GREY}'>{html.escape(h)}</th>" if weak and h == SIGMA_HEADING[key]
                 else f"<th>{html.escape(h)}</th>" for h in head)
    body = []
    for r in rows:
        a = r.is_angle
        sig = "fixed" if r.sigma is None else format_number(r.sigma, a)
        cells = [f"<td>{html.escape(r.name)}</td>", f"<td {num.format('')}>{format_number(r.estimate, a)}</td>",
                 f"<td {num.format(grey)}>{sig}</td>"]
        if with_truth:
            ratio = format_ratio(r.ratio)
            cells += [f"<td {num.format('')}>{format_number(r.truth, a)}</td>",
                      f"<td {num.format('')}>{format_number(r.error, a)}</td>",
                      f"<td {num.format(grey)}>{ratio}</td>"]
        cells.append(f"<td>{html.escape(r.unit)}</td>")
        body.append(f"<tr title='{html.escape(r.meaning, quote=True)}' style='cursor:help'>{''.join(cells)}</tr>")
    return ("<table class='wb-results' style='border-collapse:collapse' border='1' cellpadding='4'>"
            f"<tr>{th}</tr>{''.join(body)}</table>")


def status_warning_html(result):
    """A warning paragraph for a stopped run or one off the noise floor ("" when finished)."""
    key, _ = result_status(result)
    if key == "finished":
        return ""
    text = ("Stopped by the user: the estimate is the best so far, not a converged fit; its 1-sigma "
            "values say nothing about its error." if key == "stopped" else
            "The fit did not reach the noise floor: the model does not explain the data down to their "
            "noise (a local minimum or a model error); the 1-sigma values are not to be trusted.")
    return (f"<p class='wb-warning' style='color:#8a5300;background:#fff4d6;padding:6px;"
            f"border-left:4px solid #e0a000'><b>&#9888; {html.escape(text)}</b></p>")


def quality_html(result):
    """The fit-quality line: the noise-floor verdict and J with its unit (method G: its own)."""
    m = method_of_result(result)
    status = "reached" if result.floor_reached else "NOT reached"
    if m is GNSS:
        return _gnss_quality_html(result, status)
    if m is JOINT:
        c, g = result.parts["currents"], result.parts["gnss_axes"]
        return (f"<p>J = {result.J:.5g} (chi-square, each data type over its own noise) over {result.n_points} "
                f"residual components; currents: reduced chi-square {c['chi2_reduced']:.3f}, p = "
                f"{c['noise_floor_p']:.2g}; GNSS axes: reduced chi-square {g['chi2_reduced']:.3f}, p = "
                f"{g['noise_floor_p']:.2g}; both{_test_words(result)}: noise floor {status}.</p>")
    unit = m.J_unit.replace("^2", "<sup>2</sup>")
    return (f"<p>J = {result.J:.5g} {unit} over {result.n_points} samples; "
            f"sigma_fit = {result.sigma_fit:.4g} A ({100 * result.sigma_rel:.2f} % of Imax); "
            f"reduced chi-square {result.chi2:.3f}{_test_words(result)}: noise floor {status}.</p>")


def summary_html(result):
    """An HTML table of the parameters and the fit quality (with the status warning
    and the solutions that fit as well)."""
    psi, alpha, phi = (math.degrees(a) for a in result.euler)
    wn = math.degrees(float(np.linalg.norm(result.omega_B[0])))
    return (
        status_warning_html(result) + parameter_table_html(result) +
        f"<p>Euler angles at t0: psi {psi:.3f} deg, alpha {alpha:.3f} deg, phi {phi:.3f} deg; "
        f"|w| {wn:.4f} deg/s</p>" + quality_html(result) + ambiguity_html(result) +
        f"<p>{result.generations} generations, {result.evaluations} evaluations, "
        f"{result.wall_s:.1f} s.</p>")


def ambiguity_html(result):
    """The solutions the data cannot tell apart from the fit ("" when none): a line
    "Another solution fits as well: ..." and a short table of the partners
    (``ambiguities`` of the result JSON, ``docs/formats.md``)."""
    report = result.ambiguities
    line = ambiguity_line(report)
    if not line:
        return ""
    th = "".join(f"<th style='text-align:left;padding-right:10px'>{h}</th>" for h in (
        "partner", "&Delta;&chi;<sup>2</sup>", "attitude away (deg)", "|w| (deg/s)",
        "rate differences (deg/s)", "kept direction, largest angle (deg)"))
    rows = []
    for p in report["partners"]:
        d, a = p["differ"], p["agree"]
        kept = "; ".join(f"{html.escape(k[:-len('_max_angle_deg')])} {v:.2g}" for k, v in a.items()
                         if k.endswith("_max_angle_deg"))
        cells = (html.escape(p["source"]), f"{p['delta_chi2']:.3g}", f"{d['attitude_deg']:.1f}",
                 f"{a['omega_norm_deg_s'][1]:.4f} (best {a['omega_norm_deg_s'][0]:.4f})",
                 ", ".join(f"{v:+.4f}" for v in d["rate_difference_deg_s"]), kept)
        rows.append("<tr>" + "".join(f"<td style='padding-right:10px'>{c}</td>" for c in cells) + "</tr>")
    return (f"<div class='wb-ambiguities'><p><b>{HEADLINE}:</b> "
            f"{html.escape(report['test'])} (below {report['threshold_delta_chi2']:.2f}).</p>"
            f"<table style='border-collapse:collapse;font-size:12px'><tr>{th}</tr>{''.join(rows)}</table></div>")


def _gnss_quality_html(result, status):
    doc = result.to_json()
    return (f"<p>J = {result.J:.5g} ({html.escape(doc['J_unit'])}); axis residual "
            f"{doc['axis_residual_rms_deg']:.2f} deg RMS against the {html.escape(doc['axis_estimator'])} "
            f"estimates (their expected error on this geometry: "
            f"{math.degrees(float(result.axis_noise_rad)):.2f} deg); "
            f"{100 * doc['misclassified_fraction']:.2f} % of satellite-epochs misclassified; "
            f"reduced chi-square {result.chi2:.3f}{_test_words(result)}: estimator error level {status}.</p>")


def _test_words(result):
    """``", p = 0.42 at 394 dof"`` of the noise-floor test ("" when the result has none)."""
    test = describe(result.floor_p, result.floor_dof, result.floor_noise_dof)
    return f", {test}" if test else ""


def result_header_html(result, started_utc=None):
    """The head of a result: case, method, start (UTC), status, fit quality and its message.

    ``started_utc``: a timezone-aware datetime of the run's start, or None
    (not shown).
    """
    m = method_of_result(result)
    key, words = result_status(result)
    color = {"finished": "#1b7a1b", "stopped": "#a15c00", "not-at-floor": "#a15c00"}[key]
    rows = [("case", html.escape(result.case.name)), ("method", f"{m.letter} · {html.escape(m.label)}")]
    if started_utc is not None:
        rows.append(("started (UTC)", started_utc.astimezone(UTC).strftime("%Y-%m-%d %H:%M:%S")))
    rows.append(("status", f"<b style='color:{color}'>{html.escape(words)}</b>"
                 f" after {result.generations} generations, {result.wall_s:.1f} s"))
    rows.append(("fit quality", _quality_words(result)))
    cells = "".join(f"<tr><th style='text-align:left;padding-right:12px'>{k}</th><td>{v}</td></tr>"
                    for k, v in rows)
    return (f"<div class='wb-result-header'><table style='border-collapse:collapse'>{cells}</table>"
            f"<p style='margin:4px 0'>{html.escape(result.message)}</p></div>")


def _quality_words(result):
    """One line of fit quality: noise-floor verdict, J with the method's unit (method G: axis residual)."""
    m = method_of_result(result)
    verdict = ("at the noise floor" if result.floor_reached else "above the noise floor")
    if m is GNSS:
        doc = result.to_json()
        return (f"axis residual {doc['axis_residual_rms_deg']:.2f} deg RMS (expected "
                f"{math.degrees(float(result.axis_noise_rad)):.2f} deg): "
                f"{'at' if result.floor_reached else 'above'} the estimators' error level "
                f"(reduced chi-square {result.chi2:.3f}{_test_words(result)}); "
                f"J = {result.J:.5g} ({html.escape(doc['J_unit'])})")
    unit = m.J_unit.replace("^2", "<sup>2</sup>")
    return (f"{verdict} (reduced chi-square {result.chi2:.3f}{_test_words(result)}); J = {result.J:.5g} {unit} "
            f"over {result.n_points} samples")


def result_layout(result, started_utc=None):
    """Everything about a result in one Bokeh layout (it stretches with the page)."""
    m = method_of_result(result)
    conv = convergence_figure(result.history, J_unit=m.J_unit, per_stage=m is TUMBLER)
    fa, fw = attitude_figures(result.t, result.q, result.omega_B)
    head = Div(text=f"<h1>Attitude reconstruction ({html.escape(m.label)}): {html.escape(result.case.name)}</h1>"
                    + result_header_html(result, started_utc), sizing_mode="stretch_width")
    table = Div(text=summary_html(result), sizing_mode="stretch_width")
    if m is TUMBLER:
        figs, res = tumbler_figures(result)
        panels = Div(text=panel_scales_html(result.to_json()["panels"]), sizing_mode="stretch_width")
        frame = Div(text=f"<h2>Attitude history</h2><p>{html.escape(SUN_FRAME_NOTE)}.</p>",
                    sizing_mode="stretch_width")
        return column(head, table, panels, gridplot(figs, ncols=2, sizing_mode="stretch_width"), res, conv,
                      frame, fa, fw, sizing_mode="stretch_width")
    pr = result.problem
    if m is GNSS:
        sky, (fc, fn) = gnss_data_figures(pr, result=result)
        return column(head, table, fc, fn, gridplot(sky, ncols=4), conv, fa, fw, sizing_mode="stretch_width")
    if m is JOINT:
        # both data types' views: the currents and their residuals, the antenna axis and its sky plots
        s = pr.solar
        figs = currents_figures(s.samples.t, s.y_raw, result.case.panel_columns, t_grid=s.arc.t, y_smooth=s.y,
                                t_model=result.t, y_model=result.model_grid)
        sky, (fc, fn) = gnss_data_figures(pr.gnss, result=result)
        return column(head, table, gridplot(figs, ncols=2, sizing_mode="stretch_width"),
                      residual_figure(s.samples.t, s.y_raw - result.model_raw, result.case.panel_columns),
                      fc, fn, gridplot(sky, ncols=4), conv, fa, fw, sizing_mode="stretch_width")
    tel_t = pr.samples.t
    figs = currents_figures(tel_t, pr.y_raw, result.case.panel_columns, t_grid=pr.arc.t, y_smooth=pr.y,
                            t_model=result.t, y_model=result.model_grid)
    res = pr.y_raw - result.model_raw
    return column(
        head, table,
        gridplot(figs, ncols=2, sizing_mode="stretch_width"),
        residual_figure(tel_t, res, result.case.panel_columns),
        conv, fa, fw, sizing_mode="stretch_width",
    )


def write_report(result, path):
    """A self-contained interactive HTML report (opens offline)."""
    from bokeh.embed import file_html
    from bokeh.resources import INLINE

    doc = file_html(result_layout(result), INLINE, title=f"Reconstruction {result.case.name}")
    write_text_atomic(path, doc)


def live_fit_data(t_model, y_model):
    """Columns of :func:`live_fit_figure`'s source for model currents ``y_model`` (n, k)."""
    y_model = np.asarray(y_model, dtype=float)
    data = {"t_min": _minutes(t_model)}
    for j in range(y_model.shape[1]):
        data[f"m{j}"] = y_model[:, j]
    return data


def live_fit_figure(t_raw, y_raw, columns, t_model, y_model, imax_a=None, width=520, height=330):
    """All panels in one figure: measured samples (dots) and model currents (lines).

    For a display that updates during a fit: the model currents live in one
    ColumnDataSource; assign ``source.data = live_fit_data(t_model, y_new)``.
    The axis ranges are fixed (the arc, 0 .. 1.1 Imax) because auto ranges
    re-lay out the figure on every update, which is slow in a browser.

    Returns
    -------
    figure, ColumnDataSource
    """
    from bokeh.models import Range1d
    imax = float(np.max(imax_a)) if imax_a is not None else float(np.nanmax(y_raw))
    t_end = float(max(np.max(t_model), np.max(t_raw))) / 60.0
    source = ColumnDataSource(live_fit_data(t_model, y_model))
    f = figure(width=width, height=height, title="model (current best, lines) vs measured (dots)",
               x_axis_label="time from start, min", y_axis_label="current, A",
               x_range=Range1d(0.0, t_end), y_range=Range1d(-0.05 * imax, 1.1 * imax),
               tools="pan,box_zoom,wheel_zoom,reset,save")
    for j, name in enumerate(columns):
        c = PANEL_COLORS[j % 10]
        f.line("t_min", f"m{j}", source=source, color=c, line_width=2, legend_label=name)
        f.scatter(_minutes(t_raw), y_raw[:, j], size=4, color=c, alpha=0.8, legend_label=name)
    _legend_outside(f, "below", "horizontal")
    return f, source


def population_figure(populations, labels, x_range=None, y_range=None, truth=None, background=None,
                      width=460, height=420, title="DE population", truth_label="truth"):
    """A DE population over two coordinates, with a generation slider.

    Every frame is embedded in the page and the slider swaps them in the
    browser (a ``CustomJS`` callback), so it also works in a static HTML
    export of a notebook, without a kernel.

    Parameters
    ----------
    populations : dict
        generation (int) -> ndarray (N, 2), the two coordinates of each
        member in display units.
    labels : (str, str)
        Axis labels.
    x_range, y_range : (float, float), optional
        Fixed axis ranges (e.g. the search box).
    truth : (float, float), optional
        Drawn as a star, with the legend entry ``truth_label``.
    background : (x, y, Z), optional
        A function on a grid (``Z[j, i]`` at ``x[i], y[j]``), drawn as a
        grey image below the population (toy problems).

    Returns
    -------
    bokeh layout (figure above slider)
    """
    from bokeh.layouts import column as _column
    from bokeh.models import CustomJS, Slider
    gens = sorted(int(g) for g in populations)
    if not gens:
        raise ValueError("no populations to show")
    frames = [{"x": np.asarray(populations[g])[:, 0].tolist(),
               "y": np.asarray(populations[g])[:, 1].tolist()} for g in gens]
    kw = {}
    if x_range is not None:
        kw["x_range"] = tuple(x_range)
    if y_range is not None:
        kw["y_range"] = tuple(y_range)
    f = figure(width=width, height=height, title=f"{title}, generation {gens[0]}",
               x_axis_label=labels[0], y_axis_label=labels[1],
               tools="pan,box_zoom,wheel_zoom,reset,save", **kw)
    if background is not None:
        bx, by, Z = (np.asarray(a, dtype=float) for a in background)
        f.image([Z], x=bx[0], y=by[0], dw=bx[-1] - bx[0], dh=by[-1] - by[0], palette="Greys256",
                alpha=0.6)
    source = ColumnDataSource(dict(frames[0]))
    f.scatter("x", "y", source=source, size=6, color="red", alpha=0.8, legend_label="members")
    if truth is not None:
        f.scatter([truth[0]], [truth[1]], marker="star", size=18, color="gold", line_color="black",
                  legend_label=truth_label)
    f.legend.location = "top_left"
    slider = Slider(start=0, end=max(len(gens) - 1, 1), value=0, step=1, width=width,
                    title="frame (generation in the title)", disabled=len(gens) < 2)
    slider.js_on_change("value", CustomJS(args=dict(src=source, frames=frames, gens=gens, fig=f,
                                                    title=title), code="""
        const k = cb_obj.value;
        src.data = {x: frames[k].x, y: frames[k].y};
        fig.title.text = title + ", generation " + gens[k];
    """))
    return _column(f, slider)


def correlation_figure(names, correlation, width=520, height=460, title="correlation of the estimates"):
    """The correlation matrix of the estimates as a coloured grid (hover shows r).

    Parameters
    ----------
    names : list of str
        Parameter names, in the order of the matrix.
    correlation : ndarray (n, n)
        E.g. ``Result.correlation``.
    """
    from bokeh.models import ColorBar, LinearColorMapper
    from bokeh.palettes import RdBu11
    c = np.asarray(correlation, dtype=float)
    names = list(names)
    if c.shape != (len(names), len(names)):
        raise ValueError(f"correlation has shape {c.shape}, expected {(len(names), len(names))}")
    rows, cols = np.meshgrid(np.arange(len(names)), np.arange(len(names)), indexing="ij")
    source = ColumnDataSource({"row": [names[i] for i in rows.ravel()],
                               "column": [names[j] for j in cols.ravel()],
                               "r": c.ravel(), "label": [f"{v:.2f}" for v in c.ravel()]})
    mapper = LinearColorMapper(palette=tuple(reversed(RdBu11)), low=-1.0, high=1.0)
    f = figure(width=width, height=height, title=title, x_range=names, y_range=list(reversed(names)),
               tools="hover,save", tooltips=[("", "@row / @column"), ("r", "@r{0.000}")],
               toolbar_location="right")
    f.rect("column", "row", width=1, height=1, source=source, line_color="white",
           fill_color={"field": "r", "transform": mapper})
    f.text("column", "row", text="label", source=source, text_align="center", text_baseline="middle",
           text_font_size="8pt")
    f.add_layout(ColorBar(color_mapper=mapper, width=10), "right")
    f.xaxis.major_label_orientation = 0.8
    f.grid.visible = False
    return f


# --------------------------------------------------------------------------
# method G: GNSS visibility


def antenna_sky(g_O, axis_O, ref_O=None):
    """Lines of sight in an antenna frame: off-axis angle and azimuth (deg).

    Parameters
    ----------
    g_O : ndarray (m, 3)
        Unit lines of sight, orbital frame.
    axis_O : ndarray (3,)
        Antenna axis, orbital frame (the centre of the sky plot).
    ref_O : ndarray (3,), optional
        A direction that defines azimuth 0 (projected on the antenna's
        horizon); default the orbit normal Z_o (or X_o when the axis is
        along it). With a fitted attitude pass a body axis turned into O.

    Returns
    -------
    theta_deg, azimuth_deg : ndarray (m,)
    """
    a = np.asarray(axis_O, dtype=float)
    a = a / np.linalg.norm(a)
    ref = np.array([0.0, 0.0, 1.0]) if ref_O is None else np.asarray(ref_O, dtype=float)
    e1 = ref - (ref @ a) * a
    if np.linalg.norm(e1) < 1e-6:
        e1 = np.array([1.0, 0.0, 0.0]) - a[0] * a
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(a, e1)
    g = np.asarray(g_O, dtype=float)
    theta = np.degrees(np.arccos(np.clip(g @ a, -1.0, 1.0)))
    az = np.degrees(np.arctan2(g @ e2, g @ e1)) % 360.0
    return theta, az


#: The sky plots' elevation rings: elevation above the antenna's horizon (deg) = 90 - off-axis angle.
ELEVATION_RINGS_DEG = (60.0, 30.0, 0.0)


def sky_figure(g_O, tracked, usable, axis_O, half_angle_deg, ref_O=None, ids=None, title="",
               width=300, height=300):
    """Sky plot of the lines of sight around the antenna axis at one epoch.

    Radius = angle from the antenna axis (0 at the centre, 180 deg at the
    rim), azimuth about it; tracked satellites green, untracked grey,
    Earth-hidden ones red crosses. The grey rings are the elevations of
    :data:`ELEVATION_RINGS_DEG` above the antenna's horizon (labelled; 0 deg
    is the horizon, 90 deg off the axis); the dashed blue circle is the
    cone edge; the legend is below the plot.
    """
    theta, az = antenna_sky(g_O, axis_O, ref_O)
    x = theta * np.sin(np.radians(az))
    y = theta * np.cos(np.radians(az))
    # a square data frame of its own size (match_aspect would need a laid-out frame first, and a
    # figure first laid out at zero width, as in a flex box, then draws nothing)
    side = min(width, height) - 20
    f = figure(frame_width=side, frame_height=side, title=title,
               x_range=(-185, 185), y_range=(-185, 185), tools="pan,wheel_zoom,reset,save")
    ring = np.linspace(0, 2 * np.pi, 181)
    f.line(half_angle_deg * np.sin(ring), half_angle_deg * np.cos(ring), line_dash="dashed", color="#1f5f99",
           name="cone edge")
    f.line(180.0 * np.sin(ring), 180.0 * np.cos(ring), color="#999999", name="rim (180 deg off axis)")
    label = np.radians(20.0)
    for el in ELEVATION_RINGS_DEG:
        r = 90.0 - el
        f.line(r * np.sin(ring), r * np.cos(ring), color="#999999", alpha=0.8,
               line_dash="dotted" if el else "solid", name=f"elevation {el:.0f} deg")
        f.text([r * np.sin(label)], [r * np.cos(label)], text=[f"{el:.0f}°" + (" horizon" if el == 0 else "")],
               text_font_size="7pt", text_color="#666666", text_baseline="bottom",
               name=f"elevation {el:.0f} deg label")
    ids = list(ids) if ids is not None else [""] * len(theta)
    tracked = np.asarray(tracked, bool)
    usable = np.asarray(usable, bool)
    points: list = []
    for sel, color, marker, name in ((tracked, "#2ca02c", "circle", "tracked"),
                                     (~tracked & usable, "#7f7f7f", "circle", "not tracked"),
                                     (~usable, "#d62728", "x", "behind the Earth")):
        src = ColumnDataSource({"x": x[sel], "y": y[sel], "theta": theta[sel], "elev": 90.0 - theta[sel],
                                "id": [i for i, s in zip(ids, sel, strict=True) if s]})
        points.append(f.scatter("x", "y", source=src, size=7, color=color, marker=marker, legend_label=name,
                                name=name))
    f.add_tools(HoverTool(renderers=points, tooltips=[("", "$name"), ("id", "@id"),
                                                      ("off axis", "@theta{0.0} deg"),
                                                      ("elevation", "@elev{0.0} deg")]))
    f.axis.visible = False
    f.grid.visible = False
    _legend_outside(f, "below", "horizontal")
    for lg in f.legend:
        lg.label_text_font_size = "7pt"
        lg.glyph_width = 12
        lg.spacing = 2
        lg.padding = 2
    return f


def gnss_data_figures(problem, n_sky=4, width=860, height=240, result=None, stretch=True):
    """Sky plots at a few epochs and the axis series of a method-G problem.

    Without ``result`` the sky plots are centred on the per-epoch axis
    estimates; with it, on the fitted antenna axis (azimuth 0 along the
    fitted body X axis), and the axis figures show the fit against the
    estimates.
    """
    pr = problem
    m = len(pr.t_obs)
    picks = np.unique(np.linspace(0, m - 1, n_sky).round().astype(int))
    sky = []
    for k in picks:
        if result is not None:
            axis = result.axis_fit[k]
            qk = attitude_at(pr.arc, result.q[None], result.omega_B[None], pr.t_obs[k:k + 1])[0, 0]
            ref = attitude_matrix(qk).T @ np.array([1.0, 0.0, 0.0])
            what = "fitted axis"
        else:
            axis = pr.eta[k] if pr.valid[k] else np.array([1.0, 0.0, 0.0])
            ref = None
            what = f"{pr.estimator} estimate"
        sky.append(sky_figure(pr.g_O[k], pr.tracked[k], pr.usable[k], axis,
                              pr.case.antenna_half_angle_deg, ref_O=ref, ids=pr.ids,
                              title=f"t = {pr.t_obs[k]:.0f} s, around the {what}",
                              width=280, height=280))
    return sky, axis_figures(pr.t_obs, pr.eta, pr.valid, pr.tracked.sum(axis=1),
                             None if result is None else result.axis_fit,
                             estimator=pr.estimator, width=width, height=height, stretch=stretch)


def axis_figures(t, eta, valid, n_tracked, zeta=None, estimator="", width=860, height=240, stretch=True):
    """Antenna axis in the orbital frame over time: estimates (dots) and fit (lines).

    Returns the component figure and one of the tracked count (left axis)
    and, with a fit, the angle between the estimate and the fitted axis
    (deg, its own axis on the right).
    """
    tm = _minutes(t)
    fc = _figure(width, height, stretch, title=f"antenna axis in the orbital frame: {estimator} "
                 "estimates (dots)" + (" and fit (lines)" if zeta is not None else ""),
                 x_axis_label="time from start, min", y_axis_label="axis component (unit vector)",
                 y_range=(-1.1, 1.1), tools=TOOLS)
    for i, name in enumerate(("x (zenith)", "y (along track)", "z (orbit normal)")):
        e = np.where(valid, eta[:, i], np.nan)
        fc.scatter(tm, e, size=4, color=PANEL_COLORS[i], legend_label=name, name=f"{name} estimate")
        if zeta is not None:
            fc.line(tm, zeta[:, i], color=PANEL_COLORS[i], line_width=2, legend_label=name, name=f"{name} fit")
    _time_hover(fc, "component", "")
    _legend_outside(fc)
    n_tracked = np.asarray(n_tracked, dtype=float)
    top = float(np.nanmax(n_tracked)) if n_tracked.size else 1.0
    fn = _figure(width, height, stretch, x_range=fc.x_range, x_axis_label="time from start, min",
                 y_axis_label="satellites tracked", y_range=Range1d(start=0.0, end=top + 1.0),
                 title="satellites tracked" + (" (left axis) · angle between estimate and fit "
                                               "(right axis, deg)" if zeta is not None else ""),
                 tools=TOOLS)
    count = fn.step(tm, n_tracked, color="#2ca02c", line_width=2, legend_label="tracked", mode="center",
                    name="satellites tracked")
    fn.add_tools(HoverTool(renderers=[count], tooltips=[("time", "@x{0.0} min"), ("tracked", "@y{0}")]))
    if zeta is not None:
        ang = np.degrees(np.arccos(np.clip(np.sum(zeta * np.nan_to_num(eta), axis=1), -1, 1)))
        ang = np.where(valid, ang, np.nan)
        hi = float(np.nanmax(ang)) if np.isfinite(ang).any() else 1.0
        fn.extra_y_ranges = {"angle": Range1d(start=0.0, end=1.1 * hi if hi > 0 else 1.0)}
        fn.add_layout(LinearAxis(y_range_name="angle", axis_label="angle, deg"), "right")
        dots = fn.scatter(tm, ang, size=4, color="#d62728", legend_label="angle, deg", y_range_name="angle",
                          name="angle between estimate and fit")
        fn.add_tools(HoverTool(renderers=[dots], tooltips=[("time", "@x{0.0} min"), ("angle", "@y{0.00} deg")]))
    _legend_outside(fn, "below", "horizontal")
    return fc, fn


#: The series of :func:`sun_vector_figures`, each a source of ``x`` (min) and ``y``.
SUN_VECTOR_SERIES = ("x estimate", "y estimate", "z estimate", "x fit", "y fit", "z fit",
                     "angle between estimate and fit", "estimate 1-sigma")


def sun_vector_data(c):
    """The data of each :data:`SUN_VECTOR_SERIES` of a
    :class:`workbench.methods.solar.SunVectorComparison` ``c``: name -> ``{"x", "y"}``."""
    tm, tg = list(_minutes(c.t)), list(_minutes(c.t_grid))
    data = {}
    for i, name in enumerate(("x", "y", "z")):
        data[f"{name} estimate"] = {"x": tm, "y": list(c.estimate[:, i])}
        data[f"{name} fit"] = {"x": tg, "y": list(c.model_grid[:, i])}
    data["angle between estimate and fit"] = {"x": tm, "y": list(c.angle_deg)}
    data["estimate 1-sigma"] = {"x": tm, "y": list(c.sigma_deg)}
    return data


def sun_vector_figures(c, width=860, height=240, stretch=True):
    """Sun direction in body axes: the currents' per-sample estimates (dots) and the fit (lines).

    Parameters
    ----------
    c : workbench.methods.solar.SunVectorComparison

    Returns
    -------
    fc, fa : bokeh figures
        The components, and the angle between each estimate and the fit
        beside the estimate's own 1-sigma (deg).
    sources : dict
        Name (:data:`SUN_VECTOR_SERIES`) -> ColumnDataSource: set their
        ``data`` from :func:`sun_vector_data` to redraw (the live view).
    """
    sources = {n: ColumnDataSource(d) for n, d in sun_vector_data(c).items()}
    fc = _figure(width, height, stretch, title="Sun direction in body axes: estimates from the lit panels "
                 "(dots) and the fitted motion (lines)", x_axis_label="time from start, min",
                 y_axis_label="component (unit vector)", y_range=(-1.1, 1.1), tools=TOOLS)
    for i, name in enumerate(("x", "y", "z")):
        fc.scatter("x", "y", source=sources[f"{name} estimate"], size=4, color=PANEL_COLORS[i],
                   legend_label=name, name=f"{name} estimate")
        fc.line("x", "y", source=sources[f"{name} fit"], color=PANEL_COLORS[i], line_width=2,
                legend_label=name, name=f"{name} fit")
    _time_hover(fc, "component", "")
    _legend_outside(fc)
    # the end follows the data: a live fit's angles shrink as it converges
    fa = _figure(width, height, stretch, x_range=fc.x_range, x_axis_label="time from start, min",
                 y_axis_label="angle, deg", y_range=DataRange1d(start=0.0),
                 title="angle between estimate and fit, and the estimate's 1-sigma", tools=TOOLS)
    dots = fa.scatter("x", "y", source=sources["angle between estimate and fit"], size=4, color="#d62728",
                      legend_label="estimate vs fit", name="angle between estimate and fit")
    band = fa.scatter("x", "y", source=sources["estimate 1-sigma"], size=4, marker="triangle",
                      color="#7f7f7f", legend_label="1-sigma", name="estimate 1-sigma")
    _time_hover(fa, "angle", "deg", "0.00", renderers=[dots, band])
    _legend_outside(fa, "below", "horizontal")
    return fc, fa, sources


# --------------------------------------------------------------------------
# Monte Carlo campaigns (workbench.campaign): error histograms with M and sigma


def _campaign_columns(df):
    return [(c, label, unit) for c, label, unit in campaign.ERROR_COLUMNS if c in df]


def histogram_counts(x, bins=20):
    """Probability per bin of the finite values of ``x`` (numpy bin edges).

    Returns
    -------
    edges : ndarray (bins + 1,)
    prob : ndarray (bins,)
        Fraction of the runs in each bin (sums to 1), as the published
        "probability distribution" figures plot it.
    M, sigma : float
        Mean and sample standard deviation (ddof=1) of the values.
    """
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if not len(x):
        return np.array([0.0, 1.0]), np.array([0.0]), math.nan, math.nan
    counts, edges = np.histogram(x, bins=bins)
    M = float(np.mean(x))
    s = float(np.std(x, ddof=1)) if len(x) > 1 else math.nan
    return edges, counts / len(x), M, s


def campaign_histograms_png(df, path, title="", bins=20):
    """Histograms of one variant's errors, with M and sigma, as a PNG (matplotlib).

    Like the published Figs. 7 and 8: one panel per Euler angle and rate
    component, plus the quaternion distance at t0 and along the arc.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    cols = _campaign_columns(df)
    ncol = 3
    nrow = -(-len(cols) // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.0 * nrow), squeeze=False)
    for ax, (c, label, unit) in zip(axes.flat, cols, strict=False):
        edges, prob, M, s = histogram_counts(df[c], bins)
        ax.bar(edges[:-1], prob, width=np.diff(edges), align="edge", color="#4c72b0",
               edgecolor="white")
        ax.set_title(f"{label}\nM = {M:.4g} {unit}, sigma = {s:.4g} {unit}", fontsize=9)
        ax.set_xlabel(f"error, {unit}", fontsize=8)
        ax.set_ylabel("probability", fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[len(cols):]:
        ax.set_visible(False)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def campaign_histogram_figures(df, bins=20, width=300, height=230, color=PANEL_COLORS[0], stretch=False):
    """Bokeh histograms (probability per bin, M and sigma in the title) of one variant.

    ``stretch``: each figure fills the width it is given (``width`` its
    least), for a grid that wraps with the window. Three ticks on the x axis keep the
    tick labels apart at any width; the quantity and its M and sigma are two
    title lines, so nothing is drawn over the data.
    """
    figs = []
    for c, label, unit in _campaign_columns(df):
        edges, prob, M, s = histogram_counts(df[c], bins)
        size = dict(sizing_mode="stretch_width", min_width=width) if stretch else dict(width=width)
        f = figure(height=height, title=Title(text=label, text_font_size="9pt"), x_axis_label=f"error, {unit}",
                   y_axis_label="probability", tools="pan,box_zoom,wheel_zoom,reset,save,hover",
                   toolbar_location="above", **size)
        f.add_layout(Title(text=f"M {M:.3g}, sigma {s:.3g} {unit}", text_font_size="8pt",
                           text_font_style="normal"), "above")
        f.quad(left=edges[:-1], right=edges[1:], bottom=0, top=prob, fill_color=color,
               line_color="white", fill_alpha=0.8)
        f.xaxis.ticker = BasicTicker(desired_num_ticks=3)
        f.yaxis.ticker = BasicTicker(desired_num_ticks=4)
        # the shortest label of three digits: 0.002, 5e-8 (a 0.001 tick computed as 0.00099.. stays 0.001)
        f.xaxis.formatter = CustomJSTickFormatter(code="return Number(tick.toPrecision(3)).toString();")
        figs.append(f)
    return figs


def campaign_table_html(summary, comparison, bounds=None):
    """HTML tables: M / sigma / 3 sigma per error, ours vs published, and the
    Cramer-Rao bounds (:func:`workbench.campaign.bounds`) when the study has them."""
    def num(x, p=4):
        return "-" if x is None or not np.isfinite(x) else f"{x:.{p}g}"
    rows = "".join(
        f"<tr><td>{html.escape(r.variant)}</td><td>{html.escape(r.label)}</td><td>{r.unit}</td>"
        f"<td>{r.n}</td><td>{num(r.M)}</td><td>{num(r.sigma)}</td><td>{num(r.three_sigma)}</td></tr>"
        for r in summary.itertuples())
    comp = "".join(
        f"<tr><td>{html.escape(r.variant)}</td><td>{r.n}</td><td>{num(r.attitude_3sigma_deg)}</td>"
        f"<td>{num(r.published_attitude_3sigma_deg)}</td><td>{num(r.rate_3sigma_deg_s)}</td>"
        f"<td>{num(r.published_rate_3sigma_deg_s)}</td><td>{num(r.att_t0_3sigma_deg)}</td></tr>"
        for r in comparison.itertuples())
    t = "<table style='border-collapse:collapse' border='1' cellpadding='4'>"
    crb = ""
    if bounds is not None:
        crb = "".join(
            f"<tr><td>{html.escape(r.variant)}</td><td>{r.n}</td><td>{r.bound_finite:.0%}</td>"
            f"<td>{num(r.crb_att_median_deg)}</td>"
            f"<td>{num(r.att_t0_median_deg)}</td><td>{r.within_bound:.0%}</td><td>{num(r.crb_rate_median_deg_s)}</td>"
            f"<td>{r.floor_reached:.0%}</td><td>{r.twin:.0%}</td><td>{r.twin_reported:.0%}</td></tr>"
            for r in bounds.itertuples())
        crb = (f"<h2>Cramer-Rao bounds at the truth (medians)</h2>{t}<tr><th>variant</th><th>runs</th>"
               "<th>attitude determined<br>(finite bound)</th>"
               "<th>bound, attitude, deg<br>(largest Euler angle)</th><th>attitude error at t0, deg</th>"
               "<th>within 3 bounds<br>(of the determined)</th><th>bound, rate, deg/s</th><th>at the floor</th>"
               f"<th>nearer the antenna twin</th><th>twin reported</th></tr>{crb}</table>")
    return (crb + f"<h2>Against the published study</h2>{t}<tr><th>variant</th><th>runs</th>"
            "<th>attitude 3 sigma, deg<br>(largest Euler angle)</th><th>published</th>"
            "<th>rate 3 sigma, deg/s<br>(largest component)</th><th>published</th>"
            f"<th>quaternion distance at t0,<br>3 sigma, deg</th></tr>{comp}</table>"
            f"<h2>Errors (estimate - truth)</h2>{t}<tr><th>variant</th><th>error</th><th>unit</th>"
            f"<th>runs</th><th>M</th><th>sigma</th><th>3 sigma</th></tr>{rows}</table>")


def campaign_layout(df, summary, comparison, meta=None):
    """A campaign report in one Bokeh layout: tables and a histogram grid per variant."""
    meta = meta or {}
    parts = [Div(text=f"<h1>Monte Carlo campaign: {html.escape(str(meta.get('case_name', '')))}</h1>"
                      f"<p>method {html.escape(str(meta.get('method', '')))}, seed {meta.get('seed')}, "
                      f"{df['run'].nunique()} runs, simulated noise {meta.get('noise_sigma_a', 0)} A, "
                      f"|w| &le; {meta.get('max_rate_deg_s')} deg/s</p>"),
             Div(text=campaign_table_html(summary, comparison, campaign.bounds(df)))]
    for i, (variant, d) in enumerate(df.groupby("variant", sort=False)):
        parts.append(Div(text=f"<h2>{html.escape(variant)} ({len(d)} runs)</h2>"))
        parts.append(gridplot(campaign_histogram_figures(d, color=PANEL_COLORS[i % 10]), ncols=4))
    return column(*parts)


def write_campaign_report(df, summary, comparison, meta, path):
    """A self-contained interactive HTML campaign report (opens offline)."""
    from bokeh.embed import file_html
    from bokeh.resources import INLINE

    doc = file_html(campaign_layout(df, summary, comparison, meta), INLINE,
                    title=f"Campaign {meta.get('case_name', '')}")
    write_text_atomic(path, doc)
    return path


def campaign_report(path, out_dir=None):
    """The report of a campaign file: numbers, PNG histograms, interactive HTML.

    Parameters
    ----------
    path : str or Path
        Campaign Parquet file.
    out_dir : str or Path, optional
        Folder for ``summary.csv``, ``comparison.csv``, ``histograms_<variant>.png``
        and ``report.html`` (default: beside the file, ``<stem>_report``).

    Returns
    -------
    dict
        ``summary`` and ``comparison`` (DataFrames), ``bounds`` (the Cramer-Rao
        table of :func:`workbench.campaign.bounds`, or None; also written to
        ``bounds.csv``) and ``files`` (paths written).
    """
    path = Path(path)
    df, meta = campaign.read_results(path)
    if not len(df):
        raise InputError("the campaign file has no finished runs yet", str(path))
    out_dir = Path(out_dir) if out_dir else path.with_name(f"{path.stem}_report")
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = campaign.summarise(df)
    comp = campaign.comparison(df, meta.get("method", "solar"))
    crb = campaign.bounds(df)
    files = []
    if crb is not None:
        p = out_dir / "bounds.csv"
        crb.to_csv(p, index=False)
        files.append(p)
    p = out_dir / "summary.csv"
    summary.to_csv(p, index=False)
    files.append(p)
    p = out_dir / "comparison.csv"
    comp.to_csv(p, index=False)
    files.append(p)
    for variant, d in df.groupby("variant", sort=False):
        p = out_dir / f"histograms_{variant}.png"
        campaign_histograms_png(d, p, title=f"{meta.get('case_name', '')}: {variant}, {len(d)} runs")
        files.append(p)
    p = out_dir / "report.html"
    write_campaign_report(df, summary, comp, meta, p)
    files.append(p)
    return {"summary": summary, "comparison": comp, "bounds": crb, "files": files}
