"""Plots of telemetry and fits (Bokeh), used by the report, app and notebooks.

Each function returns a Bokeh model built from library objects only
(:class:`~workbench.methods.solar.SolarResult`, telemetry, resampled series), so the
HTML report, the Panel app and the notebooks show the same figures.
"""

from __future__ import annotations

import html
import math
from pathlib import Path

import numpy as np
from bokeh.layouts import column, gridplot
from bokeh.models import BasicTicker, ColumnDataSource, CustomJSTickFormatter, Div, Title
from bokeh.palettes import Category10_10
from bokeh.plotting import figure

from workbench import campaign
from workbench.core.errors import InputError
from workbench.core.forward import attitude_at
from workbench.core.frames import attitude_matrix, euler_from_quaternion
from workbench.io.atomic import write_text_atomic
from workbench.io.case import PARAMETERS
from workbench.methods.registry import GNSS, method_of_result

PANEL_COLORS = Category10_10


def _minutes(t):
    return np.asarray(t, dtype=float) / 60.0


def currents_figures(t_raw, y_raw, columns, t_grid=None, y_smooth=None, t_model=None,
                     y_model=None, width=420, height=220, title_prefix=""):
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

    Returns
    -------
    list of bokeh figures
    """
    figs = []
    for j, name in enumerate(columns):
        f = figure(width=width, height=height, title=f"{title_prefix}{name}",
                   x_axis_label="time from start, min", y_axis_label="current, A",
                   tools="pan,box_zoom,wheel_zoom,reset,save,hover")
        if y_smooth is not None:
            f.line(_minutes(t_grid), y_smooth[:, j], color="#999999", line_width=2,
                   legend_label="smoothed")
        if y_model is not None:
            f.line(_minutes(t_model), y_model[:, j], color=PANEL_COLORS[j % 10], line_width=2,
                   legend_label="model")
        f.scatter(_minutes(t_raw), y_raw[:, j], size=4, color="black", alpha=0.7,
                  legend_label="measured")
        f.legend.location = "top_left"
        f.legend.click_policy = "hide"
        f.legend.label_text_font_size = "8pt"
        figs.append(f)
    return figs


def residual_figure(t_raw, residuals, columns, width=860, height=240):
    """Residuals (measured - model) at the samples, all panels."""
    f = figure(width=width, height=height, title="residuals, measured - model",
               x_axis_label="time from start, min", y_axis_label="A",
               tools="pan,box_zoom,wheel_zoom,reset,save,hover")
    for j, name in enumerate(columns):
        f.scatter(_minutes(t_raw), residuals[:, j], size=4, color=PANEL_COLORS[j % 10],
                  legend_label=name)
    f.legend.orientation = "horizontal"
    f.legend.click_policy = "hide"
    return f


def convergence_figure(history=None, width=860, height=260, source=None):
    """Best J per generation on a log scale (like the published Fig. 6)."""
    if source is None:
        g = [h[0] for h in history or []]
        j = [h[1] for h in history or []]
        source = ColumnDataSource({"generation": g, "J": j})
    f = figure(width=width, height=height, y_axis_type="log", title="convergence: best J per generation",
               x_axis_label="generation", y_axis_label="J, A^2",
               tools="pan,box_zoom,wheel_zoom,reset,save,hover")
    f.line("generation", "J", source=source, line_width=2)
    return f


def attitude_figures(t, q, omega_B, width=860, height=240):
    """Euler angles (deg) and body rates (deg/s) along the arc."""
    psi, alpha, phi = (np.degrees(a) for a in euler_from_quaternion(q))
    tm = _minutes(t)
    fa = figure(width=width, height=height, title="attitude: psi, alpha, phi",
                x_axis_label="time from start, min", y_axis_label="deg",
                tools="pan,box_zoom,wheel_zoom,reset,save,hover")
    for a, name, c in ((psi, "psi", PANEL_COLORS[0]), (alpha, "alpha", PANEL_COLORS[1]),
                       (phi, "phi", PANEL_COLORS[2])):
        fa.scatter(tm, a, size=3, color=c, legend_label=name)
    fw = figure(width=width, height=height, title="body rates", x_axis_label="time from start, min",
                y_axis_label="deg/s", x_range=fa.x_range,
                tools="pan,box_zoom,wheel_zoom,reset,save,hover")
    for i, name in enumerate(("wx", "wy", "wz")):
        fw.line(tm, np.degrees(omega_B[:, i]), color=PANEL_COLORS[i], line_width=2, legend_label=name)
    for f in (fa, fw):
        f.legend.orientation = "horizontal"
        f.legend.click_policy = "hide"
    return fa, fw


def parameter_rows(result):
    """Rows (name, value, sigma, unit) in the case file's units."""
    rows = []
    for n, p in result.case.parameters.items():
        unit, f = PARAMETERS[n].unit, PARAMETERS[n].to_si
        v = result.values[n] / f
        s = None if p.fixed else result.sigma[n] / f
        rows.append((n, v, s, unit))
    return rows


