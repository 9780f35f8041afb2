"""panel: a household of 3 to 5 persons (``members``, person files) who take turns with the
robot, one per trial: whoever offers the hand scores every candidate of that trial.

Each :meth:`offer` starts a trial (the study asks for one offer per trial, and the candidates
of a trial follow it), so the turn passes there: ``turns = "round-robin"`` cycles through the
members in their order (the first offer is the first member's), ``"random"`` picks one
uniformly each time (from this person's own seeded stream). The offer is the member's own (its
posture boxes, or its ``offer``); :meth:`score` and :meth:`cost` are the current member's.
:attr:`current` is the member on turn (its index in ``members``), :attr:`turns_taken` how
many trials have started.

Why this is not the FSVF's premise: the learner fits one function of hand position per unit of
its map of targets (and posture), and the members share the targets: the same hand position,
offered at the same place, is good for one member and bad for the next, and nothing in a trial
says who is scoring (only the offered hand's place, which all share).
"""

import runpy
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

kit = SimpleNamespace(**runpy.run_path(str(Path(__file__).with_name("person_kit.py"))))

#: Three who disagree: one of each kind of preference shipped (position, clearance, timing).
MEMBERS = ["comfort-field.toml", "clearance.toml", "velocity-profile.toml"]

SCHEMA = {
    "members": kit.Files(MEMBERS, count=(3, 5)),
    "turns": kit.Choice("round-robin", ("round-robin", "random")),
    "draw_members": kit.Num(0, 0, 1, integer=True),
}


class PanelPerson:
    """Members taking turns, one per trial (module doc)."""

    def __init__(self, seed: int, params: dict[str, Any]) -> None:
        self.p = kit.checked(params, SCHEMA, "panel")
        draw = bool(self.p["draw_members"])
        self.members = [kit.person(m, seed, k, draw) for k, m in enumerate(self.p["members"])]
        self.rng = np.random.default_rng([seed, 0x9A7E1])
        self.current = 0
        self.turns_taken = 0
        if kit.has_cost(self.members):
            self.cost = self._cost

    @property
    def member_names(self) -> list[str]:
        return [m.spec.name for m in self.members]

    def offer(self, posture: str | None) -> tuple[str, np.ndarray]:
        if self.p["turns"] == "random":
            self.current = int(self.rng.integers(len(self.members)))
        else:
            self.current = self.turns_taken % len(self.members)
        self.turns_taken += 1
        return self.members[self.current].offer(posture)  # type: ignore[no-any-return]

    def score(self, trial: dict[str, Any]) -> int | None:
        return self.members[self.current].score(trial)  # type: ignore[no-any-return]

    def _cost(self, trial: dict[str, Any]) -> float:
        return float(self.members[self.current].cost(trial))

    def cost_batch(self, posture: str, hands: np.ndarray, target: np.ndarray) -> Any:
        """The current member's costs of many paths at once, when it can say them so."""
        return self.members[self.current].noiseless_batch(posture, hands, target)


def make_person(seed: int, params: dict[str, Any]) -> PanelPerson:
    return PanelPerson(seed, params)
