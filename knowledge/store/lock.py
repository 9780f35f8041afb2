"""One writer per database file: :class:`WriterLock`, and :func:`location_problem`, which tells
why a writer could not create or write the file at a path, before anything is made there."""

from __future__ import annotations

import fcntl
import os
import stat
import threading
from pathlib import Path
from typing import ClassVar

from hubotd.knowledge.store.errors import DatabaseLockedError, KnowledgeStoreError


class WriterLock:
    """The one-writer-per-file lock, on the file itself whatever name it is reached by.

    Two kernel locks, both exclusive ``flock`` taken without waiting:

    * on ``<real file>.lock``, beside the file the path resolves to (symbolic links followed,
      ``os.path.realpath``), holding the writer's PID for the refusal's message. It exists before
      the database does, so it also covers a file that is only created later (``hubotd run``
      creates it once a bus is up). A symbolic link and its target resolve to one real file,
      hence to one lock file: SQLite follows the link too and shares its ``-wal``, so two
      daemons there would write one log.
    * on the database file itself (its inode): a hard link is a second name of the same inode,
      in any directory, so its ``<name>.lock`` is another file, but both daemons open the same
      inode and the second ``flock`` fails. Taken at :meth:`acquire` when the file exists, else
      by :class:`KnowledgeStore` as soon as it has created the file, before anything is written
      to it (a hard link to a file needs the file).

    ``flock`` locks and the POSIX ``fcntl`` locks SQLite takes on the same file are independent
    kinds on Linux (local file systems; NFS emulates ``flock`` with ``fcntl`` locks, and WAL
    does not work there anyway), so readers (``hubotd knowledge show``) and SQLite's own locking
    are not disturbed. The descriptor on the database file is only closed by :meth:`release`:
    closing any descriptor of a file drops every POSIX lock this process holds on it, SQLite's
    included, so release only after the store is closed.

    :meth:`acquire` raises :class:`DatabaseLockedError` naming the holder's PID (from the lock
    file, or for a hard link from ``/proc/locks``). The kernel drops a ``flock`` when its holder
    dies, however it dies, so a stale lock file (left behind by ``kill -9``) never blocks the
    next writer; the file itself is left in place (removing it would let two writers lock two
    different files). Read-only opens do not take it.
    """

    #: Locks this process holds, by the real path of their database: the store takes the lock
    #: on a file it has just created through the lock of that path.
    _held: ClassVar[dict[str, WriterLock]] = {}
    _held_guard: ClassVar[threading.Lock] = threading.Lock()

    def __init__(self, db_path: str | os.PathLike[str]) -> None:
        self.db_path = Path(db_path)
        #: The file the path resolves to: the lock file sits beside it.
        self.real_path = Path(os.path.realpath(self.db_path))
        self.path = self.real_path.with_name(self.real_path.name + ".lock")
        self._fd: int | None = None
        self._file_fd: int | None = None

    def acquire(self) -> WriterLock:
        if self._fd is not None:
            return self
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except OSError as exc:
            problem = location_problem(self.db_path)
            if problem is not None:  # the directory's fault: say so, as the store would
                raise KnowledgeStoreError(problem) from None
            raise KnowledgeStoreError(
                f"{self.db_path}: cannot create the lock file {self.path}: {_os_words(exc)}"
            ) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _read_pid(fd)
            os.close(fd)
            who = f"PID {holder}" if holder is not None else "another process"
            raise DatabaseLockedError(
                f"{self.db_path}: in use by another hubotd ({who} holds {self.path}); "
                "one daemon per database: stop it, or give this one another --db",
                holder,
            ) from None
        except OSError as exc:
            os.close(fd)
            raise KnowledgeStoreError(
                f"{self.db_path}: cannot lock {self.path}: {exc.strerror}"
            ) from None
        self._fd = fd
        try:
            self.lock_file()
        except BaseException:
            self._fd = None
            os.close(fd)
            raise
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        with self._held_guard:
            self._held[str(self.real_path)] = self
        return self

    def lock_file(self) -> None:
        """Lock the database file itself, if it exists (idempotent; see the class docstring).

        A refusal closes the descriptor it opened, so call it only while no SQLite connection
        of this process holds a lock on the file: before a store opens it, or (as the store
        does) right after connecting, before the first read.
        """
        if self._file_fd is not None:
            return
        try:
            fd = os.open(self.real_path, os.O_RDONLY | os.O_CLOEXEC | os.O_NOFOLLOW)
        except FileNotFoundError:
            return  # created later: the store calls this again once it has made the file
        except OSError:
            return  # a directory, no permission …: the location check and the store say why
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            os.close(fd)
            return
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if not isinstance(exc, BlockingIOError):
                raise KnowledgeStoreError(
                    f"{self.db_path}: cannot lock it: {_os_words(exc)}"
                ) from None
            holder = _flock_holder(info)
            who = f"PID {holder}" if holder is not None else "another process"
            names = f"{info.st_nlink} names" if info.st_nlink > 1 else "another name"
            raise DatabaseLockedError(
                f"{self.db_path}: in use by another hubotd ({who} writes this file under "
                f"another name: it has {names}, hard links); one daemon per database: stop it, "
                "or give this one another --db",
                holder,
            ) from None
        self._file_fd = fd

    @classmethod
    def lock_created(cls, db_path: str | os.PathLike[str]) -> None:
        """The store has just created ``db_path``: lock its inode too, if this process holds
        the writer lock of that path (a no-op otherwise)."""
        with cls._held_guard:
            lock = cls._held.get(os.path.realpath(db_path))
        if lock is not None:
            lock.lock_file()

    def release(self) -> None:
        """Drop the lock (closing the descriptors releases the ``flock`` locks). Call it after
        the store on the file is closed (see the class docstring)."""
        with self._held_guard:
            if self._held.get(str(self.real_path)) is self:
                del self._held[str(self.real_path)]
        if self._file_fd is not None:
            os.close(self._file_fd)
            self._file_fd = None
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> WriterLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


