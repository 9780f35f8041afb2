"""The spiking network that turns a hand's image path into pulses (seed 2004 §2.2, eq. 3–8).

``N = 25`` spike-response neurons sit on a 5 × 5 grid spread evenly over the camera image
(Fig. 5). At every frame ``t`` the detected hand position ``G(t)`` (pixels) excites the neurons
near it through a radial basis function, and each neuron fires or not::

    h_i(t)     = tanh(h_i^syn(t) + h_i^ext(t) + h_i^ref(t))                       (3)
    h_i^syn(t) = γ_syn · h_i^syn(t−1) + Σ_{j≠i} w_ji · p_j(t−1)                     (4)
    h_i^ref(t) = γ_ref · h_i^ref(t−1) − R · p_i(t−1)                                (5)
    p_i(t)     = 1 if h_i(t) ≥ θ else 0                                             (6)
    h_i^ext(t) = exp(−‖c_i − G(t)‖² / σ²)                                           (7)

Eq. 6 is printed with ``h_i^ref(t) ≥ θ_i``; as docs/design.md §10 says, a neuron fires on its
internal potential ``h_i`` (the refractoriness is never positive, so the printed test could never
fire).
Eq. 7 divides by ``σ²``, not ``2σ²``: kept as printed. A frame with no hand detected has
``h^ext = 0`` everywhere, so the state only decays.

While learning, the weights follow the Hebbian rule of eq. 8 after each frame's pulses::

    w_ji ← tanh(γ_wgt · w_ji + ξ_wgt · p_i(t) · p_j(t−1))                           (8)

so a neuron that fires just after its neighbour strengthens the synapse from it, and (the
paper's words) "the adjacent neurons along the trajectory of the human hand position are easily
fired": the weights remember the order in which the places of a gesture were visited.

Neurons are numbered ``i = row · columns + column`` with row 0 at the top of the image (pixel
rows grow downwards, OpenCV's convention, ``hubotd.perception``), so ``pulses.reshape(rows,
columns)`` looks like the image. ``w[j, i]`` is the weight from ``j`` to ``i``; its diagonal is
zero (eq. 4 sums over ``j ≠ i``) and stays zero. Everything is deterministic: the initial
weights are a constant, there is no randomness anywhere.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hubotd.knowledge.params import FloatArray


@dataclass(frozen=True, slots=True)
class SNNParams:
    """The spiking network's parameters: §2.2/§3 where the paper gives them, chosen elsewhere.

    The reasoning for the chosen values, in frames of the camera (the network steps once per
    image) and pixels: with the defaults the neurons are 32 px apart horizontally and 24 px
    vertically, and a hand crossing the image in 1 s at 10–20 frames/s moves 4–10 px per frame.
    """

    grid: tuple[int, int] = (5, 5)  # §2.2: N = 25 neurons on a planar grid, (columns, rows)
    image_size: tuple[float, float] = (160.0, 120.0)  # §3: (X, Y) of the image, pixels
    # σ of eq. 7 (px). A neuron first fires (fresh, no synaptic input) when h_ext ≥ atanh θ ≈ 0.5,
    # i.e. within σ·√ln 2 ≈ 23 px of its centre. Every pixel of the image is at most 20 px from
    # a centre (half the diagonal of a 32 × 24 cell), so a hand anywhere fires some neuron and a
    # moving hand fires the neurons under its path one after another; a hand resting on a centre
    # fires only that neuron (the neighbours above and below, 24 px away, get exp(−0.73) ≈ 0.48,
    # those beside it, 32 px away, 0.27).
    sigma: float = 28.0
    # θ of eq. 6, one for all neurons. tanh(0.5) ≈ 0.46: the summed input must reach ~0.5, half
    # of what a hand on the centre gives, so the firing zone is about the neuron's own cell.
    threshold: float = 0.46
    # γ_syn of eq. 4: a pulse's synaptic effect halves every frame and is gone after ~3 frames,
    # about the time a moving hand takes to pass from one cell to the next.
    gamma_syn: float = 0.5
    # R of eq. 5: 1.0 is the most the external input can give, so a neuron that has just fired
    # cannot fire on the next frame even under the hand and with some synaptic help
    # (1 − R + h_syn < 0.5 for h_syn < 0.5) — the refractory period.
    refractory_drop: float = 1.0
    # γ_ref of eq. 5: with the hand held on a centre (h_ext = 1) the neuron fires again when
    # 1 − R·γ_ref^k ≥ 0.5, i.e. every third frame; farther from the centre it fires more rarely,
    # so the pulse count of a neuron grows with how long and how close the hand passed.
    gamma_ref: float = 0.6
    # γ_wgt of eq. 8 (per learning frame): a weight that is never reinforced halves in ~700
    # frames, some 25–45 gestures of 15–30 frames: the network forgets a gesture nobody shows
    # any more, but not between two showings of it.
    gamma_wgt: float = 0.999
    # ξ_wgt of eq. 8: the step a coincidence adds. Even if a pair coincided on every frame the
    # weight would stop at 0.38 (the fixed point of w = tanh(γ w + ξ), ≈ (3 ξ)^(1/3) for γ → 1),
    # below the 0.5 that fires a neuron: learned synapses make the next neuron on a known path
    # fire earlier and more easily, but one pulse alone never fires a neuron without a hand.
    # (Nothing bounds the sum of a neuron's incoming weights below 0.5; measured after 400
    # gestures of the twin's four kinds: largest weight 0.17, largest summed input 0.61, and
    # never a pulse without a hand. A wider σ with a shorter refractory period, e.g. σ = 34 px
    # and γ_ref = 0.5, does tip the whole grid into firing on its own.)
    xi_wgt: float = 0.02
    # Initial w_ji: the paper gives none. 0 — a network that has seen no gesture has no learned
    # order, and fires only where the hand is; random weights would make the first gestures'
    # pulses depend on a seed.
    initial_weight: float = 0.0
    # Where in the image a gesture happens depends on where the person stands and how well the
    # head tracking centred them (in the twin's experiment gestures landed 30 px apart), not on
    # the gesture: with the neurons fixed on the image (Fig. 5) the same stroke then fired other
    # neurons and the gesture SOM split each kind by position (ARI 0.71 over 40 gestures).
    # True shifts G(t) so that its bounding box is centred in the image before the network sees
    # it (the shape, size and timing stay); the imitation (SSGA-2) uses the path as seen.
    centre_input: bool = True

    def __post_init__(self) -> None:
        if len(self.grid) != 2 or min(self.grid) < 1:
            raise ValueError(f"SNN grid {self.grid}: expected (columns, rows), each >= 1")
        if len(self.image_size) != 2 or not min(self.image_size) > 0.0:
            raise ValueError(f"SNN image_size {self.image_size}: expected (X, Y) > 0 pixels")
        if not (math.isfinite(self.sigma) and self.sigma > 0.0):
            raise ValueError(f"SNN sigma {self.sigma}: expected > 0 pixels")
        if not 0.0 < self.threshold < 1.0:
            raise ValueError(f"SNN threshold θ={self.threshold}: expected 0 < θ < 1 (tanh range)")
        for name in ("gamma_syn", "gamma_ref", "gamma_wgt"):
            value = getattr(self, name)
            if not 0.0 <= value < 1.0:
                raise ValueError(f"SNN {name} {value}: expected a discount rate 0 <= γ < 1")
        if not self.refractory_drop >= 0.0:
            raise ValueError(f"SNN refractory_drop R={self.refractory_drop}: expected >= 0")
        if not self.xi_wgt >= 0.0:
            raise ValueError(f"SNN xi_wgt {self.xi_wgt}: expected a learning rate >= 0")
        if not -1.0 < self.initial_weight < 1.0:
            raise ValueError(
                f"SNN initial_weight {self.initial_weight}: expected -1 < w < 1 (tanh range)"
            )

    @property
    def neurons(self) -> int:
        columns, rows = self.grid
        return columns * rows

    def centres(self) -> FloatArray:
        """(N, 2) neuron positions c_i (px): the centres of a columns × rows tiling of the image."""
        columns, rows = self.grid
        width, height = self.image_size
        row, column = np.divmod(np.arange(self.neurons), columns)
        return np.column_stack(
            [(column + 0.5) * width / columns, (row + 0.5) * height / rows]
        ).astype(np.float64)


class SpikingNetwork:
    """The 25 spike-response neurons of eq. 3–7 and their Hebbian weights (eq. 8)."""

    def __init__(self, params: SNNParams, weights: FloatArray | None = None) -> None:
        n = params.neurons
        if weights is None:
            w = np.full((n, n), params.initial_weight, dtype=np.float64)
        else:
            w = np.array(weights, dtype=np.float64)
            if w.shape != (n, n):
                raise ValueError(f"SNN weights: shape {w.shape}, expected ({n}, {n})")
            if not np.all(np.isfinite(w)) or np.any(np.abs(w) > 1.0):
                raise ValueError("SNN weights: expected finite values in [-1, 1] (tanh range)")
        np.fill_diagonal(w, 0.0)  # eq. 4 sums over j ≠ i: no self-synapse
        self.params = params
        self.weights: FloatArray = w
        self.centres: FloatArray = params.centres()
        self._inv_sigma_sq = 1.0 / (params.sigma * params.sigma)
        self.h_syn: FloatArray = np.zeros(n)
        self.h_ref: FloatArray = np.zeros(n)
        self.h_ext: FloatArray = np.zeros(n)
        self.potential: FloatArray = np.zeros(n)  # h_i(t) of eq. 3, for inspection
        self.pulses: FloatArray = np.zeros(n)  # p_i(t), the last frame's output
        self.reset()

    @property
    def neurons(self) -> int:
        return self.params.neurons

    def reset(self) -> None:
        """Clear the neurons' state (a new gesture starts from rest); the weights are kept."""
        for array in (self.h_syn, self.h_ref, self.h_ext, self.potential, self.pulses):
            array.fill(0.0)

    # ------------------------------------------------------------------ eq. 3–8

    def external_input(self, g: ArrayLike | None) -> FloatArray:
        """h^ext of eq. 7 for a hand at pixel ``g`` (2,), or zeros when no hand was detected."""
        if g is None:
            return np.zeros(self.neurons)
        pos = np.asarray(g, dtype=np.float64)
        if pos.shape != (2,):
            raise ValueError(f"hand position: shape {pos.shape}, expected (2,) pixels (u, v)")
        if not np.all(np.isfinite(pos)):
            raise ValueError(f"hand position {pos.tolist()}: expected finite pixels")
        diff = self.centres - pos[None, :]
        h: FloatArray = np.exp(-np.einsum("nk,nk->n", diff, diff) * self._inv_sigma_sq)
        return h

    def step(self, g: ArrayLike | None, learn: bool = False) -> FloatArray:
        """Advance one frame with the hand at pixel ``g`` (or ``None``); returns p(t) (N,).

        With ``learn`` the weights take the Hebbian step of eq. 8 on this frame's pulses and
        the previous frame's.
        """
        p = self.params
        h_ext = self.external_input(g)
        previous = self.pulses
        # Eq. 4: the diagonal of w is zero, so w.T @ p is the sum over j ≠ i of w_ji p_j(t−1).
        self.h_syn = p.gamma_syn * self.h_syn + self.weights.T @ previous
        # Eq. 5: the neurons that fired on the previous frame lose R.
        self.h_ref = p.gamma_ref * self.h_ref - p.refractory_drop * previous
        self.h_ext = h_ext
        self.potential = np.tanh(self.h_syn + h_ext + self.h_ref)  # eq. 3
        pulses = (self.potential >= p.threshold).astype(np.float64)  # eq. 6 (on h_i)
        if learn:
            # Eq. 8: coincidence[j, i] = p_j(t−1) · p_i(t); every weight also decays by γ_wgt.
            coincidence = np.outer(previous, pulses)
            self.weights = np.tanh(p.gamma_wgt * self.weights + p.xi_wgt * coincidence)
            np.fill_diagonal(self.weights, 0.0)  # no self-synapse (a neuron's own pulse)
        self.pulses = pulses
        return pulses.copy()

    def run(self, path: ArrayLike, learn: bool = False) -> FloatArray:
        """Pulses (T, N) for a hand path (T, 2) in pixels, continuing from the current state.

        Rows with a NaN are frames in which no hand was detected (``step(None)``). Call
        :meth:`reset` first to start a gesture from rest.
        """
        g = np.asarray(path, dtype=np.float64)
        if g.ndim != 2 or g.shape[1] != 2:
            raise ValueError(f"hand path: shape {g.shape}, expected (T, 2) pixels (u, v)")
        if np.any(np.isinf(g)):
            raise ValueError("hand path: infinite pixel coordinates")
        out = np.zeros((g.shape[0], self.neurons))
        for t, row in enumerate(g):
            out[t] = self.step(None if np.isnan(row).any() else row, learn=learn)
        return out

    # ------------------------------------------------------------------ state

    def to_arrays(self) -> dict[str, NDArray[np.generic]]:
        """What the robot keeps: the learned ``weights`` (N, N). The neurons' state is transient
        (every gesture starts from rest)."""
        return {"weights": self.weights.copy()}

    @classmethod
    def from_arrays(
        cls, params: SNNParams, arrays: dict[str, NDArray[np.generic]]
    ) -> SpikingNetwork:
        return cls(params, np.asarray(arrays["weights"], dtype=np.float64))
