"""``hubotd knowledge show|export|import|raters|export-scores``: look into, back up and move the
knowledge database, and see how the people who score the robot agree.

``show``, ``export``, ``raters`` and ``export-scores`` open the file read-only, so they can run
beside the daemon without disturbing its trial; ``import`` writes, and should run while the
daemon is stopped (a running daemon keeps its models in memory and would not see the import).

Exit codes: 0 done; 1 a file could not be opened, read or written; 2 refused: a schema version
this hubotd does not read, an import into a database that already holds knowledge (without
``--replace``), or an input that is not a valid knowledge export. The work on the file is
:mod:`hubotd.knowledge.tools`'s; this module parses the arguments and prints.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from hubotd.knowledge.store import KnowledgeStoreError
from hubotd.knowledge.tools import (
    ImportProblem,
    export_text,
    import_text,
    is_refusal,
    rater_report,
    rater_report_text,
    scores_csv,
    summary,
    summary_text,
    write_atomically,
)

EXIT_OK = 0
EXIT_FILE = 1
EXIT_REFUSED = 2


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "knowledge",
        help="show, export or import the knowledge database (SOM, FSVFs, trials, scores), "
        "or see how its raters agree",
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

    raters_p = commands.add_parser(
        "raters", help="how each rater uses the scale and how they agree (read-only)"
    )
    _add_db(raters_p)
    raters_p.add_argument(
        "--json",
        action="store_true",
        help="print one JSON object: raters, alpha, alpha_units and the learning curve",
    )
    raters_p.set_defaults(handler=raters)

    scores_p = commands.add_parser(
        "export-scores", help="write every score and pairwise choice as a table (read-only)"
    )
    _add_db(scores_p)
    # A flag although it is the only format: a later one (--parquet, say) joins it as another.
    scores_p.add_argument(
        "--csv",
        action="store_true",
        required=True,
        help="CSV with a header row: time, trial, candidate, rater, score, choice, versus, "
        "seconds, value",
    )
    scores_p.add_argument(
        "--out",
        default="-",
        metavar="FILE",
        help="where to write the table (default -, standard output); a file is replaced atomically",
    )
    scores_p.set_defaults(handler=export_scores)


def _add_db(p: argparse.ArgumentParser, help_text: str = "the knowledge database") -> None:
    p.add_argument("--db", required=True, type=Path, metavar="FILE", help=help_text)


def _fail(args: argparse.Namespace, message: str, code: int) -> int:
    print(f"hubotd knowledge {args.knowledge_command}: {message}", file=sys.stderr)
    return code


def _store_error_code(exc: KnowledgeStoreError) -> int:
    return EXIT_REFUSED if is_refusal(exc) else EXIT_FILE


# ---------------------------------------------------------------------- show


def show(args: argparse.Namespace) -> int:
    return _print_report(args, summary, summary_text)


def _print_report(
    args: argparse.Namespace,
    report: Callable[[Path], dict[str, Any]],
    words: Callable[[dict[str, Any]], str],
) -> int:
    """``report`` of the database as one JSON object with ``--json``, else in ``words``."""
    try:
        doc = report(args.db)
    except KnowledgeStoreError as exc:
        return _fail(args, str(exc), _store_error_code(exc))
    print(json.dumps(doc, allow_nan=False) if args.json else words(doc))
    return EXIT_OK


# ---------------------------------------------------------------------- export


def export(args: argparse.Namespace) -> int:
    try:
        text = export_text(args.db)
    except KnowledgeStoreError as exc:
        return _fail(args, str(exc), _store_error_code(exc))
    return _write_out(args, text)


def _write_out(args: argparse.Namespace, text: str) -> int:
    """``text`` to standard output for ``--out -``, else atomically to the file."""
    if args.out == "-":
        sys.stdout.write(text)
        sys.stdout.flush()
        return EXIT_OK
    out = Path(args.out)
    try:
        write_atomically(out, text)
    except OSError as exc:
        return _fail(args, f"{out}: cannot write: {exc.strerror or exc}", EXIT_FILE)
    return EXIT_OK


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
        stats = import_text(args.db, text, source=source, replace=args.replace)
    except ImportProblem as exc:
        return _fail(args, str(exc), EXIT_REFUSED if exc.refused else EXIT_FILE)
    print(
        f"{args.db}: imported {stats['trials']} trials and {stats['evaluations']} evaluations "
        f"from {source}",
        file=sys.stderr,
    )
    return EXIT_OK


# ---------------------------------------------------------------------- raters


def raters(args: argparse.Namespace) -> int:
    return _print_report(args, rater_report, rater_report_text)


# ---------------------------------------------------------------------- export-scores


def export_scores(args: argparse.Namespace) -> int:
    try:
        text = scores_csv(args.db)
    except KnowledgeStoreError as exc:
        return _fail(args, str(exc), _store_error_code(exc))
    return _write_out(args, text)
