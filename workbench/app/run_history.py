"""The runs of one browser session and the comparison of two of them (no widgets).

Every run that ended (finished, stopped or failed) is kept in a
:class:`RunHistory`, the last :data:`MAX_RUNS` of them: its number, case,
method, start time, status, J, wall time, the result object, its result
JSON and the case TOML it was run with. :func:`compare_parameters` puts two
runs' estimates side by side; :func:`residual_series` gives what the
comparison overlays per channel.
"""

import dataclasses
import math
from datetime import datetime

import numpy as np
import pandas as pd

from workbench.core.frames import wrap_angle
from workbench.core.parameters import PERIODIC
from workbench.io.case import PARAMETER_ORDER, PARAMETERS
from workbench.methods import method_of_result
from workbench.methods.joint import currents_part

#: How many runs a session keeps (the oldest is dropped first).
MAX_RUNS = 10

#: The statuses of a run, as the runs table shows them.
FINISHED, STOPPED, NOT_AT_FLOOR, FAILED = "finished", "stopped", "not at the noise floor", "failed"

#: The columns of :meth:`RunHistory.frame`.
TABLE_COLUMNS = ["run", "case", "method", "started (UTC)", "status", "J", "p (noise floor)", "wall s", "plots"]


def run_status(result, error=None):
    """The status of a run that returned ``result`` (None when it raised ``error``)."""
    if result is None or error:
        return FAILED
    if result.cancelled:
        return STOPPED
    return FINISHED if result.floor_reached else NOT_AT_FLOOR


@dataclasses.dataclass
class Run:
    """One run of the session.

    Attributes
    ----------
    number : int
        1, 2, ... in the order the runs ended (never reused in a session).
    case_name, method : str
        The case's name and its registered method's name.
    started_utc : datetime
        When the run started (timezone-aware, UTC).
    status : str
        :data:`FINISHED`, :data:`STOPPED`, :data:`NOT_AT_FLOOR` or :data:`FAILED`.
    J, wall_s : float
        The objective at the solution and the run's wall time, s (NaN when failed).
    case_toml : str
        The case the run was run with (``dump_case`` text).
    result : object or None
        The method's result; None when the run failed, or when it was loaded
        from a session file and its method cannot be shown again.
    result_doc : dict or None
        Its result JSON (``to_json()``): what a session file keeps.
    message : str
        The fit's one-line verdict, or the error.
    telemetry_name : str or None
        The telemetry file the run fitted.
    telemetry_bytes : bytes or None
        Its content (saved with the session).
    log_name, log_bytes : str or None, bytes or None
        Method S+G: the tracked-satellite log it fitted beside the currents, and its content.
    loaded : bool
        Read back from a session file.
    case : workbench.io.case.Case or None
        The case of ``case_toml`` (the Result tab's case download).
    """

    number: int
    case_name: str
    method: str
    started_utc: datetime
    status: str
    J: float
    wall_s: float
    case_toml: str
    result: object = None
    result_doc: dict | None = None
    message: str = ""
    telemetry_name: str | None = None
    telemetry_bytes: bytes | None = None
    log_name: str | None = None
    log_bytes: bytes | None = None
    loaded: bool = False
    case: object = None

    @property
    def has_plots(self):
        """Whether the result (its model and residuals) can be shown."""
        return self.result is not None

    @property
    def label(self):
        """``"#3 aist-like, finished"``: how a run is named in the pickers."""
        return f"#{self.number} {self.case_name} ({self.method}), {self.status}"

    @property
    def floor_p(self):
        """The p-value of the run's noise-floor test (NaN when failed or saved without it)."""
        p = getattr(self.result, "floor_p", None)
        if p is None and self.result_doc:
            p = self.result_doc.get("noise_floor_p")
        return float(p) if p is not None else math.nan

    def plots_note(self):
        """What the runs table says in its ``plots`` column."""
        if self.has_plots:
            return "yes"
        if self.status == FAILED:
            return "none (failed)"
        return "need a re-run"


