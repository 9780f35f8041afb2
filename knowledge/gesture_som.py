"""The self-organizing map that recognises a gesture from the spiking network's pulses (seed 2004
§2.2, last paragraph; Fig. 6).

"The inputs to SOM is the sum of pulse outputs from neurons. The selected output unit is the
nearest pattern among the previously learned gestures." Each unit of a small 2-D grid owns a
reference vector in the space of pulse summaries; a gesture selects the unit nearest to its
summary, and that unit's stored trajectory seeds SSGA-2 (eq. 10) and is replaced by the new best.

**The input** (:func:`pulse_summary`). The paper's sum over the whole gesture is a map of where
the hand went, but not of the order: right-to-left and left-to-right sum alike, and so do a wave
and a single stroke over the same line. The summary here sums the pulses of each neuron in
``time_bins`` equal parts of the gesture (4 by default) and
concatenates them, so the input also tells where the hand was *when* — enough to tell a stroke
from its reverse and from a wave — while each bin is still the paper's "sum of pulse outputs".
``time_bins = 1`` is the paper's input exactly; on the tests' four kinds it merges the wave with
the stroke (adjusted Rand index 0.46–0.76 over 8 seeds, against 0.9–1.0 with 3 bins). The
vector is then scaled to unit length (L2): the pulse count grows with the gesture's duration (a
slow person gives more frames, so more pulses), which says nothing about which gesture it is;
unit vectors keep the pattern, and the distance between two of them, ``√(2 − 2 cos)`` in
[0, √2] for non-negative vectors, has a fixed scale on which one novelty threshold works for
every gesture.

**The map** is the usual Kohonen one (as ``knowledge/som.py``): the winner is the unit with the
nearest reference vector, and ``c_i ← c_i + ξ(t) · h_ki(t) · (x − c_i)`` with a Gaussian
neighbourhood on the grid; ξ and σ decay geometrically and then stay (life-time learning).

**Novelty** (:meth:`GestureMap.is_known`): a gesture whose summary is farther than a threshold
from its winner is one the map has not learned (the robot then learns it as new rather than
replaying the winner's behaviour).

:func:`adjusted_rand_index` and :func:`purity` score a clustering against true labels (the
experiment and the tests: sklearn is not a dependency).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hubotd.knowledge.params import FloatArray
from hubotd.knowledge.som import GridMap

IntArray = NDArray[np.int64]


def pulse_summary(pulses: ArrayLike, time_bins: int = 4) -> FloatArray:
    """The SOM input for pulses (T, N): per-neuron pulse sums over ``time_bins`` equal parts of
    the gesture, concatenated bin after bin (``time_bins · N``,), scaled to unit L2 length.

    Frame ``t`` of ``T`` falls in bin ``⌊t · B / T⌋``, so the bins differ by at most one frame.
    No pulse at all gives the zero vector (nothing to recognise; it is never "known").
    """
    p = np.asarray(pulses, dtype=np.float64)
    if p.ndim != 2 or p.shape[0] < 1:
        raise ValueError(f"pulses: shape {p.shape}, expected (T, N) with T >= 1")
    if time_bins < 1:
        raise ValueError(f"time_bins {time_bins}: must be >= 1")
    frames, neurons = p.shape
    which = (np.arange(frames) * time_bins) // frames
    summary = np.zeros((time_bins, neurons))
    np.add.at(summary, which, p)
    flat = summary.reshape(-1)
    norm = float(np.linalg.norm(flat))
    out: FloatArray = flat / norm if norm > 0.0 else flat
    return out


@dataclass(frozen=True, slots=True)
class GestureSOMParams:
    """The gesture map's parameters: the paper gives none of them, so each has its reason."""

    # 3 × 3 = 9 units: room for the paper's gestures (two kinds in §3, four in our twin) and as
    # many again, each unit linked to one stored trajectory. On a 2-D grid, 4 well-separated
    # kinds settle on units apart from each other (measured: on the four corners), and the
    # units between them stay midway, far from every learned kind, and win nothing. A 2-D grid,
    # like the hand-to-hand SOM's 3-D one, rather than a 1-D ring: gestures have no natural
    # cyclic order.
    grid_shape: tuple[int, int] = (3, 3)
    neurons: int = 25  # inputs per time bin: the spiking network's N (§2.2)
    # See pulse_summary: the gesture cut into 4 equal parts. Measured on the twin experiment's 40
    # gestures (seed 1) over 12 SOM initialisations: ARI 1.0 every time with 4 bins, against a
    # mean of 0.97 with 3 (one initialisation put the circle and the wave on a shared unit, 0.71).
    time_bins: int = 4
    # ξ: 0.5 lets the first gestures pull units most of the way to them (the map starts from
    # random vectors and a robot sees few gestures); 0.05 at the end averages ~20 showings.
    learning_rate_start: float = 0.5
    learning_rate_end: float = 0.05
    # σ in grid steps: 1.5 moves the whole 3 × 3 map together at the start (neighbours get
    # exp(−1/4.5) ≈ 0.8 of the winner's step, the far corner 0.4), so it unfolds over the data;
    # 0.5 at the end leaves an edge neighbour exp(−2) ≈ 0.14 and a diagonal one 0.02: a unit
    # between the units of two learned kinds is pulled by both and stays midway, winning
    # neither. Measured (8–10 seeds, the tests' data): ARI 0.9–1.0 against 0.83–1.0 with σ → 0.3,
    # which leaves the extra units free to split a kind between them.
    neighbourhood_start: float = 1.5
    neighbourhood_end: float = 0.5
    # One update per gesture shown; 100 showings is a session of imitation games (the tests'
    # training passes 200 updates, half of them at the final values).
    decay_updates: int = 100
    # Distance (between unit-length summaries) beyond which a gesture is new: 0.75 is a cosine
    # of 0.72 to the winner. Measured with the default spiking network on the twin's four
    # gesture kinds (sizes 0.25–0.4 m, speeds ×0.7–1.3, 1–3 px noise, 15 frames/s; 10 seeds,
    # the map trained on three kinds, each kind held out in turn): the learned showings lie at
    # most 0.73 from their winner, the held-out kind at least 0.76 (a wave against a map that
    # knows the stroke along the same line) and otherwise at least 0.81. The threshold sits in
    # the middle of that thin margin; only wave against stroke comes near it.
    novelty_threshold: float = 0.75

    def __post_init__(self) -> None:
        if len(self.grid_shape) != 2 or min(self.grid_shape) < 1:
            raise ValueError(f"gesture SOM grid_shape {self.grid_shape}: expected two sides >= 1")
        if self.neurons < 1 or self.time_bins < 1:
            raise ValueError("gesture SOM: neurons and time_bins must be >= 1")
        if not 0.0 < self.learning_rate_end <= self.learning_rate_start <= 1.0:
            raise ValueError(
                "gesture SOM learning rate: expected 0 < end <= start <= 1, got "
                f"start={self.learning_rate_start}, end={self.learning_rate_end}"
            )
        if not 0.0 < self.neighbourhood_end <= self.neighbourhood_start:
            raise ValueError(
                "gesture SOM neighbourhood width: expected 0 < end <= start, got "
                f"start={self.neighbourhood_start}, end={self.neighbourhood_end}"
            )
        if self.decay_updates < 1:
            raise ValueError(f"gesture SOM decay_updates {self.decay_updates}: must be >= 1")
        if not self.novelty_threshold > 0.0:
            raise ValueError(f"gesture SOM novelty_threshold {self.novelty_threshold}: must be > 0")

    @property
    def units(self) -> int:
        rows, columns = self.grid_shape
        return rows * columns

    @property
    def inputs(self) -> int:
        """Length of a pulse summary: ``time_bins · neurons``."""
        return self.time_bins * self.neurons


