"""DE/rand/1/bin step by step (workbench.fit.evolution) against its published
definition (Storn & Price, J. Global Optim. 11, 1997) and a known optimum,
and the population that run_de hands to its on_generation callback."""

import dataclasses

import numpy as np
import pytest
from scipy.optimize import differential_evolution
from test_simulate import SAMPLE

from workbench.fit import evolution as ev
from workbench.fit.search import run_de
from workbench.io.case import load_case
from workbench.methods import build_problem

BOUNDS = [(-5.12, 5.12), (-5.12, 5.12)]


def test_rastrigin_has_its_published_minimum_and_grid_of_local_minima():
    # global minimum 0 at the origin; at integer points f = sum x^2
    assert ev.rastrigin([0.0, 0.0]) == 0.0
    assert ev.rastrigin([[1.0, -2.0]])[0] == pytest.approx(5.0, abs=1e-12)


def test_mutation_uses_three_distinct_other_members():
    rng = np.random.default_rng(0)
    idx = ev.mutation_indices(12, rng)
    for i, r in enumerate(idx):
        assert len(set(r)) == 3 and i not in r


def test_mutant_is_r1_plus_F_times_difference():
    pop = np.array([[0.0, 0.0], [1.0, 2.0], [3.0, -1.0], [-2.0, 5.0]])
    idx = np.array([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]])
    v = ev.mutate(pop, 0.5, idx)
    # by hand: v_0 = x1 + 0.5 (x2 - x3) = (1, 2) + 0.5 (5, -6)
    assert v[0] == pytest.approx([3.5, -1.0])
    assert v[3] == pytest.approx([0.0 + 0.5 * (1.0 - 3.0), 0.0 + 0.5 * (2.0 + 1.0)])


@pytest.mark.parametrize("CR", [0.0, 0.3, 1.0])
def test_binomial_crossover_takes_CR_of_the_mutant_and_always_one(CR):
    rng = np.random.default_rng(1)
    n, d = 4000, 5
    x, v = np.zeros((n, d)), np.ones((n, d))
    u, take = ev.crossover(x, v, CR, rng)
    assert np.array_equal(u, take.astype(float))
    per = take.sum(axis=1)
    assert per.min() >= 1
    # expected coordinates from the mutant: j_rand plus CR of the other d - 1
    # (statistical tolerance: 5 standard errors of the mean)
    mean = 1 + CR * (d - 1)
    se = np.sqrt(CR * (1 - CR) * (d - 1) / n)
    assert abs(per.mean() - mean) <= 5 * se + 1e-12


def test_selection_is_greedy_and_never_worsens():
    rng = np.random.default_rng(2)
    pop = ev.initial_population(BOUNDS, 30, rng)
    e = ev.rastrigin(pop)
    g = ev.de_generation(ev.rastrigin, pop, e, BOUNDS, rng=rng)
    assert np.all(g.next_energies <= g.energies)
    assert np.array_equal(g.next_population[g.accepted], g.trials[g.accepted])
    assert np.array_equal(g.next_population[~g.accepted], g.population[~g.accepted])
    lo, hi = np.array(BOUNDS).T
    assert np.all((g.trials >= lo) & (g.trials <= hi))


def test_evolve_finds_the_global_minimum_like_scipy():
    # outside truth: the analytic optimum (0 at the origin), which scipy's
    # independent rand1bin implementation with the same F, CR also reaches
    gens = ev.evolve(ev.rastrigin, BOUNDS, n=30, generations=150, F=0.5, CR=0.9, seed=3)
    best = gens[-1].next_population[np.argmin(gens[-1].next_energies)]
    assert np.linalg.norm(best) < 1e-3
    ref = differential_evolution(ev.rastrigin, BOUNDS, strategy="rand1bin", mutation=0.5,
                                 recombination=0.9, popsize=15, rng=3, polish=False, tol=1e-12)
    assert np.linalg.norm(ref.x) < 1e-3
    assert min(g.next_energies.min() for g in gens) == pytest.approx(0.0, abs=1e-4)


def test_run_de_reports_its_population_each_generation():
    case = load_case(SAMPLE)
    case = case.replace(duration_s=1200.0, de=dataclasses.replace(case.de, population=20))
    pr = build_problem(case)
    seen = []
    run_de(pr, seed=1, settings=dataclasses.replace(case.de, max_generations=3, min_generations=0),
           on_generation=seen.append)
    assert len(seen) == 3
    for p in seen:
        assert p.population.shape == (20, pr.pmap.n_free)
        assert np.all((p.population >= pr.pmap.lower) & (p.population <= pr.pmap.upper))
        # the energies are J of those members, recomputed independently
        assert p.population_energies == pytest.approx(pr.objective(p.population), rel=1e-12)
        assert p.best_J == pytest.approx(p.population_energies.min(), rel=1e-12)
