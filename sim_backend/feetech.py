"""Emulated Feetech STS3215 servos (the SCS/STS serial protocol) and the bus they share.

Two layers, as for the Dynamixel twin (``sim_backend/dynamixel.py``):

- :class:`EmulatedStsServo` is one STS3215 at firmware level: its whole memory, built from the
  :class:`~hubotd.protocol.control_table.ControlTable` (:data:`~hubotd.protocol.feetech_table.
  STS3215`), and :meth:`EmulatedStsServo.handle`, which takes a typed request from
  :func:`hubotd.protocol.feetech.parse_request` and returns the status packets the servo sends.
  No I/O. What the shaft does is delegated to an injected
  :class:`~hubotd.sim_backend.physics.Actuator`; time is its :class:`~hubotd.sim_backend.physics.
  Clock` (a :class:`~hubotd.sim_backend.physics.ManualClock` in tests and lockstep runs).
- :class:`FeetechBusEmulator` puts servos on one :class:`~hubotd.sim_backend.serial_links.
  BytePort` (an in-memory end or a pty's device end): it cuts the incoming stream into
  instruction packets with the codec's :class:`~hubotd.protocol.feetech.PacketParser`, routes
  them by id, answers a Sync Read servo by servo in the order asked, waits each servo's return
  delay and can damage its replies on purpose (seeded).

Sources, cited where used: Feetech's Python SDK (``scservo_sdk``, package ``feetech-servo-sdk``
1.0.0, installed here); Feetech's Arduino library (github.com/ftservo/FTServo ``src/SCS.cpp``,
``src/SMS_STS.cpp``); Feetech's wiki (github.com/ftservo/ftservo-wiki): the "Magnetically
Encoded STS Servo - Memory Table" page (cited as *STS memory table*, with its section numbers)
and its "FT-SCS Protocol" page (*FT-SCS protocol*); LeRobot (``lerobot/motors/feetech/
feetech.py``, ``lerobot/motors/motors_bus.py``); ``/work/shared/reference/feetech.md``. Where
they leave a behaviour open, the choice made is written beside the code as "Emulator choice".

The facts this module rests on, in short:

- Addressing: a servo acts on its own id and on the broadcast id 0xFE; only a broadcast Ping is
  answered (FT-SCS protocol §1; LeRobot's broadcast ping collects every servo's reply). A Sync
  Read is answered by each servo asked, in the order of the ids (FT-SCS protocol §4.7;
  ``group_sync_read.py``). Response_Status_Level 0 leaves everything but Read and Ping
  unanswered (STS memory table, address 8; ``SCS.cpp`` ``Ack``).
- EEPROM lock (Lock, 55): a write to the EEPROM area is accepted and takes effect at once
  whatever the lock; the lock only decides whether it survives a power cycle: "with the lock
  flag at 1 a write is still accepted and takes effect immediately, but it does not survive
  power-off" (STS memory table §2.3 and §4.0, "Measured"); a user of Waveshare's ST servos
  (Feetech's) saw the same: a new id that "does seem to take until I unplug it". Lock is RAM
  and reads 1 at power on (STS memory table, initial value 1).
  :meth:`EmulatedStsServo.power_cycle` shows the difference. ``/work/shared/reference/
  feetech.md`` says "EEPROM writes are ignored unless the lock register is 0": true of what is
  kept, not of what the servo does until then.
- Torque_Enable (40): 0 off, 1 on, 2 damping, 128 "calibrate the current position to 2048"
  (STS memory table §2.3; ``SMS_STS.cpp`` ``CalibrationOfs``). A write of Goal_Position "sets
  40 Torque switch to 1 automatically" (STS memory table §4.1).
- Position_Offset / Homing_Offset (31): Present_Position = actual position - offset, modulo one
  turn (LeRobot ``_get_half_turn_homings``: "Present_Position = Actual_Position -
  Homing_Offset"; a user's measurement of the calibration on an HLS servo, same protocol
  family: offset written 910 = 2958 - 2048).
  The encoding has its sign in bit 11 and a bit 12 worth 2048 more: "0~2047 represents
  0~2047; 2048~4095 represents 0~-2047; 4096~6143 represents 2048~4095; 6144~8191 represents
  -2048~-4095" (STS memory table, address 31); the functions are the protocol's
  (:func:`~hubotd.protocol.feetech_table.encode_offset`, ``decode_offset``,
  ``calibration_offset``), which the table's register and the driver use too. The calibration
  "is computed by the firmware and written for you (EEPROM, so it persists)" (§4.2).
- Angle limits (9, 11) "only constrain goal position commands" (STS memory table §4.3); both 0
  selects multi-turn mode (not modelled, see the end).
- Error bits of the status byte and of Status (65): voltage 1, angle 2, overheat 4, current 8,
  load 32 (``protocol_packet_handler.py`` ERRBIT_*; STS memory table §3.2). A bit "is set as
  soon as the threshold is crossed", whether or not the matching Unloading_Condition (19) bit
  makes that protection unload the output (§4.6).
- Overload protection: "once the load exceeds [36 Overload torque] for [35 Protection time],
  the output torque drops to [34 Holding torque]; whether the output is also unloaded is
  decided by BIT5 (load overload) of [19]" (STS memory table §4.6). The table's factory
  Unloading_Condition 44 has that bit set, so by default an overload turns the torque off.
- Speed (46, 58) counts 0.732 rev/min, or 1/50 of it with Phase (18) bit 2 set; Phase bit 3
  makes a speed of 0 mean the highest speed instead of stop (STS memory table §3.1). The
  table's factory Phase 12 sets both, which is why its speed registers count steps/s.
- Return delay: Return_Delay_Time (7), 2 µs per unit, 250 (500 µs) from the factory (LeRobot
  ``configure_motors``; the table's register). The wiki's STS table lists address 7 as
  "Reserved" while its SMS table gives the 2 µs unit: the table of this project is followed.
- Instructions beyond the SDK's: Recovery 0x06 restores the EEPROM "to their factory default
  values, except for the servo ID"; Reset 0x0A "resets the servo's status, including the
  multi-turn position counter"; Calibrate 0x0B with no parameter makes the present position
  2048, with two bytes that value (FT-SCS protocol §4.8-4.10).
- A write of ID: "the servo answers on the new ID at once and no longer answers on the old one"
  (STS memory table §4.4); of Baud_Rate: "the servo switches to the new gear at once" (§4.5).

Not modelled: multi-turn mode (both angle limits 0), step mode (3) and PWM mode (2) beyond
"no position loop", Goal_Time (44), Phase bits other than 2 and 3 (reverse direction,
full-angle feedback), a torque limit's effect on the shaft (it only caps Present_Load),
damping (Torque_Enable 2 is torque off), Angular_Resolution, dead bands beyond the Moving flag,
Minimum_Startup_Force and the PID gains, the LED alarm, Reboot 0x08 and Backup 0x09 (the codec
does not define them, so its parser takes such packets for noise).
"""

