"""A full disk during a hand-to-hand trial, on the lockstep twin and a real database file.

SQLite's page limit (``disk_full`` in test_store_hostile.py) makes every write that needs
another page fail with "database or disk is full", as a full disk does. The trial whose score
cannot be stored is announced ``aborted`` at once, with the reason; nothing of the failed step is
in the file; the trial is marked aborted in the database as soon as it can take the write: at
once when it can, else before the next trial or by the idle loop's retries.
"""

from __future__ import annotations

import contextlib
import queue
import sqlite3
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from test_handover_display import lockstep_daemon
from test_store_hostile import disk_full

from hubotd.behaviours.handover import HandoverLoop, LockstepWaiter
from hubotd.config import load_config, sim_config_path
from hubotd.knowledge.fsvf import StateValueFunction
from hubotd.knowledge.params import FSVFParams
from hubotd.knowledge.store import KnowledgeStore
from hubotd.planning.iga import IGAParams

TARGET = np.array([0.36, -0.25, 1.0])
FULL = "the knowledge database could not store the trial: database or disk is full"
WAIT_S = 30.0  # an upper bound for the loop's thread to get somewhere, never a speed claim


def own_db(store: KnowledgeStore) -> Any:
    """The store's own connection: these tests inject faults into the statements it runs."""
    return store._db  # noqa: SLF001 - white-box: faults are injected where the store writes


def own_lock(store: KnowledgeStore) -> Any:
    """The lock the store holds around every statement (a test's statements take it too)."""
    return store._lock  # noqa: SLF001 - white-box: as own_db


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[tuple[HandoverLoop, KnowledgeStore, Path]]:
    """A trial loop on the lockstep twin whose target's unit has no FSVF yet while another unit
    has one: its first score must store a new 3 KB FSVF row, which needs a page of its own."""
    with lockstep_daemon(tmp_path) as (_robot, daemon, store):
        loop = HandoverLoop(
            daemon, store, iga=IGAParams(max_human_evaluations=2),
            trials=load_config(sim_config_path()).trial_params(), seed=3,
            waiter=LockstepWaiter(daemon),
        )  # fmt: skip
        other = (int(loop.som.winner(TARGET)) + 1) % loop.som_params.units
        earlier = store.start_trial(TARGET, other)
        store.record_evaluation(
            earlier, 1, 5, np.zeros((6, 4)), fsvf=StateValueFunction(FSVFParams())
        )
        store.abort_trial(earlier)  # trial 1: no stored trajectory, so no unit is shared
        yield loop, store, tmp_path / "k.db"


def _rows(db: Path, sql: str) -> list[tuple[Any, ...]]:
    """What another process reads in the file now (committed state only)."""
    with contextlib.closing(sqlite3.connect(f"file:{db}?mode=ro", uri=True)) as conn:
        return conn.execute(sql).fetchall()


