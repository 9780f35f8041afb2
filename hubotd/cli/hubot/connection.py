"""What every ``hubot`` command shares: the exit codes, the daemon to reach from the global
options (:func:`target`), and one query with its answer printed on one line (:func:`query`).

Sessions, keys, queries and their errors are the library's (:mod:`hubotd.client.connection`);
:func:`hubotd.cli.hubot.main` maps those errors to the exit codes here.
"""

from __future__ import annotations

import argparse
from collections.abc import Mapping
from typing import Any

from hubotd.client.commands import answer_fields, command
from hubotd.client.connection import Target

EXIT_OK = 0
EXIT_ERROR = 1  # the daemon answered with an error
EXIT_USAGE = 2  # bad command line or --config file
EXIT_NO_DAEMON = 3  # nobody answers (or the daemon went away during watch)


def target(args: argparse.Namespace) -> Target:
    """The daemon of ``--robot-id`` at ``--connect``, with ``--config`` and ``--timeout``."""
    return Target(
        robot_id=args.robot_id,
        connect=tuple(args.connect or ()),
        config=args.config,
        timeout=args.timeout,
    )


def endpoints(args: argparse.Namespace) -> list[str]:
    """The daemon's endpoints: those of ``--connect``, else the default one."""
    return target(args).endpoints


def query(args: argparse.Namespace, verb: str, payload: Mapping[str, Any]) -> int:
    """Send ``payload`` to ``cmd/<verb>``; print the answer on one line; the exit status."""
    fields = answer_fields(command(target(args), verb, payload))
    print(f"cmd/{verb}: ok{' ' + fields if fields else ''}")
    return EXIT_OK
