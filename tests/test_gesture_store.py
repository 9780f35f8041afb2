"""The gesture memory in the knowledge database (schema version 2): the spiking network's weights,
the gesture SOM, one trajectory per gesture SOM unit and the log of learned gestures.

Exact arrays through the file and JSON, the trajectory replacement rules, refused input that
writes nothing, one transaction per learned gesture (a fault at any statement, and a real
``kill -9`` at random moments), export/import, and the migration of a version-1 file.
"""

from __future__ import annotations

import inspect
import json
import math
import os
import queue
import random
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from support import write_old_evaluation

from hubotd.knowledge.fsvf import StateValueFunction
from hubotd.knowledge.migrations import MIGRATIONS, SCHEMA_VERSION
from hubotd.knowledge.params import FSVFParams, SOMParams
from hubotd.knowledge.som import SelfOrganizingMap
from hubotd.knowledge.store import (
    GestureMemory,
    ImportRefusedError,
    KnowledgeStore,
    KnowledgeStoreError,
    SchemaVersionError,
)

REPO = Path(__file__).resolve().parent.parent
GRID = (3, 3)
UNITS = 9
NEURONS = 25
ROUNDS = 5


def own_db(store: KnowledgeStore) -> Any:
    """The store's own connection: these tests inject faults into the statements it runs."""
    return store._db  # noqa: SLF001 - white-box: faults are injected where the store writes


def gesture_inputs(k: int) -> dict[str, Any]:
    """The ``record_gesture`` arguments of the k-th gesture, a function of ``k`` alone.

    The crash test's writer runs this very function (its source), so the test can tell which
    gesture's arrays the stored SNN and SOM rows are.
    """
    rng = np.random.default_rng(1000 + k)
    m = 6
    return {
        "label": ("wave", "circle", None)[k % 3],
        "unit": int(rng.integers(0, 9)),
        "path_px": rng.uniform(0.0, 1.0, (int(rng.integers(20, 60)), 2)) * [640.0, 480.0],
        "trajectory": rng.normal(0.0, 0.8, (m, 4)),
        "hand_path": rng.normal(0.0, 0.3, (m, 3)),
        "error": float(rng.exponential(40.0)),
        "snn_weights": np.tanh(rng.normal(0.0, 0.5, (25, 25))),
        "som_reference": rng.uniform(0.0, 5.0, (9, 25)),
        "som_grid": (3, 3),
        "som_updates": k,
        "replace_trajectory": True if k % 5 == 0 else None,
    }


# ---------------------------------------------------------------------- helpers


@pytest.fixture
def db_path(tmp_path: Path) -> Path:
    return tmp_path / "knowledge.db"


@pytest.fixture
def store(db_path: Path) -> Iterator[KnowledgeStore]:
    s = KnowledgeStore(db_path, robot_id="hubot-test")
    yield s
    s.close()


def snapshot(path: Path) -> tuple[int, list[str]]:
    """What another process would read: the committed schema version and every row."""
    conn = sqlite3.connect(path)
    try:
        version = conn.execute("PRAGMA user_version").fetchone()[0]
        return version, list(conn.iterdump())
    finally:
        conn.close()


def counts(store: KnowledgeStore) -> tuple[int, int, int]:
    stats = store.stats()
    return stats["gestures"], stats["gesture_units"], stats["trials"]


def expected_trajectories(ids: list[int]) -> dict[int, tuple[int, float]]:
    """Replay the replacement rule over gestures ``gesture_inputs(k)``: unit -> (id, error)."""
    kept: dict[int, tuple[int, float]] = {}
    for k in ids:
        g = gesture_inputs(k)
        unit, error, replace = g["unit"], g["error"], g["replace_trajectory"]
        if replace is None:
            replace = unit not in kept or error < kept[unit][1]
        if replace:
            kept[unit] = (k, error)
    return kept


def assert_memory_is_gesture(memory: GestureMemory | None, k: int) -> None:
    """The SNN and SOM rows are exactly those recorded with the k-th gesture."""
    assert memory is not None
    g = gesture_inputs(k)
    assert memory.snn_weights.tobytes() == np.asarray(g["snn_weights"]).tobytes()
    assert memory.som_reference.tobytes() == np.asarray(g["som_reference"]).tobytes()
    assert memory.som_grid == GRID and memory.som_updates == k


