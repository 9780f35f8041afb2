"""The motor tools of a configuration: ``hubotd motors setup`` and ``hubotd motors calibrate``.

The procedures are the drivers' (:func:`hubotd.drivers.servo_setup.setup_servos`, the walk of a
new robot's servos one at a time; :func:`hubotd.drivers.dynamixel_calibration.calibrate` and
:func:`hubotd.drivers.feetech_calibration.calibrate`, the homing offsets and the range of
motion), which need no configuration. This module gives them what only a configuration knows:
its serial motor bus (one of kind ``dynamixel`` or ``feetech``, or the one named), the family
of servos that kind means, the bus's driver or its port and rate, its joints and their ids, the
URDF's limits and the Homing_Offset range a configuration accepts; and it writes the
calibration file beside the configuration, verified by loading the configuration back. The
command lines (``hubotd.cli.hubotd.motor_setup``, ``hubotd.cli.hubotd.calibration``) parse the
arguments, ask the person at the terminal and print.
"""

from __future__ import annotations

import types
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, Final

from hubotd.config.buses import BUILDERS
from hubotd.config.loader import HOMING_OFFSET_MAX, calibration_path, load_config
from hubotd.config.schema import DynamixelBusSettings, FeetechBusSettings, HubotConfig
from hubotd.drivers import dynamixel_calibration, feetech_calibration
from hubotd.drivers.base import ControlMode
from hubotd.drivers.dynamixel import DynamixelBus
from hubotd.drivers.dynamixel_setup import DynamixelServoPort
from hubotd.drivers.errors import ConfigError, SetupError
from hubotd.drivers.feetech import FeetechBus
from hubotd.drivers.feetech_setup import FeetechServoPort
from hubotd.drivers.servo_calibration import (
    CalibrationError,
    JointCalibration,
    write_calibration_file,
)
from hubotd.drivers.servo_setup import BaudChange, IdChange, Person, ServoPort, setup_servos
from hubotd.planning.kinematics import parse_joints

#: The serial motor bus kinds the motor tools set up and calibrate, and each one's setup port.
SETUP_PORTS: Final[Mapping[str, type[ServoPort[Any]]]] = types.MappingProxyType(
    {"dynamixel": DynamixelServoPort, "feetech": FeetechServoPort}
)

# ----------------------------------------------------------------------------- the bus


def motor_bus_name(config: HubotConfig, bus: str | None) -> str:
    """The serial motor bus the tools work on: ``bus`` (``--bus``) when given, else the
    configuration's one bus of a kind in :data:`SETUP_PORTS`; SetupError in words when it names
    no such bus, or when there are none or several to choose from."""
    serial = [n for n, b in config.buses.items() if b.kind in SETUP_PORTS]
    kinds = " or ".join(SETUP_PORTS)
    if bus is not None:
        if bus not in config.buses:
            raise SetupError(
                f"{config.source}: --bus {bus}: no such bus; its serial motor buses are "
                f"{', '.join(serial) or 'none'}"
            )
        if bus not in serial:
            raise SetupError(
                f"{config.source}: --bus {bus} is a {config.buses[bus].kind} bus: expected a "
                f"serial motor bus ({kinds}): {', '.join(serial) or 'it has none'}"
            )
        return bus
    if not serial:
        raise SetupError(f"{config.source}: no serial motor bus ({kinds}) to work on")
    if len(serial) > 1:
        raise SetupError(
            f"{config.source}: {len(serial)} serial motor buses ({', '.join(serial)}): name the "
            "one to work on with --bus"
        )
    return serial[0]


# ----------------------------------------------------------------------------- motors setup


def setup_port(config: HubotConfig, bus: str, port: str | None) -> tuple[str, int]:
    """(port, rate) of the serial motor bus ``bus``, ``port`` instead of its own when given;
    SetupError when there is no port to reach it by."""
    settings = config.bus(bus)
    if not isinstance(settings, DynamixelBusSettings | FeetechBusSettings):
        raise SetupError(f"{config.source}: bus {bus} is a {settings.kind} bus, not a serial one")
    own = settings.config
    # An endpoints file's port is the twin's pty: as good as a serial port here.
    path = port or (None if settings.twin else own.port)
    if not path:
        raise SetupError(
            f"{config.source}: bus {bus} is the in-process twin, with no serial port: give "
            "--port (a hubotd twin's pty, or the robot's adapter)"
        )
    return str(path), int(own.baudrate)


