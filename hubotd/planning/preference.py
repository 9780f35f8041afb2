"""A learned preference over whole hand paths: the ``gp`` arm's value model, a departure from
the paper (docs/learning.md, "The gp arm").

The paper's fuzzy state-value function (eq. 9) learns a value per place the hand passes, by a
small step per score (η = 0.05 of Table 2 spread over the rules that fire), so its contrasts
stay a few hundredths and a person's preference that is not a function of position (timing,
an approach direction, a region that moves with the posture) is out of its reach. This model
instead regresses the person's scores on features of the whole planned path, with a Gaussian
process (:class:`~hubotd.planning.baselines.WindowedGP`), and the GA plans with its optimistic
estimate: the lower confidence bound ``μ − κσ`` (lower scores are better), so paths unlike any
scored one look promising until they are tried.

Features of a path towards target g from the rest hand P0 (``3 + 3m + (m − 1)`` inputs):

- the target, normalised into the learner's workspace box (what tells one person's
  situations apart: standing or seated, near or far);
- each of the m planned hand positions in the trial's own frame (along g − P0, across, up;
  :func:`~hubotd.planning.baselines.path_frame`), divided by |g − P0|: the path's shape,
  comparable across targets;
- the m − 1 step lengths between successive positions divided by the path's length: how the
  configurations are spaced along it, which is the display's timing (the executor moves rest
  to rest between them, ``service/trajectory.py``).

Pure numpy and scikit-learn (the study extra); no I/O, no threads.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from hubotd.knowledge.params import FloatArray
from hubotd.planning.baselines import WindowedGP, path_frame


@dataclass(frozen=True, slots=True)
class PreferenceParams:
    """The gp arm's value model. Chosen, not from the paper (which has no such model)."""

    # κ of the lower confidence bound μ − κσ the GA minimises: 1 σ of optimism explores paths
    # unlike the scored ones without letting the GA chase pure uncertainty (at κ = 0 it would
    # only exploit, at 2-3 it would mostly explore with 5 displays a trial).
    kappa: float = 1.0
    # The GP's window and refit schedule: 400 scores (80 trials of 5) keeps a fit at O(N³) of
    # 400 and a prediction of the GA's 40 children at ~1 ms; hyperparameters every 25 scores
    # (5 trials): a refit of 28 length scales takes about a second.
    window: int = 400
    refit_every: int = 25
    # Before this many scores the GP knows nothing worth planning with: the GA plans with the
    # unit's FSVF meanwhile (the paper's learner, which needs no data to start).
    min_scores: int = 10

    def __post_init__(self) -> None:
        if self.kappa < 0 or self.window < 2 or self.refit_every < 1 or self.min_scores < 2:
            raise ValueError(
                "preference: kappa >= 0, window >= 2, refit_every >= 1 and min_scores >= 2"
            )


class PathPreference:
    """Scores regressed on path features; :meth:`value_model` is what the GA plans with."""

    def __init__(
        self,
        workspace: tuple[FloatArray, FloatArray],
        p0: FloatArray,
        m: int = 6,
        params: PreferenceParams | None = None,
    ) -> None:
        self.params = params or PreferenceParams()
        lo = np.asarray(workspace[0], dtype=np.float64).reshape(3)
        hi = np.asarray(workspace[1], dtype=np.float64).reshape(3)
        if not np.all(hi > lo):
            raise ValueError(f"workspace {lo.tolist()} .. {hi.tolist()}: upper must exceed lower")
        self._lo, self._span = lo, hi - lo
        self.p0 = np.asarray(p0, dtype=np.float64).reshape(3)
        self.m = m
        p = self.params
        self._gp = WindowedGP(self.dims, p.window, p.refit_every, "the gp arm")

    @property
    def dims(self) -> int:
        """How many features a path has: the target, m positions, m − 1 step shares."""
        return 3 + 3 * self.m + (self.m - 1)

    def __len__(self) -> int:
        return len(self._gp)

    @property
    def ready(self) -> bool:
        """Whether enough scores came in to plan with (``min_scores``)."""
        return len(self._gp) >= self.params.min_scores

    def features(self, target: FloatArray, hands: FloatArray) -> FloatArray:
        """(N, dims) features of the paths ``hands`` (N, m, 3) towards ``target``."""
        paths = np.asarray(hands, dtype=np.float64)
        if paths.ndim != 3 or paths.shape[1:] != (self.m, 3):
            raise ValueError(f"hand paths of shape {paths.shape}: expected (N, {self.m}, 3)")
        g = np.asarray(target, dtype=np.float64).reshape(3)
        u, v, w = path_frame(self.p0, g)
        scale = max(float(np.linalg.norm(g - self.p0)), 1e-3)
        shape = ((paths - self.p0) @ np.column_stack([u, v, w])) / scale  # (N, m, 3)
        full = np.concatenate([np.broadcast_to(self.p0, (len(paths), 1, 3)), paths], axis=1)
        steps = np.linalg.norm(np.diff(full, axis=1), axis=2)  # (N, m)
        share = steps[:, 1:] / np.maximum(steps.sum(axis=1, keepdims=True), 1e-9)
        context = np.clip((g - self._lo) / self._span, 0.0, 1.0)
        out: FloatArray = np.column_stack(
            [np.broadcast_to(context, (len(paths), 3)), shape.reshape(len(paths), -1), share]
        )
        return out

    def observe(self, target: FloatArray, hand_path: FloatArray, score: int) -> None:
        """A person's score of the planned hand path (m, 3) towards ``target``."""
        x = self.features(target, np.asarray(hand_path, dtype=np.float64)[None])[0]
        self._gp.add(x, float(score))

    def predict(self, target: FloatArray, hands: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Posterior mean and standard deviation of the score of each path (N, m, 3)."""
        with self._gp.one_thread():
            mean, sd = self._gp.model().predict(self.features(target, hands), return_std=True)
        return np.asarray(mean, dtype=np.float64), np.asarray(sd, dtype=np.float64)

    def value_model(self, target: FloatArray) -> _Bound:
        """What the GA's fV term asks at this target: the lower confidence bound of each
        path's score / 10 at every one of its m positions (the FSVF's scale, as the oracle)."""
        return _Bound(self, np.asarray(target, dtype=np.float64).reshape(3))


class _Bound:
    """The GA's :class:`~hubotd.planning.iga.ValueModel` of one trial's target."""

    def __init__(self, model: PathPreference, target: FloatArray) -> None:
        self.model, self.target = model, target

    def value(self, points: Any) -> FloatArray:
        hands = np.asarray(points, dtype=np.float64)
        mean, sd = self.model.predict(self.target, hands)
        bound = np.clip(mean - self.model.params.kappa * sd, 0.0, 9.0)
        out: FloatArray = np.repeat((bound / 10.0)[:, None], hands.shape[1], axis=1)
        return out
