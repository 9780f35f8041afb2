"""What ``hubotd knowledge show|export|import|raters|export-scores`` do with a knowledge database.

:func:`summary` reads a database read-only into one JSON-ready object and :func:`summary_text`
puts it in words; :func:`export_text` is the whole database as JSON text and
:func:`write_atomically` writes it so a backup is whole or absent; :func:`parse_export` checks an
export's text and :class:`Importer` loads it under the writer lock; :func:`import_text` is the
two, with every problem in one line (:class:`ImportProblem`). :func:`rater_report` is how the
raters use the scale and agree (:mod:`hubotd.knowledge.agreement`) and :func:`rater_report_text`
puts it in words; :func:`scores_csv` is every rating as CSV text. The command line
(``hubotd.cli.hubotd.knowledge``) parses the arguments, reads the input, prints, and chooses the
exit codes.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from hubotd.knowledge import agreement
from hubotd.knowledge.agreement import SCORE_COLUMNS, score_rows
from hubotd.knowledge.raters import UNKNOWN
from hubotd.knowledge.store import (
    ImportRefusedError,
    KnowledgeStore,
    KnowledgeStoreError,
    SchemaVersionError,
    WriterLock,
)

# ---------------------------------------------------------------------- show


def summary(db: Path) -> dict[str, Any]:
    """The database's path, file schema version, counts (:meth:`KnowledgeStore.stats`), metadata
    and units, as one object; opened read-only, so it disturbs no running daemon."""
    with KnowledgeStore(db, readonly=True) as store:
        stats = store.stats()
        meta = store.meta()
        units = store.units()
        file_version = store.file_version
    doc = {"path": str(db), "file_schema_version": file_version, **stats}
    doc.update(meta=meta, units=units)
    return doc


def summary_text(doc: Mapping[str, Any]) -> str:
    """A :func:`summary` in words: one line per part, then a table of the units used."""
    file_version, meta, units = doc["file_schema_version"], doc["meta"], doc["units"]
    version = f"schema version {doc['schema_version']}"
    if file_version != doc["schema_version"]:
        version = f"schema version {file_version} (read as {doc['schema_version']})"
    lines = [
        f"{doc['path']}: {version}, robot {meta.get('robot_id', '?')}, "
        f"created {meta.get('created', '?')}"
        f", last opened by hubotd {meta.get('code_version', '?')}"
    ]
    by = doc["trials_by_status"]
    lines.append(
        f"trials: {doc['trials']} ({by['finished']} finished, {by['aborted']} aborted, "
        f"{by['running']} running); last trial {doc['last_trial']}"
    )
    mean = doc["mean_score"]
    mean_text = "" if mean is None else f", mean score {mean:.2f} (0 = excellent)"
    lines.append(f"evaluations: {doc['evaluations']}{mean_text}")
    som = doc["som"]
    if som is None:
        lines.append("SOM: not stored yet (no finished trial)")
    else:
        grid = "×".join(str(n) for n in som["grid"])
        lines.append(f"SOM: {grid} grid, {som['updates']} updates")
    lines.append(
        f"units with an FSVF: {doc['fsvf_units']}, "
        f"with a best trajectory: {doc['trajectory_units']}"
    )
    used = [u for u in units if u["trials"] or u["best_score"] is not None]
    if used:
        lines.append("unit  trials  best score  from trial")
        for u in used:
            best = "-" if u["best_score"] is None else str(u["best_score"])
            trial = "-" if u["best_trial"] is None else str(u["best_trial"])
            lines.append(f"{u['unit']:>4}  {u['trials']:>6}  {best:>10}  {trial:>10}")
    return "\n".join(lines)


# ---------------------------------------------------------------------- export


def export_text(db: Path) -> str:
    """Everything the database holds as one line of JSON (:meth:`KnowledgeStore.export_json`),
    read read-only."""
    with KnowledgeStore(db, readonly=True) as store:
        data = store.export_json()
    return json.dumps(data, allow_nan=False) + "\n"


def write_atomically(path: Path, text: str) -> None:
    """Write beside ``path`` and rename over it: a backup is whole or the old one stays."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


# ---------------------------------------------------------------------- raters


def rater_report(db: Path) -> dict[str, Any]:
    """How each rater used the scale (:func:`rater_summary`), Krippendorff's α over the
    candidates two or more named raters scored and how many those are (``alpha_units``), and the
    learning curve per rater (:func:`learning_curve`), as one object; opened read-only."""
    with KnowledgeStore(db, readonly=True) as store:
        trials = store.trials()
        ratings = store.ratings()
    return agreement.report(trials, ratings)


