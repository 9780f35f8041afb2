"""The motor tools of a configuration: ``hubotd motors setup`` and ``hubotd motors calibrate``.

The procedures are the drivers' (:func:`hubotd.drivers.dynamixel_setup.setup_servos`, the walk
of a new robot's servos one at a time; :func:`hubotd.drivers.dynamixel_calibration.calibrate`,
the homing offsets and the range of motion), which need no configuration. This module gives them
what only a configuration knows: its one Dynamixel bus (its driver, or its port and rate), its
joints and their ids, the URDF's limits and the Homing_Offset range a configuration accepts; and
it writes the calibration file beside the configuration, verified by loading the configuration
back (the daemon's configure writes the same Homing_Offset to the servo every start). The
command lines (``hubotd.cli.hubotd.motor_setup``, ``hubotd.cli.hubotd.calibration``) parse the
arguments, ask the person at the terminal and print.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

from hubotd.config.buses import build_buses
from hubotd.config.loader import HOMING_OFFSET_MAX, calibration_path, load_config
from hubotd.config.schema import HubotConfig
from hubotd.drivers.base import ControlMode
from hubotd.drivers.dynamixel import DynamixelBus
from hubotd.drivers.dynamixel_calibration import (
    CalibrationError,
    JointCalibration,
    calibrate,
    write_calibration_file,
)
from hubotd.drivers.dynamixel_setup import BaudChange, IdChange, Person, setup_servos
from hubotd.drivers.errors import ConfigError, SetupError
from hubotd.planning.kinematics import parse_joints

# ----------------------------------------------------------------------------- motors setup


def dynamixel_port(config: HubotConfig, port: str | None) -> tuple[str, str, int]:
    """(bus name, port, rate) of the configuration's one Dynamixel bus, ``port`` instead of
    its own when given; SetupError when there is not exactly one, or no port to reach it by."""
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


def setup_motors(
    config: HubotConfig,
    port: str | None,
    person: Person,
    report: Callable[[IdChange | BaudChange], None] = lambda change: None,
) -> list[str]:
    """Give each of the configuration's Dynamixel joints its id and the bus's rate, one servo
    connected at a time (:func:`~hubotd.drivers.dynamixel_setup.setup_servos`, on ``port`` or
    the bus's own); each change goes to ``report``. The lines it reports, one per joint."""
    bus, path, baud = dynamixel_port(config, port)
    joints = [(j.name, j.config.device_id) for j in config.joints.values() if j.bus == bus]
    return setup_servos(path, baud, joints, person, report=report)


# ----------------------------------------------------------------------------- motors calibrate


def dynamixel_bus(config: HubotConfig) -> DynamixelBus:
    """The configuration's Dynamixel bus driver (hardware, or a twin through its endpoints)."""
    buses = [b for b in build_buses(config, None) if isinstance(b, DynamixelBus)]
    if len(buses) != 1:
        raise ConfigError(f"{config.source}: expected one Dynamixel bus, found {len(buses)}")
    return buses[0]


def calibration_joints(bus: DynamixelBus, joints: str | None, margin: float) -> list[str]:
    """The joints to calibrate: those of ``joints`` (``A,B``), by default every position joint
    of ``bus``; ValueError naming the option for an unknown joint or a margin out of range."""
    position = [n for n in bus.joints if bus.joint(n).mode is ControlMode.POSITION]
    names = [n.strip() for n in joints.split(",")] if joints else position
    unknown = [n for n in names if n not in position]
    if unknown:
        raise ValueError(f"--joints {unknown}: expected some of {', '.join(position)}")
    if not 0.0 <= margin < 0.5:
        raise ValueError(f"--margin {margin}: expected 0 <= rad < 0.5")
    return names


def calibrate_config(
    config_path: Path, bus: DynamixelBus, names: Sequence[str], person: Person, margin: float
) -> tuple[list[JointCalibration], Path]:
    """Calibrate the joints ``names`` of ``bus`` (configured first, torque off) within the
    URDF's limits, with ``person`` moving them, and write the result beside the configuration
    (:func:`write_calibration`): the results and the file. The caller shuts the bus down,
    however this ends (after saying what went wrong)."""
    urdf = {j.name: (j.lower, j.upper) for j in parse_joints().values() if j.movable}
    bus.configure()  # scan and settings; torque stays off
    results = calibrate(bus, list(names), person, urdf, offset_max=HOMING_OFFSET_MAX, margin=margin)
    return results, write_calibration(config_path, results)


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
