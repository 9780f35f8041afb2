"""The knowledge database: schema versions and migrations, one transaction per step, exact arrays,
recovery of a trial a crash left running, export/import, and ``hubotd knowledge``."""

from __future__ import annotations

import argparse
import json
import sqlite3
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from hubotd.cli.hubotd import knowledge as knowledge_cli
from hubotd.knowledge.fsvf import StateValueFunction
from hubotd.knowledge.migrations import APPLICATION_ID, MIGRATIONS, SCHEMA_VERSION, Migration
from hubotd.knowledge.params import FSVFParams, SOMParams
from hubotd.knowledge.som import SelfOrganizingMap
from hubotd.knowledge.store import (
    EXPORT_FORMAT,
    EmptyDatabaseError,
    ImportRefusedError,
    KnowledgeStore,
    KnowledgeStoreError,
    SchemaVersionError,
)

SOM_PARAMS = SOMParams()
FSVF_PARAMS = FSVFParams()
TARGET = np.array([0.35, -0.2, 0.95])


# ---------------------------------------------------------------------- helpers


def own_db(store: KnowledgeStore) -> Any:
    """The store's own connection: these tests inject faults into the statements it runs."""
    return store._db  # noqa: SLF001 - white-box: faults are injected where the store writes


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


def learned_fsvf(rng: np.random.Generator) -> StateValueFunction:
    fsvf = StateValueFunction(FSVF_PARAMS)
    lo, hi = FSVF_PARAMS.workspace.lower_array, FSVF_PARAMS.workspace.upper_array
    for score in (3, 7, 1):
        fsvf.update(rng.uniform(lo, hi, (6, 3)), score)
    return fsvf


def fill(store: KnowledgeStore, seed: int = 0) -> dict[str, Any]:
    """Two finished trials (units 4 and 9), one running trial with a score."""
    rng = np.random.default_rng(seed)
    som = SelfOrganizingMap.random(SOM_PARAMS, rng)
    fsvf = learned_fsvf(rng)
    made: dict[str, Any] = {"trials": [], "som": som, "fsvf": fsvf}
    for unit, scores in ((4, (6, 2, 5)), (9, (8, 0))):
        t = store.start_trial(TARGET + rng.normal(0, 0.02, 3), unit, label="standing")
        for h, score in enumerate(scores, start=1):
            fsvf.update(rng.uniform(0.0, 0.5, (6, 3)), score)
            store.record_evaluation(
                t, h, score, rng.normal(size=(6, 4)), fsvf=fsvf, hand_path=rng.normal(size=(6, 3))
            )
        som.update(TARGET)
        best = rng.normal(size=(6, 4))
        store.finish_trial(t, min(scores), best, som)
        made["trials"].append(t)
        made[f"best{unit}"] = best
    t = store.start_trial(TARGET, 4)
    store.record_evaluation(t, 1, 4, rng.normal(size=(6, 4)))
    made["running"] = t
    return made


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


# ---------------------------------------------------------------------- schema and migrations


def test_a_new_file_gets_the_current_schema_wal_full_sync_and_foreign_keys(
    store: KnowledgeStore, db_path: Path
) -> None:
    conn = sqlite3.connect(db_path)
    assert conn.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
    assert conn.execute("PRAGMA application_id").fetchone()[0] == APPLICATION_ID
    assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    logged = conn.execute("SELECT version, name FROM schema_migrations").fetchall()
    assert logged == [(m.version, m.name) for m in MIGRATIONS]
    conn.close()
    own = own_db(store).conn
    assert own.execute("PRAGMA synchronous").fetchone()[0] == 2  # FULL
    assert own.execute("PRAGMA foreign_keys").fetchone()[0] == 1
    meta = store.meta()
    assert meta["robot_id"] == "hubot-test" and meta["created"] and meta["code_version"]
    assert store.stats()["trials"] == 0 and store.integrity_check() == "ok"


