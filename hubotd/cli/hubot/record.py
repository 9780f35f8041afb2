"""``hubot record``: record a robot's key space into an MCAP file from a remote machine.

A client session (the same ``--connect``, ``--robot-id`` and ``--config`` as every ``hubot``
command) subscribes to ``hubot/<id>/**`` and writes each JSON message it receives to the file,
on the channel named by its key under ``hubot/<id>/`` (``state/joints``, ``state/health``,
``trial/events`` ...), with the same schemas as the daemon's own recording
(``hubotd run --record``). It only listens: nothing is sent to the robot, so it cannot disturb
it, and the robot's access control decides what it may see. What a client cannot see is not in
the file: the queries other clients send, the daemon's applied commands and the raw bus
traffic are in the daemon's own recording only. Binary payloads (the twin's camera frames) are
counted and left out.

It stops after ``--duration S``, or at Ctrl-C / SIGTERM, and prints how many messages each
channel got.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from datetime import datetime
from pathlib import Path
from typing import Any

import zenoh

from hubotd import __version__
from hubotd.cli.hubot.connection import EXIT_OK, UsageError, endpoints, open_session
from hubotd.recording.recorder import Recorder, RecordSettings

# Zenoh sessions here are built by hubotd.api.session.loopback_config (connection.py):
# multicast and gossip scouting off, 127.0.0.1 endpoints unless --connect says otherwise.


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
    prefix = f"hubot/{args.robot_id}/"
    metadata = {
        "hubot": __version__,
        "robot_id": args.robot_id,
        "recorded_by": "hubot record (a client: no queries, no bus traffic)",
        "connect": ",".join(endpoints(args)),
        "started": datetime.now().astimezone().isoformat(timespec="seconds"),
    }
    settings = RecordSettings(directory=out.parent, raw=False, candump=False)
    recorder = Recorder(settings, path=out, metadata=metadata, prefix="hubot")
    skipped: dict[str, int] = {}
    counts: dict[str, int] = {}
    stop = threading.Event()
    lock = threading.Lock()  # Zenoh may call back from more than one thread

    def on_sample(sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        topic = key[len(prefix) :] if key.startswith(prefix) else key
        data = sample.payload.to_bytes()
        binary = not data.startswith(b"{")  # a camera frame, say: not a JSON message
        with lock:
            tally = skipped if binary else counts
            tally[topic] = tally.get(topic, 0) + 1
        if not binary:
            recorder.record(topic, data)

    def on_signal(_signum: int, _frame: Any) -> None:
        stop.set()

    # Ctrl-C and SIGTERM end the recording cleanly (signals reach the main thread only: a
    # caller running this in another thread stops it with --duration).
    main = threading.current_thread() is threading.main_thread()
    stops = (signal.SIGTERM, signal.SIGINT) if main else ()
    previous = {s: signal.signal(s, on_signal) for s in stops}
    recorder.start()
    try:
        with open_session(args) as session:
            subscriber: Any = session.declare_subscriber(f"{prefix}**", on_sample)
            print(f"hubot record: {prefix}** into {out}", file=sys.stderr)
            deadline = None if args.duration is None else time.monotonic() + args.duration
            while not stop.is_set():
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    break
                stop.wait(0.2 if left is None else min(0.2, left))
            subscriber.undeclare()
    finally:
        recorder.close()
        for s, handler in previous.items():
            signal.signal(s, handler)
    stats = recorder.stats()
    print(
        json.dumps(
            {
                "file": str(out),
                "files": stats["files"],
                "messages": dict(sorted(counts.items())),
                "skipped_binary": dict(sorted(skipped.items())),
                "dropped": stats["dropped"],
            },
            sort_keys=True,
        )
    )
    return EXIT_OK
