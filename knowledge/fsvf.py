"""The fuzzy state-value function: a human's score estimated over hand positions (seed 2005 §2.4).

Each axis of the hand's workspace carries seven Gaussian sets (eq. 6)::

    μ_{i,a}(x_i) = exp(−(x_i − a_{i,a})² / b_{i,a})

and the 7 × 7 × 7 = 343 singleton rules sit on the full grid of sets, rule j = (a, b, c) firing
with μ_j = μ_{x,a} · μ_{y,b} · μ_{z,c} (eq. 7). The output (eq. 8) is the weighted average

    v = Σ_j w_j μ_j / Σ_j μ_j,

and because the rules form a full grid both sums factorise per axis: with the three (N, 7)
membership matrices, ``Σ_j w_j μ_j`` is the contraction of the (7, 7, 7) weight tensor with
them, and ``Σ_j μ_j`` the product of the three row sums. :meth:`StateValueFunction.value` does
exactly that for a whole batch of points; :func:`value_rule_by_rule` is the literal eq. 6–8
over the 343 rules, kept as the test oracle.

v estimates S/10, where S ∈ [0, 9] is the human's score and 0 is excellent: a low v is a good
place for the hand. Eq. 9 moves the weights of the rules that fire towards the score,

    w_j ← w_j + η (S/10 − v) μ_j / Σ_i μ_i,

applied at the hand position of every intermediate configuration of the displayed trajectory,
one after the other (each step sees the value the previous one left).

Far outside the box every μ underflows to 0 and eq. 8 becomes 0/0. Inputs are not clipped to
the box (that would change v just outside it); instead, when a per-axis membership sum would
underflow, that axis's exponents are shifted by their maximum before ``exp``. The common factor
cancels in eq. 8 and eq. 9, so the result is exactly the paper's wherever that is computable,
and elsewhere its limit: the value of the nearest sets.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from hubotd.knowledge.params import FloatArray, FSVFParams


class StateValueFunction:
    """The fuzzy state-value function of one SOM unit: 343 rules over the hand's workspace."""

    def __init__(
        self,
        params: FSVFParams,
        centres: FloatArray | None = None,
        widths: FloatArray | None = None,
        weights: FloatArray | None = None,
    ) -> None:
        k = params.sets_per_axis
        self.params = params
        lo = params.workspace.lower_array
        hi = params.workspace.upper_array
        if centres is None:
            # Evenly spaced over the box, the outer sets on its faces.
            centres = lo[:, None] + (hi - lo)[:, None] * np.linspace(0.0, 1.0, k)[None, :]
        if widths is None:
            spacing = (hi - lo) / (k - 1)
            widths = np.repeat((params.width_factor * spacing * spacing)[:, None], k, axis=1)
        if weights is None:
            weights = np.full((k, k, k), params.initial_value)
        self.centres: FloatArray = np.array(centres, dtype=np.float64)
        self.widths: FloatArray = np.array(widths, dtype=np.float64)
        self.weights: FloatArray = np.array(weights, dtype=np.float64)
        if self.centres.shape != (3, k) or self.widths.shape != (3, k):
            raise ValueError(
                f"FSVF centres {self.centres.shape} and widths {self.widths.shape}: "
                f"expected (3, {k}) each"
            )
        if self.weights.shape != (k, k, k):
            raise ValueError(f"FSVF weights {self.weights.shape}: expected ({k}, {k}, {k})")
        if not np.all(self.widths > 0.0):
            raise ValueError("FSVF widths b must all be > 0")
        # The partition is fixed (only the weights learn): freeze it so the cache below holds.
        self.centres.flags.writeable = False
        self.widths.flags.writeable = False
        self._neg_inv_widths: FloatArray = -1.0 / self.widths[:, :, None]

    # ------------------------------------------------------------------ state

    def to_arrays(self) -> dict[str, NDArray[np.generic]]:
        """The whole state: ``centres`` (3, 7), ``widths`` (3, 7), ``weights`` (7, 7, 7)."""
        return {
            "centres": self.centres.copy(),
            "widths": self.widths.copy(),
            "weights": self.weights.copy(),
        }

    @classmethod
    def from_arrays(
        cls, params: FSVFParams, arrays: dict[str, NDArray[np.generic]]
    ) -> StateValueFunction:
        return cls(
            params,
            np.asarray(arrays["centres"], dtype=np.float64),
            np.asarray(arrays["widths"], dtype=np.float64),
            np.asarray(arrays["weights"], dtype=np.float64),
        )

    # ------------------------------------------------------------------ eq. 6–8

    def memberships(self, points: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Per-axis memberships of points (N, 3): ``m`` (3, 7, N) and their sums ``s`` (3, N).

        Points run along the last axis so that every reduction over the 7 sets is an
        elementwise operation on long rows. Σ_j μ_j of eq. 8 is ``s[0] · s[1] · s[2]``. When a
        point lies so far out that a row sum could underflow, the whole batch is recomputed with
        each row's exponents shifted by their maximum (a factor that cancels in eq. 8 and 9).
        """
        x = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        d = np.ascontiguousarray(x.T)[:, None, :] - self.centres[:, :, None]
        d *= d
        d *= self._neg_inv_widths
        m = np.exp(d)
        s = np.sum(m, axis=1)
        if x.shape[0] and float(np.min(s)) < _SUM_FLOOR:
            d -= np.max(d, axis=1, keepdims=True)
            m = np.exp(d)
            s = np.sum(m, axis=1)
        return m, s

    def value(self, points: FloatArray) -> FloatArray:
        """v of eq. 8 at points (..., 3): one value per point, shape (...)."""
        pts = np.asarray(points, dtype=np.float64)
        if pts.ndim == 0 or pts.shape[-1] != 3:
            raise ValueError(f"FSVF points: shape {pts.shape}, expected (..., 3) for x, y, z")
        x = pts.reshape(-1, 3)
        if x.shape[0] <= _BLOCK:
            v = self._value_block(x)
        else:
            v = np.concatenate(
                [self._value_block(x[i : i + _BLOCK]) for i in range(0, x.shape[0], _BLOCK)]
            )
        return v.reshape(pts.shape[:-1])

    def _value_block(self, x: FloatArray) -> FloatArray:
        m, s = self.memberships(x)
        k = self.params.sets_per_axis
        # Σ_j w_j μ_j as a separable contraction: x first with one matrix product over the
        # (7, 49) weights, then y, then z — never the (N, 343) firing matrix.
        t = (self.weights.reshape(k, k * k).T @ m[0]).reshape(k, k, -1)
        t = np.einsum("bcn,bn->cn", t, m[1])
        num = np.einsum("cn,cn->n", t, m[2])
        v: FloatArray = num / (s[0] * s[1] * s[2])
        return v

    def firing(self, point: FloatArray) -> FloatArray:
        """(7, 7, 7) normalised firing strengths μ_j / Σ_i μ_i of every rule at one point."""
        m, s = self.memberships(np.asarray(point, dtype=np.float64).reshape(1, 3))
        u = m[:, :, 0] / s
        firing: FloatArray = np.einsum("a,b,c->abc", u[0], u[1], u[2])
        return firing

    # ------------------------------------------------------------------ eq. 9

    def learning_target(self, score: float, baseline: float | None = None) -> float:
        """What eq. 9 moves v towards for ``score``: S/10 (the paper), or, against a baseline
        (the unit's recent mean score), ``initial_value + (S − baseline)/10``: a score better
        than usual lowers v below the untried places' value, a worse one raises it above."""
        _check_score(score)
        if baseline is None:
            return score / 10.0
        if not 0.0 <= baseline <= 9.0:  # also refuses NaN
            raise ValueError(f"FSVF baseline {baseline}: expected a mean score 0 … 9")
        return self.params.initial_value + (score - baseline) / 10.0

    def update_point(self, point: FloatArray, score: float, baseline: float | None = None) -> float:
        """One eq. 9 step towards ``score`` (0–9) at one hand position; returns v before it."""
        goal = self.learning_target(score, baseline)
        p = np.asarray(point, dtype=np.float64)
        if not np.all(np.isfinite(p)):  # a NaN would spread to every rule's weight
            raise ValueError(f"FSVF update at {p.tolist()}: expected a finite hand position (m)")
        phi = self.firing(p)
        v = float(np.sum(phi * self.weights))
        self.weights += self.params.learning_rate * (goal - v) * phi
        return v

    def update(
        self, hand_positions: FloatArray, score: float, baseline: float | None = None
    ) -> None:
        """Eq. 9 at every intermediate configuration's hand position (m, 3), in order
        (against ``baseline`` when given: :meth:`learning_target`)."""
        self.learning_target(score, baseline)  # checked first, as the positions are
        points = np.asarray(hand_positions, dtype=np.float64).reshape(-1, 3)
        if not np.all(np.isfinite(points)):  # checked first: a path is learned whole or not at all
            raise ValueError("FSVF update along a hand path with a non-finite position (m)")
        for p in points:
            self.update_point(p, score, baseline)


#: A per-axis membership sum below this is recomputed shifted: the product of three sums then
#: stays >= 1e-300, a normal double, so eq. 8's denominator never underflows.
_SUM_FLOOR = 1e-100

#: Points per contraction block. A block's largest temporary is 49 × _BLOCK doubles (157 KB),
#: which the allocator reuses from call to call; a whole population's (470 KB for 1,200 points)
#: is mapped and page-faulted afresh each time. Measured on the development machine: 1,200
#: points ~0.30 ms in one block, ~0.16 ms in blocks of 400.
_BLOCK = 400


def _check_score(score: float) -> None:
    if not 0.0 <= score <= 9.0:  # also refuses NaN
        raise ValueError(f"human score {score}: expected 0 (excellent) … 9")


def value_rule_by_rule(fsvf: StateValueFunction, points: FloatArray) -> FloatArray:
    """Eq. 6–8 literally: every one of the 343 rules in turn (slow; the tests' oracle)."""
    x = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    k = fsvf.params.sets_per_axis
    num = np.zeros(x.shape[0])
    den = np.zeros(x.shape[0])
    for a in range(k):
        for b in range(k):
            for c in range(k):
                mu = np.ones(x.shape[0])
                for axis, s in enumerate((a, b, c)):
                    d = x[:, axis] - fsvf.centres[axis, s]
                    mu = mu * np.exp(-(d * d) / fsvf.widths[axis, s])
                num += fsvf.weights[a, b, c] * mu
                den += mu
    out: FloatArray = num / den
    return out
