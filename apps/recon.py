"""The workbench in the browser: load telemetry, tweak the fit, watch it converge.

Start it with::

    panel serve apps/recon.py --address 127.0.0.1 --port 5006 --allow-websocket-origin=127.0.0.1:5006

and open http://127.0.0.1:5006/recon. The bundled sample case
(``data/aist-like``) is preloaded.

This module is layout and wiring only: reading, preprocessing, fitting and
plotting all come from the ``workbench`` library. Two classes:

* :class:`FitSession` holds one browser session's state (the case as loaded
  and as edited, the telemetry, the running fit and its result) and knows
  nothing about widgets; the fit runs in a daemon worker thread and hands its
  progress over through a lock-protected buffer (:meth:`FitSession.drain`).
* :class:`ReconApp` (a Panel ``Viewer``) builds the widgets and the template
  and applies the worker's progress to the page on the session's event loop
  (``doc.add_next_tick_callback``): Bokeh models are never touched from the
  worker thread.

The **3-D view** tab embeds the process-wide viser server of
:mod:`workbench.viz.scene` in an iframe; each session draws into its own viser
client scene (:class:`workbench.viz.scene.SessionView`, matched by a token in the
iframe's websocket URL). Its time player moves the attitude and a time cursor
in the Result plots; clicking a Result plot sets the time. While a fit
runs the scene shows the current best candidate (updated about once a second).

Environment: ``WORKBENCH_MAX_UPLOAD_MB`` (default 20) limits uploads; a
larger file is refused with a message. A case file may only name files
inside :data:`ALLOWED_DIRS` (``WORKBENCH_ALLOWED_DIRS`` adds folders). Panel's own websocket limit
(``panel serve --websocket-max-message-size``, 20 MB by default) caps it too.
"""

from __future__ import annotations

import dataclasses
import html
import io
import json
import logging
import os
import threading
import time
import tomllib
import traceback
from pathlib import Path

import numpy as np
import pandas as pd
import panel as pn
from bokeh.models import ColumnDataSource

from workbench.app.serving import (
    app_logger,
    memory_figures,
    register_session,
    release_memory,
    warn_if_allocator_untuned,
)
from workbench.core.errors import InputError
from workbench.io.case import (
    ALBEDO_MODELS,
    ALBEDO_PROFILES,
    PARAMETER_ORDER,
    PARAMETERS,
    SHADOW_MODELS,
    case_from_dict,
    case_to_dict,
    dump_case,
    load_case,
)

log = app_logger()      # WORKBENCH_LOG_LEVEL=info: session counts and memory on stderr

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT / "data"
DEFAULT_CASE = "aist-like"
MAX_UPLOAD_MB = float(os.environ.get("WORKBENCH_MAX_UPLOAD_MB", "20"))
#: The only folders a case file may make this server read: the bundled cases
#: and real data of ``data/``, and any listed in
#: WORKBENCH_ALLOWED_DIRS (os.pathsep-separated). An uploaded case naming
#: /etc/passwd as its telemetry is refused before anything is read.
ALLOWED_DIRS = [DATA] + [Path(d) for d in os.environ.get("WORKBENCH_ALLOWED_DIRS", "").split(os.pathsep) if d]
#: The live model-vs-measured plot is recomputed at most this often (s).
MODEL_INTERVAL_S = 1.0
#: The page is updated at most this often during a run (s): often enough to
#: look live, rarely enough that a slow browser keeps up (and sees Stop).
FLUSH_INTERVAL_S = 0.5
STRATEGIES = ("robust", "published")
#: The fit settings the free tumbler takes (from ``[tumbler]``, per DE run of
#: each continuation stage); it has none of the others.
TUMBLER_DE_KEYS = ("population", "max_generations", "patience", "restarts", "seed")


def bundled_cases(data_dir=DATA):
    """Name -> path of every ``data/*/case.toml`` (methods S and G and the free
    tumbler, ``frame = "inertial-sun"``)."""
    return {p.parent.name: p for p in sorted(Path(data_dir).glob("*/case.toml"))}


def _number(x):
    """A table cell as a plain float (NaN when blank or not a number)."""
    try:
        return float(x)
    except (TypeError, ValueError):
        return float("nan")


def _with_normals(case, telemetry):
    """A BIRDS session with the case's panel normals (the Panels table); other telemetry as is."""
    if getattr(telemetry, "normals_B", None) is None:
        return telemetry
    return dataclasses.replace(telemetry, normals_B=np.asarray(case.panels, dtype=float))


# --------------------------------------------------------------------------
# the session's state (no widgets)


class Snapshot:
    """What the worker produced since the last :meth:`FitSession.drain`.

    (A plain class: ``panel serve`` runs this module outside ``sys.modules``,
    where dataclasses cannot resolve their annotations.)
    """

    __slots__ = ("history", "progress", "model", "problem", "finished", "status", "error", "result")

    def __init__(self, **kw):
        for k in self.__slots__:
            setattr(self, k, kw[k])


