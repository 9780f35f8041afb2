"""The one-shot commands of ``hubot``: ``estop``, ``reset``, ``reboot``, ``clear-errors``,
``mode``, ``handover``, ``joints`` and ``base``. Each sends one query to ``cmd/<verb>`` and prints
the daemon's answer on one line (:func:`~hubotd.cli.hubot.connection.query`, over
:mod:`hubotd.client.commands`); its exit status is that of the answer. Each handler is one line
of :func:`sends`: the verb, and its payload from the parsed arguments.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Mapping
from typing import Any

from hubotd.cli.hubot.connection import query
from hubotd.client.commands import joint_goals

Handler = Callable[[argparse.Namespace], int]


def sends(verb: str, payload: Callable[[argparse.Namespace], Mapping[str, Any]]) -> Handler:
    """The handler of a one-shot command: the ``payload`` of the parsed arguments to
    ``cmd/<verb>``, its answer printed."""
    return lambda args: query(args, verb, payload(args))


cmd_estop = sends("estop", lambda args: {})
cmd_reset = sends("reset", lambda args: {})
cmd_reboot = sends("reboot", lambda args: {"joint": args.joint})
cmd_clear_errors = sends("clear_errors", lambda args: {"axis": args.axis})
cmd_mode = sends("mode", lambda args: {"mode": args.name})
cmd_handover = sends("handover", lambda args: {"target": [args.x, args.y, args.z]})
cmd_joints = sends("joints", lambda args: {"goals": joint_goals(args.goals, args.deg)})
cmd_base = sends("base", lambda args: {"v": args.v, "w": args.w})