def test_an_empty_existing_file_is_refused_unless_allowed_then_migrated_from_zero(
    db_path: Path,
) -> None:
    db_path.write_bytes(b"")  # a truncated copy looks like this: no silent new store in it
    with pytest.raises(EmptyDatabaseError, match=r"the file is empty \(0 bytes\)") as err:
        KnowledgeStore(db_path)
    assert str(err.value).startswith(f"{db_path}: ") and "restore it from a backup" in str(
        err.value
    )
    assert db_path.read_bytes() == b""
    assert sorted(p.name for p in db_path.parent.iterdir()) == [db_path.name]
    with KnowledgeStore(db_path, allow_empty=True) as s:
        assert s.file_version == 0 and s.schema_version == SCHEMA_VERSION
    assert snapshot(db_path)[0] == SCHEMA_VERSION


def test_a_new_file_appears_whole_never_empty(db_path: Path) -> None:
    """The store writes a new file's first page under a private name and links it into place,
    so no moment exists at which the database's name holds a zero-length file."""
    with KnowledgeStore(db_path) as s:
        assert s.file_version == 0 and s.stats()["trials"] == 0
    assert db_path.read_bytes()[:16] == b"SQLite format 3\x00"
    assert sorted(p.name for p in db_path.parent.iterdir()) == [db_path.name]  # no scratch
    with KnowledgeStore(db_path) as s:  # and an existing one is opened as it is
        assert s.file_version == SCHEMA_VERSION


def _future_placeholder(db: Any) -> None:
    # Not "gestures": migration 2 created that table; a future step adds its own.
    db.execute("CREATE TABLE future_things (id INTEGER PRIMARY KEY, name TEXT NOT NULL) STRICT")
    db.execute("ALTER TABLE trials ADD COLUMN future_id INTEGER REFERENCES future_things (id)")


#: A step after the last real one, so that these tests stay right as real steps are added.
NEXT = SCHEMA_VERSION + 1
FAKE_NEXT = (*MIGRATIONS, Migration(NEXT, "future step placeholder", _future_placeholder))


def test_a_current_file_is_migrated_by_a_new_step_keeping_its_data(
    store: KnowledgeStore, db_path: Path
) -> None:
    made = fill(store)
    store.abort_trial(made["running"])  # else the reopen would abort it and change its row
    before = store.export_json()
    store.close()
    with KnowledgeStore(db_path, migrations=FAKE_NEXT) as s:
        assert (s.file_version, s.schema_version) == (SCHEMA_VERSION, NEXT)
        after = s.export_json()
        assert s.stats()["schema_version"] == NEXT
        s.start_trial(TARGET, 3)  # the old API still works on the migrated file
    conn = sqlite3.connect(db_path)
    assert conn.execute("PRAGMA user_version").fetchone()[0] == NEXT
    logged = [r[0] for r in conn.execute("SELECT version FROM schema_migrations")]
    assert logged == list(range(1, NEXT + 1))
    assert conn.execute("SELECT future_id FROM trials").fetchall()[0] == (None,)
    conn.close()
    # Every row survived the migration unchanged.
    assert after["schema_version"] == NEXT
    assert {k: v for k, v in after.items() if k not in ("schema_version", "meta")} == {
        k: v for k, v in before.items() if k not in ("schema_version", "meta")
    }
    assert made["running"] in [t["id"] for t in after["trials"]]


def test_all_pending_steps_run_from_version_zero(db_path: Path) -> None:
    with KnowledgeStore(db_path, migrations=FAKE_NEXT) as s:
        assert (s.file_version, s.schema_version) == (0, NEXT)
    assert snapshot(db_path)[0] == NEXT


def test_a_failing_step_leaves_the_file_at_its_old_version(
    store: KnowledgeStore, db_path: Path
) -> None:
    fill(store)
    store.close()
    before = snapshot(db_path)

    def broken(db: Any) -> None:
        _future_placeholder(db)  # half of the step is done when it fails
        raise RuntimeError(f"step {NEXT} failed")

    with pytest.raises(RuntimeError, match=f"step {NEXT} failed"):
        KnowledgeStore(db_path, migrations=(*MIGRATIONS, Migration(NEXT, "broken", broken)))
    assert snapshot(db_path) == before
    with KnowledgeStore(db_path) as s:
        assert s.integrity_check() == "ok" and s.file_version == SCHEMA_VERSION


