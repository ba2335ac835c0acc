"""The search of methods S and G: DE runs with restarts, the scan of the
directions the data cannot fix, the distinct minima, and the final polish
with the Jacobian and covariance of the estimate.

What this adds to the published method S (``docs/design.md``, sections 1,
5 and 9), because the published settings do not find the global minimum
reliably:

* a population-spread criterion and a minimum budget on top of the
  published stop rule (the best J of rand/1 can stall for dozens of
  generations far from the optimum);
* after each DE run, the rotations of the best solution about an axis the
  data fix poorly (the Sun line at t0 for method S, the antenna axis for
  method G; ``docs/design.md``, section 8), each polished locally;
* a noise-floor test (the p-value of :mod:`workbench.fit.noise_floor`) and
  restarts from new random populations until the floor is reached or the
  budget is spent; the distinct minima found are reported;
* a final least-squares polish with the covariance from its Jacobian,
  scaled by the residual.

A fit problem here is any object with ``case`` (its ``de`` settings),
``pmap``, ``objective``, ``raw_residuals``, ``grid_residuals``, ``fit_on``
and the ``evaluations`` counter; the arc continuation also needs its
``continuation_end_s`` (residuals after it left out), ``arc`` and, when
the samples do not span the arc, ``sample_span()``.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass

import numpy as np

from workbench.core.errors import InputError
from workbench.core.frames import quaternion_distance
from workbench.fit.attitude import wrap_free
from workbench.fit.de import DESolver
from workbench.fit.noise_floor import at_floor
from workbench.fit.polish import polish, steps
from workbench.fit.progress import Progress
from workbench.fit.statistics import central_jacobian, covariance
from workbench.fit.stop import StopRule

#: Angles tried about the poorly fixed axis at t0 (``docs/design.md``, section 8).
ROTATION_STEP_DEG = 30.0

#: Minima closer than this at t0 are the same minimum.
DISTINCT_DEG = 5.0

#: The arc continuation (:func:`continued_minimum`): the first window, as a
#: fraction of the arc, and the ratio of each window to the one before. On
#: truth 39 of the seed-2026 recovery study (a 1.55 deg/s tumbler) ratios of
#: 1.1 and 1.15 from 0.2 follow the true valley to the end of the arc; 1.25
#: loses it in the last step, as do 0.33, 0.67, 1.
CONTINUATION_FIRST = 0.2
CONTINUATION_RATIO = 1.1


@dataclass
class Minimum:
    """A local minimum found (after polish).

    ``chi2`` is the reduced chi-square of the noise-floor test, ``p`` its
    p-value at ``dof`` degrees of freedom against a noise estimate with
    ``noise_dof`` (:mod:`workbench.fit.noise_floor`; ``inf``: known);
    ``model_error_sigma`` (k,) the model-error sigma per channel the test
    added to the noise (a deliberately simplified model; None otherwise);
    ``chi2_p`` and ``whiteness_p`` the two parts of ``p`` when the test also
    asks whether the residuals are white (method S; NaN otherwise).
    """

    x: np.ndarray
    J: float
    J_raw: float
    chi2: float
    q0: np.ndarray
    source: str
    p: float = math.nan
    dof: int = 0
    noise_dof: float = math.inf
    model_error_sigma: np.ndarray | None = None
    chi2_p: float = math.nan
    whiteness_p: float = math.nan

    @property
    def at_floor(self):
        """The noise-floor verdict: ``p`` at least :data:`~workbench.fit.noise_floor.ACCEPT_P`."""
        return at_floor(self.p)


def stop_rule(de, strategy):
    """The stop rule of methods S and G from the case's ``[de]`` settings.

    After at least ``min_generations`` generations, when the best J
    improved by less than ``tol`` over the last ``patience`` generations
    AND the population has collapsed (standard deviation of its J below
    1 % of its mean, scipy's own criterion); the published rule
    (``strategy="published"``) without the collapse test and the minimum.
    ``[de].stop_rule`` ("stall" or "collapse") chooses either for any strategy.
    """
    published = strategy == "published"
    collapse = de.stop_rule == "collapse" or (de.stop_rule == "auto" and not published)
    return StopRule(patience=de.patience, tol=de.tol, collapse=collapse,
                    min_generations=de.min_generations if collapse else 0)


def run_de(problem, seed, settings=None, strategy=None, on_generation=None, cancel=None,
           restart=0, t_start=None, history_offset=0, init=None, ev0=None):
    """One differential-evolution run on the problem's objective.

    Parameters
    ----------
    problem : Problem or GnssProblem
    seed : int
    settings : workbench.io.case.DESettings, optional
        Default ``problem.case.de``.
    strategy : {"published", "robust"}, optional
        ``"published"``: rand/1/bin with the case's F (``docs/design.md``, section 1);
        ``"robust"``: current-to-best/1/bin with F dithered in [0.5, 1)
        (the case's F is then not used). Default from the settings.
    on_generation : callable, optional
        Called with a :class:`Progress` after each generation.
    cancel : threading.Event, optional
        Set it to stop the run; the best so far is returned.
    init : ndarray (N, n_free), optional
        Initial population (default: a Latin hypercube in the bounds).

    Returns
    -------
    workbench.fit.de.DERun

    Notes
    -----
    The stop rule is :func:`stop_rule`; or ``max_generations``.
    """
    de = settings or problem.case.de
    strategy = strategy or ("published" if de.strategy == "published" else "robust")
    pmap = problem.pmap
    solver = DESolver(objective=problem.objective, lower=pmap.lower, upper=pmap.upper,
                      stop=stop_rule(de, strategy), seed=seed, strategy=strategy, F=de.F,
                      crossover=de.crossover, population=de.population,
                      max_generations=de.max_generations, init=init, on_generation=on_generation,
                      cancel=cancel, restart=restart, history_offset=history_offset, t_start=t_start,
                      evaluations=lambda: problem.evaluations, describe=pmap.values)
    return solver.solve(ev0=ev0)


def fit_setup(problem, cancel):
    """(case, de, pmap, cancel, ev0) of a prepared problem; refuses a problem
    with nothing to estimate."""
    case, pmap = problem.case, problem.pmap
    if pmap.n_free == 0:
        raise InputError("every parameter is fixed: nothing to estimate", case.source, "key [parameters]")
    return case, case.de, pmap, cancel or threading.Event(), problem.evaluations


def _distinct(minima, q0, tol_deg=DISTINCT_DEG):
    return all(math.degrees(float(quaternion_distance(q0, m.q0))) > tol_deg for m in minima)


def merge_minima(minima, found):
    """Add the minima ``found`` to ``minima``: a new one where distinct, else the better of the two."""
    for m in sorted(found, key=lambda m: m.J):
        if _distinct(minima, m.q0):
            minima.append(m)
        else:
            j = next(i for i, o in enumerate(minima)
                     if math.degrees(float(quaternion_distance(o.q0, m.q0))) <= DISTINCT_DEG)
            if m.J < minima[j].J:
                minima[j] = m
    minima.sort(key=lambda m: m.J)


@dataclass
class Search:
    """What :func:`search_minima` found.

    ``minima`` best first; ``history`` the ``(generation, J)`` pairs over all
    restarts; ``message`` is "" unless cancelled; ``report(stage, x, J)``
    sends a :class:`Progress` with the totals so far.
    """

    minima: list
    history: list
    generations: int
    message: str
    report: object


def progress_reporter(problem, t_start, ev0, on_generation, state):
    """``report(stage, x, J)``: a :class:`Progress` with the totals so far
    (``state``: the current ``restart`` and ``generations``)."""
    def report(stage, x, J):
        if on_generation is not None:
            el = time.perf_counter() - t_start
            on_generation(Progress(restart=state["restart"], generation=state["generations"], best_J=J,
                                   best=problem.pmap.values(x), evaluations=problem.evaluations - ev0,
                                   elapsed_s=el, stage=stage,
                                   evals_per_s=(problem.evaluations - ev0) / max(el, 1e-9)))
    return report


def turn_words(axis_name):
    """``describe(i)``: the turn of candidate ``i`` of :func:`workbench.fit.attitude.rotations_about`
    at :data:`ROTATION_STEP_DEG` about ``axis_name``, in words."""
    return lambda i: f"turned {i * ROTATION_STEP_DEG:.0f} deg about {axis_name}"


def turned_minima(problem, cands, minimum, cancel, source, axis_name, polish_each=True, until_floor=False,
                  describe=None):
    """The minima of the candidates ``cands`` (n, n_free), each polished
    (``polish_each``, else only wrapped into the box) and labelled ``source``
    plus ``describe(i)``, the turn that made candidate ``i`` > 0 (default
    :func:`turn_words` of ``axis_name``); until ``cancel`` is set, or, with
    ``until_floor``, until one reaches the noise floor."""
    describe = describe or turn_words(axis_name)
    found = []
    for i, c in enumerate(cands):
        if cancel.is_set():
            break
        xs = polish(problem, c)[0] if polish_each else wrap_free(problem.pmap, c)
        label = source + (f", {describe(i)}" if i else "")
        found.append(minimum(problem, xs, label))
        if until_floor and found[-1].at_floor:
            break
    return found


def start_minima(problem, x, t_start, ev0, on_generation, cancel, minimum, rotations, axis_name, source,
                 scan_stage, until_floor=False, describe=None):
    """A :class:`Search` from one start ``x`` instead of DE runs: ``x`` turned
    by ``rotations(x)`` about ``axis_name``, each candidate polished (as after a
    DE run of :func:`search_minima`), the distinct minima kept; with
    ``until_floor`` the turns stop at the first that reaches the noise floor
    (``x`` itself first); ``describe`` as in :func:`turned_minima`."""
    report = progress_reporter(problem, t_start, ev0, on_generation, {"restart": 0, "generations": 0})
    found = turned_minima(problem, rotations(x), minimum, cancel, source, axis_name, until_floor=until_floor,
                          describe=describe)
    if not found:
        found.append(minimum(problem, wrap_free(problem.pmap, x), source))
    minima: list = []
    merge_minima(minima, found)
    report(scan_stage, minima[0].x, minima[0].J)
    message = "cancelled: the best solution so far is reported" if cancel.is_set() else ""
    return Search(minima=minima, history=[], generations=0, message=message, report=report)


def search_minima(problem, t_start, ev0, on_generation, cancel, minimum, rotations, axis_name,
                  scan_stage, describe=None):
    """The restart loop common to methods S and G.

    Each DE run's best is turned about ``axis_name`` by ``rotations(x)``
    (the directions the data cannot fix; robust strategy only) and each
    candidate polished; distinct minima (> 5 deg apart at t0) are kept.
    Restarts stop once the best reaches the noise floor (:attr:`Minimum.at_floor`).

    Parameters
    ----------
    minimum : callable
        ``minimum(problem, x, source)`` -> :class:`Minimum`.
    rotations : callable
        ``rotations(x)`` -> candidates (n, n_free), the first ``x``.
    describe : callable, optional
        ``describe(i)``, the turn of candidate ``i`` in words (:func:`turned_minima`).

    Returns
    -------
    Search
    """
    de, pmap = problem.case.de, problem.pmap
    published = de.strategy == "published"
    minima, history, message = [], [], ""
    state = {"restart": 0, "generations": 0}
    report = progress_reporter(problem, t_start, ev0, on_generation, state)
    for k in range(1 if published else de.restarts):
        state["restart"] = k
        run = run_de(problem, de.seed + k, strategy="published" if published else "robust",
                     on_generation=on_generation, cancel=cancel, restart=k, t_start=t_start,
                     history_offset=state["generations"], ev0=ev0)
        state["generations"] += run.generations
        history.extend(run.history)
        if cancel.is_set():
            minima.append(minimum(problem, wrap_free(pmap, run.x), f"de seed {de.seed + k} (cancelled)"))
            message = "cancelled: the best solution so far is reported"
            break
        cands = np.atleast_2d(run.x) if published else rotations(run.x)
        found = turned_minima(problem, cands, minimum, cancel, f"de seed {de.seed + k}", axis_name,
                              polish_each=de.polish or not published, describe=describe)
        if not found:       # cancelled before the first polish
            found.append(minimum(problem, wrap_free(pmap, run.x), f"de seed {de.seed + k}"))
        merge_minima(minima, found)
        report(scan_stage, minima[0].x, minima[0].J)
        if minima[0].at_floor:
            break
    return Search(minima=minima, history=history, generations=state["generations"], message=message,
                  report=report)


def continuation_windows(t_end, first=CONTINUATION_FIRST, ratio=CONTINUATION_RATIO, t_start=0.0):
    """The window ends (s) of the arc continuation over the samples from ``t_start``
    to ``t_end``: windows of ``first`` of that span, each ``ratio`` times the
    last, up to ``t_end`` itself (the last)."""
    span = t_end - t_start
    ends, w = [], first * span
    while w < span / ratio ** 0.5:
        ends.append(t_start + w)
        w *= ratio
    return ends + [float(t_end)]


def continued_minimum(problem, x, minimum, cancel, source):
    """The minimum an arc continuation reaches from ``x``.

    A motion that turns many times over the arc is so sensitive to its
    rates and inertia that neighbouring valleys of J lie closer together
    than the errors of a start: a polish from a start near the truth can end
    in a narrow valley beside the truth's. On a short arc the valleys are
    wide; ``x`` is polished on the raw samples of the first window of
    :func:`continuation_windows`, then of each longer one, following one
    valley as it narrows (continuation in the arc length: the homotopy idea
    of E. L. Allgower and K. Georg, Introduction to Numerical Continuation
    Methods, SIAM, 2003, ch. 1).

    Returns
    -------
    Minimum
        Labelled ``source`` plus ", arc continuation".
    """
    t0, t1 = problem.sample_span() if hasattr(problem, "sample_span") else (0.0, float(problem.arc.t[-1]))
    ends = continuation_windows(t1, t_start=t0)
    try:
        for t_end in ends[:-1]:
            if cancel.is_set():
                break
            problem.continuation_end_s = t_end
            x = polish(problem, x, on="raw")[0]
    finally:
        problem.continuation_end_s = None
    if not cancel.is_set():
        x = polish(problem, x, on="raw")[0]
    return minimum(problem, x, source + ", arc continuation")


def continue_search(problem, search, x, minimum, cancel, source):
    """``search`` with the :func:`continued_minimum` from ``x`` among its minima
    (reported to the progress as the stage "arc continuation"); first when
    it reaches the noise floor and the best so far does not (with a
    whiteness test, the lowest J need not be the one at the floor)."""
    found = continued_minimum(problem, x, minimum, cancel, source)
    merge_minima(search.minima, [found])
    if found.at_floor and not search.minima[0].at_floor:
        search.minima[:] = [found] + [m for m in search.minima if m is not found]
    search.report("arc continuation", search.minima[0].x, search.minima[0].J)
    return search


@dataclass
class Estimate:
    """The final estimate: the polished best, its residuals, Jacobian and covariance.

    ``sigma`` is the 1-sigma of each free parameter by name; ``final`` the
    polished best as a :class:`Minimum` (also ``search.minima[0]``).
    """

    x: np.ndarray
    jac: np.ndarray
    res: np.ndarray
    final: Minimum
    cov: np.ndarray
    correlation: np.ndarray
    sigma: dict
    search: Search


def final_estimate(problem, search, cancel, minimum, stage, on="fit", label=", polished",
                   scale_by_residual=True):
    """Polish the best minimum, then the Jacobian and the covariance at it.

    Parameters
    ----------
    problem : fit problem
    search : Search
    cancel : threading.Event
    minimum : callable
        As for :func:`search_minima`.
    stage : str
        The progress stage of the polish.
    on : {"fit", "raw"}
        What the polish fits (:func:`workbench.fit.polish.polish`).
    label : str
        Appended to the best minimum's source when polished.
    scale_by_residual : bool
        False for a likelihood (no residual variance to scale by): the
        covariance is then ``(J^T J)^-1`` of the deviance residuals. A
        problem with an ``estimate_covariance(x, jac, res)`` method (method G)
        computes its own covariance instead.

    Returns
    -------
    Estimate
    """
    de, pmap = problem.case.de, problem.pmap
    best = search.minima[0]
    x = best.x
    if de.polish and not cancel.is_set():
        search.report(stage, x, best.J)
        x, jac, res = polish(problem, x, on=on, max_nfev=40)
    else:
        res = problem.raw_residuals(x[None, :])[0]
        jac = central_jacobian(problem.raw_residuals, x, steps(pmap))
    final = minimum(problem, x, best.source + (label if de.polish else ""))
    search.minima[0] = final
    own = getattr(problem, "estimate_covariance", None)
    if own is not None:
        # a problem that knows its residuals' structure (degrees of freedom, correlation)
        cov, corr = own(x, jac, res)
    else:
        cov, corr = covariance(jac, res, pmap.n_free)
    if not scale_by_residual and own is None:
        # a likelihood, not a least-squares fit: the Gauss-Newton information
        # J^T J of the deviance residuals is used unscaled (an approximation
        # of the Fisher information; no residual variance to scale by)
        cov = cov / max(float(res @ res) / max(len(res) - pmap.n_free, 1), 1e-300)
    sig = np.sqrt(np.maximum(np.diag(cov), 0.0))
    return Estimate(x=x, jac=jac, res=res, final=final, cov=cov, correlation=corr,
                    sigma={n: float(s) for n, s in zip(pmap.free, sig, strict=True)}, search=search)
