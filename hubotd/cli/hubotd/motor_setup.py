"""``hubotd motors setup``: bring a new robot up from a bag of servos, one servo at a time.

New servos of a family all come with one id (XM430s: id 1 at 57,600 bit/s; STS3215s: id 1 at
1 Mbit/s), so they cannot share a bus until each has its own id. As LeRobot's setup-motors does,
this walks the joints of the configuration's serial motor bus (``--bus`` when it has several) in
order: "connect only r_shoulder_pitch's servo, press Enter"; it scans every id at every rate of
the bus's family (the servo may be new, or come from another robot), refuses unless exactly one
servo answers, and gives it the joint's id and the bus's rate with ``set-id`` and ``set-baud``
(each refuses a taken target and confirms by reading back). A joint whose servo already has both
is left as it is.

The walk is :func:`hubotd.drivers.servo_setup.setup_servos`, given the configuration's bus,
its family's port, rate and joints by :func:`hubotd.config.motors.setup_motors`; this module
parses the arguments and prints what it does.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hubotd.cli import EXIT_FAILED, EXIT_OK, EXIT_USAGE
from hubotd.cli.hubotd.calibration import TerminalPerson
from hubotd.cli.hubotd.motors import print_change
from hubotd.config import load_config
from hubotd.config.motors import motor_bus_name, setup_motors
from hubotd.drivers.errors import HubotError
from hubotd.drivers.servo_setup import StepFailed


def add_setup(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "setup",
        help="give each of the configuration's servos its id and rate, one servo connected at "
        "a time (a new robot from a bag of servos)",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    p.add_argument("--config", type=Path, required=True, metavar="FILE", help="the robot's TOML")
    p.add_argument(
        "--port",
        metavar="P",
        help="the serial port (default: the bus's own port)",
    )
    p.add_argument(
        "--bus",
        metavar="NAME",
        help="the serial motor bus (dynamixel or feetech) whose servos to set up; needed only "
        "when the configuration has more than one",
    )
    p.set_defaults(handler=cmd_setup)


def cmd_setup(args: argparse.Namespace) -> int:
    try:
        config = load_config(args.config)
        motor_bus_name(config, args.bus)
    except HubotError as exc:
        print(f"hubotd motors setup: {exc}", file=sys.stderr)
        return EXIT_USAGE
    try:
        lines = setup_motors(config, args.port, TerminalPerson(), report=print_change, bus=args.bus)
    except StepFailed as exc:  # the step's own words first, as the step's command prints them
        print(f"hubotd motors {exc.step}: {exc.cause}", file=sys.stderr)
        print(f"hubotd motors setup: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except HubotError as exc:
        print(f"hubotd motors setup: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except (KeyboardInterrupt, EOFError):
        print(
            "\nhubotd motors setup: stopped; the servos done so far keep their ids", file=sys.stderr
        )
        return EXIT_FAILED
    print(f"{len(lines)} servo(s) set up; connect them all and check: hubotd motors scan")
    return EXIT_OK