def assert_memories_equal(a: GestureMemory | None, b: GestureMemory | None) -> None:
    assert a is not None and b is not None
    assert a.snn_weights.tobytes() == b.snn_weights.tobytes()
    assert a.som_reference.tobytes() == b.som_reference.tobytes()
    assert (a.som_grid, a.som_updates) == (b.som_grid, b.som_updates)
    assert a.trajectories.keys() == b.trajectories.keys()
    for unit, t in a.trajectories.items():
        u = b.trajectories[unit]
        assert t.trajectory.tobytes() == u.trajectory.tobytes(), unit
        assert (t.error, t.gesture_id) == (u.error, u.gesture_id), unit


def record(store: KnowledgeStore, k: int, **overrides: Any) -> int:
    return store.record_gesture(**{**gesture_inputs(k), **overrides})


class InjectedFault(Exception):
    pass


def fail_at_statement(store: KnowledgeStore, k: int) -> Callable[[], int]:
    """Make the store's k-th SQL statement (0-based) raise; returns a counter of statements."""
    db = own_db(store)
    real = type(db).execute
    calls = [0]

    def execute(sql: str, parameters: Any = None) -> Any:
        n = calls[0]
        calls[0] += 1
        if n == k:
            raise InjectedFault(f"statement {k}: {sql.split()[0]}")
        return real(db, sql, parameters)

    db.execute = execute
    return lambda: calls[0]


# ---------------------------------------------------------------------- schema


def test_a_new_file_has_the_gesture_tables_and_no_gesture_memory(
    store: KnowledgeStore, db_path: Path
) -> None:
    assert SCHEMA_VERSION >= 2 and MIGRATIONS[1].name == "gesture memory"
    conn = sqlite3.connect(db_path)
    tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
    strict = {r[1] for r in conn.execute("PRAGMA table_list") if r[5]}
    conn.close()
    gesture_tables = {"gesture_snn", "gesture_som", "gestures", "gesture_trajectories"}
    assert gesture_tables <= tables and gesture_tables <= strict
    assert store.load_gesture_memory() is None
    assert store.gestures() == [] and store.gesture_count() == 0
    stats = store.stats()
    assert (stats["gestures"], stats["gesture_units"]) == (0, 0)
    assert store.is_empty()
    assert store.export_json()["gesture_memory"] is None and store.export_json()["gestures"] == []


def test_stats_keep_every_key_and_count_gestures(store: KnowledgeStore) -> None:
    before = store.stats()
    record(store, 1, unit=2)
    record(store, 2, unit=2)
    record(store, 3, unit=7)
    stats = store.stats()
    assert set(stats) == set(before)
    assert {
        "schema_version",
        "trials",
        "trials_by_status",
        "last_trial",
        "evaluations",
        "mean_score",
        "som",
        "fsvf_units",
        "trajectory_units",
    } < set(stats)
    assert (stats["gestures"], stats["gesture_units"], stats["trials"]) == (3, 2, 0)
    assert store.gesture_count() == 3 and not store.is_empty()


def test_the_schema_itself_refuses_what_the_api_refuses(store: KnowledgeStore) -> None:
    gid = record(store, 1, unit=4)
    conn = own_db(store).conn
    bad = [
        "UPDATE gestures SET error = -1.0",
        "UPDATE gestures SET unit = -1",
        "UPDATE gestures SET path = x'00'",
        "UPDATE gestures SET error = 'big'",  # STRICT: a REAL column takes no text
        "UPDATE gesture_trajectories SET error = -0.5",
        "INSERT INTO gesture_snn (id, weights, weights_shape, updated) VALUES (2, x'', '[0]', '')",
        # The stored trajectory of unit 3 cannot name a gesture that chose unit 4.
        f"UPDATE gesture_trajectories SET unit = 3 WHERE gesture_id = {gid}",
    ]
    for sql in bad:
        with pytest.raises(sqlite3.IntegrityError):
            conn.execute(sql)
    conn.rollback()  # the implicit transaction the failed statements opened
    assert store.integrity_check() == "ok" and store.gesture_count() == 1


