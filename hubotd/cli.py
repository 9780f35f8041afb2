"""The ``hubotd`` command: the robot side (daemon, twin, experiments, knowledge tools).

Subcommands are registered in :func:`build_parser`; each later part of the service adds its own.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from hubotd import __version__, config_cli, experiment, knowledge_cli, run_cli, twin


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hubotd",
        description=(
            "hubotd: a learning partner-robot daemon. It drives Dynamixel servos and ODrive "
            "drives over their real wire protocols (or a PyBullet twin that speaks the same "
            "protocols), learns hand-to-hand and imitation behaviours from people, and serves "
            "state, commands and evaluations over Zenoh."
        ),
    )
    parser.add_argument("--version", action="version", version=f"hubotd {__version__}")
    # Each subcommand sets ``handler``: a function of the parsed arguments returning the exit code.
    commands = parser.add_subparsers(dest="command", metavar="COMMAND")
    run_cli.add_parser(commands)
    twin.add_parser(commands)
    knowledge_cli.add_parser(commands)
    config_cli.add_parser(commands)
    experiment.add_parser(commands)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    handler = getattr(args, "handler", None)
    if handler is None:
        parser.print_help(sys.stderr)
        return 2
    return int(handler(args))


if __name__ == "__main__":
    sys.exit(main())
