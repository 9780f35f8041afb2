"""The knowledge database's schema as a list of numbered forward migrations.

A file's schema version is ``PRAGMA user_version`` (0 for a new, empty file). Opening a file applies
every step above its version, in order, inside the one write transaction that
:class:`hubotd.knowledge.store.KnowledgeStore` opens with, so a file is either at its old version or
at the new one, never half-migrated (SQLite's DDL, ``user_version`` and ``application_id`` are all
transactional). Each applied step is also logged in ``schema_migrations`` with its time.

Adding a migration: write a function ``_vN(db)`` that changes the schema (and, if needed, moves
data), append ``Migration(N, "what it does", _vN)`` to :data:`MIGRATIONS`, and describe it in
docs/knowledge-db.md. Never edit a step that has shipped: files in the field are already past it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

#: ``PRAGMA application_id`` of a hubotd knowledge database ("HUBT" in ASCII): it tells our file
#: from any other SQLite file that happens to use ``user_version`` too.
APPLICATION_ID = 0x48554254

#: STRICT tables (type-checked columns) need SQLite 3.37 (2021-11).
MIN_SQLITE_VERSION = (3, 37, 0)

# sqlite_utils.Database, which is untyped.
Database = Any


@dataclass(frozen=True, slots=True)
class Migration:
    """One forward step: from schema ``version - 1`` to ``version``."""

    version: int
    name: str
    apply: Callable[[Database], None]


def _execute_all(db: Database, script: str) -> None:
    # One statement at a time through the open transaction: sqlite3's executescript() would
    # COMMIT first and break the all-or-nothing migration. The split is on every ";", so a
    # script must not have one inside a comment or a string.
    for statement in script.split(";"):
        if statement.strip():
            db.execute(statement)


_V1 = f"""
PRAGMA application_id = {APPLICATION_ID};

CREATE TABLE meta (
    key TEXT PRIMARY KEY,
    value TEXT NOT NULL                 -- JSON
) STRICT;

CREATE TABLE som (
    id INTEGER PRIMARY KEY CHECK (id = 1),          -- one map per robot
    grid_x INTEGER NOT NULL CHECK (grid_x >= 1),
    grid_y INTEGER NOT NULL CHECK (grid_y >= 1),
    grid_z INTEGER NOT NULL CHECK (grid_z >= 1),
    updates INTEGER NOT NULL CHECK (updates >= 0),  -- the learning-rate schedule's clock
    updated TEXT NOT NULL
) STRICT;

CREATE TABLE som_units (
    unit INTEGER PRIMARY KEY CHECK (unit >= 0),     -- C order over the grid
    gx INTEGER NOT NULL CHECK (gx >= 0),
    gy INTEGER NOT NULL CHECK (gy >= 0),
    gz INTEGER NOT NULL CHECK (gz >= 0),
    reference BLOB NOT NULL CHECK (length(reference) = 24)  -- 3 × float64, metres
) STRICT;

CREATE TABLE fsvf (
    unit INTEGER PRIMARY KEY CHECK (unit >= 0),
    centres BLOB NOT NULL,
    centres_shape TEXT NOT NULL,
    widths BLOB NOT NULL,
    widths_shape TEXT NOT NULL,
    weights BLOB NOT NULL,
    weights_shape TEXT NOT NULL,
    updated TEXT NOT NULL
) STRICT;

CREATE TABLE trials (
    id INTEGER PRIMARY KEY AUTOINCREMENT,           -- AUTOINCREMENT: ids are never reused
    started TEXT NOT NULL,
    finished TEXT,
    target BLOB NOT NULL CHECK (length(target) = 24),      -- 3 × float64, metres
    unit INTEGER NOT NULL CHECK (unit >= 0),
    label TEXT,
    status TEXT NOT NULL DEFAULT 'running'
        CHECK (status IN ('running', 'finished', 'aborted')),
    best_score INTEGER CHECK (best_score BETWEEN 0 AND 9),
    evaluations INTEGER NOT NULL DEFAULT 0 CHECK (evaluations >= 0),
    CHECK ((status = 'running') = (finished IS NULL))
) STRICT;

CREATE INDEX trials_status ON trials (status);

CREATE TABLE evaluations (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    trial_id INTEGER NOT NULL REFERENCES trials (id),
    h INTEGER NOT NULL CHECK (h >= 1),
    time TEXT NOT NULL,
    score INTEGER NOT NULL CHECK (score BETWEEN 0 AND 9),
    trajectory BLOB NOT NULL,
    trajectory_shape TEXT NOT NULL,
    hand_path BLOB,
    hand_path_shape TEXT,
    fsvf_unit INTEGER CHECK (fsvf_unit >= 0),
    UNIQUE (trial_id, h),
    CHECK ((hand_path IS NULL) = (hand_path_shape IS NULL))
) STRICT;

