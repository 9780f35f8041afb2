"""A panel of raters over Zenoh: `hubotd run --sim` with ``[evaluation] panel = 2``, two raters
scoring the same candidates through ``eval``, the learner given their mean, and each score in
the database with who gave it."""

from __future__ import annotations

import json
import queue
import time
from pathlib import Path
from typing import Any

from support import REPO, start_daemon, stop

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
        with daemon.session() as s:
            events: queue.Queue[dict[str, Any]] = queue.Queue()
            sub = s.declare_subscriber(
                f"{PREFIX}/trial/events",
                lambda sample: events.put(json.loads(sample.payload.to_bytes())),
            )
            try:
                time.sleep(0.5)  # the subscription reaches the daemon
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
            finally:
                sub.undeclare()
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
        with daemon.session() as s:
            events: queue.Queue[dict[str, Any]] = queue.Queue()
            sub = s.declare_subscriber(
                f"{PREFIX}/trial/events",
                lambda sample: events.put(json.loads(sample.payload.to_bytes())),
            )
            try:
                time.sleep(0.5)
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
                sub.undeclare()
    finally:
        stop(daemon.proc, timeout=20)
    with KnowledgeStore(db, readonly=True) as store:
        assert [(r.h, r.rater, r.score) for r in store.ratings()] == [(1, "unknown", 7)]
        assert [(e.h, e.score, e.value) for e in store.evaluations()] == [(1, 7, 7.0)]