class FitSession:
    """One browser session's case, telemetry, run and result.

    Every user-input problem raises :class:`~workbench.core.errors.InputError`;
    the caller shows it. Edits are applied to the case's TOML document
    (:func:`~workbench.io.case.case_to_dict`) and read back with
    :func:`~workbench.io.case.case_from_dict`, so every setting is validated by
    the same code as a case file and the downloaded TOML reproduces the run.
    """

    def __init__(self, max_upload_mb=MAX_UPLOAD_MB):
        self.max_upload_bytes = int(max_upload_mb * 1024 * 1024)
        self.base_case = None      # as loaded
        self.case = None           # as edited (validated)
        self.case_label = ""
        self.telemetry = None
        self.telemetry_bytes = None
        self.telemetry_name = None
        self.telemetry_uploaded = False
        self.problem = None
        self.result = None
        self.status = "idle"       # idle | running | done | cancelled | error
        self.error = ""
        self.run_case = None
        self.per_stage_progress = False
        self._lock = threading.Lock()
        self._thread = None
        self._cancel = threading.Event()
        self._stop_t = None
        self.stop_latency_s = None
        self._reset_buffer()

    # ---------------------------------------------------------------- loading

    def load_bundled(self, name, data_dir=DATA):
        cases = bundled_cases(data_dir)
        if name not in cases:
            raise InputError(f"no bundled case {name!r} (have {', '.join(cases) or 'none'})", "case picker")
        self._set_case(load_case(cases[name], allowed_dirs=ALLOWED_DIRS), f"bundled case {name}")

    def load_case_text(self, text, source="pasted TOML"):
        """A case from TOML text; relative file names resolve in the current case's folder."""
        if isinstance(text, bytes):
            self._check_size(text, source)
            try:
                text = text.decode("utf-8-sig")
            except UnicodeDecodeError as e:
                raise InputError(f"not UTF-8 text (byte {e.start})", source) from None
        if not text.strip():
            raise InputError("the case TOML is empty", source)
        base = self.base_case.base_dir if self.base_case is not None else DATA / DEFAULT_CASE
        try:
            doc = tomllib.loads(text)
        except tomllib.TOMLDecodeError as e:
            raise InputError(f"invalid TOML: {e}", source) from None
        # parsed as text, never taken for a path (a pasted "/etc/x.toml" is just bad TOML)
        self._set_case(case_from_dict(doc, source=source, base_dir=base, allowed_dirs=ALLOWED_DIRS), source)

    def _set_case(self, case, label):
        """Make ``case`` current, with its telemetry; on any error nothing changes."""
        self._require_idle()
        self.model_parameters(case)     # the free tumbler's [tumbler] and psi are checked here
        telemetry, name, uploaded, data = None, self.telemetry_name, self.telemetry_uploaded, None
        f = case.telemetry_file
        if f is not None and Path(f).is_file():
            # the readers' size limit, before reading
            from workbench.io.telemetry import max_input_bytes
            if Path(f).stat().st_size > max_input_bytes():
                raise InputError(f"the file is {Path(f).stat().st_size / 2**20:.0f} MB, more than the "
                                 f"{max_input_bytes() / 2**20:.0f} MB limit (WORKBENCH_MAX_INPUT_MB)",
                                 Path(f).name)
            data, name, uploaded = Path(f).read_bytes(), Path(f).name, False
        elif self.telemetry_bytes is not None:
            # keep the user's upload when the new case names no readable file
            data = self.telemetry_bytes
        if data is not None:
            telemetry = self._read_telemetry(data, name, case)
        # commit: only now does the session change
        self.base_case = case
        self.case = case
        self.case_label = label
        self.problem = None
        self.telemetry, self.telemetry_bytes = telemetry, data
        self.telemetry_name, self.telemetry_uploaded = name, uploaded

    def set_method(self, method):
        """Switch the case between method "solar" and "gnss" (the method's
        default parameters; the loaded file is re-read in the new format)."""
        self._require_idle()
        doc = case_to_dict(self.base_case)
        if doc["case"].get("method") == method:
            return
        doc["case"]["method"] = method
        doc.pop("parameters", None)
        if method != "gnss":
            doc.pop("gnss", None)
        case = case_from_dict(doc, source="method switch", base_dir=self.base_case.base_dir,
                              allowed_dirs=ALLOWED_DIRS)
        self.base_case = case
        self.case = case
        self.problem = None
        if self.telemetry_bytes is not None:
            try:
                self._parse_telemetry(case)
            except InputError as e:
                self.telemetry = None
                what = "a tracked-satellite log (columns time, tracked)" if method == "gnss" else \
                    "a telemetry CSV of panel currents"
                raise InputError(f"method {method} needs {what}; the loaded file is not one ({e.message})",
                                 self.telemetry_name) from None

    def apply_tle(self, text):
        """Replace the orbit by a pasted two- or three-line element set."""
        lines = [s for s in str(text).splitlines() if s.strip()]
        doc = case_to_dict(self.base_case)
        doc["orbit"] = {"tle": lines}
        self._set_base(case_from_dict(doc, source="pasted TLE", base_dir=self.base_case.base_dir,
                                     allowed_dirs=ALLOWED_DIRS))

    def _set_base(self, case):
        self._require_idle()
        self.base_case = case
        self.case = case
        self.problem = None

    def _check_size(self, data, source):
        if len(data) > self.max_upload_bytes:
            raise InputError(f"the file is {len(data) / 2**20:.1f} MB; the upload limit is "
                             f"{self.max_upload_bytes / 2**20:.0f} MB (set WORKBENCH_MAX_UPLOAD_MB)",
                             source)

    def load_telemetry(self, data, filename="upload.csv"):
        """Read an uploaded telemetry CSV (bytes) with the case's columns."""
        self._require_idle()
        if data is None or len(data) == 0:
            raise InputError("the uploaded file is empty", filename, "row 1")
        self._check_size(data, filename)
        old = self.telemetry, self.telemetry_bytes, self.telemetry_name, self.telemetry_uploaded
        self.telemetry_bytes, self.telemetry_name, self.telemetry_uploaded = bytes(data), filename, True
        try:
            self._parse_telemetry()
        except InputError:
            self.telemetry, self.telemetry_bytes, self.telemetry_name, self.telemetry_uploaded = old
            raise
        self.problem = None

    def _parse_telemetry(self, case=None):
        self.telemetry = self._read_telemetry(self.telemetry_bytes, self.telemetry_name, case or self.case)

    @staticmethod
    def _read_telemetry(data, name, case):
        """Telemetry (method S), a BIRDS export (``[telemetry].format = "birds"``)
        or tracked-satellite log (method G) from bytes."""
        from workbench.io.telemetry import read_birds_csv, read_gnss_log, read_telemetry_csv
        if case.telemetry_format == "birds":
            return read_birds_csv(io.BytesIO(data), panels=case.panel_columns, source=name)
        if case.method == "gnss":
            from workbench.core.orbit import load_constellations
            epoch = case.start
            if epoch is None:
                epoch = read_gnss_log(io.BytesIO(data), time_column=case.time_column, source=name).epoch
            known = load_constellations(case.constellations, epoch).ids
            return read_gnss_log(io.BytesIO(data), time_column=case.time_column, epoch=case.start,
                                 known_ids=known, source=name)
        from workbench.methods import current_limits
        return read_telemetry_csv(io.BytesIO(data), case.panel_columns, time_column=case.time_column,
                                  epoch=case.start, source=name, **current_limits(case))

    # ---------------------------------------------------------------- tables

    def model_parameters(self, case=None):
        """Name -> Parameter as the case's model uses them: the case's own, or
        the free tumbler's (:func:`workbench.methods.tumbler.model_parameters`: psi
        fixed at 0, no p or k_a)."""
        case = case or self.case
        if case.frame == "inertial-sun":
            from workbench.methods.tumbler import model_parameters
            return model_parameters(case)
        return case.parameters

    def free_names(self, case=None):
        """The parameters the fit estimates (of :meth:`model_parameters`)."""
        return [n for n, p in self.model_parameters(case).items() if not p.fixed]

    def parameter_frame(self, case=None):
        """The parameter table in the case file's units."""
        params = self.model_parameters(case)
        rows = []
        for n in PARAMETER_ORDER:
            unit, f, (dlo, dhi) = PARAMETERS[n].unit, PARAMETERS[n].to_si, PARAMETERS[n].bounds
            p = params.get(n)
            if p is None:
                continue
            est = not p.fixed
            lo, hi = (p.bounds[0] / f, p.bounds[1] / f) if est else (dlo, dhi)
            rows.append({"parameter": n, "estimate": est,
                         "value": float("nan") if est else p.value / f,
                         "lower": lo, "upper": hi, "unit": unit})
        return pd.DataFrame(rows, columns=["parameter", "estimate", "value", "lower", "upper", "unit"])

    def panel_frame(self, case=None):
        """Panel normals (body axes), telemetry columns and Imax."""
        case = case or self.case
        return pd.DataFrame({"column": list(case.panel_columns),
                             "nx": case.panels[:, 0], "ny": case.panels[:, 1], "nz": case.panels[:, 2],
                             "Imax_A": np.asarray(case.imax_a, dtype=float)})

    def de_settings(self, case=None):
        """``[de]``; for the free tumbler :data:`TUMBLER_DE_KEYS` come from ``[tumbler]``."""
        case = case or self.case
        de = dataclasses.asdict(case.de)
        if case.frame == "inertial-sun":
            from workbench.methods.tumbler import settings_from_case
            t = settings_from_case(case)
            de.update({k: getattr(t, k) for k in TUMBLER_DE_KEYS})
        return de

    def model_settings(self, case=None):
        c = case or self.case
        return {"albedo": c.albedo, "albedo_profile": c.albedo_profile, "shadow": c.shadow,
                "torques": list(c.torques)}

    def arc_settings(self, case=None):
        c = case or self.case
        return {"duration_s": c.duration_s, "step_s": c.step_s, "max_gap_s": c.max_gap_s}

    # ---------------------------------------------------------------- edits

    def apply(self, parameters=None, panels=None, de=None, model=None, arc=None):
        """The loaded case with the user's edits, validated like a case file.

        Parameters
        ----------
        parameters : DataFrame, optional
            As :meth:`parameter_frame` (case units).
        panels : DataFrame, optional
            As :meth:`panel_frame`.
        de, model, arc : dict, optional
            As :meth:`de_settings`, :meth:`model_settings`, :meth:`arc_settings`.

        Returns
        -------
        workbench.io.case.Case
            Also stored as ``self.case``.
        """
        self._require_idle()
        doc = case_to_dict(self.base_case)
        if parameters is not None:
            ptab = {}
            for _, row in parameters.iterrows():
                name = str(row["parameter"])
                if bool(row["estimate"]):
                    ptab[name] = {"bounds": [_number(row["lower"]), _number(row["upper"])]}
                else:
                    ptab[name] = {"value": _number(row["value"])}
            doc["parameters"] = ptab
        if panels is not None:
            sc = doc["spacecraft"]
            sc["panels"] = [[_number(r.nx), _number(r.ny), _number(r.nz)] for r in panels.itertuples()]
            sc["imax_a"] = [_number(v) for v in panels["Imax_A"]]
            sc["panel_columns"] = [str(c).strip() for c in panels["column"]]
        if de:
            de = dict(de)
            if self.base_case.frame == "inertial-sun":
                doc.setdefault("tumbler", {}).update({k: de.pop(k) for k in TUMBLER_DE_KEYS if k in de})
            doc["de"].update(de)
        if model:
            doc["model"].update(model)
        if arc:
            for k in ("duration_s", "step_s"):
                if arc.get(k) is not None:
                    doc["case"][k] = _number(arc[k])
            if arc.get("max_gap_s") is not None:
                doc["telemetry"]["max_gap_s"] = _number(arc["max_gap_s"])
        if self.telemetry_uploaded and self.telemetry_name:
            # the TOML download then names the uploaded file (placed beside it)
            doc["telemetry"]["file"] = self.telemetry_name
        case = case_from_dict(doc, source="settings", base_dir=self.base_case.base_dir,
                              allowed_dirs=ALLOWED_DIRS)
        self.model_parameters(case)     # the free tumbler's own checks (psi fixed, [tumbler])
        columns_changed = list(case.panel_columns) != list(self.case.panel_columns) or \
            case.time_column != self.case.time_column
        self.case = case
        self.problem = None
        if columns_changed and self.telemetry_bytes is not None:
            self.telemetry = None
            self._parse_telemetry(case)
        return case

    # ---------------------------------------------------------------- data

    def prepare(self):
        """Build (and keep) the problem: smoothed series and the arc (the free
        tumbler: its ``(Session, ArcProblem)``)."""
        from workbench.methods import build_problem
        if self.telemetry is None:
            raise InputError("no telemetry loaded: upload a telemetry CSV", "telemetry")
        self.problem = build_problem(self.case, _with_normals(self.case, self.telemetry))
        return self.problem

    def telemetry_frame(self):
        """The telemetry as read: UTC time and the currents (A), or the tracked ids."""
        tel = self.telemetry
        if not hasattr(tel, "currents"):
            return pd.DataFrame({"time (UTC)": pd.Series(tel.utc()).dt.strftime("%Y-%m-%d %H:%M:%S"),
                                 "n tracked": [len(r) for r in tel.tracked],
                                 "tracked": [" ".join(r) for r in tel.tracked]})
        df = pd.DataFrame(tel.currents, columns=list(tel.columns))
        df.insert(0, "time (UTC)", pd.Series(tel.utc()).dt.strftime("%Y-%m-%d %H:%M:%S"))
        return df

    def telemetry_summary(self):
        if self.telemetry is None:
            return "no telemetry loaded"
        tel = self.telemetry
        t0 = tel.epoch.strftime("%Y-%m-%d %H:%M:%S")
        span = (tel.t_s[-1] - tel.t_s[0]) / 60.0
        if not hasattr(tel, "currents"):
            n = sum(len(r) for r in tel.tracked) / len(tel.tracked)
            return (f"{tel.source}: {len(tel.t_s)} epochs, {len(tel.ids())} satellites, "
                    f"{n:.1f} tracked on average, from {t0} UTC over {span:.1f} min")
        return (f"{tel.source}: {len(tel.t_s)} samples x {len(tel.columns)} panels, "
                f"from {t0} UTC over {span:.1f} min")

    # ---------------------------------------------------------------- the run

    @property
    def running(self):
        return self._thread is not None and self._thread.is_alive()

    def _require_idle(self):
        if self.running:
            raise InputError("a fit is running: press Stop first", "session")

    def _reset_buffer(self):
        with self._lock:
            self._history = []
            self._progress = None
            self._model = None
            self._new_problem = None
            self._finished = False
            self._generation = 0
            self._last_model_t = 0.0

    def start(self, notify=None):
        """Start the fit in a daemon worker thread.

        Parameters
        ----------
        notify : callable, optional
            Called (from the worker thread) after each progress report and at
            the end; it must only schedule work, never touch the page.
        """
        self._require_idle()
        if self.telemetry is None:
            raise InputError("no telemetry loaded: upload a telemetry CSV or pick a bundled case",
                             "telemetry")
        if not self.free_names():
            raise InputError("every parameter is fixed: tick 'estimate' for at least one",
                             "parameter table")
        self._reset_buffer()
        self.result = None
        self.error = ""
        self.status = "running"
        self.run_case = self.case
        # the free tumbler reports once per continuation stage (one entry of its history each)
        self.per_stage_progress = self.case.frame == "inertial-sun"
        self._notify = notify
        self._cancel = threading.Event()
        self._stop_t = None
        self.stop_latency_s = None
        self._thread = threading.Thread(target=self._run, args=(self.case, self.telemetry, self._cancel),
                                        name="workbench-fit", daemon=True)
        self._thread.start()
        return self._thread

    def stop(self):
        """Ask the running fit to stop; it returns the best solution so far."""
        if self.running and not self._cancel.is_set():
            self._stop_t = time.monotonic()
        self._cancel.set()

    def wait(self, timeout=None):
        t = self._thread
        if t is not None:
            t.join(timeout)
        return not self.running

    def _run(self, case, telemetry, cancel):
        from workbench.methods import build_problem, reconstruct
        try:
            telemetry = _with_normals(case, telemetry)
            problem = build_problem(case, telemetry)
            with self._lock:
                self._new_problem = problem
            self.problem = problem
            self._ping()
            if case.frame == "inertial-sun":
                # the free tumbler builds its own problem from the telemetry
                result = reconstruct(case, telemetry, on_generation=self._on_generation, cancel=cancel)
            else:
                result = reconstruct(case, on_generation=self._on_generation, cancel=cancel,
                                     problem=problem)
            self.result = result
            self.status = "cancelled" if result.cancelled else "done"
        except InputError as e:
            self.error = str(e)
            self.status = "error"
        except Exception as e:  # noqa: BLE001 - a failed run must not kill the server
            log.error("fit failed:\n%s", traceback.format_exc())
            self.error = f"the fit failed: {type(e).__name__}: {e}"
            self.status = "error"
        finally:
            if self._stop_t is not None:
                self.stop_latency_s = time.monotonic() - self._stop_t
            with self._lock:
                self._finished = True
            self._ping()

    def _on_generation(self, p):
        model = None
        now = time.monotonic()
        problem = self.problem
        if now - self._last_model_t >= MODEL_INTERVAL_S and problem is not None and p.best and \
                getattr(problem, "objective_kind", None) is None:      # method S only
            self._last_model_t = now
            try:
                x = problem.pmap.vector(p.best)
                model = problem.grid_currents(x[None, :])[0]
            except Exception:  # noqa: BLE001 - the live plot is optional
                log.exception("live model currents failed")
        with self._lock:
            if p.stage == "de" or self.per_stage_progress:
                self._generation += 1
                self._history.append((self._generation, float(p.best_J)))
            self._progress = p
            if model is not None:
                self._model = model
        self._ping()

    def _ping(self):
        cb = getattr(self, "_notify", None)
        if cb is not None:
            try:
                cb()
            except Exception:  # noqa: BLE001 - e.g. the session is gone
                log.exception("progress notification failed")

    def drain(self):
        """Everything new since the last call (thread-safe)."""
        with self._lock:
            snap = Snapshot(history=self._history, progress=self._progress, model=self._model,
                            problem=self._new_problem, finished=self._finished,
                            status=self.status, error=self.error, result=self.result)
            self._history = []
            self._model = None
            self._new_problem = None
            self._finished = False
        return snap

    # ---------------------------------------------------------------- downloads

    def result_json(self):
        doc = self.result.to_json()      # already plain JSON (non-finite -> null)
        return json.dumps(doc, indent=1, allow_nan=False) + "\n"

    def history_csv(self):
        return self.result.history_frame().to_csv(index=False)

    def case_toml(self):
        case = self.run_case or self.case
        head = [f"# Case written by the workbench app for '{case.name}'.",
                "# Reproduce the run with:  workbench reconstruct case.toml"]
        if case.telemetry_file is not None:
            head.append(f"# (the telemetry file {Path(case.telemetry_file).name} must lie beside this file)")
        return "\n".join(head) + "\n\n" + dump_case(case)


