"""``hubotd knowledge show|export|import``: look into, back up and move the knowledge database.

``show`` and ``export`` open the file read-only, so they can run beside the daemon without
disturbing its trial; ``import`` writes, and should run while the daemon is stopped (a running
daemon keeps its models in memory and would not see the import).

Exit codes: 0 done; 1 a file could not be opened, read or written; 2 refused: a schema version
this hubotd does not read, an import into a database that already holds knowledge (without
``--replace``), or an input that is not a valid knowledge export.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import tempfile
from pathlib import Path
from typing import Any

from hubotd.knowledge.store import (
    ImportRefusedError,
    KnowledgeStore,
    KnowledgeStoreError,
    SchemaVersionError,
    WriterLock,
)

EXIT_OK = 0
EXIT_FILE = 1
EXIT_REFUSED = 2


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "knowledge",
        help="show, export or import the knowledge database (SOM, FSVFs, trials, scores)",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    commands = p.add_subparsers(dest="knowledge_command", metavar="SUBCOMMAND", required=True)

    show_p = commands.add_parser("show", help="summarise the database (read-only)")
    _add_db(show_p)
    show_p.add_argument(
        "--json",
        action="store_true",
        help="print one JSON object: counts (trials, evaluations, …), metadata and units",
    )
    show_p.set_defaults(handler=show)

    export_p = commands.add_parser("export", help="write everything as JSON (read-only)")
    _add_db(export_p)
    export_p.add_argument(
        "--out",
        default="-",
        metavar="FILE",
        help="where to write the JSON (default -, standard output); a file is replaced atomically",
    )
    export_p.set_defaults(handler=export)

    import_p = commands.add_parser("import", help="load a JSON export into a database")
    _add_db(import_p, help_text="the database to load into (created if missing)")
    import_p.add_argument("input", metavar="IN", help="the JSON export to load (- for stdin)")
    import_p.add_argument(
        "--replace",
        action="store_true",
        help="replace what the database holds (refused without it unless the database is empty)",
    )
    import_p.set_defaults(handler=import_)


def _add_db(p: argparse.ArgumentParser, help_text: str = "the knowledge database") -> None:
    p.add_argument("--db", required=True, type=Path, metavar="FILE", help=help_text)


def _fail(args: argparse.Namespace, message: str, code: int) -> int:
    print(f"hubotd knowledge {args.knowledge_command}: {message}", file=sys.stderr)
    return code


def _store_error_code(exc: KnowledgeStoreError) -> int:
    return EXIT_REFUSED if isinstance(exc, SchemaVersionError | ImportRefusedError) else EXIT_FILE


# ---------------------------------------------------------------------- show


def show(args: argparse.Namespace) -> int:
    try:
        with KnowledgeStore(args.db, readonly=True) as store:
            stats = store.stats()
            meta = store.meta()
            units = store.units()
            file_version = store.file_version
    except KnowledgeStoreError as exc:
        return _fail(args, str(exc), _store_error_code(exc))
    if args.json:
        doc = {"path": str(args.db), "file_schema_version": file_version, **stats}
        doc.update(meta=meta, units=units)
        print(json.dumps(doc, allow_nan=False))
    else:
        print(_summary(args.db, file_version, stats, meta, units))
    return EXIT_OK


def _summary(
    path: Path,
    file_version: int,
    stats: dict[str, Any],
    meta: dict[str, Any],
    units: list[dict[str, Any]],
) -> str:
    version = f"schema version {stats['schema_version']}"
    if file_version != stats["schema_version"]:
        version = f"schema version {file_version} (read as {stats['schema_version']})"
    lines = [
        f"{path}: {version}, robot {meta.get('robot_id', '?')}, created {meta.get('created', '?')}"
        f", last opened by hubotd {meta.get('code_version', '?')}"
    ]
    by = stats["trials_by_status"]
    lines.append(
        f"trials: {stats['trials']} ({by['finished']} finished, {by['aborted']} aborted, "
        f"{by['running']} running); last trial {stats['last_trial']}"
    )
    mean = stats["mean_score"]
    mean_text = "" if mean is None else f", mean score {mean:.2f} (0 = excellent)"
    lines.append(f"evaluations: {stats['evaluations']}{mean_text}")
    som = stats["som"]
    if som is None:
        lines.append("SOM: not stored yet (no finished trial)")
    else:
        grid = "×".join(str(n) for n in som["grid"])
        lines.append(f"SOM: {grid} grid, {som['updates']} updates")
    lines.append(
        f"units with an FSVF: {stats['fsvf_units']}, "
        f"with a best trajectory: {stats['trajectory_units']}"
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


def export(args: argparse.Namespace) -> int:
    try:
        with KnowledgeStore(args.db, readonly=True) as store:
            data = store.export_json()
    except KnowledgeStoreError as exc:
        return _fail(args, str(exc), _store_error_code(exc))
    text = json.dumps(data, allow_nan=False) + "\n"
    if args.out == "-":
        sys.stdout.write(text)
        sys.stdout.flush()
        return EXIT_OK
    out = Path(args.out)
    try:
        _write_atomically(out, text)
    except OSError as exc:
        return _fail(args, f"{out}: cannot write: {exc.strerror or exc}", EXIT_FILE)
    return EXIT_OK


def _write_atomically(path: Path, text: str) -> None:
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


# ---------------------------------------------------------------------- import


def import_(args: argparse.Namespace) -> int:
    source = "standard input" if args.input == "-" else args.input
    try:
        if args.input == "-":
            text = sys.stdin.read()
        else:
            text = Path(args.input).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        return _fail(args, f"{source}: cannot read: {exc}", EXIT_FILE)
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        return _fail(args, f"{source}: not JSON: {exc}", EXIT_REFUSED)
    if not isinstance(data, dict):
        return _fail(args, f"{source}: not a knowledge export (a JSON object)", EXIT_REFUSED)
    # One writer per database: an import beside a running daemon is refused, naming its PID.
    lock = WriterLock(args.db)
    try:
        lock.acquire()
        store = KnowledgeStore(args.db)
    except KnowledgeStoreError as exc:
        lock.release()
        return _fail(args, str(exc), _store_error_code(exc))
    try:
        store.import_json(data, replace=args.replace)
        stats = store.stats()
    except SchemaVersionError as exc:
        return _fail(args, f"{source}: {exc}", EXIT_REFUSED)
    except ImportRefusedError as exc:
        return _fail(args, f"{exc} (--replace)", EXIT_REFUSED)
    except ValueError as exc:
        return _fail(args, f"{source}: invalid knowledge export: {exc}", EXIT_REFUSED)
    except KnowledgeStoreError as exc:
        return _fail(args, str(exc), EXIT_FILE)
    finally:
        store.close()
        lock.release()
    print(
        f"{args.db}: imported {stats['trials']} trials and {stats['evaluations']} evaluations "
        f"from {source}",
        file=sys.stderr,
    )
    return EXIT_OK
