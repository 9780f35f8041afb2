"""The self-organizing map that clusters hand targets into units (seed 2005 §2.3, eq. 3–5).

Each output unit sits at a node of a 3-D grid (3 × 4 × 3 = 36 units, Table 2) and owns a
reference vector in the hand-target space (metres, robot base frame). A target selects the unit
whose reference vector is nearest (eq. 3–4); that unit's fuzzy state-value function and stored
best trajectory are used for the trial, and afterwards the map learns the target (eq. 5).

Eq. 5 is printed with the norm ``‖q − c_i‖``; as docs/design.md §10 says, the update is the
usual Kohonen step on the vector difference::

    c_i ← c_i + ξ(t) · h_ki(t) · (q − c_i),   h_ki = exp(−‖g_k − g_i‖² / (2 σ(t)²))

with ``g_i`` the unit's integer coordinates on the grid. ``ξ`` and ``σ`` decay geometrically
from their start to their end value over ``decay_updates`` updates and then stay at the end
value, so the map keeps adapting for the robot's whole life.

Units are numbered 0…35 in C order over the grid (``np.ravel_multi_index``); the paper counts
from 1. The whole state is two arrays (:meth:`SelfOrganizingMap.to_arrays`) for the store.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from hubotd.knowledge.params import FloatArray, SOMParams

IntArray = NDArray[np.int64]

#: Grid adjacencies for the topographic error: 6 = units sharing a face (grid distance 1),
#: 26 = sharing a face, an edge or a corner (Chebyshev distance 1).
CONNECTIVITIES = (6, 26)


def geometric_schedule(start: float, end: float, t: int, span: int) -> float:
    """``start`` at t = 0, ``end`` at t = span, geometric in between, ``end`` after."""
    frac = min(max(t, 0), span) / span
    return float(start * (end / start) ** frac)


class ScheduleParams(Protocol):
    """What a grid map's parameters give its schedules."""

    @property
    def grid_shape(self) -> tuple[int, ...]: ...
    @property
    def learning_rate_start(self) -> float: ...
    @property
    def learning_rate_end(self) -> float: ...
    @property
    def neighbourhood_start(self) -> float: ...
    @property
    def neighbourhood_end(self) -> float: ...
    @property
    def decay_updates(self) -> int: ...


class GridMap:
    """What every Kohonen map here shares: units on an integer grid, reference vectors, the
    update count that drives the schedules, and the Gaussian neighbourhood on the grid.

    Subclasses check their reference vectors' shape, then call :meth:`_init_grid`.
    """

    params: ScheduleParams
    reference: FloatArray
    updates: int

    def _init_grid(self, params: ScheduleParams, reference: FloatArray, updates: int) -> None:
        self.params = params
        self.reference = reference
        self.updates = updates
        # (units, d) integer grid coordinates of each unit, C order.
        units = int(np.prod(params.grid_shape))
        self.grid: IntArray = np.stack(
            np.unravel_index(np.arange(units), params.grid_shape), axis=1
        ).astype(np.int64)
        diff = self.grid[:, None, :] - self.grid[None, :, :]
        self._grid_sq_dist: FloatArray = np.sum(diff * diff, axis=2).astype(np.float64)
        self._grid_cheb: IntArray = np.max(np.abs(diff), axis=2)

    # ------------------------------------------------------------------ state

    def to_arrays(self) -> dict[str, NDArray[np.generic]]:
        """The whole learned state: ``reference`` (units, inputs) and ``updates`` (a 0-d int)."""
        return {
            "reference": self.reference.copy(),
            "updates": np.array(self.updates, dtype=np.int64),
        }

    # ------------------------------------------------------------------ schedules

    def learning_rate(self, t: int | None = None) -> float:
        """ξ at update ``t`` (default: the next update)."""
        p = self.params
        t = self.updates if t is None else t
        return geometric_schedule(p.learning_rate_start, p.learning_rate_end, t, p.decay_updates)

    def neighbourhood_width(self, t: int | None = None) -> float:
        """σ of the Gaussian neighbourhood at update ``t``, in grid steps."""
        p = self.params
        t = self.updates if t is None else t
        return geometric_schedule(p.neighbourhood_start, p.neighbourhood_end, t, p.decay_updates)

    def neighbourhood(self, winner: int, width: float | None = None) -> FloatArray:
        """h_ki for every unit i around ``winner`` k on the grid (1 at the winner)."""
        sigma = self.neighbourhood_width() if width is None else width
        h: FloatArray = np.exp(-self._grid_sq_dist[winner] / (2.0 * sigma * sigma))
        return h


