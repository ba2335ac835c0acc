"""The session file: a browser session's case, telemetry and runs in one JSON file (pure, no widgets).

:func:`write_session` makes the text of a ``*.wbsession.json`` file;
:func:`read_session` reads it back, checking every key it needs, and raises
:class:`~workbench.core.errors.InputError` naming the file and the key (the
settings in it are validated later, by the loaders of the session). The
format is in ``docs/formats.md`` (the session file).
"""

import base64
import binascii
import dataclasses
import hashlib
import json
import math
from datetime import UTC, datetime

from workbench import __version__
from workbench.app.run_history import FAILED, FINISHED, NOT_AT_FLOOR, STOPPED, Run
from workbench.core.errors import InputError

#: The ``format`` key of every session file.
FORMAT = "workbench-session"
#: The version this workbench writes and reads.
VERSION = 1
#: The file name the app offers.
FILENAME = "session.wbsession.json"
STATUSES = (FINISHED, STOPPED, NOT_AT_FLOOR, FAILED)


@dataclasses.dataclass
class SavedTelemetry:
    """The session's telemetry file as saved."""

    name: str
    data: bytes
    uploaded: bool


@dataclasses.dataclass
class SessionDoc:
    """A session file as read (:func:`read_session`); the runs without a result object."""

    case_toml: str
    case_folder: str | None
    telemetry: SavedTelemetry | None
    runs: list
    source: str
    #: method S+G: the session's tracked-satellite log beside the currents
    gnss_log: SavedTelemetry | None = None


def _sha(data):
    return hashlib.sha256(data).hexdigest()


def _number(x):
    """A float for JSON (None when not finite, as in the result JSON)."""
    return float(x) if x is not None and math.isfinite(x) else None


