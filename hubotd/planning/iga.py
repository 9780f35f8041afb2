"""The interactive genetic algorithm that plans a hand-to-hand trajectory (seed 2005 §2.5).

A candidate is a trajectory of ``m = 6`` intermediate configurations of the ``n = 4`` arm joints
(24 real genes, Table 1, Fig. 5); the last configuration should put the hand on the target.
Between two human evaluations the GA runs ``T`` internal evaluations (Table 1: 200; 1,000 here,
see ``IGAParams``) against the fuzzy state-value function of the selected SOM unit, which stands
in for the person::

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

Fitness (minimised, eq. 11) is ``f = w1·fp + w2·fd + w3·fV``, with fp's two parts weighted
apart (``w_penalty`` on the reach, the much smaller ``w_zone`` on the zone; docs/learning.md):

- ``fp`` (m): the final reach error ``|P_m − g|``; plus, for each configuration r = 1…m, how far
  the hand is outside a sphere centred at ``P0 + (r/m)(g − P0)`` on the segment from the initial
  hand position ``P0`` to the target ``g``, of radius ``ρ_r = ρ_floor + ρ_fraction·|g − P0|·
  (m − r)/m`` (Fig. 6: the zone tightens as the hand approaches the target);
- ``fd`` (rad²): squared joint differences between successive configurations, starting from
  the initial configuration;
- ``fV``: the FSVF's estimate S/10 summed over the m hand positions.

Each steady-state step deletes the ``k`` least fit individuals (never the best), draws ``k``
parents at random from the rest, takes each configuration from the best individual with the
crossover rate (elite crossover), mutates by eq. 12 with the parent's fitness, and evaluates the
``k`` children in one batch. Beyond the paper (docs/learning.md, "Planner choices"): a
stored trajectory is first retargeted onto the new target (IK on its last configuration, the
correction spread over the waypoints), each round's best is refined onto the target the same way,
and :meth:`InteractiveGA.best_distinct` gives a trial's later displays that differ from the
earlier ones, so the person's scores carry contrasts to learn from; via-point paths
(:meth:`InteractiveGA.via_paths`) bring other shapes into the population for the value model to
choose among. Forward kinematics is injected (``fk``: (N, 4) joint angles → (N, 3) hand
positions in the base frame), so this module is pure numpy and needs no robot.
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
    # Table 1 gives T = 200 evaluations between two human ones. This uses more: a person takes
    # seconds to watch and score a display, an internal evaluation microseconds; 1,000 is a
    # round of ~15-30 ms on this machine (≤ 50 ms), and with T = 200 the search, not the
    # person, had set the ceiling (docs/learning.md, "Planner choices").
    internal_evaluations: int = 1000
    max_human_evaluations: int = 5  # Table 1: H, human evaluations per trial (trial loop)
    # Table 1. Per intermediate configuration, the chance that the child takes the best's
    # (all n joints together: they place the hand jointly, and mixing single joints of two
    # trajectories puts it where neither did; this halved the reach error after 1,000
    # evaluations against per-gene crossover, from ~11 to ~5 mm with a neutral FSVF, tests' arm).
    crossover_rate: float = 0.2
    mutation_rate: float = 1.0  # Table 1: per gene, the chance to be mutated by eq. 12
    # Children per steady-state step: a batch amortises the numpy call overhead of FK and the
    # FSVF (a step costs ~0.5 ms, mostly per-call overhead). At T = 200, 12 seeds × 5 rounds:
    # best fitness 2.947 (k = 10) vs 2.950 (k = 4), round 4.1 vs 7.5 ms. At T = 1,000 (8 seeds
    # × 5 rounds, a rugged FSVF, a loaded machine): 2.425 (k = 10), 2.405 (20), 2.373 (40),
    # rounds of 65, 36 and 23 ms; 40 of 200 replaces a fifth per step, still steady-state.
    children_per_step: int = 40
    # γ_j of eq. 10 (rad): the stored trajectory reached another target of the same SOM unit,
    # some 5–15 cm away; 0.15 rad moves the hand ~4–7 cm per joint on a 0.5 m arm.
    init_noise: PerJoint = (0.15, 0.15, 0.15, 0.15)
    # α_j of eq. 12 (rad): the least fit parents' children explore ~0.1 rad (~5 cm at the hand).
    mutation_scale: PerJoint = (0.1, 0.1, 0.1, 0.1)
    # β_j of eq. 12 (rad): the best parent's children still move ~0.01 rad (~5 mm at the hand),
    # enough to refine the reach to the target's centimetre.
    mutation_offset: PerJoint = (0.01, 0.01, 0.01, 0.01)
    # w1 (per metre) on the final reach error: above w3 × the steepest slope of v (0.9 across
    # one set spacing of ~0.12 m, ~8 /m), so no gain in fV can pay for missing the target; with
    # the error linear in metres the optimum then reaches the target exactly.
    w_penalty: float = 20.0
    # The zone's own weight (per metre outside the spheres of Fig. 6), apart from and much
    # smaller than the reach's: the zone keeps the hand from wandering, but a
    # person's preferred path may leave it by 10-20 cm in sum, and at w1 that cost 2-4 fitness
    # units, more than any FSVF contrast along a path (~0.15-1): the learned preference could
    # never be followed. Chosen by measurement (docs/learning.md, "Planner choices").
    w_zone: float = 2.0
    # w2 (per rad²): small (§2.5): a smooth reach moving each joint ~1.5 rad costs ~1.5 rad²,
    # i.e. 0.075 here — a tie-breaker against jitter, a tenth of one configuration's fV range.
    w_motion: float = 0.05
    # w3 (the paper gives none). The FSVF learns slowly (η = 0.05 of Table 2 spread over the
    # rules that fire: a place moves ~0.3 % of its error per update), so its contrasts along
    # the displayed paths stay a few hundredths per position. Measured with the offline replica
    # of the trial loop (300 trials, seeds 1-2, comfort-field person, block 3 avg best):
    # 1.28 at w3 = 1, 1.14 at 3, 1.50 at 5 (the FSVF's early noise then steers the search).
    w_value: float = 3.0
    # ρ_fraction: the r-th sphere's radius is 0.3 × the segment × (m − r)/m (+ ρ_floor): tight
    # enough that the r-th hand position stays near the r-th part of the way, as Fig. 6 intends.
    # It is NOT loose enough for the path-follower person's standing preference (rise along the
    # body, then reach out, Fig. 13d): measured over 400 offered hands, that path sampled at the
    # m configurations lies 11.2 cm outside the zone in sum (up to 13.5 cm at one position), so
    # it paid about 2.2 fitness units when the zone had w1 = 20 (0.22 at w_zone = 2); the seated
    # one 1.0 cm (an earlier comment here said 0.6–1.5 cm for both, which was wrong). So the
    # zone has its own, smaller weight (w_zone above) and these radii stay. With 1.0 the spheres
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
    # A stored trajectory reached another target of the unit, 5-15 cm away: before seeding, its
    # last configuration is moved onto the new target by damped least-squares IK and the
    # correction spread over the waypoints (r/m of it at the r-th), so the seed starts on
    # target and keeps its shape. 0 turns it off.
    retarget_iterations: int = 8
    # After each round the best is refined the same way onto the target, kept only when its
    # fitness improves: the GA's mutations refine the reach slowly (β ≈ 5 mm at the hand).
    refine_iterations: int = 4
    # λ of the damped least squares (m): well-conditioned near singular poses, a full
    # Gauss-Newton step elsewhere.
    ik_damping: float = 0.02
    # A later display of a trial differs from every earlier one by at least this mean distance
    # of the m hand positions (m): the best of those that do, else the best. Without it a round
    # after a good score showed nearly the same path again, and the FSVF saw no contrast.
    display_spacing: float = 0.04
    # Via-point paths (measured: the planner set the ceiling). Eq. 10's population lies around
    # one stored trajectory, and mutation refines it locally: given the person's own noiseless
    # score (the oracle), 5 rounds from a cold start still ended at fitness 1.8 where the path
    # along the preferred corridor has 0.3 (measured, docs/learning.md). So this share of the
    # initial population, and this share of the least fit at the start of every round, are
    # replaced by paths of another shape: joint-space lines from the start to a configuration
    # whose hand is at a random via point, then on to one on the target, the via point drawn in
    # the box spanning the start hand and the target grown by via_margin (m) on every side. The
    # value model (FSVF, or the oracle) then chooses among shapes, not only among jitters.
    via_fraction: float = 0.25
    via_immigrants: float = 0.1
    via_margin: float = 0.15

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
        if min(self.w_penalty, self.w_zone, self.w_motion, self.w_value) < 0.0:
            raise ValueError("IGA weights w_penalty, w_zone, w_motion, w_value must be >= 0")
        if min(self.retarget_iterations, self.refine_iterations) < 0:
            raise ValueError("IGA retarget_iterations and refine_iterations must be >= 0")
        if not self.ik_damping > 0.0 or self.display_spacing < 0.0:
            raise ValueError("IGA ik_damping must be > 0 and display_spacing >= 0")
        for name in ("via_fraction", "via_immigrants"):
            share = getattr(self, name)
            if not 0.0 <= share < 1.0:
                raise ValueError(f"IGA {name} {share}: expected 0 <= share < 1")
        if self.via_margin < 0.0:
            raise ValueError(f"IGA via_margin {self.via_margin}: must be >= 0")
        if self.cold_start_pool < 1:
            raise ValueError(f"IGA cold_start_pool {self.cold_start_pool}: must be >= 1")
        if self.radius_fraction < 0.0 or self.radius_floor < 0.0:
            raise ValueError("IGA penalty radii must be >= 0")


@dataclass(frozen=True, slots=True)
class FitnessTerms:
    """The three terms of eq. 11 for a batch of trajectories, and their weighted sum."""

    penalty: FloatArray  # fp (m): outside the zone, summed over r, plus the final reach error
    reach_error: FloatArray  # |P_m − g| (m), the part of fp at the last configuration
    outside: FloatArray  # Σ_r outside the r-th sphere (m), the zone's part of fp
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


#: IK steps to a via point and on to the target: damped least squares gets within 0.1 mm of a
#: reachable point in 4-8, and an unreachable via point only needs a configuration towards it.
_VIA_IK_STEPS = 8


# ---------------------------------------------------------------------- inverse kinematics
# Pure functions of the forward kinematics, the limits and the damping, so that the GA and the
# study's baselines (hubotd/planning/baselines.py) reach their targets with the same code.


def solve_ik_batch(
    fk: ForwardKinematics,
    q: FloatArray,
    targets: FloatArray,
    iterations: int,
    lower: FloatArray,
    upper: FloatArray,
    damping: float,
) -> FloatArray:
    """Damped least squares from configurations (k, n) towards hands at targets (k, 3):
    each step one FK batch (each configuration and a central difference per joint), then
    ``Δq = Jᵀ(JJᵀ + λ²I)⁻¹ e`` (λ = ``damping``, m), clipped to ``lower`` … ``upper``."""
    q = np.array(q, dtype=np.float64)
    k, n = q.shape
    lam2 = damping**2
    eps = 1e-5
    probe = np.concatenate([np.zeros((1, n)), eps * np.eye(n), -eps * np.eye(n)])
    for _ in range(iterations):
        hands = np.asarray(fk((q[:, None, :] + probe[None]).reshape(-1, n)))
        hands = hands.reshape(k, 2 * n + 1, 3)
        err = np.asarray(targets) - hands[:, 0]
        jac = ((hands[:, 1 : n + 1] - hands[:, n + 1 :]) / (2 * eps)).transpose(0, 2, 1)
        jjt = jac @ jac.transpose(0, 2, 1) + lam2 * np.eye(3)[None]
        step = (jac.transpose(0, 2, 1) @ np.linalg.solve(jjt, err[:, :, None]))[:, :, 0]
        q = np.clip(q + step, lower, upper)
    return q


def retarget(
    fk: ForwardKinematics,
    trajectory: FloatArray,
    target: FloatArray,
    iterations: int,
    lower: FloatArray,
    upper: FloatArray,
    damping: float,
) -> FloatArray:
    """``trajectory`` (m, n) with its last configuration moved onto ``target`` by damped
    least-squares IK (``iterations`` steps), the correction spread over the waypoints: the
    r-th configuration moves by r/m of it. Clipped to the limits."""
    traj = np.asarray(trajectory, dtype=np.float64)
    end = traj[-1].reshape(1, -1)
    goal = np.asarray(target, dtype=np.float64).reshape(1, 3)
    last = solve_ik_batch(fk, end, goal, iterations, lower, upper, damping)[0]
    return move_end(traj, last, lower, upper)


def move_end(
    trajectory: FloatArray, last: FloatArray, lower: FloatArray, upper: FloatArray
) -> FloatArray:
    """Trajectories (..., m, n) whose last configurations become ``last`` (..., n), the r-th
    configuration moved by r/m of that correction (the shape kept), clipped to the limits."""
    traj = np.asarray(trajectory, dtype=np.float64)
    m = traj.shape[-2]
    frac = np.arange(1, m + 1, dtype=np.float64) / m
    shift = frac[:, None] * (np.asarray(last) - traj[..., -1, :])[..., None, :]
    out: FloatArray = np.clip(traj + shift, lower, upper)
    return out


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
            if p.retarget_iterations:
                seed = self.retarget(seed, goal, p.retarget_iterations)
            pop = seed[None] + noise
            if p.keep_seed:
                pop[0] = seed
        else:
            finals = self._finals_near(goal, p.population)
            lines = q0[None, None, :] + frac[None, :, None] * (finals - q0)[:, None, :]
            pop = lines + noise
        n_via = round(p.via_fraction * p.population)
        if n_via:  # the last ones: index 0 keeps the stored trajectory itself
            pop[p.population - n_via :] = self.via_paths(n_via)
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
        asked = todo > 0  # evolve(0) only re-scores
        n_new = round(p.via_immigrants * p.population)
        if n_new and todo > 0:  # fresh shapes for the value model to choose among, never the best
            worst = np.argsort(self.fitness, kind="stable")[-n_new:]
            fresh = self.via_paths(n_new)
            self.population[worst] = fresh
            self.fitness[worst] = self.evaluate(fresh).fitness
        while todo > 0:
            k = min(p.children_per_step, todo)
            self._step(k)
            todo -= k
        if p.refine_iterations and asked:
            self._refine(int(np.argmin(self.fitness)))
        return self.best()

    def best_distinct(self, shown: list[FloatArray]) -> tuple[FloatArray, float]:
        """The fittest trajectory whose hand path keeps ``display_spacing`` (mean distance over
        the m positions) from every hand path in ``shown``; :meth:`best` if none does, or if
        the spacing is 0. Refined onto the target like the round's best."""
        self._check_started()
        p = self.params
        if not shown or p.display_spacing <= 0.0:
            return self.best()
        hands = self._hands(self.population)
        far = np.ones(len(hands), dtype=bool)
        for path in shown:
            gap = np.linalg.norm(hands - np.asarray(path)[None], axis=2).mean(axis=1)
            far &= gap >= p.display_spacing
        if not far.any():
            return self.best()
        i = int(np.flatnonzero(far)[np.argmin(self.fitness[far])])
        if p.refine_iterations:
            self._refine(i)
        return self.population[i].copy(), float(self.fitness[i])

    # ------------------------------------------------------------------ reaching the target

    def retarget(self, trajectory: FloatArray, target: FloatArray, iterations: int) -> FloatArray:
        """``trajectory`` (m, n) with its last configuration moved onto ``target``: see
        :func:`retarget`, with this GA's forward kinematics, limits and damping."""
        return retarget(
            self.fk, trajectory, target, iterations, self.lower, self.upper, self.params.ik_damping
        )

    def via_paths(self, k: int) -> FloatArray:
        """``k`` trajectories (k, m, n) of the current task through random via points: a joint
        line from the start to a configuration whose hand is at the via point (IK from the
        start), then a line to one whose hand is on the target (IK from the via configuration);
        the via point is at a random waypoint 1 … m − 1."""
        task = self.task
        p = self.params
        m, n = p.configurations, p.joints
        lo = np.minimum(task.initial_hand, task.target) - p.via_margin
        hi = np.maximum(task.initial_hand, task.target) + p.via_margin
        via = self.rng.uniform(lo, hi, size=(k, 3))
        start = np.broadcast_to(task.initial_q, (k, n))
        q_via = self.solve_ik_batch(start, via, _VIA_IK_STEPS)
        q_end = self.solve_ik_batch(q_via, np.broadcast_to(task.target, (k, 3)), _VIA_IK_STEPS)
        at = self.rng.integers(1, m, size=k)  # the via configuration's index, 1-based
        r = np.arange(1, m + 1, dtype=np.float64)[None, :]
        a = at[:, None].astype(np.float64)
        first = np.clip(r / a, 0.0, 1.0)  # along start → via up to waypoint `at`
        second = np.clip((r - a) / (m - a), 0.0, 1.0)  # then via → end
        traj = (
            start[:, None, :]
            + first[:, :, None] * (q_via - start)[:, None, :]
            + second[:, :, None] * (q_end - q_via)[:, None, :]
        )
        return self._clip(traj)

    def solve_ik_batch(self, q: FloatArray, targets: FloatArray, iterations: int) -> FloatArray:
        """Damped least squares from configurations (k, n) towards hands at targets (k, 3): see
        :func:`solve_ik_batch`, with this GA's forward kinematics, limits and damping."""
        return solve_ik_batch(
            self.fk, q, targets, iterations, self.lower, self.upper, self.params.ik_damping
        )

    def solve_ik(self, q: FloatArray, target: FloatArray, iterations: int) -> FloatArray:
        """Damped least squares from ``q`` (n,) towards a hand at ``target`` (3,)."""
        one = np.asarray(q, dtype=np.float64).reshape(1, self.params.joints)
        out: FloatArray = self.solve_ik_batch(one, np.asarray(target).reshape(1, 3), iterations)[0]
        return out

    def _refine(self, i: int) -> None:
        """Individual ``i`` retargeted onto the trial's target, kept when fitter."""
        task = self.task
        better = self.retarget(self.population[i], task.target, self.params.refine_iterations)
        f = float(self.evaluate(better[None]).fitness[0])
        if f < self.fitness[i]:
            self.population[i] = better
            self.fitness[i] = f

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
        fitness = p.w_penalty * reach + p.w_zone * outside + p.w_motion * motion + p.w_value * value
        return FitnessTerms(penalty, reach, outside, motion, value, fitness)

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
