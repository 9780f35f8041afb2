"""velocity-profile: a person who judges how the robot's hand moves in time, not where it goes.

They like one smooth, bell-shaped stroke of the hand, the speed profile of a human reach
(minimum jerk, Flash & Hogan 1985), ending in a slow arrival at their hand; they hate the hand
stopping in mid-path and starting again, speed that goes up and down, an arrival at speed,
overshooting their hand and a hand that misses.

The cost (0 best; ``worst_cost`` and beyond score 9) adds, each with its weight:

- ``profile``: the RMS difference between the measured speed profile and the minimum-jerk one,
  both normalised by the movement's duration and length (mean speed 1, so the bell peaks at
  1.875), over ``BINS`` equal slices of the movement's time (between the ``EDGE`` crossings);
- ``stops``: each mid-path dip of the speed (below its one-peaked envelope by more than
  ``stop_depth`` of the peak) counts its depth (1 for a dead stop) times the minimum-jerk speed
  at that moment relative to its peak: a stop where the hand should be fastest counts 1, one
  near the ends almost nothing;
- ``jerk``: how much more the normalised speed goes up and down than the bell's single rise and
  fall (total variation, relative to the bell's, minus 1): each extra surge and dip;
- ``arrival``: the mean normalised speed over the last ``arrival_window`` of the movement's
  judged time, above the bell's there;
- ``overshoot`` (m): past the hand along the approach, or farther away again after being near;
- ``reach`` (m): the final distance from the hand.

Why this is not the FSVF's premise: the learner's fuzzy state-value function is a sum of values
of hand *positions*; this person gives the same geometric path different scores for different
timings (and the same timing along different paths nearly the same score). What the planner
controls is the spacing of its m configurations: hubotd's executor (service/trajectory.py)
moves rest-to-rest, synchronised, through each configuration, so every distinct waypoint is a
stop of the display, and a short segment is a slow, short one. Configurations spaced along a
bell are a bell of strokes; evenly spaced ones are m equal strokes; all at the target, one
stroke. A plan's few positions (fewer than ``kit.SPARSE``: an oracle's, at nominal times) are
judged as the executor would show them (:func:`as_displayed`: a rest-to-rest stroke each,
lasting ∝ √length), so that the oracle ranks plans as their displays are ranked (its strokes
are timed in hand space, not by the joints' limits: within ~1.5 points of the display).
"""

import itertools
import runpy
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

kit = SimpleNamespace(**runpy.run_path(str(Path(__file__).with_name("person_kit.py"))))

#: Slices of the movement's normalised time the profile is compared on: fine enough to show
#: each of the 5 stops of a 6-waypoint display (~5 slices per stroke), coarse enough that an
#: encoder step of the hand (~0.8 mm at 50 Hz) moves a slice's speed by a few per cent only.
BINS = 32
#: The movement is judged from when the hand has covered this fraction of its way to when it
#: has covered all but this fraction, against the bell between the same fractions (its first
#: and last 8 % of the time): the rest before and after, a servo's creep onto the goal and an
#: encoder's jitter (a step is ~0.8 mm at the hand, this 3 mm of a 0.6 m way) are left out.
EDGE = 0.005
#: The hand's acceleration (m/s²) of an imagined stroke: it sets only the strokes' relative
#: durations (∝ √length, as the executor's acceleration-limited segments), never a score.
HAND_ACCEL = 1.0

SCHEMA = {
    "noise": kit.Num(0.6, 0.0, 3.0),
    "worst_cost": kit.Num(4.3, 0.1, 50.0),
    "profile_weight": kit.Num(1.0, 0.0, 10.0),
    "stops_weight": kit.Num(0.7, 0.0, 10.0),
    "jerk_weight": kit.Num(0.3, 0.0, 10.0),
    "arrival_weight": kit.Num(1.0, 0.0, 10.0),
    "overshoot_weight": kit.Num(40.0, 0.0, 500.0),
    "reach_weight": kit.Num(50.0, 0.0, 500.0),
    "stop_depth": kit.Num(0.2, 0.01, 0.9),
    "arrival_window": kit.Num(0.15, 0.05, 0.5),
    "near_radius": kit.Num(0.10, 0.01, 0.5),
}


def min_jerk(tau: np.ndarray) -> np.ndarray:
    """The minimum-jerk fraction of the way covered at normalised time ``tau`` (Flash & Hogan
    1985): 10τ³ − 15τ⁴ + 6τ⁵."""
    tau = np.clip(tau, 0.0, 1.0)
    out: np.ndarray = tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)
    return out


def overshoot(hand: np.ndarray, target: np.ndarray, near: float) -> float:
    """How far (m) the hand went past ``target``: along the approach (the direction from the
    first sample within ``near`` of it to it), or back out after being nearer."""
    d = np.linalg.norm(hand - target, axis=1)
    closest = np.minimum.accumulate(d)
    inside = closest < near
    if not inside.any():
        return 0.0
    retreat = float(np.max((d - closest)[inside]))
    first = int(np.argmax(inside))
    approach = target - hand[first - 1 if first > 0 else 0]
    n = float(np.linalg.norm(approach))
    past = float(np.max((hand[first:] - target) @ (approach / n))) if n > 1e-9 else 0.0
    return max(retreat, past, 0.0)


def _crossing(t: np.ndarray, s: np.ndarray, level: float) -> float:
    """The time at which the non-decreasing ``s`` first reaches ``level`` (linear between
    samples)."""
    i = max(1, int(np.searchsorted(s, level)))
    if i >= len(s):
        return float(t[-1])
    ds = s[i] - s[i - 1]
    return float(t[i - 1] + (t[i] - t[i - 1]) * ((level - s[i - 1]) / ds if ds > 0 else 1.0))