from __future__ import annotations

import random
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, replace
from typing import Protocol, runtime_checkable

from hubotd.protocol import feetech as fe
from hubotd.protocol.control_table import Area, ControlTable, Register
from hubotd.protocol.errors import ProtocolError
from hubotd.protocol.feetech_table import (
    BAUD_RATES,
    LOCK_REGISTER,
    MIDDLE,
    STEPS_PER_TURN,
    STS3215,
    TORQUE_CALIBRATE_MIDDLE,
    TORQUE_OFF,
    TORQUE_ON,
    OperatingMode,
    baud_index,
    calibration_offset,
    decode_offset,
    encode_offset,
)
from hubotd.sim_backend.bus_server import SerialBusServer
from hubotd.sim_backend.physics import (
    Actuator,
    ActuatorCommand,
    Clock,
    DriveMode,
    FirstOrderActuator,
    MonotonicClock,
)
from hubotd.sim_backend.serial_links import BytePort

S = fe.StatusError

#: Torque_Enable 2: "damping output" (STS memory table §2.3). Emulator choice: modelled as torque
#: off, the simple actuator having no damping.
TORQUE_DAMPING = 2

#: Bytes the firmware keeps in the table's gaps (STS memory table §2.4), kept here by address
#: because the project's ControlTable has no register for them: the async write flag (64), set
#: by Reg Write and cleared by Action, and the goal position in force (67-68, sign in bit 15).
ASYNC_WRITE_FLAG_ADDRESS = 64
GOAL_IN_FORCE_ADDRESS = 67

#: Phase (18) bits (STS memory table §3.1): 2 = speed unit 1/50 of 0.732 rev/min (1 step/s),
#: 3 = a speed of 0 means the highest speed (else stop).
PHASE_FINE_SPEED = 0x04
PHASE_ZERO_SPEED_IS_MAX = 0x08
_COARSE_SPEED_STEPS = 50  # steps/s per unit without PHASE_FINE_SPEED: 0.732 rev/min

#: Unloading_Condition (19) has the bit layout of the status byte (STS memory table §3.3, §3.2).
#: Emulator choice: the angle bit never unloads: here it reports a goal beyond the limits, not a
#: failed sensor.
_UNLOADING_BITS = S.VOLTAGE | S.OVERHEAT | S.OVERCURRENT | S.OVERLOAD

#: Emulator choice: the current at which the drive is at 100 % (Present_Load 1000), used to turn
#: the actuator's current into a load: 2.7 A, the STS3215's stall current as copies of its data
#: sheet give it (not checked against Feetech's own sheet). Nothing in the SDK or LeRobot says.
FULL_DRIVE_CURRENT = 2.7
#: Present_Current counts 6.5 mA (the table's unit, STS memory table address 69).
_CURRENT_UNIT = 6.5e-3
#: Protection_Time (35) and Over_Current_Protection_Time (38) count 10 ms (STS memory table).
_PROTECTION_TIME_UNIT = 0.01
#: Torque percentages of Overload_Torque (36) and Protective_Torque (34) against the drive in
#: permille (Present_Load, Torque_Limit count 0.1 %).
_PERCENT = 10

#: The registers whose change alters what the shaft is told to do.
_COMMAND_REGISTERS = frozenset(
    (
        "Torque_Enable", "Acceleration", "Goal_Position", "Goal_Velocity", "Goal_Time",
        "Operating_Mode", "Homing_Offset", "Min_Position_Limit", "Max_Position_Limit", "Phase",
        "Torque_Limit",
    )
)  # fmt: skip


@runtime_checkable
class Stallable(Protocol):
    """An actuator whose shaft can be blocked (the simple model's and the motor bank's
    ``stalled``): the servo's :attr:`EmulatedStsServo.overload` fault blocks it."""

    stalled: bool


def _plain_codec(reg: Register) -> tuple[int, bool, int, int, int, int] | None:
    """(address, two bytes, the sign bit's value or 0, half the raw range of a two's complement
    register or 0, raw min, raw max) of a one- or two-byte register of the plain encodings:
    unsigned, two's complement, or sign-magnitude with the sign in its top bit (no bits above
    it to refuse); None for any other (the homing offset's own encoding, a sign bit below the
    top), which goes through :class:`Register` itself."""
    if type(reg) is not Register or reg.size not in (1, 2):
        return None
    if reg.sign_bit is not None and reg.sign_bit != 8 * reg.size - 1:
        return None
    sign = 1 << reg.sign_bit if reg.sign_bit is not None else 0
    half = 1 << (8 * reg.size - 1) if reg.signed else 0
    return reg.address, reg.size == 2, sign, half, reg.raw_min, reg.raw_max


