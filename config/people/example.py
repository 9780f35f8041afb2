"""A complete example of a synthetic person as a plug-in (docs/learning.md, "Persons as
plug-ins"): copy this file and example.toml, change what the person likes, and run

    hubotd experiment handover --person config/people/example.toml --out runs/example

This person likes the hand to arrive from below and slowly: the cost is how far the measured
hand rose above the target before it got there, plus how fast it was moving over its last
tenth of a second, plus how far it ended from the hand it was offered. The learner never sees
this object; it only gets the integer scores that ``score`` returns.
"""

from __future__ import annotations

from typing import Any

import numpy as np

#: The parameters this person takes from the file's [params] table, with their ranges.
RANGES = {
    "noise": (0.0, 3.0),  # score units: the spread of a person's repeated scores
    "worst_cost": (0.01, 10.0),  # the cost that scores 9
    "speed_weight": (0.0, 10.0),  # per (m/s) of the hand's speed as it arrives
}


class ExamplePerson:
    def __init__(self, seed: int, noise: float, worst_cost: float, speed_weight: float) -> None:
        self.rng = np.random.default_rng(seed)  # every random draw from the seed: reproducible
        self.noise, self.worst_cost, self.speed_weight = noise, worst_cost, speed_weight

    def cost(self, trial: dict[str, Any]) -> float:
        """Lower is better; also what a study's oracle plans with (then "hand" is the plan)."""
        hand, target, t = trial["hand"], trial["target"], trial["t"]
        above = float(np.maximum(hand[:, 2] - target[2], 0.0).max())  # m above the hand
        late = t >= t[-1] - 0.1
        if late.sum() >= 2:
            steps = np.linalg.norm(np.diff(hand[late], axis=0), axis=1)
            arrival = float(steps.sum() / max(t[late][-1] - t[late][0], 1e-9))
        else:
            arrival = 0.0
        miss = float(np.linalg.norm(hand[-1] - target))
        return above + self.speed_weight * arrival + 3.0 * miss

    def score(self, trial: dict[str, Any]) -> int | None:
        ideal = 9.0 * min(1.0, self.cost(trial) / self.worst_cost)
        return int(np.clip(np.rint(ideal + self.rng.normal(0.0, self.noise)), 0, 9))


def make_person(seed: int, params: dict[str, Any]) -> ExamplePerson:
    unknown = sorted(set(params) - set(RANGES))
    if unknown:
        raise ValueError(f"unknown parameter {', '.join(unknown)}; expected {', '.join(RANGES)}")
    values = {"noise": 0.6, "worst_cost": 0.3, "speed_weight": 0.2, **params}
    for key, (lo, hi) in RANGES.items():
        v = values[key]
        if isinstance(v, bool) or not isinstance(v, int | float) or not lo <= v <= hi:
            raise ValueError(f"{key} = {v!r}: expected a number in [{lo}, {hi}]")
    return ExamplePerson(seed, **{k: float(v) for k, v in values.items()})