def summary_html(result):
    """An HTML table of the parameters and the fit quality."""
    rows = "".join(
        f"<tr><td>{html.escape(n)}</td><td>{v:.6g}</td><td>{'fixed' if s is None else f'{s:.3g}'}</td>"
        f"<td>{html.escape(u)}</td></tr>" for n, v, s, u in parameter_rows(result))
    psi, alpha, phi = (math.degrees(a) for a in result.euler)
    wn = math.degrees(float(np.linalg.norm(result.omega_B[0])))
    status = "reached" if result.floor_reached else "NOT reached"
    return (
        "<table style='border-collapse:collapse' border='1' cellpadding='4'>"
        "<tr><th>parameter</th><th>value</th><th>1-sigma</th><th>unit</th></tr>"
        f"{rows}</table>"
        f"<p>Euler angles at t0: psi {psi:.2f} deg, alpha {alpha:.2f} deg, phi {phi:.2f} deg; "
        f"|w| {wn:.4f} deg/s</p>"
        + (_gnss_quality_html(result, status) if method_of_result(result) is GNSS else
           f"<p>J = {result.J:.5g} A<sup>2</sup> over {result.n_points} samples; "
           f"sigma_fit = {result.sigma_fit:.4g} A ({100 * result.sigma_rel:.2f} % of Imax); "
           f"reduced chi-square {result.chi2:.3f}: noise floor {status}.</p>") +
        f"<p>{result.generations} generations, {result.evaluations} evaluations, "
        f"{result.wall_s:.1f} s.</p>")


def _gnss_quality_html(result, status):
    doc = result.to_json()
    return (f"<p>J = {result.J:.5g} ({html.escape(doc['J_unit'])}); axis residual "
            f"{doc['axis_residual_rms_deg']:.2f} deg RMS against the {html.escape(doc['axis_estimator'])} "
            f"estimates (their expected error on this geometry: "
            f"{math.degrees(float(result.axis_noise_rad)):.2f} deg); "
            f"{100 * doc['misclassified_fraction']:.2f} % of satellite-epochs misclassified; "
            f"estimator error level {status}.</p>")


def result_layout(result):
    """Everything about a result in one Bokeh layout."""
    pr = result.problem
    if method_of_result(result) is GNSS:
        sky, (fc, fn) = gnss_data_figures(pr, result=result)
        fa, fw = attitude_figures(result.t, result.q, result.omega_B)
        return column(
            Div(text=f"<h1>Attitude reconstruction (GNSS visibility): {html.escape(result.case.name)}</h1>"
                     f"<p>{html.escape(result.message)}</p>"),
            Div(text=summary_html(result)), fc, fn, gridplot(sky, ncols=4),
            convergence_figure(result.history), fa, fw)
    tel_t = pr.samples.t
    figs = currents_figures(tel_t, pr.y_raw, result.case.panel_columns, t_grid=pr.arc.t, y_smooth=pr.y,
                            t_model=result.t, y_model=result.model_grid)
    res = pr.y_raw - result.model_raw
    fa, fw = attitude_figures(result.t, result.q, result.omega_B)
    return column(
        Div(text=f"<h1>Attitude reconstruction: {html.escape(result.case.name)}</h1>"
                 f"<p>{html.escape(result.message)}</p>"),
        Div(text=summary_html(result)),
        gridplot(figs, ncols=2),
        residual_figure(tel_t, res, result.case.panel_columns),
        convergence_figure(result.history),
        fa, fw,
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
    f.legend.orientation = "horizontal"
    f.legend.location = "top_left"
    f.legend.click_policy = "hide"
    f.legend.label_text_font_size = "8pt"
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


def sky_figure(g_O, tracked, usable, axis_O, half_angle_deg, ref_O=None, ids=None, title="",
               width=300, height=300):
    """Sky plot of the lines of sight around the antenna axis at one epoch.

    Radius = angle from the antenna axis (0 at the centre, 180 deg at the
    rim), azimuth about it; tracked satellites green, untracked grey,
    Earth-hidden ones red crosses; the dashed circle is the cone edge.
    """
    theta, az = antenna_sky(g_O, axis_O, ref_O)
    x = theta * np.sin(np.radians(az))
    y = theta * np.cos(np.radians(az))
    f = figure(width=width, height=height, title=title, match_aspect=True,
               x_range=(-185, 185), y_range=(-185, 185), tools="pan,wheel_zoom,reset,save,hover",
               tooltips=[("id", "@id"), ("off axis, deg", "@theta{0.0}")])
    ring = np.linspace(0, 2 * np.pi, 181)
    for r, dash, col in ((half_angle_deg, "dashed", "#1f5f99"), (90.0, "dotted", "#999999"),
                         (180.0, "solid", "#999999")):
        f.line(r * np.sin(ring), r * np.cos(ring), line_dash=dash, color=col)
    ids = list(ids) if ids is not None else [""] * len(theta)
    tracked = np.asarray(tracked, bool)
    usable = np.asarray(usable, bool)
    for sel, color, marker, label in ((tracked, "#2ca02c", "circle", "tracked"),
                                      (~tracked & usable, "#7f7f7f", "circle", "not tracked"),
                                      (~usable, "#d62728", "x", "behind the Earth")):
        src = ColumnDataSource({"x": x[sel], "y": y[sel], "theta": theta[sel],
                                "id": [i for i, s in zip(ids, sel, strict=True) if s]})
        f.scatter("x", "y", source=src, size=7, color=color, marker=marker, legend_label=label)
    f.axis.visible = False
    f.grid.visible = False
    f.legend.location = "bottom_left"
    f.legend.label_text_font_size = "8pt"
    f.legend.background_fill_alpha = 0.5
    return f


def gnss_data_figures(problem, n_sky=4, width=860, height=240, result=None):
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
                             estimator=pr.estimator, width=width, height=height)