def test_a_file_newer_than_the_code_is_refused_naming_both_versions(db_path: Path) -> None:
    KnowledgeStore(db_path, migrations=FAKE_NEXT).close()
    before = snapshot(db_path)
    for readonly in (False, True):
        with pytest.raises(SchemaVersionError) as err:
            KnowledgeStore(db_path, readonly=readonly)
        message = str(err.value)
        assert str(db_path) in message
        assert f"schema version {NEXT}" in message
        assert f"schema version {SCHEMA_VERSION}" in message
    assert snapshot(db_path) == before


def test_migrations_must_be_numbered_from_one() -> None:
    with pytest.raises(ValueError, match="expected 1, 2"):
        KnowledgeStore(":memory:", migrations=(Migration(2, "x", _future_placeholder),))


def test_a_read_only_open_of_an_older_file_reads_a_migrated_copy(
    store: KnowledgeStore, db_path: Path
) -> None:
    fill(store)
    store.close()
    before = snapshot(db_path)
    with KnowledgeStore(db_path, readonly=True, migrations=FAKE_NEXT) as s:
        assert (s.file_version, s.schema_version) == (SCHEMA_VERSION, NEXT)
        assert s.export_json()["schema_version"] == NEXT and s.trial_count() == 3
    assert snapshot(db_path) == before


@pytest.mark.parametrize(
    ("content", "problem"),
    [(b"this is a text file, not SQLite\n" * 200, "not a usable database"), (None, "schema")],
)
def test_other_files_are_refused(db_path: Path, content: bytes | None, problem: str) -> None:
    if content is None:
        conn = sqlite3.connect(db_path)
        conn.execute("CREATE TABLE other_app (x)")
        conn.commit()
        conn.close()
    else:
        db_path.write_bytes(content)
    before = db_path.read_bytes()
    with pytest.raises(KnowledgeStoreError, match=problem) as err:
        KnowledgeStore(db_path)
    assert str(db_path) in str(err.value)
    assert db_path.read_bytes() == before


def test_read_only_refuses_a_missing_file_and_writes(db_path: Path) -> None:
    with pytest.raises(KnowledgeStoreError, match="no such knowledge database"):
        KnowledgeStore(db_path, readonly=True)
    KnowledgeStore(db_path).close()
    with KnowledgeStore(db_path, readonly=True) as s, pytest.raises(KnowledgeStoreError):
        s.start_trial(TARGET, 0)


# ---------------------------------------------------------------------- one transaction per step


def _write_steps(store: KnowledgeStore) -> list[tuple[str, Callable[[], object]]]:
    """Every write method, called so that it writes several rows of several tables."""
    rng = np.random.default_rng(7)
    made = fill(store)
    running = made["running"]
    som = made["som"]
    export = store.export_json()
    to_abort = store.start_trial(TARGET, 1)
    return [
        ("start_trial", lambda: store.start_trial(TARGET, 5, label="seated")),
        (
            "record_evaluation",
            lambda: store.record_evaluation(
                running,
                2,
                3,
                rng.normal(size=(6, 4)),
                fsvf_unit=4,
                fsvf=learned_fsvf(rng),
                hand_path=rng.normal(size=(6, 3)),
            ),
        ),
        ("finish_trial", lambda: store.finish_trial(running, 1, rng.normal(size=(6, 4)), som)),
        ("abort_trial", lambda: store.abort_trial(to_abort)),
        ("set_meta", lambda: store.set_meta("note", {"x": 1})),
        ("import_json", lambda: store.import_json(export, replace=True)),
    ]


