"""What the store's read methods return: frozen records of trials, human evaluations, best
trajectories and the gesture memory, and the statuses a trial can have."""

from __future__ import annotations

from dataclasses import dataclass

from hubotd.knowledge.params import FloatArray

TRIAL_STATUSES = ("running", "finished", "aborted")


@dataclass(frozen=True, slots=True)
class StoredTrajectory:
    """The best trajectory of one SOM unit: the lowest human score any trial of it reached."""

    unit: int
    trajectory: FloatArray
    score: int
    trial_id: int
    updated: str


@dataclass(frozen=True, slots=True)
class TrialRecord:
    id: int
    started: str
    finished: str | None
    target: FloatArray
    unit: int
    label: str | None
    status: str
    best_score: int | None
    evaluations: int
    #: Whose learned set the trial used and trained ([evaluation] per_rater); None: shared.
    rater: str | None = None


@dataclass(frozen=True, slots=True)
class EvaluationRecord:
    id: int
    trial_id: int
    h: int
    time: str
    score: int
    trajectory: FloatArray
    hand_path: FloatArray | None
    fsvf_unit: int | None
    #: What the learner was given: ``score`` itself, or a panel's mean or a pairwise model's
    #: estimate, of which ``score`` is the nearest integer.
    value: float = 0.0


@dataclass(frozen=True, slots=True)
class RatingRecord:
    """One rater's answer about candidate ``h`` of a trial: a ``score`` 0–9, or a ``choice``
    ('a', 'same', 'b') between candidate ``versus`` (A) and this one (B); ``seconds`` from the
    end of the display to the answer, when known."""

    id: int
    trial_id: int
    h: int
    rater: str
    time: str
    score: int | None
    choice: str | None
    versus: int | None
    seconds: float | None


@dataclass(frozen=True, slots=True)
class StoredGestureTrajectory:
    """The trajectory kept for one gesture SOM unit: the imitation error it achieved and the
    gesture (:attr:`GestureRecord.id`) it was displayed for."""

    trajectory: FloatArray
    error: float
    gesture_id: int


@dataclass(frozen=True, slots=True)
class GestureMemory:
    """What the imitation learning needs to continue: the SNN, the gesture SOM, the trajectories.

    ``snn_weights`` (N, N) are the Hebbian weights w_j,i; ``som_reference`` (units, D) the gesture
    SOM's reference vectors, its units in C order over ``som_grid``; ``som_updates`` its
    learning-rate clock; ``trajectories`` maps a unit to its stored trajectory (units without one
    are absent).
    """

    snn_weights: FloatArray
    som_reference: FloatArray
    som_grid: tuple[int, ...]
    som_updates: int
    trajectories: dict[int, StoredGestureTrajectory]


@dataclass(frozen=True, slots=True)
class GestureRecord:
    """One learned gesture: the hand path G(t) (T, 2) image px, the SOM unit it chose, the
    trajectory displayed (m, n) rad, the robot's hand path (m, 3) m and the imitation error."""

    id: int
    time: str
    label: str | None
    unit: int
    path: FloatArray
    trajectory: FloatArray
    hand_path: FloatArray
    error: float
