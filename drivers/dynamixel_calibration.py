"""Calibrating Dynamixel joints: the family's homing offsets, under the shared procedure.

The procedure of ``hubotd motors calibrate`` (the zero pose, the range of motion by hand, the
calibration file) is :mod:`.servo_calibration`'s; this module is what a Dynamixel bus
(:class:`~hubotd.drivers.dynamixel.DynamixelBus`, configured, **torque off**) adds to it:

1. every servo's Homing_Offset is set to 0 first, so that the offset is computed from the
   servo's own position with no offset applied, never added to the one it had: calibrating
   twice gives the same offset, never a sum (the overflow);
2. at the zero pose each offset is ``wanted − actual`` pulses; a value beyond the servo's
   range is refused (the servo counted turns since power-on: reboot it). The daemon's configure
   writes the same offset at every start (the calibration file carries it), so a replaced
   servo gets it too.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from hubotd.drivers.dynamixel import DynamixelBus
from hubotd.drivers.servo_calibration import (
    DEFAULT_MARGIN,
    CalibrationError,
    JointCalibration,
    calibrate_joints,
)
from hubotd.drivers.servo_setup import Person


def homing_offset(actual: int, wanted: int, name: str, offset_max: int) -> int:
    """The Homing_Offset that makes a servo whose position reads ``actual`` (offset 0) read
    ``wanted``; refused beyond ±``offset_max`` (the XM430's range)."""
    offset = wanted - actual
    if abs(offset) > offset_max:
        raise CalibrationError(
            f"{name}: Present_Position {actual} needs a Homing_Offset of {offset}, outside the "
            f"XM430's ±{offset_max}: the servo counted turns since power-on; reboot it "
            "(a reboot brings its position within one turn) and calibrate again"
        )
    return offset


def calibrate(
    bus: DynamixelBus,
    names: Sequence[str],
    person: Person,
    urdf: Mapping[str, tuple[float, float]],
    *,
    offset_max: int,
    margin: float = DEFAULT_MARGIN,
) -> list[JointCalibration]:
    """The procedure on a configured (INACTIVE, torque off) Dynamixel bus.

    ``urdf`` gives each joint's (lower, upper) limits in the URDF, ``offset_max`` the largest
    Homing_Offset a servo takes (pulses, either sign)."""
    for n in names:  # from the servo's own position, never on top of an old offset
        bus.set_homing_offset(n, 0)

    def home(name: str, wanted: int) -> int:
        offset = homing_offset(bus.raw_position(name), wanted, name, offset_max)
        bus.set_homing_offset(name, offset)
        return offset

    return calibrate_joints(bus, names, person, urdf, home, margin=margin)
