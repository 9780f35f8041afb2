"""The one-shot commands of ``hubot``: ``estop``, ``reset``, ``mode``, ``handover``, ``joints``
and ``base``. Each sends one query to ``cmd/<verb>`` and prints the daemon's answer on one line
(:func:`~hubotd.cli.hubot.connection.query`, over :mod:`hubotd.client.commands`); its exit status
is that of the answer.
"""

from __future__ import annotations

import argparse

from hubotd.cli.hubot.connection import query
from hubotd.client.commands import joint_goals


def cmd_estop(args: argparse.Namespace) -> int:
    return query(args, "estop", {})


def cmd_reset(args: argparse.Namespace) -> int:
    return query(args, "reset", {})


def cmd_reboot(args: argparse.Namespace) -> int:
    return query(args, "reboot", {"joint": args.joint})


def cmd_clear_errors(args: argparse.Namespace) -> int:
    return query(args, "clear_errors", {"axis": args.axis})


def cmd_mode(args: argparse.Namespace) -> int:
    return query(args, "mode", {"mode": args.name})


def cmd_handover(args: argparse.Namespace) -> int:
    return query(args, "handover", {"target": [args.x, args.y, args.z]})


def cmd_joints(args: argparse.Namespace) -> int:
    return query(args, "joints", {"goals": joint_goals(args.goals, args.deg)})


def cmd_base(args: argparse.Namespace) -> int:
    return query(args, "base", {"v": args.v, "w": args.w})
