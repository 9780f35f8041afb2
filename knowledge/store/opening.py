"""Opening and closing a knowledge database file, and the checks in between.

A read-write open first checks the place (:func:`~hubotd.knowledge.store.lock.location_problem`),
creates a missing file whole, and looks at an existing one through a connection that cannot
write: an empty, foreign, newer, malformed or damaged file is refused and left as it was. Then it
locks the file's inode for a writer that holds the :class:`~hubotd.knowledge.store.lock.WriterLock`,
switches to WAL, runs the migrations (``knowledge/migrations.py``) and marks the trials a crash
left running as aborted. A read-only open migrates a private copy of an older file in memory.
"""

from __future__ import annotations

import contextlib
import errno
import os
import sqlite3
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Self
from urllib.parse import quote

import sqlite_utils

from hubotd.knowledge.migrations import (
    APPLICATION_ID,
    MIGRATIONS,
    MIN_SQLITE_VERSION,
    Migration,
    check_migrations,
    migrate,
)
from hubotd.knowledge.store.base import StoreBase
from hubotd.knowledge.store.errors import (
    _DAMAGED_ADVICE,
    DamagedDatabaseError,
    EmptyDatabaseError,
    KnowledgeStoreError,
    SchemaVersionError,
)
from hubotd.knowledge.store.lock import WriterLock, _os_words, location_problem
from hubotd.knowledge.store.values import _default_code_version, _utc_now

#: At most this many of integrity_check's findings are collected (the message shows the first).
_INTEGRITY_PROBLEMS = 20