def rater_report_text(doc: Mapping[str, Any]) -> str:
    """A :func:`rater_report` in words: a table of the raters, then the agreement."""
    raters = doc["raters"]
    if not raters:
        return "no ratings yet"
    width = max(5, *(len(name) for name in raters))
    lines = [f"{'rater':<{width}}  scores  choices  mean  scale used"]
    for name, r in raters.items():
        mean = "-" if r["mean"] is None else f"{r['mean']:.2f}"
        used = "-"
        if r["count"]:
            used = f"{r['range_used']:.0%} ({r['min']}-{r['max']})"
        lines.append(f"{name:<{width}}  {r['count']:>6}  {r['choices']:>7}  {mean:>4}  {used}")
    units, alpha = doc["alpha_units"], doc["alpha"]
    # "unknown" may be several people, so it is never one of the raters compared.
    scope = f"candidates scored by 2 or more raters (not {UNKNOWN!r})"
    if alpha is not None:
        lines.append(f"Krippendorff's alpha (ordinal): {alpha:.3f} over {units} {scope}")
    elif units:
        lines.append(
            f"Krippendorff's alpha (ordinal): undefined over {units} {scope}: "
            "every score is the same"
        )
    else:
        lines.append(f"Krippendorff's alpha (ordinal): none: no {scope}")
    return "\n".join(lines)


# ---------------------------------------------------------------------- export-scores


def scores_csv(db: Path) -> str:
    """Every rating as CSV text, a header row of :data:`SCORE_COLUMNS` first (:func:`score_rows`;
    an empty cell is a value that is absent); opened read-only."""
    with KnowledgeStore(db, readonly=True) as store:
        trials = store.trials()
        evaluations = store.evaluations()
        ratings = store.ratings()
    out = io.StringIO()
    # "\n" rather than the csv module's "\r\n": the text goes to a terminal, a pipe or a file
    # on this machine, and every CSV reader takes either.
    writer = csv.DictWriter(out, fieldnames=SCORE_COLUMNS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(score_rows(trials, evaluations, ratings))
    return out.getvalue()


# ---------------------------------------------------------------------- import


def parse_export(text: str) -> dict[str, Any]:
    """An export's text as its object; ValueError if it is not JSON or not an object (its fields
    are checked by :meth:`KnowledgeStore.import_json`)."""
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"not JSON: {exc}") from exc
    if not isinstance(data, dict):
        raise ValueError("not a knowledge export (a JSON object)")
    return data


class Importer:
    """An import into one database, as its one writer.

    The constructor takes the writer lock (so an import beside a running daemon is refused,
    naming its PID) and opens the database read-write, created if missing; it raises the
    store's :class:`KnowledgeStoreError` with the lock released again. :meth:`load` is then
    the import itself, and releases the store and the lock whatever happens.
    """

    def __init__(self, db: Path) -> None:
        self.lock = WriterLock(db)
        try:
            self.lock.acquire()
            self.store = KnowledgeStore(db)
        except KnowledgeStoreError:
            self.lock.release()
            raise

    def load(self, data: Mapping[str, Any], *, replace: bool = False) -> dict[str, Any]:
        """Import ``data`` (:meth:`KnowledgeStore.import_json`); the counts afterwards.

        SchemaVersionError, ImportRefusedError (a database that already holds knowledge,
        without ``replace``), ValueError (an invalid export) or another KnowledgeStoreError."""
        try:
            self.store.import_json(data, replace=replace)
            return self.store.stats()
        finally:
            self.store.close()
            self.lock.release()


def is_refusal(exc: KnowledgeStoreError) -> bool:
    """Whether the store refused what the file holds (a schema version this hubotd does not
    read, knowledge an import would overwrite), rather than failing to use the file."""
    return isinstance(exc, SchemaVersionError | ImportRefusedError)


class ImportProblem(Exception):
    """Why :func:`import_text` did not import, in one line; ``refused`` when the reason is what
    the input or the database holds (another schema version, an invalid export, knowledge that
    ``replace`` would overwrite), not a file that could not be used."""

    def __init__(self, message: str, *, refused: bool) -> None:
        super().__init__(message)
        self.refused = refused


def import_text(db: Path, text: str, *, source: str, replace: bool = False) -> dict[str, Any]:
    """Load the export ``text`` into ``db`` (created if missing) as its one writer
    (:class:`Importer`; beside a running daemon it is refused, naming its PID): the counts
    afterwards. :class:`ImportProblem` names ``source`` (where the text was read) when the
    problem is the text's."""
    try:
        data = parse_export(text)
    except ValueError as exc:
        raise ImportProblem(f"{source}: {exc}", refused=True) from None
    try:
        importer = Importer(db)
    except KnowledgeStoreError as exc:
        raise ImportProblem(str(exc), refused=is_refusal(exc)) from None
    try:
        return importer.load(data, replace=replace)
    except SchemaVersionError as exc:
        raise ImportProblem(f"{source}: {exc}", refused=True) from None
    except ImportRefusedError as exc:
        raise ImportProblem(f"{exc} (--replace)", refused=True) from None
    except ValueError as exc:
        raise ImportProblem(f"{source}: invalid knowledge export: {exc}", refused=True) from None
    except KnowledgeStoreError as exc:
        raise ImportProblem(str(exc), refused=False) from None