def setup_motors(
    config: HubotConfig,
    port: str | None,
    person: Person,
    report: Callable[[IdChange | BaudChange], None] = lambda change: None,
    *,
    bus: str | None = None,
) -> list[str]:
    """Give each joint of the configuration's serial motor bus (``bus``, or its only one) its
    id and the bus's rate, one servo connected at a time
    (:func:`~hubotd.drivers.servo_setup.setup_servos` with the bus kind's port, on ``port`` or
    the bus's own); each change goes to ``report``. The lines it reports, one per joint."""
    name = motor_bus_name(config, bus)
    path, baud = setup_port(config, name, port)
    joints = [(j.name, j.config.device_id) for j in config.joints.values() if j.bus == name]
    opener = SETUP_PORTS[config.bus(name).kind]
    return setup_servos(opener, path, baud, joints, person, report=report)


# ----------------------------------------------------------------------------- motors calibrate


def motor_bus(config: HubotConfig, bus: str | None = None) -> DynamixelBus | FeetechBus:
    """The driver of the configuration's serial motor bus (``bus``, or its only one): hardware,
    or a twin through its endpoints. ConfigError for a bus on the in-process twin, which this
    process does not run."""
    name = motor_bus_name(config, bus)
    settings = config.bus(name)
    if settings.twin:
        raise ConfigError(
            f"{config.source}: bus {name!r} is on the in-process twin; point it at a separate "
            f"twin with endpoints_file (hubotd twin --config {config.source} --link pty "
            "--endpoints FILE), or at the robot's port"
        )
    driver = BUILDERS[settings.kind](config, name, None)
    if not isinstance(driver, DynamixelBus | FeetechBus):
        raise ConfigError(
            f"{config.source}: bus {name!r} ({settings.kind}) has no calibration procedure"
        )
    return driver


def dynamixel_bus(config: HubotConfig) -> DynamixelBus:
    """The configuration's one Dynamixel bus driver (hardware, or a twin through its
    endpoints)."""
    buses = [n for n, b in config.buses.items() if b.kind == "dynamixel"]
    if len(buses) != 1:
        raise ConfigError(f"{config.source}: expected one Dynamixel bus, found {len(buses)}")
    driver = motor_bus(config, buses[0])
    if not isinstance(driver, DynamixelBus):
        raise ConfigError(f"{config.source}: bus {buses[0]!r} is not a Dynamixel bus")
    return driver


def calibration_joints(
    bus: DynamixelBus | FeetechBus, joints: str | None, margin: float
) -> list[str]:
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


def calibrate_bus(
    bus: DynamixelBus | FeetechBus, names: Sequence[str], person: Person, margin: float
) -> list[JointCalibration]:
    """The calibration of the joints ``names`` of ``bus`` (configured, torque off) within the
    URDF's limits, with ``person`` moving them: the procedure of the bus's family."""
    urdf = {j.name: (j.lower, j.upper) for j in parse_joints().values() if j.movable}
    if isinstance(bus, FeetechBus):
        return feetech_calibration.calibrate(bus, list(names), person, urdf, margin=margin)
    return dynamixel_calibration.calibrate(
        bus, list(names), person, urdf, offset_max=HOMING_OFFSET_MAX, margin=margin
    )


def calibrate_config(
    config_path: Path,
    bus: DynamixelBus | FeetechBus,
    names: Sequence[str],
    person: Person,
    margin: float,
) -> tuple[list[JointCalibration], Path]:
    """Calibrate the joints ``names`` of ``bus`` (configured first, torque off) and write the
    result beside the configuration (:func:`write_calibration`): the results and the file. The
    caller shuts the bus down, however this ends (after saying what went wrong)."""
    if not bus.configure():  # scan and settings; torque stays off
        raise CalibrationError(f"bus {bus.name!r} did not configure: {bus.last_error}")
    results = calibrate_bus(bus, names, person, margin)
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
