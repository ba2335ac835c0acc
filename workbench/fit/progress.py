"""What a running fit reports once per generation (to a progress bar, the app)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Progress:
    """What a caller sees once per generation."""

    restart: int
    generation: int
    best_J: float
    best: dict
    evaluations: int
    elapsed_s: float
    evals_per_s: float
    stage: str = "de"
    #: the DE population after this generation, (N, n_free) in SI and in the
    #: order of ``Problem.pmap.free``, and its J (N,); None outside DE
    population: np.ndarray = None
    population_energies: np.ndarray = None
    #: True for the DE search that runs after the Sun-vector start of method
    #: S missed the noise floor
    fallback: bool = False
