"""``hubot status``, ``hubot watch`` and ``hubot faults``: the robot on one screen.

The view, its snapshot and its text are the library's (:mod:`hubotd.client.status`,
:mod:`hubotd.client.faults`): ``status`` prints one snapshot (or its JSON), ``watch`` redraws
about 5 times a second until Ctrl-C or until the daemon's token is withdrawn, and ``faults``
prints every joint with a problem.
"""

from __future__ import annotations

import argparse
import json
import sys

from hubotd.cli.hubot.connection import EXIT_NO_DAEMON, EXIT_OK, target
from hubotd.client.faults import faults_json, faults_text
from hubotd.client.status import open_view, render, snapshot, watch


def cmd_faults(args: argparse.Namespace) -> int:
    """``hubot faults``: every joint with a problem, from the daemon's own health sample."""
    snap = snapshot(target(args), stats=False)
    if args.json:
        print(json.dumps(faults_json(snap.robot_id, snap.health), separators=(",", ":")))
        return EXIT_OK
    for line in faults_text(snap.robot_id, snap.health):
        print(line)
    return EXIT_OK


def cmd_status(args: argparse.Namespace) -> int:
    snap = snapshot(target(args))
    if args.json:
        print(json.dumps(snap.as_json(), indent=None, separators=(",", ":")))
    else:
        print(render(snap))
    return EXIT_OK


def cmd_watch(args: argparse.Namespace) -> int:
    tty = sys.stdout.isatty()
    redraws = 0
    where = target(args)
    try:
        with open_view(where) as view:
            view.wait_first()
            for snap in watch(view):
                screen = render(snap)
                if tty:  # home, each line erased to its end, then the rest of the screen
                    out = "\x1b[H" + screen.replace("\n", "\x1b[K\n") + "\x1b[K\n\x1b[J"
                else:  # a pipe or a file: screens one after the other
                    out = screen + "\n\n"
                sys.stdout.write(out)
                sys.stdout.flush()
                redraws += 1
                if args.count is not None and redraws >= args.count:
                    return EXIT_OK
            print(
                f"hubot: the daemon of robot {args.robot_id!r} is gone "
                f"(its liveliness token {where.key('alive')} was withdrawn)",
                file=sys.stderr,
            )
            return EXIT_NO_DAEMON
    except KeyboardInterrupt:
        return EXIT_OK