def _os_words(exc: OSError) -> str:
    """``permission denied``: an OSError's reason in the words of a message."""
    text = exc.strerror or (os.strerror(exc.errno) if exc.errno else str(exc))
    return text[:1].lower() + text[1:]


def _first_existing(path: Path) -> Path:
    """``path`` or its nearest ancestor that exists (``/`` at worst)."""
    for candidate in (path, *path.parents):
        if os.path.lexists(candidate):
            return candidate
    return Path(path.anchor or "/")


def location_problem(path: str | os.PathLike[str]) -> str | None:
    """Why a writer could not create the database file at ``path``, or write it where it is; None
    when nothing is in the way. Checked without creating anything.

    A writer needs the file's directory (or the first ancestor that exists, when the directory
    itself is still to be made) to be a directory it may write: SQLite's WAL mode keeps
    ``<db>-wal`` and ``<db>-shm`` beside the file, and :class:`WriterLock` ``<db>.lock``. That is
    the directory of the real file: SQLite follows a symbolic link, and so does the lock. The
    message names the path once, then the reason (``permission denied``, ``not a directory``,
    ``read-only file system``) and the directory it is about.
    """
    db = Path(path)
    real = Path(os.path.realpath(db))
    exists = os.path.lexists(real)
    if exists and real.is_dir():
        return f"{db}: is a directory, not a database file"
    what = "cannot write beside it" if exists else "cannot create it"
    parent = real.parent
    target = parent if os.path.lexists(parent) else _first_existing(parent)
    if not target.is_dir():
        return f"{db}: {what}: {target} is not a directory"
    if not os.access(target, os.W_OK | os.X_OK):
        try:
            readonly_fs = bool(os.statvfs(target).f_flag & os.ST_RDONLY)
        except OSError:
            readonly_fs = False
        if readonly_fs:
            return f"{db}: {what}: read-only file system (the directory {target} is on it)"
        return f"{db}: {what}: permission denied (the directory {target} is not writable)"
    if exists and not os.access(real, os.R_OK | os.W_OK):
        return f"{db}: cannot write it: permission denied (the file is not writable)"
    return None


def _read_pid(fd: int) -> int | None:
    try:
        text = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
        return int(text) if text else None
    except (OSError, ValueError):
        return None


def _flock_holder(info: os.stat_result) -> int | None:
    """The PID that holds an exclusive ``flock`` on the file ``info`` describes, from the
    kernel's table of locks (``/proc/locks``, Linux); None when it cannot be told."""
    want = f"{os.major(info.st_dev):02x}:{os.minor(info.st_dev):02x}:{info.st_ino}"
    try:
        table = Path("/proc/locks").read_text(encoding="ascii", errors="replace")
    except OSError:
        return None
    for line in table.splitlines():
        # "3: FLOCK  ADVISORY  WRITE 9613 fe:00:2146660 0 EOF"; waiters carry a "->" field.
        fields = line.split()
        if (
            len(fields) >= 6
            and fields[1:4] == ["FLOCK", "ADVISORY", "WRITE"]
            and fields[5] == want
            and fields[4].isdigit()
        ):
            return int(fields[4])
    return None
