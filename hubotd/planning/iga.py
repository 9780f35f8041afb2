"""The interactive genetic algorithm that plans a hand-to-hand trajectory (seed 2005 §2.5).

A candidate is a trajectory of ``m = 6`` intermediate configurations of the ``n = 4`` arm joints
(24 real genes, Table 1, Fig. 5); the last configuration should put the hand on the target.
Between two human evaluations the GA runs ``T = 200`` internal evaluations against the
fuzzy state-value function of the selected SOM unit, which stands in for the person::

    begin Initialization
      repeat                     ← T internal evaluations (evolve())
        Delete Least Fitness
        Selection
        Elite Crossover
        Adaptive Mutation
      until local termination
      Human Evaluation           ← the caller: display best(), get a score S
      Update the FSVF            ← the caller: fsvf.update(hand_path(best), S)
    until termination            ← the caller: S = 0 or H = 5 scores

Fitness (minimised, eq. 11) is ``f = w1·fp + w2·fd + w3·fV``:

- ``fp`` (m): for each configuration r = 1…m, how far the hand is outside a sphere centred at
  ``P0 + (r/m)(g − P0)`` on the segment from the initial hand position ``P0`` to the target
  ``g``, of radius ``ρ_r = ρ_floor + ρ_fraction·|g − P0|·(m − r)/m`` (Fig. 6: the zone tightens
  as the hand approaches the target); plus the final reach error ``|P_m − g|``;
- ``fd`` (rad²): squared joint differences between successive configurations, starting from
  the initial configuration;
- ``fV``: the FSVF's estimate S/10 summed over the m hand positions.

Each steady-state step deletes the ``k`` least fit individuals (never the best), draws ``k``
parents at random from the rest, takes each configuration from the best individual with the
crossover rate (elite crossover), mutates by eq. 12 with the parent's fitness, and evaluates the
``k`` children in one batch. Forward kinematics is injected (``fk``: (N, 4) joint angles → (N, 3)
hand positions in the base frame), so this module is pure numpy and needs no robot.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from hubotd.knowledge.fsvf import StateValueFunction
from hubotd.knowledge.params import FloatArray
from hubotd.planning.steady_state import breed

ForwardKinematics = Callable[[FloatArray], FloatArray]


class ValueModel(Protocol):
    """What the GA's fV term asks: ``value(hands)`` for hands ``(N, m, 3)``, shape ``(N, m)``.

    Estimated scores / 10 per hand position, lower is better. A
    :class:`~hubotd.knowledge.fsvf.StateValueFunction` is one (its value depends on the point
    alone); a study's oracle arm plans with the synthetic person's own noiseless score instead.
    """

    def value(self, points: FloatArray) -> FloatArray: ...


#: One value per joint, in the order of the arm's joints (shoulder pitch, roll, yaw, elbow).
PerJoint = tuple[float, ...]


@dataclass(frozen=True, slots=True)
class IGAParams:
    """The GA's parameters: Table 1 where the paper gives them, chosen (with why) elsewhere."""

    joints: int = 4  # Table 1: n DOF of the arm
    configurations: int = 6  # Table 1: m intermediate configurations (24 genes)
    population: int = 200  # Table 1: gn
    internal_evaluations: int = 200  # Table 1: T (IG), evaluations between two human ones
    max_human_evaluations: int = 5  # Table 1: H, human evaluations per trial (trial loop)
    # Table 1. Per intermediate configuration, the chance that the child takes the best's
    # (all n joints together: they place the hand jointly, and mixing single joints of two
    # trajectories puts it where neither did; this halved the reach error after 1,000
    # evaluations against per-gene crossover, from ~11 to ~5 mm with a neutral FSVF, tests' arm).
    crossover_rate: float = 0.2
    mutation_rate: float = 1.0  # Table 1: per gene, the chance to be mutated by eq. 12
    # Children per steady-state step: a batch amortises the numpy call overhead of FK and the
    # FSVF (a step of 4 cost ~150 µs, mostly per-call overhead); 10 of 200 still replaces only
    # 5 % per step (the steady-state model) and T = 200 is 20 steps. Measured on this machine,
    # 12 seeds × 5 rounds: best fitness 2.947 (k = 10) vs 2.950 (k = 4), round 4.1 vs 7.5 ms.
    children_per_step: int = 10
    # γ_j of eq. 10 (rad): the stored trajectory reached another target of the same SOM unit,
    # some 5–15 cm away; 0.15 rad moves the hand ~4–7 cm per joint on a 0.5 m arm.
    init_noise: PerJoint = (0.15, 0.15, 0.15, 0.15)
    # α_j of eq. 12 (rad): the least fit parents' children explore ~0.1 rad (~5 cm at the hand).
    mutation_scale: PerJoint = (0.1, 0.1, 0.1, 0.1)
    # β_j of eq. 12 (rad): the best parent's children still move ~0.01 rad (~5 mm at the hand),
    # enough to refine the reach to the target's centimetre.
    mutation_offset: PerJoint = (0.01, 0.01, 0.01, 0.01)
    # w1 (per metre): above w3 × the steepest slope of v (0.9 across one set spacing of
    # ~0.12 m, ~8 /m), so no gain in fV can pay for missing the target or leaving the zone;
    # with fp linear in metres the optimum then reaches the target exactly.
    w_penalty: float = 20.0
    # w2 (per rad²): small (§2.5): a smooth reach moving each joint ~1.5 rad costs ~1.5 rad²,
    # i.e. 0.075 here — a tie-breaker against jitter, a tenth of one configuration's fV range.
    w_motion: float = 0.05
    # w3: fV in its own units (S/10 per configuration), the reference the others are set against.
    w_value: float = 1.0
    # ρ_fraction: the r-th sphere's radius is 0.3 × the segment × (m − r)/m (+ ρ_floor): tight
    # enough that the r-th hand position stays near the r-th part of the way, as Fig. 6 intends.
    # It is NOT loose enough for the path-follower person's standing preference (rise along the
    # body, then reach out, Fig. 13d): measured over 400 offered hands, that path sampled at the
    # m configurations lies 11.2 cm outside the zone in sum (up to 13.5 cm at one position), so
    # it pays about 2.2 fitness units at w1 = 20; the seated one pays 1.0 cm (an earlier comment
    # here said 0.6–1.5 cm for both, which was wrong). A softer zone is issue 15's work (its own
    # weight, or wider spheres, chosen by measurement). With 1.0 the spheres
    # constrained nothing; the FSVF then drew every hand position into the well-scored region
    # near the target (all scores are learned there) and the learned preference was never
    # followed: in the 300-trial experiment multi-FSVF scores did not fall (docs/learning.md).
    radius_fraction: float = 0.3
    # ρ_floor (m): the last sphere around the target; the reach error does the rest.
    radius_floor: float = 0.03
    # The stored best trajectory itself joins the initial population (besides its eq. 10
    # perturbations), so a trial never starts worse than what the unit already knows.
    keep_seed: bool = True
    # A unit with no stored trajectory (eq. 10 needs one) starts from straight joint-space lines
    # to final configurations whose hands are nearest the target among this many × population
    # drawn uniformly within the limits: with the zone of Fig. 6, lines to arbitrary finals left
    # a first trial 3–5 cm short after H = 5 rounds; 20 × 200 draws cost one FK batch (~1 ms).
    cold_start_pool: int = 20

    def __post_init__(self) -> None:
        if self.joints < 1 or self.configurations < 1:
            raise ValueError("IGA: joints and configurations must be >= 1")
        if not 1 <= self.children_per_step < self.population:
            raise ValueError(
                f"IGA children_per_step {self.children_per_step}: expected 1 … population − 1"
            )
        for name in ("crossover_rate", "mutation_rate"):
            rate = getattr(self, name)
            if not 0.0 <= rate <= 1.0:
                raise ValueError(f"IGA {name} {rate}: expected 0 … 1")
        for name in ("init_noise", "mutation_scale", "mutation_offset"):
            values = getattr(self, name)
            if len(values) != self.joints or min(values) < 0.0:
                raise ValueError(f"IGA {name} {values}: expected {self.joints} values >= 0")
        if min(self.w_penalty, self.w_motion, self.w_value) < 0.0:
            raise ValueError("IGA weights w1, w2, w3 must be >= 0")
        if self.cold_start_pool < 1:
            raise ValueError(f"IGA cold_start_pool {self.cold_start_pool}: must be >= 1")
        if self.radius_fraction < 0.0 or self.radius_floor < 0.0:
            raise ValueError("IGA penalty radii must be >= 0")


