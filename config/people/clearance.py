"""clearance: a person who wants the robot's hand kept away from their face and chest, and
brought up to their hand from below.

The person stands (or sits) facing the robot and holds their hand out in front of them; their
chest and face are a capsule behind and above the hand: its axis runs from ``chest_rise`` to
``face_rise`` above the target (standing; seated ``seated_face_rise``: a seated person holds the
hand nearer their face's height), ``body_dx`` beyond the target along x (away from the robot)
and ``body_dy`` beside it, with radius ``body_radius`` (the body itself). The hand coming within
``margin`` of that surface is felt as intrusive, more the closer it comes.

The cost (0 best; ``worst_cost`` and beyond score 9) adds, each with its weight:

- ``proximity``: the worst moment of the path, 0 outside the margin, 1 on the body's surface,
  more inside it (the path between its samples is looked at too, every ``STEP`` m);
- ``approach``: the direction of the path's last ``approach_length`` (m): (1 − u_z) / 2, 0 for
  straight up into the hand, 0.5 level, 1 straight down onto it;
- ``reach`` (m): the final distance from the hand;
- ``length`` (m): the path's length beyond the straight line from its start to the target.

Why this is not the FSVF's premise: the learner's fuzzy state-value function sums values of
hand positions, each on its own. Here one close pass spoils a path however good the rest (the
worst moment, not a sum), the direction the hand comes from is a property of the order of its
positions, not of any one of them, and the keep-out moves with the offered hand: the same
position is intrusive for one target and harmless for another a few centimetres away.
"""

import itertools
import runpy
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from hubotd.sim_backend.synthetic_person import polyline_distance

kit = SimpleNamespace(**runpy.run_path(str(Path(__file__).with_name("person_kit.py"))))

#: The path is looked at every this many metres between its samples (a plan's 6 positions are
#: up to 15 cm apart: the keep-out could be crossed between two of them unseen).
STEP = 0.01

SCHEMA = {
    "noise": kit.Num(0.6, 0.0, 3.0),
    "worst_cost": kit.Num(1.0, 0.05, 10.0),
    "proximity_weight": kit.Num(1.0, 0.0, 10.0),
    "approach_weight": kit.Num(0.6, 0.0, 10.0),
    "reach_weight": kit.Num(12.0, 0.0, 100.0),
    "length_weight": kit.Num(1.5, 0.0, 20.0),
    "body_dx": kit.Num(0.30, 0.1, 0.6),
    "body_dy": kit.Num(0.0, -0.4, 0.4),
    "chest_rise": kit.Num(0.05, -0.2, 0.4),
    "face_rise": kit.Num(0.35, 0.1, 0.7),
    "seated_face_rise": kit.Num(0.30, 0.1, 0.7),
    "body_radius": kit.Num(0.10, 0.03, 0.25),
    "margin": kit.Num(0.20, 0.02, 0.5),
    "approach_length": kit.Num(0.10, 0.02, 0.3),
}


def densified(points: np.ndarray, step: float) -> np.ndarray:
    """The polyline through ``points`` (k, 3) with a point at least every ``step`` m."""
    out = [points[:1]]
    for a, b in itertools.pairwise(points):
        n = max(1, int(np.ceil(float(np.linalg.norm(b - a)) / step)))
        out.append(a + (np.arange(1, n + 1) / n)[:, None] * (b - a))
    return np.vstack(out)


def final_direction(points: np.ndarray, length: float) -> np.ndarray:
    """The unit direction of the path's last ``length`` m (of the whole path when shorter);
    straight up when it did not move."""
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    if s[-1] < 1e-6:
        return np.array([0.0, 0.0, 1.0])
    at = max(0.0, float(s[-1]) - length)
    start = np.array([np.interp(at, s, points[:, k]) for k in range(3)])
    d = points[-1] - start
    return d / float(np.linalg.norm(d))