def test_a_fault_at_any_statement_of_any_write_leaves_the_database_unchanged(
    tmp_path: Path,
) -> None:
    path = tmp_path / "k.db"
    store = KnowledgeStore(path)
    real_execute = own_db(store).execute
    for name, step in _write_steps(store):
        k = 0
        while True:
            before = snapshot(path)
            count = fail_at_statement(store, k)
            try:
                step()
            except InjectedFault:
                assert snapshot(path) == before, f"{name}: statement {k} left a partial write"
                assert not own_db(store).conn.in_transaction
                k += 1
                continue
            finally:
                own_db(store).execute = real_execute
            assert count() == k, name  # succeeded only once the fault lay past its last statement
            assert snapshot(path) != before, f"{name} wrote nothing"
            break
        assert k >= 2, f"{name}: only {k} statements; the test would prove little"
    assert store.integrity_check() == "ok"
    store.close()


@pytest.mark.parametrize("bad", [-1, 10, 3.0, "3", True, None, 2**70])
def test_a_bad_score_is_refused_naming_it_and_writes_nothing(
    store: KnowledgeStore, db_path: Path, bad: Any
) -> None:
    made = fill(store)
    before = snapshot(db_path)
    with pytest.raises(ValueError) as err:
        store.record_evaluation(made["running"], 2, bad, np.zeros((6, 4)), fsvf=made["fsvf"])
    assert repr(bad) in str(err.value) and "0" in str(err.value) and "9" in str(err.value)
    with pytest.raises(ValueError, match=r"best score .* expected an integer 0"):
        store.finish_trial(made["running"], bad, np.zeros((6, 4)), made["som"])
    assert snapshot(db_path) == before


def test_a_failing_array_writes_nothing(store: KnowledgeStore, db_path: Path) -> None:
    made = fill(store)
    before = snapshot(db_path)
    running = made["running"]

    class BrokenFSVF(StateValueFunction):
        def to_arrays(self) -> dict[str, Any]:
            arrays = super().to_arrays()
            arrays["weights"][3, 3, 3] = np.nan
            return arrays

    with pytest.raises(ValueError, match="FSVF weights: holds NaN"):
        store.record_evaluation(running, 2, 3, np.zeros((6, 4)), fsvf=BrokenFSVF(FSVF_PARAMS))
    with pytest.raises(ValueError, match="displayed trajectory: shape"):
        store.record_evaluation(running, 2, 3, np.zeros(24))
    with pytest.raises(ValueError, match="hand path: shape"):
        store.record_evaluation(running, 2, 3, np.zeros((6, 4)), hand_path=np.zeros((6, 2)))
    with pytest.raises(ValueError, match="SOM reference vectors: holds NaN"):
        som = made["som"]
        som.reference[0, 0] = np.inf
        store.finish_trial(running, 1, np.zeros((6, 4)), som)
    assert snapshot(db_path) == before


def test_stale_and_repeated_scores_are_refused(store: KnowledgeStore, db_path: Path) -> None:
    made = fill(store)
    before = snapshot(db_path)
    finished = made["trials"][0]
    with pytest.raises(ValueError, match=f"trial {finished}: finished, not running"):
        store.record_evaluation(finished, 4, 3, np.zeros((6, 4)))
    with pytest.raises(ValueError, match="h=1 is already recorded"):
        store.record_evaluation(made["running"], 1, 3, np.zeros((6, 4)))
    with pytest.raises(ValueError, match="trial 999: no such trial"):
        store.record_evaluation(999, 1, 3, np.zeros((6, 4)))
    with pytest.raises(ValueError, match="not running"):
        store.finish_trial(finished, 0, np.zeros((6, 4)), made["som"])
    assert snapshot(db_path) == before


# ---------------------------------------------------------------------- contents