# --------------------------------------------------------------------------
# the page


def _si_to_case(name, v):
    return v / PARAMETERS[name].to_si


#: The key of the per-panel figures (their legends would hide the data).
FIG_KEY = ("Black dots: measured samples · grey line: smoothed series (what the fit sees) · "
           "coloured line: model")


#: What the free-tumbler model takes from the sidebar (shown with such a case).
TUMBLER_NOTE = ("**Free-tumbler model** (`frame = \"inertial-sun\"`): the Sun fixed in inertial space, "
                "torque-free motion, psi fixed at 0; the arc is the case's `[telemetry].window_s`. Of the fit "
                "settings only population, max generations, patience, restarts and seed apply (to each "
                "continuation stage); albedo model *none* switches the albedo term off; the orbit, shadow, "
                "torques and arc settings are not used.")


def _grid(figs, ncols=2):
    """Figures in a Panel grid (a Bokeh gridplot built in a hidden tab renders empty)."""
    return pn.GridBox(*[pn.pane.Bokeh(f) for f in figs], ncols=ncols)


def _panel_scales_html(panels):
    """The free tumbler's per-panel scale factors and offsets (``to_json()["panels"]``)."""
    def ma(v):
        return "" if v is None else f"{1e3 * v:.1f}"
    rows = "".join(
        f"<tr><td>{html.escape(c)}</td><td style='text-align:right'>{ma(p.get('imax_a'))}</td>"
        f"<td style='text-align:right'>{ma(p.get('sigma_imax_a'))}</td>"
        f"<td style='text-align:right'>{ma(p.get('offset_a'))}</td><td>{'dead' if p.get('dead') else ''}</td></tr>"
        for c, p in panels.items())
    return ("<p style='margin-top:0'>Per-panel peak currents (scale factors, solved with each candidate) "
            "and zero offsets, mA:</p><table style='border-collapse:collapse' border='1' cellpadding='4'>"
            f"<tr><th>panel</th><th>imax</th><th>1-sigma</th><th>offset</th><th></th></tr>{rows}</table>")


def _hide_legends(figs):
    for f in figs:
        for legend in f.legend:
            legend.visible = False