def axis_figures(t, eta, valid, n_tracked, zeta=None, estimator="", width=860, height=240):
    """Antenna axis in the orbital frame over time: estimates (dots) and fit (lines).

    Returns the component figure and one of the tracked count and, with a
    fit, the angle between the estimate and the fitted axis.
    """
    tm = _minutes(t)
    fc = figure(width=width, height=height, title=f"antenna axis in the orbital frame: {estimator} "
                "estimates (dots)" + (" and fit (lines)" if zeta is not None else ""),
                x_axis_label="time from start, min", y_axis_label="component",
                y_range=(-1.1, 1.1), tools="pan,box_zoom,wheel_zoom,reset,save,hover")
    for i, name in enumerate(("x (zenith)", "y (along track)", "z (orbit normal)")):
        e = np.where(valid, eta[:, i], np.nan)
        fc.scatter(tm, e, size=4, color=PANEL_COLORS[i], legend_label=name)
        if zeta is not None:
            fc.line(tm, zeta[:, i], color=PANEL_COLORS[i], line_width=2)
    fc.legend.orientation = "horizontal"
    fc.legend.click_policy = "hide"
    fn = figure(width=width, height=height, x_range=fc.x_range, x_axis_label="time from start, min",
                title="satellites tracked" + (" · angle between estimate and fit, deg" if zeta is not None else ""),
                tools="pan,box_zoom,wheel_zoom,reset,save,hover")
    fn.step(tm, n_tracked, color="#2ca02c", line_width=2, legend_label="tracked", mode="center")
    if zeta is not None:
        ang = np.degrees(np.arccos(np.clip(np.sum(zeta * np.nan_to_num(eta), axis=1), -1, 1)))
        fn.scatter(tm, np.where(valid, ang, np.nan), size=4, color="#d62728", legend_label="angle, deg")
    fn.legend.orientation = "horizontal"
    return fc, fn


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
    least), for a grid that wraps with the window. Four ticks a side keep the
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


def campaign_table_html(summary, comparison):
    """HTML tables: M / sigma / 3 sigma per error, and ours vs published."""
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
    return (f"<h2>Against the published study</h2>{t}<tr><th>variant</th><th>runs</th>"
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
             Div(text=campaign_table_html(summary, comparison))]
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
        ``summary`` and ``comparison`` (DataFrames) and ``files`` (paths written).
    """
    path = Path(path)
    df, meta = campaign.read_results(path)
    if not len(df):
        raise InputError("the campaign file has no finished runs yet", str(path))
    out_dir = Path(out_dir) if out_dir else path.with_name(f"{path.stem}_report")
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = campaign.summarise(df)
    comp = campaign.comparison(df, meta.get("method", "solar"))
    files = []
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
    return {"summary": summary, "comparison": comp, "files": files}
