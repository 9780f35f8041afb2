"""``hubot record``: record a robot's key space into an MCAP file from a remote machine.

A client session (the same ``--connect``, ``--robot-id`` and ``--config`` as every ``hubot``
command) records what it receives under ``hubot/<id>/`` (:mod:`hubotd.client.record`: only
listening, so it cannot disturb the robot; binary payloads are counted and left out).

It stops after ``--duration S``, or at Ctrl-C / SIGTERM, and prints how many messages each
channel got. ``--profile ros2`` writes the ROS 2 topics as CDR instead of the JSON messages.
The options' checks and the signals are the library's too.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
from pathlib import Path

from hubotd.cli.hubot.connection import EXIT_OK, target
from hubotd.client.record import check_output, record, stopped_by_signals
from hubotd.recording.profiles import PROFILES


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
    p.add_argument(
        "--profile",
        choices=PROFILES,
        default="json",
        help="what the file holds: json (default), each message with its JSON schema; ros2, "
        "the ROS 2 topics (joint_states, tf, odom, diagnostics ...) as CDR that ROS 2 tools "
        "read (needs the ros2 extra: pip install 'hubotd[ros2]'; docs/recording.md)",
    )
    p.set_defaults(handler=cmd_record)


def cmd_record(args: argparse.Namespace) -> int:
    out: Path = args.out
    check_output(out, args.duration, args.profile)
    stop = threading.Event()

    def on_started(keys: str) -> None:
        print(f"hubot record: {keys} into {out}", file=sys.stderr)

    with stopped_by_signals(stop):
        summary = record(target(args), out, args.duration, stop, on_started, args.profile)
    print(json.dumps(summary, sort_keys=True))
    return EXIT_OK
