"""``hubotd motors calibrate``: homing offsets from a known pose, the range of motion by hand.

The procedure is :mod:`hubotd.drivers.dynamixel_calibration`'s, for the Dynamixel joints of a
configuration, on hardware or on the twin; :mod:`hubotd.config.motors` gives it what only the
configuration knows (the bus, the joints, the URDF's limits, the Homing_Offset range a
configuration accepts), then writes the calibration file beside the configuration
(``robot.calibration.toml``) and verifies it by loading the configuration back: the daemon's
configure writes the same Homing_Offset to the servo every start (a replaced servo gets it too).
This module parses the arguments and is the person at the terminal (:class:`TerminalPerson`).
"""

from __future__ import annotations

import argparse
import select
import sys
from pathlib import Path

from hubotd.config import load_config
from hubotd.config.motors import calibrate_config, calibration_joints, dynamixel_bus
from hubotd.drivers.dynamixel_calibration import DEFAULT_MARGIN
from hubotd.drivers.errors import HubotError


class TerminalPerson:
    """A person at the terminal (a :class:`~hubotd.drivers.dynamixel_setup.Person`): Enter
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
        help="the joints to calibrate (default: every position joint on the Dynamixel bus)",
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
        bus = dynamixel_bus(config)
        names = calibration_joints(bus, args.joints, args.margin)
    except (HubotError, ValueError) as exc:
        print(f"hubotd motors calibrate: {exc}", file=sys.stderr)
        return 2
    try:
        results, path = calibrate_config(args.config, bus, names, TerminalPerson(), args.margin)
    except (HubotError, ValueError, KeyboardInterrupt) as exc:
        print(
            f"\nhubotd motors calibrate: {exc or 'interrupted'}; nothing written", file=sys.stderr
        )
        return 1
    finally:
        bus.shutdown()
    print(f"calibration of {len(results)} joint(s) written to {path} (and verified)")
    return 0