# ---------------------------------------------------------------------- contents


finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@settings(
    max_examples=20,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(
    path=arrays(np.float64, st.tuples(st.integers(1, 40), st.just(2)), elements=finite),
    trajectory=arrays(np.float64, (6, 4), elements=finite),
    hand=arrays(np.float64, (6, 3), elements=finite),
    weights=arrays(np.float64, (NEURONS, NEURONS), elements=finite),
    reference=arrays(np.float64, (UNITS, NEURONS), elements=finite),
    error=st.floats(min_value=0.0, allow_nan=False, allow_infinity=False),
    updates=st.integers(0, 2**62),
    label=st.none() | st.text(max_size=20),
)
def test_arrays_round_trip_bit_exactly_through_the_file_and_json(
    store: KnowledgeStore,
    path: np.ndarray[Any, Any],
    trajectory: np.ndarray[Any, Any],
    hand: np.ndarray[Any, Any],
    weights: np.ndarray[Any, Any],
    reference: np.ndarray[Any, Any],
    error: float,
    updates: int,
    label: str | None,
) -> None:
    gid = store.record_gesture(
        label=label,
        unit=5,
        path_px=path,
        trajectory=trajectory,
        hand_path=hand,
        error=error,
        snn_weights=weights,
        som_reference=reference,
        som_grid=GRID,
        som_updates=updates,
        replace_trajectory=True,
    )
    g = store.gestures()[-1]
    assert (g.id, g.label, g.unit, g.error) == (gid, label, 5, error)
    assert g.time and isinstance(g.error, float)
    assert g.path.tobytes() == path.tobytes() and g.path.shape == path.shape
    assert g.trajectory.tobytes() == trajectory.tobytes()
    assert g.hand_path.tobytes() == hand.tobytes()
    memory = store.load_gesture_memory()
    assert memory is not None
    assert memory.snn_weights.tobytes() == weights.tobytes()
    assert memory.som_reference.tobytes() == reference.tobytes()
    assert (memory.som_grid, memory.som_updates) == (GRID, updates)
    kept = memory.trajectories[5]
    assert kept.trajectory.tobytes() == trajectory.tobytes()
    assert (kept.error, kept.gesture_id) == (error, gid)

    exported = json.loads(json.dumps(store.export_json(), allow_nan=False))
    last = exported["gestures"][-1]
    assert last["id"] == gid and last["error"] == error
    for name, arr in (("path", path), ("trajectory", trajectory), ("hand_path", hand)):
        assert np.array(last[name], dtype=np.float64).tobytes() == arr.tobytes(), name
    mem = exported["gesture_memory"]
    assert np.array(mem["snn"]["weights"]).tobytes() == weights.tobytes()
    assert np.array(mem["som"]["reference"]).tobytes() == reference.tobytes()
    assert mem["som"]["grid_shape"] == list(GRID) and mem["som"]["updates"] == updates


def test_the_snn_and_som_are_those_of_the_latest_gesture(store: KnowledgeStore) -> None:
    for k in range(1, 5):
        assert record(store, k) == k
        assert_memory_is_gesture(store.load_gesture_memory(), k)
    # Another grid with as many units is stored as given (a 1-D map of 9 units).
    record(store, 5, som_grid=[9])
    memory = store.load_gesture_memory()
    assert memory is not None and memory.som_grid == (9,)
    assert [g.id for g in store.gestures()] == [1, 2, 3, 4, 5]
    assert [g.label for g in store.gestures()] == [gesture_inputs(k)["label"] for k in range(1, 6)]


def test_the_trajectory_of_a_unit_follows_the_replace_rules(store: KnowledgeStore) -> None:
    def kept(unit: int) -> tuple[int, float] | None:
        memory = store.load_gesture_memory()
        assert memory is not None
        t = memory.trajectories.get(unit)
        return None if t is None else (t.gesture_id, t.error)

    def learn(k: int, unit: int, error: float, replace: bool | None) -> int:
        return record(store, k, unit=unit, error=error, replace_trajectory=replace)

    # False: never stored, not even for a unit that has none yet.
    assert learn(1, 3, 5.0, False) == 1
    assert kept(3) is None and store.stats()["gesture_units"] == 0
    # None: the first one is stored …
    assert learn(2, 3, 5.0, None) == 2
    assert kept(3) == (2, 5.0)
    # … then only a strictly lower error replaces it (a tie keeps the older one).
    learn(3, 3, 5.0, None)
    learn(4, 3, 7.5, None)
    assert kept(3) == (2, 5.0)
    learn(5, 3, 1.25, None)
    assert kept(3) == (5, 1.25)
    # False keeps the stored one even when the new error is lower.
    learn(6, 3, 0.5, False)
    assert kept(3) == (5, 1.25)
    # True: stored whatever the error.
    learn(7, 3, 90.0, True)
    assert kept(3) == (7, 90.0)
    learn(8, 3, 0, None)
    assert kept(3) == (8, 0.0)
    # Units are independent.
    learn(9, 8, 50.0, None)
    assert kept(8) == (9, 50.0) and kept(3) == (8, 0.0)

    memory = store.load_gesture_memory()
    assert memory is not None
    stored = memory.trajectories[3].trajectory
    assert stored.tobytes() == np.asarray(gesture_inputs(8)["trajectory"]).tobytes()
    assert store.gesture_count() == 9 and store.stats()["gesture_units"] == 2


def _bad(name: str, value: Any, match: str) -> Any:
    shown = f"array{value.shape}" if isinstance(value, np.ndarray) else repr(value)[:12]
    return pytest.param(name, value, match, id=f"{name}={shown}")


NAN_PATH = np.full((5, 2), 100.0)
NAN_PATH[2, 1] = np.nan


@pytest.mark.parametrize(
    ("name", "value", "match"),
    [
        _bad("unit", -1, r"^unit -1: expected an integer >= 0"),
        _bad("unit", 9, r"^unit 9: expected an integer 0 … 8 \(the gesture SOM has 9 units\)"),
        _bad("unit", 2.0, r"^unit 2\.0: expected an integer"),
        _bad("unit", True, r"^unit True: expected an integer"),
        _bad("error", -0.5, r"^error -0\.5: expected a finite number >= 0"),
        _bad("error", math.nan, r"^error nan: expected a finite number >= 0"),
        _bad("error", math.inf, r"^error inf: expected a finite number >= 0"),
        _bad("error", "0.3", r"^error '0\.3': expected a finite number"),
        _bad("error", True, r"^error True: expected a finite number"),
        _bad("error", 10**400, r"^error 1000.*: expected a finite number"),
        _bad("path_px", np.zeros((5, 3)), r"^path_px: shape \(5, 3\), expected \(n, 2\)"),
        _bad("path_px", NAN_PATH, r"^path_px: holds NaN or infinity"),
        _bad("path_px", np.zeros((0, 2)), r"^path_px: shape \(0, 2\) is empty"),
        _bad("path_px", [[1.0, 2.0], [3.0]], r"^path_px: not an array of numbers"),
        _bad("trajectory", np.zeros(24), r"^trajectory: shape \(24,\), expected \(n, n\)"),
        _bad("trajectory", np.full((6, 4), np.inf), r"^trajectory: holds NaN or infinity"),
        _bad("hand_path", np.zeros((6, 2)), r"^hand_path: shape \(6, 2\), expected \(n, 3\)"),
        _bad("hand_path", np.zeros((5, 3)), r"^hand_path: shape \(5, 3\), expected \(6, 3\)"),
        _bad("snn_weights", np.zeros((25, 24)), r"^snn_weights: shape \(25, 24\), expected \(N, N"),
        _bad("snn_weights", np.full((25, 25), np.nan), r"^snn_weights: holds NaN"),
        _bad("som_reference", np.zeros(9), r"^som_reference: shape \(9,\)"),
        _bad("som_reference", np.full((9, 25), -np.inf), r"^som_reference: holds NaN"),
        _bad("som_grid", (3, 4), r"^som_grid \(3, 4\): 12 units, expected 9"),
        _bad("som_grid", (3, 0, 3), r"^som_grid \(3, 0, 3\): expected a non-empty tuple"),
        _bad("som_grid", (), r"^som_grid \(\): expected a non-empty tuple"),
        _bad("som_grid", "33", r"^som_grid '33': expected a tuple of integers"),
        _bad("som_grid", (3.0, 3.0), r"^som_grid \(3\.0, 3\.0\): expected a non-empty tuple"),
        _bad("som_updates", -1, r"^som_updates -1: expected an integer >= 0"),
        _bad("som_updates", 1.5, r"^som_updates 1\.5: expected an integer >= 0"),
        _bad("label", 3, r"^label 3: expected a string or None"),
        _bad("replace_trajectory", 1, r"^replace_trajectory 1: expected True/False/None"),
    ],
)
def test_bad_input_is_refused_naming_the_argument_and_writes_nothing(
    store: KnowledgeStore, db_path: Path, name: str, value: Any, match: str
) -> None:
    record(store, 1)
    before, numbers = snapshot(db_path), counts(store)
    with pytest.raises(ValueError, match=match):
        record(store, 2, **{name: value})
    assert snapshot(db_path) == before and counts(store) == numbers
    assert_memory_is_gesture(store.load_gesture_memory(), 1)
    assert record(store, 2) == 2  # the store is still usable, and the id was not used up


def test_a_read_only_store_refuses_to_record(store: KnowledgeStore, db_path: Path) -> None:
    with KnowledgeStore(db_path, readonly=True) as viewer, pytest.raises(KnowledgeStoreError):
        record(viewer, 1)
    assert store.gesture_count() == 0


def test_a_fault_at_any_statement_of_record_gesture_leaves_the_database_unchanged(
    store: KnowledgeStore, db_path: Path
) -> None:
    real_execute = own_db(store).execute
    record(store, 1, unit=4, error=10.0)
    # Without and with a trajectory replacement, which writes one table more.
    for k, overrides in ((2, {"unit": 4, "error": 20.0}), (3, {"unit": 4, "error": 1.0})):
        fault = 0
        while True:
            before = snapshot(db_path)
            count = fail_at_statement(store, fault)
            try:
                gid = record(store, k, **overrides)
            except InjectedFault:
                assert snapshot(db_path) == before, f"statement {fault} left a partial write"
                assert not own_db(store).conn.in_transaction
                fault += 1
                continue
            finally:
                own_db(store).execute = real_execute
            assert count() == fault  # succeeded only once the fault lay past its last statement
            assert gid == k  # the failed attempts used up no id
            break
        assert fault >= 3, f"only {fault} statements; the test would prove little"
        assert_memory_is_gesture(store.load_gesture_memory(), k)
    memory = store.load_gesture_memory()
    assert memory is not None and memory.trajectories[4].gesture_id == 3
    assert store.integrity_check() == "ok"


# ---------------------------------------------------------------------- export / import


def test_export_import_into_a_new_file_reproduces_gestures_and_memory(
    store: KnowledgeStore, tmp_path: Path
) -> None:
    store.start_trial(np.array([0.3, -0.2, 0.9]), 4, label="standing")
    for k in range(1, 13):
        record(store, k)
    exported = store.export_json()
    assert exported["schema_version"] == SCHEMA_VERSION
    assert exported["counters"]["gestures"] == 12 and len(exported["gestures"]) == 12
    assert store.export_json() == exported  # deterministic
    text = json.dumps(exported, allow_nan=False)
    with KnowledgeStore(tmp_path / "other.db", robot_id="hubot-2") as other:
        other.import_json(json.loads(text))
        assert other.export_json() == exported
        assert other.integrity_check() == "ok"
        assert_memories_equal(other.load_gesture_memory(), store.load_gesture_memory())
        for a, b in zip(other.gestures(), store.gestures(), strict=True):
            assert (a.id, a.time, a.label, a.unit, a.error) == (
                b.id,
                b.time,
                b.label,
                b.unit,
                b.error,
            )
            for name in ("path", "trajectory", "hand_path"):
                assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), name
        assert other.stats()["gesture_units"] == store.stats()["gesture_units"]
        # The gesture counter continues where the exported robot stopped.
        assert record(other, 13) == record(store, 13) == 13


