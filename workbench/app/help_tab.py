"""The Help tab: how to use the page, the parameter glossary, J and the noise floor, the status words."""

import html
import math

import panel as pn

from workbench.core.parameters import PARAMETERS, TUMBLER_PARAMETERS
from workbench.fit.noise_floor import ACCEPT_P
from workbench.methods.registry import REGISTERED

HOW_TO = """
### How to use the workbench

1. **Load** (sidebar, *1 · Load*): pick a bundled case (`aist-like`: method S, solar-panel currents;
   `gnss-demo`: method G, GNSS visibility; `joint-demo`: method S+G, both in one fit; `birds-uguisu`: the
   free tumbler on real BIRDS-3 telemetry), or upload a telemetry CSV (method S+G: also its tracked-satellite
   log, a second upload), a case TOML or a TLE. The **Data** tab shows what was read.
2. **Method**: the method switch in *1 · Load* (S, G or S+G); the case decides the free tumbler.
3. **Parameters and settings** (*2 · Parameters*, *3 · Fit settings*, ...): tick *fit?* to estimate a
   parameter between *lower* and *upper*, untick it to fix it at *fixed at*; the DE and model settings.
4. **Run fit**: the **Fit (live)** tab streams the best J per generation and the current best candidate.
5. **Stop** ends a fit with the best solution so far (marked *stopped by the user*: not a converged fit).
6. **Result**: a header (case, method, start time, status, fit quality), one table of the estimates with
   their 1-sigma and, when the case has a `[truth]`, the truth, the error and error / sigma; then the
   method's plots. A changed setting marks the result as of the previous run until the next fit.
7. **Downloads** (Result tab): the result JSON, the attitude history CSV and the case TOML that
   reproduces the run.
8. **3-D view**: the spacecraft and its fitted attitude (methods G and S+G: also the antenna cone and the
   lines of sight) with a time player; it moves a cursor through the Result plots.
9. **Campaign**: a small Monte Carlo study of the loaded case: error histograms and a table as runs finish.
"""


def _box(b):
    return f"{b[0]:g} .. {b[1]:g}"


def _limits(lim):
    if lim is None:
        return "none"
    return " .. ".join("∞" if math.isinf(v) else f"{v:g}" for v in lim)


def glossary_html():
    """Every estimable parameter: name, unit, meaning, default search box, physical limits.

    Methods S and G share :data:`PARAMETERS`; the free tumbler's rows
    (:data:`TUMBLER_PARAMETERS`) follow, where its box or its parameter differs.
    """
    def rows(specs, names):
        return "".join(
            f"<tr><td><b>{html.escape(n)}</b></td><td>{html.escape(specs[n].unit or '-')}</td>"
            f"<td>{html.escape(specs[n].meaning)}</td><td>{_box(specs[n].bounds)}</td>"
            f"<td>{_limits(specs[n].limits)}</td></tr>" for n in names)
    head = ("<tr><th>name</th><th>unit</th><th>meaning</th><th>default search box</th>"
            "<th>physical limits</th></tr>")
    t = "<table class='wb-glossary' style='border-collapse:collapse' border='1' cellpadding='4'>"
    tumbler = [n for n, s in TUMBLER_PARAMETERS.items() if PARAMETERS.get(n) != s]
    return (f"<h3>Parameters (methods S and G)</h3>{t}{head}{rows(PARAMETERS, PARAMETERS)}</table>"
            "<h3>Free tumbler: its own boxes and parameters</h3>"
            "<p>psi, p and k_a are fixed at 0; the others are as above.</p>"
            f"{t}{head}{rows(TUMBLER_PARAMETERS, tumbler)}</table>")


def quality_markdown():
    """What J, the noise floor and the status words mean."""
    units = "; ".join(f"method {m.letter} ({m.label}): {m.J_unit.replace('^2', '²') or 'dimensionless'}"
                      for m in REGISTERED.values())
    return f"""
### J and the noise floor

**J** is what the fit minimises: the sum of the squared differences between the measured and the model
data (method S and the free tumbler: panel currents; method G: the antenna-axis estimates or the
visibility deviance). Its unit: {units}.

The **noise floor**: a fit has reached it when its residuals are as small as the noise alone would
make them. The test is the chi-square of the residuals (the sum of their squares over the noise
variance) at the fit's degrees of freedom, the data points less the free parameters; the result shows
the reduced chi-square (chi-square per degree of freedom) with its **p-value**, the chance that noise
alone gives a misfit this large. The fit is at the floor when **p >= {ACCEPT_P:g}**. So a reduced
chi-square of 1.10 passes over 50 points but not over 2000: with many points even a small excess is
real. When the noise is estimated from the data (the smoothing spline, per panel), the p-value allows
for the uncertainty of that estimate (an F test). A model simplified on purpose (method S with
`albedo = "none"`) adds to the noise the part of the left-out albedo current the fit cannot absorb,
computed from the case's albedo (its `[truth]` A, else its fixed A, else 0.3). Off the floor the
solution is a local minimum or the model misses something, and the 1-sigma values (from the covariance
scaled by the residuals) are not to be trusted. Method G tests its axis residual against the
estimators' expected error; the free tumbler against the quantisation noise.

### Status words

* **finished**: the fit ended by its stop rule and reached the noise floor.
* **did not reach the noise floor**: the fit ended, but the residuals are larger than the noise; the
  table marks its 1-sigma column.
* **stopped by the user**: Stop ended the fit; the result is the best so far, not a converged fit; the
  table marks its 1-sigma column.
* **Settings changed since this run** (a banner on the Result tab): the result shown is of the previous
  settings; run the fit again.
"""


class HelpTab(pn.viewable.Viewer):
    """How to use the page, the parameter glossary, J and the noise floor, the status words."""

    def __init__(self, **params):
        super().__init__(**params)
        self._layout = pn.Column(
            pn.pane.Markdown(HOW_TO, sizing_mode="stretch_width"),
            pn.pane.HTML(glossary_html(), sizing_mode="stretch_width"),
            pn.pane.Markdown(quality_markdown(), sizing_mode="stretch_width"),
            sizing_mode="stretch_width", max_width=1200)

    def __panel__(self):
        return self._layout
