"""``hubot record``: record a robot's key space into an MCAP file from a remote machine.

A client session (the same ``--connect``, ``--robot-id`` and ``--config`` as every ``hubot``
command) records what it receives under ``hubot/<id>/`` (:mod:`hubotd.client.record`: only
listening, so it cannot disturb the robot; binary payloads are counted and left out).

It stops after ``--duration S``, or at Ctrl-C / SIGTERM, and prints how many messages each
channel got.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from pathlib import Path
from typing import Any

from hubotd.cli.hubot.connection import EXIT_OK, target
from hubotd.client.connection import UsageError
from hubotd.client.record import record


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "record",
        help="record the robot's key space (state, trial events) into an MCAP file",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    p.add_argument("--out", type=Path, required=True, metavar="F.mcap", help="the file to write")
    p.add_argument(
        "--duration",
        type=float,
        metavar="S",
        help="stop after S seconds (default: until Ctrl-C or SIGTERM)",
    )
    p.set_defaults(handler=cmd_record)


def cmd_record(args: argparse.Namespace) -> int:
    out: Path = args.out
    if args.duration is not None and not args.duration > 0:
        raise UsageError(f"--duration {args.duration}: expected seconds > 0")
    if out.suffix != ".mcap":
        raise UsageError(f"--out {out}: expected a file name ending in .mcap")
    if not out.parent.is_dir():
        raise UsageError(f"--out {out}: the directory {out.parent} does not exist")
    stop = threading.Event()

    def on_signal(_signum: int, _frame: Any) -> None:
        stop.set()

    def on_started(keys: str) -> None:
        print(f"hubot record: {keys} into {out}", file=sys.stderr)

    # Ctrl-C and SIGTERM end the recording cleanly (signals reach the main thread only: a
    # caller running this in another thread stops it with --duration).
    main = threading.current_thread() is threading.main_thread()
    stops = (signal.SIGTERM, signal.SIGINT) if main else ()
    previous = {s: signal.signal(s, on_signal) for s in stops}
    try:
        summary = record(target(args), out, args.duration, stop, on_started)
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    print(json.dumps(summary, sort_keys=True))
    return EXIT_OK
