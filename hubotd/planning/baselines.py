"""Baseline proposers for the learning study: what the paper's learner is compared against.

The study gives each learner the same human budget: per trial (a target hand position g, the
arm at rest q0) up to H candidates, each displayed and scored 0-9 by the person (0 excellent),
the trial ending early at 0. A :class:`Proposer` is asked for one candidate at a time and told
its score, so the study's loop drives the paper's interactive GA and these baselines alike:

- ``memory`` (:class:`MemoryProposer`): no value model at all; the best trajectory of the
  nearest earlier target, retargeted, then joint-noise perturbations of the trial's best. It
  asks what the paper's SOM + FSVF add over plain recall.
- ``random`` (:class:`RandomProposer`): a uniform path of the parameterisation below every
  time; the floor.
- ``cmaes`` (:class:`CmaesProposer`): CMA-ES over the path parameters, one human score a
  candidate. Contextless: one parameter vector for every target.
- ``bo`` (:class:`BoProposer`): contextual Gaussian-process Bayesian optimisation over
  (target, path parameters) → score, expected improvement at the trial's target.

The path parameterisation (random, cmaes, bo; memory's cold start)
-----------------------------------------------------------------
θ ∈ [0, 1]⁷ is a hand-space path in a frame of the target: P0 = fk(q0), u = unit(g − P0),
w = unit(the vertical minus its component along u) ("up", seen from the path), v = w × u
("sideways"). When g − P0 is vertical the forward axis x stands in for the vertical, and when
g = P0, u = x. Two via points::

    V_k = P0 + s_k·(g − P0) + l_k·v + h_k·w,  k = 1, 2
    s1 = 0.1 + 0.4·θ0 ∈ [0.1, 0.5],  s2 = 0.5 + 0.4·θ3 ∈ [0.5, 0.9]
    l_k = L·(2θ − 1), h_k = L·(2θ − 1) ∈ [−L, L]   (θ1, θ2 for V1; θ4, θ5 for V2)

(L = ``BaselineParams.via_offset_m``), and a timing parameter τ = θ6: the r-th configuration
(r = 1 … m) puts the hand at the arc-length fraction ``(1 − τ)·r/m + τ·mj(r/m)`` along the
polyline P0 → V1 → V2 → g, ``mj(x) = 10x³ − 15x⁴ + 6x⁵`` (minimum jerk): τ = 0 spaces the
waypoints evenly along the path, τ = 1 starts and ends slowly; the geometric path is the same.
Each sample is reached by damped least-squares IK (:func:`hubotd.planning.iga.solve_ik_batch`,
the GA's own) chained from the previous configuration (the first from q0), so the arm follows
one branch of its IK; the last sample is g itself, refined with more steps, and an end still
more than 5 mm off is solved afresh from q0 (kept when closer, the correction spread over the
waypoints). Every configuration is clipped to the joint limits; a via point out of reach gives
a configuration towards it.
This family holds the straight reach (θ1 = θ2 = θ4 = θ5 = 0.5: both via points on the segment)
and the GA's via-point shapes (:meth:`~hubotd.planning.iga.InteractiveGA.via_paths`), in 7 numbers a
black-box optimiser can search with a few hundred scores.

Pure numpy: no I/O, no threads. ``cma`` and ``scikit-learn`` are the study extra
(``pip install 'hubotd[study]'``), imported only by the classes that need them.
"""

from __future__ import annotations

import importlib
import warnings
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from types import ModuleType
from typing import Any, Protocol

import numpy as np

from hubotd.knowledge.params import FloatArray
from hubotd.planning.iga import ForwardKinematics, move_end, retarget, solve_ik_batch

#: The names :func:`make_proposer` knows, in the study's order.
BASELINES = ("memory", "random", "cmaes", "bo")

#: Dimension of θ: (s1, l1, h1, s2, l2, h2, τ).
THETA_DIM = 7

#: Below this length (m) a direction is degenerate and the fallback axis stands in.
_DEGENERATE = 1e-9

#: A path's end farther than this (m) from the target is solved afresh from q0.
_FALLBACK_MISS = 0.005