def test_import_checks_the_gesture_content(store: KnowledgeStore, db_path: Path) -> None:
    for k in range(1, 6):
        record(store, k)
    exported = store.export_json()
    before = snapshot(db_path)
    stored_units = {t["unit"] for t in exported["gesture_memory"]["trajectories"]}
    free_unit = min(set(range(UNITS)) - stored_units)  # no gesture of the log chose it

    def changed(edit: Callable[[dict[str, Any]], None]) -> dict[str, Any]:
        doc: dict[str, Any] = json.loads(json.dumps(exported))
        edit(doc)
        return doc

    cases: list[tuple[Callable[[dict[str, Any]], None], str]] = [
        (lambda d: d["gestures"][1].update(error=-2.0), r"gestures\[1\]\.error -2\.0: expected"),
        (lambda d: d["gestures"][2].update(path=[[1.0, 2.0, 3.0]]), r"gestures\[2\]\.path: shape"),
        (
            lambda d: d["gestures"][0].update(hand_path=[[0.0, 0.0, 0.0]]),
            r"gestures\[0\]\.hand_path: shape \(1, 3\), expected \(6, 3\)",
        ),
        (lambda d: d["gestures"][0].pop("unit"), r"gestures\[0\]: missing field 'unit'"),
        (
            lambda d: d["gesture_memory"]["snn"].update(weights=[[1.0, 2.0]]),
            r"gesture_memory\.snn\.weights: shape \(1, 2\), expected \(N, N",
        ),
        (
            lambda d: d["gesture_memory"]["som"].update(grid_shape=[2, 2]),
            r"gesture_memory\.som\.grid_shape \(2, 2\): 4 units, expected 9",
        ),
        (
            lambda d: d["gesture_memory"]["trajectories"][0].update(error=None),
            r"gesture_memory\.trajectories\[0\]\.error None",
        ),
        (lambda d: d.update(gesture_memory=None), r"gestures: 5 gestures but no gesture_memory"),
        (lambda d: d["counters"].update(strokes=3), r"counters: expected an object with"),
        # A unit's trajectory from a gesture of another unit, or from no gesture at all.
        (
            lambda d: d["gesture_memory"]["trajectories"][0].update(unit=free_unit),
            "contradict each other: FOREIGN KEY",
        ),
        (
            lambda d: d["gesture_memory"]["trajectories"][0].update(gesture_id=99),
            "contradict each other: FOREIGN KEY",
        ),
    ]
    for edit, match in cases:
        with pytest.raises(ValueError, match=match):
            store.import_json(changed(edit), replace=True)
    assert snapshot(db_path) == before
    store.import_json(exported, replace=True)
    assert store.export_json() == exported


