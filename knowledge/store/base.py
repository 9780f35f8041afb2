"""What every part of the store stands on: its attributes, its lock, the transactions every
public method runs in, and the run metadata.

:class:`StoreBase` is the common base of the parts (``opening``, ``trials``, ``models``,
``gestures``, ``exchange``); the package joins them into
:class:`~hubotd.knowledge.store.KnowledgeStore`, whose ``__init__`` (``opening``) sets the
attributes declared here.
"""

from __future__ import annotations

import contextlib
import json
import sqlite3
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from hubotd.knowledge.migrations import Migration
from hubotd.knowledge.store.errors import _DAMAGED_ADVICE, DamagedDatabaseError, KnowledgeStoreError


class StoreBase:
    """The state and the transactions shared by the parts of one knowledge store."""

    #: The database file, as given.
    path: Path
    readonly: bool
    #: The schema version this code's migrations build.
    schema_version: int
    #: The schema version the file had when it was opened (before any migration).
    file_version: int
    _migrations: tuple[Migration, ...]
    #: Serialises the public methods: the daemon's threads share one store.
    _lock: threading.RLock
    _closed: bool
    #: The ``sqlite_utils.Database`` on the file (or on a migrated copy in memory).
    _db: Any

    @contextlib.contextmanager
    def _write(self) -> Iterator[Any]:
        """One write transaction; sqlite-utils calls inside nest as savepoints.

        IMMEDIATE takes the write lock at BEGIN, so a second writer waits (busy timeout) at the
        start of a step instead of failing half-way through it.
        """
        conn = self._db.conn
        conn.execute("BEGIN IMMEDIATE")
        try:
            yield self._db
        except BaseException:
            if conn.in_transaction:
                conn.execute("ROLLBACK")
            raise
        try:
            conn.execute("COMMIT")
        except BaseException:
            # A failed COMMIT (disk full, I/O error) can leave the transaction open; the next
            # step must start clean, and this one counts as not done.
            if conn.in_transaction:
                conn.execute("ROLLBACK")
            raise

    @contextlib.contextmanager
    def _read(self) -> Iterator[Any]:
        """One read transaction: several SELECTs see one snapshot even while the daemon writes.

        A page SQLite cannot read ("database disk image is malformed", a file damaged since it
        was opened) is a :class:`DamagedDatabaseError` naming the file and what to do.
        """
        conn = self._db.conn
        try:
            conn.execute("BEGIN")
            try:
                yield self._db
            except BaseException:
                if conn.in_transaction:
                    with contextlib.suppress(sqlite3.Error):  # the first error is the one told
                        conn.execute("ROLLBACK")
                raise
            if conn.in_transaction:
                conn.execute("COMMIT")
        except sqlite3.DatabaseError as exc:
            # Corruption comes as the base class itself; its subclasses (locked, constraint,
            # I/O …) are other problems and stay what they are.
            if type(exc) is not sqlite3.DatabaseError:
                raise
            raise DamagedDatabaseError(f"{self.path}: damaged: {exc}; {_DAMAGED_ADVICE}") from None

    @contextlib.contextmanager
    def _locked(self) -> Iterator[None]:
        with self._lock:
            if self._closed:
                raise KnowledgeStoreError(f"{self.path}: the knowledge store is closed")
            yield

    def _check_writable(self) -> None:
        if self.readonly:
            raise KnowledgeStoreError(f"{self.path}: opened read-only")

    # ------------------------------------------------------------------ metadata

    def _meta_get(self, key: str) -> Any:
        rows = list(self._db.query("SELECT value FROM meta WHERE key = ?", [key]))
        return json.loads(rows[0]["value"]) if rows else None

    def _meta_set(self, key: str, value: Any) -> None:
        self._db["meta"].upsert({"key": key, "value": json.dumps(value)}, pk="key")

    def meta(self) -> dict[str, Any]:
        """Run metadata: ``created``, ``opened``, ``robot_id``, ``code_version`` and any set."""
        with self._locked(), self._read():
            return self._meta_all()

    def _meta_all(self) -> dict[str, Any]:
        rows = self._db.query("SELECT key, value FROM meta ORDER BY key")
        return {r["key"]: json.loads(r["value"]) for r in rows}

    def set_meta(self, key: str, value: Any) -> None:
        """Store a JSON-serialisable value under ``key`` (one transaction)."""
        if not isinstance(key, str) or not key:
            raise ValueError(f"meta key {key!r}: expected a non-empty string")
        json.dumps(value)  # refuse what cannot be stored before anything is written
        with self._locked():
            self._check_writable()
            with self._write():
                self._meta_set(key, value)