def test_evaluations_update_the_trial_and_the_units_fsvf(store: KnowledgeStore) -> None:
    rng = np.random.default_rng(3)
    t = store.start_trial(TARGET, 6, label="seated")
    fsvf = StateValueFunction(FSVF_PARAMS)
    for h, score in enumerate((5, 2, 7), start=1):
        fsvf.update(rng.uniform(0.0, 0.5, (6, 3)), score)
        store.record_evaluation(t, h, score, rng.normal(size=(6, 4)), fsvf=fsvf)
    trial = store.trial(t)
    assert trial is not None
    assert (trial.status, trial.evaluations, trial.best_score, trial.label) == (
        "running",
        3,
        2,
        "seated",
    )
    np.testing.assert_array_equal(trial.target, TARGET)
    assert [e.score for e in store.evaluations(t)] == [5, 2, 7]
    assert all(e.fsvf_unit == 6 for e in store.evaluations(t))
    loaded = store.load_fsvf(6, FSVF_PARAMS)
    assert loaded is not None and np.array_equal(loaded.weights, fsvf.weights)
    assert store.load_fsvf(5, FSVF_PARAMS) is None
    assert (store.trial_count(), store.evaluation_count()) == (1, 3)


@pytest.mark.parametrize(
    ("rule", "expected"),
    [("better", (True, False, False, True)), ("latest", (True, True, True, True))],
)
def test_the_stored_trajectory_follows_the_replace_rule(
    store: KnowledgeStore, rule: str, expected: tuple[bool, ...]
) -> None:
    rng = np.random.default_rng(4)
    som = SelfOrganizingMap.random(SOM_PARAMS, rng)
    assert store.best_trajectory(2) is None and store.load_som(SOM_PARAMS) is None
    kept = None
    for score, expect_replaced in zip((5, 7, 5, 1), expected, strict=True):
        t = store.start_trial(TARGET, 2)
        traj = rng.normal(size=(6, 4))
        assert store.finish_trial(t, score, traj, som, replace=rule) is expect_replaced
        if expect_replaced:
            kept = (traj, score, t)
    best = store.best_trajectory(2)
    assert best is not None and kept is not None
    np.testing.assert_array_equal(best.trajectory, kept[0])
    assert (best.score, best.trial_id) == kept[1:]


def test_a_som_on_another_grid_is_refused_on_load(store: KnowledgeStore) -> None:
    som = SelfOrganizingMap.random(SOM_PARAMS, np.random.default_rng(0))
    store.finish_trial(store.start_trial(TARGET, 0), 3, np.zeros((6, 4)), som)
    with pytest.raises(ValueError, match="replace 'sometimes'"):
        store.finish_trial(store.start_trial(TARGET, 0), 3, np.zeros((6, 4)), som,
                           replace="sometimes")  # fmt: skip
    with pytest.raises(ValueError, match=r"grid \(3, 4, 3\).*\(2, 2, 2\)"):
        store.load_som(SOMParams(grid_shape=(2, 2, 2)))


finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@settings(
    max_examples=25,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(
    trajectory=arrays(np.float64, (6, 4), elements=finite),
    weights=arrays(np.float64, (7, 7, 7), elements=finite),
    reference=arrays(np.float64, (36, 3), elements=finite),
    updates=st.integers(0, 2**62),
)
def test_arrays_round_trip_bit_exactly_through_the_file_and_json(
    store: KnowledgeStore,
    trajectory: np.ndarray[Any, Any],
    weights: np.ndarray[Any, Any],
    reference: np.ndarray[Any, Any],
    updates: int,
) -> None:
    som = SelfOrganizingMap(SOM_PARAMS, reference, updates)
    fsvf = StateValueFunction(FSVF_PARAMS, weights=weights)
    t = store.start_trial(reference[0], 11)
    store.record_evaluation(t, 1, 0, trajectory, fsvf=fsvf, hand_path=reference[:6])
    store.finish_trial(t, 0, trajectory, som)  # 0 is always at least as good: replaced or tied

    loaded_som = store.load_som(SOM_PARAMS)
    loaded_fsvf = store.load_fsvf(11, FSVF_PARAMS)
    evaluation = store.evaluations(t)[0]
    assert loaded_som is not None and loaded_fsvf is not None
    assert loaded_som.reference.tobytes() == reference.tobytes()
    assert loaded_som.updates == updates
    for name, arr in fsvf.to_arrays().items():
        assert loaded_fsvf.to_arrays()[name].tobytes() == arr.tobytes(), name
    assert evaluation.trajectory.tobytes() == trajectory.tobytes()
    assert evaluation.hand_path is not None
    assert evaluation.hand_path.tobytes() == reference[:6].tobytes()
    trial = store.trial(t)
    assert trial is not None and trial.target.tobytes() == reference[0].tobytes()

    exported = json.loads(json.dumps(store.export_json(), allow_nan=False))
    last = next(e for e in exported["evaluations"] if e["trial_id"] == t)
    assert np.array(last["trajectory"]).tobytes() == trajectory.tobytes()
    assert np.array(exported["som"]["units"][5]["reference"]).tobytes() == reference[5].tobytes()


# ---------------------------------------------------------------------- crash recovery at open


def test_a_trial_left_running_is_aborted_at_the_next_open_keeping_its_scores(
    store: KnowledgeStore, db_path: Path
) -> None:
    made = fill(store)
    running = made["running"]
    store.close()  # what a crash leaves: the committed rows, the trial still 'running'

    with KnowledgeStore(db_path, readonly=True) as viewer:
        trial = viewer.trial(running)
        assert trial is not None and trial.status == "running"  # a viewer changes nothing
    with KnowledgeStore(db_path) as reopened:
        trial = reopened.trial(running)
        assert trial is not None
        assert (trial.status, trial.evaluations, trial.best_score) == ("aborted", 1, 4)
        assert trial.finished is not None
        assert [e.score for e in reopened.evaluations(running)] == [4]
        with pytest.raises(ValueError, match="aborted, not running"):
            reopened.record_evaluation(running, 2, 3, np.zeros((6, 4)))
        # The life-time learning continues: counter, SOM, FSVFs, trajectories.
        assert reopened.start_trial(TARGET, 4) == running + 1
        som = reopened.load_som(SOM_PARAMS)
        assert som is not None and np.array_equal(som.reference, made["som"].reference)
        assert som.updates == made["som"].updates
        best = reopened.best_trajectory(9)
        assert best is not None and np.array_equal(best.trajectory, made["best9"])
        fsvf = reopened.load_fsvf(9, FSVF_PARAMS)
        assert fsvf is not None


def test_a_reader_sees_committed_steps_while_the_writer_is_open(
    store: KnowledgeStore, db_path: Path
) -> None:
    fill(store)
    with KnowledgeStore(db_path, readonly=True) as viewer:
        assert viewer.trial_count() == 3
        store.start_trial(TARGET, 0)
        assert viewer.trial_count() == 4
        assert viewer.integrity_check() == "ok"


def test_a_closed_store_refuses_use(store: KnowledgeStore) -> None:
    store.close()
    store.close()
    with pytest.raises(KnowledgeStoreError, match="closed"):
        store.trial_count()


# ---------------------------------------------------------------------- export / import


def test_export_import_round_trip_is_exact_and_continues_the_counters(
    store: KnowledgeStore, tmp_path: Path
) -> None:
    made = fill(store)
    exported = store.export_json()
    assert exported["format"] == EXPORT_FORMAT and exported["schema_version"] == SCHEMA_VERSION
    assert store.export_json() == exported  # deterministic
    text = json.dumps(exported, allow_nan=False)
    with KnowledgeStore(tmp_path / "other.db", robot_id="hubot-2") as other:
        other.import_json(json.loads(text))
        assert other.export_json() == exported
        assert other.integrity_check() == "ok"
        best = other.best_trajectory(4)
        assert best is not None and best.trajectory.tobytes() == made["best4"].tobytes()
        assert other.start_trial(TARGET, 0) == store.start_trial(TARGET, 0)


def test_import_refuses_another_schema_version_and_a_non_empty_database(
    store: KnowledgeStore, db_path: Path, tmp_path: Path
) -> None:
    fill(store)
    exported = store.export_json()
    before = snapshot(db_path)
    with pytest.raises(
        SchemaVersionError, match=rf"schema version 7.*schema version {SCHEMA_VERSION}"
    ):
        store.import_json({**exported, "schema_version": 7}, replace=True)
    with pytest.raises(ImportRefusedError, match="already holds knowledge"):
        store.import_json(exported)
    with pytest.raises(ValueError, match="not a knowledge export"):
        store.import_json({"trials": []}, replace=True)
    bad_score = json.loads(json.dumps(exported))
    bad_score["evaluations"][1]["score"] = 12
    with pytest.raises(ValueError, match=r"evaluations\[1\]\.score 12"):
        store.import_json(bad_score, replace=True)
    orphan = json.loads(json.dumps(exported))
    orphan["evaluations"][0]["trial_id"] = 555
    with pytest.raises(ValueError, match="FOREIGN KEY"):
        store.import_json(orphan, replace=True)
    assert snapshot(db_path) == before
    store.import_json(exported, replace=True)
    assert store.export_json() == exported


# ---------------------------------------------------------------------- hubotd knowledge


def run_cli(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="hubotd")
    knowledge_cli.add_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["knowledge", *argv])
    return int(args.handler(args))


