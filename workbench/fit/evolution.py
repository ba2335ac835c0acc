"""Differential evolution spelled out step by step (for teaching).

The fits use scipy's ``differential_evolution`` (:class:`workbench.fit.de.DESolver`).
This module writes one generation of the classic scheme the papers use,
DE/rand/1/bin (R. Storn and K. Price, "Differential evolution - a simple and
efficient heuristic for global optimization over continuous spaces",
J. Global Optim. 11, 341-359, 1997), as separate small functions on arrays,
so a notebook can show each step:

1. **mutation**: for each member ``x_i`` pick three other distinct members
   ``r1, r2, r3`` and form the mutant ``v_i = x_r1 + F (x_r2 - x_r3)``;
2. **crossover** (binomial): the trial ``u_i`` takes each coordinate from
   ``v_i`` with probability ``CR``, and one random coordinate ``j_rand``
   always, else from ``x_i``;
3. **selection** (greedy): ``u_i`` replaces ``x_i`` when ``f(u_i) <= f(x_i)``.

Populations are arrays of shape (N, d); objective functions take (N, d) and
return (N,).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workbench.core.errors import InputError


def rastrigin(X, a=10.0):
    """Rastrigin's function ``a d + sum_j (x_j^2 - a cos(2 pi x_j))``.

    A standard multimodal test function (L. A. Rastrigin, "Systems of
    extremal control", 1974; H. Muehlenbein et al., Parallel Computing 17,
    1991): a regular grid of local minima near the integers, the global
    minimum 0 at the origin.

    Parameters
    ----------
    X : array_like, shape (..., d)

    Returns
    -------
    ndarray, shape (...)
    """
    X = np.asarray(X, dtype=float)
    return a * X.shape[-1] + np.sum(X * X - a * np.cos(2.0 * np.pi * X), axis=-1)


def _check_bounds(bounds):
    b = np.asarray(bounds, dtype=float)
    if b.ndim != 2 or b.shape[1] != 2 or np.any(b[:, 1] <= b[:, 0]):
        raise InputError("bounds must be a list of (low, high) pairs with low < high",
                         "evolution", "bounds")
    return b[:, 0], b[:, 1]


def initial_population(bounds, n, rng):
    """``n`` members drawn uniformly in the box ``bounds`` ((d, 2)), shape (n, d)."""
    lo, hi = _check_bounds(bounds)
    return lo + rng.random((int(n), len(lo))) * (hi - lo)


def mutation_indices(n, rng):
    """For each member i, three distinct indices ``r1, r2, r3``, all != i.

    Returns
    -------
    ndarray of int, shape (n, 3)
    """
    if n < 4:
        raise InputError(f"DE/rand/1 needs at least 4 members, not {n}", "evolution", "n")
    out = np.empty((n, 3), dtype=int)
    for i in range(n):
        others = np.delete(np.arange(n), i)
        out[i] = rng.choice(others, size=3, replace=False)
    return out


def mutate(population, F, indices):
    """Mutants ``v_i = x_r1 + F (x_r2 - x_r3)`` (Storn & Price 1997, eq. 2).

    Parameters
    ----------
    population : ndarray (n, d)
    F : float
        Differential weight (the papers use 0.5).
    indices : ndarray of int (n, 3)
        From :func:`mutation_indices`.
    """
    x = np.asarray(population, dtype=float)
    r1, r2, r3 = indices[:, 0], indices[:, 1], indices[:, 2]
    return x[r1] + F * (x[r2] - x[r3])


def crossover(population, mutants, CR, rng):
    """Binomial crossover (Storn & Price 1997, eq. 4).

    Returns
    -------
    trials : ndarray (n, d)
    from_mutant : ndarray of bool (n, d)
        Which coordinates came from the mutant (at least one per member).
    """
    x = np.asarray(population, dtype=float)
    n, d = x.shape
    take = rng.random((n, d)) < CR
    take[np.arange(n), rng.integers(0, d, size=n)] = True       # j_rand
    return np.where(take, mutants, x), take


def keep_in_bounds(trials, bounds, rng):
    """Coordinates outside ``bounds`` are drawn again uniformly inside.

    The papers are silent on bounds; this is what scipy's
    ``differential_evolution`` does.
    """
    lo, hi = _check_bounds(bounds)
    u = np.array(trials, dtype=float)
    out = (u < lo) | (u > hi)
    u[out] = (lo + rng.random(u.shape) * (hi - lo))[out]
    return u


def select(population, energies, trials, trial_energies):
    """Greedy selection: a trial replaces its parent when it is no worse.

    Returns
    -------
    population, energies : ndarray
        The next generation.
    accepted : ndarray of bool (n,)
    """
    accepted = np.asarray(trial_energies) <= np.asarray(energies)
    pop = np.where(accepted[:, None], trials, population)
    return pop, np.where(accepted, trial_energies, energies), accepted


@dataclass
class Generation:
    """Everything one DE/rand/1/bin generation did (for display)."""

    population: np.ndarray        # (n, d) before
    energies: np.ndarray          # (n,)
    indices: np.ndarray           # (n, 3): r1, r2, r3
    mutants: np.ndarray           # (n, d)
    from_mutant: np.ndarray       # (n, d) bool
    trials: np.ndarray            # (n, d), inside the bounds
    trial_energies: np.ndarray    # (n,)
    accepted: np.ndarray          # (n,) bool
    next_population: np.ndarray   # (n, d) after selection
    next_energies: np.ndarray     # (n,)


def de_generation(func, population, energies, bounds, F=0.5, CR=0.9, rng=None):
    """One generation of DE/rand/1/bin: mutation, crossover, selection.

    Parameters
    ----------
    func : callable
        Vectorised objective, (n, d) -> (n,).
    population : ndarray (n, d)
    energies : ndarray (n,)
        ``func(population)``.
    bounds : array_like (d, 2)
    F, CR : float
        Differential weight and crossover probability (papers: 0.5, 0.9).
    rng : numpy.random.Generator

    Returns
    -------
    Generation
    """
    rng = rng if rng is not None else np.random.default_rng()
    idx = mutation_indices(len(population), rng)
    v = mutate(population, F, idx)
    u, take = crossover(population, v, CR, rng)
    u = keep_in_bounds(u, bounds, rng)
    fu = np.asarray(func(u), dtype=float)
    pop, e, acc = select(population, energies, u, fu)
    return Generation(population=np.array(population), energies=np.array(energies), indices=idx,
                      mutants=v, from_mutant=take, trials=u, trial_energies=fu, accepted=acc,
                      next_population=pop, next_energies=e)


def evolve(func, bounds, n=20, generations=50, F=0.5, CR=0.9, seed=0):
    """Run DE/rand/1/bin for a fixed number of generations.

    Returns
    -------
    list of Generation
        One per generation; ``[-1].next_population`` is the final population.
    """
    rng = np.random.default_rng(seed)
    pop = initial_population(bounds, n, rng)
    e = np.asarray(func(pop), dtype=float)
    out = []
    for _ in range(int(generations)):
        g = de_generation(func, pop, e, bounds, F=F, CR=CR, rng=rng)
        out.append(g)
        pop, e = g.next_population, g.next_energies
    return out