class RunHistory:
    """The last ``limit`` runs of a session, oldest first.

    Parameters
    ----------
    limit : int
        How many runs are kept; adding one more drops the oldest (see :attr:`note`).
    """

    def __init__(self, limit=MAX_RUNS):
        if limit < 1:
            raise ValueError("a run history keeps at least one run")
        self.limit = int(limit)
        self.runs = []
        self.next_number = 1
        #: One line about runs dropped for the bound ("" while none was).
        self.note = ""
        self._dropped = 0

    def __len__(self):
        return len(self.runs)

    def __iter__(self):
        return iter(self.runs)

    def add(self, result, started_utc, case_toml, error=None, case_name=None, method=None,
            telemetry_name=None, telemetry_bytes=None, case=None, log_name=None, log_bytes=None):
        """Keep a run that ended.

        Parameters
        ----------
        result : object or None
            The method's result (None when the run failed).
        started_utc : datetime
            When it started.
        case_toml : str
            The case it was run with (:func:`workbench.io.case.dump_case`).
        error : str, optional
            The failure's message (a failed run).
        case_name, method : str, optional
            Needed when there is no result (else the result's case and method).
        telemetry_name, telemetry_bytes : optional
            The telemetry file the run fitted.
        case : workbench.io.case.Case, optional
            The case of ``case_toml``.
        log_name, log_bytes : optional
            Method S+G: the tracked-satellite log the run fitted.

        Returns
        -------
        Run
        """
        if result is not None:
            case_name = case_name or result.case.name
            method = method or method_of_result(result).name
            doc = result.to_json()
            J, wall_s, message = float(result.J), float(result.wall_s), result.message
        else:
            doc, J, wall_s, message = None, math.nan, math.nan, error or "the run failed"
        run = Run(number=self.next_number, case_name=str(case_name or "?"), method=str(method or "?"),
                  started_utc=started_utc, status=run_status(result, error), J=J, wall_s=wall_s,
                  case_toml=case_toml, result=result, result_doc=doc, message=message,
                  telemetry_name=telemetry_name, telemetry_bytes=telemetry_bytes, case=case,
                  log_name=log_name, log_bytes=log_bytes)
        return self.append(run)

    def append(self, run):
        """Keep ``run`` as it is (a run read from a session file keeps its number)."""
        self.runs.append(run)
        self.next_number = max(self.next_number, run.number + 1)
        while len(self.runs) > self.limit:
            old = self.runs.pop(0)
            self._dropped += 1
            self.note = (f"Run #{old.number} was dropped: the history keeps the last {self.limit} runs "
                         f"({self._dropped} dropped so far).")
        return run

    def clear(self):
        self.runs = []
        self.next_number = 1
        self.note = ""
        self._dropped = 0

    def get(self, number):
        """The run numbered ``number`` (KeyError when not kept)."""
        for r in self.runs:
            if r.number == number:
                return r
        raise KeyError(f"no run #{number} in this session")

    def frame(self):
        """The runs table (:data:`TABLE_COLUMNS`), oldest first."""
        rows = [{"run": r.number, "case": r.case_name, "method": r.method,
                 "started (UTC)": r.started_utc.strftime("%Y-%m-%d %H:%M:%S"), "status": r.status,
                 "J": r.J, "p (noise floor)": r.floor_p, "wall s": r.wall_s, "plots": r.plots_note()}
                for r in self.runs]
        return pd.DataFrame(rows, columns=TABLE_COLUMNS)


# --------------------------------------------------------------------------
# comparing two runs

#: The columns of :func:`compare_parameters`.
COMPARISON_COLUMNS = ["parameter", "unit", "A", "sigma A", "B", "sigma B", "B - A", "(B - A) / sigma"]


def comparable(a, b):
    """Whether two runs' residuals can be overlaid: the same case, method and channels.

    Returns
    -------
    (bool, str)
        And the note saying why not ("" when they can).
    """
    if a.result_doc is None or b.result_doc is None:
        return False, "A failed run has no estimate to compare."
    if a.method != b.method or a.case_name != b.case_name:
        return False, (f"Different {'methods' if a.method != b.method else 'cases'} "
                       f"({a.case_name}, {a.method} vs {b.case_name}, {b.method}): compared by parameters only.")
    if not (a.has_plots and b.has_plots):
        which = " and ".join(f"#{r.number}" for r in (a, b) if not r.has_plots)
        return False, f"Run {which} was loaded without its plots (they need a re-run): parameters only."
    ca, cb = a.result.case, b.result.case
    if method_of_result(a.result).name != "gnss" and list(ca.panel_columns) != list(cb.panel_columns):
        return False, "The runs' panels differ: compared by parameters only."
    return True, ""


