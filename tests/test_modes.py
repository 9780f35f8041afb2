"""Behaviour modes (seed 2004 §2.4, Fig. 8): transitions by selection probabilities."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from hubotd.behaviours.modes import Mode, ModeMachine, TransitionTable


def test_found_human_goes_to_interaction_or_imitation_by_the_probabilities() -> None:
    table = TransitionTable.from_mapping({"search": {"interaction": 0.8, "imitation": 0.2}})
    counts: Counter[Mode] = Counter()
    machine = ModeMachine(table, np.random.default_rng(4))
    for _ in range(2000):
        machine.mode = Mode.SEARCH
        counts[machine.on("human_found")] += 1
    assert set(counts) == {Mode.INTERACTION, Mode.IMITATION}
    assert counts[Mode.INTERACTION] / 2000 == pytest.approx(0.8, abs=0.03)


def test_the_default_cycle_is_search_imitation_interaction_search() -> None:
    machine = ModeMachine(
        TransitionTable.from_mapping({"search": {"imitation": 1.0, "interaction": 0.0}})
    )
    assert machine.on("human_found") is Mode.IMITATION
    assert machine.on("done") is Mode.INTERACTION
    assert machine.on("done") is Mode.SEARCH
    assert [(t.source, t.target, t.event) for t in machine.history] == [
        (Mode.SEARCH, Mode.IMITATION, "human_found"),
        (Mode.IMITATION, Mode.INTERACTION, "done"),
        (Mode.INTERACTION, Mode.SEARCH, "done"),
    ]


def test_nothing_learned_means_imitation_first_and_a_lost_human_means_search() -> None:
    table = TransitionTable.from_mapping({"search": {"interaction": 1.0, "imitation": 0.0}})
    machine = ModeMachine(table)
    assert machine.on("human_found", knows_gestures=False) is Mode.IMITATION
    assert machine.on("human_found") is Mode.IMITATION  # already with the human: no change
    assert machine.on("human_lost") is Mode.SEARCH
    assert machine.on("human_found") is Mode.INTERACTION


def test_manual_mode_ignores_events_until_forced_back() -> None:
    machine = ModeMachine()
    machine.force("manual")
    assert machine.on("human_found") is Mode.MANUAL
    assert machine.on("human_lost") is Mode.MANUAL
    assert machine.force(Mode.SEARCH) is Mode.SEARCH
    assert machine.history[-1].event == "force"


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ({"search": {"interaction": 0.7, "imitation": 0.7}}, "sum to 1.4"),
        ({"search": {"search": 1.0}}, "expected another of"),
        ({"search": {"interaction": 1.5, "imitation": -0.5}}, "outside 0"),
        ({"dancing": {"search": 1.0}}, "modes are search, interaction, imitation"),
    ],
)
def test_bad_tables_are_refused_naming_the_row(
    table: dict[str, dict[str, float]], message: str
) -> None:
    with pytest.raises(ValueError, match=message):
        TransitionTable.from_mapping(table)


def test_unknown_events_are_refused() -> None:
    with pytest.raises(ValueError, match="mode event 'wave'"):
        ModeMachine().on("wave")
