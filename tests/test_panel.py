"""A panel of raters over Zenoh: `hubotd run --sim` with ``[evaluation] panel = 2``, two raters
scoring the same candidates through ``eval``, the learner given their mean, and each score in
the database with who gave it."""

from __future__ import annotations

import json
import queue
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import krippendorff
import numpy as np
import pytest
from support import REPO, start_daemon, stop

from hubotd.knowledge.pairwise import choice_scores
from hubotd.knowledge.params import EvaluationParams, FSVFParams, SOMParams
from hubotd.knowledge.store import KnowledgeStore

# Zenoh sessions here are built by hubotd.api.session.loopback_config (through support.Daemon):
# multicast and gossip scouting off, 127.0.0.1 endpoints only (the network rule).

PREFIX = "hubot/p1"


def panel_config(tmp: Path, panel: int, score_timeout: float | None = None) -> Path:
    text = (REPO / "config" / "sim.toml").read_text() + f"\n[evaluation]\npanel = {panel}\n"
    if score_timeout is not None:
        text += f"\n[learning.trials]\nscore_timeout_s = {score_timeout}\n"
    path = tmp / "panel.toml"
    path.write_text(text)
    return path


def ask(session: Any, key: str, payload: dict[str, Any]) -> tuple[bool, dict[str, Any]]:
    for reply in session.get(
        f"{PREFIX}/{key}", payload=json.dumps({"schema": 1, **payload}).encode(), timeout=10.0
    ):
        if reply.ok is not None:
            return True, json.loads(reply.ok.payload.to_bytes())
        return False, json.loads(reply.err.payload.to_bytes())
    raise AssertionError(f"no reply on {key}")


@contextmanager
def trial_events(session: Any) -> Iterator[queue.Queue[dict[str, Any]]]:
    """The robot's trial/events as they come, once the subscription has reached the daemon."""
    events: queue.Queue[dict[str, Any]] = queue.Queue()
    sub = session.declare_subscriber(
        f"{PREFIX}/trial/events", lambda sample: events.put(json.loads(sample.payload.to_bytes()))
    )
    try:
        time.sleep(0.5)  # the subscription reaches the daemon
        yield events
    finally:
        sub.undeclare()


def next_event(events: queue.Queue[dict[str, Any]], *kinds: str) -> dict[str, Any]:
    while True:
        event = events.get(timeout=60)
        if event["event"] in kinds:
            return event


def test_two_raters_score_each_candidate_and_the_learner_gets_their_mean(
    tmp_path: Path,
) -> None:
    db = tmp_path / "panel.db"
    daemon = start_daemon(
        tmp_path, robot_id="p1", db=db, config=panel_config(tmp_path, 2), timeout=60
    )
    try:
        with daemon.session() as s, trial_events(s) as events:
            ok, reply = ask(s, "cmd/handover", {"target": [0.35, -0.25, 1.0]})
            assert ok, reply
            first = next_event(events, "candidate")
            assert first["panel"] == 2 and first["h"] == 1
            t0, t1 = first["display"]
            assert t0 < t1  # the window a client replays the measured path from
            trial = first["trial"]
            candidate = {"trial": trial, "h": 1}

            # Names that are no rater's: refused with the reason, nothing stored.
            for bad, why in (
                ("  ", "empty"),
                ("x" * 65, "at most 64"),
                ("an\x01na", "control character"),
                (7, "expected a name"),
            ):
                ok, reply = ask(s, "eval", {**candidate, "score": 3, "rater": bad})
                assert not ok and why in reply["error"], (bad, reply)

            ok, reply = ask(s, "eval", {**candidate, "score": 3, "rater": " anna "})
            assert ok and reply["rater"] == "anna", reply
            rated = next_event(events, "rated", "scored")
            assert rated["event"] == "rated" and rated["raters"] == ["anna"]
            # The same rater again on the same candidate: refused, with why.
            ok, reply = ask(s, "eval", {**candidate, "score": 0, "rater": "anna"})
            assert not ok and "already scored" in reply["error"], reply

            ok, reply = ask(s, "eval", {**candidate, "score": 6, "rater": "ben"})
            assert ok and reply["rater"] == "ben", reply
            scored = next_event(events, "scored")
            assert (scored["h"], scored["score"]) == (1, 4.5)
            assert scored["raters"] == ["anna", "ben"]

            # The next candidates: both raters say 0, the mean is 0, the trial ends.
            second = next_event(events, "candidate")
            assert second["h"] == 2
            for rater in ("ben", "anna"):
                ok, reply = ask(s, "eval", {"trial": trial, "h": 2, "score": 0, "rater": rater})
                assert ok, reply
            finished = next_event(events, "finished")
            assert finished["best_score"] == 0
            # The page's learning panel: who rated, and their agreement.
            ok, stats = ask(s, "knowledge/stats", {})
            assert ok, stats
            assert set(stats["raters"]) == {"anna", "ben"} and stats["ratings"] == 4
            assert stats["alpha_units"] == 2
            expected = krippendorff.alpha(
                reliability_data=[[3, 0], [6, 0]], level_of_measurement="ordinal",
                value_domain=range(10),
            )  # fmt: skip
            assert stats["alpha"] == pytest.approx(expected)
            assert {(p["rater"], p["block"]) for p in stats["curve"]} == {
                ("*", 0), ("anna", 0), ("ben", 0),
            }  # fmt: skip
        assert stop(daemon.proc, timeout=20) == 0
    finally:
        stop(daemon.proc, timeout=20)
    with KnowledgeStore(db, readonly=True) as store:
        ratings = [(r.h, r.rater, r.score) for r in store.ratings(trial)]
        assert ratings == [(1, "anna", 3), (1, "ben", 6), (2, "ben", 0), (2, "anna", 0)]
        assert all(r.seconds is not None and r.seconds >= 0 for r in store.ratings(trial))
        evaluations = store.evaluations(trial)
        # 4.5 is stored as its nearest integer (the even one) beside the exact value.
        assert [(e.h, e.score, e.value) for e in evaluations] == [(1, 4, 4.5), (2, 0, 0.0)]


