"""The ``hubot`` command: the client side, talking to a running ``hubotd`` over Zenoh only.

``hubot status`` and ``hubot watch`` show the robot from ``state/health``, ``state/joints``,
``state/base``, ``knowledge/stats`` and the liveliness token, ``hubot faults`` every joint's
problem in words; ``estop``, ``reset``, ``reboot``, ``clear-errors``, ``mode``,
``handover``, ``joints`` and ``base`` send one query to ``cmd/<verb>`` and print the daemon's
answer on one line. ``hubot eval`` is the keyboard evaluation client of the hand-to-hand trials:
it waits for a candidate on ``trial/events``, reads one key 0-9 (no Enter) and sends the score
through ``eval``; ``hubot eval --score N`` is its form for scripts. Every session is a Zenoh
*client* built by :func:`hubotd.api.session.loopback_config` (scouting off); ``hubot web`` serves
the evaluation page from such a session (:mod:`hubotd.web.server`). A session is closed on
every path: subscribers use channels (no Python callback threads), so nothing can keep the process
alive. Keys and payloads: ``docs/api.md``.

The command line only parses and prints: reaching the daemon, the snapshots and their text, the
faults, following and scoring the trials (the keyboard client too), recording, and reading a
robot id, a score or a joint goal are the library :mod:`hubotd.client`, which other front ends
share. One module per command group: :mod:`~hubotd.cli.hubot.status` (``status``,
``watch``, ``faults``), :mod:`~hubotd.cli.hubot.commands` (``estop`` .. ``base``),
:mod:`~hubotd.cli.hubot.evaluate` (``eval``), :mod:`~hubotd.cli.hubot.web` (``web``) and
:mod:`~hubotd.cli.hubot.record` (``record``), sharing :mod:`~hubotd.cli.hubot.connection` (the
exit codes, the daemon of the global options). This module parses the command line
(:func:`build_parser`) and maps the errors to exit codes (:func:`main`). The parser is built
here in one piece, not by each module, because the order of the commands in ``hubot --help``
interleaves the groups (``web`` adds its own subparser: its options are its own).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from hubotd import __version__
from hubotd.api.payloads import MODES
from hubotd.api.session import DEFAULT_ENDPOINT
from hubotd.cli import arg_type, broken_pipe, number_arg
from hubotd.cli.hubot import commands, evaluate, record, status, web
from hubotd.cli.hubot.connection import EXIT_ERROR, EXIT_NO_DAEMON, EXIT_USAGE, endpoints
from hubotd.client.commands import parse_goal
from hubotd.client.connection import DaemonError, NoDaemon, UsageError, parse_robot_id
from hubotd.client.evaluate import SCORE_HELP, parse_rater, parse_score

EPILOG = """\
exit status:
  0  ok: the daemon accepted the command or the score (or status/watch showed the robot;
     watch: Ctrl-C; eval: q)
  1  the daemon answered with an error (printed on stderr), or sent a payload of another schema;
     eval --score: the score was refused (stale trial, out of range, busy), or no candidate
     awaited a score within --wait
  2  usage error: bad arguments, robot id or --config file
  3  no daemon answers: nobody listens at the endpoint, no reply or state within --timeout,
     no liveliness token for the robot id; watch, eval: the daemon disappeared
  141  the reader of the output went away (`hubot status | head`); nothing more is printed

