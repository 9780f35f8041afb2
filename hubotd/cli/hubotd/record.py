"""``hubotd record can``: record any CANSimple bus as a candump log, with python-can's own writer.

``hubotd record can --interface I --channel C --out F.log`` opens the bus through python-can
(``socketcan``, ``slcan``, ``pcan`` ... whatever python-can speaks; never ``udp_multicast``,
which would put the bus on the network), and hands every frame it receives to python-can's
:class:`can.Logger`, which writes the format its name says (``.log``: candump ``-L``; ``.asc``,
``.blf``, ``.csv``, ``.mf4`` too). It only listens: nothing is sent. Each frame is also decoded
with the CANSimple codec, so the summary at the end says which nodes and commands were seen and
how many frames did not decode (another protocol on the bus, or damage).

It stops after ``--duration S``, or at Ctrl-C / SIGTERM. Exit codes: 0 after recording; 1 when
the bus cannot be opened; 2 for a bad command line. The capture itself is
:mod:`hubotd.recording.can_capture`'s; this module parses the arguments and prints.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from hubotd.drivers.errors import BusUnavailableError, ConfigError
from hubotd.recording.can_capture import capture, open_capture


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "record", help="record a bus: record can (a CANSimple bus as a candump log)"
    )
    sub = p.add_subparsers(dest="what", metavar="WHAT", required=True)
    c = sub.add_parser(
        "can",
        help="record a CAN bus's frames into a candump .log (python-can's Logger)",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    c.add_argument("--interface", required=True, metavar="I", help="python-can interface")
    c.add_argument("--channel", required=True, metavar="C", help="its channel, e.g. can0")
    c.add_argument("--bitrate", type=int, metavar="BPS", help="bitrate (slcan, pcan ...)")
    c.add_argument(
        "--out", type=Path, required=True, metavar="F.log", help="the log (.log, .asc, .blf ...)"
    )
    c.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    c.set_defaults(handler=record_can)


def record_can(args: argparse.Namespace) -> int:
    try:
        bus, log = open_capture(args.interface, args.channel, args.bitrate, args.out, args.duration)
    except ConfigError as exc:
        print(f"hubotd record can: {exc}", file=sys.stderr)
        return 2
    except BusUnavailableError as exc:
        print(f"hubotd record can: {exc}", file=sys.stderr)
        return 1
    decoded = capture(
        bus,
        log,
        duration=args.duration,
        started=lambda: print(
            f"hubotd record can: {args.interface} {args.channel} into {args.out}", file=sys.stderr
        ),
    )
    print(json.dumps(decoded.summary(args.out), sort_keys=True))
    return 0
