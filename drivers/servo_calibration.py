"""Calibrating a robot's servo joints, whatever their family: homing offsets from a known pose,
the range of motion by hand, the calibration file.

Calibration is where robot stacks hurt most (LeRobot's most-filed problem: homing offsets that
overflow after repeated calibration, out-of-range errors, calibrations that never finish). This
is the part of ``hubotd motors calibrate`` that Dynamixel (:mod:`.dynamixel_calibration`) and
Feetech (:mod:`.feetech_calibration`) share, on a configured bus (hardware or a twin) with
torque off:

1. The person puts the joints in the known pose and confirms. Each servo's Homing_Offset
   becomes the one that makes it read the joint's zero there, computed by the family from the
   servo's own position (never added to the offset it had, so calibrating twice gives the same
   offset, never a sum: the overflow), written to the EEPROM and read back; the position is
   then read again to check.
2. For each joint in turn the person moves it by hand through its whole range (torque off) and
   confirms; the live min/max are shown. The limits are that range, ``margin`` inside each end.
   A range wider than the URDF's is refused (a link would hit something the URDF keeps it
   from), as is one that crosses the 4,096-step turn of position mode (goals there cannot be
   reached) or that barely moved (the person forgot the joint).
3. :func:`write_calibration_file` writes the results to the calibration file (the previous one
   kept as ``.bak``), atomically, merged with the joints it already had.

The configuration's part (where the file lies, the range a configuration accepts, loading it
back to verify) is :mod:`hubotd.config.motors`'s, and the person at the terminal the command
line's (``hubotd.cli.hubotd.calibration``): the configuration is a layer above the drivers, so
its values come in here as plain arguments.
"""

from __future__ import annotations

import math
import os
import shutil
import time
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from hubotd.drivers.base import ControlMode, JointConfig, JointState
from hubotd.drivers.errors import HubotError
from hubotd.drivers.servo_setup import Person
from hubotd.protocol.control_table import ControlTable

#: rad inside each end of the range moved by hand: a limit exactly at a hard stop would press
#: the link into it at every goal there (and a hand's sweep overshoots the soft stop a little).
DEFAULT_MARGIN = 0.05
#: rad a joint must be moved at least, or its sweep is refused (a forgotten joint).
MIN_SWEEP = 0.2
#: s between reads while a joint is swept by hand: 20 Hz follows a hand and shows it live.
SWEEP_PERIOD_S = 0.05
#: Position mode reaches goals 0 … 4,095 steps only (one turn), on both families' servos.
TURN_PULSES = 4096
#: pulses a calibration may read back off its target after the offset is written.
PULSE_TOLERANCE = 2


class CalibrationError(HubotError):
    """A calibration step cannot be done as asked; the message says what and what to do."""


@dataclass(frozen=True, slots=True)
class JointCalibration:
    name: str
    homing_offset: int  # written to the servo
    position_min: float
    position_max: float
    seen: tuple[float, float]  # the range moved by hand (rad, joint side)

    def file_entry(self) -> dict[str, float]:
        """The joint's keys in the calibration file."""
        return {
            "homing_offset": self.homing_offset,
            "position_min": self.position_min,
            "position_max": self.position_max,
        }


class CalibratedBus(Protocol):
    """What the procedure needs of a configured bus (torque off): its table, its joints, the
    joints' positions and one servo's raw position."""

    @property
    def table(self) -> ControlTable: ...

    def joint(self, name: str) -> JointConfig: ...

    def read(self) -> dict[str, JointState]: ...

    def raw_position(self, name: str) -> int: ...


def limits_from_sweep(
    cfg: JointConfig,
    seen: tuple[float, float],
    urdf: tuple[float, float],
    margin: float,
    pulse_rad: float,
    zero_pulses: int,
) -> tuple[float, float]:
    """The joint's limits from the range moved by hand, checked against the URDF and the turn.

    The margin never moves a limit past the joint's safe position: where the rest pose is at a
    hard stop (the elbow straight, the arm hanging), the limit stays at the rest pose, else the
    configuration would have a rest the joint may not reach (and is refused).
    """
    lo, hi = seen[0] + margin, seen[1] - margin
    name = cfg.name
    if cfg.mode is ControlMode.POSITION and seen[0] <= cfg.safe_position <= seen[1]:
        lo, hi = min(lo, cfg.safe_position), max(hi, cfg.safe_position)
    if seen[1] - seen[0] < MIN_SWEEP:
        raise CalibrationError(
            f"{name}: moved only {seen[1] - seen[0]:.3f} rad (from {seen[0]:.3f} to "
            f"{seen[1]:.3f}): move it through its whole range, at least {MIN_SWEEP} rad"
        )
    tolerance = 1e-6
    if lo < urdf[0] - tolerance or hi > urdf[1] + tolerance:
        raise CalibrationError(
            f"{name}: the range moved by hand, [{lo:.3f}, {hi:.3f}] rad with the margin, is "
            f"wider than the URDF's [{urdf[0]:.3f}, {urdf[1]:.3f}]: the model would let the "
            "link go where it cannot; check the homing pose, or the URDF"
        )
    if cfg.mode is ControlMode.POSITION:
        pulses = sorted(zero_pulses + cfg.to_motor(v) / pulse_rad for v in (lo, hi))
        if pulses[0] < 0 or pulses[1] > TURN_PULSES - 1:
            raise CalibrationError(
                f"{name}: its range reads {pulses[0]:.0f} … {pulses[1]:.0f} pulses, across the "
                f"0/{TURN_PULSES - 1} turn of Position Control Mode: goals there cannot be "
                "reached; check the homing pose"
            )
    return lo, hi