def test_a_panel_short_of_raters_goes_on_with_the_scores_that_came(tmp_path: Path) -> None:
    db = tmp_path / "short.db"
    config = panel_config(tmp_path, 3, score_timeout=3.0)
    daemon = start_daemon(tmp_path, robot_id="p1", db=db, config=config, timeout=60)
    try:
        with daemon.session() as s, trial_events(s) as events:
            ok, reply = ask(s, "cmd/handover", {"target": [0.35, -0.25, 1.0]})
            assert ok, reply
            first = next_event(events, "candidate")
            ok, reply = ask(s, "eval", {"trial": first["trial"], "h": 1, "score": 7})
            assert ok and reply["rater"] == "unknown", reply
            # Nobody else comes: at the score timeout the one score is the answer.
            scored = next_event(events, "scored", "aborted")
            assert scored["event"] == "scored", scored
            assert (scored["score"], scored["raters"]) == (7, ["unknown"])
            assert next_event(events, "candidate")["h"] == 2
    finally:
        stop(daemon.proc, timeout=20)
    with KnowledgeStore(db, readonly=True) as store:
        assert [(r.h, r.rater, r.score) for r in store.ratings()] == [(1, "unknown", 7)]
        assert [(e.h, e.score, e.value) for e in store.evaluations()] == [(1, 7, 7.0)]


def pairwise_config(tmp: Path) -> Path:
    text = (REPO / "config" / "sim.toml").read_text() + '\n[evaluation]\nmode = "pairwise"\n'
    path = tmp / "pairwise.toml"
    path.write_text(text)
    return path


def test_pairwise_choices_become_the_scores_the_learner_gets(tmp_path: Path) -> None:
    db = tmp_path / "pairwise.db"
    daemon = start_daemon(tmp_path, robot_id="p1", db=db, config=pairwise_config(tmp_path))
    try:
        with daemon.session() as s, trial_events(s) as events:
            ok, reply = ask(s, "cmd/handover", {"target": [0.35, -0.25, 1.0]})
            assert ok, reply
            first = next_event(events, "candidate")
            # The first candidate is shown with nothing to be compared with.
            assert (first["h"], first["awaiting_choice"], first["awaiting_score"]) == (
                1, False, False,
            )  # fmt: skip
            trial = first["trial"]
            answers = {2: "b", 3: "a", 4: "same", 5: "b"}
            for h, choice in answers.items():
                shown = next_event(events, "candidate")
                assert (shown["h"], shown["versus"], shown["awaiting_choice"]) == (
                    h,
                    h - 1,
                    True,
                )
                if h == 2:  # a score, or a choice that is none, is refused with the mode named
                    ok, reply = ask(s, "eval", {"trial": trial, "h": h, "score": 3})
                    assert not ok and "pairwise" in reply["error"], reply
                    ok, reply = ask(s, "eval", {"trial": trial, "h": h, "choice": "c"})
                    assert not ok and "'same'" in reply["error"], reply
                ok, reply = ask(
                    s, "eval", {"trial": trial, "h": h, "choice": choice, "rater": "anna"}
                )
                assert ok and reply["choice"] == choice, reply
            finished = next_event(events, "finished")
    finally:
        stop(daemon.proc, timeout=20)
    with KnowledgeStore(db, readonly=True) as store:
        ratings = store.ratings(trial)
        assert [(r.h, r.versus, r.choice, r.score) for r in ratings] == [
            (h, h - 1, c, None) for h, c in answers.items()
        ]
        values = {e.h: e.value for e in store.evaluations(trial)}
    assert sorted(values) == [1, 2, 3, 4, 5]
    # 2 beat 1; 2 beat 3; 3 and 4 the same; 5 beat 4: lower is better, 2 the best of all.
    assert values[2] < values[1] and values[2] < values[3] and values[5] < values[4]
    # The trial's best is the candidate all four choices rank first: candidate 2.
    params = EvaluationParams()
    final = choice_scores(
        5,
        [(h - 2, h - 1, c) for h, c in answers.items()],
        scale=params.pairwise_scale,
        alpha=params.pairwise_alpha,
    )
    assert int(np.argmin(final)) == 1
    assert finished["best_score"] == pytest.approx(float(final.min()))


