"""inconsistent: another person (``base``, any person file) scoring as a real, imperfect person
does: the same path gets different scores when shown again, only part of the scale is used, the
scores creep up as the person tires, and now and then a score is a lapse.

Per candidate, from the base's noiseless ideal (its ``cost``) when it has one:

    value = ideal + N(0, √(base noise² + sigma²)) + drift · index / 100

(without a cost: the base's own score + N(0, sigma) + drift · index / 100), clipped to 0 … 9,
then compressed into ``[lo, hi]`` (lo + (hi − lo) · value / 9) and rounded; with probability
``lapse`` the score is instead uniform on 0 … 9. ``index`` counts the candidates this person has
scored before (the trial's ``"index"``). :meth:`cost` is the base's: the bound of a study is the
person's true preference, not their way of saying it.

Why this is not the FSVF's premise: the FSVF learns a fixed function of hand position from
scores taken at face value (eq. 9); here the same path's score varies from one showing to the
next, the scale's two ends are never used, the mapping from preference to score moves with the
trial count, and a few scores carry no information at all.
"""

import runpy
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

kit = SimpleNamespace(**runpy.run_path(str(Path(__file__).with_name("person_kit.py"))))

SCHEMA = {
    "base": kit.Files("comfort-field.toml"),
    "sigma": kit.Num(1.5, 0.0, 4.0),
    "lo": kit.Num(2.0, 0.0, 9.0),
    "hi": kit.Num(7.0, 0.0, 9.0),
    "drift": kit.Num(0.5, -3.0, 3.0),
    "lapse": kit.Num(0.05, 0.0, 0.5),
    "draw_base": kit.Num(0, 0, 1, integer=True),
}


class InconsistentPerson:
    """The base person's preference, said inconsistently (module doc)."""

    def __init__(self, seed: int, params: dict[str, Any]) -> None:
        self.p = kit.checked(params, SCHEMA, "inconsistent")
        if self.p["lo"] >= self.p["hi"]:
            raise ValueError(
                f"inconsistent: param lo = {self.p['lo']!r}: expected below hi ({self.p['hi']!r})"
            )
        self.base = kit.person(self.p["base"], seed, 0, bool(self.p["draw_base"]))
        seed_params = self.base.spec.parameters(kit.child(seed, 0), bool(self.p["draw_base"]))
        base_noise = seed_params.get("noise", 0.0)
        #: The noise on the base's ideal: its own, and this person's inconsistency on top.
        self.noise = float(
            np.hypot(base_noise if isinstance(base_noise, float) else 0.0, self.p["sigma"])
        )
        self.rng = np.random.default_rng([seed, 0x1C0])
        if self.base.has_cost:
            self.cost = self.base.cost
            self.cost_batch = self.base.noiseless_batch  # the oracle's fast path, when it has one

    def offer(self, posture: str | None) -> tuple[str, np.ndarray]:
        return self.base.offer(posture)  # type: ignore[no-any-return]

    def score(self, trial: dict[str, Any]) -> int | None:
        p = self.p
        if self.base.has_cost:
            value = self.base.cost(trial) + self.rng.normal(0.0, self.noise)
        else:
            said = self.base.score(trial)
            if said is None:
                return None
            value = said + self.rng.normal(0.0, p["sigma"])
        value += p["drift"] * float(trial.get("index", 0)) / 100.0
        value = p["lo"] + (p["hi"] - p["lo"]) * float(np.clip(value, 0.0, 9.0)) / 9.0
        lapsed = self.rng.random() < p["lapse"]
        return int(self.rng.integers(0, 10)) if lapsed else int(np.rint(value))


def make_person(seed: int, params: dict[str, Any]) -> InconsistentPerson:
    return InconsistentPerson(seed, params)