@dataclass(frozen=True, slots=True)
class BaselineParams:
    """The baselines' parameters, each with why."""

    # L (m), the via points' reach off the straight line, sideways and up/down: the GA's via
    # points range over the start-target box grown by 0.15 m on every side (IGAParams.
    # via_margin), so the baselines search the same family of shapes; a person's preferred
    # corridor (rise along the body, then reach out) lies ~10-15 cm off the straight line, and
    # much further a 0.55 m arm cannot follow for targets in front of it.
    via_offset_m: float = 0.15
    # IK steps per path sample, from the previous one (a few cm away): damped least squares
    # gets within 0.1 mm of a reachable point in 4-8 (as the GA's via paths).
    path_ik_steps: int = 8
    # Extra IK steps on the last sample, the target: the chain may arrive at it from a bent
    # pose, and the reach error is what a person sees first (the GA refines its best likewise).
    final_ik_steps: int = 24
    # λ of the damped least squares (m), the GA's (IGAParams.ik_damping).
    ik_damping: float = 0.02
    # Memory: the stored best reached another target; its last configuration is moved onto
    # the new one by this many IK steps, the correction spread over the waypoints (the GA's
    # IGAParams.retarget_iterations, the same retarget).
    retarget_iterations: int = 8
    # Memory: σ (rad) of the joint noise of later candidates, the GA's γ of eq. 10
    # (IGAParams.init_noise): ~4-7 cm at the hand per joint, a difference a person can see and
    # score apart, while the retarget keeps the hand ending on the target.
    memory_noise_rad: float = 0.15
    # CMA-ES σ0 in the unit box of θ: ±1σ spans 0.2-0.8 around x0 = 0.5, so the first
    # generations explore most of every parameter's range (cma's advice: about a quarter to a
    # fifth of the range, or more when the optimum could be anywhere); a smaller σ0 would spend
    # the few hundred human scores near the straight reach, a larger one mostly on the bounds.
    cmaes_sigma0: float = 0.3
    # CMA-ES λ: cma's default for 7 dimensions is 4 + ⌊3 ln 7⌋ = 9; 6 is about one trial's
    # scores (H = 5), so a generation spans at most two trials and 300 trials give ~200
    # generations instead of ~130, with μ = 3 parents still a usable recombination.
    cmaes_popsize: int = 6
    # BO: candidates per proposal, drawn uniformly in θ (plus the local ones below), at which
    # expected improvement is evaluated: predicting 2,000 points takes ~10-40 ms at 100-400
    # observations and covers 7 dimensions coarsely; the local ones refine the incumbent.
    bo_candidates: int = 2000
    # BO: the share of the candidates that are Gaussian perturbations of the incumbent (the
    # observed θ with the lowest posterior mean at this target), and their σ in the unit box.
    bo_local_fraction: float = 0.25
    bo_local_sigma: float = 0.05
    # BO: the first proposals overall are uniform θ, one per input dimension (3 target + 7 θ):
    # enough for a first fit of the length scales; more would waste scarce human scores.
    bo_initial: int = 10
    # BO: the GP is fitted on at most this many most recent scores (O(N³) fit, O(N²) per
    # prediction): 400 is 80 trials of 5; measured on 2 shared cores, a proposal then takes
    # ~0.04 s with the kept kernel and ~0.6-0.8 s when the hyperparameters are re-optimised
    # (~0.02 s and ~0.2-0.3 s at 100), well inside the seconds a person takes to score.
    bo_window: int = 400
    # BO: hyperparameters (L-BFGS on the log marginal likelihood, each step an N³ Cholesky)
    # are re-optimised every this many scores, warm-started from the last; in between the
    # fitted kernel is reused (optimizer=None): 10 scores (two trials) move them little.
    bo_refit_every: int = 10

    def __post_init__(self) -> None:
        if self.via_offset_m < 0.0:
            raise ValueError(f"baselines via_offset_m {self.via_offset_m}: must be >= 0")
        if self.path_ik_steps < 1 or self.final_ik_steps < 0 or self.retarget_iterations < 0:
            raise ValueError("baselines: path_ik_steps >= 1, final/retarget steps >= 0")
        if not self.ik_damping > 0.0 or self.memory_noise_rad < 0.0:
            raise ValueError("baselines: ik_damping must be > 0 and memory_noise_rad >= 0")
        if not 0.0 < self.cmaes_sigma0 <= 1.0:
            raise ValueError(f"baselines cmaes_sigma0 {self.cmaes_sigma0}: expected 0 < σ0 ≤ 1")
        if self.cmaes_popsize < 2:  # cma needs μ = ⌊λ/2⌋ >= 1 parent
            raise ValueError(f"baselines cmaes_popsize {self.cmaes_popsize}: must be >= 2")
        if self.bo_candidates < 1 or self.bo_initial < 1 or self.bo_refit_every < 1:
            raise ValueError("baselines: bo_candidates, bo_initial, bo_refit_every must be >= 1")
        if self.bo_window < 2:
            raise ValueError(f"baselines bo_window {self.bo_window}: must be >= 2")
        if not 0.0 <= self.bo_local_fraction < 1.0 or self.bo_local_sigma < 0.0:
            raise ValueError("baselines: 0 <= bo_local_fraction < 1 and bo_local_sigma >= 0")