CREATE TABLE best_trajectories (
    unit INTEGER PRIMARY KEY CHECK (unit >= 0),
    trajectory BLOB NOT NULL,
    trajectory_shape TEXT NOT NULL,
    score INTEGER NOT NULL CHECK (score BETWEEN 0 AND 9),
    trial_id INTEGER NOT NULL REFERENCES trials (id),
    updated TEXT NOT NULL
) STRICT;
"""


def _v1(db: Database) -> None:
    """Run metadata, SOM, one FSVF and one best trajectory per unit, trials, human scores."""
    _execute_all(db, _V1)


# The imitation learning's memory (seed 2004 §2.2–2.3): the spiking network's weights, the
# gesture SOM, one trajectory per gesture SOM unit and a log of every learned gesture. Arrays are
# float64 BLOBs with a JSON shape beside them, as in v1; the schema checks that a BLOB is a whole,
# non-empty number of float64s, the store checks the shapes. The gesture SOM's grid may have any
# number of dimensions, so it is a JSON list rather than columns.
_V2 = """
CREATE TABLE gesture_snn (
    id INTEGER PRIMARY KEY CHECK (id = 1),          -- one network per robot
    weights BLOB NOT NULL CHECK (length(weights) > 0 AND length(weights) % 8 = 0),  -- N × N
    weights_shape TEXT NOT NULL,
    updated TEXT NOT NULL
) STRICT;

CREATE TABLE gesture_som (
    id INTEGER PRIMARY KEY CHECK (id = 1),          -- one gesture map per robot
    grid_shape TEXT NOT NULL,                       -- JSON list, e.g. [6, 6], C order
    updates INTEGER NOT NULL CHECK (updates >= 0),
    reference BLOB NOT NULL CHECK (length(reference) > 0 AND length(reference) % 8 = 0),
    reference_shape TEXT NOT NULL,                  -- [units, D]
    updated TEXT NOT NULL
) STRICT;

CREATE TABLE gestures (
    id INTEGER PRIMARY KEY AUTOINCREMENT,           -- AUTOINCREMENT: ids are never reused
    time TEXT NOT NULL,
    label TEXT,                                     -- e.g. the true kind in experiments
    unit INTEGER NOT NULL CHECK (unit >= 0),        -- the gesture SOM unit chosen
    path BLOB NOT NULL CHECK (length(path) > 0 AND length(path) % 16 = 0),  -- G(t): T × 2 px
    path_shape TEXT NOT NULL,
    trajectory BLOB NOT NULL CHECK (length(trajectory) > 0 AND length(trajectory) % 8 = 0),
    trajectory_shape TEXT NOT NULL,                 -- m × n joint angles, rad
    hand_path BLOB NOT NULL CHECK (length(hand_path) > 0 AND length(hand_path) % 24 = 0),
    hand_path_shape TEXT NOT NULL,                  -- m × 3, m
    error REAL NOT NULL CHECK (error >= 0),         -- the imitation error it achieved
    UNIQUE (id, unit)                               -- the parent key of gesture_trajectories
) STRICT;

CREATE TABLE gesture_trajectories (
    unit INTEGER PRIMARY KEY CHECK (unit >= 0),
    trajectory BLOB NOT NULL CHECK (length(trajectory) > 0 AND length(trajectory) % 8 = 0),
    trajectory_shape TEXT NOT NULL,
    error REAL NOT NULL CHECK (error >= 0),
    gesture_id INTEGER NOT NULL,
    updated TEXT NOT NULL,
    -- The stored trajectory of a unit came from a gesture that chose that unit.
    FOREIGN KEY (gesture_id, unit) REFERENCES gestures (id, unit)
) STRICT;
"""


def _v2(db: Database) -> None:
    """Gesture memory: SNN weights, gesture SOM, one trajectory per unit, every gesture."""
    _execute_all(db, _V2)


# Raters (several people score one robot, docs/learning.md "Raters"): one row per person's answer
# about a candidate, beside the evaluation the learner made of it. A score is 0-9; a pairwise
# choice says whether candidate `versus` (A) or this one (B) was better, or neither. The scores
# stored before raters existed become ratings of the rater "unknown", so every evaluation has at
# least one rating. `evaluations.value` is what the learner was given when it is not the integer
# score itself (a panel's mean, a pairwise model's estimate); NULL means it is `score`.
# With [evaluation] per_rater the robot keeps one SOM, FSVF and best trajectory set per rater:
# `trials.rater` names whose set a trial used and trained (NULL: the shared set of the v1
# tables), and the rater_* tables hold the sets; a unit's FSVF and trajectory a rater's set lacks
# are the shared set's, which is how a new rater starts from the shared knowledge.
_V3 = """
CREATE TABLE ratings (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    trial_id INTEGER NOT NULL REFERENCES trials (id),
    h INTEGER NOT NULL CHECK (h >= 1),
    rater TEXT NOT NULL CHECK (length(rater) BETWEEN 1 AND 64),
    time TEXT NOT NULL,
    score INTEGER CHECK (score BETWEEN 0 AND 9),
    choice TEXT CHECK (choice IN ('a', 'same', 'b')),
    versus INTEGER CHECK (versus >= 1),
    seconds REAL CHECK (seconds >= 0),
    UNIQUE (trial_id, h, rater),
    CHECK ((score IS NULL) != (choice IS NULL)),
    CHECK ((choice IS NULL) = (versus IS NULL))
) STRICT;

