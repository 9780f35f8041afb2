"""SSGA-2: the steady-state GA that turns a person's hand path into an arm trajectory (seed 2004
§2.3, eq. 9–11, Table 2, Fig. 6–7).

The hand path ``G(t)`` seen by the camera (pixels) is mapped onto a vertical plane in front of
the robot's right shoulder (:class:`ImageToWorkspace`) and resampled at ``m`` points of equal
arc length (:func:`resample_path`): the targets. A candidate is a trajectory of ``m = 4``
intermediate configurations of the ``n = 4`` arm joints (eq. 9; 16 real genes, Fig. 7, Table
2), and its fitness (minimised) is eq. 11::

    f = f_p + η_T · f_d

- ``f_p`` (m): the mean distance between the hand at configuration ``k`` and target ``k``
  (the mean rather than the sum, so that ``f_p`` reads as the imitation's reach error whatever
  ``m``, and ``η_T`` does not change meaning with ``m``);
- ``f_d`` (rad²): "the sum of squares of the difference between each joint angle between two
  configurations of t and t−1", from the initial configuration to the first and on to the last.

The GA is the hand-to-hand IGA's family (``hubotd/planning/iga.py``), with this fitness: each
steady-state step deletes the ``k`` least fit individuals ("delete least fitness", never the
best), draws ``k`` parents at random from the rest, takes each configuration (its n joints
together) from the best individual with the crossover rate (elitist crossover), and mutates every
gene with the adaptive mutation of eq. 1/eq. 12 (the normal step's deviation grows with the
parent's place between ``f_min`` and ``f_max``). The initial population is eq. 10,
``q_jk = q*_jk + β_j · N(0, 1)``, around the trajectory stored for the recognised gesture
(Fig. 6: the SOM unit's ``q*``); for a gesture with nothing stored yet, around a coarse inverse
kinematics of the targets (see :meth:`ImitationGA.start`). The search stops after a fixed number
of internal evaluations (§2.3's termination condition). Forward kinematics is injected
(``fk``: (N, 4) → (N, 3)), so this module is pure numpy and needs no robot.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from hubotd.knowledge.params import FloatArray
from hubotd.planning.iga import ForwardKinematics, PerJoint
from hubotd.planning.steady_state import breed

# ---------------------------------------------------------------------- image → workspace


@dataclass(frozen=True, slots=True)
class ImageToWorkspace:
    """Where the robot's hand should be for a hand seen at pixel ``(u, v)``.

    Pixels follow OpenCV's convention (``u`` to the right, ``v`` down; the twin's camera and
    ``hubotd.perception``). The image maps onto the vertical plane ``x = plane_x`` of the base
    frame (REP-103: x forward, y left, z up), its centre onto ``(plane_x, *centre)``, with one
    scale for both axes (``width`` metres across the image's width, so a circle stays a circle;
    the 160 × 120 image covers 0.30 × 0.225 m by default).

    **Mirror-like** (``mirror=True``, the default): the robot's hand moves the way the hand it
    sees moves in its image, as a mirror image of the person would. The camera looks along +x,
    so the image's right is the robot's right (−y): ``u`` growing maps to ``y`` falling. A person
    facing the robot who moves the right hand from their right to their left (seed 2004, Case 1)
    appears to move left to right in the image, and the robot moves its hand toward its own
    right (−y), i.e. toward the person's left — the same way in the world, as in a mirror.
    ``mirror=False`` is the anatomical copy instead: the robot moves toward its own left, as
    the person moved toward theirs. Up is up in both (rows growing downwards map to z falling).
    """

    image_size: tuple[float, float] = (160.0, 120.0)  # §3: (X, Y) pixels
    # 0.30 m in front of the shoulder: the hand works in front of the chest with the elbow bent,
    # as the simulated people gesture (hubotd.sim_backend.people.GESTURE_REACH); every point of the
    # default 0.30 × 0.225 m rectangle there is within the arm's reach (≤ 0.37 m from the
    # shoulder, inside the joint limits: sampled, ≤ 1 cm from a sampled hand position).
    plane_x: float = 0.30
    # (y, z) of the image centre: straight in front of the right shoulder (y = −0.19 m in the
    # URDF), 5 cm below it, like the person's gesture centre (GESTURE_DROP).
    centre: tuple[float, float] = (-0.19, 0.95)
    # Metres across the image's width: a 0.3 m square of motion, about the size of the
    # person's own gestures (0.25 m by default in the twin), scaled down a little to stay
    # reachable.
    width: float = 0.30
    mirror: bool = True

    def __post_init__(self) -> None:
        if len(self.image_size) != 2 or not min(self.image_size) > 0.0:
            raise ValueError(f"image_size {self.image_size}: expected (X, Y) > 0 pixels")
        if not self.width > 0.0:
            raise ValueError(f"image-to-workspace width {self.width}: expected > 0 metres")
        if len(self.centre) != 2:
            raise ValueError(f"image-to-workspace centre {self.centre}: expected (y, z) metres")

    @property
    def scale(self) -> float:
        """Metres per pixel."""
        return self.width / self.image_size[0]

    def map(self, path: ArrayLike) -> FloatArray:
        """(T, 3) workspace points for pixel positions (T, 2); NaN rows (no hand) stay NaN."""
        g = np.asarray(path, dtype=np.float64)
        if g.ndim != 2 or g.shape[1] != 2:
            raise ValueError(f"image path: shape {g.shape}, expected (T, 2) pixels (u, v)")
        s = self.scale
        du = g[:, 0] - 0.5 * self.image_size[0]
        dv = g[:, 1] - 0.5 * self.image_size[1]
        horizontal = -s * du if self.mirror else s * du
        out = np.empty((g.shape[0], 3))
        out[:, 0] = self.plane_x
        out[:, 1] = self.centre[0] + horizontal
        out[:, 2] = self.centre[1] - s * dv  # rows grow downwards, z upwards
        out[np.isnan(g).any(axis=1)] = np.nan
        return out


def resample_path(points: ArrayLike, m: int) -> FloatArray:
    """``m`` points (m, k) at equal arc-length steps along a polyline (T, k), both ends included.

    Rows with a NaN (frames without a detected hand) are skipped; a path of one point, or of
    points that never move, gives that point ``m`` times.
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[0] < 1:
        raise ValueError(f"path: shape {pts.shape}, expected (T, k) with T >= 1")
    if m < 2:
        raise ValueError(f"resample_path m={m}: must be >= 2 (the start and the end)")
    pts = pts[~np.isnan(pts).any(axis=1)]
    if pts.shape[0] == 0:
        raise ValueError("path: every point is NaN (no hand in any frame)")
    if np.any(np.isinf(pts)):
        raise ValueError("path: infinite coordinates")
    steps = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    moving = np.concatenate([[True], steps > 0.0])  # np.interp needs increasing positions
    pts = pts[moving]
    arc = np.concatenate([[0.0], np.cumsum(steps[steps > 0.0])])
    if arc[-1] == 0.0:
        return np.repeat(pts[:1], m, axis=0)
    at = np.linspace(0.0, arc[-1], m)
    out = np.column_stack([np.interp(at, arc, pts[:, c]) for c in range(pts.shape[1])])
    return out.astype(np.float64)


