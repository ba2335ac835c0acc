"""One browser session's case, telemetry, fit and result (no widgets).

Every user-input problem raises :class:`~workbench.core.errors.InputError`;
the page shows it. Edits are applied to the case's TOML document
(:func:`~workbench.io.case.case_to_dict`) and read back with
:func:`~workbench.io.case.case_from_dict`, so every setting is validated by
the same code as a case file and the downloaded TOML reproduces the run. The
fit runs as a :class:`~workbench.app.jobs.BackgroundJob` and hands its
progress over through a lock-protected buffer (:meth:`FitSession.drain`).
"""

import dataclasses
import io
import json
import threading
import time
import tomllib
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pandas as pd

from workbench import methods
from workbench.app.config import (
    ALLOWED_DIRS,
    DATA,
    DEFAULT_CASE,
    MAX_UPLOAD_MB,
    MODEL_INTERVAL_S,
    TUMBLER_DE_KEYS,
    bundled_cases,
)
from workbench.app.jobs import BackgroundJob, log
from workbench.app.session_file import SavedTelemetry, read_session, write_session
from workbench.core.constellations import load_constellations
from workbench.core.errors import InputError
from workbench.fit.results import attitude_history_csv
from workbench.io.case import PARAMETER_ORDER, PARAMETERS, case_from_dict, case_to_dict, dump_case, load_case
from workbench.io.telemetry import max_input_bytes, read_birds_csv, read_gnss_log, read_telemetry_csv
from workbench.methods import current_limits, method_of, settings_from_case
from workbench.methods.export import result_aem
from workbench.methods.joint import JointData, currents_part
from workbench.methods.registry import GNSS, JOINT
from workbench.methods.restore import restorable, restore_result
from workbench.methods.solar import compare_sun_vectors

#: What a method's telemetry file is, for the message when a loaded file is not one.
TELEMETRY_KINDS = {"gnss": "a tracked-satellite log (columns time, tracked)",
                   "solar": "a telemetry CSV of panel currents"}


def number(x):
    """A table cell as a plain float (NaN when blank or not a number)."""
    try:
        return float(x)
    except (TypeError, ValueError):
        return float("nan")


def is_tumbler(case):
    """Whether ``case`` is fitted by the free-tumbler model (its own parameters, settings and progress)."""
    return method_of(case).name == "tumbler"


def looks_like_birds(data):
    """Whether uploaded bytes start like a BIRDS-3 export (its ``Time Stamp`` column in the header)."""
    head = bytes(data[:4096]).decode("utf-8", "replace").lstrip("\ufeff").splitlines()
    return bool(head) and "time stamp" in head[0].lower()


def _with_normals(case, telemetry):
    """A BIRDS session with the case's panel normals (the Panels table); other telemetry as is."""
    if getattr(telemetry, "normals_B", None) is None:
        return telemetry
    return dataclasses.replace(telemetry, normals_B=np.asarray(case.panels, dtype=float))


def _is_log(tel):
    """Whether read telemetry is a tracked-satellite log (it has no currents)."""
    return not hasattr(tel, "currents")


def _log_frame(log):
    return pd.DataFrame({"time (UTC)": pd.Series(log.utc()).dt.strftime("%Y-%m-%d %H:%M:%S"),
                         "n tracked": [len(r) for r in log.tracked],
                         "tracked": [" ".join(r) for r in log.tracked]})


def _summary(tel):
    """One read file in a line: its source, size and span."""
    t0 = tel.epoch.strftime("%Y-%m-%d %H:%M:%S")
    span = (tel.t_s[-1] - tel.t_s[0]) / 60.0
    if _is_log(tel):
        n = sum(len(r) for r in tel.tracked) / len(tel.tracked)
        return (f"{tel.source}: {len(tel.t_s)} epochs, {len(tel.ids())} satellites, "
                f"{n:.1f} tracked on average, from {t0} UTC over {span:.1f} min")
    return (f"{tel.source}: {len(tel.t_s)} samples x {len(tel.columns)} panels, "
            f"from {t0} UTC over {span:.1f} min")


def _size(tel):
    if _is_log(tel):
        return f"{len(tel.t_s)} epochs of tracked GNSS satellites"
    return f"{len(tel.t_s)} samples x {len(tel.columns)} panels"


