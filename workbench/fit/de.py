"""One differential-evolution run: start, step and stop in one solver object.

The generations themselves are scipy's ``differential_evolution``
(vectorised, deferred updating, no polish, its own tolerances off); the
solver owns what the fits add around it: the Latin-hypercube start, the
stop rule (:class:`~workbench.fit.stop.StopRule`), cancelling, and the
:class:`~workbench.fit.progress.Progress` report after each generation.
The restart loop of methods S and G is :func:`workbench.fit.search.search_minima`.

Strategies (``docs/design.md``, sections 1 and 9): ``"published"`` is
DE/rand/1/bin with the case's F (R. Storn and K. Price, J. Global Optim.
11, 341-359, 1997); ``"robust"`` is current-to-best/1/bin with F dithered
in [0.5, 1).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import differential_evolution
from scipy.stats import qmc

from workbench.fit.progress import Progress
from workbench.fit.stop import StopRule


def latin_hypercube(lower, upper, n, rng):
    """``n`` members of a Latin hypercube in the box ``[lower, upper]``, shape (n, d).

    Parameters
    ----------
    lower, upper : ndarray (d,)
    n : int
    rng : numpy.random.Generator
    """
    sampler = qmc.LatinHypercube(d=len(lower), rng=rng)
    return qmc.scale(sampler.random(n), lower, upper)


def strategy_options(strategy, F=0.5):
    """scipy's ``strategy`` and ``mutation`` for ``"published"`` or ``"robust"``."""
    if strategy == "published":
        return {"strategy": "rand1bin", "mutation": F}
    return {"strategy": "currenttobest1bin", "mutation": (0.5, 1.0)}


@dataclass
class DERun:
    """The outcome of one run.

    ``history`` holds ``(generation, best J)`` pairs, the generation counted
    from the solver's ``history_offset``; ``population`` is the last
    population (the initial one when no generation ran).
    """

    x: np.ndarray
    J: float
    generations: int
    evaluations: int
    history: list
    stopped_by: str
    population: np.ndarray = None


@dataclass
class DESolver:
    """One differential-evolution run on a vectorised objective.

    Attributes
    ----------
    objective : callable
        ``objective(X)`` with ``X`` (S, d) -> J (S,).
    lower, upper : ndarray (d,)
        The box.
    stop : StopRule
    seed : int
        Seeds scipy's generator (and the Latin hypercube without ``init``).
    strategy : {"published", "robust"}
    F, crossover : float
        Differential weight (published strategy only) and CR.
    population : int
        Members of the Latin-hypercube start (without ``init``).
    max_generations : int
    init : ndarray (N, d), optional
        The initial population.
    on_generation : callable, optional
        Receives a :class:`Progress` after each generation.
    cancel : threading.Event, optional
        Set it to stop; the best so far is returned.
    restart, history_offset : int
        Reported in the progress and the history (the run's place in a
        series of restarts).
    t_start : float, optional
        ``time.perf_counter()`` origin of the reported elapsed time.
    evaluations : callable, optional
        Model evaluations so far (a counter the objective increments).
    describe : callable, optional
        ``describe(x)`` -> the dict reported as ``Progress.best``.
    """

    objective: object
    lower: np.ndarray
    upper: np.ndarray
    stop: StopRule
    seed: int
    strategy: str = "robust"
    F: float = 0.5
    crossover: float = 0.9
    population: int = 50
    max_generations: int = 1000
    init: np.ndarray = None
    on_generation: object = None
    cancel: object = None
    restart: int = 0
    history_offset: int = 0
    t_start: float = None
    evaluations: object = None
    describe: object = None
    _history: list = field(default_factory=list, init=False, repr=False)
    _population: np.ndarray = field(default=None, init=False, repr=False)
    _stopped_by: str = field(default="max_generations", init=False, repr=False)

    def _count(self):
        return self.evaluations() if self.evaluations is not None else 0

    def _report(self, r, generation, ev0):
        el = time.perf_counter() - self.t_start
        ev = self._count() - ev0
        self.on_generation(Progress(
            restart=self.restart, generation=generation, best_J=float(r.fun),
            best=self.describe(r.x) if self.describe is not None else {}, evaluations=ev,
            elapsed_s=el, evals_per_s=ev / max(el, 1e-9), population=np.array(r.population),
            population_energies=np.array(r.population_energies)))

    def _callback(self, ev0):
        best = []

        def callback(intermediate_result):
            r = intermediate_result
            self._population = r.population
            best.append(float(r.fun))
            generation = self.history_offset + len(best)
            self._history.append((generation, float(r.fun)))
            if self.on_generation is not None:
                self._report(r, generation, ev0)
            if self.cancel is not None and self.cancel.is_set():
                self._stopped_by = "cancelled"
                raise StopIteration
            if self.stop.should_stop(best, r.population_energies):
                self._stopped_by = "converged"
                raise StopIteration

        return callback

    def solve(self, ev0=None):
        """Run to the stop rule, ``max_generations`` or ``cancel``.

        Parameters
        ----------
        ev0 : int, optional
            Evaluation count the reported and returned evaluations are
            counted from (default: the count now).

        Returns
        -------
        DERun
        """
        self.t_start = self.t_start or time.perf_counter()
        ev0 = self._count() if ev0 is None else ev0
        self._history, self._population, self._stopped_by = [], None, "max_generations"
        init = self.init
        if init is None:
            init = latin_hypercube(self.lower, self.upper, self.population, np.random.default_rng(self.seed))
        res = differential_evolution(
            lambda xT: self.objective(xT.T), list(zip(self.lower, self.upper, strict=True)),
            maxiter=self.max_generations, init=init, recombination=self.crossover,
            rng=np.random.default_rng(self.seed), callback=self._callback(ev0), polish=False,
            # scipy also stops when std(J) <= atol + tol * |mean J|: with both 0 a
            # population of equal J (std exactly 0) would end the run outside the
            # rule, so atol < 0 keeps that test from ever passing
            tol=0.0, atol=-1.0, updating="deferred", vectorized=True,
            **strategy_options(self.strategy, self.F))
        return DERun(x=np.asarray(res.x), J=float(res.fun), generations=len(self._history),
                     evaluations=self._count() - ev0, history=self._history,
                     stopped_by=self._stopped_by,
                     population=self._population if self._population is not None else init)