CREATE INDEX ratings_rater ON ratings (rater);

INSERT INTO ratings (trial_id, h, rater, time, score)
    SELECT trial_id, h, 'unknown', time, score FROM evaluations ORDER BY id;

ALTER TABLE evaluations ADD COLUMN value REAL CHECK (value IS NULL OR value BETWEEN 0 AND 9);

ALTER TABLE trials ADD COLUMN rater TEXT CHECK (rater IS NULL OR length(rater) BETWEEN 1 AND 64);

CREATE TABLE rater_som (
    rater TEXT PRIMARY KEY CHECK (length(rater) BETWEEN 1 AND 64),
    grid TEXT NOT NULL,                             -- JSON [nx, ny, nz]
    updates INTEGER NOT NULL CHECK (updates >= 0),
    reference BLOB NOT NULL CHECK (length(reference) > 0 AND length(reference) % 24 = 0),
    updated TEXT NOT NULL
) STRICT;

CREATE TABLE rater_fsvf (
    rater TEXT NOT NULL CHECK (length(rater) BETWEEN 1 AND 64),
    unit INTEGER NOT NULL CHECK (unit >= 0),
    centres BLOB NOT NULL,
    centres_shape TEXT NOT NULL,
    widths BLOB NOT NULL,
    widths_shape TEXT NOT NULL,
    weights BLOB NOT NULL,
    weights_shape TEXT NOT NULL,
    updated TEXT NOT NULL,
    PRIMARY KEY (rater, unit)
) STRICT;

CREATE TABLE rater_best_trajectories (
    rater TEXT NOT NULL CHECK (length(rater) BETWEEN 1 AND 64),
    unit INTEGER NOT NULL CHECK (unit >= 0),
    trajectory BLOB NOT NULL,
    trajectory_shape TEXT NOT NULL,
    score INTEGER NOT NULL CHECK (score BETWEEN 0 AND 9),
    trial_id INTEGER NOT NULL REFERENCES trials (id),
    updated TEXT NOT NULL,
    PRIMARY KEY (rater, unit)
) STRICT
"""


def _v3(db: Database) -> None:
    """Raters: every person's score or choice per candidate (the old ones as "unknown"), and
    one learned set per rater."""
    _execute_all(db, _V3)


#: Every step, in order. ``MIGRATIONS[-1].version`` is the version this code writes.
MIGRATIONS: tuple[Migration, ...] = (
    Migration(1, "initial schema", _v1),
    Migration(2, "gesture memory", _v2),
    Migration(3, "raters", _v3),
)

#: The schema version this code reads and writes.
SCHEMA_VERSION = MIGRATIONS[-1].version

#: Created before the first step so that every step, the first one included, is logged.
MIGRATION_LOG = """
CREATE TABLE IF NOT EXISTS schema_migrations (
    version INTEGER PRIMARY KEY,
    name TEXT NOT NULL,
    applied TEXT NOT NULL
) STRICT
"""


def check_migrations(migrations: Sequence[Migration]) -> int:
    """The latest version of ``migrations``, after checking they are numbered 1, 2, … N."""
    if not migrations:
        raise ValueError("migrations: the list is empty; the schema needs at least step 1")
    for expected, step in enumerate(migrations, start=1):
        if step.version != expected:
            found = [m.version for m in migrations]
            raise ValueError(f"migrations: versions {found}, expected 1, 2, … {len(migrations)}")
    return len(migrations)


def migrate(db: Database, migrations: Sequence[Migration], found: int, now: str) -> int:
    """Apply the steps above version ``found``; returns the new version.

    The caller holds the write transaction: if a step raises, the caller's rollback leaves the
    file exactly as it was, version included.
    """
    latest = check_migrations(migrations)
    if found >= latest:
        return found
    db.execute(MIGRATION_LOG)
    for step in migrations[found:]:
        step.apply(db)
        db.execute(
            "INSERT INTO schema_migrations (version, name, applied) VALUES (?, ?, ?)",
            [step.version, step.name, now],
        )
        # PRAGMA arguments cannot be bound; the version is an int we produced.
        db.execute(f"PRAGMA user_version = {int(step.version)}")
    return latest
