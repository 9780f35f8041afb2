"""``hubotd motors setup``: bring a new robot up from a bag of servos, one servo at a time.

New XM430s all come as id 1 at 57,600 bit/s, so they cannot share a bus until each has its own
id. As LeRobot's setup-motors does, this walks the configuration's Dynamixel joints in order:
"connect only r_shoulder_pitch's servo, press Enter"; it scans every id at every rate (the servo
may be new, or come from another robot), refuses unless exactly one servo answers, and gives it
the joint's id and the bus's rate with ``set-id`` and ``set-baud`` (each refuses a taken target
and confirms by reading back). A joint whose servo already has both is left as it is.

The walk is :func:`hubotd.drivers.dynamixel_setup.setup_servos`; this module finds the
configuration's bus, port, rate and joints for it, and prints what it does.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hubotd.cli.hubotd.calibration import TerminalPerson
from hubotd.cli.hubotd.motors import print_change
from hubotd.config import HubotConfig, load_config
from hubotd.drivers.dynamixel_setup import Person, StepFailed, setup_servos
from hubotd.drivers.errors import HubotError, SetupError

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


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
        help="the serial port (default: the configuration's Dynamixel bus port)",
    )
    p.set_defaults(handler=cmd_setup)


def _bus(config: HubotConfig, port: str | None) -> tuple[str, str, int]:
    """(bus name, port, rate) of the configuration's Dynamixel bus."""
    dxl = [(n, b) for n, b in config.buses.items() if b.kind == "dynamixel"]
    if len(dxl) != 1:
        raise SetupError(f"{config.source}: expected one Dynamixel bus, found {len(dxl)}")
    name, settings = dxl[0]
    own = config.dynamixel_settings(name)
    # An endpoints file's port is the twin's pty: as good as a serial port here.
    path = port or (None if settings.twin else own.port)
    if not path:
        raise SetupError(
            f"{config.source}: bus {name} is the in-process twin, with no serial port: give "
            "--port (a hubotd twin's pty, or the robot's adapter)"
        )
    return name, str(path), int(own.baudrate)


def setup(config: HubotConfig, port: str | None, person: Person) -> list[str]:
    """The walk of the module docstring; the lines it reports, one per joint."""
    bus, path, baud = _bus(config, port)
    joints = [(j.name, j.config.device_id) for j in config.joints.values() if j.bus == bus]
    return setup_servos(path, baud, joints, person, report=print_change)


def cmd_setup(args: argparse.Namespace) -> int:
    try:
        config = load_config(args.config)
    except HubotError as exc:
        print(f"hubotd motors setup: {exc}", file=sys.stderr)
        return EXIT_USAGE
    try:
        lines = setup(config, args.port, TerminalPerson())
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
