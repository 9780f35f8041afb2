"""``hubotd replay F.mcap``: re-drive the twin with a recording's commands, and say how far the
replayed joints are from the recorded ones.

A recording (``hubotd run --record``) holds every command the control loop applied, with the
cycle that applied it (``daemon/commands``), and the joint states it read (``state/joints``,
with their cycle). The replay builds the twin the session ran on (its configuration and
simulated person are in the file's metadata; a recording made on hardware is replayed on the
twin of ``config/sim.toml``, or of ``--config``), starts a daemon on it in lockstep, and runs
the recorded number of cycles: each command goes in at the start of its cycle, the loop's clock
reads the recorded time of that cycle (interpolated between the times the file has), and each
recorded joint sample is compared with the replayed joint's position in the same cycle.

It reports, per joint, the largest and the RMS difference (rad; m for a wheel's travel) as a
table and as one JSON line (also to ``--json FILE``): a regression tool for the twin (a change
that moves the replay of an old session shows here) and for a fault seen on hardware (the same
commands on the twin, next to what the robot did).

Exit codes: 0 after a replay (whatever the differences); 1 when the file has nothing to replay
or the twin does not come up; 2 for a bad command line or an unreadable file. The replay itself
is :mod:`hubotd.replay`'s; this module parses the arguments and prints.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from hubotd.drivers.errors import ConfigError
from hubotd.replay import config_for, cut_note, format_table, open_recording, run_replay


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "replay",
        help="re-drive the twin with a recording's commands; recorded vs replayed joints",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    p.add_argument("file", type=Path, metavar="F.mcap", help="a recording of hubotd run --record")
    p.add_argument(
        "--speed",
        type=float,
        default=0.0,
        metavar="X",
        help="X times the recorded pace (1: as recorded); 0, the default: as fast as the twin "
        "cycles (the comparison is the same: the twin runs in lockstep either way)",
    )
    p.add_argument(
        "--config",
        type=Path,
        metavar="FILE",
        help="the twin's configuration (default: the one recorded in the file for a --sim "
        "session, config/sim.toml for a recording made on hardware)",
    )
    p.add_argument("--json", type=Path, metavar="FILE", help="also write the report there")
    p.set_defaults(handler=replay)


def replay(args: argparse.Namespace) -> int:
    if not math.isfinite(args.speed) or args.speed < 0:
        print(f"hubotd replay: --speed {args.speed}: expected a number >= 0", file=sys.stderr)
        return 2
    try:
        rec = open_recording(args.file)
    except ValueError as exc:
        print(f"hubotd replay: {exc}", file=sys.stderr)
        return 2
    keep: list[Any] = []
    try:
        config, where = config_for(rec, args.config, keep)
    except ConfigError as exc:
        print(f"hubotd replay: {exc}", file=sys.stderr)
        return 2
    print(f"hubotd replay: {args.file}{cut_note(rec)} on the twin of {where}", file=sys.stderr)
    try:
        report = run_replay(
            rec,
            config,
            speed=args.speed,
            progress=lambda c, n: print(f"  cycle {c}/{n}", file=sys.stderr),
        )
    except (ValueError, KeyError) as exc:
        print(f"hubotd replay: {args.file}: {exc}", file=sys.stderr)
        return 1
    except RuntimeError as exc:  # no bus came up
        print(f"hubotd replay: the twin did not come up: {exc}", file=sys.stderr)
        return 1
    finally:
        for tmp in keep:
            tmp.cleanup()
    print(format_table(report))
    line = json.dumps(report, sort_keys=True)
    if args.json is not None:
        args.json.write_text(line + "\n", encoding="utf-8")
    print(line)
    return 0
