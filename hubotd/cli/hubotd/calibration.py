"""``hubotd motors calibrate``: homing offsets from a known pose, the range of motion by hand.

The procedure is :mod:`hubotd.drivers.dynamixel_calibration`'s, for the Dynamixel joints of a
configuration, on hardware or on the twin; this module gives it what only the configuration
knows (the bus, the joints, the URDF's limits, the Homing_Offset range a configuration accepts)
and a person at the terminal, then writes the calibration file beside the configuration
(``robot.calibration.toml``) and verifies it by loading the configuration back: the daemon's
configure writes the same Homing_Offset to the servo every start (a replaced servo gets it too).
"""

from __future__ import annotations

import argparse
import select
import sys
from collections.abc import Sequence
from pathlib import Path

from hubotd.config import HubotConfig, load_config
from hubotd.config.loader import HOMING_OFFSET_MAX, calibration_path
from hubotd.drivers.base import ControlMode
from hubotd.drivers.dynamixel import DynamixelBus
from hubotd.drivers.dynamixel_calibration import (
    DEFAULT_MARGIN,
    CalibrationError,
    JointCalibration,
    calibrate,
    write_calibration_file,
)
from hubotd.drivers.errors import ConfigError, HubotError
from hubotd.planning.kinematics import parse_joints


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


def write_calibration(config_path: Path, results: Sequence[JointCalibration]) -> Path:
    """The calibration file beside the configuration (the old one kept as ``.bak``), merged
    with the joints it already had; then verified by loading the configuration back."""
    path = calibration_path(config_path)
    write_calibration_file(path, results, config_name=config_path.name)
    config = load_config(config_path)  # the rules of the configuration judge it too
    for r in results:
        got = config.joints[r.name].config
        if (got.homing_offset, got.limits.position_min, got.limits.position_max) != (
            r.homing_offset, r.position_min, r.position_max,
        ):  # fmt: skip
            raise CalibrationError(f"{path}: {r.name} reads back differently: {got}")
    return path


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


def dynamixel_bus(config: HubotConfig) -> DynamixelBus:
    """The configuration's Dynamixel bus driver (hardware, or a twin through its endpoints)."""
    from hubotd.config.buses import build_buses

    buses = [b for b in build_buses(config, None) if isinstance(b, DynamixelBus)]
    if len(buses) != 1:
        raise ConfigError(f"{config.source}: expected one Dynamixel bus, found {len(buses)}")
    return buses[0]


def cmd_calibrate(args: argparse.Namespace) -> int:
    try:
        config = load_config(args.config)
        bus = dynamixel_bus(config)
    except (HubotError, ValueError) as exc:
        print(f"hubotd motors calibrate: {exc}", file=sys.stderr)
        return 2
    position = [n for n in bus.joints if bus.joint(n).mode is ControlMode.POSITION]
    names = [n.strip() for n in args.joints.split(",")] if args.joints else position
    unknown = [n for n in names if n not in position]
    if unknown or not 0.0 <= args.margin < 0.5:
        what = f"--joints {unknown}: expected some of {', '.join(position)}" if unknown else (
            f"--margin {args.margin}: expected 0 <= rad < 0.5"
        )  # fmt: skip
        print(f"hubotd motors calibrate: {what}", file=sys.stderr)
        return 2
    urdf = {
        j.name: (j.lower, j.upper) for j in parse_joints().values() if j.movable
    }  # fmt: skip
    try:
        bus.configure()  # scan and settings; torque stays off
        results = calibrate(
            bus, names, TerminalPerson(), urdf, offset_max=HOMING_OFFSET_MAX, margin=args.margin
        )
        path = write_calibration(args.config, results)
    except (HubotError, ValueError, KeyboardInterrupt) as exc:
        print(
            f"\nhubotd motors calibrate: {exc or 'interrupted'}; nothing written", file=sys.stderr
        )
        return 1
    finally:
        bus.shutdown()
    print(f"calibration of {len(results)} joint(s) written to {path} (and verified)")
    return 0
