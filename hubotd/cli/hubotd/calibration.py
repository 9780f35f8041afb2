"""``hubotd motors calibrate``: homing offsets from a known pose, the range of motion by hand.

The procedure is :mod:`hubotd.drivers.servo_calibration`'s, with the homing offsets of the
family of the configuration's serial motor bus (``--bus`` when it has several): Dynamixel
(:mod:`~hubotd.drivers.dynamixel_calibration`) or Feetech STS
(:mod:`~hubotd.drivers.feetech_calibration`), on hardware or on a twin.
:mod:`hubotd.config.motors` gives it what only the configuration knows (the bus, the joints,
the URDF's limits, the Homing_Offset range a configuration accepts), then writes the calibration
file beside the configuration (``robot.calibration.toml``) and verifies it by loading the
configuration back. A Dynamixel's offset goes in the file, and the daemon's configure writes it
to the servo every start (a replaced servo gets it too); a Feetech servo keeps its own in its
EEPROM, written unlocked so that it survives a power cycle, and the file holds its limits.
This module parses the arguments and is the person at the terminal (:class:`TerminalPerson`).
"""

from __future__ import annotations

import argparse
import select
import sys
from pathlib import Path

from hubotd.config import load_config
from hubotd.config.motors import calibrate_config, calibration_joints, motor_bus
from hubotd.drivers.errors import HubotError
from hubotd.drivers.servo_calibration import DEFAULT_MARGIN


class TerminalPerson:
    """A person at the terminal (a :class:`~hubotd.drivers.servo_setup.Person`): Enter
    confirms."""

    def say(self, text: str) -> None:
        print(text, flush=True)

    def show(self, text: str) -> None:
        print(f"\r{text}\x1b[K", end="", flush=True)

    def wait(self) -> None:
        input()

    def done(self) -> bool:
        ready, _, _ = select.select([sys.stdin], [], [], 0.0)
        if ready:
            sys.stdin.readline()
            print()
            return True
        return False


# --------------------------------------------------------------------------- the command


def add_calibrate(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "calibrate",
        help="homing offsets from the zero pose and the range of motion by hand, into the "
        "calibration file beside the configuration",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    p.add_argument("--config", type=Path, required=True, metavar="FILE", help="the robot's TOML")
    p.add_argument(
        "--joints",
        metavar="A,B",
        help="the joints to calibrate (default: every position joint on the bus)",
    )
    p.add_argument(
        "--bus",
        metavar="NAME",
        help="the serial motor bus (dynamixel or feetech) whose joints to calibrate; needed "
        "only when the configuration has more than one",
    )
    p.add_argument(
        "--margin",
        type=float,
        default=DEFAULT_MARGIN,
        metavar="RAD",
        help=f"inside each end of the range moved by hand (default {DEFAULT_MARGIN})",
    )
    p.set_defaults(handler=cmd_calibrate)


def cmd_calibrate(args: argparse.Namespace) -> int:
    try:
        config = load_config(args.config)
        bus = motor_bus(config, args.bus)
        names = calibration_joints(bus, args.joints, args.margin)
    except (HubotError, ValueError) as exc:
        print(f"hubotd motors calibrate: {exc}", file=sys.stderr)
        return 2
    try:
        results, path = calibrate_config(args.config, bus, names, TerminalPerson(), args.margin)
    except (HubotError, ValueError, KeyboardInterrupt, EOFError) as exc:
        print(
            f"\nhubotd motors calibrate: {exc or 'interrupted'}; nothing written", file=sys.stderr
        )
        return 1
    finally:
        bus.shutdown()
    print(f"calibration of {len(results)} joint(s) written to {path} (and verified)")
    return 0