class GestureMap(GridMap):
    """Kohonen map on a 2-D grid of units over unit-length pulse summaries."""

    def __init__(self, params: GestureSOMParams, reference: FloatArray, updates: int = 0) -> None:
        ref = np.array(reference, dtype=np.float64)
        if ref.shape != (params.units, params.inputs):
            raise ValueError(
                f"gesture SOM reference vectors: shape {ref.shape}, "
                f"expected ({params.units}, {params.inputs})"
            )
        if not np.all(np.isfinite(ref)):
            raise ValueError("gesture SOM reference vectors: expected finite values")
        if updates < 0:
            raise ValueError(f"gesture SOM updates {updates}: must be >= 0")
        self._init_grid(params, ref, updates)
        self.params: GestureSOMParams = params

    @classmethod
    def random(cls, params: GestureSOMParams, rng: np.random.Generator) -> GestureMap:
        """Reference vectors drawn uniformly in [0, 1) and scaled to unit length: points of the
        space pulse summaries live in (non-negative, unit length), none nearer any gesture."""
        ref = rng.uniform(0.0, 1.0, size=(params.units, params.inputs))
        return cls(params, ref / np.linalg.norm(ref, axis=1, keepdims=True))

    # ------------------------------------------------------------------ state

    @classmethod
    def from_arrays(
        cls, params: GestureSOMParams, arrays: dict[str, NDArray[np.generic]]
    ) -> GestureMap:
        return cls(
            params,
            np.asarray(arrays["reference"], dtype=np.float64),
            int(np.asarray(arrays["updates"]).item()),
        )

    # ------------------------------------------------------------------ selection

    def _inputs(self, x: ArrayLike) -> FloatArray:
        q = np.atleast_2d(np.asarray(x, dtype=np.float64))
        if q.ndim != 2 or q.shape[1] != self.params.inputs:
            raise ValueError(
                f"gesture SOM input: shape {np.shape(x)}, expected ({self.params.inputs},) "
                f"or (N, {self.params.inputs}) pulse summaries"
            )
        return q

    def distances(self, x: ArrayLike) -> FloatArray:
        """(N, units) Euclidean distances from summaries (N, inputs) to every reference vector."""
        q = self._inputs(x)
        diff = q[:, None, :] - self.reference[None, :, :]
        d: FloatArray = np.sqrt(np.einsum("nuk,nuk->nu", diff, diff))
        return d

    def winners(self, x: ArrayLike) -> IntArray:
        """(N,) the nearest unit of each summary (N, inputs)."""
        k: IntArray = np.argmin(self.distances(x), axis=1).astype(np.int64)
        return k

    def winner(self, x: ArrayLike) -> int:
        """The unit selected by one summary (inputs,): the nearest learned gesture."""
        return int(self.winners(self._one(x)[None, :])[0])

    def distance(self, x: ArrayLike) -> float:
        """Distance from one summary (inputs,) to its winner's reference vector."""
        return float(np.min(self.distances(self._one(x)[None, :])))

    def is_known(self, x: ArrayLike) -> bool:
        """Whether one summary is near enough to its winner to be a gesture the map learned.

        The zero summary (no pulse: no hand seen) is never known.
        """
        q = self._one(x)
        if not np.any(q):
            return False
        return self.distance(q) <= self.params.novelty_threshold

    def _one(self, x: ArrayLike) -> FloatArray:
        q = np.asarray(x, dtype=np.float64)
        if q.shape != (self.params.inputs,):
            raise ValueError(
                f"gesture SOM input: shape {q.shape}, expected ({self.params.inputs},)"
            )
        return q

    # ------------------------------------------------------------------ learning

    def update(self, x: ArrayLike) -> int:
        """Learn one summary (the Kohonen step); returns its winner."""
        q = self._one(x)
        k = self.winner(q)
        step = self.learning_rate() * self.neighbourhood(k)
        self.reference += step[:, None] * (q[None, :] - self.reference)
        self.updates += 1
        return k

    def train(self, x: ArrayLike) -> IntArray:
        """Learn summaries (N, inputs) one after another, as gestures come; returns the winners."""
        q = self._inputs(x)
        return np.array([self.update(row) for row in q], dtype=np.int64)

    def quantization_error(self, x: ArrayLike) -> float:
        """Mean distance from each summary to its winner's reference vector."""
        return float(np.mean(np.min(self.distances(x), axis=1)))