def imitation_targets(path: ArrayLike, mapping: ImageToWorkspace, m: int) -> FloatArray:
    """The ``m`` workspace targets (m, 3) of SSGA-2 for a hand path (T, 2) in pixels.

    Resampled after mapping, so the points are equally spaced along the robot's path (the
    same as in the image while the mapping has one scale, as :class:`ImageToWorkspace` does).
    """
    return resample_path(mapping.map(path), m)


# ---------------------------------------------------------------------- the GA


@dataclass(frozen=True, slots=True)
class SSGA2Params:
    """SSGA-2's parameters: Table 2 where the paper gives them, chosen (with why) elsewhere."""

    joints: int = 4  # §2.3: n = 4 DOF of Hubot's arm
    configurations: int = 4  # Table 2: m = 4 intermediate configurations (16 genes)
    population: int = 200  # Table 2: gn
    # Table 2 leaves the number of evaluations blank. 2,000 per call: measured on the tests'
    # kind of gestures (10 seeds, from the coarse IK), the mean reach error is ~20 mm after
    # 500 evaluations, ~6.5 mm (at most 10) after 2,000 and ~3.5 mm after 5,000. 2,000 take
    # ~30 ms here, nothing beside the pause between the person's gesture and the robot's answer,
    # and leave the error about as large as the jitter of the mapped hand path itself (a few
    # pixels of detection noise at 1.9 mm/px). A stored trajectory starts closer still.
    evaluations: int = 2000
    # Table 2: per intermediate configuration (its n joints together, as in the IGA: they place
    # the hand jointly), the chance that the child takes the best individual's.
    crossover_rate: float = 0.2
    mutation_rate: float = 1.0  # Table 2: per gene, the chance to be mutated (adaptive mutation)
    # Children per steady-state step: as the IGA (iga.py: 10 of 200 amortise the numpy call
    # overhead of FK and still replace only 5 % of the population per step).
    children_per_step: int = 10
    # β_j of eq. 10 (rad): the stored trajectory imitated an earlier showing of the same
    # gesture, a few cm off this one (size and place vary); 0.1 rad moves the hand 3–5 cm on
    # this arm. Also the spread around the coarse IK without a stored trajectory.
    init_noise: PerJoint = (0.1, 0.1, 0.1, 0.1)
    # α_j of eq. 1/12 (rad): the least fit parents' children explore ~0.03 rad (~1 cm at the
    # hand). The coarse IK already starts within a few cm of the targets, so large steps only
    # waste evaluations: measured (10 gestures, 2,000 evaluations), mean reach error 6.5 mm with
    # α = 0.03 against 7 mm with 0.05 and 12 mm with the IGA's 0.1.
    mutation_scale: PerJoint = (0.03, 0.03, 0.03, 0.03)
    # β_j of eq. 1/12 (rad): the best parents' children still move ~0.003 rad (~1 mm at the
    # hand), the resolution the reach error is refined to.
    mutation_offset: PerJoint = (0.003, 0.003, 0.003, 0.003)
    # η_T of eq. 11 (m/rad²): small, a tie-breaker among the many ways of the 4-DOF arm to put
    # the hand on 3-D points. f_p is linear in metres, so its slope per joint is ~0.3 m/rad ÷ m
    # ≈ 0.08 at any distance; η_T·f_d's slope is 2·η_T·Δq ≈ 0.04 even for a 2 rad step to the
    # first configuration: no saving in motion can pay for missing a target, and among exact
    # reaches the GA prefers the one that moves the joints least. (A typical imitation's whole
    # f_d, ~4 rad², mostly raising the arm from rest to the first point, weighs 0.04 in f; only
    # its slope decides where the hands end up.)
    motion_weight: float = 0.01
    # The stored trajectory itself joins the initial population (besides its eq. 10
    # perturbations), so a gesture's trajectory never gets worse from one showing to the next
    # for the same targets.
    keep_seed: bool = True
    # Coarse IK for a gesture with nothing stored: a table of steps^4 configurations spread
    # evenly within the joint limits (9 → 6,561, FK once at construction, ~10 ms), and each
    # individual's configuration k drawn among the ik_candidates table entries nearest target k
    # (measured over the default image plane: the nearest 2 cm away on average, at most 4 cm,
    # the 8th 6 cm): a start within a few cm of every target, on several branches of the
    # redundant arm, which selection then sorts by f_d. Straight joint lines from the initial
    # configuration to random final ones do not fit a path through four points: measured (the
    # same 10 gestures, 2,000 evaluations), mean reach error ~83 mm from them against ~6.5 mm.
    ik_steps: int = 9
    ik_candidates: int = 8

    def __post_init__(self) -> None:
        if self.joints < 1 or self.configurations < 2:
            raise ValueError("SSGA-2: joints must be >= 1 and configurations >= 2")
        if not 1 <= self.children_per_step < self.population:
            raise ValueError(
                f"SSGA-2 children_per_step {self.children_per_step}: expected 1 … population − 1"
            )
        if self.evaluations < 0:
            raise ValueError(f"SSGA-2 evaluations {self.evaluations}: must be >= 0")
        for name in ("crossover_rate", "mutation_rate"):
            rate = getattr(self, name)
            if not 0.0 <= rate <= 1.0:
                raise ValueError(f"SSGA-2 {name} {rate}: expected 0 … 1")
        for name in ("init_noise", "mutation_scale", "mutation_offset"):
            values = getattr(self, name)
            if len(values) != self.joints or min(values) < 0.0:
                raise ValueError(f"SSGA-2 {name} {values}: expected {self.joints} values >= 0")
        if self.motion_weight < 0.0:
            raise ValueError(f"SSGA-2 motion_weight η_T={self.motion_weight}: must be >= 0")
        if self.ik_steps < 2 or self.ik_candidates < 1:
            raise ValueError("SSGA-2: ik_steps must be >= 2 and ik_candidates >= 1")


