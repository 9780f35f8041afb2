"""The knowledge database: everything the robot learned, in one SQLite file (docs/design.md §9).

:class:`KnowledgeStore` keeps the SOM, one fuzzy state-value function and one best trajectory per
SOM unit, every trial and every human evaluation, the imitation learning's gesture memory (the
spiking network's weights, the gesture SOM, one trajectory per gesture SOM unit, every learned
gesture), and run metadata. Each write method is one SQLite transaction and the step it stores is
complete or absent: a scored evaluation (the score *and* the FSVF it updated), a started trial, a
finished trial (its end, the unit's best trajectory and the trained SOM), a learned gesture (the
gesture, the network and the gesture SOM it trained, the unit's trajectory if it improved). With
WAL and ``synchronous=FULL`` a method that returned has reached the disk, so after ``kill -9`` or
a power cut at any moment the file passes ``PRAGMA integrity_check`` and holds every step that was
acknowledged; at most the step in flight is lost.

Arrays (FSVF centres, widths and weights, trajectories, hand paths, SNN weights, gesture SOM
reference vectors) are stored as little-endian float64 BLOBs with their shape as a JSON list
beside them: bit-exact (no decimal round trip), compact (an FSVF is 2.9 KB, rewritten at every
evaluation) and fast; :meth:`export_json` gives them as nested lists for people and other tools.
3-vectors (targets, SOM reference vectors) are 24-byte BLOBs too: REAL columns would not be exact
(SQLite stores an integral REAL as an integer and so turns −0.0 into 0.0). docs/knowledge-db.md
describes the schema.

One writer per file: opening read-write is what the daemon does at start, and it marks the
trials a crash left ``running`` as ``aborted``. Tools that only look (``hubotd knowledge show``)
open with ``readonly=True`` and disturb nothing. A process that writes takes :class:`WriterLock`
first (``hubotd run``, ``hubotd experiment``, ``hubotd knowledge import``): an exclusive
``flock`` on ``<db>.lock`` beside the real file (symbolic links followed), holding the writer's
PID, and one on the database file itself (every hard link of it), for as long as it writes, so
a second writer is refused before it changes anything, naming the holder.

Before a read-write open writes anything it looks at an existing file through a connection
that cannot write: an empty, foreign, newer, malformed or damaged (``PRAGMA integrity_check``)
file is refused and left byte for byte as it was.

The package is the store's parts, each a mixin of :class:`KnowledgeStore` over
:class:`~hubotd.knowledge.store.base.StoreBase` (the attributes, the lock, the transactions and
the run metadata):

* ``lock``: :class:`WriterLock` and :func:`location_problem`;
* ``opening``: opening and closing, the inspection that refuses an empty, foreign, newer or
  damaged file, the creation of a missing one, the migrations run on open;
* ``trials``: trials and their human scores (evaluations);
* ``models``: the SOM, the FSVFs and the best trajectories;
* ``gestures``: the gesture memory (the SNN, the gesture SOM, the gestures);
* ``exchange``: the summary, and the export and import as JSON;
* ``errors``, ``records`` and ``values``: the exceptions, the records the reads return, and the
  validation and codecs of stored values.

Import from the package (``from hubotd.knowledge.store import KnowledgeStore``): it re-exports
every public name.
"""

from __future__ import annotations

from hubotd.knowledge.store.errors import (
    DamagedDatabaseError,
    DatabaseLockedError,
    EmptyDatabaseError,
    ImportRefusedError,
    KnowledgeStoreError,
    SchemaVersionError,
)
from hubotd.knowledge.store.exchange import EXPORT_FORMAT, Exchange
from hubotd.knowledge.store.gestures import Gestures
from hubotd.knowledge.store.lock import WriterLock, location_problem
from hubotd.knowledge.store.models import Models
from hubotd.knowledge.store.opening import Opening
from hubotd.knowledge.store.records import (
    TRIAL_STATUSES,
    EvaluationRecord,
    GestureMemory,
    GestureRecord,
    RatingRecord,
    StoredGestureTrajectory,
    StoredTrajectory,
    TrialRecord,
)
from hubotd.knowledge.store.trials import Trials
from hubotd.knowledge.store.values import SCORE_RANGE, check_score

__all__ = [
    "EXPORT_FORMAT",
    "SCORE_RANGE",
    "TRIAL_STATUSES",
    "DamagedDatabaseError",
    "DatabaseLockedError",
    "EmptyDatabaseError",
    "EvaluationRecord",
    "GestureMemory",
    "GestureRecord",
    "ImportRefusedError",
    "KnowledgeStore",
    "KnowledgeStoreError",
    "RatingRecord",
    "SchemaVersionError",
    "StoredGestureTrajectory",
    "StoredTrajectory",
    "TrialRecord",
    "WriterLock",
    "check_score",
    "location_problem",
]


class KnowledgeStore(Opening, Trials, Models, Gestures, Exchange):
    """One knowledge database file (created, or migrated to this code's schema, on open).

    Every public method is one transaction and holds a lock, so the store may be shared by the
    daemon's threads (the trial loop writes, Zenoh queryables read).

    A read-write open looks at an existing file before anything writes to it, through a
    connection that cannot write (:meth:`_refuse_unusable`): a zero-length file is refused
    (:class:`EmptyDatabaseError`) unless ``allow_empty``, a file that is not SQLite, not a
    knowledge database or of a newer schema is refused, and so is one that fails ``PRAGMA
    integrity_check`` (:class:`DamagedDatabaseError`); each is left byte for byte as it was.
    A missing file is created whole (:meth:`_create_file`), so a crash can never leave a
    zero-length file of this store's making.

    Its methods come from its parts (the package docstring): opening and closing, trials
    and evaluations, models, gestures, export and import.
    """