# ---------------------------------------------------------------------- clustering scores


def _contingency(labels_true: ArrayLike, labels_pred: ArrayLike) -> IntArray:
    a = np.asarray(labels_true).reshape(-1)
    b = np.asarray(labels_pred).reshape(-1)
    if a.shape != b.shape:
        raise ValueError(f"labels: {a.shape[0]} true against {b.shape[0]} predicted")
    _, ia = np.unique(a, return_inverse=True)
    _, ib = np.unique(b, return_inverse=True)
    table = np.zeros((int(ia.max(initial=-1)) + 1, int(ib.max(initial=-1)) + 1), dtype=np.int64)
    np.add.at(table, (ia, ib), 1)
    return table


def _pairs(n: IntArray | np.int64) -> NDArray[np.float64]:
    m = np.asarray(n, dtype=np.float64)
    out: NDArray[np.float64] = m * (m - 1.0) / 2.0
    return out


def adjusted_rand_index(labels_true: ArrayLike, labels_pred: ArrayLike) -> float:
    """Hubert & Arabie's adjusted Rand index of two labelings (1 = the same partition, ~0 =
    chance; sklearn's ``adjusted_rand_score``). Labels may be any comparable values.

    When the expected index equals its maximum (both labelings one cluster, or both all
    singletons) the partitions are identical and the index is 1, as sklearn has it.
    """
    table = _contingency(labels_true, labels_pred)
    n = int(table.sum())
    if n == 0:
        raise ValueError("adjusted Rand index of no labels")
    index = float(_pairs(table).sum())
    rows = float(_pairs(table.sum(axis=1)).sum())
    cols = float(_pairs(table.sum(axis=0)).sum())
    total = float(_pairs(np.int64(n)))
    expected = rows * cols / total if total > 0.0 else 0.0
    maximum = 0.5 * (rows + cols)
    if maximum == expected:
        return 1.0
    return (index - expected) / (maximum - expected)


def purity(labels_true: ArrayLike, labels_pred: ArrayLike) -> float:
    """Fraction of samples whose predicted cluster's majority true label is their own."""
    table = _contingency(labels_true, labels_pred)
    n = int(table.sum())
    if n == 0:
        raise ValueError("purity of no labels")
    return float(table.max(axis=0).sum()) / n