def test_a_store_holding_only_gestures_is_not_empty_and_refuses_an_import(
    store: KnowledgeStore, tmp_path: Path
) -> None:
    with KnowledgeStore(tmp_path / "other.db") as other:
        other.start_trial(np.array([0.3, -0.2, 0.9]), 1)
        exported = other.export_json()
    record(store, 1)
    assert not store.is_empty()
    with pytest.raises(ImportRefusedError, match="gesture"):
        store.import_json(exported)
    assert store.gesture_count() == 1
    store.import_json(exported, replace=True)  # replace drops the gestures with the rest
    assert store.gesture_count() == 0 and store.load_gesture_memory() is None
    assert store.trial_count() == 1 and not store.is_empty()


def test_an_export_of_schema_version_1_is_refused_with_a_way_forward(
    store: KnowledgeStore, tmp_path: Path
) -> None:
    # What the v1 hubotd exported: today's document without the gesture keys. (A store opened
    # with MIGRATIONS[:1] writes v1 files, but its reads expect the current tables.)
    with KnowledgeStore(tmp_path / "other.db") as other:
        other.start_trial(np.array([0.3, -0.2, 0.9]), 1)
        exported = other.export_json()
    for key in ("gesture_memory", "gestures"):
        del exported[key]
    exported["schema_version"] = 1
    with pytest.raises(SchemaVersionError) as err:
        store.import_json(exported)
    assert str(err.value) == (
        f"the export is schema version 1, this database is schema version {SCHEMA_VERSION}; "
        "import it with "
        "the hubotd that wrote it, then open the database with this one to migrate it"
    )
    assert store.is_empty()