@dataclass(frozen=True, slots=True)
class ImitationFitness:
    """The terms of eq. 11 for a batch of trajectories, and their weighted sum."""

    reach: FloatArray  # f_p (m): mean distance from the hand to the targets
    motion: FloatArray  # f_d (rad²): squared joint steps from the initial configuration on
    fitness: FloatArray  # f = f_p + η_T · f_d


class ImitationGA:
    """SSGA-2: steady-state GA over joint trajectories that follow a mapped hand path (§2.3)."""

    def __init__(
        self,
        params: SSGA2Params,
        fk: ForwardKinematics,
        joint_limits: ArrayLike,
        rng: np.random.Generator,
    ) -> None:
        limits = np.array(joint_limits, dtype=np.float64)
        if limits.shape != (params.joints, 2) or not np.all(limits[:, 0] < limits[:, 1]):
            raise ValueError(
                f"joint limits {limits.tolist()}: expected ({params.joints}, 2) rows lower < upper"
            )
        if not np.all(np.isfinite(limits)):
            raise ValueError(f"joint limits {limits.tolist()}: expected finite angles")
        self.params = params
        self.fk = fk
        self.lower: FloatArray = limits[:, 0]
        self.upper: FloatArray = limits[:, 1]
        self.rng = rng
        self._beta_init = np.array(params.init_noise)
        self._alpha = np.array(params.mutation_scale)
        self._beta = np.array(params.mutation_offset)
        # The coarse-IK table (see SSGA2Params.ik_steps), computed once.
        axes = [
            np.linspace(lo, hi, params.ik_steps)
            for lo, hi in zip(self.lower, self.upper, strict=True)
        ]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, params.joints)
        self._ik_q: FloatArray = grid
        self._ik_hands: FloatArray = self._fk(grid)
        self.initial_q: FloatArray | None = None
        self.targets: FloatArray | None = None
        self.population: FloatArray = np.empty((0, params.configurations, params.joints))
        self.fitness: FloatArray = np.empty(0)
        self.evaluations = 0  # internal evaluations since start() (the initial population not)
        #: The best fitness after start() and after every steady-state step since.
        self.history: list[float] = []

    # ------------------------------------------------------------------ the search

    def plan(
        self,
        initial_q: ArrayLike,
        targets: ArrayLike,
        seed_trajectory: ArrayLike | None = None,
        evaluations: int | None = None,
    ) -> tuple[FloatArray, float]:
        """A trajectory (m, n) from ``initial_q`` (n,) through ``targets`` (m, 3), and its
        fitness: :meth:`start`, then :meth:`evolve` for ``evaluations`` (default: the params')."""
        self.start(initial_q, targets, seed_trajectory)
        return self.evolve(evaluations)

    def start(
        self,
        initial_q: ArrayLike,
        targets: ArrayLike,
        seed_trajectory: ArrayLike | None = None,
    ) -> None:
        """Set up a search; the initial population of eq. 10.

        ``seed_trajectory`` (m, n) is the trajectory stored for the recognised gesture (q*):
        the population is q* (kept as is, with ``keep_seed``) and its perturbations by eq. 10.
        Without one, each individual's configuration ``k`` is one of the ``ik_candidates``
        coarse-IK table configurations nearest target ``k``, drawn at random, perturbed by
        eq. 10 (see :class:`SSGA2Params`).
        """
        p = self.params
        m, n = p.configurations, p.joints
        q0 = np.asarray(initial_q, dtype=np.float64)
        if q0.shape != (n,) or not np.all(np.isfinite(q0)):
            raise ValueError(f"initial configuration: shape {q0.shape}, expected ({n},) finite")
        goal = np.asarray(targets, dtype=np.float64)
        if goal.shape != (m, 3) or not np.all(np.isfinite(goal)):
            raise ValueError(f"targets: shape {goal.shape}, expected ({m}, 3) finite metres")
        self.initial_q = q0
        self.targets = goal
        noise = self._beta_init * self.rng.standard_normal((p.population, m, n))
        if seed_trajectory is not None:
            seed = np.asarray(seed_trajectory, dtype=np.float64)
            if seed.shape != (m, n) or not np.all(np.isfinite(seed)):
                raise ValueError(f"seed trajectory: shape {seed.shape}, expected ({m}, {n})")
            pop = seed[None] + noise
            if p.keep_seed:
                pop[0] = seed
        else:
            pop = self.coarse_ik(goal, p.population) + noise
        self.population = self._clip(pop)
        self.fitness = self.evaluate(self.population).fitness
        self.evaluations = 0
        self.history = [float(self.fitness.min())]

    def evolve(self, evaluations: int | None = None) -> tuple[FloatArray, float]:
        """Run ``evaluations`` (default: the params') more internal evaluations; returns
        :meth:`best`. The search goes on from where the last call left it, so the best never
        gets worse from one call to the next."""
        self._check_started()
        p = self.params
        todo = p.evaluations if evaluations is None else evaluations
        if todo < 0:
            raise ValueError(f"evaluations {todo}: must be >= 0")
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

    def coarse_ik(self, targets: ArrayLike, count: int) -> FloatArray:
        """``count`` trajectories (count, m, n) whose configuration k is drawn among the
        ``ik_candidates`` table configurations with the hand nearest ``targets[k]``."""
        goal = np.asarray(targets, dtype=np.float64).reshape(-1, 3)
        diff = self._ik_hands[None, :, :] - goal[:, None, :]
        dist = np.einsum("mtk,mtk->mt", diff, diff)
        c = min(self.params.ik_candidates, dist.shape[1])
        nearest = np.argpartition(dist, c - 1, axis=1)[:, :c]  # (m, c)
        pick = self.rng.integers(c, size=(count, goal.shape[0]))
        chosen = np.take_along_axis(nearest[None, :, :], pick[:, :, None], axis=2)[:, :, 0]
        out: FloatArray = self._ik_q[chosen]
        return out

    # ------------------------------------------------------------------ eq. 11

    def evaluate(self, trajectories: ArrayLike) -> ImitationFitness:
        """Eq. 11 for trajectories (N, m, n) against the current targets, in one batch."""
        self._check_started()
        assert self.targets is not None and self.initial_q is not None
        traj = np.asarray(trajectories, dtype=np.float64)
        hands = self._hands(traj)
        off = hands - self.targets[None]
        reach = np.sqrt(np.einsum("nrk,nrk->nr", off, off)).mean(axis=1)
        first = traj[:, 0] - self.initial_q[None, :]
        steps = traj[:, 1:] - traj[:, :-1]
        motion = np.einsum("nj,nj->n", first, first) + np.einsum("nrj,nrj->n", steps, steps)
        return ImitationFitness(reach, motion, reach + self.params.motion_weight * motion)

    def hand_path(self, trajectory: ArrayLike) -> FloatArray:
        """(m, 3) hand positions of one trajectory (m, n)."""
        traj = np.asarray(trajectory, dtype=np.float64)
        if traj.ndim != 2 or traj.shape[1] != self.params.joints:
            raise ValueError(f"trajectory: shape {traj.shape}, expected (m, {self.params.joints})")
        hands: FloatArray = self._hands(traj.reshape(1, *traj.shape))[0]
        return hands

    def _check_started(self) -> None:
        if self.targets is None:
            raise RuntimeError("ImitationGA: call start() or plan() with targets first")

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
        self.history.append(float(self.fitness.min()))

    def _fk(self, q: FloatArray) -> FloatArray:
        hands = np.asarray(self.fk(q), dtype=np.float64)
        if hands.shape != (q.shape[0], 3):
            raise ValueError(f"fk returned shape {hands.shape}, expected ({q.shape[0]}, 3)")
        return hands

    def _hands(self, traj: FloatArray) -> FloatArray:
        """(N, m, 3) hand positions of trajectories (N, m, n), one FK batch."""
        if traj.ndim != 3 or traj.shape[2] != self.params.joints:
            raise ValueError(
                f"trajectories: shape {traj.shape}, expected (N, m, {self.params.joints})"
            )
        n_traj, m, n = traj.shape
        return self._fk(traj.reshape(n_traj * m, n)).reshape(n_traj, m, 3)

    def _clip(self, traj: FloatArray) -> FloatArray:
        clipped: FloatArray = np.clip(traj, self.lower, self.upper)
        return clipped
