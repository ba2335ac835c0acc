"""Small pieces of page shared by the tabs: figure grids, keys, tables."""

import html

import panel as pn
from bokeh.models.annotations import Legend

from workbench.io.case import PARAMETERS

#: The key of the per-panel figures (their legends would hide the data).
FIG_KEY = ("Black dots: measured samples · grey line: smoothed series (what the fit sees) · "
           "coloured line: model")


def si_to_case(name, v):
    """A parameter value in SI as in the case file's unit."""
    return v / PARAMETERS[name].to_si


def grid(figs, ncols=2):
    """Figures in a Panel grid that stretches with the page (a Bokeh gridplot
    built in a hidden tab renders empty); the figures stretch with their cells."""
    return pn.GridBox(*[pn.pane.Bokeh(f) for f in figs], ncols=ncols, sizing_mode="stretch_width")


def sky_grid(figs, ncols=2):
    """Square sky plots of a fixed size, ``ncols`` a row (in a pn.FlexBox that wraps
    them by the page's width they render empty)."""
    return pn.GridBox(*[pn.pane.Bokeh(f) for f in figs], ncols=ncols)


def hide_legends(figs):
    """Take the legends off figures whose key is given as text (so they take no room either)."""
    for f in figs:
        for side in ("center", "above", "below", "left", "right"):
            setattr(f, side, [m for m in getattr(f, side) if not isinstance(m, Legend)])


def best_html(best, names):
    """The current best candidate's free parameters ``names`` (case units)."""
    rows = []
    for n in [n for n in names if n in best]:
        v = si_to_case(n, best[n])
        rows.append(f"<tr><td>{n}</td><td style='text-align:right'>{v:.5g}</td>"
                    f"<td>{html.escape(PARAMETERS[n].unit)}</td></tr>")
    if not rows:
        return ("<p style='font-size:13px'>Each continuation stage reports its J only: the parameters "
                "come with the result.</p>")
    return ("<table style='border-collapse:collapse;font-size:13px' cellpadding='3'>"
            "<tr><th>parameter</th><th>value</th><th>unit</th></tr>" + "".join(rows) + "</table>")