# ---------------------------------------------------------------------- migration from v1

#: The tables of schema version 1 but ``meta``, which every read-write open updates.
V1_TABLES = ("som", "som_units", "fsvf", "trials", "evaluations", "best_trajectories")


def table_rows(path: Path, tables: tuple[str, ...]) -> dict[str, list[Any]]:
    conn = sqlite3.connect(path)
    try:
        return {t: conn.execute(f"SELECT * FROM {t} ORDER BY 1").fetchall() for t in tables}
    finally:
        conn.close()


def test_a_v1_file_migrates_on_open_keeping_its_data(db_path: Path) -> None:
    rng = np.random.default_rng(5)
    som = SelfOrganizingMap.random(SOMParams(), rng)
    with KnowledgeStore(db_path, robot_id="old-robot", migrations=MIGRATIONS[:1]) as old:
        assert old.schema_version == 1
        trial = old.start_trial(np.array([0.3, -0.2, 0.9]), 4, label="standing")
        fsvf = StateValueFunction(FSVFParams())
        fsvf.update(rng.uniform(0.0, 0.5, (6, 3)), 3)
        write_old_evaluation(old, trial, 1, 3, rng.normal(size=(6, 4)), fsvf, 4)
        old.finish_trial(trial, 3, rng.normal(size=(6, 4)), som)
        created = old.meta()["created"]
    assert snapshot(db_path)[0] == 1
    v1_rows = table_rows(db_path, V1_TABLES)
    before = snapshot(db_path)

    # A viewer reads a migrated copy and leaves the file at version 1.
    with KnowledgeStore(db_path, readonly=True) as viewer:
        assert (viewer.file_version, viewer.schema_version) == (1, SCHEMA_VERSION)
        assert viewer.load_gesture_memory() is None and viewer.gesture_count() == 0
        assert viewer.trial_count() == 1
    assert snapshot(db_path) == before

    with KnowledgeStore(db_path) as s:
        assert (s.file_version, s.schema_version) == (1, SCHEMA_VERSION)
        after = s.export_json()
        t = s.trial(trial)
        assert t is not None and (t.status, t.best_score, t.label) == ("finished", 3, "standing")
        assert [e.score for e in s.evaluations(trial)] == [3]
        assert s.load_fsvf(4, FSVFParams()) is not None
        loaded = s.load_som(SOMParams())
        assert loaded is not None and loaded.reference.tobytes() == som.reference.tobytes()
        assert (s.meta()["robot_id"], s.meta()["created"]) == ("old-robot", created)
        assert (after["gesture_memory"], after["gestures"]) == (None, [])
        # Every v1 row is still there, unchanged (later steps may add columns after them).
        now_rows = table_rows(db_path, V1_TABLES)
        assert {
            t: [row[: len(old_row)] for row, old_row in zip(rows, v1_rows[t], strict=True)]
            for t, rows in now_rows.items()
        } == v1_rows
        # Gestures can be recorded in the migrated file.
        assert record(s, 1) == 1
        assert_memory_is_gesture(s.load_gesture_memory(), 1)
        assert s.integrity_check() == "ok"
    assert after["counters"] == {"trials": 1, "evaluations": 1, "ratings": 1}

    conn = sqlite3.connect(db_path)
    assert conn.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
    logged = conn.execute("SELECT version, name FROM schema_migrations").fetchall()
    assert logged == [(1, "initial schema"), (2, "gesture memory"), (3, "raters")]
    conn.close()
    with KnowledgeStore(db_path, readonly=True) as again:
        assert again.gesture_count() == 1 and again.trial_count() == 1
    # The v1 code now refuses the file instead of ignoring the gesture memory.
    with pytest.raises(SchemaVersionError, match=f"schema version {SCHEMA_VERSION} is newer"):
        KnowledgeStore(db_path, migrations=MIGRATIONS[:1])