An ok reply means the daemon validated the command and queued it for its control loop; the
effect shows in `hubot status` within a control cycle (health is published once a second).
"""


# --------------------------------------------------------------------------- arguments

# The robot id, a score and a joint goal as the library reads them (its words for what is wrong);
# the plain numbers of the options below are this command line's.
_robot_id = arg_type(parse_robot_id)
_score = arg_type(parse_score)
_rater = arg_type(parse_rater)
_goal = arg_type(parse_goal)


_timeout = number_arg(float, "a positive number of seconds, e.g. 3", low=0)
_finite = number_arg(float, "a finite number")
_trial = number_arg(int, "a trial number")
_count = number_arg(int, "a whole number >= 1", low=0)


def build_parser() -> argparse.ArgumentParser:
    """The ``hubot`` command line; each subcommand sets ``handler`` (see :func:`main`)."""
    parser = argparse.ArgumentParser(
        prog="hubot",
        description="hubot: watch and command a running hubotd over Zenoh (client mode).",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"hubot {__version__}")
    parser.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help=f"the daemon's Zenoh endpoint (repeatable; default {DEFAULT_ENDPOINT})",
    )
    parser.add_argument(
        "--robot-id",
        type=_robot_id,
        default="hubot",
        metavar="ID",
        help="the robot's id: keys hubot/ID/... (default hubot, the id of hubotd run --sim)",
    )
    parser.add_argument(
        "--config",
        metavar="JSON5FILE",
        help="extra Zenoh settings for remote use (authentication, TLS), a JSON5 object",
    )
    parser.add_argument(
        "--timeout",
        type=_timeout,
        default=3.0,
        metavar="S",
        help="seconds to wait for a reply or the first state (default 3)",
    )
    # Each subcommand sets ``handler``: a function of the parsed arguments returning the exit code.
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("status", help="one screen: state, mode, loop, joints, faults, buses")
    p.add_argument("--json", action="store_true", help="print one JSON object instead")
    p.set_defaults(handler=status.cmd_status)

    p = sub.add_parser("watch", help="the status screen, refreshed live until Ctrl-C")
    p.add_argument("--count", type=_count, metavar="N", help="stop after N redraws")
    p.set_defaults(handler=status.cmd_watch)

    p = sub.add_parser(
        "faults",
        help="every joint with a fault: the daemon's and what the device reports (hardware "
        "error bits, torque lost, an ODrive axis error or disarm reason)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object instead")
    p.set_defaults(handler=status.cmd_faults)

    p = sub.add_parser("estop", help="emergency stop: cut every goal now and hold")
    p.set_defaults(handler=commands.cmd_estop)

    p = sub.add_parser("reset", help="leave e-stop, clear faults, resume holding")
    p.set_defaults(handler=commands.cmd_reset)

    p = sub.add_parser(
        "reboot", help="reboot one faulted Dynamixel servo while the rest run (operators)"
    )
    p.add_argument("joint", metavar="JOINT", help="the faulted servo's joint, e.g. r_elbow")
    p.set_defaults(handler=commands.cmd_reboot)

    p = sub.add_parser(
        "clear-errors", help="clear one faulted ODrive axis's errors while the rest run"
    )
    p.add_argument("axis", metavar="AXIS", help="the axis's joint, e.g. wheel_left")
    p.set_defaults(handler=commands.cmd_clear_errors)

    p = sub.add_parser("mode", help="set the behaviour mode")
    p.add_argument("name", choices=MODES, metavar="NAME", help=f"one of {', '.join(MODES)}")
    p.set_defaults(handler=commands.cmd_mode)

    p = sub.add_parser("handover", help="a hand-to-hand trial at X Y Z (m, robot base frame)")
    p.add_argument("x", type=_finite, metavar="X", help="m, forward")
    p.add_argument("y", type=_finite, metavar="Y", help="m, to the left")
    p.add_argument("z", type=_finite, metavar="Z", help="m, up")
    p.set_defaults(handler=commands.cmd_handover)

    p = sub.add_parser(
        "eval",
        help="score the trials' candidates: one key 0-9 (0 excellent), s skip, r replay, q quit",
        description="Wait for each candidate of a hand-to-hand trial on trial/events and score "
        "it with one key, without Enter: 0 (excellent) .. 9 (worst), s skips it (no score is "
        "sent), r replays its measured hand path in the terminal (drawn from this client's "
        "state/joints samples; nothing is sent, the arm does not move), q quits. When stdin is "
        "not a terminal, one line each (an r line prints the replay's summary). With --score N, "
        "score without asking: the candidate --trial T --h H, or the next one(s) awaiting a "
        "score. Every score is sent with who gave it (--rater).",
    )
    p.add_argument(
        "--rater",
        type=_rater,
        metavar="NAME",
        help="who scores, stored with every score: 1 to 64 printable characters (default "
        "$HUBOT_RATER when set and not empty; without either no name is sent and the daemon "
        "stores 'unknown', or on a secured link the link's user)",
    )
    p.add_argument("--score", type=_score, metavar="N", help=f"send N, {SCORE_HELP}, and exit")
    p.add_argument("--trial", type=_trial, metavar="T", help="with --score: the trial (and --h)")
    p.add_argument("--h", dest="h", type=_count, metavar="H", help="with --score: the round")
    p.add_argument(
        "--count",
        type=_count,
        metavar="K",
        help="with --score: score the next K candidates, then exit (default 1)",
    )
    p.add_argument(
        "--wait",
        type=_timeout,
        default=30.0,
        metavar="S",
        help="with --score: seconds to wait for each candidate (default 30)",
    )
    p.set_defaults(handler=evaluate.cmd_eval)

    web.add_parser(sub)
    record.add_parser(sub)

    p = sub.add_parser("joints", help="joint goals (manual mode only)")
    p.add_argument("goals", type=_goal, nargs="+", metavar="NAME=VALUE", help="goal in rad")
    p.add_argument("--deg", action="store_true", help="the values are in degrees")
    p.set_defaults(handler=commands.cmd_joints)

    p = sub.add_parser("base", help="base twist: V m/s forward, W rad/s counter-clockwise")
    p.add_argument("v", type=_finite, metavar="V", help="linear velocity, m/s")
    p.add_argument("w", type=_finite, metavar="W", help="angular velocity, rad/s")
    p.set_defaults(handler=commands.cmd_base)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``hubot`` with ``argv``; the exit status (the epilog's table, 130 on Ctrl-C)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    handler = getattr(args, "handler", None)
    if handler is None:
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    try:
        code = int(handler(args))
        sys.stdout.flush()  # a closed pipe shows here, not in the interpreter's exit
        return code
    except BrokenPipeError:
        return broken_pipe()
    except UsageError as exc:
        print(f"hubot: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except DaemonError as exc:
        print(f"hubot: {exc}", file=sys.stderr)
        return EXIT_ERROR
    except NoDaemon as exc:
        print(
            f"hubot: no daemon answers for robot {args.robot_id!r} at "
            f"{', '.join(endpoints(args))} (is hubotd running? --connect/--robot-id)",
            file=sys.stderr,
        )
        print(f"hubot: ({exc})", file=sys.stderr)
        return EXIT_NO_DAEMON
    except KeyboardInterrupt:
        return 130
