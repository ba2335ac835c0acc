"""The outlier test of a least-squares fit: residuals too large for the noise.

A single corrupted sample (a transmission spike) can decide a chi-square
verdict on its own: one residual of 30 sigma among 400 adds 2.3 to the
reduced chi-square. The test here leaves such residuals out when they are
few (``docs/design.md``, section 5): with Gaussian noise of the stated sigma
no residual of the ``n`` tested passes the threshold with probability at
least ``1 - false_alarm`` (Bonferroni), and when more than a small fraction
pass it the misfit is the model's, not a few bad samples', and nothing is
left out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.stats import norm

#: Probability that a fit at the noise floor (Gaussian noise of the stated
#: sigma) loses any residual to the test.
OUTLIER_FALSE_ALARM = 0.01

#: At most this fraction of the tested residuals is left out (at least one);
#: more beyond the threshold means the model misfits, and none is left out.
OUTLIER_MAX_FRACTION = 0.02


def outlier_threshold(n, false_alarm=OUTLIER_FALSE_ALARM):
    """The threshold ``k`` (in sigma) on ``|z|`` for ``n`` tested residuals.

    ``k = Phi^-1(1 - false_alarm / (2 n))``: by the Bonferroni inequality
    ``P(max_i |z_i| > k) <= n P(|z| > k) = false_alarm`` for standard normal
    ``z_i``, whatever their dependence (e.g. Miller, Simultaneous Statistical
    Inference, 2nd ed., Springer, 1981, ch. 1). 4.2 sigma for 420 residuals
    at a false-alarm probability of 0.01.

    Parameters
    ----------
    n : int
    false_alarm : float

    Returns
    -------
    float
    """
    return float(norm.isf(false_alarm / (2.0 * max(int(n), 1))))


@dataclass
class Outliers:
    """What :func:`find_outliers` found.

    Attributes
    ----------
    mask : ndarray of bool
        The residuals left out (the shape of the tested ``z``).
    candidates : int
        Residuals beyond the threshold (left out only when at most ``cap``).
    threshold : float
        ``k`` in sigma.
    tested : int
    cap : int
    """

    mask: np.ndarray
    candidates: int
    threshold: float
    tested: int
    cap: int

    @property
    def excluded(self):
        return int(self.mask.sum())


def find_outliers(z, false_alarm=OUTLIER_FALSE_ALARM, max_fraction=OUTLIER_MAX_FRACTION):
    """The residuals to leave out of a fit and its statistics.

    Parameters
    ----------
    z : ndarray
        Standardised residuals (residual over its noise sigma), NaN where a
        residual is not tested (missing, or weighted out already).
    false_alarm : float
        See :func:`outlier_threshold`.
    max_fraction : float
        At most ``max(1, floor(max_fraction * n))`` residuals are left out;
        with more beyond the threshold none is.

    Returns
    -------
    Outliers
    """
    z = np.asarray(z, dtype=float)
    tested = np.isfinite(z)
    n = int(tested.sum())
    k = outlier_threshold(n, false_alarm)
    beyond = tested & (np.abs(np.where(tested, z, 0.0)) > k)
    cap = max(1, math.floor(max_fraction * n))
    count = int(beyond.sum())
    mask = beyond if count <= cap else np.zeros_like(beyond)
    return Outliers(mask=mask, candidates=count, threshold=k, tested=n, cap=cap)