# ---------------------------------------------------------------------- kill -9


CHILD = (
    """
from __future__ import annotations
import sys
from typing import Any
import numpy as np
from hubotd.knowledge.store import KnowledgeStore

"""
    + inspect.getsource(gesture_inputs)
    + """
store = KnowledgeStore(sys.argv[1], robot_id="gesture-crash-test")
k = store.gesture_count()
print(f"start {k}", flush=True)
while True:
    k += 1
    gid = store.record_gesture(**gesture_inputs(k))
    print(f"ack {gid} {k}", flush=True)
"""
)


def _reader(stream: IO[str], lines: queue.Queue[str]) -> None:
    # Drain the pipe on a thread: a full pipe would block the child's print, not its writes.
    for line in stream:
        lines.put(line.strip())


def run_and_kill(path: Path, round_: int, rng: random.Random) -> list[str]:
    """Start the writer, let it record for a random few hundred ms, SIGKILL it; its output."""
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]),
    }
    log = path.with_name(f"child-{round_}.log")
    with log.open("w") as stderr:
        child = subprocess.Popen(
            [sys.executable, "-c", CHILD, str(path)],
            cwd=REPO,
            env=env,
            stdout=subprocess.PIPE,
            stderr=stderr,
            text=True,
        )
    assert child.stdout is not None
    lines: queue.Queue[str] = queue.Queue()
    reader = threading.Thread(target=_reader, args=(child.stdout, lines), daemon=True)
    reader.start()
    out: list[str] = []
    try:
        # Wait for the first acknowledged gesture, so that the kill falls inside the loop.
        try:
            out.append(lines.get(timeout=20))
            out.append(lines.get(timeout=20))
        except queue.Empty:
            raise AssertionError(f"the writer never recorded: {out} {log.read_text()}") from None
        time.sleep(rng.uniform(0.05, 0.4))
        os.kill(child.pid, signal.SIGKILL)
        assert child.wait(timeout=10) == -signal.SIGKILL, log.read_text()
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    reader.join(timeout=5)
    child.stdout.close()
    while not lines.empty():
        out.append(lines.get())
    return out


