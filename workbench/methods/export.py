"""A result as a CCSDS Attitude Ephemeris Message: the result JSON to the AEM writer's
arrays and metadata (:mod:`workbench.io.aem`).

Everything comes from the result JSON (``to_json()`` of any method's
result, ``docs/formats.md``), so a saved result exports without its
telemetry or a re-run. Frames (``docs/formats.md``, "AEM"):

* ``gcrs`` (methods S and G, the default): ``REF_FRAME_A = GCRF``, the GCRS of
  the fit (``attitude_history.q_BI``, ``omega_BI_rad_s``);
* ``orbital``: ``REF_FRAME_A = RSW``, the orbital frame O (``q``,
  ``omega_BO_rad_s``): R along the radius, W along the orbit normal
  ``r x v``, S = W x R, exactly the frame of ``docs/design.md``, section 2;
* the free tumbler has neither (no orbit; the rotation about the Sun line
  unobservable): its own frame ``INERTIAL_SUN``, never GCRF.
"""

from __future__ import annotations

import math
import os

import numpy as np

from workbench import __version__
from workbench.core.errors import InputError
from workbench.core.parameters import PARAMETERS
from workbench.fit.noise_floor import ACCEPT_P, at_floor, describe
from workbench.fit.statistics import FLOOR_CHI2
from workbench.io.aem import AemSegment, format_aem, write_aem
from workbench.methods.registry import REGISTERED, TUMBLER

#: ``--frame`` choices and the 504.0-B-2 annex B3 (SANA) name each is written as.
FRAMES = {"gcrs": "GCRF", "orbital": "RSW"}
#: ``REF_FRAME_A`` of a free-tumbler fit: no SANA frame is this one.
TUMBLER_FRAME = "INERTIAL_SUN"
#: ``REF_FRAME_B`` and ``ANGVEL_FRAME``: the body's principal axes.
BODY_FRAME = "SC_BODY_1"
ORIGINATOR = "ATTITUDE-WORKBENCH"

_FRAME_COMMENTS = {
    "gcrs": ["REF_FRAME_A GCRF: the geocentric celestial frame of the fit, skyfield's GCRS. The attitude "
             "relative to it is A_BI = A_BO A_OI, the orbital frame built from the GCRS position and velocity "
             "of the orbit the fit used ({orbit})."],
    "orbital": ["REF_FRAME_A RSW: the workbench's orbital frame O, R = X_o along the geocentric radius, "
                "W = Z_o along the orbit normal r x v, S = Y_o = W x R; from the GCRS position and velocity "
                "of the orbit the fit used ({orbit})."],
    "tumbler": ["REF_FRAME_A INERTIAL_SUN is not a SANA frame and NOT GCRF: the free-tumbler model's inertial "
                "frame with the Sun fixed on its +Y axis. The rotation about the Sun line is not observable "
                "(fixed by psi = 0), so this attitude has no absolute inertial orientation; only the Sun "
                "direction in body axes and the body rates are determined."],
}


class _Doc:
    """Typed reads of the result document; a bad entry is an :class:`InputError` naming the key."""

    def __init__(self, doc, source):
        if not isinstance(doc, dict):
            raise InputError("the result is not a JSON object", source)
        self.doc, self.source = doc, source

    def get(self, *keys, required=True):
        v = self.doc
        for i, k in enumerate(keys):
            if not isinstance(v, dict) or k not in v or (required and v[k] is None and i == len(keys) - 1):
                if not required:
                    return None
                raise InputError("missing (a result of an older workbench has no UTC time tags: run the "
                                 "reconstruction again)" if keys[0] == "attitude_history" else "missing",
                                 self.source, "key " + ".".join(keys))
            v = v[k]
        return v

    def array(self, shape_tail, *keys):
        v = self.get(*keys)
        try:
            a = np.array(v, dtype=float)
        except (TypeError, ValueError):
            a = None
        if a is None or a.ndim != 1 + len(shape_tail) or a.shape[1:] != shape_tail or not np.all(np.isfinite(a)):
            raise InputError(f"expected a list of {shape_tail[0] if shape_tail else 1} finite numbers per sample",
                             self.source, "key " + ".".join(keys))
        return a


