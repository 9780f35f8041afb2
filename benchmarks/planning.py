"""One human-evaluation round of the interactive GA, and the FSVF over a population's hands.

Measured in the same run, on the right arm, target (0.35, −0.25, 0.95) m, from q = 0, against an
FSVF that has learned a few random scores (so its weights are not uniform):

1. ``round_ms``: one :meth:`InteractiveGA.evolve` with the default ``IGAParams`` — the
   population of 200 re-scored in one batch, then T internal evaluations (1,000 by default;
   Table 1 gives 200) in batches of ``children_per_step`` (24 genes, FK + FSVF + eq. 11, with
   the round's via-point immigrants and the final reach refinement) — the robot's thinking time
   between two human scores (the bound set for it: ≤ 50 ms). Baseline: the
   same steady-state GA written with DEAP's operators (``deap_*``): DEAP has no steady-state
   driver, so the loop is written here, as DEAP's maintainers advise, one child and one
   evaluation per step: ``selWorst`` deleted, ``selRandom`` parent, elite crossover with the
   best (each configuration of 4 genes from the best with the crossover rate), eq. 12 through
   ``mutGaussian`` with per-gene σ, clipped to the joint limits. ``deap_round_ms`` is its 200
   evaluations only (no re-score, which favours DEAP); ``deap_round_with_rescore_ms`` adds the
   population's re-score, the same work as ``evolve``. Both GAs run 5 rounds from the same
   initial population, so their best fitness shows the comparison is between equal searches.
2. ``fsvf_1200_ms``: :meth:`StateValueFunction.value` on 1,200 hand positions (a population's
   200 trajectories × 6 configurations). Baselines: :func:`value_rule_by_rule` (eq. 6–8 over the
   343 rules, numpy over the points) and simpful 2.x (3 inputs × 7 Gaussian sets, 343 Sugeno
   rules with crisp outputs, product AND), which infers one point per call and is timed on a few
   points, then extrapolated to 1,200; its output is checked against ``value``.

Prints a table, then one JSON object as the last line. Nothing is asserted on time.
"""

# ruff: noqa: E402 - the sys.path fix below has to run before the project imports
from __future__ import annotations

import sys
from pathlib import Path

# Run as a script, this file's folder is first on sys.path, and benchmarks/protocol.py would
# shadow the ``protocol`` package.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

import argparse
import contextlib
import io
import itertools
import json
import random
import statistics
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import simpful as sf  # type: ignore[import-untyped]
from deap import base, creator, tools  # type: ignore[import-untyped]

from hubotd.knowledge.fsvf import StateValueFunction, value_rule_by_rule
from hubotd.knowledge.params import FloatArray, FSVFParams
from hubotd.planning.iga import IGAParams, InteractiveGA
from hubotd.planning.kinematics import arm

TARGET = (0.35, -0.25, 0.95)
SEED = 2005

creator.create("FitnessMin", base.Fitness, weights=(-1.0,))
creator.create("Individual", list, fitness=creator.FitnessMin)


def timed_ms(fn: Callable[[], object], repeats: int) -> list[float]:
    """Wall milliseconds of each of ``repeats`` calls."""
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t0) * 1e3)
    return out


def p90(samples: Sequence[float]) -> float:
    return float(np.percentile(samples, 90))


def trained_fsvf(rng: np.random.Generator, updates: int = 8) -> StateValueFunction:
    """An FSVF after a few eq. 9 updates with random scores along random hand paths."""
    chain, p = arm("r"), IGAParams()
    fsvf = StateValueFunction(FSVFParams())
    frac = np.arange(1, p.configurations + 1)[:, None] / p.configurations
    for _ in range(updates):
        final = rng.uniform(chain.lower, chain.upper)
        fsvf.update(chain.positions(frac * final), float(rng.integers(0, 10)))
    return fsvf


def make_ga(fsvf: StateValueFunction, seed: int) -> InteractiveGA:
    chain = arm("r")
    limits = np.column_stack([chain.lower, chain.upper])
    ga = InteractiveGA(IGAParams(), chain.positions, fsvf, limits, np.random.default_rng(seed))
    ga.start(np.zeros(chain.dof), np.array(TARGET))
    return ga