def as_displayed(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """How hubotd shows a planned path of a few positions (its executor moves rest-to-rest
    through each): a stroke per pair of successive positions (the first from the rest), each a
    triangular speed profile lasting 2·√(length / HAND_ACCEL), sampled at 50 Hz; a repeated
    position takes no time. Returns (t, hand)."""
    pts = kit.from_rest(points)
    ts, hands, now = [np.zeros(1)], [pts[:1]], 0.0
    for a, b in itertools.pairwise(pts):
        d = float(np.linalg.norm(b - a))
        if d < 1e-9:
            continue
        duration = 2.0 * np.sqrt(d / HAND_ACCEL)
        n = max(2, int(np.ceil(duration * 50.0)))
        u = np.arange(1, n + 1) / n
        s = np.where(u <= 0.5, 2.0 * u**2, 1.0 - 2.0 * (1.0 - u) ** 2)
        ts.append(now + u * duration)
        hands.append(a + s[:, None] * (b - a))
        now += duration
    return np.concatenate(ts), np.vstack(hands)


class VelocityProfilePerson:
    """Scores a hand path by its speed profile against the minimum-jerk bell (module doc)."""

    def __init__(self, seed: int, params: dict[str, Any]) -> None:
        self.p = kit.checked(params, SCHEMA, "velocity-profile")
        self.rng = np.random.default_rng(seed)
        fine = np.linspace(0.0, 1.0, 100_001)
        #: The bell's times at which it has covered EDGE and 1 − EDGE of its way.
        self._edges = tuple(np.interp([EDGE, 1.0 - EDGE], min_jerk(fine), fine))
        self._grid = grid = np.linspace(*self._edges, BINS + 1)
        self._bell = np.diff(min_jerk(grid)) / np.diff(grid)  # its mean speed per slice
        centre = (grid[1:] + grid[:-1]) / 2
        #: The bell's speed relative to its peak at each slice: how much a stop there matters.
        self._weight = 16.0 * centre**2 * (1.0 - centre) ** 2
        self._bell_tv = float(np.abs(np.diff(self._bell)).sum())
        #: The slices judged as the arrival (the last ``arrival_window`` of the judged time,
        #: whole slices), and the bell's mean speed over them (0.48 for 0.15).
        lo, hi = self._edges
        self._arrival = grid[1:] > hi - self.p["arrival_window"] * (hi - lo) + 1e-9
        self._bell_arrival = float(np.mean(self._bell[self._arrival]))

    def parts(self, trial: dict[str, Any]) -> dict[str, float] | None:
        """Each term of the cost, unweighted (see the module); None when the hand did not move
        (less than a centimetre), which is as bad as it gets."""
        t = np.asarray(trial["t"], dtype=float).reshape(-1)
        hand = np.asarray(trial["hand"], dtype=float).reshape(len(t), 3)
        target = np.asarray(trial["target"], dtype=float).reshape(3)
        if len(t) < kit.SPARSE:  # a plan: its times are nominal; judged as hubotd would show it
            t, hand = as_displayed(hand)
        reach = float(np.linalg.norm(hand[-1] - target))
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(hand, axis=0), axis=1))])
        length = float(s[-1])
        if length < 0.01:
            return None  # nothing was shown moving
        # When the hand had covered EDGE and 1 − EDGE of its way: mapped onto the bell's times.
        ta, tb = (_crossing(t, s, q * length) for q in (EDGE, 1.0 - EDGE))
        if tb <= ta:
            return None
        lo, hi = self._edges
        tau = lo + (t - ta) / (tb - ta) * (hi - lo)
        speed = np.diff(np.interp(self._grid, tau, s / length)) / np.diff(self._grid)
        return {
            "profile": float(np.sqrt(np.mean((speed - self._bell) ** 2))),
            "stops": self._stops(speed),
            "jerk": max(0.0, float(np.abs(np.diff(speed)).sum()) / self._bell_tv - 1.0),
            "arrival": max(0.0, float(np.mean(speed[self._arrival])) - self._bell_arrival),
            "overshoot": overshoot(hand, target, self.p["near_radius"]),
            "reach": reach,
        }

    def _stops(self, speed: np.ndarray) -> float:
        """Σ over the mid-path dips of the speed: the dip's depth (relative to the peak, 1 for
        a dead stop) times the bell's speed there relative to its peak (1 at mid-time), at the
        dip's worst slice.

        The speed dips where it lies under its unimodal envelope (the least profile above it
        that rises to one peak and falls: the motion without its stops) by more than
        ``stop_depth`` of the peak; a smaller dip is not seen as one (nor is the encoders'
        noise)."""
        rise = np.maximum.accumulate(speed)
        fall = np.maximum.accumulate(speed[::-1])[::-1]
        depth = (np.minimum(rise, fall) - speed) / float(speed.max())
        total, run = 0.0, 0.0
        for d, w in zip(depth, self._weight, strict=True):
            if d > self.p["stop_depth"]:
                run = max(run, float(d * w))
            else:
                total, run = total + run, 0.0
        return total + run

    def cost(self, trial: dict[str, Any]) -> float:
        """The noiseless score, 0 … 9 (real): 9 · min(1, weighted terms / worst_cost)."""
        parts = self.parts(trial)
        if parts is None:
            return 9.0
        c = sum(self.p[f"{name}_weight"] * value for name, value in parts.items())
        return 9.0 * min(1.0, c / self.p["worst_cost"])

    def score(self, trial: dict[str, Any]) -> int:
        return int(kit.noisy_score(self.cost(trial), self.p["noise"], self.rng))


def make_person(seed: int, params: dict[str, Any]) -> VelocityProfilePerson:
    return VelocityProfilePerson(seed, params)
