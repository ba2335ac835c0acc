"""When a differential-evolution run stops: one small rule object.

Both fits' rules are instances of :class:`StopRule`: methods S and G
(absolute ``tol`` on the best J over ``patience`` generations, the
population collapsed to 1 % of its mean J, a minimum budget; the published
rule without the collapse test) and the free tumbler (``tol`` relative to
the best J, collapse to 2 % + 1e-12, optional per stage).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class StopRule:
    """Stop when the best J has stalled (and, optionally, the population collapsed).

    Attributes
    ----------
    patience : int
        Generations over which the improvement of the best J is measured.
    tol : float
        The improvement below which the best J counts as stalled.
    relative : bool
        ``tol`` is relative to the current best J (``tol * J``) instead of
        absolute.
    collapse : bool
        Also require the population's J to have collapsed: standard
        deviation of its finite J at most ``collapse_rel`` times their mean
        plus ``collapse_abs`` (scipy's own convergence criterion).
    collapse_rel, collapse_abs : float
    min_generations : int
        No stop before this many generations (beyond ``patience``).
    """

    patience: int
    tol: float
    relative: bool = False
    collapse: bool = True
    collapse_rel: float = 0.01
    collapse_abs: float = 0.0
    min_generations: int = 0

    def stalled(self, history):
        """True when the best J of ``history`` (one float per generation) has stalled."""
        if len(history) < max(self.patience, self.min_generations) + 1:
            return False
        threshold = self.tol * history[-1] if self.relative else self.tol
        return history[-self.patience - 1] - history[-1] < threshold

    def collapsed(self, energies):
        """True when the spread of the finite population energies is small enough."""
        e = np.asarray(energies)
        e = e[np.isfinite(e)]
        return bool(e.size and np.std(e) <= self.collapse_rel * np.mean(e) + self.collapse_abs)

    def should_stop(self, history, energies):
        """The rule: stalled and (when required) collapsed.

        Parameters
        ----------
        history : sequence of float
            Best J after each generation so far.
        energies : ndarray (N,)
            J of the current population.
        """
        return self.stalled(history) and (not self.collapse or self.collapsed(energies))