def test_show_json_prints_the_counts(
    store: KnowledgeStore, db_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    made = fill(store)
    assert run_cli(["show", "--json", "--db", str(db_path)]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert (doc["trials"], doc["evaluations"]) == (3, 6)
    assert doc["schema_version"] == SCHEMA_VERSION and doc["meta"]["robot_id"] == "hubot-test"
    units = {u["unit"]: u for u in doc["units"]}
    assert units[4]["best_score"] == 2 and units[4]["trials"] == 2
    assert np.array_equal(np.array(units[9]["trajectory"]), made["best9"])
    assert len(doc["units"]) == SOM_PARAMS.units

    assert run_cli(["show", "--db", str(db_path)]) == 0
    out = capsys.readouterr().out
    assert "trials: 3 (2 finished, 0 aborted, 1 running)" in out and "evaluations: 6" in out


def test_export_then_import_through_the_cli(
    store: KnowledgeStore, db_path: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    fill(store)
    out = tmp_path / "backup.json"
    assert run_cli(["export", "--db", str(db_path), "--out", str(out)]) == 0
    assert run_cli(["export", "--db", str(db_path)]) == 0
    assert json.loads(capsys.readouterr().out) == json.loads(out.read_text())

    copy = tmp_path / "copy.db"
    assert run_cli(["import", "--db", str(copy), str(out)]) == 0
    with KnowledgeStore(copy, readonly=True) as s:
        assert s.export_json() == json.loads(out.read_text())
    capsys.readouterr()

    assert run_cli(["import", "--db", str(copy), str(out)]) == 2
    err = capsys.readouterr().err
    assert str(copy) in err and "already holds knowledge" in err and "--replace" in err
    assert run_cli(["import", "--db", str(copy), "--replace", str(out)]) == 0


def test_cli_refusals_name_the_file_and_the_problem(
    store: KnowledgeStore, db_path: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    fill(store)
    data = store.export_json()
    other_version = tmp_path / "v9.json"
    other_version.write_text(json.dumps({**data, "schema_version": 9}))
    target = tmp_path / "new.db"
    assert run_cli(["import", "--db", str(target), str(other_version)]) == 2
    err = capsys.readouterr().err
    assert str(other_version) in err and "schema version 9" in err
    assert f"schema version {SCHEMA_VERSION}" in err

    garbage = tmp_path / "garbage.json"
    garbage.write_text("{not json")
    assert run_cli(["import", "--db", str(target), str(garbage)]) == 2
    assert "not JSON" in capsys.readouterr().err

    missing = tmp_path / "missing.db"
    assert run_cli(["show", "--db", str(missing)]) == 1
    assert str(missing) in capsys.readouterr().err
    assert not missing.exists()

    newer = tmp_path / "newer.db"
    KnowledgeStore(newer, migrations=FAKE_NEXT).close()
    assert run_cli(["show", "--json", "--db", str(newer)]) == 2
    assert "newer than this hubotd" in capsys.readouterr().err


def test_the_knowledge_command_needs_a_subcommand(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        run_cli([])
    assert exit_info.value.code == 2
    assert "SUBCOMMAND" in capsys.readouterr().err