def _clip(reg: Register, value: int) -> int:
    return reg.raw_min if value < reg.raw_min else reg.raw_max if value > reg.raw_max else value


class EmulatedStsServo:
    """One Feetech STS3215 at firmware level, over an injected actuator.

    :meth:`handle` returns the status packets (bytes) the servo sends for a typed request; it
    never does I/O. The bus calls :meth:`poll` regularly so that the protections act on time.

    Knobs: :attr:`silent` (receives and acts, never transmits), :attr:`overload` (the horn is
    blocked: see the property), :attr:`voltage` (the supply, V) and :attr:`temperature` (what
    the sensor reads, °C; None: the actuator's temperature). :meth:`power_cycle` switches the
    servo off and on: RAM back to its power-on values, EEPROM back to what was saved.

    ``baudrate`` (bit/s, one of :data:`~hubotd.protocol.feetech_table.BAUD_RATES`) is the
    Baud_Rate the servo starts with. Emulator choice: Recovery sets it back to this rate rather
    than the factory 1 Mbit/s, for the reason the Dynamixel emulator gives (a reset that took a
    twin's servo off its bus would only make it unreachable); with the default they agree.
    """

    def __init__(
        self,
        servo_id: int = 1,
        table: ControlTable = STS3215,
        actuator: Actuator | None = None,
        clock: Clock | None = None,
        *,
        voltage: float = 7.4,
        temperature: float | None = None,
        baudrate: int = 1_000_000,
    ) -> None:
        if not 0 <= servo_id <= fe.MAX_ID:
            raise ValueError(f"Feetech id {servo_id} out of range 0..{fe.MAX_ID}")
        if clock is None:
            clock = getattr(actuator, "clock", None) or MonotonicClock()
        self.table = table
        self.clock: Clock = clock
        self.actuator: Actuator = actuator if actuator is not None else FirstOrderActuator(clock)
        self.silent = False
        #: The supply voltage the servo measures (Present_Voltage, the voltage error).
        self.voltage = voltage
        #: What the temperature sensor reads; None: the actuator's temperature.
        self.temperature = temperature
        self._lock = threading.RLock()
        self._reg = {r.name: r for r in table.registers}
        self._a_id = table["ID"].address
        self._a_baud = table["Baud_Rate"].address
        self._a_torque = table["Torque_Enable"].address
        self._a_lock = table[LOCK_REGISTER].address
        factory = table.initial_memory()
        factory[self._a_id] = servo_id
        factory[self._a_baud] = baud_index(baudrate)
        #: What Recovery restores (EEPROM) and a power-on loads (RAM).
        self._factory = bytes(factory)
        self._size = len(factory)
        # Byte address -> register, for writes; the EEPROM bytes, for the lock.
        self._owner: dict[int, Register] = {}
        for r in table.registers:
            for a in range(r.address, r.address + r.size):
                self._owner[a] = r
        self._eeprom = frozenset(a for a, r in self._owner.items() if r.area is Area.EEPROM)
        #: The plain registers' codecs, by name (see :func:`_plain_codec`): the servo reads and
        #: stores them some 30 times a cycle, so these go without the general Register path.
        self._plain = {r.name: c for r in table.registers if (c := _plain_codec(r)) is not None}
        #: The memory as the servo uses it; _saved: the EEPROM as it would be at the next power on.
        self._mem = bytearray(factory)
        self._saved = bytearray(factory)
        self._registered: tuple[int, bytes] | None = None  # Reg Write buffer
        self._overload = False
        self._hold = 0.0  # where a blocked shaft is held (an actuator that cannot stall)
        self._angle_error = False
        self._since: dict[int, float] = {}  # condition bit -> when it began (protection timers)
        self._latched = 0  # bits of protections that unloaded the output
        self._protective = False  # overload protection holding the output at Protective_Torque
        self._power_on()

    def __repr__(self) -> str:
        return f"<EmulatedStsServo id={self.id} {self.table.model}>"

    # ------------------------------------------------------------------ registers

    def _get(self, name: str) -> int:
        plain = self._plain.get(name)
        if plain is None:
            r = self._reg[name]
            return r.decode(self._mem[r.address : r.address + r.size])
        address, two, sign, half, _, _ = plain
        mem = self._mem
        raw = mem[address] | mem[address + 1] << 8 if two else mem[address]
        if sign:  # sign-magnitude
            return -(raw & (sign - 1)) if raw & sign else raw
        if half:  # two's complement
            return raw - 2 * half if raw >= half else raw
        return raw

    def _put(self, name: str, value: int) -> None:
        """Store a value the servo makes, saturated to the register's range."""
        plain = self._plain.get(name)
        if plain is None:
            r = self._reg[name]
            self._mem[r.address : r.address + r.size] = r.encode(_clip(r, value))
            return
        address, two, sign, _, low, high = plain
        value = low if value < low else high if value > high else value
        # Sign-magnitude: the sign bit and |value|; otherwise the bytes of two's complement.
        raw = (sign | -value if value < 0 else value) if sign else value & (0xFFFF if two else 0xFF)
        self._mem[address] = raw & 0xFF
        if two:
            self._mem[address + 1] = raw >> 8

    def _raw16(self, address: int) -> int:
        return self._mem[address] | self._mem[address + 1] << 8

    def _offset(self) -> int:
        # Emulator choice: bits above 12, which the encoding never sets, are ignored (values
        # are stored as written, unchecked, so a client may have put them there).
        return decode_offset(self._raw16(self._reg["Homing_Offset"].address) & 0x1FFF)

    @property
    def id(self) -> int:
        return self._mem[self._a_id]

    @property
    def baudrate(self) -> int:
        """The rate in bit/s the servo listens and answers at (0: an index no rate has)."""
        return BAUD_RATES.get(self._mem[self._a_baud], 0)

    @property
    def return_delay(self) -> float:
        """Return_Delay_Time (7) in seconds (2 µs per unit)."""
        with self._lock:
            r = self._reg["Return_Delay_Time"]
            return r.to_si(self._get("Return_Delay_Time"))

    @property
    def torque_enabled(self) -> bool:
        with self._lock:
            return self._torque_on()

    @property
    def locked(self) -> bool:
        """Whether EEPROM writes are kept only until the next power cycle (Lock != 0)."""
        with self._lock:
            return self._mem[self._a_lock] != 0

    @property
    def position_offset(self) -> int:
        """Homing_Offset (31) in steps, decoded with the servo's full encoding."""
        with self._lock:
            return self._offset()

    @property
    def status(self) -> int:
        """The error bits the next status packet carries (:class:`~hubotd.protocol.feetech.
        StatusError`), present values refreshed first."""
        with self._lock:
            self._refresh()
            return self._mem[self._reg["Status"].address]

    @property
    def memory(self) -> bytes:
        """A copy of the memory as it stands (present values not refreshed)."""
        with self._lock:
            return bytes(self._mem)

    @property
    def saved_eeprom(self) -> bytes:
        """The memory a power cycle would start from, EEPROM bytes as saved (a test back door)."""
        with self._lock:
            return bytes(self._saved)

    def peek(self, name: str) -> int:
        """A register's raw value, present values refreshed first (a test/twin back door)."""
        with self._lock:
            self._refresh()
            if name == "Homing_Offset":
                return self._offset()
            return self._get(name)

    def poke(self, name: str, value: int) -> None:
        """Set a register's raw value with no side effect but a new command (a back door)."""
        with self._lock:
            r = self._reg[name]
            self._mem[r.address : r.address + r.size] = r.encode(value)
            self._push_command()

    # ------------------------------------------------------------------ the shaft

    def _torque_on(self) -> bool:
        # Emulator choice: values the firmware leaves undefined (3..127, 129..255) drive as 1.
        return self._mem[self._a_torque] not in (TORQUE_OFF, TORQUE_DAMPING)

    def _actual(self, theta: float) -> int:
        """The encoder's reading (steps, not wrapped) of shaft angle ``theta``.

        Emulator choice: the actuator's 0 rad reads 2048, the middle, as in the Dynamixel
        emulator; positive angles count up (Phase bit 0, reverse drive, is not modelled).
        """
        return round(theta / self._reg["Present_Position"].scale) + MIDDLE

    def _present(self, theta: float) -> int:
        """Present_Position of shaft angle ``theta``: actual - offset, within one turn."""
        return (self._actual(theta) - self._offset()) % STEPS_PER_TURN

    def _limits(self) -> tuple[int, int] | None:
        lo, hi = self._get("Min_Position_Limit"), self._get("Max_Position_Limit")
        return None if lo == hi == 0 else (lo, hi)  # both 0: multi-turn mode, no limits

    def _goal(self) -> int:
        """The goal in force: Goal_Position clamped to the angle limits (position mode)."""
        goal = self._get("Goal_Position")
        limits = self._limits()
        if limits is not None:
            goal = max(limits[0], min(limits[1], goal))
        return goal

    def _speed_unit(self) -> int:
        """Steps/s per unit of Goal_Velocity and Present_Velocity (Phase bit 2)."""
        return 1 if self._get("Phase") & PHASE_FINE_SPEED else _COARSE_SPEED_STEPS

    def _command(self) -> ActuatorCommand:
        if not self._torque_on():
            return ActuatorCommand(enabled=False)
        theta = self.actuator.state().position
        if self._overload and not isinstance(self.actuator, Stallable):
            return ActuatorCommand(True, DriveMode.POSITION, position=self._hold)
        step = self._reg["Present_Position"].scale
        acceleration = self._get("Acceleration") * self._reg["Acceleration"].scale  # 0: max
        speed = abs(self._get("Goal_Velocity")) * self._speed_unit() * step
        mode = self._get("Operating_Mode")
        if mode == OperatingMode.POSITION:
            if speed == 0 and not self._get("Phase") & PHASE_ZERO_SPEED_IS_MAX:
                return ActuatorCommand(True, DriveMode.POSITION, position=theta)  # 0 = stop
            # A single-turn servo goes to its goal within the turn it reads, never across 0/4095.
            target = theta + (self._goal() - self._present(theta)) * step
            return ActuatorCommand(
                True, DriveMode.POSITION, position=target, max_velocity=speed,
                max_acceleration=acceleration,
            )  # fmt: skip
        if mode == OperatingMode.VELOCITY:
            velocity = self._get("Goal_Velocity") * self._speed_unit() * step
            return ActuatorCommand(
                True, DriveMode.VELOCITY, velocity=velocity, max_acceleration=acceleration
            )
        # PWM and step modes: no position or velocity loop in the simple model.
        return ActuatorCommand(True, DriveMode.CURRENT)

    def _push_command(self) -> None:
        self.actuator.command(self._command())
        goal = self._goal()
        self._mem[GOAL_IN_FORCE_ADDRESS : GOAL_IN_FORCE_ADDRESS + 2] = fe.u16(
            fe.to_sign_magnitude(goal, 15)
        )
        limits = self._limits()
        # Emulator choice: the angle bit (0x02) reports a goal written beyond the angle limits,
        # as Dynamixel Protocol 1.0's "Angle Limit Error" does in the same bit (Feetech's status
        # byte copies that layout: voltage 0x01, overheat 0x04, overload 0x20). Feetech's own
        # sources name the bit for the magnetic encoder instead (the SDK's "Angle sen error",
        # the wiki's §3.2) and do not say that a real servo sets it for a goal: a driver should
        # not rely on it. It stands while the goal lies beyond the limits and clears with the
        # next goal (or limits) that puts it within.
        raw_goal = self._get("Goal_Position")
        self._angle_error = limits is not None and not limits[0] <= raw_goal <= limits[1]

    def _hold_present(self) -> None:
        """Goal_Position := the present position, so that torque on keeps the shaft still."""
        self._put("Goal_Position", self._present(self.actuator.state().position))

    # ------------------------------------------------------------------ present values, errors

    def _refresh(self) -> None:
        """Present values from the actuator, the error bits and the protections they trigger."""
        st = self.actuator.state()
        now = self.clock.now()
        on = self._torque_on()
        present = self._present(st.position)
        step = self._reg["Present_Position"].scale
        speed = round(st.velocity / step / self._speed_unit())
        current = round(st.current / _CURRENT_UNIT)
        # The drive the servo puts out, in permille: saturated by the torque limit; a blocked
        # horn (the overload fault) saturates it whatever the current.
        demand = 0
        if on:
            demand = 1000 if self._overload else round(1000 * abs(st.current) / FULL_DRIVE_CURRENT)
        drive = min(demand, self._get("Torque_Limit"))
        overloaded = on and drive > self._get("Overload_Torque") * _PERCENT
        if self._protective and not overloaded:
            self._protective = False  # the stall cleared (or the torque went off)
        load = min(drive, self._get("Protective_Torque") * _PERCENT) if self._protective else drive
        sign = -1 if (st.current or st.velocity) < 0 else 1
        volts = round(self.voltage * 10)
        temperature = round(st.temperature if self.temperature is None else self.temperature)
        # Emulator choice: Moving is 1 while the shaft turns or, torque on in position mode,
        # while it is farther from its goal than the dead band (26/27); the wiki: "1 while the
        # servo is moving, 0 when the target is reached and the servo stops".
        moving = speed != 0
        if on and self._get("Operating_Mode") == OperatingMode.POSITION:
            error = self._goal() - present
            band = self._get("CW_Dead_Zone") if error < 0 else self._get("CCW_Dead_Zone")
            moving = moving or abs(error) > band
        self._put("Present_Position", present)
        self._put("Present_Velocity", speed)
        self._put("Present_Load", sign * load)
        self._put("Present_Voltage", volts)
        self._put("Present_Temperature", temperature)
        self._put("Moving", int(moving))
        self._put("Present_Current", current)
        # Conditions, bit by bit (STS memory table §4.6: set as soon as crossed).
        bits = 0
        if not self._get("Min_Voltage_Limit") <= volts <= self._get("Max_Voltage_Limit"):
            bits |= S.VOLTAGE
        if temperature > self._get("Max_Temperature_Limit"):
            bits |= S.OVERHEAT
        if on and abs(current) > self._get("Protection_Current"):
            bits |= S.OVERCURRENT
        if overloaded:
            bits |= S.OVERLOAD
        if self._angle_error:
            bits |= S.ANGLE
        self._protect(bits, now)
        self._mem[self._reg["Status"].address] = self._status_bits(bits)

    def _protect(self, bits: int, now: float) -> None:
        """Start, run and fire the protections of the conditions in ``bits``.

        Overload and over-current act once their condition has lasted Protection_Time (35) and
        Over_Current_Protection_Time (38) (STS memory table §2.2, §4.6). Emulator choice: the
        voltage and overheat protections act at once (the table gives them no time).
        Overload first holds the output at Protective_Torque (34); a protection whose bit is
        set in Unloading_Condition (19) turns the torque off. Emulator choice: the bit of a
        protection that turned the torque off is latched, in every status packet until a Reset
        (0x0A) or a power cycle, though the wiki has the bits follow their conditions: with the
        output unloaded the condition is gone, yet users of LeRobot's Feetech bus report
        "[RxPacketError] Overload error!" on every later read and write, a torque-off write
        included, until they power-cycle the servo (github.com/open-edge-platform/
        physical-ai-studio issue 955, github.com/humancomputerlab/lelamp_runtime issue 9).
        Reset clearing it follows the wiki's "resets the servo's status".
        """
        times = {
            S.OVERLOAD: self._get("Protection_Time") * _PROTECTION_TIME_UNIT,
            S.OVERCURRENT: self._get("Over_Current_Protection_Time") * _PROTECTION_TIME_UNIT,
        }
        fired = 0
        for bit in (S.VOLTAGE, S.OVERHEAT, S.OVERCURRENT, S.OVERLOAD):
            if not bits & bit:
                self._since.pop(bit, None)
                continue
            since = self._since.setdefault(bit, now)
            if now - since >= times.get(bit, 0.0):
                fired |= bit
        if fired & S.OVERLOAD:
            self._protective = True
        unload = fired & self._get("Unloading_Condition") & _UNLOADING_BITS
        if unload and self._torque_on():
            self._latched |= unload
            self._mem[self._a_torque] = TORQUE_OFF
            self._protective = False
            self._since.clear()
            self._push_command()

    def _status_bits(self, bits: int) -> int:
        return (bits | self._latched) & fe.MAX_ERROR_BYTE

    def poll(self) -> None:
        """Refresh present values and run the protections (the bus calls this regularly)."""
        with self._lock:
            self._refresh()

    # ------------------------------------------------------------------ faults

    @property
    def overload(self) -> bool:
        """The horn is blocked (a stall against an obstacle): the overload fault.

        While set and the torque on, the drive saturates (Present_Load at the torque limit,
        above Overload_Torque), the OVERLOAD bit is set at once, and after Protection_Time the
        protection acts as the firmware's does (see :meth:`_protect`): with the factory
        Unloading_Condition the torque goes off and the bit stays latched. The shaft stops: an
        actuator with a ``stalled`` flag (:class:`Stallable`) is stalled, another is held
        where it is.
        """
        return self._overload

    @overload.setter
    def overload(self, blocked: bool) -> None:
        with self._lock:
            self._overload = blocked
            if isinstance(self.actuator, Stallable):
                self.actuator.stalled = blocked
            self._hold = self.actuator.state().position
            self._push_command()
            self._refresh()  # the condition, and its protection timer, start now

    # ------------------------------------------------------------------ writes

    def _write(self, address: int, data: bytes) -> None:
        """A write as the firmware does it: byte by byte into writable registers.

        The protocol has no error bit for a refused write. Emulator choice: bytes of read-only
        registers, of gaps and past the table are ignored, the rest is written (a write of part
        of a two-byte register included); values are stored as written, unchecked.
        EEPROM bytes are saved for the next power-on only while Lock is 0 (Lock as it was when
        the packet arrived).
        """
        keep = self._mem[self._a_lock] == 0
        old = bytes(self._mem)
        names: set[str] = set()
        for i, byte in enumerate(data):
            a = address + i
            reg = self._owner.get(a)
            if reg is None or not reg.writable:
                continue
            self._mem[a] = byte
            if keep and a in self._eeprom:
                self._saved[a] = byte
            names.add(reg.name)
        if names:
            self._after_write(old, names)

    def _after_write(self, old: bytes, names: set[str]) -> None:
        torque = self._mem[self._a_torque]
        if "Goal_Position" in names and "Torque_Enable" not in names and torque == TORQUE_OFF:
            # "Writing 42 Goal position directly sets 40 Torque switch to 1" (§4.1).
            self._mem[self._a_torque] = torque = TORQUE_ON
        was_on = old[self._a_torque] not in (TORQUE_OFF, TORQUE_DAMPING)
        if torque == TORQUE_CALIBRATE_MIDDLE:
            # Emulator choice: 128 is a command, not a state: Torque_Enable keeps the value it
            # had, and a shaft with torque on holds still through the calibration.
            self._mem[self._a_torque] = old[self._a_torque]
            self._calibrate(MIDDLE)
            return
        if self._torque_on() and not was_on:
            self._reset_protection_timers()
            if "Goal_Position" not in names:
                # Emulator choice: torque on holds the present position instead of going to
                # whatever Goal_Position holds: LeRobot switches torque on without writing a
                # goal first, and arms do not jump when it does.
                self._hold_present()
        if names & _COMMAND_REGISTERS:
            self._push_command()

    def _reset_protection_timers(self) -> None:
        self._since.clear()
        self._protective = False

    def _calibrate(self, target: int) -> None:
        """Make the present position read ``target``: a new offset, computed from the raw
        reading, written to EEPROM and saved whatever the lock (the wiki: "written for you
        (EEPROM, so it persists)")."""
        theta = self.actuator.state().position
        offset = encode_offset(calibration_offset(self._actual(theta), target))
        address = self._reg["Homing_Offset"].address
        self._mem[address : address + 2] = self._saved[address : address + 2] = fe.u16(offset)
        if self._torque_on():
            self._hold_present()  # now ``target``: the shaft does not move
        self._push_command()

    # ------------------------------------------------------------------ power, resets

    def _power_on(self) -> None:
        """RAM from its power-on values, EEPROM as saved; Torque_Limit := Max_Torque_Limit
        ("written to address 48 at power-on", STS memory table address 16)."""
        for a in range(self._size):
            self._mem[a] = self._saved[a] if a in self._eeprom else self._factory[a]
        self._put("Torque_Limit", self._get("Max_Torque_Limit"))
        self._registered = None
        self._latched = 0
        self._reset_protection_timers()
        # Emulator choice: the goal reads the present position at power on (the table's
        # initial value is the middle, where a new emulated shaft rests).
        self._hold_present()
        self._push_command()
        self._refresh()

    def power_cycle(self) -> None:
        """Switch the servo off and on: torque off, RAM at its power-on values (Lock 1), EEPROM
        as last saved (writes made while locked are gone), latched errors cleared."""
        with self._lock:
            self._power_on()

    def _recovery(self) -> None:
        """Recovery (0x06): the EEPROM back to its factory values, except the id (FT-SCS
        protocol §4.10). Emulator choice: saved whatever the lock (the firmware rewrites its own
        EEPROM), and the baud rate back to the one the servo was built with (class docstring)."""
        own = self._mem[self._a_id]
        for a in self._eeprom:
            self._mem[a] = self._saved[a] = self._factory[a]
        self._mem[self._a_id] = self._saved[self._a_id] = own
        self._push_command()

    # ------------------------------------------------------------------ instructions

    def _status(self, servo_id: int, params: bytes = b"", *, fresh: bool = False) -> list[bytes]:
        """The status packet, error bits as they stand after the instruction (``fresh``: the
        present values were just refreshed, by the read whose data it carries)."""
        if servo_id > fe.MAX_ID:
            return []  # an id written beyond the range: no packet can carry it
        if not fresh:
            self._refresh()
        error = self._mem[self._reg["Status"].address]
        return [fe.encode_status(servo_id, error, params)]

    def _read(self, address: int, length: int) -> bytes:
        """The bytes of a read. Emulator choice: every read is answered with the bytes asked,
        gaps and addresses past the table reading 0 (no error bit exists for them)."""
        self._refresh()
        data = bytes(self._mem[address : address + length])
        return data + bytes(length - len(data))

    def handle_packet(self, packet: fe.InstructionPacket) -> list[bytes]:
        """Parse an instruction packet and handle it (one servo without a bus).

        Emulator choice: a packet that does not parse (an undefined instruction, malformed
        parameters) is ignored and not answered: the status byte has no instruction or length
        error bit, unlike Dynamixel Protocol 1.0's.
        """
        try:
            request = fe.parse_request(packet)
        except ProtocolError:
            return []
        return self.handle(request)

    def handle(self, request: fe.AnyRequest) -> list[bytes]:
        """The status packets this servo sends for ``request`` (possibly none).

        Requests for other ids are ignored. A Sync Read is answered with one status packet of
        this servo's data when its id is listed; the bus orders the servos' answers.
        """
        with self._lock:
            replies = self._handle(request)
            return [] if self.silent else replies

    def _handle(self, req: fe.AnyRequest) -> list[bytes]:
        own = self.id
        if isinstance(req, fe.SyncRead):
            if own not in req.ids:
                return []
            # Emulator choice: answered whatever Response_Status_Level: it is a read.
            return self._status(own, self._read(req.address, req.length), fresh=True)
        if isinstance(req, fe.SyncWrite):
            for servo_id, chunk in req.data:
                if servo_id == own:
                    self._write(req.address, chunk)
            return []
        broadcast = req.id == fe.BROADCAST_ID
        if req.id != own and not broadcast:
            return []
        # Emulator choice: the level in force is the one when the packet arrives, so a write
        # that lowers it is still answered.
        level = self._get("Response_Status_Level")
        if isinstance(req, fe.Ping):
            return self._status(own)  # a broadcast Ping too: every servo answers
        if isinstance(req, fe.Read):
            return self._status(own, self._read(req.address, req.length), fresh=True)
        if isinstance(req, fe.Write):
            self._write(req.address, req.data)
        elif isinstance(req, fe.RegWrite):
            # Emulator choice: one buffer: a second Reg Write before Action replaces the first.
            self._registered = (req.address, req.data)
            self._mem[ASYNC_WRITE_FLAG_ADDRESS] = 1
        elif isinstance(req, fe.Action):
            # Emulator choice: an Action with nothing registered does nothing (and is answered).
            registered, self._registered = self._registered, None
            self._mem[ASYNC_WRITE_FLAG_ADDRESS] = 0
            if registered is not None:
                self._write(*registered)
        elif isinstance(req, fe.Recovery):
            self._recovery()
        elif isinstance(req, fe.Reset):
            # Single-turn here, so there is no turn count to clear; the latched errors go.
            self._latched = 0
            self._reset_protection_timers()
        else:  # Calibrate
            # Emulator choice: supported whatever the firmware version registers say (the wiki:
            # STS firmware 3.10 and later), and a position beyond one turn taken modulo 4096.
            target = MIDDLE if req.position is None else req.position % STEPS_PER_TURN
            self._calibrate(target)
        if broadcast or level == 0:
            return []
        # Emulator choice: a write that changes the id is answered from the id it was sent to
        # (the wiki: the servo "answers on the new ID at once" for what follows; the SDK drops
        # a reply from another id, and LeRobot's setup_motor relies on the write being
        # confirmed).
        return self._status(own)


