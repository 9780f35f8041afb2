"""What a unit learns from and starts with (issue 15): scores against the unit's usual score, a
fresh unit started from its nearest trained one, and distinct displays within a trial. On the
lockstep twin through the daemon, as ``test_handover_display`` drives it."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from test_handover_display import lockstep_daemon

from hubotd.behaviours.handover import HandoverLoop, LockstepWaiter, fsvf_target_problem
from hubotd.knowledge.params import FSVFParams, TrialParams
from hubotd.knowledge.store import KnowledgeStore
from hubotd.planning.iga import IGAParams
from hubotd.service.daemon import Daemon

STANDING = np.array([0.36, -0.25, 1.0])
SEATED = np.array([0.34, -0.25, 0.78])


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[tuple[Daemon, KnowledgeStore]]:
    with lockstep_daemon(tmp_path) as (_robot, daemon, store):
        yield daemon, store


def _loop(daemon: Daemon, store: KnowledgeStore, **kwargs: object) -> HandoverLoop:
    params = {"iga": IGAParams(max_human_evaluations=2, internal_evaluations=100), **kwargs}
    return HandoverLoop(daemon, store, seed=3, waiter=LockstepWaiter(daemon), **params)  # type: ignore[arg-type]


def _scores(*values: int):  # type: ignore[no-untyped-def]
    it = iter(values)
    return lambda trial, h, candidate, hand_path: next(it)


def test_a_fresh_unit_starts_from_its_nearest_trained_units_fsvf_and_trajectory(
    rig: tuple[Daemon, KnowledgeStore],
) -> None:
    daemon, store = rig
    loop = _loop(daemon, store)
    first = loop.run_trial(STANDING, scorer=_scores(2, 7))
    trained = loop.fsvf_for(first.unit).weights.copy()
    assert np.ptp(trained) > 0  # it learned something to pass on
    events: list[dict[str, object]] = []
    loop.events = events.append
    other = int(loop.som.winner(SEATED))
    assert other != first.unit and store.best_trajectory(other) is None
    at_first_display: list[np.ndarray] = []

    def scorer(trial: int, h: int, candidate: np.ndarray, hand_path: np.ndarray) -> int:
        if h == 1:
            at_first_display.append(loop.fsvf_for(other).weights.copy())
        return 4

    loop.run_trial(SEATED, scorer=scorer)
    started = next(e for e in events if e["event"] == "started")
    assert started["unit"] == other and started["from_unit"] == first.unit
    np.testing.assert_array_equal(at_first_display[0], trained)  # planned with the copy
    # The donor itself is untouched by what the new unit learns.
    np.testing.assert_array_equal(loop.fsvf_for(first.unit).weights, trained)


def test_without_sharing_a_fresh_unit_starts_from_nothing(
    rig: tuple[Daemon, KnowledgeStore],
) -> None:
    daemon, store = rig
    trials = dataclasses.replace(TrialParams(), share_with_nearest=False)
    loop = _loop(daemon, store, trials=trials)
    loop.run_trial(STANDING, scorer=_scores(2, 7))
    events: list[dict[str, object]] = []
    loop.events = events.append
    other = int(loop.som.winner(SEATED))
    seen: list[np.ndarray] = []
    loop.run_trial(
        SEATED, scorer=lambda t, h, c, p: seen.append(loop.fsvf_for(other).weights.copy()) or 4
    )
    assert "from_unit" not in next(e for e in events if e["event"] == "started")
    np.testing.assert_array_equal(seen[0], FSVFParams().initial_value)


def test_against_the_baseline_the_units_score_history_survives_a_restart(
    rig: tuple[Daemon, KnowledgeStore],
) -> None:
    daemon, store = rig
    fsvf = FSVFParams(target="baseline", initial_value=0.45)
    first = _loop(daemon, store, fsvf=fsvf)
    result = first.run_trial(STANDING, scorer=_scores(6, 6))
    # Scores as usual (the first has nothing to compare with): nothing learned yet.
    np.testing.assert_allclose(first.fsvf_for(result.unit).weights, 0.45)
    # A new loop on the same database (a restarted daemon) knows the unit usually scores 6,
    # so a 3 is better than usual and lowers v; without the history it would be its own
    # baseline and change nothing.
    again = _loop(daemon, store, fsvf=fsvf)
    second = again.run_trial(STANDING, scorer=_scores(3, 3))
    assert second.unit == result.unit
    weights = again.fsvf_for(second.unit).weights
    assert weights.min() < 0.45 - 1e-4 and weights.max() <= 0.45 + 1e-12


def test_a_trials_displays_keep_the_spacing_from_each_other(
    rig: tuple[Daemon, KnowledgeStore],
) -> None:
    daemon, store = rig
    iga = IGAParams(max_human_evaluations=3, internal_evaluations=200, display_spacing=0.04)
    loop = _loop(daemon, store, iga=iga)
    paths: list[np.ndarray] = []
    loop.run_trial(STANDING, scorer=lambda t, h, c, p: paths.append(p) or 5)
    assert len(paths) == 3
    for i in range(3):
        for j in range(i):
            assert np.linalg.norm(paths[i] - paths[j], axis=1).mean() >= 0.04 - 1e-9


def test_a_database_keeps_the_fsvf_target_it_was_learned_with(
    rig: tuple[Daemon, KnowledgeStore],
) -> None:
    daemon, store = rig
    _loop(daemon, store, fsvf=FSVFParams(target="score", initial_value=0.9)).run_trial(
        STANDING, scorer=_scores(5, 5)
    )
    assert store.meta()["fsvf_target"] == "score"
    with pytest.raises(ValueError, match=r"target = 'score'.*says 'baseline'"):
        _loop(daemon, store, fsvf=FSVFParams(target="baseline"))
    assert store.trial_count() == 1  # nothing was written by the refused loop


def test_a_database_from_before_the_choice_learned_s_over_10(
    rig: tuple[Daemon, KnowledgeStore],
) -> None:
    daemon, store = rig
    _loop(daemon, store).run_trial(STANDING, scorer=_scores(5, 5))
    store.set_meta("fsvf_target", None)  # as a database written before the key existed
    with pytest.raises(ValueError, match=r"learned with \[learning\.fsvf\] target = 'score'"):
        _loop(daemon, store)


def test_the_experiment_refuses_a_database_of_the_other_target(
    tmp_path: Path,
) -> None:
    from test_experiment import FAST, hubotd  # the experiment's own runner

    db = tmp_path / "old.db"
    with KnowledgeStore(db, robot_id="hubot") as store:
        store.set_meta("fsvf_target", "score")  # learned the paper's S/10 (before issue 15)
        assert fsvf_target_problem(store, FSVFParams(target="score")) is None
        problem = fsvf_target_problem(store, FSVFParams())
        assert problem is not None and "set target = 'score'" in problem
    done = hubotd("experiment", "handover", "--trials", "1", "--db", str(db), "--out",
                  str(tmp_path / "out"), "--no-plots", *FAST)  # fmt: skip
    assert done.returncode == 2
    assert "learned with [learning.fsvf] target = 'score'" in done.stderr
    with KnowledgeStore(db, robot_id="hubot") as store:
        assert store.trial_count() == 0  # refused before anything was written


def test_a_raters_set_starts_from_the_shared_knowledge_and_keeps_it_across_a_restart(
    rig: tuple[Daemon, KnowledgeStore],
) -> None:
    from hubotd.knowledge.params import EvaluationParams

    daemon, store = rig
    per_rater = EvaluationParams(per_rater=True)
    loop = _loop(daemon, store, evaluation=per_rater)
    shared = loop.run_trial(STANDING, scorer=_scores(6, 5))  # trains the shared set
    unit = shared.unit
    anna = loop.run_trial(STANDING, scorer=_scores(2, 3), rater="anna")
    assert store.trials()[-1].rater == "anna" and anna.unit == unit  # her map is a copy
    # Her unit began from the shared FSVF and scores, then learned her two.
    window = list(loop._recent_scores(unit, loop._set_of("anna")))  # noqa: SLF001
    assert window == [6.0, 5.0, 2.0, 3.0]
    assert not np.array_equal(loop.fsvf_for(unit, "anna").weights, loop.fsvf_for(unit).weights)
    # A new loop on the same database (a restart) has the same window and the same sets.
    again = _loop(daemon, store, evaluation=per_rater)
    assert list(again._recent_scores(unit, again._set_of("anna"))) == window  # noqa: SLF001
    np.testing.assert_array_equal(
        again.fsvf_for(unit, "anna").weights, loop.fsvf_for(unit, "anna").weights
    )
    np.testing.assert_array_equal(again.som_of("anna").reference, loop.som_of("anna").reference)
    np.testing.assert_array_equal(again.som.reference, loop.som.reference)