def write_session(case_toml, runs, telemetry=None, case_folder=None, gnss_log=None):
    """The text of a session file.

    Parameters
    ----------
    case_toml : str
        The session's case (``dump_case``).
    runs : iterable of Run
        The run history, oldest first.
    telemetry : SavedTelemetry, optional
        The session's telemetry file.
    case_folder : str, optional
        The case's folder under the bundled data (its relative file names
        resolve there when loaded), e.g. ``"aist-like"``.
    gnss_log : SavedTelemetry, optional
        Method S+G: the session's tracked-satellite log (its second file).

    Returns
    -------
    str
    """
    files: dict[str, dict] = {}

    def keep(name, data):
        if data is None:
            return None
        h = _sha(data)
        files.setdefault(h, {"name": name, "sha256": h, "base64": base64.b64encode(data).decode("ascii")})
        return h

    doc = {"format": FORMAT, "version": VERSION, "workbench_version": __version__,
           "saved_utc": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
           "case": {"toml": case_toml, "folder": case_folder}, "telemetry": None}
    for key, saved in (("telemetry", telemetry), ("gnss_log", gnss_log)):
        if saved is not None:
            doc[key] = {"name": saved.name, "uploaded": bool(saved.uploaded), "sha256": keep(saved.name, saved.data)}
        elif key == "gnss_log":
            doc[key] = None
    doc["runs"] = [{"number": r.number, "case_name": r.case_name, "method": r.method,
                    "started_utc": r.started_utc.astimezone(UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ"),
                    "status": r.status, "J": _number(r.J), "wall_s": _number(r.wall_s), "message": r.message,
                    "case_toml": r.case_toml, "telemetry_sha256": keep(r.telemetry_name, r.telemetry_bytes),
                    "gnss_log_sha256": keep(r.log_name, r.log_bytes), "result": r.result_doc} for r in runs]
    doc["files"] = list(files.values())
    # compact: a run's attitude history is most of the file
    return json.dumps(doc, separators=(",", ":"), allow_nan=False) + "\n"


class _Reader:
    """Typed reads of the file's JSON; each problem names the file and the key."""

    def __init__(self, source):
        self.source = source

    def fail(self, key, message):
        raise InputError(message, self.source, f"key {key}")

    def get(self, table, key, where, kinds, nullable=False):
        if not isinstance(table, dict):
            self.fail(where, "expected a JSON object")
        full = f"{where}.{key}" if where else key
        if key not in table:
            self.fail(full, "missing")
        v = table[key]
        if v is None and nullable:
            return None
        if isinstance(v, bool) and bool not in kinds or not isinstance(v, kinds):
            names = " or ".join(k.__name__.replace("str", "string").replace("dict", "object") for k in kinds)
            self.fail(full, f"expected {names}, got {'null' if v is None else type(v).__name__}")
        return v


def read_session(data, source=FILENAME):
    """Read a session file (bytes or text).

    Parameters
    ----------
    data : bytes or str
    source : str
        The file's name, for messages.

    Returns
    -------
    SessionDoc
        Its runs are :class:`~workbench.app.run_history.Run` with
        ``result=None`` and ``loaded=True`` (the caller restores results).

    Raises
    ------
    InputError
        Not JSON (a truncated file), not a session file, another version, a
        missing or malformed key, or a file whose content does not match its
        checksum; the message names the file and the key.
    """
    rd = _Reader(source)
    if isinstance(data, bytes):
        try:
            data = data.decode("utf-8-sig")
        except UnicodeDecodeError as e:
            raise InputError(f"not UTF-8 text (byte {e.start}): not a session file", source) from None
    try:
        doc = json.loads(data)
    except json.JSONDecodeError as e:
        raise InputError(f"not a complete session file (invalid JSON at line {e.lineno}, column {e.colno}: "
                         f"{e.msg}; a truncated file?)", source) from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise InputError(f"not a session file (expected \"format\": \"{FORMAT}\")", source, "key format")
    version = rd.get(doc, "version", "", (int,))
    if version != VERSION:
        rd.fail("version", f"version {version} is not supported (this workbench reads version {VERSION})")
    files: dict[str, tuple[str, bytes]] = {}
    for i, f in enumerate(rd.get(doc, "files", "", (list,))):
        where = f"files[{i}]"
        name = rd.get(f, "name", where, (str,))
        h = rd.get(f, "sha256", where, (str,))
        text = rd.get(f, "base64", where, (str,))
        try:
            content = base64.b64decode(text, validate=True)
        except (binascii.Error, ValueError):
            rd.fail(f"{where}.base64", "not base64 text")
        if _sha(content) != h:
            rd.fail(where, f"the content of {name} does not match its sha256 (the file was changed or cut)")
        files[h] = (name, content)

    def file_of(h, where):
        if h is None:
            return None, None
        if h not in files:
            rd.fail(where, f"no entry of files has the sha256 {h}")
        return files[h]

    case = rd.get(doc, "case", "", (dict,))
    case_toml = rd.get(case, "toml", "case", (str,))
    folder = rd.get(case, "folder", "case", (str,), nullable=True)
    def saved(key):
        t = rd.get(doc, key, "", (dict,), nullable=True)
        if t is None:
            return None
        name = rd.get(t, "name", key, (str,))
        uploaded = rd.get(t, "uploaded", key, (bool,))
        _, content = file_of(rd.get(t, "sha256", key, (str,)), f"{key}.sha256")
        return SavedTelemetry(name=name, data=content, uploaded=uploaded)

    telemetry = saved("telemetry")
    # method S+G's second file; files without the key (no S+G session) have none
    gnss_log = saved("gnss_log") if "gnss_log" in doc else None
    runs, numbers = [], set()
    for i, r in enumerate(rd.get(doc, "runs", "", (list,))):
        where = f"runs[{i}]"
        number = rd.get(r, "number", where, (int,))
        if number < 1 or number in numbers:
            rd.fail(f"{where}.number", f"run number {number} is not a new positive number")
        numbers.add(number)
        status = rd.get(r, "status", where, (str,))
        if status not in STATUSES:
            rd.fail(f"{where}.status", f"{status!r} is not one of {', '.join(STATUSES)}")
        started = rd.get(r, "started_utc", where, (str,))
        try:
            started_utc = datetime.fromisoformat(started.replace("Z", "+00:00")).astimezone(UTC)
        except ValueError:
            rd.fail(f"{where}.started_utc", f"{started!r} is not an ISO 8601 time")
        result = rd.get(r, "result", where, (dict,), nullable=True)
        if result is None and status != FAILED:
            rd.fail(f"{where}.result", f"a {status} run needs its result")
        J = rd.get(r, "J", where, (int, float), nullable=True)
        wall = rd.get(r, "wall_s", where, (int, float), nullable=True)
        tname, tdata = file_of(rd.get(r, "telemetry_sha256", where, (str,), nullable=True),
                               f"{where}.telemetry_sha256")
        lname, ldata = (file_of(rd.get(r, "gnss_log_sha256", where, (str,), nullable=True),
                                f"{where}.gnss_log_sha256") if isinstance(r, dict) and "gnss_log_sha256" in r
                        else (None, None))
        runs.append(Run(number=number, case_name=rd.get(r, "case_name", where, (str,)),
                        method=rd.get(r, "method", where, (str,)), started_utc=started_utc, status=status,
                        J=math.nan if J is None else float(J), wall_s=math.nan if wall is None else float(wall),
                        case_toml=rd.get(r, "case_toml", where, (str,)), result=None, result_doc=result,
                        message=rd.get(r, "message", where, (str,)), telemetry_name=tname,
                        telemetry_bytes=tdata, log_name=lname, log_bytes=ldata, loaded=True))
    return SessionDoc(case_toml=case_toml, case_folder=folder, telemetry=telemetry, runs=runs, source=source,
                      gnss_log=gnss_log)