def _parameter_entries(doc):
    """Name -> (value SI, sigma SI or NaN, fixed) from a result JSON's ``parameters``."""
    out = {}
    for n, e in (doc or {}).get("parameters", {}).items():
        v = math.nan if e.get("value") is None else float(e["value"])
        s = math.nan if e.get("fixed") or e.get("sigma") is None else float(e["sigma"])
        out[n] = (v, s, bool(e.get("fixed")))
    return out


def compare_parameters(a, b):
    """The two runs' parameters side by side, in the case file's units.

    ``B - A`` is the difference of the estimates; ``(B - A) / sigma`` the
    same in units of the combined sigma ``sqrt(sigma_A^2 + sigma_B^2)``
    (a fixed parameter has sigma 0; NaN when both are fixed). Angles are
    compared as they are reported (no wrapping).

    Parameters
    ----------
    a, b : Run

    Returns
    -------
    DataFrame
        :data:`COMPARISON_COLUMNS`, one row per parameter of either run.
    """
    pa, pb = _parameter_entries(a.result_doc), _parameter_entries(b.result_doc)
    names = [n for n in PARAMETER_ORDER if n in pa or n in pb]
    rows = []
    nan = (math.nan, math.nan, False)
    for n in names:
        f = PARAMETERS[n].to_si
        (va, sa, fa), (vb, sb, fb) = pa.get(n, nan), pb.get(n, nan)
        d = vb - va
        if n in PERIODIC and math.isfinite(d):
            d = float(wrap_angle(d))        # psi 359 deg against 1 deg is 2 deg apart
        comb = math.hypot(0.0 if fa else sa, 0.0 if fb else sb)
        z = d / comb if comb > 0 else math.nan
        rows.append({"parameter": n, "unit": PARAMETERS[n].unit, "A": va / f, "sigma A": sa / f,
                     "B": vb / f, "sigma B": sb / f, "B - A": d / f, "(B - A) / sigma": z})
    return pd.DataFrame(rows, columns=COMPARISON_COLUMNS)


@dataclasses.dataclass
class Residuals:
    """What a comparison overlays: one series per channel.

    Attributes
    ----------
    channels : list of str
    t_s : list of ndarray
        Times of each channel's points, s from the arc start.
    values : list of ndarray
        The residual at those times.
    unit, title : str
        The y axis and what the residual is.
    """

    channels: list
    t_s: list
    values: list
    unit: str
    title: str


def residual_series(result):
    """The residuals of a result per channel.

    Method S: measured - model current at the raw samples, per panel (method
    S+G: its currents'); the free tumbler: the same at the arc's samples;
    method G: the angle (deg) between each epoch's axis estimate and the fitted axis.
    """
    if method_of_result(result).name == "gnss":
        p = result.problem
        ang = np.degrees(np.arccos(np.clip(np.sum(result.axis_fit * p.eta, axis=1), -1.0, 1.0)))
        ok = np.asarray(p.valid, dtype=bool)
        return Residuals(["antenna axis"], [np.asarray(p.t_obs)[ok]], [ang[ok]], "deg",
                         "angle between the per-epoch axis estimate and the fitted axis")
    pr = currents_part(getattr(result, "problem", None))
    if pr is not None:
        t, r = pr.samples.t, pr.y_raw - result.model_raw
    else:
        t, r = result.fit.t, result.fit.y - result.fit.model
    cols = list(result.case.panel_columns)
    ts, vs = [], []
    for j in range(len(cols)):
        ok = np.isfinite(r[:, j])
        ts.append(np.asarray(t)[ok])
        vs.append(r[ok, j])
    return Residuals(cols, ts, vs, "A", "measured - model current")
