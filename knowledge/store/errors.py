"""The knowledge store's exceptions, and the advice every message about a damaged file ends with.

Every refusal of the store is a :class:`KnowledgeStoreError`; its subclasses tell the kinds apart,
so the command lines can answer each: an empty file (``hubotd run --new``), a second writer
(:class:`DatabaseLockedError`), a damaged or a newer file, a refused import.
"""

from __future__ import annotations


class KnowledgeStoreError(Exception):
    """The database file cannot be used: not a knowledge database, unreadable, closed …"""


class DatabaseLockedError(KnowledgeStoreError):
    """Another process writes to this database (it holds its :class:`WriterLock`)."""

    def __init__(self, message: str, holder: int | None) -> None:
        super().__init__(message)
        #: The PID the lock file names, if it could be read.
        self.holder = holder


class EmptyDatabaseError(KnowledgeStoreError):
    """An existing, zero-length file where a knowledge database should be (a truncated copy, an
    interrupted restore): refused by a read-write open unless ``allow_empty``."""


class DamagedDatabaseError(KnowledgeStoreError):
    """A knowledge database SQLite cannot read whole: ``PRAGMA integrity_check`` finds problems,
    or reading it fails with "database disk image is malformed"."""


class SchemaVersionError(KnowledgeStoreError):
    """A file or an export of a schema version this code does not read."""


class ImportRefusedError(KnowledgeStoreError):
    """An import into a database that already holds knowledge, without ``replace``."""


#: What to do with a damaged file, the end of every message about one.
_DAMAGED_ADVICE = (
    "left as it was: restore it from a backup, or save what is still readable (hubotd "
    "knowledge export --db on it) and move it aside to start a new store there"
)
