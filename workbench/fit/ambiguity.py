"""The ambiguity report: other solutions the data cannot tell apart from the best fit.

After the search, each method lists candidates: the known symmetry partners
of its best fit (the Sun-line family of method S, the antenna-axis twin of
method G, the dead-panel mirror of the free tumbler; ``docs/design.md``,
section 8) and every other distinct minimum found. A candidate is an
*ambiguous partner* when the likelihood-ratio statistic

    Delta chi2 = chi2(partner) - chi2(best) = (J_k - J_best) / sigma^2

(Gaussian errors, ``-2 log`` of the likelihood ratio) is below
:func:`delta_chi2_threshold`: the 95 % point of the chi-square distribution
with :data:`PARTNER_DOF` = 1 degree of freedom, 3.84, a likelihood ratio of
less than 6.8 to 1 in favour of the best. The choice between the best and a
partner is one choice (which branch, or where along a family), and by Wilks'
theorem the likelihood-ratio statistic of one constraint is chi-square with
one degree of freedom (Press et al., Numerical Recipes, 3rd ed., sec.
15.6.5; why not the joint region of all parameters: ``docs/design.md``,
section 8). Each partner is reported with what it shares with the best fit
(|w|, the inertia ratios, the direction the symmetry keeps) and what it does
not (the attitude at t0, the rate components).

Pure functions on arrays; the methods build the :class:`Candidate` list.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.stats import chi2 as chi2_distribution

from workbench.core.frames import quaternion_distance

#: Confidence level of the likelihood-ratio test.
LEVEL = 0.95

#: Degrees of freedom of the test: one choice between two solutions.
PARTNER_DOF = 1

#: How a person is told that the data allow another solution.
HEADLINE = "Another solution fits as well"

#: Candidates closer than this to the best at t0 (deg) are the best itself.
SAME_DEG = 5.0


def delta_chi2_threshold(dof=PARTNER_DOF, level=LEVEL):
    """The Delta chi-square below which a partner cannot be rejected.

    ``chi2.ppf(level, dof)`` (Wilks' theorem; Numerical Recipes, 3rd ed.,
    sec. 15.6.5, Table 15.6.1: 3.84 for one degree of freedom at 95 %,
    12.6 for six).
    """
    return float(chi2_distribution.ppf(level, max(int(dof), 1)))


def max_angle_deg(u, v):
    """Largest angle (deg) between the vectors ``u`` and ``v`` (..., 3) row by row.

    ``atan2(|u x v|, u . v)``: accurate at small angles, where ``acos`` of the
    dot product loses half the digits. NaN for no rows (a kept Sun direction
    over an arc wholly in eclipse).
    """
    u, v = np.asarray(u, dtype=float), np.asarray(v, dtype=float)
    if u.size == 0:
        return math.nan
    a = np.arctan2(np.linalg.norm(np.cross(u, v), axis=-1), np.sum(u * v, axis=-1))
    return float(np.degrees(np.max(a)))


@dataclass
class Candidate:
    """One solution to compare with the best.

    Attributes
    ----------
    source : str
        How it was found (a symmetry partner or a minimum of the search).
    chi2 : float
        Its ``sum (r / sigma)^2`` (or deviance ``-2 log L``) with the noise
        of the best fit.
    J : float
        Its objective in the method's unit.
    q0 : ndarray (4,)
        Attitude at t0.
    omega0_B : ndarray (3,)
        Body rate at t0, rad/s.
    values : dict
        Its free parameters by name, SI.
    kept : dict
        Name -> unit-vector history (n, 3) the symmetry keeps (the Sun in
        body axes, the antenna axis in the orbital frame); the same names
        as the best's.
    """

    source: str
    chi2: float
    J: float
    q0: np.ndarray
    omega0_B: np.ndarray
    values: dict
    kept: dict = field(default_factory=dict)


def compare(best, other):
    """What ``other`` shares with ``best`` and what it does not (JSON-ready dicts).

    ``agree``: |w| at t0 of both (deg/s), ``lambda`` and ``mu`` of both where
    estimated, and for each kept direction its largest angle (deg) from the
    best's over the arc. ``differ``: the attitude angle at t0 (deg, the
    quaternion distance) and the rate differences ``other - best`` at t0 (deg/s).
    """
    agree = {"omega_norm_deg_s": [math.degrees(float(np.linalg.norm(best.omega0_B))),
                                  math.degrees(float(np.linalg.norm(other.omega0_B)))]}
    for n in ("lambda", "mu"):
        if n in best.values and n in other.values:
            agree[n] = [float(best.values[n]), float(other.values[n])]
    for name, u in best.kept.items():
        if name in other.kept:
            agree[f"{name}_max_angle_deg"] = max_angle_deg(u, other.kept[name])
    differ = {"attitude_deg": math.degrees(float(quaternion_distance(best.q0, other.q0))),
              "rate_difference_deg_s": [math.degrees(float(d))
                                        for d in np.asarray(other.omega0_B) - np.asarray(best.omega0_B)]}
    return agree, differ


def ambiguity_report(best, candidates, dof=PARTNER_DOF, level=LEVEL, noise=""):
    """The ``ambiguities`` document of a result (``docs/formats.md``).

    Parameters
    ----------
    best : Candidate
        The best fit.
    candidates : list of Candidate
        Its symmetry partners and the other minima; those within
        :data:`SAME_DEG` of the best (or of an earlier candidate) at t0 are
        dropped as the same solution.
    dof, level : int, float
        Degrees of freedom and level of the test (:func:`delta_chi2_threshold`).
    noise : str
        What sigma the chi-square uses (said in the report).

    Returns
    -------
    dict
        ``test`` (one line), ``level``, ``dof``, ``threshold_delta_chi2``,
        ``noise``, ``examined`` (distinct candidates compared) and
        ``partners``: the ambiguous ones, smallest Delta chi2 first, each
        with ``source``, ``J``, ``delta_chi2``, ``agree``, ``differ`` and
        ``values``.
    """
    threshold = delta_chi2_threshold(dof, level)
    seen, partners = [best.q0], []
    for c in candidates:
        if not math.isfinite(c.chi2) or any(
                math.degrees(float(quaternion_distance(q, c.q0))) <= SAME_DEG for q in seen):
            continue
        seen.append(c.q0)
        delta = float(c.chi2 - best.chi2)
        if delta < threshold:
            agree, differ = compare(best, c)
            partners.append({"source": c.source, "J": float(c.J), "delta_chi2": delta, "agree": agree,
                             "differ": differ, "values": {n: float(v) for n, v in c.values.items()}})
    partners.sort(key=lambda p: p["delta_chi2"])
    return {"test": f"likelihood ratio: Delta chi-square below the {100 * level:g} % point of chi-square "
                    f"with {int(dof)} degree{'s' if dof != 1 else ''} of freedom",
            "level": level, "dof": int(dof), "threshold_delta_chi2": threshold, "noise": noise,
            "examined": len(seen) - 1, "partners": partners}


def ambiguity_line(report):
    """One line for a person: "" without partners, else the first partner and
    how it differs ("Another solution fits as well: ...")."""
    if not report or not report.get("partners"):
        return ""
    p = report["partners"][0]
    more = len(report["partners"]) - 1
    d = p["differ"]
    w = p["agree"]["omega_norm_deg_s"]
    rates = ", ".join(f"{v:+.4f}" for v in d["rate_difference_deg_s"])
    return (f"{HEADLINE} (Delta chi-square {p['delta_chi2']:.2f} < "
            f"{report['threshold_delta_chi2']:.1f}): {p['source']}; attitude {d['attitude_deg']:.1f} deg "
            f"away, rate differences ({rates}) deg/s, |w| {w[1]:.4f} deg/s (best {w[0]:.4f})"
            + (f"; {more} more in the result JSON" if more > 0 else ""))
