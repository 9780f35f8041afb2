"""A synthetic person for hand-to-hand learning experiments: where hands are offered, and a
hidden preference that scores the robot's hand paths 0 (excellent) .. 9.

The learner never sees this model; it only receives the scores, like the paper's human
evaluators (seed 2005 §3). Two postures offer the hand in overlapping regions of space, and
their preferences **conflict** there, graded at every point of the path:

- standing (hand roughly at chest height): the robot's hand should rise close to the robot's
  body up to the target's height, then reach out to it;
- seated (hand lower): it should stay low and move out first, then come up to the hand — away
  from the seated person's face.

A single fuzzy state-value function pooling both postures cannot fit both preferences in the
shared region; one per SOM unit can (the paper's result). A preference that both postures shared
would make the comparison show nothing: that is why the model is built this way.

Pure numpy: hand paths in, scores out. ``rng`` makes the noise reproducible.
"""

from __future__ import annotations

import itertools
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
Posture = Literal["standing", "seated"]

#: Where the robot's right hand starts: hanging below the shoulder (the URDF's zero pose).
REST_HAND = np.array([0.0, -0.19, 0.5])
#: The right shoulder (URDF) and the shell around it the hand can reach: the elbow bends at most
#: 2.4 rad, so the hand cannot come closer than ~0.18 m, and two 0.25 m links reach 0.5 m. A
#: preferred corner is pulled into 0.24–0.46 m so that every preference can be followed.
SHOULDER = np.array([0.0, -0.19, 1.0])
REACH_SHELL = (0.24, 0.46)


@dataclass(frozen=True, slots=True)
class PersonModel:
    """Parameters of the synthetic person. Distances in metres."""

    #: Targets: a box of hand positions per posture (x forward, y left, z up, robot frame).
    standing_box: tuple[tuple[float, float, float], tuple[float, float, float]] = (
        (0.30, -0.32, 0.95),
        (0.42, -0.18, 1.12),
    )
    seated_box: tuple[tuple[float, float, float], tuple[float, float, float]] = (
        (0.30, -0.32, 0.72),
        (0.42, -0.18, 0.90),
    )
    #: Cost (mean distance to the preferred path, m) at which the score is half-way (≈4.5):
    #: 10 cm off the preferred path is a clearly different motion for a person, and it puts
    #: the paths a GA reaches (costs ~0.05–0.2 m) on the steep middle of the scale (at 6 cm they
    #: all scored ~6.5–7 and the scores carried little to learn from).
    half_score_cost: float = 0.10
    #: Final reach error counts this much more than the path (a hand that misses is bad).
    reach_weight: float = 3.0
    #: Standard deviation of the score noise (in score units): people are not consistent.
    noise: float = 0.6
    #: How the person judges a path: ``path-follower`` (the r-th of the m positions against
    #: the point r/m along the preferred polyline) or ``comfort-field`` (each position's
    #: distance to that polyline as a set: where the hand passes, not when; see the module).
    kind: str = "path-follower"
    #: comfort-field: the cost (m) that scores 9; the score is 9 · min(1, cost / worst_cost).
    worst_cost: float = 0.25
    #: comfort-field: the weight of the path's length beyond the preferred polyline's.
    smoothness_weight: float = 0.5


#: The keys of a person file besides ``kind`` (``PersonModel``'s fields).
_PERSON_KEYS = (
    "standing_box", "seated_box", "half_score_cost", "reach_weight", "noise", "worst_cost",
    "smoothness_weight",
)  # fmt: skip
#: The kinds of synthetic person a file may name.
PERSON_KINDS = ("path-follower", "comfort-field")


def load_person(path: Path) -> PersonModel:
    """A :class:`PersonModel` from a TOML person file (``config/people/*.toml``).

    Raises ValueError naming the file and every problem: an unknown key (with the known ones),
    an unknown kind, a box that is not two [x, y, z] corners low < high, a number out of range.
    """
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ValueError(f"person file {path}: {exc}") from None
    # [draw] holds the ranges --person-draw draws from; hubotd.sim_backend.persons checks them.
    data.pop("draw", None)
    return model_from_table(data, str(path))


