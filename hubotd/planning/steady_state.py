"""The breeding step both trajectory GAs share (seed 2005 §2.5 and seed 2004 §2.3).

Both are steady-state GAs over trajectories (population, m configurations, n joints): each step
deletes the ``k`` least fit (never the best), draws ``k`` parents at random from the rest, takes
each configuration — its n joints together — from the best individual with the crossover rate
(elite crossover), and mutates every gene with a Gaussian whose spread grows with the parent's
place between the survivors' best and worst fitness (adaptive mutation: eq. 12 of the 2005
paper, eq. 1 of the 2004 one). Fitness is minimised. Pure numpy; the caller clips the children
to its limits, evaluates them and puts them in place of ``worst``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]


def breed(
    population: FloatArray,
    fitness: FloatArray,
    k: int,
    *,
    crossover_rate: float,
    mutation_rate: float,
    alpha: FloatArray,
    beta: FloatArray,
    rng: np.random.Generator,
) -> tuple[IntArray, FloatArray]:
    """One step's ``worst`` indices (k,) and their replacements (k, m, n), not yet clipped.

    ``alpha`` and ``beta`` (n,) are the per-joint coefficient and offset of the adaptive
    mutation; ``k`` must be smaller than the population, so the best always survives.
    """
    order = np.argsort(fitness, kind="stable")
    worst: IntArray = order[-k:]  # order[0] is the best: k < population keeps it
    survivors = order[:-k]
    parents = survivors[rng.integers(survivors.size, size=k)]
    best = population[order[0]]

    # Elite crossover: each configuration (its n joints together) from the best with the
    # crossover rate, else the parent's.
    take = rng.random((k, population.shape[1], 1)) < crossover_rate
    children: FloatArray = np.where(take, best[None], population[parents])

    # Adaptive mutation, scaled by the parent's place between f_min and f_max of the
    # population that survived the deletion.
    f = fitness[survivors]
    f_min, f_max = float(f.min()), float(f.max())
    spread = f_max - f_min
    relative = (fitness[parents] - f_min) / spread if spread > 0.0 else np.zeros(k)
    sigma = alpha[None, :] * relative[:, None] + beta[None, :]  # (k, n)
    step = sigma[:, None, :] * rng.standard_normal(children.shape)
    if mutation_rate < 1.0:
        step *= rng.random(children.shape) < mutation_rate
    return worst, children + step