class Proposer(Protocol):
    """One learner of the study, asked for a trial's candidates one at a time."""

    name: str

    def begin(self, q0: FloatArray, target: FloatArray) -> None:
        """A trial starts: the arm at ``q0`` (n,), the person's hand at ``target`` (3,) m."""
        ...

    def propose(self) -> FloatArray:
        """The next candidate, a trajectory (m, n) within the joint limits."""
        ...

    def tell(self, trajectory: FloatArray, score: float | None) -> None:
        """The person's score 0-9 of the last proposed ``trajectory`` (None: skipped)."""
        ...

    def end(self) -> None:
        """The trial is over (after 1 … H candidates)."""
        ...


# ---------------------------------------------------------------------- the parameterisation


def path_frame(p0: FloatArray, target: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(u, v, w): u along g − P0, w "up" orthogonal to u, v = w × u (an orthonormal frame)."""
    d = np.asarray(target, dtype=np.float64) - np.asarray(p0, dtype=np.float64)
    length = float(np.linalg.norm(d))
    u = d / length if length > _DEGENERATE else np.array([1.0, 0.0, 0.0])
    for axis in (np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0])):
        w = axis - float(axis @ u) * u
        norm = float(np.linalg.norm(w))
        if norm > 1e-6:
            w = w / norm
            break
    v: FloatArray = np.cross(w, u)
    return u, v, w


def via_points(theta: FloatArray, p0: FloatArray, target: FloatArray, offset: float) -> FloatArray:
    """The two via points (K, 2, 3) of θ (K, 7) for a path from ``p0`` to ``target``."""
    th = np.clip(np.atleast_2d(np.asarray(theta, dtype=np.float64)), 0.0, 1.0)
    if th.shape[1] != THETA_DIM:
        raise ValueError(f"theta shape {th.shape}: expected (K, {THETA_DIM})")
    start = np.asarray(p0, dtype=np.float64)
    d = np.asarray(target, dtype=np.float64) - start
    _, v, w = path_frame(start, start + d)
    s = np.stack([0.1 + 0.4 * th[:, 0], 0.5 + 0.4 * th[:, 3]], axis=1)  # (K, 2)
    side = offset * (2.0 * th[:, [1, 4]] - 1.0)
    up = offset * (2.0 * th[:, [2, 5]] - 1.0)
    out: FloatArray = (
        start + s[:, :, None] * d + side[:, :, None] * v[None, None] + up[:, :, None] * w
    )
    return out


def sample_fractions(tau: FloatArray, m: int) -> FloatArray:
    """(K, m) arc-length fractions of the m configurations for timing parameters τ (K,)."""
    x = np.arange(1, m + 1, dtype=np.float64) / m
    mj = 10.0 * x**3 - 15.0 * x**4 + 6.0 * x**5
    t = np.clip(np.asarray(tau, dtype=np.float64).reshape(-1, 1), 0.0, 1.0)
    frac: FloatArray = (1.0 - t) * x[None] + t * mj[None]
    return frac


def hand_samples(
    theta: FloatArray, p0: FloatArray, target: FloatArray, m: int, offset: float
) -> FloatArray:
    """(K, m, 3): where θ (K, 7) puts the hand at the m configurations, along the polyline
    P0 → V1 → V2 → g at the arc-length fractions of :func:`sample_fractions`; the last is g."""
    th = np.clip(np.atleast_2d(np.asarray(theta, dtype=np.float64)), 0.0, 1.0)
    start = np.asarray(p0, dtype=np.float64)
    goal = np.asarray(target, dtype=np.float64)
    k = th.shape[0]
    vias = via_points(th, start, goal, offset)
    corners = np.concatenate(
        [np.broadcast_to(start, (k, 1, 3)), vias, np.broadcast_to(goal, (k, 1, 3))], axis=1
    )  # (K, 4, 3)
    seg = corners[:, 1:] - corners[:, :-1]  # (K, 3, 3)
    seg_len = np.linalg.norm(seg, axis=2)  # (K, 3)
    cum = np.concatenate([np.zeros((k, 1)), np.cumsum(seg_len, axis=1)], axis=1)  # (K, 4)
    along = sample_fractions(th[:, 6], m) * cum[:, -1:]  # (K, m) arc length of each sample
    idx = (along[:, :, None] > cum[:, None, 1:3]).sum(axis=2)  # (K, m) segment 0, 1 or 2
    rows = np.arange(k)[:, None]
    length = seg_len[rows, idx]
    local = np.where(length > _DEGENERATE, (along - cum[rows, idx]) / np.maximum(length, 1e-300), 0)
    out: FloatArray = corners[rows, idx] + np.clip(local, 0.0, 1.0)[:, :, None] * seg[rows, idx]
    out[:, -1] = goal  # the last fraction is 1 exactly: the target, without rounding
    return out


def path_from_params(
    theta: FloatArray,
    q0: FloatArray,
    target: FloatArray,
    fk: ForwardKinematics,
    limits: FloatArray,
    m: int = 6,
    params: BaselineParams | None = None,
) -> FloatArray:
    """The joint trajectory (m, n) of θ (7,), or trajectories (K, m, n) of θ (K, 7), in one
    batch: IK onto :func:`hand_samples`, each sample from the previous configuration (the first
    from ``q0``), the last refined onto the target."""
    p = params or BaselineParams()
    lim = np.asarray(limits, dtype=np.float64)
    lower, upper = lim[:, 0], lim[:, 1]
    single = np.ndim(theta) == 1
    th = np.atleast_2d(np.asarray(theta, dtype=np.float64))
    start = np.clip(np.asarray(q0, dtype=np.float64).reshape(-1), lower, upper)
    goal = np.asarray(target, dtype=np.float64).reshape(3)
    p0 = np.asarray(fk(start[None]), dtype=np.float64)[0]
    points = hand_samples(th, p0, goal, m, p.via_offset_m)
    k, n = th.shape[0], start.shape[0]
    out = np.empty((k, m, n))
    q = np.broadcast_to(start, (k, n))
    for r in range(m):
        steps = p.path_ik_steps + (p.final_ik_steps if r == m - 1 else 0)
        q = solve_ik_batch(fk, q, points[:, r], steps, lower, upper, p.ik_damping)
        out[:, r] = q
    # A chain through a high or wide via point can end in a branch of the IK pinned at the
    # limits, short of a target that q0's branch reaches (measured: 0.6 % of uniform θ over
    # reachable handover targets, up to 0.3 m short). Such an end is solved afresh from q0, and
    # when that reaches closer, the correction is spread over the waypoints as a retarget does.
    miss = np.linalg.norm(np.asarray(fk(out[:, -1])) - goal[None], axis=1)
    bad = np.flatnonzero(miss > _FALLBACK_MISS)
    if bad.size:
        steps = p.path_ik_steps + p.final_ik_steps
        direct = solve_ik_batch(
            fk, np.broadcast_to(start, (bad.size, n)), np.broadcast_to(goal, (bad.size, 3)),
            steps, lower, upper, p.ik_damping,
        )  # fmt: skip
        closer = np.linalg.norm(np.asarray(fk(direct)) - goal[None], axis=1) < miss[bad]
        fixed = bad[closer]
        out[fixed] = move_end(out[fixed], direct[closer], lower, upper)
    return out[0] if single else out


# ---------------------------------------------------------------------- the proposers


def _study_module(name: str, who: str) -> ModuleType:
    """``import name``, or the clear error when the study extra is missing."""
    try:
        return importlib.import_module(name)
    except ImportError as exc:
        raise RuntimeError(
            f"the {who} baseline needs the study extra: pip install 'hubotd[study]' "
            f"({name} is not importable: {exc})"
        ) from exc


#: θ of the straight hand line from the rest to the target, its configurations evenly spaced:
#: both via points on the line (no offset across or up), no minimum-jerk timing.
STRAIGHT_THETA = np.array([0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.0])


class _Baseline:
    """What every baseline shares: the arm, the limits, the current trial, θ → a path."""

    name = "baseline"

    def __init__(
        self,
        fk: ForwardKinematics,
        limits: FloatArray,
        params: BaselineParams,
        rng: np.random.Generator,
        m: int = 6,
    ) -> None:
        lim = np.array(limits, dtype=np.float64)
        if lim.ndim != 2 or lim.shape[1] != 2 or not np.all(lim[:, 0] < lim[:, 1]):
            raise ValueError(f"joint limits {lim.tolist()}: expected (n, 2) rows lower < upper")
        if m < 1:
            raise ValueError(f"configurations m {m}: must be >= 1")
        self.fk = fk
        self.limits = lim
        self.params = params
        self.rng = rng
        self.m = m
        self._q0: FloatArray | None = None
        self._target: FloatArray | None = None
        self._setup()

    def _setup(self) -> None:
        """What a baseline builds once its arm and parameters are set (none by default)."""

    def begin(self, q0: FloatArray, target: FloatArray) -> None:
        n = self.limits.shape[0]
        self._q0 = np.asarray(q0, dtype=np.float64).reshape(n).copy()
        self._target = np.asarray(target, dtype=np.float64).reshape(3).copy()

    def end(self) -> None:
        """Nothing to keep by default."""

    @property
    def trial(self) -> tuple[FloatArray, FloatArray]:
        """(q0, target) of the current trial."""
        if self._q0 is None or self._target is None:
            raise RuntimeError(f"{self.name}: call begin() with a target first")
        return self._q0, self._target

    def _path(self, theta: FloatArray) -> FloatArray:
        q0, target = self.trial
        return path_from_params(theta, q0, target, self.fk, self.limits, self.m, self.params)

    def _uniform_theta(self, k: int | None = None) -> FloatArray:
        shape = (THETA_DIM,) if k is None else (k, THETA_DIM)
        theta: FloatArray = self.rng.uniform(0.0, 1.0, size=shape)
        return theta


class RandomProposer(_Baseline):
    """Every candidate the path of a uniform θ: the floor of the study."""

    name = "random"

    def propose(self) -> FloatArray:
        self.trial  # noqa: B018  (raises before begin())
        return self._path(self._uniform_theta())

    def tell(self, trajectory: FloatArray, score: float | None) -> None:
        """A random search learns nothing."""


class MemoryProposer(_Baseline):
    """Recall without a value model: per finished trial (target, best trajectory, best score);
    a trial's first candidate is the nearest earlier target's best, retargeted onto this one;
    later ones perturb the trial's best so far by one Gaussian joint offset (σ =
    ``memory_noise_rad``) spread over the waypoints as a bump sin(πr/m), zero at both ends,
    then retargeted. With nothing stored yet, the first is the straight hand line
    (:data:`STRAIGHT_THETA`): a random first path, tried first, was recalled for the rest of a
    run and held it at its score (seed 2 of 40 trials stayed at 4.5 against frozen's 1.7)."""

    name = "memory"

    def __init__(
        self,
        fk: ForwardKinematics,
        limits: FloatArray,
        params: BaselineParams,
        rng: np.random.Generator,
        m: int = 6,
        history: Sequence[tuple[FloatArray, FloatArray, int]] = (),
    ) -> None:
        super().__init__(fk, limits, params, rng, m)
        self._memory: list[tuple[FloatArray, FloatArray, int]] = []
        for target, trajectory, score in history:
            self._remember(target, trajectory, score)
        self._first: FloatArray | None = None
        self._best: FloatArray | None = None
        self._best_score: int | None = None

    @property
    def memory(self) -> tuple[tuple[FloatArray, FloatArray, int], ...]:
        """What is stored: (target, best trajectory, best score) per finished, scored trial."""
        return tuple(self._memory)

    def begin(self, q0: FloatArray, target: FloatArray) -> None:
        super().begin(q0, target)
        self._first = self._best = None
        self._best_score = None

    def propose(self) -> FloatArray:
        _, target = self.trial
        if self._first is None:
            if self._memory:
                stored = np.array([t for t, _, _ in self._memory])
                nearest = int(np.argmin(np.linalg.norm(stored - target[None], axis=1)))
                candidate = self._retarget(self._memory[nearest][1])
            else:  # nothing recalled yet: the straight reach, what a person would try first
                candidate = self._path(STRAIGHT_THETA)
            self._first = candidate
            return candidate.copy()
        base = self._best if self._best is not None else self._first
        # One joint offset per candidate, spread over the path as a bump that is zero at the
        # start and the end: another corridor to the same hand. Independent noise per waypoint
        # (first tried) made jittery paths that scored worse than random ones.
        bump = np.sin(np.pi * np.arange(1, self.m + 1) / self.m)
        noise = self.params.memory_noise_rad * self.rng.standard_normal((base.shape[1],))
        moved = base + bump[:, None] * noise[None, :]
        return self._retarget(np.clip(moved, self.limits[:, 0], self.limits[:, 1]))

    def tell(self, trajectory: FloatArray, score: float | None) -> None:
        if score is None:
            return
        if self._best_score is None or score < self._best_score:
            self._best = np.array(trajectory, dtype=np.float64)
            self._best_score = int(score)

    def end(self) -> None:
        if self._best is not None and self._best_score is not None and self._target is not None:
            self._remember(self._target, self._best, self._best_score)
        self._first = self._best = None
        self._best_score = None

    def _remember(self, target: FloatArray, trajectory: FloatArray, score: int) -> None:
        n = self.limits.shape[0]
        traj = np.array(trajectory, dtype=np.float64)
        if traj.shape != (self.m, n):
            raise ValueError(f"stored trajectory shape {traj.shape}: expected ({self.m}, {n})")
        goal = np.array(target, dtype=np.float64).reshape(3)
        self._memory.append((goal, traj, int(score)))

    def _retarget(self, trajectory: FloatArray) -> FloatArray:
        _, target = self.trial
        p = self.params
        lower, upper = self.limits[:, 0], self.limits[:, 1]
        traj = np.clip(np.asarray(trajectory, dtype=np.float64), lower, upper)
        return retarget(self.fk, traj, target, p.retarget_iterations, lower, upper, p.ik_damping)


class _AskedTheta(_Baseline):
    """A baseline that proposes the path of a θ and is told that θ's score."""

    _pending: FloatArray | None = None  # θ of the last proposal, not yet told

    def _take_pending(self) -> FloatArray:
        if self._pending is None:
            raise RuntimeError(f"{self.name}: tell() without a proposal to score")
        theta, self._pending = self._pending, None
        return theta


class CmaesProposer(_AskedTheta):
    """CMA-ES (``cma.CMAEvolutionStrategy``) over θ in the unit box, one human score a candidate.

    Candidates are the current generation's θ, asked one at a time from a queue; when all
    ``cmaes_popsize`` of them have a score the generation is told, so a generation may span
    trials (each of its members shown at whatever target the trial has). A skipped candidate
    (score None, or one proposed and never told before the next proposal or the trial's end)
    goes to the back of the queue and is asked again later; skipped a second time, it is
    dropped and replaced by a fresh sample of the same distribution (``ask(1)``), so a
    generation is always told whole, with real scores.

    The honest limitation: CMA-ES is contextless. It searches for one θ for every target, and
    a target's own difficulty is noise to it; the path frame is relative to the target, so one
    θ ("rise by h, then reach") can still suit many targets, but not a preference that changes
    with where the hand is.
    """

    name = "cmaes"

    def _setup(self) -> None:
        params = self.params
        cma = _study_module("cma", "cmaes")
        sample = self.rng

        def randn(*shape: int) -> FloatArray:  # cma's N(0, 1) from our generator, not np.random
            z: FloatArray = sample.standard_normal(shape)
            return z

        options = {
            "bounds": [0.0, 1.0],
            "popsize": params.cmaes_popsize,
            "randn": randn,
            "seed": np.nan,  # no global np.random.seed(): the samples come from randn above
            "verbose": -9,
            "verb_log": 0,
            "verb_disp": 0,
        }
        self.es: Any = cma.CMAEvolutionStrategy([0.5] * THETA_DIM, params.cmaes_sigma0, options)
        self._queue: deque[tuple[FloatArray, int]] = deque()  # (θ, times skipped)
        self._pending_skips = 0
        self._scored: list[tuple[FloatArray, float]] = []
        self.generations = 0  # generations told

    def propose(self) -> FloatArray:
        self.trial  # noqa: B018  (raises before begin())
        self._requeue_pending()
        if not self._queue:
            for x in self.es.ask():
                self._queue.append((self._theta(x), 0))
        theta, self._pending_skips = self._queue.popleft()
        self._pending = theta
        return self._path(theta)

    def tell(self, trajectory: FloatArray, score: float | None) -> None:
        if score is None:
            self._requeue_pending()
            return
        theta = self._take_pending()
        self._scored.append((theta, float(score)))
        if len(self._scored) >= self.params.cmaes_popsize:
            xs = [list(t) for t, _ in self._scored]
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # e.g. cma's flat-fitness notes on equal scores
                self.es.tell(xs, [s for _, s in self._scored])
            self._scored = []
            self.generations += 1

    def end(self) -> None:
        self._requeue_pending()

    @property
    def mean(self) -> FloatArray:
        """The distribution's mean θ (7,): CMA-ES's current answer."""
        return self._theta(self.es.mean)

    def _requeue_pending(self) -> None:
        """The last proposal went unscored: asked again later, or replaced if skipped twice."""
        if self._pending is None:
            return
        theta = self._take_pending()
        if self._pending_skips >= 1:
            theta, skips = self._theta(self.es.ask(1)[0]), 0
        else:
            skips = self._pending_skips + 1
        self._queue.append((theta, skips))

    @staticmethod
    def _theta(x: Any) -> FloatArray:
        theta: FloatArray = np.clip(np.asarray(x, dtype=np.float64), 0.0, 1.0)
        return theta


class WindowedGP:
    """A Gaussian-process regression of scores on the last ``window`` observations: scikit-learn's
    ``GaussianProcessRegressor`` with ``ConstantKernel · Matern(nu = 2.5, one length scale per
    input) + WhiteKernel`` and ``normalize_y``; the hyperparameters are re-optimised every
    ``refit_every`` observations (warm-started from the last fit), otherwise the last fitted
    kernel is reused (``optimizer=None``). What the bo baseline and the learner's ``gp`` value
    model (:mod:`hubotd.planning.preference`) both fit; ``who`` names the user in the error when
    the study extra is missing. Predictions run with BLAS on one thread (:meth:`one_thread`).
    """

    def __init__(self, dims: int, window: int, refit_every: int, who: str) -> None:
        gp = _study_module("sklearn.gaussian_process", who)
        kernels = _study_module("sklearn.gaussian_process.kernels", who)
        self._exceptions = _study_module("sklearn.exceptions", who)
        # BLAS on one thread for the GP's small (≤ window) matrices: measured on this 2-core
        # machine, the 40-trial bo test ran 21 s with numpy's default threads and 6.5 s on one
        # (thread start-up on small matrices, and oversubscribed cores).
        # threadpoolctl comes with scikit-learn.
        self._threads: Any = _study_module("threadpoolctl", who).ThreadpoolController()
        self._regressor: Any = gp.GaussianProcessRegressor
        self._kernel: Any = kernels.ConstantKernel(1.0, (1e-2, 1e2)) * kernels.Matern(
            length_scale=np.full(dims, 0.5), length_scale_bounds=(1e-2, 1e2), nu=2.5
        ) + kernels.WhiteKernel(0.1, (1e-5, 1e1))
        self.window, self.refit_every = window, refit_every
        self._fitted_kernel: Any = None
        self.x: list[FloatArray] = []
        self.y: list[float] = []
        self._since_refit = 0
        self._model: Any = None  # the GP fitted on the current data, or None when stale

    def one_thread(self) -> Any:
        """A context in which numpy's BLAS uses one thread (see the constructor)."""
        return self._threads.limit(limits=1, user_api="blas")

    def add(self, x: FloatArray, y: float) -> None:
        """One observation: inputs ``x`` (dims,), score ``y``."""
        self.x.append(np.asarray(x, dtype=np.float64))
        self.y.append(float(y))
        self._since_refit += 1
        self._model = None

    def __len__(self) -> int:
        return len(self.y)

    def model(self) -> Any:
        """The regressor fitted on the window (refitted only when data came in)."""
        if self._model is not None:
            return self._model
        x = np.array(self.x[-self.window :])
        y = np.array(self.y[-self.window :])
        refit = self._fitted_kernel is None or self._since_refit >= self.refit_every
        kernel = self._kernel if self._fitted_kernel is None else self._fitted_kernel
        model = self._regressor(
            kernel=kernel,
            optimizer="fmin_l_bfgs_b" if refit else None,
            normalize_y=True,
            n_restarts_optimizer=0,
        )
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", self._exceptions.ConvergenceWarning)
            model.fit(x, y)
        if refit:
            self._fitted_kernel = model.kernel_
            self._since_refit = 0
        self._model = model
        return model


class BoProposer(_AskedTheta):
    """Contextual GP Bayesian optimisation of x = (target in [0, 1]³, θ) → score.

    scikit-learn's ``GaussianProcessRegressor`` with ``ConstantKernel · Matern(nu = 2.5, one
    length scale per input) + WhiteKernel`` and ``normalize_y``, on at most ``bo_window`` most
    recent scores. The target is normalised by the ``workspace`` box (lower (3,), upper (3,))
    and clipped into it. The first ``bo_initial`` proposals overall are uniform θ; then each
    maximises expected improvement (of a lower score) at the trial's target over
    ``bo_candidates`` θ: uniform ones and perturbations of the incumbent, the observed θ whose
    posterior mean at this target is lowest, that mean being the level to improve on. The
    hyperparameters are re-optimised every ``bo_refit_every`` scores (warm-started), otherwise
    the last fitted kernel is reused (``optimizer=None``). A skipped candidate adds no data.
    """

    name = "bo"

    def __init__(
        self,
        fk: ForwardKinematics,
        limits: FloatArray,
        params: BaselineParams,
        rng: np.random.Generator,
        workspace: tuple[FloatArray, FloatArray],
        m: int = 6,
    ) -> None:
        super().__init__(fk, limits, params, rng, m)
        self._special = _study_module("scipy.special", "bo")
        lo = np.asarray(workspace[0], dtype=np.float64).reshape(3)
        hi = np.asarray(workspace[1], dtype=np.float64).reshape(3)
        if not np.all(hi > lo):
            raise ValueError(f"workspace {lo.tolist()} .. {hi.tolist()}: upper must exceed lower")
        self._lo, self._span = lo, hi - lo
        self._gp = WindowedGP(3 + THETA_DIM, params.bo_window, params.bo_refit_every, "bo")
        self.proposals = 0

    def propose(self) -> FloatArray:
        _, target = self.trial
        if self.proposals < self.params.bo_initial or len(self._gp) < 2:
            theta = self._uniform_theta()
        else:
            with self._gp.one_thread():
                theta = self._maximise_ei(self._context(target))
        self.proposals += 1
        self._pending = theta
        return self._path(theta)

    def tell(self, trajectory: FloatArray, score: float | None) -> None:
        if score is None:  # skipped: no data
            self._pending = None
            return
        theta = self._take_pending()
        _, target = self.trial
        self._gp.add(np.concatenate([self._context(target), theta]), float(score))

    def end(self) -> None:
        self._pending = None

    @property
    def observations(self) -> int:
        return len(self._gp)

    def _context(self, target: FloatArray) -> FloatArray:
        ctx: FloatArray = np.clip((np.asarray(target) - self._lo) / self._span, 0.0, 1.0)
        return ctx

    def _maximise_ei(self, ctx: FloatArray) -> FloatArray:
        p = self.params
        model = self._gp.model()
        seen = np.array(self._gp.x[-p.bo_window :])[:, 3:]
        n_local = round(p.bo_local_fraction * p.bo_candidates)
        uniform = self._uniform_theta(p.bo_candidates - n_local)
        at_seen = np.column_stack([np.broadcast_to(ctx, (len(seen), 3)), seen])
        mean_seen = model.predict(at_seen)
        i_best = int(np.argmin(mean_seen))
        best = float(mean_seen[i_best])
        local = seen[i_best] + p.bo_local_sigma * self.rng.standard_normal((n_local, THETA_DIM))
        cands = np.clip(np.concatenate([uniform, local]), 0.0, 1.0)
        at = np.column_stack([np.broadcast_to(ctx, (len(cands), 3)), cands])
        mu, sd = model.predict(at, return_std=True)
        sd = np.maximum(sd, 1e-12)
        gain = best - mu
        z = gain / sd
        ei = gain * self._special.ndtr(z) + sd * np.exp(-0.5 * z * z) / np.sqrt(2.0 * np.pi)
        theta: FloatArray = cands[int(np.argmax(ei))].copy()
        return theta


def make_proposer(
    name: str,
    fk: ForwardKinematics,
    limits: FloatArray,
    params: BaselineParams,
    rng: np.random.Generator,
    workspace: tuple[FloatArray, FloatArray],
    m: int = 6,
    history: Sequence[tuple[FloatArray, FloatArray, int]] = (),
) -> Proposer:
    """The baseline called ``name`` (one of :data:`BASELINES`); ``workspace`` is for bo,
    ``history`` (target, trajectory, score) seeds memory, the others ignore them."""
    if name == "memory":
        return MemoryProposer(fk, limits, params, rng, m, history=history)
    if name == "random":
        return RandomProposer(fk, limits, params, rng, m)
    if name == "cmaes":
        return CmaesProposer(fk, limits, params, rng, m)
    if name == "bo":
        return BoProposer(fk, limits, params, rng, workspace, m)
    raise ValueError(f"baseline {name!r}: expected one of {', '.join(BASELINES)}")