def test_a_choice_is_refused_in_score_mode(tmp_path: Path) -> None:
    daemon = start_daemon(tmp_path, robot_id="p1", config=panel_config(tmp_path, 1))
    try:
        with daemon.session() as s, trial_events(s) as events:
            ok, reply = ask(s, "cmd/handover", {"target": [0.35, -0.25, 1.0]})
            assert ok, reply
            first = next_event(events, "candidate")
            candidate = {"trial": first["trial"], "h": 1}
            ok, reply = ask(s, "eval", {**candidate, "choice": "a"})
            assert not ok and 'mode = "score"' in reply["error"], reply
            ok, reply = ask(s, "eval", {**candidate, "choice": "a", "score": 2})
            assert not ok and "exactly one" in reply["error"], reply
            ok, reply = ask(s, "eval", {**candidate, "score": 2})
            assert ok, reply
            # One set for everyone: a trial is for no rater in particular.
            ok, reply = ask(s, "cmd/handover", {"target": [0.35, -0.25, 1.0], "rater": "x"})
            assert not ok and "per_rater = false" in reply["error"], reply
    finally:
        stop(daemon.proc, timeout=20)


def test_per_rater_a_rater_s_trials_train_their_own_set_from_the_shared_one(
    tmp_path: Path,
) -> None:
    db = tmp_path / "sets.db"
    text = (REPO / "config" / "sim.toml").read_text() + "\n[evaluation]\nper_rater = true\n"
    config = tmp_path / "sets.toml"
    config.write_text(text)
    params = SOMParams()
    daemon = start_daemon(tmp_path, robot_id="p1", db=db, config=config)
    try:
        with daemon.session() as s, trial_events(s) as events:
            target = [0.35, -0.25, 1.0]
            # A trial for nobody in particular trains the shared set.
            ok, reply = ask(s, "cmd/handover", {"target": target})
            assert ok, reply
            shared_trial = next_event(events, "started")
            assert "rater" not in shared_trial
            candidate = next_event(events, "candidate")
            ok, reply = ask(s, "eval", {"trial": candidate["trial"], "h": 1, "score": 0})
            assert ok, reply
            next_event(events, "finished")
            with KnowledgeStore(db, readonly=True) as store:  # beside the daemon
                shared_before = store.load_som(params)
            assert shared_before is not None

            ok, reply = ask(s, "cmd/handover", {"target": target, "rater": " anna "})
            assert ok and reply["rater"] == "anna", reply
            started = next_event(events, "started")
            assert started["rater"] == "anna"
            candidate = next_event(events, "candidate")
            trial = candidate["trial"]
            ok, reply = ask(s, "eval", {"trial": trial, "h": 1, "score": 2, "rater": "ben"})
            assert not ok and "only 'anna' scores it" in reply["error"], reply
            ok, reply = ask(s, "eval", {"trial": trial, "h": 1, "score": 0, "rater": "anna"})
            assert ok, reply
            next_event(events, "finished")
    finally:
        stop(daemon.proc, timeout=20)
    with KnowledgeStore(db, readonly=True) as store:
        assert [t.rater for t in store.trials()] == [None, "anna"]
        shared, anna = store.load_som(params), store.load_som(params, "anna")
        assert shared is not None and anna is not None
        # Anna's trial left the shared map as it was and trained hers, a copy of it, once.
        np.testing.assert_array_equal(shared.reference, shared_before.reference)
        assert anna.updates == shared_before.updates + 1
        assert not np.array_equal(anna.reference, shared_before.reference)
        assert store.knowledge_raters() == ["anna"]
        unit = store.trials()[1].unit
        assert store.load_fsvf(unit, FSVFParams(), "anna") is not None
        assert store.best_trajectory(unit, "anna") is not None