# --------------------------------------------------------------------------- the bus


@dataclass(slots=True)
class FeetechBusStats:
    """What the bus emulator saw and did. A snapshot; see :attr:`FeetechBusEmulator.stats`."""

    packets: int = 0  # complete instruction packets with a valid checksum
    bad_checksum: int = 0
    bad_length: int = 0
    truncated: int = 0
    garbage_bytes: int = 0  # bytes skipped while looking for a header (undefined codes included)
    instructions: int = 0  # packets routed to the servos (heard or not)
    invalid_requests: int = 0  # packets whose parameters do not parse
    unheard: int = 0  # packets at a line rate no servo listens at
    rx_dropped: int = 0  # instruction packets lost on purpose (rx_drop_rate)
    replies: int = 0  # status packets the servos produced
    replies_sent: int = 0
    replies_dropped: int = 0
    replies_corrupted: int = 0
    garbage_insertions: int = 0
    garbage_inserted_bytes: int = 0
    write_errors: int = 0
    polls: int = 0


class FeetechBusEmulator(SerialBusServer[EmulatedStsServo]):
    """A half-duplex Feetech bus of emulated servos on one byte port at one baud rate.

    The thread (:meth:`start`) reads the port with a short timeout, feeds a
    :class:`~hubotd.protocol.feetech.PacketParser` in the INSTRUCTION direction, and for each
    packet routes the request (by id; a broadcast Ping: every servo in id order; a Sync Read:
    servo by servo in the order of the ids asked), waits each replying servo's return delay
    and writes its replies. Every ``poll_interval`` seconds it polls the servos, so their
    protections act on time. :meth:`start_inline` serves an in-memory port without a thread
    (the master's write runs the bus; return delays are not slept); :meth:`process` does the
    same work on bytes given, with no port at all.

    Baud rate: only the servos whose Baud_Rate matches the line rate hear a packet. The line
    rate is the port's own where it has one (a pty's ``line_baudrate``, the rate its client
    set, read as each chunk arrives), else :attr:`baudrate`. A servo that is told a new rate
    answers that write at the old one and listens at the new one from the next packet on.

    Faults, drawn from an RNG seeded with ``fault_rng_seed``: ``corrupt_rate`` (per reply, one
    byte of error, parameters or checksum XOR-ed with a non-zero value, so the checksum fails at
    the master; the error byte keeps bit 7 clear, so the master still takes the header),
    ``drop_rate`` (per reply, not sent), ``garbage_rate`` (per reply, 1-8 random bytes, never
    0xFF, sent before it) and ``rx_drop_rate`` (per instruction packet, lost before any servo
    sees it). The rates can be changed while running.
    """

    _stats: FeetechBusStats

    def __init__(
        self,
        port: BytePort,
        servos: Iterable[EmulatedStsServo],
        *,
        baudrate: int = 1_000_000,
        fault_rng_seed: int = 0,
        corrupt_rate: float = 0.0,
        drop_rate: float = 0.0,
        garbage_rate: float = 0.0,
        rx_drop_rate: float = 0.0,
        poll_interval: float = 0.002,
        honour_return_delay: bool = True,
        sleep: Callable[[float], None] = time.sleep,
        name: str = "feetech-bus-emulator",
    ) -> None:
        if baudrate not in BAUD_RATES.values():
            raise ValueError(f"baudrate {baudrate!r} is not an STS rate")
        super().__init__(
            port, servos, poll_interval=poll_interval, honour_return_delay=honour_return_delay,
            sleep=sleep, name=name,
        )  # fmt: skip
        #: The line rate where the port has none of its own.
        self.baudrate = baudrate
        self.corrupt_rate = corrupt_rate
        self.drop_rate = drop_rate
        self.garbage_rate = garbage_rate
        self.rx_drop_rate = rx_drop_rate
        self._rng = random.Random(fault_rng_seed)
        self._parser = fe.PacketParser(fe.PacketKind.INSTRUCTION)
        self._stats = FeetechBusStats()
        #: The exception that ended the thread (the port closed under it), if any.
        self.error: BaseException | None = None
        #: Called with every valid request before the servos handle it (a lockstep clock).
        self.on_request: Callable[[fe.AnyRequest], None] | None = None

    @property
    def stats(self) -> FeetechBusStats:
        """A snapshot of the counters, the parser's folded in."""
        with self._lock:
            p = self._parser.stats
            return replace(
                self._stats,
                packets=p.packets,
                bad_checksum=p.bad_checksum,
                bad_length=p.bad_length,
                truncated=p.truncated,
                garbage_bytes=p.garbage_bytes,
            )

    def poll(self) -> None:
        """Poll every servo (present values, protections) now."""
        with self._lock:
            self._stats.polls += 1
            for s in self.servos:
                s.poll()

    # ------------------------------------------------------------------ dispatch

    def _process(self, data: bytes, baud: int | None = None) -> list[tuple[float, bytes]]:
        with self._lock:
            out: list[tuple[float, bytes]] = []
            for packet in self._parser.feed(data):
                assert isinstance(packet, fe.InstructionPacket)  # the parser's direction
                out += self._dispatch(packet, self.baudrate if baud is None else baud)
            return out

    def _chance(self, rate: float) -> bool:
        # Draw only when the knob is on, so enabling one fault does not shift another's draws.
        return rate > 0 and self._rng.random() < rate

    def reseed(self, seed: int) -> None:
        """Restart the output faults' random stream (a realism profile's seed: the same run)."""
        self._rng = random.Random(seed)

    def _dispatch(self, packet: fe.InstructionPacket, baud: int) -> list[tuple[float, bytes]]:
        stats = self._stats
        stats.instructions += 1
        hearing = [s for s in self.servos if s.baudrate == baud]
        if not hearing:
            stats.unheard += 1  # noise to every servo
            return []
        if self._chance(self.rx_drop_rate):
            stats.rx_dropped += 1
            return []
        try:
            request = fe.parse_request(packet)
        except ProtocolError:  # see EmulatedStsServo.handle_packet: not answered
            stats.invalid_requests += 1
            return []
        if self.on_request is not None:
            self.on_request(request)
        return self._damage(self._route(request, hearing))

    @staticmethod
    def _route(req: fe.AnyRequest, servos: Sequence[EmulatedStsServo]) -> list[tuple[float, bytes]]:
        """The replies of ``servos`` (those that heard it) to ``req``, with their delays."""
        out: list[tuple[float, bytes]] = []

        def run(servo: EmulatedStsServo, request: fe.AnyRequest) -> None:
            # The delay is read before the servo acts: a write of Return_Delay_Time is
            # answered after the old one, as a write of the baud rate at the old rate.
            delay = servo.return_delay
            out.extend((delay, r) for r in servo.handle(request))

        if isinstance(req, fe.SyncRead):
            for servo_id in req.ids:  # each servo answers in the order asked
                for s in servos:
                    if s.id == servo_id:
                        run(s, fe.SyncRead(req.address, req.length, (servo_id,)))
        elif isinstance(req, fe.Ping) and req.id == fe.BROADCAST_ID:
            # Emulator choice: the servos answer a broadcast Ping in id order (on a real bus
            # their return delays decide; LeRobot reads whatever comes).
            for s in sorted(servos, key=lambda s: s.id):
                run(s, req)
        else:
            for s in servos:
                run(s, req)
        return out

    def _damage(self, replies: list[tuple[float, bytes]]) -> list[tuple[float, bytes]]:
        stats, rng = self._stats, self._rng
        out: list[tuple[float, bytes]] = []
        for delay, packet in replies:
            stats.replies += 1
            if self._chance(self.drop_rate):
                stats.replies_dropped += 1
                continue
            if self._chance(self.corrupt_rate):
                raw = bytearray(packet)
                # 4 is the error byte, then the parameters and the checksum. The header, id and
                # LENGTH are spared, so that each corruption is one checksum failure at the
                # master, not a lost header; the error byte keeps bit 7 clear for the same
                # reason (the SDK drops a header whose error byte is above 0x7F).
                index = rng.randrange(4, len(raw))
                raw[index] ^= rng.randrange(1, 0x80) if index == 4 else rng.randrange(1, 256)
                packet = bytes(raw)
                stats.replies_corrupted += 1
            if self._chance(self.garbage_rate):
                garbage = bytes(rng.randrange(0xFF) for _ in range(rng.randint(1, 8)))
                stats.garbage_insertions += 1
                stats.garbage_inserted_bytes += len(garbage)
                packet = garbage + packet
            out.append((delay, packet))
        return out


__all__ = [
    "ASYNC_WRITE_FLAG_ADDRESS",
    "FULL_DRIVE_CURRENT",
    "GOAL_IN_FORCE_ADDRESS",
    "PHASE_FINE_SPEED",
    "PHASE_ZERO_SPEED_IS_MAX",
    "TORQUE_DAMPING",
    "EmulatedStsServo",
    "FeetechBusEmulator",
    "FeetechBusStats",
    "Stallable",
    # The protocol's offset encoding, re-exported for the code that imported it from here.
    "calibration_offset",
    "decode_offset",
    "encode_offset",
]
