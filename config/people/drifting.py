"""drifting: a person whose preference changes during a study: another person (``base``) up to
trial ``shift_at``, then a new preference.

The new preference is the person file ``after`` when it names one; by default (``after = ""``)
it is the base's own with the standing corner moved: standing trials are judged as the base
judges seated ones (out low first, then up to the hand), seated ones as before. Trials are
counted by offers (each :meth:`offer` starts one, and all its candidates are judged alike);
:attr:`shift_trial` is the 0-based number of the first trial under the new preference (so a
study can count the trials its learner needs to recover), :attr:`trials` how many have started.

``mode = "sudden"``: from trial ``shift_at`` on, the new preference scores (its own score and
noise). ``mode = "gradual"``: the noiseless ideals are blended, (1 − w) · before + w · after with
w rising linearly from 0 at trial ``shift_at`` to 1 at ``shift_at + window``, and scored with
N(0, ``noise``) (both preferences need a cost). :meth:`cost` is the blend (sudden: 0 or 1); the
hand is always offered where the base offers it (the body does not change, the taste does).

Why this is not the FSVF's premise: the learner's fuzzy state-value function is a fixed
function of hand position, learnt with a learning rate that decays (Table 2: ξ): what it
learnt before the shift is wrong after it, and the scores that would correct it arrive when it
has stopped listening.
"""

import runpy
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

kit = SimpleNamespace(**runpy.run_path(str(Path(__file__).with_name("person_kit.py"))))

SCHEMA = {
    "base": kit.Files("comfort-field.toml"),
    "after": kit.Files("", optional=True),
    "shift_at": kit.Num(150, 0, 100_000, integer=True),
    "mode": kit.Choice("sudden", ("sudden", "gradual")),
    "window": kit.Num(50, 1, 100_000, integer=True),
    "noise": kit.Num(0.6, 0.0, 3.0),
    "draw_base": kit.Num(0, 0, 1, integer=True),
}


class DriftingPerson:
    """The base's preference, then another (module doc)."""

    def __init__(self, seed: int, params: dict[str, Any]) -> None:
        self.p = p = kit.checked(params, SCHEMA, "drifting")
        draw = bool(p["draw_base"])
        self.before = kit.person(p["base"], seed, 0, draw)
        self.after = kit.person(p["after"], seed, 1, draw) if p["after"] else None
        people = [self.before] if self.after is None else [self.before, self.after]
        if p["mode"] == "gradual" and not kit.has_cost(people):
            raise ValueError(
                "drifting: param mode = 'gradual': expected persons with a cost, to blend them "
                f"(base {p['base']!r}, after {p['after']!r})"
            )
        self.shift_trial: int = p["shift_at"]
        self.trials = 0
        self.rng = np.random.default_rng([seed, 0xD21F7])
        if kit.has_cost(people):
            self.cost = self._cost

    @property
    def weight(self) -> float:
        """How far the running trial is into the new preference: 0 before, 1 after."""
        n = max(0, self.trials - 1) - self.shift_trial
        if self.p["mode"] == "sudden":
            return 1.0 if n >= 0 else 0.0
        return float(np.clip(n / self.p["window"], 0.0, 1.0))

    def offer(self, posture: str | None) -> tuple[str, np.ndarray]:
        self.trials += 1
        return self.before.offer(posture)  # type: ignore[no-any-return]

    def _new(self, trial: dict[str, Any]) -> tuple[Any, dict[str, Any]]:
        """Who judges under the new preference, and the trial as they see it."""
        if self.after is not None:
            return self.after, trial
        return self.before, {**trial, "posture": "seated"}

    def score(self, trial: dict[str, Any]) -> int | None:
        w = self.weight
        if self.p["mode"] == "gradual":
            return int(kit.noisy_score(self._cost(trial), self.p["noise"], self.rng))
        who, seen = self._new(trial) if w >= 1.0 else (self.before, trial)
        return who.score(seen)  # type: ignore[no-any-return]

    def _cost(self, trial: dict[str, Any]) -> float:
        w = self.weight
        who, seen = self._new(trial)
        new = float(who.cost(seen)) if w > 0.0 else 0.0
        old = float(self.before.cost(trial)) if w < 1.0 else 0.0
        return (1.0 - w) * old + w * new


def make_person(seed: int, params: dict[str, Any]) -> DriftingPerson:
    return DriftingPerson(seed, params)