class ClearancePerson:
    """Scores a hand path by how near it comes to the person's face and chest (module doc)."""

    def __init__(self, seed: int, params: dict[str, Any]) -> None:
        self.p = kit.checked(params, SCHEMA, "clearance")
        if self.p["face_rise"] <= self.p["chest_rise"]:
            raise ValueError(
                f"clearance: param face_rise = {self.p['face_rise']!r}: expected "
                f"above chest_rise ({self.p['chest_rise']!r})"
            )
        if self.p["seated_face_rise"] <= self.p["chest_rise"]:
            raise ValueError(
                f"clearance: param seated_face_rise = {self.p['seated_face_rise']!r}: expected "
                f"above chest_rise ({self.p['chest_rise']!r})"
            )
        self.rng = np.random.default_rng(seed)

    def body(self, posture: str, target: np.ndarray) -> np.ndarray:
        """The keep-out capsule's axis, (2, 3): chest and face, for a hand offered at ``target``."""
        p = self.p
        face = p["face_rise"] if posture == "standing" else p["seated_face_rise"]
        base = np.asarray(target, dtype=float) + np.array([p["body_dx"], p["body_dy"], 0.0])
        up = np.array([0.0, 0.0, 1.0])
        return np.array([base + p["chest_rise"] * up, base + face * up])

    def parts(self, trial: dict[str, Any]) -> dict[str, float]:
        """Each term of the cost, unweighted (see the module)."""
        hand = np.asarray(trial["hand"], dtype=float).reshape(-1, 3)
        target = np.asarray(trial["target"], dtype=float).reshape(3)
        hand = kit.from_rest(hand)
        path = densified(hand, STEP)
        axis = self.body(trial["posture"], target)
        surface = polyline_distance(path, axis) - self.p["body_radius"]
        proximity = float(np.max(np.clip(1.0 - surface / self.p["margin"], 0.0, None)))
        up = float(final_direction(hand, self.p["approach_length"])[2])
        length = float(np.linalg.norm(np.diff(hand, axis=0), axis=1).sum())
        return {
            "proximity": proximity,
            "approach": (1.0 - up) / 2.0,
            "reach": float(np.linalg.norm(hand[-1] - target)),
            "length": max(0.0, length - float(np.linalg.norm(target - hand[0]))),
        }

    def cost_batch(self, posture: str, hands: np.ndarray, target: np.ndarray) -> np.ndarray:
        """:meth:`cost` of many planned paths (N, m, 3) at once, for the oracle: the same terms,
        each segment looked at every ``STEP`` or finer (the same number of points per segment
        for every path, so the closest pass can only come out a little closer)."""
        p = self.p
        goal = np.asarray(target, dtype=float).reshape(3)
        paths = np.asarray(hands, dtype=float)
        if paths.shape[1] < kit.SPARSE and np.all(
            np.linalg.norm(paths[:, 0] - kit.REST_HAND, axis=1) > 1e-3
        ):
            rest = np.broadcast_to(kit.REST_HAND, (len(paths), 1, 3))
            paths = np.concatenate([rest, paths], axis=1)
        seg = np.diff(paths, axis=1)  # (N, k-1, 3)
        seg_len = np.linalg.norm(seg, axis=2)
        n = max(1, int(np.ceil(float(seg_len.max(initial=0.0)) / STEP)))
        frac = np.arange(1, n + 1) / n
        dense = paths[:, :-1, None, :] + frac[None, None, :, None] * seg[:, :, None, :]
        dense = np.concatenate([paths[:, :1], dense.reshape(len(paths), -1, 3)], axis=1)
        axis = self.body(posture, goal)
        surface = polyline_distance(dense, axis) - p["body_radius"]
        proximity = np.clip(1.0 - surface / p["margin"], 0.0, None).max(axis=1)
        # The direction of the last approach_length m of each path (straight up if it stayed).
        cum = np.concatenate([np.zeros((len(paths), 1)), np.cumsum(seg_len, axis=1)], axis=1)
        total = cum[:, -1]
        at = np.maximum(0.0, total - p["approach_length"])
        rows = np.arange(len(paths))
        i = np.clip((cum <= at[:, None]).sum(axis=1) - 1, 0, paths.shape[1] - 2)
        span = np.maximum(cum[rows, i + 1] - cum[rows, i], 1e-12)
        w = np.clip((at - cum[rows, i]) / span, 0.0, 1.0)[:, None]
        start = paths[rows, i] + w * (paths[rows, i + 1] - paths[rows, i])
        d = paths[:, -1] - start
        norm = np.linalg.norm(d, axis=1)
        up = np.where(total < 1e-6, 1.0, d[:, 2] / np.maximum(norm, 1e-12))
        reach = np.linalg.norm(paths[:, -1] - goal, axis=1)
        extra = np.maximum(0.0, total - np.linalg.norm(goal - paths[:, 0], axis=1))
        c = (p["proximity_weight"] * proximity + p["approach_weight"] * (1.0 - up) / 2.0
             + p["reach_weight"] * reach + p["length_weight"] * extra)  # fmt: skip
        out: np.ndarray = 9.0 * np.minimum(1.0, c / p["worst_cost"])
        return out

    def cost(self, trial: dict[str, Any]) -> float:
        """The noiseless score, 0 … 9 (real): 9 · min(1, weighted terms / worst_cost)."""
        c = sum(self.p[f"{name}_weight"] * value for name, value in self.parts(trial).items())
        return 9.0 * min(1.0, c / self.p["worst_cost"])

    def score(self, trial: dict[str, Any]) -> int:
        return int(kit.noisy_score(self.cost(trial), self.p["noise"], self.rng))


def make_person(seed: int, params: dict[str, Any]) -> ClearancePerson:
    return ClearancePerson(seed, params)