class ReconApp(pn.viewable.Viewer):
    """The app of one browser session (build one per session)."""

    def __init__(self, case_name=DEFAULT_CASE, data_dir=DATA, **params):
        super().__init__(**params)
        self.session = FitSession()
        self.data_dir = Path(data_dir)
        self._doc = pn.state.curdoc if (pn.state.curdoc and pn.state.curdoc.session_context) else None
        self._syncing = False
        self._flush_scheduled = False
        self._last_flush = 0.0
        self._flush_lock = threading.Lock()
        self.n_stream_updates = 0
        self._live_source = None
        self._live_problem = None
        self._reset_plot = False
        self._view3d = None       # workbench.viz.scene.SessionView, created when served
        self._spans = []          # time cursors in the Result plots
        self._build_widgets()
        self._build_layout()
        cases = bundled_cases(self.data_dir)
        if case_name in cases:
            self._guard(lambda: self._load(lambda: self.session.load_bundled(case_name, self.data_dir)))
            self.w_case.value = case_name
        if self._doc is not None:
            # Bokeh clears this script's module globals before it calls these,
            # so they touch only attributes and a function bound now: stop a
            # running fit or campaign, then give its memory back
            pn.state.on_session_destroyed(
                lambda ctx, release=release_memory: (self.session._cancel.set(),
                                                     self.campaign.session._cancel.set(), release()))
            self._guard(self._start_view3d)

    # ---------------------------------------------------------------- widgets

    def _build_widgets(self):
        cases = list(bundled_cases(self.data_dir))
        self.w_run = pn.widgets.Button(label="▶ Run fit", color="primary", width=170, height=42)
        self.w_stop = pn.widgets.Button(label="■ Stop", color="danger", width=170, height=42, disabled=True)
        self.status = pn.pane.Markdown("", sizing_mode="stretch_width", margin=(0, 10))
        self.frame_note = pn.pane.Alert(TUMBLER_NOTE, alert_type="info", visible=False,
                                        sizing_mode="stretch_width", styles={"font-size": "12px"})
        self.alert = pn.pane.Alert("", alert_type="danger", visible=False, sizing_mode="stretch_width")
        self.w_dismiss = pn.widgets.Button(label="dismiss", color="light", width=80, visible=False)

        self.w_case = pn.widgets.Select(label="Bundled case", options=cases, value=cases[0] if cases else None,
                                        sizing_mode="stretch_width")
        self.w_telemetry = pn.widgets.FileInput(accept=".csv,.txt", sizing_mode="stretch_width")
        self.w_method = pn.widgets.RadioButtonGroup(
            options={"S · solar-panel currents": "solar", "G · GNSS visibility": "gnss"},
            color="primary", variant="outline",
            value="solar", sizing_mode="stretch_width")
        self.telemetry_info = pn.pane.Markdown("", sizing_mode="stretch_width", margin=(0, 10))
        self.w_toml_file = pn.widgets.FileInput(accept=".toml", sizing_mode="stretch_width")
        self.w_toml_text = pn.widgets.TextAreaInput(label="...or paste a case TOML", height=120,
                                                    sizing_mode="stretch_width",
                                                    placeholder="[case]\nname = \"...\"\n...")
        self.w_toml_apply = pn.widgets.Button(label="Load pasted TOML", width=150)
        self.w_tle_text = pn.widgets.TextAreaInput(label="Orbit TLE (two lines, replaces the case's orbit)",
                                                   height=80, sizing_mode="stretch_width")
        self.w_tle_apply = pn.widgets.Button(label="Use this TLE", width=150)

        self.w_params = pn.widgets.Tabulator(
            pd.DataFrame(columns=["parameter", "estimate", "value", "lower", "upper", "unit"]),
            show_index=False, sizing_mode="stretch_width", layout="fit_columns", height=360,
            sortable=False, editors={"parameter": None, "unit": None, "estimate": {"type": "tickCross"},
                     "value": {"type": "number"}, "lower": {"type": "number"}, "upper": {"type": "number"}},
            formatters={"estimate": {"type": "tickCross"}},
            titles={"parameter": "name", "estimate": "fit?", "value": "fixed at"},
            widths={"parameter": 62, "estimate": 46, "value": 72, "lower": 72, "upper": 72, "unit": 62},
            text_align={"estimate": "center"})

        self.w_population = pn.widgets.IntInput(label="Population", step=10, width=120)
        self.w_max_gen = pn.widgets.IntInput(label="Max generations", step=50, width=120)
        self.w_min_gen = pn.widgets.IntInput(label="Min generations", step=10, width=120)
        self.w_patience = pn.widgets.IntInput(label="Patience (gen.)", width=120)
        self.w_F = pn.widgets.FloatInput(label="F (mutation)", step=0.05, width=120)
        self.w_cr = pn.widgets.FloatInput(label="Crossover CR", step=0.05, width=120)
        self.w_tol = pn.widgets.FloatInput(label="Tolerance, A²", step=1e-4, width=120)
        self.w_restarts = pn.widgets.IntInput(label="Restarts", width=120)
        self.w_seed = pn.widgets.IntInput(label="Seed", width=120)
        self.w_strategy = pn.widgets.Select(label="Strategy", options=list(STRATEGIES), width=120)
        self.w_polish = pn.widgets.Checkbox(label="Local polish (least squares)", width=250)

        self.w_albedo = pn.widgets.Select(label="Albedo model", options=list(ALBEDO_MODELS), width=180)
        self.w_profile = pn.widgets.Select(label="Albedo profile", options=list(ALBEDO_PROFILES), width=180)
        self.w_shadow = pn.widgets.Select(label="Earth shadow", options=list(SHADOW_MODELS), width=180)
        self.w_torques = pn.widgets.CheckBoxGroup(label="Torques", options=["magnetic", "aero"], inline=True)
        self.w_duration = pn.widgets.FloatInput(label="Arc length, s", step=60.0, width=120)
        self.w_step = pn.widgets.FloatInput(label="Model step, s", step=1.0, width=120)
        self.w_gap = pn.widgets.FloatInput(label="Max gap, s", step=10.0, width=120)

        self.w_panels = pn.widgets.Tabulator(
            pd.DataFrame(columns=["column", "nx", "ny", "nz", "Imax_A"]), show_index=False,
            sizing_mode="stretch_width", layout="fit_columns", height=220, sortable=False,
            titles={"column": "CSV column", "Imax_A": "Imax, A"},
            editors={c: {"type": "number"} for c in ("nx", "ny", "nz", "Imax_A")})

        # callbacks
        self.w_run.on_click(lambda e: self._guard(self._on_run))
        self.w_stop.on_click(lambda e: self._on_stop())
        self.w_dismiss.on_click(lambda e: self._clear_error())
        self.w_case.param.watch(lambda e: self._guard(
            lambda: self._load(lambda: self.session.load_bundled(e.new, self.data_dir))), "value")
        self.w_telemetry.param.watch(self._on_telemetry_upload, "value")
        self.w_toml_file.param.watch(self._on_toml_upload, "value")
        self.w_method.param.watch(self._on_method, "value")
        self.w_toml_apply.on_click(lambda e: self._guard(
            lambda: self._load(lambda: self.session.load_case_text(self.w_toml_text.value, "pasted TOML"))))
        self.w_tle_apply.on_click(lambda e: self._guard(
            lambda: self._load(lambda: self.session.apply_tle(self.w_tle_text.value))))
        self._setting_widgets = [self.w_population, self.w_max_gen, self.w_min_gen, self.w_patience,
                                 self.w_F, self.w_cr, self.w_tol, self.w_restarts, self.w_seed,
                                 self.w_strategy, self.w_polish, self.w_albedo, self.w_profile,
                                 self.w_shadow, self.w_torques, self.w_duration, self.w_step, self.w_gap]
        for w in self._setting_widgets:
            w.param.watch(self._on_setting, "value")
        self._input_widgets = self._setting_widgets + [
            self.w_case, self.w_telemetry, self.w_toml_file, self.w_toml_apply, self.w_tle_apply,
            self.w_params, self.w_panels, self.w_method]
        self.w_params.param.watch(self._on_param_edit, "value")
        self.w_panels.param.watch(self._on_setting, "value")

        # Fit tab
        self.progress = pn.pane.Markdown("Press **▶ Run fit** in the sidebar to start.",
                                         sizing_mode="stretch_width", styles={"font-size": "15px"})
        self.stream_info = pn.pane.Str("", styles={"font-size": "12px", "color": "#555"},
                                       css_classes=["wb-readout"])
        # named so a browser test can read its length (Bokeh.documents[0].get_model_by_name)
        self.conv_source = ColumnDataSource({"generation": [], "J": []}, name="wb-convergence")
        self.best_table = pn.pane.HTML("", sizing_mode="stretch_width")
        self.live_pane = pn.Column(sizing_mode="stretch_width")

        # 3-D view tab: the player steps through the model grid (index)
        self.w_time = pn.widgets.Player(start=0, end=1, value=0, interval=300,
                                        loop_policy="loop", show_value=False, width=520, disabled=True)
        self.w_source3d = pn.widgets.RadioButtonGroup(options=["model", "measured"],
                                                      value="model", width=200)
        self.time_info = pn.pane.Markdown("No attitude yet: run a fit.", margin=(0, 10))
        self.view_frame = pn.pane.HTML("<p>The 3-D view starts with the served app.</p>",
                                       sizing_mode="stretch_width", height=620)
        self.w_time.param.watch(lambda e: self._guard(lambda: self._on_time(e.new)), "value")
        self.w_source3d.param.watch(lambda e: self._guard(lambda: self._on_source3d(e.new)), "value")
        self._t3d = None          # the time grid of the 3-D view

        # Data tab
        self.data_info = pn.pane.Markdown("", sizing_mode="stretch_width")
        self.data_table = pn.widgets.Tabulator(pd.DataFrame(), disabled=True, show_index=False,
                                               pagination="local", page_size=8, sizing_mode="stretch_width")
        self.data_plots = pn.Column(sizing_mode="stretch_width")

        # Result tab
        self.result_pane = pn.Column(pn.pane.Markdown("No result yet: run a fit."), sizing_mode="stretch_width")
        self.w_dl_json = pn.widgets.FileDownload(callback=lambda: io.StringIO(self.session.result_json()),
                                                 filename="result.json", label="Result JSON",
                                                 color="success", width=180, disabled=True)
        self.w_dl_csv = pn.widgets.FileDownload(callback=lambda: io.StringIO(self.session.history_csv()),
                                                filename="attitude_history.csv", label="Attitude history CSV",
                                                color="success", width=200, disabled=True)
        self.w_dl_toml = pn.widgets.FileDownload(callback=lambda: io.StringIO(self.session.case_toml()),
                                                 filename="case.toml", label="Case TOML (reproduce)",
                                                 color="success", width=200, disabled=True)

    def _build_layout(self):
        from workbench.viz.figures import convergence_figure
        conv = convergence_figure(source=self.conv_source, width=750, height=250)
        conv.sizing_mode = "stretch_width"
        self.conv_fig = conv
        load_card = pn.Card(
            self.w_case,
            pn.pane.Markdown("**Method**, then the **telemetry CSV** (S: a `time` column and one current "
                             "column per panel, A; G: a tracked-satellite log, columns `time` and `tracked`):",
                             margin=(0, 10)),
            self.w_method,
            self.w_telemetry, self.telemetry_info,
            pn.Card(pn.pane.Markdown("**Case TOML file:**", margin=(0, 10)), self.w_toml_file,
                    self.w_toml_text, self.w_toml_apply, self.w_tle_text, self.w_tle_apply,
                    title="Case file / orbit", collapsed=True, sizing_mode="stretch_width"),
            title="1 · Load", sizing_mode="stretch_width")
        param_card = pn.Card(
            pn.pane.Markdown("Units as in the case file. Tick **fit?** to estimate a parameter "
                             "between *lower* and *upper*; untick it to fix it at *fixed value*.",
                             margin=(0, 10), styles={"font-size": "12px"}),
            self.w_params, title="2 · Parameters", sizing_mode="stretch_width")
        de_card = pn.Card(
            pn.GridBox(self.w_population, self.w_max_gen, self.w_min_gen, self.w_patience,
                       self.w_F, self.w_cr, self.w_tol, self.w_restarts, self.w_seed, self.w_strategy,
                       ncols=3),
            self.w_polish, title="3 · Fit settings (differential evolution)", collapsed=True,
            sizing_mode="stretch_width")
        model_card = pn.Card(
            pn.Row(self.w_albedo, self.w_profile), self.w_shadow,
            pn.pane.Markdown("**Torques** (gravity gradient is always on):", margin=(0, 10)),
            self.w_torques,
            pn.Row(self.w_duration, self.w_step, self.w_gap),
            title="4 · Model and arc", collapsed=True, sizing_mode="stretch_width")
        sc_card = pn.Card(
            pn.pane.Markdown("Panel normals in body axes (normalised on use) and the short-circuit "
                             "current Imax of each panel.", margin=(0, 10), styles={"font-size": "12px"}),
            self.w_panels, title="5 · Spacecraft panels", collapsed=True, sizing_mode="stretch_width")
        self.sidebar = pn.Column(
            pn.Row(self.w_run, self.w_stop), self.status, self.frame_note,
            load_card, param_card, de_card, model_card, sc_card, sizing_mode="stretch_width")

        fit_tab = pn.Column(self.progress, self.stream_info, pn.pane.Bokeh(conv, sizing_mode="stretch_width"),
                            pn.Row(pn.Column(pn.pane.Markdown("#### Current best parameters"), self.best_table,
                                             width=230),
                                   pn.Column(pn.pane.Markdown("#### Model (current best) vs measured"),
                                             self.live_pane, sizing_mode="stretch_width"),
                                   sizing_mode="stretch_width"),
                            sizing_mode="stretch_width")
        data_tab = pn.Column(self.data_info, self.data_table, self.data_plots, sizing_mode="stretch_width")
        result_tab = pn.Column(pn.Row(self.w_dl_json, self.w_dl_csv, self.w_dl_toml), self.result_pane,
                               sizing_mode="stretch_width")
        view_tab = pn.Column(pn.Row(self.w_time, pn.Column(pn.pane.Markdown("Panel colours:", margin=(0, 5)),
                                                           self.w_source3d)),
                             self.time_info, self.view_frame, sizing_mode="stretch_width")
        self.campaign = CampaignTab(self)
        self.tabs = pn.Tabs(("Data", data_tab), ("Fit (live)", fit_tab), ("Result", result_tab),
                            ("3-D view", view_tab), ("Campaign", self.campaign.panel), dynamic=False,
                            sizing_mode="stretch_width")
        # scrolls itself, so a tab switch can also scroll back to the top
        self.main = pn.Column(pn.Row(self.alert, self.w_dismiss, sizing_mode="stretch_width"), self.tabs,
                              sizing_mode="stretch_both", scroll=True)

    def template(self):
        return pn.template.FastListTemplate(
            title="Attitude reconstruction workbench", sidebar=[self.sidebar], main=[self.main],
            sidebar_width=430, accent="#1f5f99", header_background="#1f5f99", theme_toggle=False)

    def __panel__(self):
        return pn.Row(pn.Column(self.sidebar, width=430), self.main)

    # ---------------------------------------------------------------- helpers

    def _guard(self, fn):
        """Run a UI action; show an input error instead of raising."""
        try:
            fn()
            return True
        except InputError as e:
            self._show_error(str(e))
        except Exception as e:  # noqa: BLE001 - keep the session alive
            log.error("action failed:\n%s", traceback.format_exc())
            self._show_error(f"internal error: {type(e).__name__}: {e}")
        return False

    def _show_error(self, text):
        self.alert.object = f"**Problem:** {html.escape(text)}"
        self.alert.visible = True
        self.w_dismiss.visible = True
        if self._doc is not None and pn.state.notifications is not None:
            pn.state.notifications.error(text, duration=8000)

    def _clear_error(self):
        self.alert.visible = False
        self.w_dismiss.visible = False
        self.alert.object = ""

    def _load(self, action):
        """A load action, then refresh every widget and the Data tab."""
        try:
            action()
        except Exception:
            # the widgets must show the session's state even after an error (a
            # half-done method switch), or a later edit writes stale values back
            self._sync_widgets()
            self._refresh_data()
            self._set_status()
            raise
        self._clear_error()
        self._sync_widgets()
        self._refresh_data()
        self._set_status()

    def _sync_widgets(self):
        s = self.session
        self._syncing = True
        try:
            self.w_params.value = s.parameter_frame()
            self.w_panels.value = s.panel_frame()
            de = s.de_settings()
            self.w_population.value = de["population"]
            self.w_max_gen.value = de["max_generations"]
            self.w_min_gen.value = de["min_generations"]
            self.w_patience.value = de["patience"]
            self.w_F.value = de["F"]
            self.w_cr.value = de["crossover"]
            self.w_tol.value = de["tol"]
            self.w_restarts.value = de["restarts"]
            self.w_seed.value = de["seed"]
            opts = list(STRATEGIES) + ([de["strategy"]] if de["strategy"] not in STRATEGIES else [])
            self.w_strategy.options = opts
            self.w_strategy.value = de["strategy"]
            self.w_polish.value = bool(de["polish"])
            m = s.model_settings()
            self.w_albedo.value = m["albedo"]
            self.w_profile.value = m["albedo_profile"]
            self.w_shadow.value = m["shadow"]
            self.w_torques.value = [t for t in m["torques"] if t != "gravity"]
            self.w_method.value = s.case.method
            a = s.arc_settings()
            self.w_duration.value = a["duration_s"]
            self.w_step.value = a["step_s"]
            self.w_gap.value = a["max_gap_s"]
        finally:
            self._syncing = False
        self.frame_note.visible = s.case.frame == "inertial-sun"
        self.campaign.show_case(s.case)

    def settings(self):
        """The widgets' values as FitSession.apply keywords."""
        de = {"population": self.w_population.value, "max_generations": self.w_max_gen.value,
              "min_generations": self.w_min_gen.value, "patience": self.w_patience.value,
              "F": self.w_F.value, "crossover": self.w_cr.value, "tol": self.w_tol.value,
              "restarts": self.w_restarts.value, "seed": self.w_seed.value,
              "strategy": self.w_strategy.value, "polish": bool(self.w_polish.value)}
        missing = [k for k, v in de.items() if v is None]
        if missing:
            raise InputError(f"empty field {missing[0]}", "fit settings")
        model = {"albedo": self.w_albedo.value, "albedo_profile": self.w_profile.value,
                 "shadow": self.w_shadow.value, "torques": ["gravity"] + list(self.w_torques.value)}
        arc = {"duration_s": self.w_duration.value, "step_s": self.w_step.value, "max_gap_s": self.w_gap.value}
        return dict(parameters=self.w_params.value, panels=self.w_panels.value, de=de, model=model, arc=arc)

    def _apply_settings(self):
        self.session.apply(**self.settings())

    def _on_setting(self, event):
        if self._syncing or self.session.base_case is None:
            return
        if self._guard(self._apply_settings):
            self._clear_error()
            self._set_status()

    def _on_param_edit(self, event):
        if self._syncing or self.session.base_case is None:
            return
        df = event.new.copy()
        changed = False
        for i, row in df.iterrows():
            name = row["parameter"]
            if not row["estimate"] and not np.isfinite(_number(row["value"])):
                # fixing a parameter: start from the middle of its bounds
                lo, hi = _number(row["lower"]), _number(row["upper"])
                df.at[i, "value"] = 0.5 * (lo + hi) if np.isfinite(lo + hi) else PARAMETERS[name].bounds[0]
                changed = True
        if changed:
            self._syncing = True
            try:
                self.w_params.value = df
            finally:
                self._syncing = False
        self._on_setting(event)

    def _on_telemetry_upload(self, event):
        if event.new is None:
            return
        name = self.w_telemetry.filename or "upload.csv"
        self._guard(lambda: self._load(lambda: self.session.load_telemetry(event.new, name)))

    def _on_method(self, event):
        if self._syncing or self.session.base_case is None:
            return
        self._guard(lambda: self._load(lambda: self.session.set_method(event.new)))

    def _on_toml_upload(self, event):
        if event.new is None:
            return
        name = self.w_toml_file.filename or "case.toml"
        self._guard(lambda: self._load(lambda: self.session.load_case_text(event.new, name)))

    def _set_status(self):
        s = self.session
        name = s.case.name if s.case else "no case"
        if s.status == "running":
            text = f"**Fitting** {html.escape(name)} ... (press Stop to end it with the best so far)"
        elif s.telemetry is None:
            text = f"Case **{html.escape(name)}** loaded; **no telemetry**: upload a CSV under *1 · Load*."
        else:
            n = len(s.free_names())
            what = (f"{len(s.telemetry.t_s)} epochs of tracked GNSS satellites" if s.case.method == "gnss"
                    else f"{len(s.telemetry.t_s)} samples x {len(s.telemetry.columns)} panels")
            text = (f"Case **{html.escape(name)}**, telemetry **{html.escape(str(s.telemetry_name))}** "
                    f"({what}), {n} free parameters. Ready: press **Run fit**.")
            if s.status in ("done", "cancelled") and s.result is not None:
                text = (f"{'Stopped' if s.status == 'cancelled' else 'Finished'} in {s.result.wall_s:.1f} s: "
                        f"see the **Result** tab. " + text)
        self.status.object = text
        self.telemetry_info.object = html.escape(s.telemetry_summary())

    def _refresh_data(self):
        """Data tab: preview table and raw + smoothed currents per panel."""
        from workbench.viz.figures import currents_figures
        s = self.session
        if s.telemetry is None:
            self.data_info.object = "### No telemetry\nUpload a telemetry CSV in the sidebar (*1 · Load*)."
            self.data_table.value = pd.DataFrame()
            self.data_table.visible = False
            self.data_plots.objects = []
            return
        self.data_info.object = f"### Telemetry\n{html.escape(s.telemetry_summary())}"
        self.data_table.value = s.telemetry_frame()
        self.data_table.visible = True
        try:
            pr = s.prepare()
        except InputError as e:
            self.data_plots.objects = [pn.pane.Alert(html.escape(str(e)), alert_type="warning")]
            return
        if s.case.method == "gnss":
            from workbench.viz.figures import gnss_data_figures
            sky, (fc, fn) = gnss_data_figures(pr, width=750)
            self.data_plots.objects = [
                pn.pane.Markdown("#### Lines of sight around the estimated antenna axis "
                                 "(green tracked, grey not tracked, red behind the Earth; dashed: the cone)"),
                pn.GridBox(*[pn.pane.Bokeh(f) for f in sky], ncols=2),
                pn.pane.Markdown("#### Per-epoch antenna-axis estimates"), pn.pane.Bokeh(fc), pn.pane.Bokeh(fn)]
            return
        if s.case.frame == "inertial-sun":
            return self._show_tumbler_data(*pr)
        figs = currents_figures(pr.samples.t, pr.y_raw, s.case.panel_columns, t_grid=pr.arc.t,
                                y_smooth=pr.y, width=375, height=200)
        _hide_legends(figs)
        self.data_plots.objects = [pn.pane.Markdown("#### Raw samples and the smoothed series (model grid)"),
                                   pn.pane.Markdown(FIG_KEY, styles={"font-size": "12px"}),
                                   _grid(figs)]

    def _show_tumbler_data(self, session, arc):
        """Data tab of the free tumbler: the session as read, the fitted arc shaded."""
        from bokeh.models import BoxAnnotation

        from workbench.viz.figures import currents_figures
        tel = self.session.telemetry
        t0 = float(session.t_s[0])
        a = arc.t0_s - t0
        b = a + float(arc.t[-1])
        figs = currents_figures(np.asarray(tel.t_s, float) - t0, np.asarray(tel.currents, float),
                                list(tel.columns), width=375, height=200)
        _hide_legends(figs)
        for f, dead in zip(figs, session.dead, strict=True):
            f.add_layout(BoxAnnotation(left=a / 60.0, right=b / 60.0, fill_color="#1f77b4", fill_alpha=0.15))
            f.xaxis.axis_label = "time from the first sample, min"
            if dead:
                f.title.text += " (dead channel: not fitted)"
        dead = [c for c, d in zip(session.columns, session.dead, strict=True) if d]
        offsets = ", ".join(f"{c} {1e3 * o:.1f}" for c, o in zip(session.columns, session.offsets, strict=True))
        self.data_plots.objects = [
            pn.pane.Markdown(f"#### The session as read; shaded: the arc the fit sees ({a:.0f} .. {b:.0f} s "
                             f"from the first sample, {len(arc.t)} samples)"),
            pn.pane.Markdown(f"Free-tumbler model: no smoothing, the samples are fitted as read. Eclipse "
                             f"zero offsets (mA): {html.escape(offsets)}. Dead channels: "
                             f"{html.escape(', '.join(dead) or 'none')}.", styles={"font-size": "12px"}),
            _grid(figs)]

    # ---------------------------------------------------------------- running

    def _on_run(self):
        self._clear_error()
        self._apply_settings()
        # Bokeh models are only changed on the session's loop (document locked)
        self._reset_plot = True
        self._schedule(self._reset_convergence)
        self.n_stream_updates = 0
        self.best_table.object = ""
        self.live_pane.objects = []
        self._live_source = None
        self._live_problem = None
        self.session.start(notify=self._notify)
        per_stage = self.session.per_stage_progress
        self.conv_fig.title.text = ("convergence: J at the end of each continuation stage" if per_stage
                                    else "convergence: best J per generation")
        self.conv_fig.xaxis.axis_label = "stage" if per_stage else "generation"
        self.progress.object = "Preparing the arc (orbit, Sun, field, albedo) ..."
        self.stream_info.object = ""
        self._set_running(True)
        self._set_status()
        self._show_tab(1)

    # ---------------------------------------------------------------- 3-D view

    def _start_view3d(self):
        """This session's scene in the one viser server of the process, and its iframe."""
        from workbench.viz.scene import SessionView
        self._view3d = SessionView()
        host = "127.0.0.1"
        try:
            # the host name the browser used to reach this page reaches viser too
            h = self._doc.session_context.request.headers.get("Host", "")
            host = h.rsplit(":", 1)[0].strip("[]") or host
        except Exception:  # noqa: BLE001, S110 - no request headers: keep the default host
            pass
        url = html.escape(self._view3d.url(host), quote=True)
        self.view_frame.object = (f'<iframe src="{url}" title="3-D attitude view" '
                                  'style="width:100%;height:600px;border:0"></iframe>')
        view = self._view3d
        pn.state.on_session_destroyed(lambda ctx: view.close())

    def _set_view_data(self, data):
        """Show new scene data (a Result, or SceneData mid-fit) and set up the player."""
        if self._view3d is not None:
            self._view3d.set_data(data)
        t = np.asarray(data.t, dtype=float)
        if self._t3d is None or len(t) != len(self._t3d):
            self._t3d = t
            self.w_time.param.update(end=max(len(t) - 1, 1), value=0, disabled=False)
        self._t3d = t
        self._on_time(self.w_time.value)

    def _on_time(self, index):
        if self._t3d is None:
            return
        i = int(min(max(index, 0), len(self._t3d) - 1))
        t = float(self._t3d[i])
        if self._view3d is not None:
            self._view3d.set_time(t)
        for sp in self._spans:
            sp.location = t / 60.0        # the plots' time axis is in minutes
        self.time_info.object = f"t = **{t:.0f} s** ({t / 60:.2f} min) of {self._t3d[-1]:.0f} s"

    def _on_source3d(self, source):
        if self._view3d is not None:
            self._view3d.set_source(source)

    def _on_plot_tap(self, x_min):
        if self._t3d is not None and x_min is not None:
            self.w_time.value = int(np.argmin(np.abs(self._t3d - 60.0 * x_min)))

    def _add_time_cursor(self, figs):
        from bokeh.events import Tap
        from bokeh.models import Span
        for f in figs:
            sp = Span(location=0.0, dimension="height", line_color="#d62728", line_width=2)
            f.add_layout(sp)
            self._spans.append(sp)
            f.on_event(Tap, lambda ev: self._guard(lambda: self._on_plot_tap(ev.x)))

    def _live_view3d(self, best):
        """The current best candidate's attitude in the 3-D view (mid-fit)."""
        from workbench.viz.scene import scene_data_from_problem
        pr = self._live_problem
        if self._view3d is None or pr is None or best is None:
            return
        x = pr.pmap.vector(best)
        q, _ = pr.histories(x[None, :])
        model = pr.grid_currents(x[None, :])[0]
        if self._view3d.data is None or len(self._view3d.data.t) != len(pr.arc.t):
            self._set_view_data(scene_data_from_problem(pr, q[0], model))
        else:
            self._view3d.set_attitude_history(pr.arc.t, q[0], model)

    def _show_tab(self, index):
        self.tabs.active = index
        # a changed value is needed for the page to scroll (it keeps no record of the user's scrolling)
        self.main.scroll_position = 1
        self.main.scroll_position = 0

    def _set_running(self, running):
        """Run/Stop buttons; the inputs are locked while a fit runs."""
        self.w_run.disabled = running
        self.w_stop.disabled = not running
        for w in self._input_widgets:
            w.disabled = running

    def _reset_convergence(self):
        if self._reset_plot:
            self.conv_source.data = {"generation": [], "J": []}
            self._reset_plot = False

    def _on_stop(self):
        self.session.stop()
        self.w_stop.disabled = True
        self.progress.object = "Stopping: finishing with the best solution so far ..."

    def _notify(self):
        """Called from the worker thread: schedule a page update, nothing else."""
        with self._flush_lock:
            if self._flush_scheduled:
                return
            self._flush_scheduled = True
        self._schedule(self._flush)

    def _schedule(self, fn):
        doc = self._doc
        if doc is None:
            fn()  # not served (tests): no Bokeh document to protect
            return
        from panel.io.state import set_curdoc

        def run():
            with set_curdoc(doc):
                fn()
        doc.add_next_tick_callback(run)

    def _flush(self):
        """Apply the worker's progress to the page (runs on the session's loop)."""
        now = time.monotonic()
        wait = FLUSH_INTERVAL_S - (now - self._last_flush)
        if wait > 0 and self._doc is not None:
            from panel.io.state import set_curdoc
            doc = self._doc

            def later():
                with set_curdoc(doc):
                    self._flush()
            doc.add_timeout_callback(later, int(wait * 1000) + 1)
            return
        with self._flush_lock:
            self._flush_scheduled = False
        self._last_flush = now
        snap = self.session.drain()
        try:
            self._apply_snapshot(snap)
        except Exception as e:  # noqa: BLE001 - a display problem must not end the session
            log.error("page update failed:\n%s", traceback.format_exc())
            self._show_error(f"display error: {type(e).__name__}: {e}")
            if snap.finished:
                self._set_running(False)

    def _apply_snapshot(self, snap):
        self._reset_convergence()
        if snap.problem is not None:
            self._live_problem = snap.problem
            self.progress.object = "Differential evolution running ..."
        if snap.model is not None and self._live_source is None and self._live_problem is not None:
            from workbench.viz.figures import live_fit_figure
            pr = self._live_problem
            fig, self._live_source = live_fit_figure(pr.samples.t, pr.y_raw, pr.case.panel_columns,
                                                     pr.arc.t, snap.model, imax_a=pr.case.imax_a,
                                                     width=520, height=330)
            self.live_pane.objects = [pn.pane.Bokeh(fig)]
        if snap.history:
            g, J = zip(*snap.history, strict=True)
            self.conv_source.stream({"generation": list(g), "J": list(J)})
            self.n_stream_updates += 1
        if snap.model is not None and self._live_source is not None:
            from workbench.viz.figures import live_fit_data
            self._live_source.data = live_fit_data(self._live_problem.arc.t, snap.model)
        if snap.model is not None and snap.progress is not None:
            try:
                self._live_view3d(snap.progress.best)
            except Exception:  # noqa: BLE001 - the 3-D view is optional
                log.exception("live 3-D update failed")
        p = snap.progress
        if p is not None:
            stage = {"de": "differential evolution"}.get(p.stage, p.stage)
            step = f"generation **{p.generation}**"
            if self.session.per_stage_progress:
                step, stage = f"stage **{p.generation}**", f"arc continuation, {stage}"
            self.progress.object = (
                f"**Run {p.restart + 1}** · {step} · best J = **{p.best_J:.5g} A²** · "
                f"**{p.evals_per_s:,.0f}** evaluations/s · elapsed **{p.elapsed_s:.1f} s** · {stage}")
            self.best_table.object = self._best_html(p.best)
        n = len(self.conv_source.data["generation"])
        self.stream_info.object = f"convergence plot: {n} points, {self.n_stream_updates} updates"
        if snap.finished:
            self._finish(snap)

    def _best_html(self, best):
        rows = []
        for n in [n for n in self.session.free_names(self.session.run_case) if n in best]:
            v = _si_to_case(n, best[n])
            rows.append(f"<tr><td>{n}</td><td style='text-align:right'>{v:.5g}</td>"
                        f"<td>{html.escape(PARAMETERS[n].unit)}</td></tr>")
        if not rows:
            return ("<p style='font-size:13px'>Each continuation stage reports its J only: the parameters "
                    "come with the result.</p>")
        return ("<table style='border-collapse:collapse;font-size:13px' cellpadding='3'>"
                "<tr><th>parameter</th><th>value</th><th>unit</th></tr>" + "".join(rows) + "</table>")

    def _finish(self, snap):
        s = self.session
        self._set_running(False)
        if snap.status == "error":
            self.progress.object = f"**The run failed.** {html.escape(snap.error)}"
            self._show_error(snap.error)
        else:
            r = snap.result
            stop = ""
            if r.cancelled and s.stop_latency_s is not None:
                stop = f" (ended {s.stop_latency_s:.2f} s after Stop)"
            self.progress.object = (f"**{'Stopped' if r.cancelled else 'Finished'}** after {r.generations} "
                                    f"generations, {r.evaluations:,} evaluations, {r.wall_s:.1f} s{stop}: "
                                    f"{html.escape(r.message)}. See the **Result** tab.")
            # the (large) result goes out in a later message, so this text shows at once
            self._schedule_on_loop(lambda: self._show_result_tab(r))
        self._set_status()

    def _schedule_on_loop(self, fn):
        """Run ``fn`` in a later tick of the session's loop (now when not served)."""
        self._schedule(lambda: self._guard(fn))

    def _show_result_tab(self, r):
        self._show_result(r)
        self._show_tab(2)

    def _show_result(self, r):
        from workbench.viz.figures import (
            attitude_figures,
            convergence_figure,
            currents_figures,
            residual_figure,
            summary_html,
        )
        if r.case.method == "gnss":
            return self._show_gnss_result(r)
        pr = getattr(r, "problem", None)
        cols = r.case.panel_columns
        kind = "success" if r.floor_reached and not r.cancelled else "warning"
        head = pn.pane.Alert(f"{'Stopped by the user: ' if r.cancelled else ''}{html.escape(r.message)}",
                             alert_type=kind, sizing_mode="stretch_width")
        conv = convergence_figure(r.history, width=750)
        extra, key, frame = [], FIG_KEY, ""
        if pr is not None:      # method S: the samples, their smoothed series on the model grid
            t_raw, y_raw, model_raw = pr.samples.t, pr.y_raw, r.model_raw
            figs = currents_figures(t_raw, y_raw, cols, t_grid=pr.arc.t, y_smooth=pr.y,
                                    t_model=r.t, y_model=r.model_grid, width=375, height=200)
        else:                   # the free tumbler (its ArcFit): the arc's samples as read, the model at them
            f = r.fit
            t_raw, y_raw, model_raw = f.t, f.y, f.model
            figs = currents_figures(t_raw, y_raw, cols, t_model=f.t, y_model=f.model, width=375, height=200)
            key = "Black dots: measured samples (what the fit sees, not smoothed) · coloured line: model"
            frame = " (body relative to the Sun frame: the Sun on +Y, the rotation about it fixed, psi = 0)"
            conv.title.text = "convergence: J at the end of each continuation stage"
            conv.xaxis.axis_label = "stage"
            extra = [pn.pane.HTML(_panel_scales_html(r.to_json().get("panels", {})), width=420)]
        for j, fig in enumerate(figs):
            if not np.isfinite(y_raw[:, j]).any():
                fig.title.text += " (no data)"
        res = residual_figure(t_raw, y_raw - model_raw, cols, width=750)
        fa, fw = attitude_figures(r.t, r.q, r.omega_B, width=750)
        _hide_legends(figs)
        self._spans = []
        self._add_time_cursor(list(figs) + [res, fa, fw])
        try:
            # a result that is not drawn from an orbit arc gives its own scene
            self._set_view_data(r)
        except Exception:  # noqa: BLE001 - the 3-D view is optional
            log.exception("3-D view update failed")
        summary = [pn.pane.HTML(summary_html(r), width=480)] + extra
        if r.case.truth:
            rows = "".join(f"<tr><td>{html.escape(n)}</td><td style='text-align:right'>"
                           f"{_si_to_case(n, v):.6g}</td><td>{html.escape(PARAMETERS[n].unit)}</td></tr>"
                           for n, v in r.case.truth.items())
            summary.append(pn.pane.HTML(
                "<p style='margin-top:0'>The case's <b>[truth]</b> (synthetic data):</p>"
                "<table style='border-collapse:collapse' border='1' cellpadding='4'>"
                f"<tr><th>parameter</th><th>truth</th><th>unit</th></tr>{rows}</table>", width=260))
        self.result_pane.objects = [
            head,
            pn.pane.Markdown("### Estimated parameters (case-file units, 1-sigma)"),
            pn.Row(*summary),
            pn.pane.Markdown("### Measured vs model currents per panel"),
            pn.pane.Markdown(key, styles={"font-size": "12px"}),
            _grid(figs),
            pn.pane.Bokeh(res),
            pn.pane.Markdown(f"### Attitude history{frame}"),
            pn.pane.Bokeh(fa), pn.pane.Bokeh(fw),
            pn.pane.Bokeh(conv),
        ]
        for w in (self.w_dl_json, self.w_dl_csv, self.w_dl_toml):
            w.disabled = False

    def _show_gnss_result(self, r):
        """Result tab of a method-G fit: the axis estimates vs the fitted axis, sky plots."""
        from workbench.viz.figures import attitude_figures, convergence_figure, gnss_data_figures, summary_html
        kind = "success" if r.floor_reached and not r.cancelled else "warning"
        head = pn.pane.Alert(f"{'Stopped by the user: ' if r.cancelled else ''}{html.escape(r.message)}",
                             alert_type=kind, sizing_mode="stretch_width")
        sky, (fc, fn) = gnss_data_figures(r.problem, result=r, width=750)
        fa, fw = attitude_figures(r.t, r.q, r.omega_B, width=750)
        conv = convergence_figure(r.history, width=750)
        self._spans = []
        self._add_time_cursor([fc, fn, fa, fw])
        try:
            self._set_view_data(r)
        except Exception:  # noqa: BLE001 - the 3-D view is optional
            log.exception("3-D view update failed")
        self.result_pane.objects = [
            head, pn.pane.Markdown("### Estimated parameters (case-file units, 1-sigma)"),
            pn.pane.HTML(summary_html(r), width=600),
            pn.pane.Markdown("### Antenna axis: per-epoch estimates vs the fitted motion"),
            pn.pane.Bokeh(fc), pn.pane.Bokeh(fn),
            pn.pane.Markdown("### Lines of sight around the fitted antenna axis (azimuth 0: body X)"),
            pn.GridBox(*[pn.pane.Bokeh(f) for f in sky], ncols=2),
            pn.pane.Markdown("### Attitude history"), pn.pane.Bokeh(fa), pn.pane.Bokeh(fw), pn.pane.Bokeh(conv)]
        for w in (self.w_dl_json, self.w_dl_csv, self.w_dl_toml):
            w.disabled = False


