"""The learning parameters of the hand-to-hand models (seed 2005, Table 2), typed and frozen.

Values the paper gives carry their table or equation; values it leaves out carry the reason they
were chosen (docs/learning.md explains them together). The daemon's config builds these objects;
the models never read a file.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

Vector3 = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class WorkspaceBox:
    """An axis-aligned box in the robot base frame (REP-103: x forward, y left, z up; metres)."""

    lower: Vector3
    upper: Vector3

    def __post_init__(self) -> None:
        for axis, lo, hi in zip("xyz", self.lower, self.upper, strict=True):
            if not hi > lo:
                raise ValueError(f"workspace box: {axis} upper {hi} must exceed lower {lo}")

    @property
    def lower_array(self) -> FloatArray:
        return np.array(self.lower, dtype=np.float64)

    @property
    def upper_array(self) -> FloatArray:
        return np.array(self.upper, dtype=np.float64)


#: Where the right hand can be: the shoulder is at (0, −0.19, 1.0) m in the URDF and the arm
#: reaches ~0.55 m, so the hand spans from slightly behind the body to a full reach in front,
#: from across the chest to out to the side, from hanging (z ≈ 0.45) to raised above the
#: shoulder. The FSVF's membership sets cover this box.
RIGHT_HAND_WORKSPACE = WorkspaceBox(lower=(-0.10, -0.65, 0.40), upper=(0.60, 0.25, 1.40))

#: Where the right hand reaches in front of the robot's body: the 5th–95th percentiles per axis
#: of the hand over joint configurations drawn within the URDF's limits, at least 0.15 m ahead
#: of the base (``planning.kinematics.front_reach_box``, rounded to the centimetre; a test
#: recomputes it). The SOM's reference vectors start spread over this box (the paper's "in front
#: of the robot's body", Fig. 7): from the robot's reach, not from where people offer hands,
#: which the learner must find out. (It was a box drawn around the synthetic persons' targets,
#: (0.20, −0.45, 0.60)–(0.60, 0.10, 1.30), which also reached 0.1 m beyond the arm.)
HANDOVER_TARGETS = WorkspaceBox(lower=(0.16, -0.59, 0.66), upper=(0.45, -0.02, 1.34))


@dataclass(frozen=True, slots=True)
class SOMParams:
    """The self-organizing map that clusters hand targets (seed 2005 §2.3, Table 2)."""

    grid_shape: tuple[int, int, int] = (3, 4, 3)  # Table 2: 36 output units on a 3-D grid
    learning_rate_start: float = 0.3  # Table 2: ξ from 0.3 …
    learning_rate_end: float = 0.02  # Table 2: … down to 0.02
    # One SOM update per trial; the paper's run is 300 trials (§3), so ξ and σ reach their
    # final values at the end of a run of the paper's length and stay there (life-time learning).
    decay_updates: int = 300
    # Neighbourhood width in grid steps. 1.5 → 0.5 (the first choice) contracted the map: after
    # 300 targets of the comfort-field person (5 seeds) the reference vectors spread 0.32 /
    # 0.49 / 0.69 of the targets' standard deviation in x / y / z, every unit pulled towards
    # the mean. 1.0 → 0.3 keeps 0.63 / 0.69 / 0.67 with the same 32-33 units in use and a lower
    # quantization error (3.7 against 4.0 cm); 0.7 → 0.3 left units outside the targets
    # (ratios up to 1.7, 26 units used). At 0.3 a direct neighbour gets exp(−1/0.18) ≈ 0.004 of
    # the winner's step: late in a run each unit specialises (docs/learning.md).
    neighbourhood_start: float = 1.0
    neighbourhood_end: float = 0.3
    init_box: WorkspaceBox = HANDOVER_TARGETS  # random initial reference vectors (Fig. 7)

    def __post_init__(self) -> None:
        if any(n < 1 for n in self.grid_shape):
            raise ValueError(f"SOM grid_shape {self.grid_shape}: every side must be >= 1")
        if not 0.0 < self.learning_rate_end <= self.learning_rate_start <= 1.0:
            raise ValueError(
                "SOM learning rate: expected 0 < end <= start <= 1, got "
                f"start={self.learning_rate_start}, end={self.learning_rate_end}"
            )
        if not 0.0 < self.neighbourhood_end <= self.neighbourhood_start:
            raise ValueError(
                "SOM neighbourhood width: expected 0 < end <= start, got "
                f"start={self.neighbourhood_start}, end={self.neighbourhood_end}"
            )
        if self.decay_updates < 1:
            raise ValueError(f"SOM decay_updates {self.decay_updates}: must be >= 1")

    @property
    def units(self) -> int:
        nx, ny, nz = self.grid_shape
        return nx * ny * nz


@dataclass(frozen=True, slots=True)
class FSVFParams:
    """The fuzzy state-value function of one SOM unit (seed 2005 §2.4, Table 2)."""

    sets_per_axis: int = 7  # Table 2 and §2.4: NB, NM, NS, ZO, PS, PM, PB on each axis
    learning_rate: float = 0.05  # Table 2: η of eq. 9
    workspace: WorkspaceBox = RIGHT_HAND_WORKSPACE  # the sets' centres span this box
    # Width b of eq. 6 as a fraction of the squared centre spacing Δ²: b = Δ² / (4 ln 2) makes
    # neighbouring sets cross at μ = 0.5, the usual fuzzy partition (smooth interpolation, and
    # the per-axis Σμ stays >= 1 everywhere inside the box).
    width_factor: float = 1.0 / (4.0 * float(np.log(2.0)))
    # What eq. 9 learns: "score" = S/10 (the paper); "baseline" = initial_value + (S − b)/10,
    # b the mean of the unit's last baseline_window scores. Trials showed an exposure bias in
    # the paper's target with a pessimistic start (0.9, the worst score): any score below 9 made
    # a place look better than the untried, so v recorded where the robot had been, not what
    # scored well (only 18 of 343 rules moved below 0.85, and the busiest units rated the
    # person's preferred paths worse than the robot's own). Against the baseline a usual score
    # teaches nothing, a better one lowers v, a worse one raises it; untried places stay at
    # initial_value, the middle of the scale, which only shifts every v alike.
    initial_value: float = 0.45
    target: str = "baseline"
    # 30 scores: about six trials of the unit (H = 5), long enough to average the person's
    # noise (σ ≈ 0.6), short enough to follow the scores as they fall over a run.
    baseline_window: int = 30

    def __post_init__(self) -> None:
        if self.target not in ("score", "baseline"):
            raise ValueError(f"FSVF target {self.target!r}: expected 'score' or 'baseline'")
        if self.baseline_window < 1:
            raise ValueError(f"FSVF baseline_window {self.baseline_window}: must be >= 1")
        if self.sets_per_axis < 2:
            raise ValueError(f"FSVF sets_per_axis {self.sets_per_axis}: must be >= 2")
        if not 0.0 < self.learning_rate < 1.0:
            raise ValueError(f"FSVF learning rate η={self.learning_rate}: expected 0 < η < 1")
        if not self.width_factor > 0.0:
            raise ValueError(f"FSVF width_factor {self.width_factor}: must be > 0")


#: How a rater answers about a candidate: a score 0–9, or a choice against the one before it.
EVALUATION_MODES = ("score", "pairwise")

#: The most raters one candidate may wait for: a family, a ward's shift, a lab's session.
MAX_PANEL = 16


@dataclass(frozen=True, slots=True)
class EvaluationParams:
    """Who scores a hand-to-hand candidate (``[evaluation]``; the paper has one person)."""

    # Raters each candidate waits for, up to the score timeout; the learner is given the mean
    # of the scores that came (one at least: none is a person who walked away, and the trial is
    # aborted as with one rater). 1 is the paper's single evaluator.
    panel: int = 1
    # "score": each candidate gets a score 0–9 (the paper). "pairwise": from the second
    # candidate of a trial on, the rater says whether it or the one before it was better (or
    # neither), and a Bradley–Terry fit of the trial's choices gives the learner its scores
    # (hubotd/knowledge/pairwise.py, docs/learning.md "Pairwise mode").
    mode: str = "score"
    # Score points per unit of Bradley–Terry log-strength: with pairwise_alpha 0.1 one decisive
    # choice between two candidates puts them 2.0 points apart (θ = ±0.896), about a person's
    # step between two candidates they tell apart.
    pairwise_scale: float = 1.116
    # choix's ridge on the strengths: a chain of wins has no finite maximum without one; 0.1
    # keeps a trial's five candidates within about ±1.2 points of the middle after 4 choices.
    pairwise_alpha: float = 0.1
    # One SOM, FSVF and best trajectory set per rater instead of one for everyone: a trial
    # named for a rater (cmd/handover's "rater") uses and trains that rater's set, which starts
    # from the shared set (the one trials named for nobody train), and only that rater scores
    # it. A robot then learns each person it meets; the paper has one person, so one set.
    per_rater: bool = False

    def __post_init__(self) -> None:
        if isinstance(self.panel, bool) or not 1 <= self.panel <= MAX_PANEL:
            raise ValueError(f"panel {self.panel!r}: expected 1 … {MAX_PANEL} raters")
        if self.per_rater and self.panel > 1:
            raise ValueError(
                f"per_rater with panel {self.panel}: a trial learns one rater's preferences, so "
                "one rater scores it (panel = 1)"
            )
        if self.mode not in EVALUATION_MODES:
            raise ValueError(f"mode {self.mode!r}: expected 'score' or 'pairwise'")
        for name in ("pairwise_scale", "pairwise_alpha"):
            value = getattr(self, name)
            if not 0.0 < value <= 100.0:
                raise ValueError(f"{name} {value}: expected 0 < value <= 100")


@dataclass(frozen=True, slots=True)
class TrialParams:
    """How the daemon runs hand-to-hand trials (the paper leaves these to the implementation)."""

    # What a finished trial stores for its unit: "latest" = this trial's best (the paper: "the
    # best trajectory is stored"); "better" = only when its score is strictly lower than the
    # stored one. Scores of different targets are not comparable and are noisy (a person is not
    # consistent), so "better" keeps a trajectory that once got a lucky score: in the 300-trial
    # experiment it halved the multi-FSVF advantage (docs/learning.md).
    stored_trajectory: str = "latest"
    # A unit never trained starts from the FSVF, recent scores and stored trajectory of the
    # trained unit whose SOM reference vector is nearest (measured: in 100 trials 29 units
    # were used, 11 of them once, each starting from nothing). Not in the single-FSVF arm.
    share_with_nearest: bool = True
    # s a candidate waits for its score before the trial is aborted: a person who walked away.
    score_timeout_s: float = 120.0
    # s for the arm to reach a displayed trajectory's end (or the start again) before the trial
    # goes on regardless; a display takes 2–5 s at the configured joint limits.
    display_timeout_s: float = 15.0
    # Thermal pause: before a display, an arm servo at or above pause_above_c sends the trial to
    # wait, arm at rest, until every arm servo is at or below resume_below_c. The XM430 shuts its
    # torque off at its Temperature Limit (80 °C by default, a latched hardware error); a
    # display adds a few degrees, so 70 °C keeps a margin. On the twin a 300-trial run of
    # continuous displays brings the shoulder to 80 °C within 11 trials (4.5 min of motion);
    # people who score take breaks, an experiment does not. 55 °C is back down about a third
    # of the way to the ambient 25 °C, ~2 min at the twin's 300 s time constant at rest.
    pause_above_c: float = 70.0
    resume_below_c: float = 55.0
    # s a thermal pause may last before the trial is aborted (a fan that failed, a stalled arm).
    cooling_timeout_s: float = 900.0

    def __post_init__(self) -> None:
        if not self.resume_below_c < self.pause_above_c:
            raise ValueError(
                f"resume_below_c {self.resume_below_c} must be below pause_above_c "
                f"{self.pause_above_c} (°C)"
            )
        if not 0.0 < self.cooling_timeout_s <= 7200.0:
            raise ValueError(f"cooling_timeout_s {self.cooling_timeout_s}: expected 0 < s <= 7200")
        if self.stored_trajectory not in ("latest", "better"):
            raise ValueError(
                f"stored_trajectory {self.stored_trajectory!r}: expected 'latest' or 'better'"
            )
        for name in ("score_timeout_s", "display_timeout_s"):
            value = getattr(self, name)
            if not 0.0 < value <= 3600.0:
                raise ValueError(f"{name} {value}: expected 0 < s <= 3600")