def cx_elite(child: list[float], best: Sequence[float], rate: float, width: int) -> list[float]:
    """Elite crossover in place: each configuration (``width`` genes) from the best at ``rate``."""
    for start in range(0, len(child), width):
        if random.random() < rate:
            child[start : start + width] = best[start : start + width]
    return child


class DeapGA:
    """The InteractiveGA's search with DEAP's individuals and operators, one child per step."""

    def __init__(self, ga: InteractiveGA, seed: int) -> None:
        p = self.params = ga.params
        self.task, self.fk, self.fsvf = ga.task, ga.fk, ga.fsvf
        m, n = p.configurations, p.joints
        self.lower = np.tile(ga.lower, m).tolist()
        self.upper = np.tile(ga.upper, m).tolist()
        self.alpha = list(p.mutation_scale) * m
        self.beta = list(p.mutation_offset) * m
        tb = self.toolbox = base.Toolbox()
        tb.register("evaluate", self.evaluate)
        tb.register("mate", cx_elite, rate=p.crossover_rate, width=n)
        tb.register("mutate", tools.mutGaussian, mu=[0.0] * (m * n), indpb=p.mutation_rate)
        # The same initial population as the InteractiveGA's, as DEAP individuals.
        self.population = [creator.Individual(row.ravel().tolist()) for row in ga.population]
        for ind in self.population:
            ind.fitness.values = tb.evaluate(ind)
        random.seed(seed)

    def evaluate(self, individual: Sequence[float]) -> tuple[float]:
        """Eq. 11 for one individual, the terms of InteractiveGA.evaluate."""
        p, task = self.params, self.task
        q = np.array(individual).reshape(p.configurations, p.joints)
        hands = self.fk(q)
        dist = np.linalg.norm(hands - task.zone_centres, axis=1)
        reach = float(np.linalg.norm(hands[-1] - task.target))
        penalty = float(np.maximum(dist - task.zone_radii, 0.0).sum()) + reach
        steps = np.diff(q, axis=0, prepend=task.initial_q[None, :])
        motion = float(np.sum(steps * steps))
        value = float(self.fsvf.value(hands).sum())
        return (p.w_penalty * penalty + p.w_motion * motion + p.w_value * value,)

    def round(self, evaluations: int, rescore: bool = False) -> float:
        """``evaluations`` steady-state steps; returns the best fitness."""
        pop, tb = self.population, self.toolbox
        if rescore:  # what InteractiveGA.evolve does first: the FSVF may have learned
            for ind in pop:
                ind.fitness.values = tb.evaluate(ind)
        best = tools.selBest(pop, 1)[0]  # then tracked: deleting the worst never removes it
        for _ in range(evaluations):
            worst = tools.selWorst(pop, 1)[0]
            del pop[next(i for i, ind in enumerate(pop) if ind is worst)]
            parent = tools.selRandom(pop, 1)[0]
            child = tb.mate(tb.clone(parent), best)
            f = [-ind.fitness.wvalues[0] for ind in pop]  # wvalues: a field, values a property
            f_min, f_max = min(f), max(f)
            spread = f_max - f_min
            rel = (parent.fitness.values[0] - f_min) / spread if spread > 0.0 else 0.0
            sigma = [a * rel + b for a, b in zip(self.alpha, self.beta, strict=True)]
            (child,) = tb.mutate(child, sigma=sigma)
            bounds = zip(child, self.lower, self.upper, strict=True)
            child[:] = [min(max(g, lo), hi) for g, lo, hi in bounds]
            child.fitness.values = tb.evaluate(child)
            pop.append(child)
            if child.fitness > best.fitness:
                best = child
        return float(best.fitness.values[0])

    def best(self) -> FloatArray:
        ind = tools.selBest(self.population, 1)[0]
        out: FloatArray = np.array(ind).reshape(self.params.configurations, self.params.joints)
        return out