def model_from_table(table: dict[str, object], source: str) -> PersonModel:
    """A :class:`PersonModel` from a person file's table (``source`` names it in errors);
    raises ValueError as :func:`load_person` does."""
    data = dict(table)
    path = source
    problems = []
    kind = data.pop("kind", "path-follower")
    if kind not in PERSON_KINDS:
        problems.append(f"kind {kind!r}: expected one of {', '.join(PERSON_KINDS)}")
    unknown = sorted(set(data) - set(_PERSON_KEYS))
    if unknown:
        problems.append(
            f"unknown key {', '.join(unknown)}; the keys are kind, {', '.join(_PERSON_KEYS)}"
        )
    values: dict[str, object] = {}
    for key in ("standing_box", "seated_box"):
        if key not in data:
            continue
        box: Any = data[key]
        ok = (
            isinstance(box, list)
            and len(box) == 2
            and all(isinstance(c, list) and len(c) == 3 for c in box)
            and all(isinstance(v, int | float) for c in box for v in c)
        )
        if not ok or not all(lo < hi for lo, hi in zip(box[0], box[1], strict=True)):
            problems.append(f"{key} {box!r}: expected [[x, y, z], [x, y, z]] with low < high")
            continue
        values[key] = (tuple(map(float, box[0])), tuple(map(float, box[1])))
    positive = ("half_score_cost", "worst_cost")
    for key in ("half_score_cost", "reach_weight", "noise", "worst_cost", "smoothness_weight"):
        if key not in data:
            continue
        v: Any = data[key]
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            problems.append(f"{key} {v!r}: expected a number")
        elif v < 0 or (key in positive and v == 0):
            bound = "> 0" if key in positive else ">= 0"
            problems.append(f"{key} {v!r}: expected {bound}")
        else:
            values[key] = float(v)
    if problems:
        raise ValueError(f"person file {path}: " + "; ".join(problems))
    return PersonModel(kind=kind, **values)  # type: ignore[arg-type]  # checked key by key


def reachable(point: FloatArray) -> FloatArray:
    """``point`` moved along the ray from the shoulder into the reachable shell."""
    d = np.asarray(point, dtype=float) - SHOULDER
    n = float(np.linalg.norm(d))
    if n == 0.0:
        d, n = np.array([1.0, 0.0, 0.0]), 1.0  # at the shoulder itself: straight ahead
    out: FloatArray = SHOULDER + d * (float(np.clip(n, *REACH_SHELL)) / n)
    return out


def polyline_distance(points: FloatArray, corners: FloatArray) -> FloatArray:
    """Distance (m) from each point ``(..., 3)`` to the polyline through ``corners`` (k, 3)."""
    pts = np.asarray(points, dtype=float)
    c = np.asarray(corners, dtype=float)
    best = np.full(pts.shape[:-1], np.inf)
    for a, b in itertools.pairwise(c):
        ab = b - a
        length2 = float(ab @ ab)
        t = np.zeros(pts.shape[:-1]) if length2 == 0.0 else ((pts - a) @ ab) / length2
        nearest = a + np.clip(t, 0.0, 1.0)[..., None] * ab
        best = np.minimum(best, np.linalg.norm(pts - nearest, axis=-1))
    return best


