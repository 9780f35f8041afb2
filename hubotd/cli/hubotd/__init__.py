"""The ``hubotd`` command: the robot side (daemon, twin, experiments, knowledge and motor tools).

One module per command group (``run``, ``twin``, ``knowledge``, ``check-config``, ``config``,
``experiment``, ``export``, ``motors``, ``odrive``, ``record``, ``replay``), each registering its
subparser in :func:`build_parser`; ``motors setup`` and ``motors calibrate`` (``motor_setup``,
``calibration``) join the ``motors`` group there.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from hubotd import __version__
from hubotd.cli import broken_pipe
from hubotd.cli.hubotd import (
    calibration,
    check_config,
    config_files,
    experiment,
    export,
    knowledge,
    motor_setup,
    motors,
    odrive,
    record,
    replay,
    run,
    twin,
)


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
    run.add_parser(commands)
    twin.add_parser(commands)
    knowledge.add_parser(commands)
    check_config.add_parser(commands)
    config_files.add_parser(commands)
    experiment.add_parser(commands)
    export.add_parser(commands)
    motor_commands = motors.add_parser(commands)
    motor_setup.add_setup(motor_commands)
    calibration.add_calibrate(motor_commands)
    odrive.add_parser(commands)
    record.add_parser(commands)
    replay.add_parser(commands)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    handler = getattr(args, "handler", None)
    if handler is None:
        parser.print_help(sys.stderr)
        return 2
    try:
        code = int(handler(args))
        sys.stdout.flush()  # a closed pipe shows here, not in the interpreter's exit
        return code
    except BrokenPipeError:  # ``hubotd check-config FILE | head``: exit as a shell would
        return broken_pipe()