def test_a_score_the_full_disk_refuses_aborts_the_trial_at_once_and_in_the_file_later(
    rig: tuple[HandoverLoop, KnowledgeStore, Path],
) -> None:
    loop, store, db = rig
    events: list[dict[str, Any]] = []
    loop.events = events.append
    unit = int(loop.som.winner(TARGET))
    weights = loop.fsvf_for(unit).weights.copy()
    full = contextlib.ExitStack()

    def scorer(trial: int, h: int, candidate: np.ndarray, hand_path: np.ndarray) -> int:
        full.enter_context(disk_full(store))  # the disk fills while the person scores
        return 4

    # A row that just fits its page, so that marking the trial aborted (32 more bytes: the
    # finish time) needs a new page too, which the full disk refuses as well.
    page = int(_rows(db, "PRAGMA page_size")[0][0])
    with full, pytest.raises(sqlite3.OperationalError, match="database or disk is full"):
        loop.run_trial(TARGET, scorer=scorer, label="x" * (page - 120))
    # Space has returned (the block lifted the limit); until the loop writes again, the file
    # says what it said when the disk filled.
    assert events[-1] == {"event": "aborted", "trial": 2, "h": 1, "reason": FULL}
    assert [e["event"] for e in events if e.get("trial") == 2] == [
        "started",
        "candidate",
        "aborted",
    ]
    assert _rows(db, "SELECT id, status FROM trials") == [(1, "aborted"), (2, "running")]
    assert loop.pending_aborts == {2: FULL}
    # Nothing of the refused step is in the file, or in the loop's memory.
    assert _rows(db, "SELECT count(*) FROM evaluations WHERE trial_id = 2") == [(0,)]
    assert _rows(db, f"SELECT count(*) FROM fsvf WHERE unit = {unit}") == [(0,)]
    assert np.array_equal(loop.fsvf_for(unit).weights, weights)

    # The next trial first marks the failed one aborted, then runs as usual.
    result = loop.run_trial(TARGET, scorer=lambda *_: 0)
    assert result.trial == 3 and not result.aborted and result.scores == (0,)
    assert _rows(db, "SELECT id, status FROM trials") == [
        (1, "aborted"), (2, "aborted"), (3, "finished"),
    ]  # fmt: skip
    assert loop.pending_aborts == {}
    assert [e["event"] for e in events if e.get("trial") == 2] == [
        "started",
        "candidate",
        "aborted",
    ]
    assert store.integrity_check() == "ok"


def test_the_idle_loop_marks_the_trial_aborted_once_the_database_takes_the_write(
    rig: tuple[HandoverLoop, KnowledgeStore, Path],
) -> None:
    """Scores come from ``submit_score``, as from ``hubot eval``: the sender hears that its
    score was not stored, and why. The abort cannot be written at once either (here another
    program holds the file's write lock at that moment); the idle loop retries until it can."""
    loop, store, db = rig
    loop.abort_retry_s = 0.05
    with own_lock(store):
        own_db(store).conn.execute("PRAGMA busy_timeout = 100")  # ms: a locked file fails fast
    blocker = sqlite3.connect(db, isolation_level=None, check_same_thread=False)
    events: queue.Queue[dict[str, Any]] = queue.Queue()

    def sink(event: dict[str, Any]) -> None:
        if event["event"] == "aborted" and not blocker.in_transaction:
            blocker.execute("BEGIN IMMEDIATE")  # before the loop writes the abort
        events.put(event)

    loop.events = sink
    loop.start()
    try:
        loop.submit_target((float(TARGET[0]), float(TARGET[1]), float(TARGET[2])))
        deadline = time.monotonic() + WAIT_S
        while loop.awaiting() != (2, 1):
            assert time.monotonic() < deadline, "no candidate came"
            time.sleep(0.01)
        with disk_full(store):
            error = loop.submit_score(2, 1, 4, timeout=WAIT_S)
            assert error == f"not stored: {FULL}; the trial is aborted"
            event = events.get(timeout=WAIT_S)
            while event["event"] != "aborted":
                event = events.get(timeout=WAIT_S)
            assert event == {"event": "aborted", "trial": 2, "h": 1, "reason": FULL}
            while 2 not in loop.pending_aborts:  # the abort's own write was refused
                assert time.monotonic() < deadline, "the abort was not kept for later"
                time.sleep(0.01)
            assert blocker.execute("SELECT status FROM trials WHERE id = 2").fetchall() == [
                ("running",)
            ]
        blocker.execute("ROLLBACK")  # the other program is done, and space has returned
        deadline = time.monotonic() + WAIT_S
        while _rows(db, "SELECT status FROM trials WHERE id = 2") != [("aborted",)]:
            assert time.monotonic() < deadline, "the idle loop never marked the trial aborted"
            time.sleep(0.02)
        assert loop.pending_aborts == {}
        assert _rows(db, "SELECT count(*) FROM evaluations WHERE trial_id = 2") == [(0,)]
    finally:
        loop.stop()
        blocker.close()
    assert store.integrity_check() == "ok"