class Opening(StoreBase):
    """The store's life: ``__init__`` opens the file (read-write or read-only), :meth:`close`
    closes it; :meth:`integrity_check` checks it while it is open."""

    def __init__(
        self,
        path: str | Path,
        *,
        readonly: bool = False,
        robot_id: str | None = None,
        code_version: str | None = None,
        migrations: Sequence[Migration] = MIGRATIONS,
        busy_timeout_s: float = 5.0,
        allow_empty: bool = False,
    ) -> None:
        if sqlite3.sqlite_version_info < MIN_SQLITE_VERSION:
            need = ".".join(map(str, MIN_SQLITE_VERSION))
            raise KnowledgeStoreError(
                f"SQLite {sqlite3.sqlite_version} is too old for the knowledge database "
                f"(needs {need} or later for STRICT tables)"
            )
        self.path = Path(path)
        self.readonly = readonly
        self.schema_version = check_migrations(migrations)
        self._migrations = tuple(migrations)
        self._lock = threading.RLock()
        self._closed = False
        #: The schema version the file had when it was opened (before any migration).
        self.file_version = 0
        on_disk = str(path) != ":memory:"
        if not readonly and on_disk:
            # Before SQLite creates anything: its own "unable to open database file" does not
            # say that the directory is the problem.
            problem = location_problem(self.path)
            if problem is not None:
                raise KnowledgeStoreError(problem)
            if not os.path.lexists(os.path.realpath(self.path)):
                self._create_file()
            self._refuse_unusable(allow_empty)
        conn = None
        try:
            conn = self._connect(busy_timeout_s)
            # Plugins could change the connection behind our back; none are wanted here.
            self._db: Any = sqlite_utils.Database(conn, execute_plugins=False)
        except sqlite3.Error as exc:
            if conn is not None:
                conn.close()
            raise KnowledgeStoreError(f"{self.path}: cannot open the database: {exc}") from None
        try:
            if not readonly and on_disk:
                # A writer's lock covers every name of the file from here on (hard links).
                WriterLock.lock_created(self.path)
            if readonly:
                self._open_readonly()
            else:
                self._open_readwrite(robot_id, code_version)
        except sqlite3.DatabaseError as exc:
            self._db.close()
            raise KnowledgeStoreError(f"{self.path}: not a usable database: {exc}") from None
        except BaseException:
            self._db.close()
            raise

    # ------------------------------------------------------------------ opening

    def _connect(self, busy_timeout_s: float) -> sqlite3.Connection:
        if self.readonly:
            if not self.path.is_file():
                raise KnowledgeStoreError(f"{self.path}: no such knowledge database")
            uri = f"file:{quote(str(self.path.resolve()))}?mode=ro"
            return sqlite3.connect(uri, uri=True, timeout=busy_timeout_s, check_same_thread=False)
        return sqlite3.connect(self.path, timeout=busy_timeout_s, check_same_thread=False)

    def _create_file(self) -> None:
        """Create the missing database file whole: a valid SQLite file (its header carrying
        the application id, schema version 0) appears under its name at once.

        SQLite would create a zero-length file and write its first page a moment later, and a
        crash or a power cut in between would leave an empty file, which the next open refuses
        as a truncated database. So the first page is written (and synced) to a private name
        in the same directory and hard-linked into place, which never replaces a file another
        writer may have created meanwhile; the migrations then run as for any version-0 file.
        """
        real = Path(os.path.realpath(self.path))
        scratch = real.with_name(f".{real.name}.{os.getpid()}.{threading.get_ident()}.new")
        try:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(scratch)  # left by a crash of this very process id
            conn = sqlite3.connect(scratch)
            try:
                conn.execute("PRAGMA synchronous = FULL")
                conn.execute(f"PRAGMA application_id = {APPLICATION_ID}")  # writes page 1
                conn.commit()
            finally:
                conn.close()
            try:
                os.link(scratch, real)
            except FileExistsError:
                pass  # another writer made it first: it is checked as any existing file
            except OSError as exc:
                if exc.errno not in (errno.EPERM, errno.ENOTSUP, errno.EOPNOTSUPP, errno.EMLINK):
                    raise
                if not os.path.lexists(real):  # a file system without hard links
                    os.rename(scratch, real)
            _fsync_directory(real.parent)
        except (OSError, sqlite3.Error) as exc:
            words = _os_words(exc) if isinstance(exc, OSError) else str(exc)
            raise KnowledgeStoreError(f"{self.path}: cannot create it: {words}") from None
        finally:
            with contextlib.suppress(OSError):
                os.unlink(scratch)

    def _refuse_unusable(self, allow_empty: bool) -> None:
        """Refuse an existing file a writer must not open, reading it without writing anything.

        Only SQLite opens the file, read-only: ``immutable`` when no log is beside it (so it
        creates no ``-wal`` or ``-shm`` file either), plain read-only when a writer that died
        left a log, whose committed transactions are part of the database and are checked too
        (that reads the log and may rebuild its index, ``-shm``, never the database file: a
        read-only connection never checkpoints). In order: zero length, the SQLite header (a
        file SQLite calls "not a database"), the application id and schema version, the tables
        of that version, then ``PRAGMA integrity_check`` over every page and index (0.7 s for a
        43 MB file read from disk, 0.04 s from the page cache; ``quick_check`` saved only 5-20 %
        of that, and it skips the check that each index matches its table).
        """
        # Only SQLite opens the file here: closing any other descriptor of it would drop every
        # POSIX lock this process holds on it, those of another connection's included.
        real = os.path.realpath(self.path)
        try:
            size = os.stat(real).st_size
        except OSError as exc:
            raise KnowledgeStoreError(f"{self.path}: cannot read it: {_os_words(exc)}") from None
        if size == 0:
            if allow_empty:
                return  # a new store starts in it, as asked
            raise EmptyDatabaseError(
                f"{self.path}: the file is empty (0 bytes), not a knowledge database; left as "
                "it was: restore it from a backup if it should hold the robot's knowledge, or "
                "remove it to start a new store there"
            )
        wal = f"{real}-wal"
        has_log = os.path.exists(wal) and os.path.getsize(wal) > 0
        uri = f"file:{quote(real)}?mode=ro" + ("" if has_log else "&immutable=1")
        try:
            conn = sqlite3.connect(uri, uri=True, check_same_thread=False)
        except sqlite3.Error as exc:
            raise KnowledgeStoreError(f"{self.path}: cannot read it: {exc}") from None
        try:
            self._check_schema(self._check_version(conn), conn)
            rows = conn.execute(f"PRAGMA integrity_check({_INTEGRITY_PROBLEMS})").fetchall()
        except sqlite3.DatabaseError as exc:
            if exc.sqlite_errorcode == sqlite3.SQLITE_NOTADB:
                raise KnowledgeStoreError(
                    f"{self.path}: not a usable database: not an SQLite file (it does not start "
                    "with the SQLite header), so not a hubotd knowledge database; left as it was"
                ) from None
            if isinstance(exc, sqlite3.OperationalError):  # locked, I/O error: not the content
                raise KnowledgeStoreError(f"{self.path}: cannot read it: {exc}") from None
            raise DamagedDatabaseError(f"{self.path}: damaged: {exc}; {_DAMAGED_ADVICE}") from None
        finally:
            conn.close()
        problems = [
            line.strip()
            for (text,) in rows
            for line in str(text).splitlines()
            if line.strip() and not line.startswith("*** in database")
        ]
        if problems != ["ok"]:
            many = "or more " if len(problems) >= _INTEGRITY_PROBLEMS else ""
            count = f"{len(problems)} {many}problem{'s' if len(problems) != 1 else ''}"
            raise DamagedDatabaseError(
                f"{self.path}: damaged: SQLite's integrity check found {count} (the first: "
                f"{problems[0]}); {_DAMAGED_ADVICE}"
            )

    def _open_readwrite(self, robot_id: str | None, code_version: str | None) -> None:
        db = self._db
        # The file was checked read-only (_refuse_unusable) before this connection opened it;
        # the version is read again before the first write: switching to WAL rewrites the
        # file's header (bytes 18-19), so it is the first write.
        self._check_version()
        # Per connection, and they cannot change inside a transaction: set them first.
        db.execute("PRAGMA foreign_keys = ON")
        db.enable_wal()
        if db.journal_mode != "wal":
            raise KnowledgeStoreError(
                f"{self.path}: SQLite refused WAL mode (journal_mode is {db.journal_mode!r}); "
                "put the database on a local file system"
            )
        # FULL: in WAL mode NORMAL syncs the log only at checkpoints, so a commit that returned
        # (a score acknowledged to the evaluator) could still vanish in a power cut. FULL
        # fsyncs the log at every commit; one fsync per human score costs nothing noticeable.
        db.execute("PRAGMA synchronous = FULL")
        now = _utc_now()
        with self._write():
            # Read the version again inside the write lock: two processes opening one old
            # file at once must not both migrate it.
            found = self._check_version()
            migrate(db, self._migrations, found, now)
            if self._meta_get("created") is None:
                self._meta_set("created", now)
            if robot_id is not None:
                self._meta_set("robot_id", robot_id)
            self._meta_set("code_version", code_version or _default_code_version())
            self._meta_set("opened", now)
            # The previous writer died in these trials; their acknowledged scores stay.
            db.execute(
                "UPDATE trials SET status = 'aborted', finished = ? WHERE status = 'running'",
                [now],
            )

    def _open_readonly(self) -> None:
        found = self._check_version()
        self._check_schema(found)
        if found == self.schema_version:
            return
        # An older file: migrate a private copy in memory, so show/export work on it while the
        # file itself stays as it is until its writer opens it.
        memory = sqlite3.connect(":memory:", check_same_thread=False)
        self._db.conn.backup(memory)
        self._db.close()
        self._db = sqlite_utils.Database(memory, execute_plugins=False)
        self._db.execute("PRAGMA foreign_keys = ON")
        with self._write():
            migrate(self._db, self._migrations, found, _utc_now())

    def _check_version(self, conn: sqlite3.Connection | None = None) -> int:
        """The file's schema version, after refusing foreign files and newer versions.

        Read through ``conn`` (default: the store's connection). Kept as :attr:`file_version`:
        a read-only open of an older file reports it.
        """
        conn = conn or self._db.conn
        found = int(conn.execute("PRAGMA user_version").fetchone()[0])
        app_id = int(conn.execute("PRAGMA application_id").fetchone()[0])
        if found == 0:
            tables = conn.execute("SELECT count(*) FROM sqlite_master").fetchone()[0]
            if tables:
                raise KnowledgeStoreError(
                    f"{self.path}: an SQLite file with {tables} schema objects but no knowledge "
                    "schema version; not a hubotd knowledge database"
                )
            if self.readonly:
                raise KnowledgeStoreError(f"{self.path}: an empty file, no knowledge database")
        elif app_id != APPLICATION_ID:
            raise KnowledgeStoreError(
                f"{self.path}: application id {app_id:#x}, expected {APPLICATION_ID:#x}; "
                "not a hubotd knowledge database"
            )
        self.file_version = found
        if found > self.schema_version:
            raise SchemaVersionError(
                f"{self.path}: knowledge database schema version {found} is newer than this "
                f"hubotd reads (schema version {self.schema_version}); use a newer hubotd"
            )
        return found

    def _check_schema(self, found: int, conn: sqlite3.Connection | None = None) -> None:
        """Refuse a file whose tables are not those of the schema version it claims.

        ``application_id`` and ``user_version`` are two integers anyone can set; the tables
        (their names and columns, declared types, NOT NULL, primary keys, STRICT) are compared
        with the ones this code's migrations 1..``found`` build in memory, so a crafted or
        damaged file is refused, read-only, before anything writes to it. Read through
        ``conn`` (default: the store's connection).
        """
        if found == 0:
            return  # an empty file: nothing to compare (_check_version refused anything else)
        reference = sqlite3.connect(":memory:")
        try:
            ref = sqlite_utils.Database(reference, execute_plugins=False)
            reference.execute("BEGIN")
            migrate(ref, self._migrations[:found], 0, _utc_now())
            reference.execute("COMMIT")
            expected = _table_shapes(reference)
        finally:
            reference.close()
        actual = _table_shapes(conn or self._db.conn)
        problems = []
        for table, shape in expected.items():
            if table not in actual:
                problems.append(f"no table {table}")
            elif actual[table] != shape:
                problems.append(f"table {table} is not the schema's")
        if problems:
            shown = "; ".join(problems[:4]) + (
                f"; and {len(problems) - 4} more" if len(problems) > 4 else ""
            )
            raise KnowledgeStoreError(
                f"{self.path}: claims knowledge schema version {found} (application id "
                f"{APPLICATION_ID:#x}) but its tables are not that version's ({shown}); "
                "not a usable knowledge database, left as it was"
            )

    def integrity_check(self) -> str:
        """``"ok"``, or what ``PRAGMA integrity_check`` and ``foreign_key_check`` found."""
        with self._locked():
            conn = self._db.conn
            problems = [str(r[0]) for r in conn.execute("PRAGMA integrity_check")]
            if problems == ["ok"]:
                problems = [
                    f"foreign key: {table} row {rowid} -> {parent}"
                    for table, rowid, parent, _ in conn.execute("PRAGMA foreign_key_check")
                ]
            return "\n".join(problems) or "ok"

    def close(self) -> None:
        """Close the file (safe to call twice). SQLite checkpoints the WAL into the file."""
        with self._lock:
            if not self._closed:
                self._closed = True
                self._db.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _fsync_directory(path: Path) -> None:
    """Make a name just created in ``path`` survive a power cut (where the system allows)."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    except OSError:
        return
    try:
        with contextlib.suppress(OSError):  # some file systems cannot sync a directory
            os.fsync(fd)
    finally:
        os.close(fd)


def _table_shapes(conn: sqlite3.Connection) -> dict[str, tuple[Any, ...]]:
    """Per table: its columns (name, declared type, NOT NULL, primary key) and STRICT flag."""
    strict_of = {row[1]: row[5] for row in conn.execute("PRAGMA main.table_list")}
    shapes: dict[str, tuple[Any, ...]] = {}
    names = conn.execute(  # in the order they were created, for the messages
        "SELECT name FROM main.sqlite_master WHERE type = 'table' ORDER BY rowid"
    )
    for (name,) in names.fetchall():
        if name.startswith("sqlite_"):
            continue
        quoted = name.replace('"', '""')
        columns = tuple(
            (col, decl.upper(), bool(notnull), pk)
            for _cid, col, decl, notnull, _default, pk in conn.execute(
                f'PRAGMA main.table_info("{quoted}")'
            )
        )
        shapes[name] = (columns, bool(strict_of.get(name)))
    return shapes