def simpful_system(fsvf: StateValueFunction) -> Any:
    """The FSVF as a simpful Sugeno system: exp(−(x−a)²/b) is a Gaussian of σ = √(b/2)."""
    fs = sf.FuzzySystem(operators=["AND_PRODUCT"], show_banner=False, verbose=False)
    k = fsvf.params.sets_per_axis
    for axis, name in enumerate("xyz"):
        sets = [
            sf.GaussianFuzzySet(
                mu=float(fsvf.centres[axis, a]),
                sigma=float(np.sqrt(fsvf.widths[axis, a] / 2.0)),
                term=f"s{a}",
            )
            for a in range(k)
        ]
        fs.add_linguistic_variable(name, sf.LinguisticVariable(sets, concept=name))
    rules = []
    for a, b, c in itertools.product(range(k), repeat=3):
        fs.set_crisp_output_value(f"w_{a}_{b}_{c}", float(fsvf.weights[a, b, c]))
        rules.append(f"IF (x IS s{a}) AND (y IS s{b}) AND (z IS s{c}) THEN (v IS w_{a}_{b}_{c})")
    fs.add_rules(rules)
    return fs


def simpful_values(fs: Any, points: FloatArray) -> FloatArray:
    """simpful's Sugeno output at each point, one inference per point (its only mode)."""
    out = np.empty(points.shape[0])
    for i, point in enumerate(points):
        for name, coordinate in zip("xyz", point, strict=True):
            fs.set_variable(name, float(coordinate))
        out[i] = float(fs.Sugeno_inference(["v"])["v"])
    return out