# ---------------------------------------------------------------- Campaign tab


def quick_campaign_case(case):
    """The case on a 15-minute arc with a small DE (population 30, 25 generations,
    one DE run): a campaign that shows its histograms within minutes."""
    de = dataclasses.replace(case.de, population=30, max_generations=25, min_generations=5,
                             patience=10, restarts=1)
    return case.replace(duration_s=min(case.duration_s or 900.0, 900.0), de=de)


class CampaignSession:
    """A live Monte Carlo campaign of one browser session (no widgets).

    Runs :func:`workbench.campaign.run_campaign` (the library call of
    ``workbench montecarlo``) in a daemon thread on a local Dask cluster;
    the rows so far are handed over through a lock-protected slot
    (:meth:`drain`).
    """

    def __init__(self):
        self._lock = threading.Lock()
        self._thread = None
        self._cancel = threading.Event()
        self.client = None          # a distributed.Client to use instead of a new cluster (tests)
        self.out = None
        self._reset()

    def _reset(self):
        with self._lock:
            self._rows = None
            self._done = 0
            self._total = 0
            self._dashboard = None
            self._finished = False
            self._error = ""

    @property
    def running(self):
        return self._thread is not None and self._thread.is_alive()

    def start(self, case, runs, variants, workers=2, quick=True, notify=None):
        import tempfile

        from workbench.campaign import check_variants, study_case
        if self.running:
            raise InputError("a campaign is running: press Stop first", "campaign")
        if case is None:
            raise InputError("no case loaded", "campaign")
        case = quick_campaign_case(case) if quick else case
        study_case(case)
        if not variants:
            raise InputError("tick at least one model variant", "campaign")
        variants = check_variants(case, variants)
        if not 1 <= int(runs) <= 400:
            raise InputError(f"runs must be 1 .. 400, got {runs}", "campaign")
        self._reset()
        self._total = int(runs)
        self.out = Path(tempfile.mkdtemp(prefix="workbench-campaign-")) / "campaign.parquet"
        self._cancel = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(case, int(runs), variants, int(workers),
                                                                notify, self._cancel),
                                        name="workbench-campaign", daemon=True)
        self._thread.start()
        return self._thread

    def _run(self, case, runs, variants, workers, notify, cancel):
        from workbench.campaign import run_campaign

        def on_progress(p):
            with self._lock:
                self._rows, self._done, self._dashboard = p.rows, p.done, p.dashboard
            if notify:
                notify()
        try:
            run_campaign(case, runs, self.out, variants=variants, n_workers=workers, progress=False,
                         on_progress=on_progress, cancel=cancel, dashboard_address="127.0.0.1:0",
                         client=self.client)
        except Exception as e:  # noqa: BLE001 - shown on the page
            log.error("campaign failed:\n%s", traceback.format_exc())
            with self._lock:
                self._error = str(e) if isinstance(e, InputError) else f"{type(e).__name__}: {e}"
        finally:
            with self._lock:
                self._finished = True
            if notify:
                notify()

    def stop(self):
        self._cancel.set()

    def wait(self, timeout=None):
        if self._thread is not None:
            self._thread.join(timeout)
        return not self.running

    def drain(self):
        """The latest rows and state: dict(rows, done, total, dashboard, finished, error)."""
        with self._lock:
            return dict(rows=self._rows, done=self._done, total=self._total, dashboard=self._dashboard,
                        finished=self._finished, error=self._error)


