"""The search of one arc: differential evolution with arc continuation and restarts.

The objective of fast tumblers is very multimodal. Each restart fits the
first seconds of the arc, then longer heads each started from the previous
stage's population, and finally the whole arc (:func:`search`); restarts
from new random populations stop once two of them agree (:func:`_agree`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from workbench.fit.de import DESolver, latin_hypercube
from workbench.fit.stop import StopRule
from workbench.methods.tumbler.settings import NONLINEAR


@dataclass
class StageReport:
    """One stage of the search: head length (s), restart, generations run, best
    robust cost ``J`` on the head (A^2) and its RMS residual (A)."""

    head_s: float
    restart: int
    generations: int
    J: float
    rms_a: float


def run_de_stage(problem, init, seed, settings, cancel=None, on_generation=None, collapse=True):
    """One DE run (current-to-best/1/bin, dithered F) from population ``init``.

    :class:`workbench.fit.de.DESolver` (scipy's
    :func:`~scipy.optimize.differential_evolution`) with
    ``mutation = (0.5, 1.0)`` (dither), ``recombination = 0.9``, deferred
    (whole-population) updating on the vectorised ``problem.objective``, no
    final polish, and the random generator seeded with ``seed``.

    Stop rule, tested after every generation on ``h``, the list of the best
    cost after each generation so far (``P = settings.patience``):

    1. ``cancel`` is set: stop at once;
    2. more than ``P`` generations have run and the best cost improved by
       less than ``settings.tol`` relative to the current best over the
       last ``P`` generations, ``h[-P-1] - h[-1] < settings.tol * h[-1]``,
       and, with ``collapse``, the population has collapsed: the standard
       deviation of its finite costs is at most 2 % of their mean (plus
       1e-12). Without ``collapse`` the stall alone stops the run: the
       continuation heads pass ``collapse=False``, since a short head
       leaves directions the data do not fix and its population never
       collapses;
    3. otherwise the run ends after ``settings.max_generations``
       generations. scipy's own convergence test is switched off by the
       solver (``tol = 0``, ``atol < 0``).

    Parameters
    ----------
    problem : ArcProblem
    init : ndarray (S, n)
        Initial population (nonlinear free parameters, SI).
    seed : int
    settings : TumblerSettings
        ``patience``, ``tol`` and ``max_generations``.
    cancel : threading.Event, optional
    on_generation : callable, optional
        ``on_generation(generation, best_J)`` after each generation.
    collapse : bool
        Require the collapsed population for the stall stop.

    Returns
    -------
    x : ndarray (n,)
        Best member.
    J : float
        Its cost.
    population : ndarray (S, n)
        The population after the last generation (``init`` if none ran).
    generations : int
    """
    rule = StopRule(patience=settings.patience, tol=settings.tol, relative=True, collapse=collapse,
                    collapse_rel=0.02, collapse_abs=1e-12)
    report = None if on_generation is None else (lambda p: on_generation(p.generation, p.best_J))
    run = DESolver(objective=problem.objective, lower=problem.lower, upper=problem.upper, stop=rule,
                   seed=seed, strategy="robust", crossover=0.9, max_generations=settings.max_generations,
                   init=init, cancel=cancel, on_generation=report).solve()
    return run.x, run.J, np.array(run.population), run.generations


def continuation_heads(arc_length_s, continuation_s):
    """Arc lengths of the continuation stages: the heads shorter than the arc, then the arc."""
    heads = [h for h in continuation_s if h < arc_length_s - 1e-9]
    return heads + [float(arc_length_s)]


def search(problem, settings=None, cancel=None, continuation=True, on_stage=None):
    """Arc continuation and restarts; returns the best nonlinear vector and a log.

    Each restart fits the first ``continuation_s[0]`` seconds from a Latin
    hypercube, then each longer head from the previous stage's population
    (two thirds of it, the best, plus one third fresh Latin-hypercube
    members for diversity), and finally the whole arc. With
    ``continuation=False`` every restart fits the whole arc directly.

    Returns
    -------
    x : ndarray
    J : float
    log : list of StageReport
    """
    s = settings or problem.settings
    heads = continuation_heads(problem.t[-1], s.continuation_s) if continuation else [float(problem.t[-1])]
    # model continuation: with the power-limited share model, the heads are
    # fitted with the simpler ceiling model (a smoother objective) and only
    # the last stage with the share model, seeded from their population
    pre = problem
    if s.power == "share" and len(heads) > 1:
        cs = replace(s, power="ceiling", bounds=dict(s.bounds), fixed=dict(s.fixed))
        cs.fixed.pop("isat", None)
        cs.bounds["isat"] = NONLINEAR["isat"].bounds      # A, its own SI unit
        pre = replace(problem, settings=cs)
    n_share = len(problem.free)
    log = []
    best = (None, np.inf)
    finals = []
    for k in range(s.restarts):
        rng = np.random.default_rng(s.seed + 1000 * k)
        pop = None
        for head in heads:
            sub = (problem if head == heads[-1] else pre).head(head)
            if pop is not None and pop.shape[1] != len(sub.free):
                pop = pop[:, :n_share]      # ceiling -> share: drop isat (the last)
            if pop is None:
                init = latin_hypercube(sub.lower, sub.upper, s.population, rng)
            else:
                J = sub.objective(pop)
                order = np.argsort(J)
                keep = pop[order[: (2 * s.population) // 3]]
                init = np.vstack([keep, latin_hypercube(sub.lower, sub.upper, s.population - len(keep), rng)])
            x, J, pop, gens = run_de_stage(sub, init, s.seed + 1000 * k + int(head), s, cancel,
                                           collapse=head == heads[-1])
            problem.evaluations += sub.evaluations
            cur, _, _ = sub.model(x[None])
            r = np.where(sub.valid, cur[0] - np.nan_to_num(sub.y), 0.0)
            rep = StageReport(head_s=head, restart=k, generations=gens, J=J,
                              rms_a=float(np.sqrt(np.sum(r ** 2) / max(sub.valid.sum(), 1))))
            log.append(rep)
            if on_stage is not None:
                on_stage(rep)
            if cancel is not None and cancel.is_set():
                break
        if head != heads[-1]:
            # stopped in a continuation head: the vector of the whole arc's model (a
            # ceiling head's isat, the last, dropped) and its cost over the whole arc
            x = x[:n_share]
            J = float(problem.objective(x[None])[0])
        if J < best[1]:
            best = (x, J)
        finals.append((x, J))
        if cancel is not None and cancel.is_set():
            break
        if _agree(problem, finals, best):
            break
    return best[0], best[1], log


def _agree(problem, finals, best, rel_J=0.01, rate_deg_s=0.05):
    """True when another restart reached the best J (1 %) at the same rates."""
    if len(finals) < 2:
        return False
    jw = [problem.free.index(n) for n in ("wx", "wy", "wz") if n in problem.free]
    for x, J in finals:
        if x is best[0]:
            continue
        if abs(J - best[1]) <= rel_J * best[1] and \
                np.all(np.abs(x[jw] - best[0][jw]) <= math.radians(rate_deg_s)):
            return True
    return False
