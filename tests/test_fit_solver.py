"""The fitting core: the stop rule and the DE solver against scipy's own run."""

import numpy as np
from scipy.optimize import differential_evolution

from workbench.fit.de import DESolver, latin_hypercube
from workbench.fit.evolution import rastrigin
from workbench.fit.stop import StopRule


def test_absolute_rule_waits_for_patience_and_the_minimum_budget():
    rule = StopRule(patience=3, tol=1e-6, collapse=False, min_generations=5)
    flat = [1.0] * 5
    assert not rule.should_stop(flat, np.ones(4))          # 5 generations: not past the minimum
    assert rule.should_stop(flat + [1.0], np.ones(4))
    assert not rule.should_stop([2.0, 1.5, 1.2, 1.0, 0.9, 0.5], np.ones(4))


def test_collapse_is_required_when_asked():
    rule = StopRule(patience=2, tol=1e-6)
    stalled = [1.0, 1.0, 1.0]
    assert not rule.should_stop(stalled, np.array([1.0, 1.5, 2.0]))
    assert rule.should_stop(stalled, np.array([1.0, 1.001, np.inf]))      # non-finite members ignored
    assert not rule.should_stop(stalled, np.array([np.inf, np.inf]))      # nothing finite: no collapse


def test_relative_rule_scales_tol_by_the_best():
    rule = StopRule(patience=1, tol=0.01, relative=True, collapse_rel=0.02, collapse_abs=1e-12)
    assert rule.should_stop([100.0, 99.5], np.array([99.5, 100.0]))        # 0.5 < 0.01 * 99.5
    assert not rule.should_stop([100.0, 98.0], np.array([98.0, 98.0]))
    # an exact fit: J = 0 everywhere collapses through the absolute term
    assert rule.collapsed(np.zeros(5)) and not StopRule(patience=1, tol=0.01).collapsed(np.full(5, -1.0))


def test_solver_is_scipy_with_the_rule_in_its_callback():
    lo, hi = np.full(3, -5.12), np.full(3, 5.12)
    init = latin_hypercube(lo, hi, 20, np.random.default_rng(4))
    rule = StopRule(patience=10, tol=1e-8)
    run = DESolver(objective=rastrigin, lower=lo, upper=hi, stop=rule, seed=4, init=init,
                   max_generations=300).solve()
    best = []

    def callback(intermediate_result):
        r = intermediate_result
        best.append(float(r.fun))
        if rule.should_stop(best, r.population_energies):
            raise StopIteration

    ref = differential_evolution(lambda xT: rastrigin(xT.T), list(zip(lo, hi, strict=True)), maxiter=300,
                                 init=init, recombination=0.9, rng=np.random.default_rng(4),
                                 callback=callback, polish=False, tol=0.0, atol=0.0, updating="deferred",
                                 vectorized=True, strategy="currenttobest1bin", mutation=(0.5, 1.0))
    np.testing.assert_array_equal(run.x, ref.x)
    assert run.J == ref.fun and run.generations == len(best) and run.stopped_by == "converged"
    assert [j for _, j in run.history] == best and run.population.shape == (20, 3)


def test_a_population_of_equal_J_runs_on_until_the_rule_or_the_budget_ends_it():
    # scipy's own convergence test (std of J <= atol + tol * |mean J|) passes for
    # std exactly 0 when both are 0; the solver's stop belongs to its rule only
    lo, hi = np.zeros(2), np.ones(2)
    flat = DESolver(objective=lambda X: np.zeros(len(X)), lower=lo, upper=hi, seed=1, population=8,
                    stop=StopRule(patience=5, tol=0.0, collapse=False), max_generations=30).solve()
    assert flat.generations == 30 and flat.stopped_by == "max_generations"
    ruled = DESolver(objective=lambda X: np.zeros(len(X)), lower=lo, upper=hi, seed=1, population=8,
                     stop=StopRule(patience=5, tol=1e-9, collapse=False), max_generations=30).solve()
    assert ruled.generations == 6 and ruled.stopped_by == "converged"


def test_the_stall_rule_of_rand1_stops_short_of_the_minimum_the_collapse_rule_reaches():
    # truth: rastrigin's global minimum is 0 at the origin. rand/1 improves its
    # best member rarely while the population is spread, so the published
    # stall rule (best J, a window of patience generations) ends the run far
    # from it; the collapse rule on the same seed runs on into the minimum
    from workbench.fit.search import stop_rule
    from workbench.io.case import DESettings

    lo, hi = np.full(4, -5.12), np.full(4, 5.12)

    def run(rule):
        de = DESettings(tol=1e-3, patience=5, min_generations=0, strategy="published", stop_rule=rule)
        return DESolver(objective=rastrigin, lower=lo, upper=hi, stop=stop_rule(de, "published"), seed=3,
                        strategy="published", population=40, max_generations=3000).solve()

    assert not stop_rule(DESettings(strategy="published"), "published").collapse    # auto: the stall rule
    assert stop_rule(DESettings(), "robust").collapse                                # auto: the collapse rule
    stall, collapse = run("stall"), run("collapse")
    assert stall.stopped_by == collapse.stopped_by == "converged"
    assert stall.generations < collapse.generations
    assert stall.J > 1.0 and collapse.J < 1e-6