def calibrate_joints(
    bus: CalibratedBus,
    names: Sequence[str],
    person: Person,
    urdf: Mapping[str, tuple[float, float]],
    home: Callable[[str, int], int],
    *,
    margin: float = DEFAULT_MARGIN,
) -> list[JointCalibration]:
    """Steps 1 and 2 of the module docstring on a configured (INACTIVE, torque off) bus.

    ``urdf`` gives each joint's (lower, upper) limits in the URDF; ``home(name, wanted)`` is
    the family's: it writes the Homing_Offset that makes the joint's servo read ``wanted``
    (its Present_Position, raw) where it stands now, and returns it."""
    reg = bus.table["Present_Position"]
    pulse_rad, zero = reg.scale, reg.zero
    configs = {n: bus.joint(n) for n in names}
    person.say(
        f"Torque is off. Put {', '.join(names)} in the zero pose (arms hanging straight down, "
        "elbows straight, head level and straight ahead), then press Enter."
    )
    person.wait()
    offsets: dict[str, int] = {}
    for n, cfg in configs.items():
        wanted = zero + round(cfg.to_motor(0.0) / pulse_rad)
        offsets[n] = home(n, wanted)
        reads = bus.raw_position(n)
        if abs(reads - wanted) > PULSE_TOLERANCE:
            raise CalibrationError(
                f"{n}: with Homing_Offset {offsets[n]} it reads {reads}, expected {wanted}: "
                "did the joint move? calibrate again"
            )
    person.say("Homing offsets written: " + ", ".join(f"{n} {o}" for n, o in offsets.items()))
    results = []
    for n, cfg in configs.items():
        person.say(f"Move {n} by hand through its whole range, then press Enter.")
        lo, hi = math.inf, -math.inf
        while True:
            position = bus.read()[n].position
            lo, hi = min(lo, position), max(hi, position)
            person.show(f"{n}: min {lo:+.3f}  max {hi:+.3f} rad  (now {position:+.3f})")
            if person.done():
                break
            time.sleep(SWEEP_PERIOD_S)
        if n not in urdf:
            raise CalibrationError(f"{n}: the URDF has no joint {n!r} to check its range against")
        p_lo, p_hi = limits_from_sweep(cfg, (lo, hi), urdf[n], margin, pulse_rad, zero)
        results.append(JointCalibration(n, offsets[n], round(p_lo, 4), round(p_hi, 4), (lo, hi)))
        person.say(f"{n}: limits [{p_lo:.3f}, {p_hi:.3f}] rad (moved {lo:.3f} … {hi:.3f})")
    return results


def write_calibration_file(
    path: Path, results: Sequence[JointCalibration], *, config_name: str
) -> None:
    """Write ``results`` to the calibration file ``path``, merged with the joints it already
    has (the old file kept as ``.bak``); ``config_name`` is the configuration it lies over,
    named in the file's header."""
    kept: dict[str, dict[str, float]] = {}
    if path.exists():
        old = tomllib.loads(path.read_text(encoding="utf-8")).get("joints", {})
        kept = {n: v for n, v in old.items() if isinstance(v, dict)}
        shutil.copy2(path, path.with_name(path.name + ".bak"))
    for r in results:
        kept[r.name] = r.file_entry()
    lines = [
        f"# Written by hubotd motors calibrate, {time.strftime('%Y-%m-%d %H:%M:%S %z')}.",
        f"# Laid over {config_name}'s [joints.*] tables when it is loaded (docs/config.md).",
    ]
    for name in sorted(kept):
        lines += ["", f"[joints.{name}]"]
        lines += [f"{k} = {v!r}" for k, v in kept[name].items()]
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text("\n".join(lines) + "\n", encoding="utf-8")
    os.replace(tmp, path)  # a crash leaves the old file or the new one, never half of one
