"""Calibrating Feetech STS joints: the family's homing offsets, under the shared procedure.

The procedure of ``hubotd motors calibrate`` (the zero pose, the range of motion by hand, the
calibration file) is :mod:`.servo_calibration`'s; this module is what a Feetech bus
(:class:`~hubotd.drivers.feetech.FeetechBus`, configured, torque off) adds to it:

- **The offset from the actual position.** An STS servo reads Present_Position = actual -
  Homing_Offset, modulo a turn, so the actual position is the reading plus the offset it holds
  (:func:`~hubotd.protocol.feetech_table.actual_position`), and the new offset is computed from
  that (:func:`~hubotd.protocol.feetech_table.calibration_offset`), never added to the old one:
  calibrating twice gives the same offset, which always lies within -2047..2048 steps (the
  overflow of repeated calibrations LeRobot's users report cannot happen). Nothing is zeroed
  first, so each calibration writes each servo's EEPROM once.
- **The servo's own encoding.** The offset is written as the servo stores it (sign in bit 11,
  2048 more in bit 12: :class:`~hubotd.protocol.feetech_table.OffsetRegister`), with the
  EEPROM unlocked around the write and locked again, so that it survives a power cycle
  (:meth:`FeetechBus.set_homing_offset`).
- **Where the offset is kept.** In the servo's EEPROM, and in the calibration file beside the
  configuration (``homing_offset`` with the limits, as for Dynamixel): the driver's configure
  writes it only when the servo holds another (a replaced servo gets it back), never at every
  start.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from hubotd.drivers.feetech import FeetechBus
from hubotd.drivers.servo_calibration import DEFAULT_MARGIN, JointCalibration, calibrate_joints
from hubotd.drivers.servo_setup import Person
from hubotd.protocol.feetech_table import actual_position, calibration_offset


def calibrate(
    bus: FeetechBus,
    names: Sequence[str],
    person: Person,
    urdf: Mapping[str, tuple[float, float]],
    *,
    margin: float = DEFAULT_MARGIN,
) -> list[JointCalibration]:
    """The procedure on a configured (INACTIVE, torque off) Feetech bus; ``urdf`` gives each
    joint's (lower, upper) limits in the URDF."""

    def home(name: str, wanted: int) -> int:
        actual = actual_position(bus.raw_position(name), bus.homing_offset(name))
        offset = calibration_offset(actual, wanted)
        bus.set_homing_offset(name, offset)
        return offset

    return calibrate_joints(bus, names, person, urdf, home, margin=margin)