@dataclass(frozen=True, slots=True)
class FitnessTerms:
    """The three terms of eq. 11 for a batch of trajectories, and their weighted sum."""

    penalty: FloatArray  # fp (m): outside the zone, summed over r, plus the final reach error
    reach_error: FloatArray  # |P_m − g| (m), the part of fp at the last configuration
    motion: FloatArray  # fd (rad²)
    value: FloatArray  # fV: Σ_r v(P_r)
    fitness: FloatArray  # f = w1·fp + w2·fd + w3·fV


@dataclass(frozen=True, slots=True)
class HandoverTask:
    """What one trial's search is for: from the arm's configuration to a hand target."""

    initial_q: FloatArray  # (n,) rad, the configuration the trajectory starts from
    target: FloatArray  # (3,) m, the person's hand
    initial_hand: FloatArray  # (3,) m, P0 = fk(initial_q)
    zone_centres: FloatArray  # (m, 3) m, the sphere centres of Fig. 6 on the segment P0 → g
    zone_radii: FloatArray  # (m,) m, their radii, shrinking along the trajectory


class InteractiveGA:
    """Steady-state GA over joint trajectories, its fitness estimated by one FSVF (§2.5)."""

    def __init__(
        self,
        params: IGAParams,
        fk: ForwardKinematics,
        fsvf: StateValueFunction | ValueModel,
        joint_limits: FloatArray,
        rng: np.random.Generator,
    ) -> None:
        limits = np.array(joint_limits, dtype=np.float64)
        if limits.shape != (params.joints, 2) or not np.all(limits[:, 0] < limits[:, 1]):
            raise ValueError(
                f"joint limits {limits.tolist()}: expected ({params.joints}, 2) rows lower < upper"
            )
        self.params = params
        self.fk = fk
        self.fsvf = fsvf
        self.lower: FloatArray = limits[:, 0]
        self.upper: FloatArray = limits[:, 1]
        self.rng = rng
        self._gamma = np.array(params.init_noise)
        self._alpha = np.array(params.mutation_scale)
        self._beta = np.array(params.mutation_offset)
        self.evaluations = 0  # internal evaluations since start() (the initial population not)
        self._task: HandoverTask | None = None
        self.population: FloatArray = np.empty((0, params.configurations, params.joints))
        self.fitness: FloatArray = np.empty(0)

    # ------------------------------------------------------------------ a trial's search

    def start(
        self,
        initial_q: FloatArray,
        target: FloatArray,
        seed_trajectory: FloatArray | None = None,
    ) -> None:
        """Set up the search from the arm's configuration to a target; eq. 10 initialisation.

        ``seed_trajectory`` (m, n) is the SOM unit's stored best trajectory. Without one (a unit
        that has never been used), each individual is the straight joint-space line from
        ``initial_q`` to a final configuration that puts the hand near the target (the nearest
        of ``cold_start_pool`` × population uniform draws), perturbed by eq. 10: smooth
        candidates that already reach, in many different ways.
        """
        p = self.params
        m, n = p.configurations, p.joints
        q0 = np.asarray(initial_q, dtype=np.float64).reshape(n)
        goal = np.asarray(target, dtype=np.float64).reshape(3)
        p0 = self._hands(q0.reshape(1, 1, n))[0, 0]
        frac = np.arange(1, m + 1, dtype=np.float64) / m
        segment = goal - p0
        length = float(np.linalg.norm(segment))
        self._task = HandoverTask(
            initial_q=q0,
            target=goal,
            initial_hand=p0,
            zone_centres=p0[None, :] + frac[:, None] * segment,
            zone_radii=p.radius_floor + p.radius_fraction * length * (1.0 - frac),
        )

        noise = self._gamma * self.rng.standard_normal((p.population, m, n))
        if seed_trajectory is not None:
            seed = np.asarray(seed_trajectory, dtype=np.float64)
            if seed.shape != (m, n):
                raise ValueError(f"seed trajectory shape {seed.shape}: expected ({m}, {n})")
            pop = seed[None] + noise
            if p.keep_seed:
                pop[0] = seed
        else:
            finals = self._finals_near(goal, p.population)
            lines = q0[None, None, :] + frac[None, :, None] * (finals - q0)[:, None, :]
            pop = lines + noise
        self.population = self._clip(pop)
        self.fitness = self.evaluate(self.population).fitness
        self.evaluations = 0

    def evolve(self, n_evaluations: int | None = None) -> tuple[FloatArray, float]:
        """Run ``n_evaluations`` (default T) internal evaluations; returns :meth:`best`.

        The population is first re-scored in one batch, because the FSVF may have learned a
        human score since the last call.
        """
        self._check_started()
        p = self.params
        todo = p.internal_evaluations if n_evaluations is None else n_evaluations
        if todo < 0:
            raise ValueError(f"n_evaluations {todo}: must be >= 0")
        self.fitness = self.evaluate(self.population).fitness
        while todo > 0:
            k = min(p.children_per_step, todo)
            self._step(k)
            todo -= k
        return self.best()

    def best(self) -> tuple[FloatArray, float]:
        """The fittest trajectory (m, n) and its fitness."""
        self._check_started()
        i = int(np.argmin(self.fitness))
        return self.population[i].copy(), float(self.fitness[i])

    # ------------------------------------------------------------------ eq. 11

    def evaluate(self, trajectories: FloatArray) -> FitnessTerms:
        """Eq. 11 for trajectories (N, m, n) of this trial, in one batch."""
        task = self.task
        p = self.params
        traj = np.asarray(trajectories, dtype=np.float64)
        hands = self._hands(traj)
        off = hands - task.zone_centres[None]
        dist = np.sqrt(np.einsum("nrk,nrk->nr", off, off))
        outside = np.maximum(dist - task.zone_radii[None], 0.0).sum(axis=1)
        miss = hands[:, -1] - task.target[None]
        reach = np.sqrt(np.einsum("nk,nk->n", miss, miss))
        penalty = outside + reach
        first = traj[:, 0] - task.initial_q[None, :]
        steps = traj[:, 1:] - traj[:, :-1]
        motion = np.einsum("nj,nj->n", first, first) + np.einsum("nrj,nrj->n", steps, steps)
        value = self.fsvf.value(hands).sum(axis=1)
        fitness = p.w_penalty * penalty + p.w_motion * motion + p.w_value * value
        return FitnessTerms(penalty, reach, motion, value, fitness)

    def hand_path(self, trajectory: FloatArray) -> FloatArray:
        """(m, 3) hand positions of one trajectory (m, n): where eq. 9 learns a score."""
        traj = np.asarray(trajectory, dtype=np.float64)
        hands: FloatArray = self._hands(traj.reshape(1, *traj.shape))[0]
        return hands

    @property
    def task(self) -> HandoverTask:
        """The current trial's task (after :meth:`start`)."""
        self._check_started()
        assert self._task is not None
        return self._task

    def _check_started(self) -> None:
        if self._task is None:
            raise RuntimeError("InteractiveGA: call start() with a target first")

    # ------------------------------------------------------------------ internals

    def _step(self, k: int) -> None:
        """One steady-state step: delete the k least fit, breed k children, insert them."""
        p = self.params
        worst, children = breed(
            self.population, self.fitness, k, crossover_rate=p.crossover_rate,
            mutation_rate=p.mutation_rate, alpha=self._alpha, beta=self._beta, rng=self.rng,
        )  # fmt: skip
        children = self._clip(children)
        self.population[worst] = children
        self.fitness[worst] = self.evaluate(children).fitness
        self.evaluations += k

    def _finals_near(self, goal: FloatArray, k: int) -> FloatArray:
        """``k`` final configurations for a unit with no stored trajectory: the nearest to the
        target, by hand position, of ``cold_start_pool`` × k drawn uniformly in the limits."""
        pool = self.rng.uniform(
            self.lower, self.upper, size=(self.params.cold_start_pool * k, self.params.joints)
        )
        hands = np.asarray(self.fk(pool), dtype=np.float64)
        miss = hands - goal[None, :]
        nearest = np.argsort(np.einsum("nk,nk->n", miss, miss), kind="stable")[:k]
        finals: FloatArray = pool[nearest]
        return finals

    def _hands(self, traj: FloatArray) -> FloatArray:
        """(N, m, 3) hand positions of trajectories (N, m, n), one FK batch."""
        n_traj, m, n = traj.shape
        hands = np.asarray(self.fk(traj.reshape(n_traj * m, n)), dtype=np.float64)
        if hands.shape != (n_traj * m, 3):
            raise ValueError(f"fk returned shape {hands.shape}, expected ({n_traj * m}, 3)")
        return hands.reshape(n_traj, m, 3)

    def _clip(self, traj: FloatArray) -> FloatArray:
        clipped: FloatArray = np.clip(traj, self.lower, self.upper)
        return clipped