#: What a campaign run does, per method (the Campaign tab's first line).
CAMPAIGN_INTRO = {
    "solar": ("Each run draws a random initial state (|w| <= 1 deg/s), simulates noise-free currents "
              "with albedo from the loaded case and fits them with each ticked model variant."),
    "gnss": ("Each run draws a random initial state (|w| <= 3 deg/s) on the published 1500 s arc, "
             "simulates the antenna-axis series of each ticked variant (the true axis with 15 deg "
             "3-sigma errors, or a simulated tracked-satellite log with the cone or least-squares "
             "estimator) and fits it by the two-step method."),
}


class CampaignTab:
    """The Campaign tab: a small Monte Carlo campaign with histograms filling in live."""

    def __init__(self, app):
        from workbench.campaign import SOLAR_VARIANTS
        self.app = app
        self.session = CampaignSession()
        self.w_runs = pn.widgets.IntInput(label="runs", value=8, start=1, end=400, width=100)
        self.w_workers = pn.widgets.IntInput(label="worker processes", value=min(2, os.cpu_count() or 1),
                                             start=1, end=os.cpu_count() or 1, width=130)
        self.w_variants = pn.widgets.CheckBoxGroup(label="variants", value=["albedo", "no-albedo"],
                                                   options=list(SOLAR_VARIANTS), inline=True)
        self.w_quick = pn.widgets.Checkbox(label="quick look: 15-min arc, population 30, 25 generations",
                                           value=True)
        self.w_start = pn.widgets.Button(label="Run campaign", color="primary", width=140)
        self.w_stop = pn.widgets.Button(label="Stop", color="warning", width=90, disabled=True)
        self.w_download = pn.widgets.FileDownload(callback=self._download, filename="campaign.parquet",
                                                  label="Results (Parquet)", width=180, disabled=True)
        self.status = pn.pane.Markdown(CAMPAIGN_INTRO["solar"], sizing_mode="stretch_width")
        self._method = "solar"
        self.table = pn.pane.HTML("", sizing_mode="stretch_width")
        self.plots = pn.Column(sizing_mode="stretch_width")
        self.w_start.on_click(lambda e: self.app._guard(self._on_start))
        self.w_stop.on_click(lambda e: self.session.stop())
        self.panel = pn.Column(
            pn.Row(self.w_runs, self.w_workers, self.w_start, self.w_stop, self.w_download),
            self.w_variants, self.w_quick, self.status, self.table, self.plots,
            sizing_mode="stretch_width")

    def show_case(self, case):
        """Offer the variants of the loaded case's study (method S or G)."""
        from workbench.campaign import study_for
        if case is None or case.method == self._method or self.session.running:
            return
        try:
            study = study_for(case)
        except InputError:
            return          # a model without a study: the Run button says so
        self._method = case.method
        self.w_variants.param.update(options=list(study.variants), value=list(study.default_variants))
        self.status.object = CAMPAIGN_INTRO.get(case.method, "")

    def _on_start(self):
        self.session.start(self.app.session.case, self.w_runs.value, list(self.w_variants.value),
                           workers=self.w_workers.value, quick=self.w_quick.value, notify=self._notify)
        self.w_start.disabled = True
        self.w_stop.disabled = False
        self.status.object = "Starting the local Dask cluster ..."
        self.plots.objects = []
        self.table.object = ""

    def _notify(self):
        # from the campaign thread: schedule the page update on the session's loop
        self.app._schedule(lambda: self.app._guard(self.refresh))

    def _download(self):
        out = self.session.out
        return io.BytesIO(out.read_bytes()) if out and out.exists() else io.BytesIO(b"")

    def refresh(self):
        """Show the rows so far: the numbers and one histogram grid per variant."""
        from bokeh.layouts import gridplot

        from workbench.campaign import comparison, summarise
        from workbench.viz.figures import PANEL_COLORS, campaign_histogram_figures, campaign_table_html
        st = self.session.drain()
        df = st["rows"]
        dash = f" Dask dashboard: {st['dashboard']}" if st["dashboard"] else ""
        state = "finished" if st["finished"] else "running"
        self.status.object = f"**{st['done']} of {st['total']} runs done** ({state}).{dash}"
        if st["error"]:
            self.app._show_error(st["error"])
        if df is not None and len(df):
            self.table.object = campaign_table_html(summarise(df), comparison(df))
            self.plots.objects = [
                pn.Column(pn.pane.Markdown(f"#### {v} ({len(d)} runs)"),
                          pn.pane.Bokeh(gridplot(campaign_histogram_figures(d, width=260, height=200,
                                                                            color=PANEL_COLORS[i % 10]),
                                                 ncols=4)))
                for i, (v, d) in enumerate(df.groupby("variant", sort=False))]
            self.w_download.disabled = False
        if st["finished"]:
            self.w_start.disabled = False
            self.w_stop.disabled = True


def build_page():
    """The page of one session (called by ``panel serve`` per session)."""
    release_memory()        # what closed sessions left behind
    warn_if_allocator_untuned(log)
    app = ReconApp()
    n = register_session(app)
    if log.isEnabledFor(logging.INFO):
        mem = memory_figures()
        log.info("new session: %d app sessions alive; memory: RSS %.1f MB, malloc used %.1f MB, "
                 "malloc free %.1f MB, Python blocks %d, traced %.2f MB", n, mem["rss_mb"],
                 mem["malloc_used_mb"], mem["malloc_free_mb"], mem["python_blocks"], mem["traced_mb"])
    return app.template()


pn.extension("tabulator", notifications=True)

if pn.state.served:
    build_page().servable(title="Attitude reconstruction workbench")