class SelfOrganizingMap(GridMap):
    """Kohonen map on a 3-D grid of units with 3-D reference vectors (targets in metres)."""

    def __init__(
        self,
        params: SOMParams,
        reference: FloatArray,
        updates: int = 0,
    ) -> None:
        reference = np.array(reference, dtype=np.float64)
        if reference.shape != (params.units, 3):
            raise ValueError(
                f"SOM reference vectors: shape {reference.shape}, expected ({params.units}, 3)"
            )
        if updates < 0:
            raise ValueError(f"SOM updates {updates}: must be >= 0")
        self._init_grid(params, reference, updates)
        self.params: SOMParams = params

    @classmethod
    def random(cls, params: SOMParams, rng: np.random.Generator) -> SelfOrganizingMap:
        """Reference vectors drawn uniformly in ``params.init_box`` (the paper's Fig. 7)."""
        lo, hi = params.init_box.lower_array, params.init_box.upper_array
        return cls(params, rng.uniform(lo, hi, size=(params.units, 3)))

    # ------------------------------------------------------------------ state

    @classmethod
    def from_arrays(
        cls, params: SOMParams, arrays: dict[str, NDArray[np.generic]]
    ) -> SelfOrganizingMap:
        return cls(
            params,
            np.asarray(arrays["reference"], dtype=np.float64),
            int(np.asarray(arrays["updates"]).item()),
        )

    # ------------------------------------------------------------------ eq. 3–5

    def distances(self, targets: FloatArray) -> FloatArray:
        """(N, units) Euclidean distances d_i of eq. 3 for targets (N, 3)."""
        q = np.atleast_2d(np.asarray(targets, dtype=np.float64))
        diff = q[:, None, :] - self.reference[None, :, :]
        d: FloatArray = np.sqrt(np.einsum("nuk,nuk->nu", diff, diff))
        return d

    def winners(self, targets: FloatArray) -> IntArray:
        """(N,) index of the nearest unit for each target (eq. 4)."""
        k: IntArray = np.argmin(self.distances(targets), axis=1).astype(np.int64)
        return k

    def winner(self, target: FloatArray) -> int:
        """The unit k selected by one target (3,) (eq. 4)."""
        return int(self.winners(np.asarray(target, dtype=np.float64).reshape(1, 3))[0])

    def update(self, target: FloatArray) -> int:
        """Learn one target (eq. 5 on the vector difference); returns the winner."""
        q = np.asarray(target, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(q)):  # one NaN or 1e300 would ruin every reference vector
            raise ValueError(f"SOM target {q.tolist()}: expected three finite numbers (m)")
        k = self.winner(q)
        step = self.learning_rate() * self.neighbourhood(k)
        self.reference += step[:, None] * (q[None, :] - self.reference)
        self.updates += 1
        return k

    def train(self, targets: FloatArray) -> IntArray:
        """Learn targets (N, 3) one after another, as trials present them; returns the winners."""
        q = np.atleast_2d(np.asarray(targets, dtype=np.float64))
        return np.array([self.update(row) for row in q], dtype=np.int64)

    # ------------------------------------------------------------------ quality

    def quantization_error(self, targets: FloatArray) -> float:
        """Mean distance (m) from each target to its winner's reference vector."""
        return float(np.mean(np.min(self.distances(targets), axis=1)))

    def topographic_error(self, targets: FloatArray, connectivity: int = 6) -> float:
        """Fraction of targets whose nearest and second-nearest units are not grid neighbours.

        ``connectivity`` 6 (default) counts only units sharing a face as neighbours. On a grid
        this small, 26-connectivity makes a third of all unit pairs neighbours (12.6 of the 35
        others on average, against 4.2), so even a badly folded map would score well.
        """
        if connectivity not in CONNECTIVITIES:
            raise ValueError(f"connectivity {connectivity}: expected one of {CONNECTIVITIES}")
        d = self.distances(targets)
        order = np.argsort(d, axis=1)
        first, second = order[:, 0], order[:, 1]
        if connectivity == 6:
            adjacent = self._grid_sq_dist[first, second] == 1.0
        else:
            adjacent = self._grid_cheb[first, second] == 1
        return float(np.mean(~adjacent))