def _read_case_file(path):
    """The bytes of a file a case names, within the readers' size limit (checked before reading)."""
    size = Path(path).stat().st_size
    if size > max_input_bytes():
        raise InputError(f"the file is {size / 2**20:.0f} MB, more than the "
                         f"{max_input_bytes() / 2**20:.0f} MB limit (WORKBENCH_MAX_INPUT_MB)", Path(path).name)
    return Path(path).read_bytes()


class Snapshot:
    """What the worker produced since the last :meth:`FitSession.drain`."""

    __slots__ = ("history", "progress", "model", "sun", "problem", "finished", "status", "error", "result")

    def __init__(self, **kw):
        for k in self.__slots__:
            setattr(self, k, kw[k])


class FitSession(BackgroundJob):
    """One browser session's case, telemetry, run and result."""

    thread_name = "workbench-fit"
    label = "fit"
    failure_prefix = "the fit failed: "

    def __init__(self, max_upload_mb=MAX_UPLOAD_MB):
        super().__init__()
        self.max_upload_bytes = int(max_upload_mb * 1024 * 1024)
        self.base_case = None      # as loaded
        self.case = None           # as edited (validated)
        self.case_label = ""
        self.telemetry = None
        self.telemetry_bytes = None
        self.telemetry_name = None
        self.telemetry_uploaded = False
        # method S+G's second file, the tracked-satellite log ([gnss].log); kept over method
        # switches so that a log the user uploaded is there again when S+G is picked again
        self.log_bytes = None
        self.log_name = None
        self.log_uploaded = False
        # method S+G: the two files as read (either None until it is loaded)
        self.parts = (None, None)
        # what a method switch set aside for a switch back (the [gnss] table, method S+G's currents)
        self._aside = {}
        self.problem = None
        self.result = None
        self.status = "idle"       # idle | running | done | cancelled | error
        self.error = ""
        self.run_case = None
        self.started_utc = None    # when the last run started (aware UTC datetime)
        self.per_stage_progress = False
        self._lock = threading.Lock()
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
            data, name, uploaded = _read_case_file(f), Path(f).name, False
        elif self.telemetry_bytes is not None:
            # keep the user's upload when the new case names no readable file
            data = self.telemetry_bytes
        log = self._case_log(case)
        parts = (None, None)
        if method_of(case) is JOINT:
            telemetry, parts = self._read_joint(case, data, name, *log[:2])
        elif data is not None:
            telemetry = self._read_telemetry(data, name, case)
        # commit: only now does the session change
        self.base_case = case
        self.case = case
        self.case_label = label
        self.problem = None
        self.telemetry, self.telemetry_bytes = telemetry, data
        self.telemetry_name, self.telemetry_uploaded = name, uploaded
        self.log_bytes, self.log_name, self.log_uploaded = log
        self.parts = parts
        self._aside = {}
        self.forget_result()

    def _case_log(self, case):
        """The tracked-satellite log of a method-S+G case: ``(bytes, name, uploaded)`` of its
        ``[gnss].log`` when that file exists, else the log the user uploaded (as for the telemetry)."""
        f = case.gnss_log if method_of(case) is JOINT else None
        if f is not None and Path(f).is_file():
            return _read_case_file(f), Path(f).name, False
        return self.log_bytes, self.log_name, self.log_uploaded

    def forget_result(self):
        """The inputs are new: the last run's result is not of them (the page keeps it in its history)."""
        self.result = None
        self.status = "idle"
        self.error = ""

    def set_method(self, method):
        """Switch the case between the methods of the registry that read their
        own kind of file (the method's default parameters; the loaded file is
        re-read in the new format).

        Method S+G reads method S's currents and method G's log: switching to it
        from G makes G's file its log (and from S+G to G the log G's file); the
        ``[gnss]`` table and the currents method G does not read are set aside
        for a switch back, so nothing loaded is lost.
        """
        self._require_idle()
        doc = case_to_dict(self.base_case)
        old = doc["case"].get("method")
        if old == method:
            return
        doc["case"]["method"] = method
        doc.pop("parameters", None)
        tel = doc.setdefault("telemetry", {})
        gnss = doc.pop("gnss", None)
        if gnss is not None:
            self._aside["gnss"] = dict(gnss)
        else:       # from method S: the table of the last G or S+G case, if any
            gnss = dict(self._aside.get("gnss", {}))
        to_joint_from_g = method == JOINT.name and old == GNSS.name
        to_g_from_joint = method == GNSS.name and old == JOINT.name
        if to_joint_from_g:
            if "file" in tel:
                gnss["log"] = tel.pop("file")      # method G's file is S+G's second one
            if self._aside.get("currents_file"):
                tel["file"] = self._aside["currents_file"]
        elif to_g_from_joint:
            self._aside["currents_file"] = tel.pop("file", None)
            if "log" in gnss:
                tel["file"] = gnss["log"]          # S+G's log is method G's one file
        if method != JOINT.name:
            gnss.pop("log", None)                   # only S+G reads a second file
        if method in (GNSS.name, JOINT.name) and gnss:
            doc["gnss"] = gnss
        case = case_from_dict(doc, source="method switch", base_dir=self.base_case.base_dir,
                              allowed_dirs=ALLOWED_DIRS)
        self.base_case = case
        self.case = case
        self.problem = None
        self.forget_result()
        if to_joint_from_g:
            # the loaded log moves to the log's slot; the currents set aside come back
            self.log_bytes, self.log_name, self.log_uploaded = \
                self.telemetry_bytes, self.telemetry_name, self.telemetry_uploaded
            self.telemetry_bytes, self.telemetry_name, self.telemetry_uploaded = \
                self._aside.pop("currents", (None, None, False))
        elif to_g_from_joint:
            self._aside["currents"] = self.telemetry_bytes, self.telemetry_name, self.telemetry_uploaded
            self.telemetry_bytes, self.telemetry_name, self.telemetry_uploaded = \
                self.log_bytes, self.log_name, self.log_uploaded
        self.telemetry, self.parts = None, (None, None)
        if method == JOINT.name:
            self._parse_joint(case, method)
        elif self.telemetry_bytes is not None:
            try:
                self._parse_telemetry(case)
            except InputError as e:
                self.telemetry = None
                what = TELEMETRY_KINDS.get(method, "its telemetry")
                raise InputError(f"method {method} needs {what}; the loaded file is not one ({e.message})",
                                 self.telemetry_name) from None

    def _parse_joint(self, case, method):
        """Read the two files of a method-S+G case after a method switch; a file that is not
        of its kind is left out of the fit (its bytes stay) and named."""
        currents = log = None
        problems = []
        if self.telemetry_bytes is not None:
            try:
                currents = self._read_telemetry(self.telemetry_bytes, self.telemetry_name, case)
            except InputError as e:
                problems.append((TELEMETRY_KINDS["solar"], e.message, self.telemetry_name))
        if self.log_bytes is not None:
            try:
                log = self._read_log(self.log_bytes, self.log_name, case)
            except InputError as e:
                problems.append((TELEMETRY_KINDS["gnss"], e.message, self.log_name))
        self.parts = (currents, log)
        self.telemetry = JointData(currents, log) if currents is not None and log is not None else None
        if problems:
            what, message, name = problems[0]
            raise InputError(f"method {method} needs {what}; the loaded file is not one ({message})", name)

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
        """Read an uploaded telemetry CSV (bytes) with the case's columns (method S+G: its
        currents; :meth:`load_log` its log)."""
        self._require_idle()
        if data is None or len(data) == 0:
            raise InputError("the uploaded file is empty", filename, "row 1")
        self._check_size(data, filename)
        old = self.telemetry, self.telemetry_bytes, self.telemetry_name, self.telemetry_uploaded, self.parts
        self.telemetry_bytes, self.telemetry_name, self.telemetry_uploaded = bytes(data), filename, True
        try:
            self._parse_telemetry()
        except InputError as e:
            self.telemetry, self.telemetry_bytes, self.telemetry_name, self.telemetry_uploaded, self.parts = old
            if self.case.telemetry_format != "birds" and looks_like_birds(data):
                raise InputError(f"{e.message}; it looks like a BIRDS-3 export: pick the bundled case "
                                 f"birds-uguisu (the free tumbler) first, then upload it", e.source,
                                 e.where) from None
            raise
        self.problem = None
        self.forget_result()

    def load_log(self, data, filename="gnss_log.csv"):
        """Read an uploaded tracked-satellite log (bytes), the second file of method S+G.

        On any error nothing changes (the log and the currents loaded before stay)."""
        self._require_idle()
        if method_of(self.case) is not JOINT:
            raise InputError(f"method {self.case.method} reads one file: upload it as the telemetry",
                             filename)
        if data is None or len(data) == 0:
            raise InputError("the uploaded file is empty", filename, "row 1")
        self._check_size(data, filename)
        log = self._read_log(bytes(data), filename, self.case)
        self.log_bytes, self.log_name, self.log_uploaded = bytes(data), filename, True
        self.parts = (self.parts[0], log)
        self.telemetry = JointData(self.parts[0], log) if self.parts[0] is not None else None
        self.problem = None
        self.forget_result()

    def _parse_telemetry(self, case=None):
        case = case or self.case
        if method_of(case) is JOINT:
            self.telemetry, self.parts = self._read_joint(case, self.telemetry_bytes, self.telemetry_name,
                                                          self.log_bytes, self.log_name)
            return
        self.telemetry = self._read_telemetry(self.telemetry_bytes, self.telemetry_name, case)

    @classmethod
    def _read_joint(cls, case, data, name, log_data, log_name):
        """Method S+G's ``(JointData or None, (currents, log))`` from the two files' bytes
        (either may be None: not loaded yet)."""
        currents = None if data is None else cls._read_telemetry(data, name, case)
        log = None if log_data is None else cls._read_log(log_data, log_name, case)
        joint = JointData(currents, log) if currents is not None and log is not None else None
        return joint, (currents, log)

    @staticmethod
    def _read_log(data, name, case):
        """A tracked-satellite log from bytes, its satellites checked against the case's
        constellations (at ``[case].start``, else the log's own first epoch)."""
        epoch = case.start
        if epoch is None:
            epoch = read_gnss_log(io.BytesIO(data), time_column=case.time_column, source=name).epoch
        known = load_constellations(case.constellations, epoch).ids
        return read_gnss_log(io.BytesIO(data), time_column=case.time_column, epoch=case.start,
                             known_ids=known, source=name)

    @classmethod
    def _read_telemetry(cls, data, name, case):
        """Telemetry (methods S and S+G: the currents), a BIRDS export
        (``[telemetry].format = "birds"``) or tracked-satellite log (method G) from bytes."""
        if case.telemetry_format == "birds":
            return read_birds_csv(io.BytesIO(data), panels=case.panel_columns, source=name)
        if method_of(case) is GNSS:
            return cls._read_log(data, name, case)
        return read_telemetry_csv(io.BytesIO(data), case.panel_columns, time_column=case.time_column,
                                  epoch=case.start, source=name, **current_limits(case))

    # ---------------------------------------------------------------- tables

    def method(self, case=None):
        """The registered method of the case (:func:`workbench.methods.method_of`)."""
        return method_of(case or self.case)

    def model_parameters(self, case=None):
        """Name -> Parameter as the case's model uses them: the case's own, or
        the free tumbler's (:func:`workbench.methods.model_parameters`: psi
        fixed at 0, no p or k_a)."""
        case = case or self.case
        if is_tumbler(case):
            return methods.model_parameters(case)
        return case.parameters

    def free_names(self, case=None):
        """The parameters the fit estimates (of :meth:`model_parameters`)."""
        return [n for n, p in self.model_parameters(case).items() if not p.fixed]

    def parameter_frame(self, case=None):
        """The parameter table in the case file's units."""
        params = self.model_parameters(case)
        unused = self.method(case).unused_parameters
        rows = []
        for n in PARAMETER_ORDER:
            if n in unused:
                continue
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
        if is_tumbler(case):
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
            doc["parameters"] = self._parameter_table(parameters)
        if panels is not None:
            sc = doc["spacecraft"]
            sc["panels"] = [[number(r.nx), number(r.ny), number(r.nz)] for r in panels.itertuples()]
            sc["imax_a"] = [number(v) for v in panels["Imax_A"]]
            sc["panel_columns"] = [str(c).strip() for c in panels["column"]]
        if de:
            de = dict(de)
            if is_tumbler(self.base_case):
                doc.setdefault("tumbler", {}).update({k: de.pop(k) for k in TUMBLER_DE_KEYS if k in de})
            doc["de"].update(de)
        if model:
            doc["model"].update(model)
        if arc:
            for k in ("duration_s", "step_s"):
                if arc.get(k) is not None:
                    doc["case"][k] = number(arc[k])
            if arc.get("max_gap_s") is not None:
                doc["telemetry"]["max_gap_s"] = number(arc["max_gap_s"])
        if self.telemetry_uploaded and self.telemetry_name:
            # the TOML download then names the uploaded file (placed beside it)
            doc["telemetry"]["file"] = self.telemetry_name
        if self.method(self.base_case) is JOINT and self.log_uploaded and self.log_name:
            doc.setdefault("gnss", {})["log"] = self.log_name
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

    @staticmethod
    def _parameter_table(parameters):
        """``[parameters]`` of a case TOML from the parameter table (case units)."""
        ptab = {}
        for _, row in parameters.iterrows():
            name = str(row["parameter"])
            if bool(row["estimate"]):
                ptab[name] = {"bounds": [number(row["lower"]), number(row["upper"])]}
            else:
                ptab[name] = {"value": number(row["value"])}
        return ptab

    # ---------------------------------------------------------------- data

    def prepare(self):
        """Build (and keep) the problem: smoothed series and the arc (the free
        tumbler: its ``(Session, ArcProblem)``)."""
        if self.telemetry is None:
            raise InputError(f"no telemetry loaded: upload {self.missing()}", "telemetry")
        self.problem = methods.build_problem(self.case, _with_normals(self.case, self.telemetry))
        return self.problem

    def telemetry_frame(self):
        """The telemetry as read: UTC time and the currents (A), or the tracked ids
        (method S+G: its currents; :meth:`log_frame` its log)."""
        tel = self.parts[0] if self.method() is JOINT else self.telemetry
        if _is_log(tel):
            return _log_frame(tel)
        df = pd.DataFrame(tel.currents, columns=list(tel.columns))
        df.insert(0, "time (UTC)", pd.Series(tel.utc()).dt.strftime("%Y-%m-%d %H:%M:%S"))
        return df

    def log_frame(self):
        """Method S+G: its tracked-satellite log as read (UTC time, count and ids of the tracked)."""
        return _log_frame(self.parts[1])

    def missing(self):
        """What is still to load before a fit can run, in words ("" when nothing)."""
        if self.case is not None and self.method() is JOINT:
            what = [w for w, part in zip(("the panel currents", "the tracked-satellite log"), self.parts,
                                         strict=True) if part is None]
            return " and ".join(what)
        return "" if self.telemetry is not None else "a telemetry CSV"

    def telemetry_names(self):
        """The loaded file names in words (method S+G: both)."""
        if self.case is not None and self.method() is JOINT and self.log_name:
            return f"{self.telemetry_name} and {self.log_name}"
        return str(self.telemetry_name)

    def telemetry_summary(self):
        if self.case is not None and self.method() is JOINT:
            (currents, log), words = self.parts, []
            words.append(_summary(currents) if currents is not None else "no panel currents loaded")
            words.append(_summary(log) if log is not None else "no tracked-satellite log loaded")
            return "; ".join(words)
        if self.telemetry is None:
            return "no telemetry loaded"
        return _summary(self.telemetry)

    def telemetry_size(self):
        """How much telemetry there is, in words (for the status line)."""
        tel = self.telemetry
        if isinstance(tel, JointData):
            return f"{_size(tel.currents)} and {_size(tel.log)}"
        return _size(tel)

    # ---------------------------------------------------------------- the run

    def _require_idle(self):
        if self.running:
            raise InputError("a fit is running: press Stop first", "session")

    def _reset_buffer(self):
        with self._lock:
            self._history = []
            self._progress = None
            self._model = None
            self._sun = None
            self._sun_series = None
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
            raise InputError(f"no telemetry loaded: upload {self.missing()} or pick a bundled case",
                             "telemetry")
        if not self.free_names():
            raise InputError("every parameter is fixed: tick 'estimate' for at least one",
                             "parameter table")
        self._reset_buffer()
        self.result = None
        self.error = ""
        self.status = "running"
        self.run_case = self.case
        self.started_utc = datetime.now(UTC)
        # the free tumbler reports once per continuation stage (one entry of its history each)
        self.per_stage_progress = is_tumbler(self.case)
        return self.launch(self._fit, self.case, self.telemetry, notify=notify)

    def _fit(self, case, telemetry, cancel):
        telemetry = _with_normals(case, telemetry)
        problem = methods.build_problem(case, telemetry)
        series = None
        solar = currents_part(problem)
        if solar is not None:
            try:
                # the Sun directions the lit panels give, drawn live against the current best's
                series = solar.sun_series()
            except Exception:  # noqa: BLE001 - the live plot is optional
                log.exception("live Sun-vector series failed")
        with self._lock:
            self._new_problem = problem
            self._sun_series = series if series is not None and series.n else None
        self.problem = problem
        self.ping()
        if is_tumbler(case):
            # the free tumbler builds its own problem from the telemetry
            return methods.reconstruct(case, telemetry, on_generation=self._on_generation, cancel=cancel)
        return methods.reconstruct(case, on_generation=self._on_generation, cancel=cancel, problem=problem)

    def on_result(self, result):
        self.result = result
        self.status = "cancelled" if result.cancelled else "done"

    def on_error(self, message):
        self.error = message
        self.status = "error"

    def on_end(self):
        with self._lock:
            self._finished = True

    def _on_generation(self, p):
        model = sun = None
        now = time.monotonic()
        problem = currents_part(self.problem)
        # every report of a stage other than DE's generations (a few per run): each moves the best
        due = now - self._last_model_t >= MODEL_INTERVAL_S or p.stage != "de"
        if due and problem is not None and p.best:
            self._last_model_t = now
            # called in the fit's own thread: the drawing's model calls are not the fit's evaluations
            evaluations = problem.evaluations
            try:
                x = problem.pmap.vector(p.best)
                model = problem.grid_currents(x[None, :])[0]
                if self._sun_series is not None:
                    sun = compare_sun_vectors(problem, self._sun_series, x)
            except Exception:  # noqa: BLE001 - the live plot is optional
                log.exception("live model currents failed")
            finally:
                problem.evaluations = evaluations
        with self._lock:
            if p.stage == "de" or self.per_stage_progress:
                self._generation += 1
                self._history.append((self._generation, float(p.best_J)))
            self._progress = p
            if model is not None:
                self._model = model
            if sun is not None:
                self._sun = sun
        self.ping()

    def drain(self):
        """Everything new since the last call (thread-safe)."""
        with self._lock:
            snap = Snapshot(history=self._history, progress=self._progress, model=self._model, sun=self._sun,
                            problem=self._new_problem, finished=self._finished,
                            status=self.status, error=self.error, result=self.result)
            self._history = []
            self._model = None
            self._sun = None
            self._new_problem = None
            self._finished = False
        return snap

    # ---------------------------------------------------------------- downloads

    def result_json(self):
        doc = self.result.to_json()      # already plain JSON (non-finite -> null)
        return json.dumps(doc, indent=1, allow_nan=False) + "\n"

    def history_csv(self):
        return attitude_history_csv(self.result)

    def aem_text(self):
        """The result as a CCSDS AEM (relative to GCRS; the free tumbler in its own frame)."""
        return result_aem(self.result.to_json())

    def case_toml(self):
        case = self.run_case or self.case
        head = [f"# Case written by the workbench app for '{case.name}'.",
                "# Reproduce the run with:  workbench reconstruct case.toml"]
        if case.telemetry_file is not None:
            head.append(f"# (the telemetry file {Path(case.telemetry_file).name} must lie beside this file)")
        if case.gnss_log is not None:
            head.append(f"# (and the tracked-satellite log {Path(case.gnss_log).name})")
        return "\n".join(head) + "\n\n" + dump_case(case)

    # ---------------------------------------------------------------- session files
    # (the runs are kept by workbench.app.run_history; the file format is
    # workbench.app.session_file's)

    def case_folder(self):
        """The case's folder under the bundled data (``"aist-like"``), where its
        relative file names resolve; None when it lies elsewhere."""
        if self.case is None:
            return None
        try:
            return self.case.base_dir.resolve().relative_to(Path(DATA).resolve()).as_posix()
        except ValueError:
            return None

    def session_file(self, runs):
        """The text of a session file: the case as edited, the telemetry and ``runs``
        (:func:`workbench.app.session_file.write_session`)."""
        if self.case is None:
            raise InputError("no case loaded: nothing to save", "session")
        tel = log = None
        if self.telemetry_bytes is not None:
            tel = SavedTelemetry(self.telemetry_name or "telemetry.csv", self.telemetry_bytes,
                                 self.telemetry_uploaded)
        if self.method() is JOINT and self.log_bytes is not None:
            log = SavedTelemetry(self.log_name or "gnss_log.csv", self.log_bytes, self.log_uploaded)
        return write_session(dump_case(self.case), list(runs), tel, self.case_folder(), gnss_log=log)

    def run_log(self, case):
        """``log_name`` and ``log_bytes`` of a run of ``case`` for the run history: method
        S+G's tracked-satellite log (none for the other methods)."""
        if method_of(case) is JOINT and self.log_bytes is not None:
            return {"log_name": self.log_name, "log_bytes": self.log_bytes}
        return {}

    def load_session_file(self, data, filename="session.wbsession.json", uploaded=True):
        """Restore the case, the telemetry and the runs of a session file.

        The case and the telemetry go through the loaders of a case TOML and
        of an upload, so every setting is validated as usual. Each run's
        result is rebuilt by evaluating the model at its saved estimate on
        the telemetry it fitted (:func:`workbench.methods.restore.restore_result`);
        a run of a method that cannot be restored keeps its saved numbers.
        On any error nothing changes. ``uploaded=False``: the file is the
        server's own (a theme switch's), not held to the upload limit.

        Returns
        -------
        list of workbench.app.run_history.Run
        """
        self._require_idle()
        if data is None or len(data) == 0:
            raise InputError("the uploaded file is empty", filename)
        if uploaded:
            self._check_size(data, filename)
        doc = read_session(data, filename)
        base = self._session_base(doc.case_folder, filename)
        trial = FitSession()
        trial.max_upload_bytes = self.max_upload_bytes
        trial._set_case(self._session_case(doc.case_toml, base, f"{filename}, case.toml"), f"session {filename}")
        if doc.gnss_log is not None and trial.method() is JOINT:
            trial.load_log(doc.gnss_log.data, doc.gnss_log.name)
            trial.log_uploaded = doc.gnss_log.uploaded
        if doc.telemetry is not None:
            trial.load_telemetry(doc.telemetry.data, doc.telemetry.name)
            trial.telemetry_uploaded = doc.telemetry.uploaded
        for i, run in enumerate(doc.runs):
            where = f"runs[{i}]"
            run.case = self._session_case(run.case_toml, base, f"{filename}, {where}.case_toml")
            case = run.case
            if run.result_doc is None or not restorable(case):
                continue
            if run.telemetry_bytes is None:
                raise InputError("a run to show again needs the telemetry it fitted", filename,
                                 f"key {where}.telemetry_sha256")
            if method_of(case) is JOINT:
                if run.log_bytes is None:
                    raise InputError("a run of method S+G to show again needs the tracked-satellite log it "
                                     "fitted", filename, f"key {where}.gnss_log_sha256")
                tel = self._read_joint(case, run.telemetry_bytes, run.telemetry_name, run.log_bytes,
                                       run.log_name)[0]
            else:
                tel = _with_normals(case, self._read_telemetry(run.telemetry_bytes, run.telemetry_name, case))
            run.result = restore_result(case, tel, run.result_doc, source=filename, where=f"{where}.result")
        # commit: only now does the session change
        for k in ("base_case", "case", "case_label", "telemetry", "telemetry_bytes", "telemetry_name",
                  "telemetry_uploaded", "log_bytes", "log_name", "log_uploaded", "parts"):
            setattr(self, k, getattr(trial, k))
        self._aside = {}
        self.problem = None
        self.result = None
        self.run_case = None
        self.status = "idle"
        self.error = ""
        return doc.runs

    @staticmethod
    def _session_base(folder, filename):
        """The folder a session file's relative file names resolve in."""
        if folder is None:
            return DATA / DEFAULT_CASE
        base = (Path(DATA) / folder).resolve()
        if Path(folder).is_absolute() or ".." in Path(folder).parts or not base.is_dir():
            raise InputError(f"{folder!r} is not a folder of the bundled data here", filename, "key case.folder")
        return base

    @staticmethod
    def _session_case(text, base, source):
        """A case from a session file's TOML text, read like a case file."""
        try:
            doc = tomllib.loads(text)
        except tomllib.TOMLDecodeError as e:
            raise InputError(f"invalid TOML: {e}", source) from None
        return case_from_dict(doc, source=source, base_dir=base, allowed_dirs=ALLOWED_DIRS)

    def show_run(self, result, run_case, started_utc=None):
        """Make a kept run's result the session's (the Result tab's downloads are of it)."""
        self._require_idle()
        self.result = result
        self.run_case = run_case
        self.started_utc = started_utc
        self.status = "cancelled" if result.cancelled else "done"