def compare_search(fsvf: StateValueFunction, seeds: int, rounds: int) -> dict[str, float]:
    """Both GAs from the same initial populations: mean best fitness and reach after ``rounds``."""
    fit, deap_fit, reach, deap_reach, diff = [], [], [], [], 0.0
    for s in range(seeds):
        ga = make_ga(fsvf, SEED + s)
        dg = DeapGA(ga, SEED + s)
        # The DEAP fitness is eq. 11 as InteractiveGA.evaluate computes it, to rounding.
        own = np.array([ind.fitness.values[0] for ind in dg.population])
        diff = max(diff, float(np.max(np.abs(own - ga.fitness))))
        for _ in range(rounds):
            ga.evolve()
            dg.round(ga.params.internal_evaluations)
        best, best_f = ga.best()
        fit.append(best_f)
        reach.append(float(ga.evaluate(best[None]).reach_error[0]))
        deap_best = dg.best()
        deap_fit.append(float(ga.evaluate(deap_best[None]).fitness[0]))
        deap_reach.append(float(ga.evaluate(deap_best[None]).reach_error[0]))
    return {
        "round_best_fitness": round(statistics.mean(fit), 4),
        "deap_best_fitness": round(statistics.mean(deap_fit), 4),
        "round_best_reach_mm": round(statistics.mean(reach) * 1e3, 2),
        "deap_best_reach_mm": round(statistics.mean(deap_reach) * 1e3, 2),
        "deap_vs_iga_fitness_max_abs_diff": diff,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=30, help="timed rounds (median reported)")
    parser.add_argument("--quick", action="store_true", help="small counts, a smoke run")
    args = parser.parse_args()
    quick = bool(args.quick)
    rounds = 3 if quick else max(1, int(args.rounds))
    deap_rounds = 2 if quick else max(1, rounds // 3)
    search_seeds, search_rounds = (1, 2) if quick else (3, 5)
    fsvf_repeats, oracle_repeats = (20, 2) if quick else (300, 15)
    simpful_points, simpful_repeats = (5, 1) if quick else (50, 3)

    fsvf = trained_fsvf(np.random.default_rng(SEED))
    params = IGAParams()

    # 1. One human-evaluation round.
    ga = make_ga(fsvf, SEED)
    ga.evolve()  # warm-up
    round_times = timed_ms(ga.evolve, rounds)
    dg = DeapGA(make_ga(fsvf, SEED), SEED)
    dg.round(params.internal_evaluations)  # warm-up
    deap_times = timed_ms(lambda: dg.round(params.internal_evaluations), deap_rounds)
    deap_rescore = timed_ms(lambda: dg.round(params.internal_evaluations, True), deap_rounds)
    search = compare_search(fsvf, search_seeds, search_rounds)

    # 2. The FSVF on a population's hands.
    fresh = make_ga(fsvf, SEED + 100)
    points = arm("r").positions(fresh.population.reshape(-1, params.joints))
    fsvf_ms = statistics.median(timed_ms(lambda: fsvf.value(points), fsvf_repeats))
    oracle_ms = statistics.median(
        timed_ms(lambda: value_rule_by_rule(fsvf, points), oracle_repeats)
    )
    few = points[:: points.shape[0] // simpful_points][:simpful_points]
    with contextlib.redirect_stdout(io.StringIO()):  # simpful announces the model type once
        fs = simpful_system(fsvf)
        simpful_out = simpful_values(fs, few)
    simpful_diff = float(np.max(np.abs(simpful_out - fsvf.value(few))))
    simpful_few_ms = statistics.median(timed_ms(lambda: simpful_values(fs, few), simpful_repeats))
    simpful_ms = simpful_few_ms * points.shape[0] / few.shape[0]

    round_ms, deap_ms = statistics.median(round_times), statistics.median(deap_times)
    result: dict[str, object] = {
        "round_ms": round(round_ms, 3),
        "round_p90_ms": round(p90(round_times), 3),
        "rounds": rounds,
        "population": params.population,
        "internal_evaluations": params.internal_evaluations,
        "genes": params.joints * params.configurations,
        "deap_round_ms": round(deap_ms, 3),
        "deap_round_p90_ms": round(p90(deap_times), 3),
        "deap_round_with_rescore_ms": round(statistics.median(deap_rescore), 3),
        "deap_rounds": deap_rounds,
        "speedup_vs_deap": round(deap_ms / round_ms, 2),
        **search,
        "search_seeds": search_seeds,
        "search_rounds": search_rounds,
        "fsvf_points": int(points.shape[0]),
        "fsvf_weight_spread": round(float(np.ptp(fsvf.weights)), 4),
        "fsvf_1200_ms": round(fsvf_ms, 4),
        "fsvf_rule_by_rule_ms": round(oracle_ms, 3),
        "fsvf_rule_by_rule_max_abs_diff": float(
            np.max(np.abs(value_rule_by_rule(fsvf, points) - fsvf.value(points)))
        ),
        "simpful_1200_ms": round(simpful_ms, 1),
        "simpful_extrapolated_from_points": int(few.shape[0]),
        "simpful_max_abs_diff": simpful_diff,
        "fsvf_speedup": round(oracle_ms / fsvf_ms, 1),
        "fsvf_speedup_vs_simpful": round(simpful_ms / fsvf_ms),
        "goals": {
            "round_ms<=5": round_ms <= 5.0,
            "speedup_vs_deap>=20": deap_ms / round_ms >= 20.0,
            "fsvf_1200_ms<=0.2": fsvf_ms <= 0.2,
        },
    }
    rows = [
        ("IGA round (evolve, T=200)", f"{round_ms:.3f} ms", f"p90 {p90(round_times):.3f} ms"),
        ("DEAP round (200 evaluations)", f"{deap_ms:.3f} ms", f"{deap_ms / round_ms:.1f}x"),
        ("DEAP round + population re-score", f"{result['deap_round_with_rescore_ms']} ms", ""),
        (
            f"best fitness after {search_rounds} rounds IGA/DEAP",
            f"{search['round_best_fitness']} / {search['deap_best_fitness']}",
            f"reach {search['round_best_reach_mm']} / {search['deap_best_reach_mm']} mm",
        ),
        ("FSVF value, 1,200 points", f"{fsvf_ms:.4f} ms", ""),
        ("FSVF rule by rule, 1,200 points", f"{oracle_ms:.3f} ms", f"{oracle_ms / fsvf_ms:.1f}x"),
        (
            f"simpful, 1,200 points (from {few.shape[0]})",
            f"{simpful_ms:.1f} ms",
            f"{simpful_ms / fsvf_ms:.0f}x, max |Δv| {simpful_diff:.1e}",
        ),
    ]
    for label, value, note in rows:
        print(f"{label:<44}{value:>18}   {note}")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