def _method(d):
    case = d.get("case", "case")
    name = case.get("method", "solar")
    if case.get("frame") == TUMBLER.attitude_frame and name == "solar":
        return TUMBLER
    if name not in REGISTERED:
        raise InputError(f"method {name!r} is not registered", d.source, "key case.case.method")
    return REGISTERED[name]


def _object_id(d):
    """The international designator of the case's TLE (``1998-067A``), else UNKNOWN."""
    tle = d.get("case", "orbit", "tle", required=False)
    if isinstance(tle, list) and tle and isinstance(tle[0], str) and len(tle[0]) >= 17:
        intl = tle[0][9:17].strip()
        if len(intl) >= 6 and intl[:5].isdigit():
            yy = int(intl[:2])
            return f"{1900 + yy if yy >= 57 else 2000 + yy}-{intl[2:5]}{intl[5:]}"
    return "UNKNOWN"


def _orbit(d):
    orbit = d.get("case", "orbit", required=False) or {}
    if "state" in orbit:
        return "a state vector propagated with J2 and J4"
    return "the case's TLE through SGP4"


def _estimates(d):
    """One ``name value +- sigma unit`` per parameter (case-file units)."""
    out = []
    for n, e in (d.get("parameters") or {}).items():
        p = PARAMETERS.get(n)
        scale, unit = (p.to_si, p.unit) if p else (1.0, e.get("unit", ""))
        v = e.get("value")
        if v is None:
            continue
        if e.get("fixed"):
            out.append(f"{n} {v / scale:.6g} {unit} (fixed)".replace("  ", " "))
        else:
            s = e.get("sigma")
            sig = f"{s / scale:.3g}" if isinstance(s, (int, float)) and math.isfinite(s) else "n/a"
            out.append(f"{n} {v / scale:.6g} +- {sig} {unit}".rstrip())
    return out


def _header_comments(d, method, frame_key):
    doc = d.doc
    made = doc.get("workbench_version", "?")
    chi2 = doc.get("chi2_reduced", doc.get("chi2_quantisation"))
    floor = doc.get("noise_floor_reached")
    p = doc.get("noise_floor_p")
    if floor is None and isinstance(p, (int, float)):
        floor = at_floor(p)
    elif floor is None and isinstance(chi2, (int, float)):
        floor = chi2 < FLOOR_CHI2       # a result saved before the p-value
    verdict = ("reached the noise floor" if floor else
               "did NOT reach the noise floor: the attitude may be a wrong minimum")
    unit = f" {method.J_unit}" if method.J_unit else ""
    J, n = doc.get("J"), doc.get("n_points")
    J_text = f"{J:.6g}{unit}" if isinstance(J, (int, float)) else "n/a"
    chi2_text = f"{chi2:.3f}" if isinstance(chi2, (int, float)) else "n/a"
    sig = doc.get("sigma_fit")
    sig_text = f"{sig:.4g}" if isinstance(sig, (int, float)) else "n/a"
    lines = [f"Made by the attitude reconstruction workbench {__version__} from a result of workbench {made}.",
             f"Method {method.letter} ({method.label}), case {d.get('case', 'case', 'name')}.",
             f"Fit quality: J = {J_text} over {n} points, sigma_fit = {sig_text}, chi-square {chi2_text} "
             f"({_floor_rule(doc)}): {verdict}.",
             "Estimates at t0 with 1-sigma: " + "; ".join(_estimates(d)) + ".",
             f"Fit message: {doc.get('message', '')}"]
    if doc.get("cancelled"):
        lines.append("The fit was stopped before it finished: the best solution so far.")
    return lines


def _floor_rule(doc):
    """How the saved verdict was reached: the p-value and its level, or the
    fixed threshold of results saved before the p-value."""
    p, dof = doc.get("noise_floor_p"), doc.get("noise_floor_dof")
    if not isinstance(p, (int, float)):
        return f"floor below {FLOOR_CHI2:g}"
    nu = doc.get("noise_floor_noise_dof")
    level = doc.get("noise_floor_level", ACCEPT_P)
    return (describe(p, dof if isinstance(dof, int) else 0, nu if isinstance(nu, (int, float)) else math.inf)
            or f"p = {p:.2g}") + f", at the floor when p >= {level:g}"