def test_kill_9_at_random_moments_loses_no_acknowledged_gesture(tmp_path: Path) -> None:
    path = tmp_path / "knowledge.db"
    rng = random.Random(20040101)
    acked: set[int] = set()
    last_committed = 0
    for round_ in range(ROUNDS):
        out = run_and_kill(path, round_, rng)
        # The restarted writer continues after the last committed gesture: the one in flight
        # at the kill was rolled back whole, its id with it.
        assert out[0] == f"start {last_committed}", out[0]
        for line in out[1:]:
            word, gid, k = line.split()
            assert word == "ack" and gid == k, line  # record_gesture returned the id expected
            acked.add(int(gid))

        with KnowledgeStore(path, readonly=True) as viewer:
            assert viewer.integrity_check() == "ok"
            gestures = viewer.gestures()
            ids = [g.id for g in gestures]
            assert ids == list(range(1, len(ids) + 1))
            assert acked <= set(ids), f"round {round_}: acknowledged gestures lost"
            last_committed = ids[-1]
            assert last_committed >= max(acked)
            # Every row is whole: each gesture holds the arrays recorded under its id …
            for g in gestures:
                inputs = gesture_inputs(g.id)
                assert (g.unit, g.label, g.error) == (
                    inputs["unit"],
                    inputs["label"],
                    inputs["error"],
                )
                assert g.path.tobytes() == np.asarray(inputs["path_px"]).tobytes()
                assert g.trajectory.tobytes() == np.asarray(inputs["trajectory"]).tobytes()
            # … the SNN and SOM rows are those of the last committed gesture (so of the last
            # acknowledged one or a later one), written in the same transaction …
            memory = viewer.load_gesture_memory()
            assert_memory_is_gesture(memory, last_committed)
            assert memory is not None
            # … and each unit's trajectory is what the replacement rule gives over the log.
            expected = expected_trajectories(ids)
            assert {u: (t.gesture_id, t.error) for u, t in memory.trajectories.items()} == expected
            for unit, t in memory.trajectories.items():
                traj = np.asarray(gesture_inputs(t.gesture_id)["trajectory"])
                assert t.trajectory.tobytes() == traj.tobytes(), unit
            stats = viewer.stats()
            assert (stats["gestures"], stats["gesture_units"]) == (len(ids), len(expected))

    with KnowledgeStore(path) as reopened:
        assert reopened.integrity_check() == "ok"
        assert record(reopened, last_committed + 1) == last_committed + 1
    assert len(acked) >= ROUNDS, "the kills should land after real work"