def sample_polyline(corners: FloatArray, m: int) -> FloatArray:
    """(m, 3) points at 1/m, 2/m, … 1 of the way along the polyline through ``corners``."""
    corners = np.asarray(corners, dtype=float)
    seg = np.linalg.norm(np.diff(corners, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    s = cum[-1] * np.arange(1, m + 1) / m
    out: FloatArray = np.column_stack(
        [np.interp(s, cum, corners[:, k]) for k in range(corners.shape[1])]
    )
    return out


class SyntheticPerson:
    """Offers hands and scores hand paths by a hidden, posture-dependent preference."""

    def __init__(self, model: PersonModel | None = None, seed: int = 0) -> None:
        self.model = model or PersonModel()
        self.rng = np.random.default_rng(seed)

    def offer(self, posture: Posture | None = None) -> tuple[Posture, FloatArray]:
        """A posture (random if not given) and a hand position drawn from its box."""
        if posture is None:
            posture = "standing" if self.rng.random() < 0.5 else "seated"
        lo, hi = self.model.standing_box if posture == "standing" else self.model.seated_box
        return posture, self.rng.uniform(lo, hi)

    def preferred_path(self, posture: Posture, start: FloatArray, target: FloatArray) -> FloatArray:
        """The corners of the path this person would like the hand to follow."""
        start = np.asarray(start, dtype=float)
        target = np.asarray(target, dtype=float)
        if posture == "standing":
            # Up close to the body to the target's height first, then out to the hand.
            corner = np.array([0.12, target[1], target[2]])
        else:
            # Out low first (below the hand, away from the seated person's face), then up.
            corner = np.array([target[0], target[1], target[2] - 0.18])
        return np.array([start, reachable(corner), target])

    def cost(self, posture: Posture, hand_path: FloatArray, target: FloatArray) -> float:
        """How far (m, weighted) the path strays from the preference, with the reach error.

        The r-th of the m hand positions is compared with the point r/m of the way along the
        preferred polyline (by arc length): the person judges the whole motion as it unfolds, so
        a path cannot look good by bunching its points near the start and the target.
        """
        path = np.asarray(hand_path, dtype=float)
        if path.ndim != 2 or path.shape[1] != 3 or len(path) < 2:
            raise ValueError(f"hand path of shape {path.shape}: expected (m >= 2, 3)")
        if self.model.kind == "comfort-field":
            return float(self._comfort_costs(posture, path[None], target)[0])
        corners = self.preferred_path(posture, REST_HAND, target)
        stray = float(np.mean(np.linalg.norm(path - sample_polyline(corners, len(path)), axis=1)))
        reach = float(np.linalg.norm(path[-1] - np.asarray(target, dtype=float)))
        return stray + self.model.reach_weight * reach

    def noiseless_scores(
        self, posture: Posture, hand_paths: FloatArray, target: FloatArray
    ) -> FloatArray:
        """The score without noise or rounding (0 … 9, real) of each path in ``(N, m, 3)``.

        :meth:`cost` for many paths of the same length at once, through the same grading as
        :meth:`score`: what an oracle planner may plan with (the bound of a study, simulation
        only; the learner never sees it).
        """
        paths = np.asarray(hand_paths, dtype=float)
        if paths.ndim != 3 or paths.shape[2] != 3 or paths.shape[1] < 2:
            raise ValueError(f"hand paths of shape {paths.shape}: expected (N, m >= 2, 3)")
        goal = np.asarray(target, dtype=float)
        if self.model.kind == "comfort-field":
            return self._grade(self._comfort_costs(posture, paths, goal))
        preferred = sample_polyline(self.preferred_path(posture, REST_HAND, goal), paths.shape[1])
        stray = np.linalg.norm(paths - preferred[None], axis=2).mean(axis=1)
        reach = np.linalg.norm(paths[:, -1] - goal[None], axis=1)
        c = stray + self.model.reach_weight * reach
        ideal: FloatArray = 9.0 * c / (c + self.model.half_score_cost)
        return ideal

    def _comfort_costs(self, posture: Posture, paths: FloatArray, target: FloatArray) -> FloatArray:
        """comfort-field: per path (N, m, 3), the mean distance of its positions to the
        preferred polyline, plus the weighted reach error and length beyond the polyline's."""
        goal = np.asarray(target, dtype=float)
        corners = self.preferred_path(posture, REST_HAND, goal)
        field = polyline_distance(paths, corners).mean(axis=1)
        reach = np.linalg.norm(paths[:, -1] - goal[None], axis=1)
        length = np.linalg.norm(np.diff(paths, axis=1), axis=2).sum(axis=1)
        preferred = float(np.linalg.norm(np.diff(corners, axis=0), axis=1).sum())
        extra = np.maximum(length - preferred, 0.0)
        m = self.model
        c: FloatArray = field + m.reach_weight * reach + m.smoothness_weight * extra
        return c

    def _grade(self, c: FloatArray) -> FloatArray:
        """comfort-field: cost (m) to the noiseless score, 9 · min(1, c / worst_cost)."""
        ideal: FloatArray = 9.0 * np.minimum(1.0, np.asarray(c) / self.model.worst_cost)
        return ideal

    def score(self, posture: Posture, hand_path: FloatArray, target: FloatArray) -> int:
        """0 (excellent) .. 9: graded by :meth:`cost`, with noise."""
        c = self.cost(posture, hand_path, target)
        if self.model.kind == "comfort-field":
            ideal = float(self._grade(np.array([c]))[0])
        else:
            ideal = 9.0 * c / (c + self.model.half_score_cost)  # 0 at cost 0, 4.5 at the half
        noisy = ideal + self.rng.normal(0.0, self.model.noise)
        return int(np.clip(np.rint(noisy), 0, 9))