def aem_segment(doc, frame=None, source="result JSON"):
    """The AEM segment and header comments of a result document.

    Parameters
    ----------
    doc : dict
        A result JSON (``to_json()``).
    frame : {"gcrs", "orbital"} or None
        ``REF_FRAME_A``; None: ``gcrs``, or the free tumbler's own frame.
    source : str
        The document's file, for messages.

    Returns
    -------
    (workbench.io.aem.AemSegment, list of str)

    Raises
    ------
    InputError
        A missing or malformed key; a frame the result does not have (the
        free tumbler has no GCRS or orbital attitude), named ``--frame``.
    """
    d = _Doc(doc, source)
    method = _method(d)
    tumbler = method is TUMBLER
    if frame is not None and frame not in FRAMES:
        raise InputError(f"expected one of {', '.join(FRAMES)}, got {frame!r}", None, "--frame")
    if tumbler and frame is not None:
        raise InputError(f"{frame}: a free-tumbler result has no {'GCRS' if frame == 'gcrs' else 'orbital'} "
                         f"attitude (the rotation about the Sun line is unobservable); leave --frame out to "
                         f"export it in its own frame {TUMBLER_FRAME}", None, "--frame")
    key = "tumbler" if tumbler else (frame or "gcrs")
    history = doc.get("attitude_history") if isinstance(doc, dict) else None
    if tumbler and isinstance(history, dict) and history.get("utc") is None and "utc_nominal" in history:
        raise InputError("no UTC time tags: the BIRDS telemetry's file name gives no date (an export is "
                         "named like BIRDS_UGUISU_10_April_2021.csv)", source, "key attitude_history.utc")
    epochs = d.get("attitude_history", "utc")
    if not isinstance(epochs, list) or not all(isinstance(e, str) for e in epochs):
        raise InputError("expected a list of ISO 8601 time tags", source, "key attitude_history.utc")
    if key == "gcrs":
        q = d.array((4,), "attitude_history", "q_BI")
        w = d.array((3,), "attitude_history", "omega_BI_rad_s")
    elif key == "orbital":
        q = d.array((4,), "attitude_history", "q")
        w = d.array((3,), "attitude_history", "omega_BO_rad_s")
    else:
        q = d.array((4,), "attitude_history", "q")
        w = d.array((3,), "attitude_history", "omega_rad_s")
    if not (len(q) == len(w) == len(epochs)):
        raise InputError(f"{len(epochs)} time tags, {len(q)} quaternions and {len(w)} rates", source,
                         "key attitude_history")
    comments = [c.format(orbit=_orbit(d)) for c in _FRAME_COMMENTS[key]]
    comments.append(f"REF_FRAME_B {BODY_FRAME}: the body's principal axes of inertia X_c, Y_c, Z_c.")
    comments.append("Quaternions rotate REF_FRAME_A into REF_FRAME_B (504.0-B-2 annex F2), scalar QC last; "
                    f"ANGVEL: the rate of {BODY_FRAME} relative to REF_FRAME_A in {BODY_FRAME} axes, deg/s.")
    comments.append("The samples are the fitted model at its own times (the model grid; the telemetry samples "
                    "for the free tumbler), not measurements.")
    if tumbler and doc.get("attitude_history", {}).get("utc_nominal"):
        comments.append("Time tags NOMINAL: the telemetry has relative times only; their origin is the date of "
                        "the telemetry file at 00:00 UTC.")
    seg = AemSegment(object_name=str(d.get("case", "case", "name")).upper(), object_id=_object_id(d),
                     ref_frame_a=TUMBLER_FRAME if tumbler else FRAMES[key], ref_frame_b=BODY_FRAME,
                     epochs=epochs, q_BA=q, angvel_deg_s=np.degrees(w), angvel_frame=BODY_FRAME,
                     comments=comments)
    return seg, _header_comments(d, method, key)


def result_aem(doc, frame=None, source="result JSON"):
    """The AEM text of a result document (:func:`aem_segment`)."""
    seg, head = aem_segment(doc, frame, source)
    return format_aem(seg, ORIGINATOR, head)


def write_result_aem(doc, path: str | os.PathLike[str], frame=None, source="result JSON"):
    """Write the AEM of a result document to ``path`` (:func:`aem_segment`)."""
    seg, head = aem_segment(doc, frame, source)
    write_aem(path, seg, ORIGINATOR, head)
