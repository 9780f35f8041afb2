"""Emulated Dynamixel X servos (Protocol 2.0) and the serial bus they share.

Two layers:

- :class:`EmulatedServo` is one servo at firmware level: its whole control table in memory (built
  from a :class:`~hubotd.protocol.control_table.ControlTable`), and :meth:`EmulatedServo.handle`,
  which takes a typed request from :func:`hubotd.protocol.dynamixel.parse_request` and returns the
  status packet bytes the servo would send. Pure logic, no I/O: status return level, EEPROM lock,
  access/length/limit errors, Reg Write/Action, Reboot, Factory Reset, Clear, hardware errors with
  Shutdown and the ALERT bit, the bus watchdog, operating modes, Homing Offset and reverse drive
  mode. What the shaft does is delegated to an injected
  :class:`~hubotd.sim_backend.physics.Actuator` (the simple model, or a PyBullet joint in the twin).
- :class:`DynamixelBusEmulator` puts servos on a byte port (an in-memory serial end or the
  device end of a pty, see ``sim_backend/serial_links.py``): a thread parses the incoming stream,
  routes each instruction to the servos it addresses, honours their return delays, combines the
  slots of Fast Sync/Bulk Read into one packet, checks the bus watchdogs, and can damage its
  output on purpose (corrupted, dropped and garbage bytes, seeded).

Facts come from the ROBOTIS e-manual (Protocol 2.0 and the XM430-W350 control table); where it
is silent, the choice made is written next to the code ("Emulator choice").

Time: every timing decision of a servo (watchdog, realtime tick, physics) reads the servo's
:class:`~hubotd.sim_backend.physics.Clock`, so with a
:class:`~hubotd.sim_backend.physics.ManualClock` a test or a lockstep simulation decides when time
passes. Only the return delay is real time: it is bus timing, not physics.
"""

from __future__ import annotations

import itertools
import random
import struct
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, replace
from enum import IntEnum

from hubotd.protocol import dynamixel as dx
from hubotd.protocol.control_table import XM430_W350, Area, ControlTable, Register
from hubotd.protocol.errors import ProtocolError, UnknownCommandError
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

E = dx.ErrorNumber


class OperatingMode(IntEnum):
    """Operating Mode (11) of the X series."""

    CURRENT = 0
    VELOCITY = 1
    POSITION = 3
    EXTENDED_POSITION = 4
    CURRENT_BASED_POSITION = 5
    PWM = 16


_POSITION_MODES = (
    OperatingMode.POSITION,
    OperatingMode.EXTENDED_POSITION,
    OperatingMode.CURRENT_BASED_POSITION,
)

#: Drive Mode (10) bits.
DRIVE_REVERSE = 0x01
DRIVE_TIME_BASED_PROFILE = 0x04
DRIVE_TORQUE_ON_BY_GOAL_UPDATE = 0x08

#: Registers whose value an "allowed range" check needs, by name (XM430 e-manual, "Range").
#: PWM_Limit and Current_Limit are bounded by their factory value (the model's maximum).
_STATIC_RANGES: dict[str, tuple[int, int]] = {
    "ID": (0, dx.MAX_ID),
    "Baud_Rate": (0, 7),
    "Return_Delay_Time": (0, XM430_W350["Return_Delay_Time"].valid_max),
    "Homing_Offset": (XM430_W350["Homing_Offset"].valid_min, XM430_W350["Homing_Offset"].valid_max),
    "Moving_Threshold": (0, 1023),
    "Temperature_Limit": (0, 100),
    "Max_Voltage_Limit": (95, 160),
    "Min_Voltage_Limit": (95, 160),
    "Acceleration_Limit": (0, 32767),
    "Velocity_Limit": (0, 1023),
    "Max_Position_Limit": (0, 4095),
    "Min_Position_Limit": (0, 4095),
    "Torque_Enable": (0, 1),
    "LED": (0, 1),
    "Status_Return_Level": (0, 2),
    "Velocity_I_Gain": (0, 16383),
    "Velocity_P_Gain": (0, 16383),
    "Position_D_Gain": (0, 16383),
    "Position_I_Gain": (0, 16383),
    "Position_P_Gain": (0, 16383),
    "Feedforward_2nd_Gain": (0, 16383),
    "Feedforward_1st_Gain": (0, 16383),
    "Bus_Watchdog": (0, 127),  # -1 is written by the servo only
    "Profile_Acceleration": (0, 32767),
    "Profile_Velocity": (0, 32767),
}
_DRIVE_MODE_BITS = DRIVE_REVERSE | DRIVE_TIME_BASED_PROFILE | DRIVE_TORQUE_ON_BY_GOAL_UPDATE
_SHUTDOWN_BITS = int(sum(dx.HardwareError))
_EXTENDED_GOAL_RANGE = 1_048_575  # ±256 rev in extended position mode
_INDIRECT_TARGET_RANGE = (64, 661)
_GOAL_REGISTERS = ("Goal_PWM", "Goal_Current", "Goal_Velocity", "Goal_Position")
#: Writes to these change what the shaft is told to do.
_COMMAND_REGISTERS = frozenset(
    (
        "Torque_Enable",
        "Operating_Mode",
        "Profile_Acceleration",
        "Profile_Velocity",
        *_GOAL_REGISTERS,
    )
)
#: Baud Rate (8) value -> bit/s on the X series (e-manual, "Baud Rate"): index = register value.
#: The table of ``hubotd.config.schema.DYNAMIXEL_BAUDRATES``, which this layer may not import
#: (docs/design.md §3); tests/test_motors.py checks that the two agree.
BAUD_RATES: tuple[int, ...] = (
    9600, 57_600, 115_200, 1_000_000, 2_000_000, 3_000_000, 4_000_000, 4_500_000,
)  # fmt: skip
#: The rate an emulated servo is set to unless told otherwise: Hubot's bus (docs/design.md §2).
DEFAULT_BAUDRATE = 1_000_000
#: Emulator choice: the e-manual has no in-position window for the X430; 20 pulses ≈ 1.8°.
_IN_POSITION_PULSES = 20
_WATCHDOG_TRIPPED = -1


_STRUCT_CODES = {(1, False): "B", (1, True): "b", (2, False): "H", (2, True): "h",
                 (4, False): "I", (4, True): "i"}  # fmt: skip


_I32 = struct.Struct("<i")


def _struct_for(reg: Register) -> struct.Struct:
    return struct.Struct("<" + _STRUCT_CODES[reg.size, reg.signed])


#: The registers a refresh writes, in the order _refresh computes them.
_PRESENT_NAMES = (
    "Realtime_Tick", "Moving", "Moving_Status", "Present_Current", "Present_Velocity",
    "Present_Position", "Velocity_Trajectory", "Position_Trajectory", "Present_Input_Voltage",
    "Present_Temperature",
)  # fmt: skip


class _PresentLayout:
    """How a refresh stores the present values: contiguous registers packed by one struct each.

    A refresh wrote ten registers one by one; on the X series they sit in two runs (120-123 and
    126-146, Present_PWM between them is not the emulator's to write), so two ``pack_into``
    calls do it. A value outside its register's range is saturated, as ``_put`` does (struct
    refuses it, and only then are the values clipped).
    """

    def __init__(self, table: ControlTable) -> None:
        regs = [table[n] for n in _PRESENT_NAMES]
        if any(b.address < a.address for a, b in itertools.pairwise(regs)):
            raise ValueError(f"{table.model}: the present registers are not in address order")
        self.bounds = [(r.raw_min, r.raw_max) for r in regs]
        self.runs: list[tuple[int, struct.Struct, int, int]] = []
        first = 0
        for k in range(1, len(regs) + 1):
            if k == len(regs) or regs[k].address != regs[k - 1].address + regs[k - 1].size:
                codes = "".join(_STRUCT_CODES[r.size, r.signed] for r in regs[first:k])
                self.runs.append((regs[first].address, struct.Struct("<" + codes), first, k))
                first = k
        if self.runs[0][2:] != (0, 3):  # store_head writes tick, Moving, Moving_Status as one
            raise ValueError(f"{table.model}: Realtime_Tick, Moving, Moving_Status not adjacent")

    def store_head(self, mem: bytearray, tick: int, head: tuple[int, int]) -> None:
        """Store Realtime_Tick and the two values after it (Moving, Moving_Status)."""
        address, st, _, _ = self.runs[0]
        st.pack_into(mem, address, tick, *head)

    def store(self, mem: bytearray, values: Sequence[int]) -> None:
        try:
            for address, st, a, b in self.runs:
                st.pack_into(mem, address, *values[a:b])
        except struct.error:  # a value out of its register's range: saturate them all
            clipped = [
                lo if v < lo else hi if v > hi else v
                for v, (lo, hi) in zip(values, self.bounds, strict=True)
            ]
            for address, st, a, b in self.runs:
                st.pack_into(mem, address, *clipped[a:b])


class _Config:
    """What a servo's cyclic work needs of its control table, decoded once per table content.

    Keyed by the bytes below Goal_Position (every EEPROM item and the RAM settings: modes,
    limits, profiles, torque, watchdog, error status): any write there, by any path, changes
    the key, so the cache cannot go stale. Goal Position, which the control loop writes every
    cycle, is read directly.
    """

    __slots__ = (
        "direction", "fast_capable", "hardware_error", "homing", "key", "level", "max_position",
        "max_voltage", "min_position", "min_voltage", "mode", "moving_threshold", "on_by_goal",
        "position_mode", "profile", "temperature_limit", "time_based", "torque_on", "watchdog",
        "watchdog_period",
    )  # fmt: skip

    def __init__(
        self,
        key: bytes,
        get: Callable[[str], int],
        table: ControlTable,
        profile: Callable[[float | None], tuple[float, float]],
    ) -> None:
        """``get`` reads a raw register of the servo's memory, ``profile`` is its velocity
        profile (``EmulatedServo._profile``): the servo hands its own readers in."""
        self.key = key
        drive = get("Drive_Mode")
        self.direction = -1 if drive & DRIVE_REVERSE else 1
        self.time_based = bool(drive & DRIVE_TIME_BASED_PROFILE)
        self.on_by_goal = bool(drive & DRIVE_TORQUE_ON_BY_GOAL_UPDATE)
        self.homing = get("Homing_Offset")
        self.moving_threshold = get("Moving_Threshold")
        self.mode = get("Operating_Mode")
        self.position_mode = self.mode in _POSITION_MODES
        self.temperature_limit = get("Temperature_Limit")
        self.min_voltage, self.max_voltage = get("Min_Voltage_Limit"), get("Max_Voltage_Limit")
        self.hardware_error = get("Hardware_Error_Status")
        self.torque_on = get("Torque_Enable") == 1
        self.watchdog = get("Bus_Watchdog")
        self.watchdog_period = table["Bus_Watchdog"].to_si(self.watchdog)
        self.level = get("Status_Return_Level")
        minimum = table.fast_read_min_firmware
        self.fast_capable = minimum is not None and get("Firmware_Version") >= minimum
        # The profile of a velocity-based move (a time-based one depends on the distance).
        self.profile = None if self.time_based else profile(None)
        self.min_position = get("Min_Position_Limit")
        self.max_position = get("Max_Position_Limit")


class _Refused(Exception):
    """A write the firmware refuses, with the error number it reports."""

    def __init__(self, number: int) -> None:
        super().__init__(number)
        self.number = number


#: The limits whose change may raise a hardware error at once (Overheating, Input Voltage).
_ERROR_LIMITS = frozenset({"Temperature_Limit", "Max_Voltage_Limit", "Min_Voltage_Limit"})


class EmulatedServo:
    """One Dynamixel X servo at firmware level, over an injected actuator.

    ``handle(request)`` returns the status packets (bytes) the servo sends for a typed request;
    it never does I/O. The bus calls :meth:`poll` regularly (watchdog, temperature) and, for
    Fast Sync/Bulk Read, :meth:`fast_read_entry` to collect this servo's slot.

    Fault knobs: :attr:`silent` (the servo still receives and acts, but never transmits, like a
    broken TX line) and :meth:`inject_hardware_error`. :attr:`input_voltage` is the supply the
    servo measures (Present Input Voltage, and the Input Voltage error against its limits).

    ``baudrate`` (bit/s, one of :data:`BAUD_RATES`) is the Baud Rate (8) the servo starts with;
    :attr:`baudrate` is the rate it listens at now, which a bus on a link with a line rate (a
    pty) compares with the client's. A write of ID (7) or Baud Rate (8) takes effect at once and
    lasts as long as the servo object (its EEPROM). Emulator choice: Factory Reset sets the rate
    back to the one given here, where a real XM430 goes back to 57600 bit/s (its id does go back
    to 1 on a full reset, as on the real servo): the twin's servos stand for servos already set
    up on Hubot's 1 Mbit/s bus, and a reset that took them off it would only make the twin
    unreachable to every client at that rate.
    """

    #: Error number for a goal write while the bus watchdog is tripped. The e-manual
    #: (control_table_buswatchdog) says the goals become read-only and such a write returns a
    #: Data Range Error.
    WATCHDOG_GOAL_ERROR = E.DATA_RANGE

    def __init__(
        self,
        dxl_id: int,
        table: ControlTable = XM430_W350,
        actuator: Actuator | None = None,
        clock: Clock | None = None,
        *,
        input_voltage: float = 12.0,
        baudrate: int = DEFAULT_BAUDRATE,
    ) -> None:
        if not 0 <= dxl_id <= dx.MAX_ID:
            raise ValueError(f"Dynamixel id {dxl_id} out of range 0..{dx.MAX_ID}")
        if baudrate not in BAUD_RATES:
            rates = ", ".join(str(b) for b in BAUD_RATES)
            raise ValueError(f"baudrate {baudrate!r}: expected one of {rates} (bit/s)")
        if clock is None:
            clock = getattr(actuator, "clock", None) or MonotonicClock()
        self.table = table
        self.clock: Clock = clock
        self.actuator: Actuator = actuator if actuator is not None else FirstOrderActuator(clock)
        self.silent = False
        self.input_voltage = input_voltage
        #: Take the short paths for the cyclic requests (same bytes and effects as the general
        #: ones; tests switch them off to compare).
        self.fast_paths = True
        self._lock = threading.RLock()
        self._factory = table.initial_memory()
        self._factory[table["ID"].address] = dxl_id
        self._baud_address = table["Baud_Rate"].address
        self._factory[self._baud_address] = BAUD_RATES.index(baudrate)
        self._mem = bytearray(self._factory)
        self._size = len(self._mem)
        # Indirect Data address -> address of the Indirect Address register that points it.
        self._indirect: dict[int, int] = {}
        for reg in table.registers:
            if reg.name.startswith("Indirect_Data_"):
                pointer = "Indirect_Address_" + reg.name.removeprefix("Indirect_Data_")
                if pointer in table:
                    self._indirect[reg.address] = table[pointer].address
        # name -> (address, struct, raw min, raw max): the hot path of _get/_put.
        self._layout = {
            r.name: (r.address, _struct_for(r), r.raw_min, r.raw_max) for r in table.registers
        }
        self._id_address = table["ID"].address
        # Where the Indirect Data registers lie: a read outside needs no per-byte lookup.
        self._indirect_span = (
            (min(self._indirect), max(self._indirect)) if self._indirect else (1, 0)
        )
        # (address, length) of each goal register a write may change without the general
        # checks (see _write_goal); indirect ones always take the general path.
        self._goal_writes = {
            (table[n].address, table[n].size): table[n]
            for n in _GOAL_REGISTERS
            if n in table and table[n].address not in self._indirect
        }
        self._present = _PresentLayout(table)
        self._reg_position = table["Present_Position"]
        self._reg_velocity = table["Present_Velocity"]
        self._reg_current = table["Present_Current"]
        hw, goal = table["Hardware_Error_Status"], table["Goal_Position"]
        if (hw.size, hw.signed, goal.size, goal.signed) != (1, False, 4, True):
            raise ValueError(f"{table.model}: the cyclic path expects the X series' layout")
        self._a_hw = hw.address  # read by direct indexing
        self._config_end = table["Goal_Position"].address
        self._goal_address = table["Goal_Position"].address
        self._cfg: _Config | None = None
        self._pushed_for: tuple[_Config, int, int] | None = None  # see _cyclic_key
        # What the last refresh computed its present values from, and its Moving/Moving_Status.
        self._present_key: tuple[object, ...] | None = None
        self._present_head = (0, 0)
        # Present values are refreshed at most this often unless a write changed something:
        # the real servo's own internal loop runs at about 1 kHz.
        self.refresh_interval = 0.0005
        self._refreshed_at: float | None = None
        # Byte address -> register, for the access checks of writes.
        self._owner: dict[int, Register] = {}
        for reg in table.registers:
            for a in range(reg.address, reg.address + reg.size):
                self._owner[a] = reg
        self._t0 = clock.now()
        self._last_rx = self._t0  # last instruction packet addressed to this servo
        self._registered: tuple[int, bytes] | None = None  # Reg Write buffer
        self._turn_offset = 0  # pulses added to the actual position (multi-turn resets)
        self._halted = False  # bus watchdog stop: hold _hold until a new goal
        self._hold = 0.0
        self._push_command()

    def __repr__(self) -> str:
        return f"<EmulatedServo id={self.id} {self.table.model}>"

    # ------------------------------------------------------------------ register access

    def _reg(self, name: str) -> Register:
        return self.table[name]

    def _get(self, name: str, mem: bytearray | None = None) -> int:
        address, st, _, _ = self._layout[name]
        value: int = st.unpack_from(self._mem if mem is None else mem, address)[0]
        return value

    def _put(self, name: str, value: int) -> None:
        """Store a raw value, saturated to the register's range (for values the servo makes)."""
        address, st, lo, hi = self._layout[name]
        st.pack_into(self._mem, address, lo if value < lo else hi if value > hi else value)

    def _config(self) -> _Config:
        cfg = self._cfg
        # The key is exactly the bytes below Goal_Position, so startswith compares in place.
        if cfg is not None and self.fast_paths and self._mem.startswith(cfg.key):
            return cfg
        key = bytes(self._mem[: self._config_end])
        cfg = self._cfg = _Config(key, self._get, self.table, self._profile)
        return cfg

    def _goal_raw(self) -> int:
        value: int = _I32.unpack_from(self._mem, self._goal_address)[0]
        return value

    @property
    def id(self) -> int:
        return self._mem[self._id_address]

    @property
    def baudrate(self) -> int:
        """The rate in bit/s this servo listens and answers at: its Baud Rate (8) register.

        A value outside the table cannot be written (Data Limit Error) but can be poked; such a
        servo listens at no standard rate (0), as a real one would be lost until a reset.
        """
        code = self._mem[self._baud_address]
        return BAUD_RATES[code] if code < len(BAUD_RATES) else 0

    @property
    def memory(self) -> bytes:
        """A copy of the control table memory as it stands (present values not refreshed)."""
        with self._lock:
            return bytes(self._mem)

    @property
    def return_delay(self) -> float:
        """Return Delay Time (9) in seconds: how long the bus waits before this servo's reply."""
        with self._lock:
            return self._reg("Return_Delay_Time").to_si(self._get("Return_Delay_Time"))

    @property
    def hardware_error(self) -> int:
        """Hardware Error Status (70) bits (:class:`hubotd.protocol.dynamixel.HardwareError`)."""
        with self._lock:
            return self._get("Hardware_Error_Status")

    @property
    def torque_enabled(self) -> bool:
        with self._lock:
            return self._get("Torque_Enable") == 1

    @property
    def watchdog_tripped(self) -> bool:
        with self._lock:
            return self._get("Bus_Watchdog") == _WATCHDOG_TRIPPED

    def peek(self, name: str) -> int:
        """A register's raw value, present values refreshed first (a test/twin back door)."""
        with self._lock:
            self._refresh()
            return self._get(name)

    def poke(self, name: str, value: int) -> None:
        """Set a register's raw value with no checks at all (a test/twin back door)."""
        with self._lock:
            r = self.table[name]
            self._mem[r.address : r.address + r.size] = r.encode(value)
            self._refreshed_at = None
            self._present_key = None  # a present register may have been poked
            if name in _COMMAND_REGISTERS:
                self._push_command()

    # ------------------------------------------------------------------ physics <-> registers

    def _direction(self) -> int:
        return -1 if self._get("Drive_Mode") & DRIVE_REVERSE else 1

    def _actual_raw(self, theta: float) -> int:
        """Position pulses before Homing Offset: the multi-turn count included."""
        r = self._reg("Present_Position")
        return round(self._direction() * theta / r.scale) + r.zero + self._turn_offset

    def _goal_to_theta(self, raw: int) -> float:
        """Actuator angle (rad) for a Goal Position: Present = Actual + Homing Offset."""
        r = self._reg("Goal_Position")
        actual = raw - self._get("Homing_Offset") - self._turn_offset - r.zero
        return self._direction() * actual * r.scale

    def _reset_turns(self) -> None:
        """Bring Present Position back within one turn (0..4095) without moving the shaft."""
        actual = self._actual_raw(self.actuator.state().position)
        self._turn_offset += actual % 4096 - actual
        self._refreshed_at = None

    def _refresh(self) -> None:
        """Present values from the actuator, and the hardware errors they imply."""
        now = self.clock.now()
        last = self._refreshed_at
        if last is not None and 0.0 <= now - last < self.refresh_interval:
            return
        self._refreshed_at = now
        st = self.actuator.state()
        cfg = self._config()
        tick = int((now - self._t0) * 1000.0) % 32768
        goal = self._goal_raw() if cfg.position_mode else None
        key = (st.position, st.velocity, st.current, round(st.temperature), self.input_voltage,
               cfg, goal, self._turn_offset)  # fmt: skip
        if key == self._present_key:
            # A shaft at rest on an unchanged table: every present value but the tick is what
            # the last refresh stored (and raised no new error then): store the tick alone.
            self._present.store_head(self._mem, tick, self._present_head)
            return
        d = cfg.direction
        r_pos = self._reg_position
        actual = round(d * st.position / r_pos.scale) + r_pos.zero + self._turn_offset
        pos = actual + cfg.homing
        vel = round(d * st.velocity / self._reg_velocity.scale)
        current = round(d * st.current / self._reg_current.scale)
        temperature = round(st.temperature)
        volts = round(self.input_voltage * 10)
        moving = abs(vel) > cfg.moving_threshold
        in_position = True
        if goal is not None:
            trajectory = goal
            in_position = abs(trajectory - pos) <= _IN_POSITION_PULSES
        else:
            trajectory = pos
        head = (int(moving), int(in_position) | (0x02 if moving else 0))
        self._present.store(
            self._mem, (tick, *head, current, vel, pos, vel, trajectory, volts, temperature)
        )
        self._present_key, self._present_head = key, head
        # Hardware errors that the servo raises by itself.
        bits = 0
        if temperature > cfg.temperature_limit:
            bits |= dx.HardwareError.OVERHEATING
        if not cfg.min_voltage <= volts <= cfg.max_voltage:
            bits |= dx.HardwareError.INPUT_VOLTAGE
        if bits & ~cfg.hardware_error:
            self._raise_hardware_error(bits)

    def _profile(self, goal_theta: float | None) -> tuple[float, float]:
        """(max velocity rad/s, max acceleration rad/s²) for the actuator; 0 = its own max."""
        pv, pa = self._get("Profile_Velocity"), self._get("Profile_Acceleration")
        if self._get("Drive_Mode") & DRIVE_TIME_BASED_PROFILE:
            # Time-based profile: Profile Velocity is the whole move's time and Profile
            # Acceleration the ramp time, both in ms. Turn them into a trapezoid for this move.
            if pv <= 0 or goal_theta is None:
                return 0.0, 0.0
            t_total, t_acc = pv / 1000.0, min(pa / 1000.0, pv / 2000.0)
            distance = abs(goal_theta - self.actuator.state().position)
            v = distance / (t_total - t_acc) if distance > 0 else 0.0
            return v, (v / t_acc if t_acc > 0 else 0.0)
        v = self._reg("Profile_Velocity").to_si(pv)
        limit = self._reg("Velocity_Limit").to_si(self._get("Velocity_Limit"))
        if v > 0 and limit > 0:
            v = min(v, limit)
        return v, self._reg("Profile_Acceleration").to_si(pa)

    def _command(self) -> ActuatorCommand:
        cfg = self._config()
        if cfg.torque_on and not self._halted and cfg.position_mode and cfg.profile is not None:
            # The cyclic case (a new goal in a position mode): _command_general's last branch.
            goal = self._goal_raw()
            if cfg.mode == OperatingMode.POSITION:
                goal = max(cfg.min_position, min(cfg.max_position, goal))
            r = self._reg_position
            theta = cfg.direction * (goal - cfg.homing - self._turn_offset - r.zero) * r.scale
            vmax, amax = cfg.profile
            return ActuatorCommand(
                True, DriveMode.POSITION, position=theta, max_velocity=vmax, max_acceleration=amax
            )
        return self._command_general()

    def _command_general(self) -> ActuatorCommand:
        enabled = self._get("Torque_Enable") == 1
        mode = self._get("Operating_Mode")
        if not enabled:
            return ActuatorCommand(enabled=False)
        if self._halted:
            # Watchdog stop: hold where the shaft was, profiles applied as 0 (fastest stop).
            return ActuatorCommand(True, DriveMode.POSITION, position=self._hold)
        if mode == OperatingMode.VELOCITY:
            vel = self._reg("Goal_Velocity").to_si(self._get("Goal_Velocity"))
            limit = self._reg("Velocity_Limit").to_si(self._get("Velocity_Limit"))
            accel = 0.0
            if not self._get("Drive_Mode") & DRIVE_TIME_BASED_PROFILE:
                accel = self._reg("Profile_Acceleration").to_si(self._get("Profile_Acceleration"))
            return ActuatorCommand(
                True,
                DriveMode.VELOCITY,
                velocity=self._direction() * vel,
                max_velocity=limit,
                max_acceleration=accel,
            )
        if mode in _POSITION_MODES:
            goal = self._get("Goal_Position")
            if mode == OperatingMode.POSITION:
                lo, hi = self._get("Min_Position_Limit"), self._get("Max_Position_Limit")
                goal = max(lo, min(hi, goal))
            theta = self._goal_to_theta(goal)
            vmax, amax = self._profile(theta)
            return ActuatorCommand(
                True, DriveMode.POSITION, position=theta, max_velocity=vmax, max_acceleration=amax
            )
        # Current and PWM modes: no position or velocity loop in the simple model.
        return ActuatorCommand(True, DriveMode.CURRENT)

    def _push_command(self) -> None:
        self._pushed_for = self._cyclic_key()
        self.actuator.command(self._command())

    def _cyclic_key(self) -> tuple[_Config, int, int] | None:
        """What the command of _command's cyclic branch is made of, or None off that branch.

        Equal keys give equal commands: a goal write that changes none of it (a joint held
        where it is, cycle after cycle) need not command the shaft again.
        """
        cfg = self._config()
        if cfg.torque_on and not self._halted and cfg.position_mode and cfg.profile is not None:
            return cfg, self._goal_raw(), self._turn_offset
        return None

    # ------------------------------------------------------------------ faults and watchdog

    def _raise_hardware_error(self, bits: int) -> None:
        bits &= 0xFF
        self._put("Hardware_Error_Status", self._get("Hardware_Error_Status") | bits)
        if bits & self._get("Shutdown") and self._get("Torque_Enable"):
            self._put("Torque_Enable", 0)
            self._halted = False
            self._push_command()

    def inject_hardware_error(self, bits: int) -> None:
        """Set Hardware Error Status bits; a bit in Shutdown (63) turns the torque off.

        The ALERT bit then appears in every status packet, and torque cannot be enabled again
        until a Reboot (the only way to clear the bits, as on the real servo).
        """
        with self._lock:
            self._raise_hardware_error(bits)

    def brown_out(self) -> None:
        """The supply dipped and the servo restarted: RAM back to its initial values, so the
        torque is off with no error bit and no status packet saying so (a silent torque loss,
        which only a read of Torque Enable shows)."""
        with self._lock:
            self._reboot()

    def _touch(self) -> None:
        self._last_rx = self.clock.now()

    def poll(self) -> None:
        """Refresh present values and hardware errors, and check the bus watchdog.

        The watchdog (98 = v in 1..127) trips when torque is on and no instruction packet for
        this servo arrived for more than v × 20 ms of :attr:`clock` time.
        """
        with self._lock:
            self._refresh()
            self._check_watchdog()

    def check_watchdog(self) -> None:
        """Trip the bus watchdog if it has expired (what every instruction packet on the bus
        does first); the present values are left to the reads that need them."""
        with self._lock:
            self._check_watchdog()

    def _check_watchdog(self) -> None:
        cfg = self._config()
        if cfg.watchdog <= 0 or not cfg.torque_on:
            return  # disarmed, tripped (-1) or torque off
        if self.clock.now() - self._last_rx > cfg.watchdog_period:
            self._put("Bus_Watchdog", _WATCHDOG_TRIPPED)
            self._halted = True
            self._hold = self.actuator.state().position
            self._push_command()

    # ------------------------------------------------------------------ status packets

    def _status(self, error: int, params: bytes = b"", dxl_id: int | None = None) -> bytes:
        if self._get("Hardware_Error_Status"):
            error |= dx.ALERT_BIT
        return dx.encode_status(self.id if dxl_id is None else dxl_id, error, params)

    def _may_reply(self, instruction: int, level: int) -> bool:
        """Status Return Level: 0 = ping only, 1 = ping + reads, 2 = everything."""
        if instruction == dx.Instruction.PING:
            return True
        if instruction in (
            dx.Instruction.READ,
            dx.Instruction.SYNC_READ,
            dx.Instruction.FAST_SYNC_READ,
            dx.Instruction.BULK_READ,
            dx.Instruction.FAST_BULK_READ,
        ):
            return level >= 1
        return level >= 2

    def _secondary_id(self) -> int | None:
        sid = self._get("Secondary_ID")
        return sid if sid <= dx.MAX_ID and sid != self.id else None

    # ------------------------------------------------------------------ reads

    def _read(self, address: int, length: int) -> tuple[int, bytes]:
        """(error number, data) of a read. Gaps between registers read as zero."""
        # Emulator choice: a zero-length read is a Data Length Error, one past the end of the
        # table an Access Error (undefined address); reads may span gaps and parts of registers.
        if length <= 0:
            return E.DATA_LENGTH, b""
        if address + length > self._size:
            return E.ACCESS, b""
        self._refresh()
        lo, hi = self._indirect_span
        if address > hi or address + length <= lo:
            return E.NONE, bytes(self._mem[address : address + length])  # no Indirect Data
        out = bytearray(self._mem[address : address + length])
        for i in range(length):
            pointer = self._indirect.get(address + i)
            if pointer is not None:
                target = self._mem[pointer] | self._mem[pointer + 1] << 8
                ok = _INDIRECT_TARGET_RANGE[0] <= target <= _INDIRECT_TARGET_RANGE[1]
                ok = ok and target < self._size and target not in self._indirect
                out[i] = self._mem[target] if ok else 0
        return E.NONE, bytes(out)

    def _read_reply(self, address: int, length: int, level: int, inst: dx.Instruction) -> bytes:
        error, data = self._read(address, length)
        return self._status(error, data) if self._may_reply(inst, level) else b""

    def _fast_entry(self, address: int, length: int) -> dx.FastStatusEntry | None:
        cfg = self._config()
        if not cfg.fast_capable:
            return None  # firmware without Fast Sync/Bulk Read
        if cfg.level < 1:  # Status Return Level 0: ping only
            return None
        error, data = self._read(address, length)
        if error:
            data = bytes(max(0, length))  # a slot has a fixed size; an erroneous one is zeros
        if self._mem[self._a_hw]:  # read after the refresh, which may have raised an error
            error |= dx.ALERT_BIT
        return dx.FastStatusEntry(self._mem[self._id_address], error, data)

    def fast_read_entry(self, address: int, length: int) -> dx.FastStatusEntry | None:
        """This servo's slot of a Fast Sync/Bulk Read reply, or None if it sends nothing.

        Counts as an instruction received (bus watchdog). The bus combines the slots of all
        listed servos into one packet with :func:`hubotd.protocol.dynamixel.encode_fast_status`.
        """
        with self._lock:
            self._touch()
            entry = self._fast_entry(address, length)
            return None if self.silent else entry

    def sync_write(self, address: int, chunks: Sequence[bytes]) -> None:
        """This servo's part of a Sync Write (its chunks in the order sent; no reply)."""
        with self._lock:
            self._touch()
            for chunk in chunks:
                self._write(address, chunk)

    # ------------------------------------------------------------------ writes

    def _plan_write(
        self, address: int, data: bytes, *, secondary: bool = False
    ) -> tuple[bytearray, list[Register]]:
        """Check a write as the firmware does; return the new memory and the registers written.

        Raises :class:`_Refused` with the error number; nothing changes in that case.
        """
        n = len(data)
        end = address + n
        if n == 0:
            raise _Refused(E.DATA_LENGTH)
        if end > self._size:
            raise _Refused(E.ACCESS)
        regs: list[Register] = []
        for a in range(address, end):
            reg = self._owner.get(a)
            if reg is None:
                raise _Refused(E.ACCESS)  # undefined address (a write across a gap included)
            if not regs or regs[-1] is not reg:
                regs.append(reg)
        if any(not r.writable for r in regs):
            raise _Refused(E.ACCESS)
        if regs[0].address < address or regs[-1].address + regs[-1].size > end:
            raise _Refused(E.DATA_LENGTH)  # part of a multi-byte register
        if any(r.area is Area.EEPROM for r in regs) and (
            secondary or self._get("Torque_Enable") == 1
        ):
            raise _Refused(E.ACCESS)  # EEPROM locked while torque is on
        staged = bytearray(self._mem)
        staged[address:end] = data
        written = [r for r in regs if r.address not in self._indirect]
        # Indirect Data: each byte lands at the address its Indirect Address points to.
        targets: dict[int, int] = {}
        for r in regs:
            pointer = self._indirect.get(r.address)
            if pointer is None:
                continue
            target = staged[pointer] | staged[pointer + 1] << 8
            lo, hi = _INDIRECT_TARGET_RANGE
            if not lo <= target <= min(hi, self._size - 1) or target in self._indirect:
                raise _Refused(E.ACCESS)
            targets[target] = staged[r.address]
        for target, value in targets.items():
            reg = self._owner.get(target)
            if reg is None or not reg.writable or reg.area is Area.EEPROM:
                raise _Refused(E.ACCESS)
            if any(a not in targets for a in range(reg.address, reg.address + reg.size)):
                raise _Refused(E.DATA_LENGTH)
            staged[target] = value
            if reg not in written:
                written.append(reg)
        if self._get("Bus_Watchdog") == _WATCHDOG_TRIPPED:
            names = {r.name for r in written}
            if names & set(_GOAL_REGISTERS):
                raise _Refused(self.WATCHDOG_GOAL_ERROR)
            if "Bus_Watchdog" in names and self._get("Bus_Watchdog", staged) != 0:
                # Emulator choice: only 0 clears a tripped watchdog; re-arming first is refused
                # with the same error as the goals.
                raise _Refused(self.WATCHDOG_GOAL_ERROR)
        for r in written:
            if not self._in_range(r, self._get(r.name, staged), staged):
                raise _Refused(E.DATA_LIMIT)
        if (
            self._get("Torque_Enable", staged) == 1
            and self._get("Torque_Enable") == 0
            and self._get("Hardware_Error_Status") & self._get("Shutdown")
        ):
            # Only a Reboot re-enables torque after a shutdown. Emulator choice: an error bit that
            # is not in Shutdown (63) only raises ALERT and does not block torque.
            raise _Refused(E.RESULT_FAIL)
        return staged, written

    def _in_range(self, r: Register, v: int, mem: bytearray) -> bool:
        """Whether a raw value is in the register's allowed range (else Data Limit Error)."""
        name = r.name
        static = _STATIC_RANGES.get(name)
        if static is not None:
            return static[0] <= v <= static[1]

        def get(n: str) -> int:
            return self._get(n, mem)

        if name in ("PWM_Limit", "Current_Limit"):
            return 0 <= v <= r.initial
        if name == "Operating_Mode":
            return v in {int(m) for m in OperatingMode}
        if name == "Drive_Mode":
            return v & ~_DRIVE_MODE_BITS == 0
        if name == "Shutdown":
            return v & ~_SHUTDOWN_BITS == 0
        if name == "Protocol_Type":
            return v in (1, 2)
        if name == "Goal_PWM":
            return abs(v) <= get("PWM_Limit")
        if name == "Goal_Current":
            return abs(v) <= get("Current_Limit")
        if name == "Goal_Velocity":
            return abs(v) <= get("Velocity_Limit")
        if name == "Goal_Position":
            if get("Operating_Mode") == OperatingMode.POSITION:
                return get("Min_Position_Limit") <= v <= get("Max_Position_Limit")
            return abs(v) <= _EXTENDED_GOAL_RANGE
        if name.startswith("Indirect_Address_"):
            return _INDIRECT_TARGET_RANGE[0] <= v <= _INDIRECT_TARGET_RANGE[1]
        return True

    def _commit(self, staged: bytearray, written: Sequence[Register]) -> None:
        """Make a checked write effective, with the side effects the firmware has."""
        self._refreshed_at = None  # a write can change what the present values are
        old = self._mem
        self._mem = staged
        names = {r.name for r in written}
        was_on = self._get("Torque_Enable", old) == 1
        old_mode = self._get("Operating_Mode", old)
        mode = self._get("Operating_Mode")
        if "Operating_Mode" in names and mode != old_mode:
            # e-manual: a mode change resets the profiles, Goal PWM and Goal Current.
            self._put("Profile_Velocity", 0)
            self._put("Profile_Acceleration", 0)
            self._put("Goal_PWM", self._get("PWM_Limit"))
            self._put("Goal_Current", self._get("Current_Limit"))
            if mode == OperatingMode.POSITION:
                self._reset_turns()
        if "Bus_Watchdog" in names:
            self._touch()  # (re)arming starts the interval now
        if names & set(_GOAL_REGISTERS):
            self._halted = False
            drive = self._get("Drive_Mode")
            if (
                drive & DRIVE_TORQUE_ON_BY_GOAL_UPDATE
                and self._get("Torque_Enable") == 0
                and not self._get("Hardware_Error_Status") & self._get("Shutdown")
            ):
                self._put("Torque_Enable", 1)
        is_on = self._get("Torque_Enable") == 1
        if is_on != was_on:
            self._halted = False
            if is_on and mode in _POSITION_MODES and "Goal_Position" not in names:
                # Emulator choice: torque on holds the present position instead of jumping to
                # a stale goal (what an X servo does in practice).
                if mode == OperatingMode.POSITION:
                    self._reset_turns()  # e-manual: torque on in position mode resets turns
                self._refresh()
                self._put("Goal_Position", self._get("Present_Position"))
        if names & _COMMAND_REGISTERS or is_on != was_on:
            self._push_command()
        if names & _ERROR_LIMITS:
            # The servo checks its temperature and voltage against these all the time: the
            # next status packet after the write already carries the alert, not the one after
            # the emulator's next poll (a Ping right after the write raced that poll).
            self._refresh()

    def _write(self, address: int, data: bytes, *, secondary: bool = False) -> int:
        goal = self._goal_writes.get((address, len(data)))
        if goal is not None and not secondary and self.fast_paths:
            number = self._write_goal(goal, data)
            if number is not None:
                return number
        try:
            staged, written = self._plan_write(address, data, secondary=secondary)
        except _Refused as refused:
            return refused.number
        self._commit(staged, written)
        return E.NONE

    def _write_goal(self, reg: Register, data: bytes) -> int | None:
        """A write of exactly one goal register, as ``_plan_write`` + ``_commit`` decide it.

        The cyclic write of a control loop; the general path copies and checks the whole table
        for it. Returns the error number, or None where this case is not plain (torque switched
        on by the goal update) and the general path must decide.
        """
        cfg = self._config()
        if cfg.watchdog == _WATCHDOG_TRIPPED:
            return int(self.WATCHDOG_GOAL_ERROR)
        if not cfg.torque_on and cfg.on_by_goal:
            return None
        address, st, _, _ = self._layout[reg.name]
        value: int = st.unpack_from(data)[0]
        if address == self._goal_address:
            if cfg.mode == OperatingMode.POSITION:
                in_range = cfg.min_position <= value <= cfg.max_position
            else:
                in_range = abs(value) <= _EXTENDED_GOAL_RANGE
        else:
            in_range = self._in_range(reg, value, self._mem)
        if not in_range:
            return int(E.DATA_LIMIT)
        if self._mem[address : address + reg.size] != data:
            self._mem[address : address + reg.size] = data
            self._refreshed_at = None
        self._halted = False
        if self._pushed_for is None or self._pushed_for != self._cyclic_key():
            self._push_command()
        return int(E.NONE)

    # ------------------------------------------------------------------ resets

    def _reboot(self) -> None:
        """RAM back to its initial values (torque off, errors cleared); EEPROM kept."""
        self._refreshed_at = None
        self._present_key = None  # the present registers are back to their initial values
        for r in self.table.registers:
            if r.area is Area.RAM:
                self._mem[r.address : r.address + r.size] = self._factory[
                    r.address : r.address + r.size
                ]
        self._registered = None
        self._halted = False
        self._reset_turns()  # e-manual: a reboot resets Present Position within one turn
        self._touch()
        self._push_command()

    def _factory_reset(self, mode: int) -> None:
        keep = {"ID"} if mode == dx.FactoryResetMode.EXCEPT_ID else set()
        if mode == dx.FactoryResetMode.EXCEPT_ID_AND_BAUD:
            keep = {"ID", "Baud_Rate"}
        kept = {name: self._get(name) for name in keep}
        self._mem[:] = self.table.initial_memory()
        # Emulator choice (see the class docstring): back to the rate it was built with.
        self._mem[self._baud_address] = self._factory[self._baud_address]
        for name, value in kept.items():
            self._put(name, value)
        self._reboot()

    # ------------------------------------------------------------------ instructions

    def reject(self, packet: dx.InstructionPacket, number: int) -> list[bytes]:
        """The answer to an instruction packet that did not parse (unknown or malformed).

        ``number`` is Instruction Error for an undefined instruction, Data Length Error for
        malformed parameters; only a packet to this servo's own id is answered, under the
        Status Return Level rule of the instruction it is (an undefined one: level 2 only).
        """
        with self._lock:
            own = packet.id == self.id
            if own or packet.id in (dx.BROADCAST_ID, self._secondary_id()):
                self._touch()
            if not own or self.silent:
                return []
            # A malformed Read is still a Read: at level 1 the servo answers reads, so it
            # answers this one too, with its error.
            if not self._may_reply(packet.instruction, self._get("Status_Return_Level")):
                return []
            return [self._status(number)]

    def handle_packet(self, packet: dx.InstructionPacket) -> list[bytes]:
        """Parse an instruction packet and handle it (a single servo without a bus)."""
        try:
            request = dx.parse_request(packet)
        except UnknownCommandError:
            return self.reject(packet, E.INSTRUCTION)
        except ProtocolError:
            return self.reject(packet, E.DATA_LENGTH)
        return self.handle(request)

    def handle(self, request: dx.AnyRequest) -> list[bytes]:
        """The status packets this servo sends for ``request`` (possibly none).

        Requests that do not address this servo are ignored. For Sync/Bulk Read, one status
        packet per occurrence of this servo's id; for the fast variants, a one-slot fast reply
        (the bus builds the combined packet itself from :meth:`fast_read_entry`).
        """
        with self._lock:
            replies = [r for r in self._handle(request) if r]
            return [] if self.silent else replies

    def _handle(self, req: dx.AnyRequest) -> list[bytes]:
        own = self.id
        # Emulator choice: the Status Return Level in force is the one when the packet arrives,
        # so a write that lowers it is still confirmed.
        level = self._get("Status_Return_Level")
        if isinstance(req, dx.SyncRead):
            hits = [i for i in req.ids if i == own]
            if not hits:
                return []
            self._touch()
            if req.fast:
                entries = [self._fast_entry(req.address, req.length) for _ in hits]
                return [dx.encode_fast_status([e]) for e in entries if e is not None]
            inst = dx.Instruction.SYNC_READ
            return [self._read_reply(req.address, req.length, level, inst) for _ in hits]
        if isinstance(req, dx.BulkRead):
            mine = [(a, n) for i, a, n in req.entries if i == own]
            if not mine:
                return []
            self._touch()
            if req.fast:
                slots = [self._fast_entry(a, n) for a, n in mine]
                return [dx.encode_fast_status([e]) for e in slots if e is not None]
            return [self._read_reply(a, n, level, dx.Instruction.BULK_READ) for a, n in mine]
        if isinstance(req, dx.SyncWrite):
            chunks = [d for i, d in req.data if i == own]
            if chunks:
                self._touch()
            for chunk in chunks:
                self._write(req.address, chunk)
            return []
        if isinstance(req, dx.BulkWrite):
            writes = [(a, d) for i, a, d in req.entries if i == own]
            if writes:
                self._touch()
            for a, d in writes:
                self._write(a, d)
            return []
        return self._handle_unicast(req, level)

    def _handle_unicast(
        self,
        req: dx.Ping
        | dx.Read
        | dx.Write
        | dx.RegWrite
        | dx.Action
        | dx.FactoryReset
        | dx.Reboot
        | dx.Clear,
        level: int,
    ) -> list[bytes]:
        target = req.id
        broadcast = target == dx.BROADCAST_ID
        secondary = not broadcast and target != self.id and target == self._secondary_id()
        if target != self.id and not broadcast and not secondary:
            return []
        self._touch()
        inst = req.INSTRUCTION
        # Broadcast: only Ping is answered; a Secondary ID is never answered (e-manual).
        answer = self._may_reply(inst, level) and not secondary
        answer = answer and (not broadcast or inst == dx.Instruction.PING)

        own = self.id

        def reply(error: int, params: bytes = b"") -> list[bytes]:
            # Emulator choice: a write that changes the ID is answered from the id it was sent
            # to, so the master (the SDK matches reply ids) sees its confirmation.
            return [self._status(error, params, own)] if answer else []

        if isinstance(req, dx.Ping):
            if secondary:
                return []
            model = self._get("Model_Number").to_bytes(2, "little")
            return [self._status(E.NONE, model + bytes((self._get("Firmware_Version"),)))]
        if isinstance(req, dx.Read):
            if broadcast or secondary:
                return []
            return reply(*self._read(req.address, req.length))
        if isinstance(req, dx.Write):
            return reply(self._write(req.address, req.data, secondary=secondary))
        if isinstance(req, dx.RegWrite):
            try:
                self._plan_write(req.address, req.data, secondary=secondary)
            except _Refused as refused:
                return reply(refused.number)
            self._registered = (req.address, req.data)
            self._put("Registered_Instruction", 1)
            return reply(E.NONE)
        if isinstance(req, dx.Action):
            if self._registered is None:
                return reply(E.INSTRUCTION)  # Action without Reg Write
            address, data = self._registered
            self._registered = None
            self._put("Registered_Instruction", 0)
            return reply(self._write(address, data))
        if isinstance(req, dx.Reboot):
            out = reply(E.NONE)  # the reply leaves before the servo restarts
            self._reboot()
            return out
        if isinstance(req, dx.FactoryReset):
            if req.mode not in {int(m) for m in dx.FactoryResetMode}:
                return reply(E.DATA_RANGE)
            if broadcast and req.mode == dx.FactoryResetMode.ALL:
                return []  # X firmware ≥ 42 ignores a broadcast full reset (ids would collide)
            if secondary or self._get("Torque_Enable") == 1:
                # Emulator choice: the reset rewrites EEPROM, which is locked while torque is on.
                return reply(E.ACCESS)
            out = reply(E.NONE)  # sent with the old id, before the reset
            self._factory_reset(req.mode)
            return out
        # Clear: option 0x01 and the fixed key reset the multi-turn count, only at rest.
        if len(req.key) != len(dx.CLEAR_MULTI_TURN_KEY):
            return reply(E.DATA_LENGTH)
        if req.option != 0x01 or req.key != dx.CLEAR_MULTI_TURN_KEY:
            return reply(E.DATA_RANGE)  # Emulator choice: a wrong option or key is out of range
        self._refresh()
        if self._get("Moving"):
            return reply(E.RESULT_FAIL)
        self._reset_turns()
        return reply(E.NONE)


# --------------------------------------------------------------------------- the bus


@dataclass(slots=True)
class BusStats:
    """What the bus emulator saw and did. A snapshot; see :attr:`DynamixelBusEmulator.stats`."""

    packets: int = 0  # complete, CRC-valid packets received
    instructions: int = 0  # of which instruction packets
    status_packets: int = 0  # status packets on the input (ignored)
    crc_errors: int = 0
    bad_length: int = 0
    truncated: int = 0
    garbage_bytes: int = 0
    invalid_requests: int = 0  # undefined instruction or malformed parameters
    rx_dropped: int = 0  # instruction packets lost on purpose (rx_drop_rate)
    replies: int = 0  # status packets the servos produced
    replies_sent: int = 0
    replies_dropped: int = 0
    replies_corrupted: int = 0
    garbage_insertions: int = 0
    garbage_inserted_bytes: int = 0
    write_errors: int = 0
    watchdog_polls: int = 0
    unheard: int = 0  # instruction packets sent at a line rate no servo listens at


class DynamixelBusEmulator(SerialBusServer[EmulatedServo]):
    """A half-duplex Dynamixel bus of emulated servos on a byte port, served by one thread.

    The thread reads with a short timeout (so it can stop and poll), feeds a
    :class:`~hubotd.protocol.dynamixel.PacketParser`, and for each instruction packet: checks every
    servo's bus watchdog (so one that expired before the packet arrived has tripped), routes the
    request (broadcast ping: every servo in id order; Sync/Bulk Read: in the order listed), waits
    each servo's return delay, and writes its replies. A read refreshes the present values it
    returns. Every ``poll_interval`` seconds of real time (≤ 5 ms) the thread also polls the
    servos (present values, the errors they raise, watchdogs), which run on their own clocks.

    Baud rate: where the port has a line rate (a pty's :meth:`~hubotd.sim_backend.serial_links.
    PtyPort.line_baudrate`, the rate the client set), it is read as each chunk of input
    arrives, and only the servos whose Baud Rate register matches it hear the packets in that
    chunk: the others neither act nor answer, as servos at another rate see only noise on a
    real bus (counted in ``stats.unheard`` when nobody hears). A servo's reply to a write of
    its own Baud Rate still goes out (the firmware answers before it switches), and from the
    next packet on it listens at the new rate. A port with no line rate (an in-memory end, or
    :meth:`process`) reaches every servo whatever its register says.

    Output faults, decided by a seeded RNG so a run is reproducible:
    ``corrupt_rate`` (per reply, one byte after the header XOR-ed with a random non-zero value;
    the header and LEN are spared so each corruption is exactly one CRC error at the master),
    ``drop_rate`` (per reply, not sent), ``garbage_rate`` (per reply, 1-8 random bytes, never
    0xFF so they cannot fake a header, sent before it). Input fault: ``rx_drop_rate`` (per
    instruction packet, lost as if never received). The rates can be changed while running.

    :meth:`process` does the same work synchronously without a thread or port;
    :meth:`start_inline` serves an in-memory port without a thread: each packet the master
    writes is handled in the master's own thread before its write returns (lockstep: the reply
    is read at once, no thread hand-over, no wait). Inline, return delays are not slept (they
    are bus timing, and lockstep time only moves with the control cycles) and there is no
    periodic poll: the watchdogs are checked at every packet, the present values at every read
    (the lockstep cycle reads every servo once). The master's thread then never
    blocks on the bus: other threads that emulate beside it get the GIL only when Python forces
    a switch, which is why the lockstep twin has none (its CAN link is inline too).
    """

    _stats: BusStats

    def __init__(
        self,
        port: BytePort,
        servos: Iterable[EmulatedServo],
        *,
        fault_rng_seed: int = 0,
        corrupt_rate: float = 0.0,
        drop_rate: float = 0.0,
        garbage_rate: float = 0.0,
        rx_drop_rate: float = 0.0,
        poll_interval: float = 0.002,
        honour_return_delay: bool = True,
        sleep: Callable[[float], None] = time.sleep,
        name: str = "dxl-bus-emulator",
    ) -> None:
        super().__init__(
            port, servos, poll_interval=poll_interval, honour_return_delay=honour_return_delay,
            sleep=sleep, name=name,
        )  # fmt: skip
        self.corrupt_rate = corrupt_rate
        self.drop_rate = drop_rate
        self.garbage_rate = garbage_rate
        self.rx_drop_rate = rx_drop_rate
        self._rng = random.Random(fault_rng_seed)
        self._parser = dx.PacketParser()
        self._stats = BusStats()
        #: The exception that ended the thread (the port closed under it), if any.
        self.error: BaseException | None = None
        #: Called with every valid request before the servos handle it (e.g. to advance a
        #: lockstep simulation clock once per control cycle). Runs on the bus thread.
        self.on_request: Callable[[dx.AnyRequest], None] | None = None

    @property
    def stats(self) -> BusStats:
        """A snapshot of the counters, with the parser's error counts folded in."""
        with self._lock:
            p = self._parser.stats
            return replace(
                self._stats,
                packets=p.packets,
                crc_errors=p.bad_crc,
                bad_length=p.bad_length,
                truncated=p.truncated,
                garbage_bytes=p.garbage_bytes,
            )

    def poll(self) -> None:
        """Poll every servo (watchdogs, temperature) now."""
        with self._lock:
            self._stats.watchdog_polls += 1
            for s in self.servos:
                s.poll()

    # ------------------------------------------------------------------ dispatch

    def _process(self, data: bytes, baud: int | None = None) -> list[tuple[float, bytes]]:
        """Handle the packets in ``data``, received at line rate ``baud`` (None: no rate)."""
        with self._lock:
            out: list[tuple[float, bytes]] = []
            for packet in self._parser.feed(data):
                out += self._dispatch(packet, baud)
            return out

    def _chance(self, rate: float) -> bool:
        # Draw only when the knob is on, so enabling one fault does not shift another's draws.
        return rate > 0 and self._rng.random() < rate

    def reseed(self, seed: int) -> None:
        """Restart the output faults' random stream (a realism profile's seed: the same run)."""
        self._rng = random.Random(seed)

    def _dispatch(self, packet: dx.Packet, baud: int | None = None) -> list[tuple[float, bytes]]:
        stats = self._stats
        if isinstance(packet, dx.StatusPacket):
            stats.status_packets += 1
            return []
        stats.instructions += 1
        hearing = self.servos
        if baud is not None:
            hearing = [s for s in hearing if s.baudrate == baud]
            if not hearing:
                # Noise to every servo: nothing acts, not even the lockstep hook (no servo took
                # it for a control cycle).
                stats.unheard += 1
                return []
        if self._chance(self.rx_drop_rate):
            stats.rx_dropped += 1
            return []
        try:
            request = dx.parse_request(packet)
        except ProtocolError:
            request = None
        if request is not None and self.on_request is not None:
            # Before the servos see it: a lockstep clock advances here, once per bus cycle.
            self.on_request(request)
        # A watchdog that expired before this packet arrived has tripped by now. Present values
        # and the errors they raise (overheating, voltage) are refreshed by each read itself
        # and by the periodic poll: refreshing all of them here too was most of the emulator's
        # time (docs/twin.md, "The emulator's share").
        for s in self.servos:
            s.check_watchdog()
        try:
            if request is None:
                request = dx.parse_request(packet)  # raises again, with the reason
        except ProtocolError as exc:
            stats.invalid_requests += 1
            number = E.INSTRUCTION if isinstance(exc, UnknownCommandError) else E.DATA_LENGTH
            replies = [(s.return_delay, r) for s in hearing for r in s.reject(packet, number)]
        else:
            replies = self._route(request, hearing)
        return self._damage(replies)

    @staticmethod
    def _with_id(dxl_id: int, servos: Sequence[EmulatedServo]) -> list[EmulatedServo]:
        return [s for s in servos if s.id == dxl_id]

    @staticmethod
    def _by_id(servos: Sequence[EmulatedServo]) -> dict[int, list[EmulatedServo]]:
        by_id: dict[int, list[EmulatedServo]] = {}
        for s in servos:
            by_id.setdefault(s.id, []).append(s)
        return by_id

    @staticmethod
    def _sync_write(req: dx.SyncWrite, servos: Sequence[EmulatedServo]) -> None:
        """Sync Write, the cyclic goal write: each addressed servo's chunks, in the order sent.

        The same effects as handing the request to every servo (``EmulatedServo.handle``), which
        scans the whole packet once per servo; here it is read once.
        """
        chunks: dict[int, list[bytes]] = {}
        for dxl_id, chunk in req.data:
            chunks.setdefault(dxl_id, []).append(chunk)
        for s in servos:
            mine = chunks.get(s.id)
            if mine:
                s.sync_write(req.address, mine)

    def _route(
        self, req: dx.AnyRequest, servos: Sequence[EmulatedServo]
    ) -> list[tuple[float, bytes]]:
        """The replies of ``servos`` (those that heard it) to ``req``, with their delays."""
        out: list[tuple[float, bytes]] = []
        if isinstance(req, dx.SyncWrite) and all(s.fast_paths for s in servos):
            self._sync_write(req, servos)
            return out

        def run(servo: EmulatedServo, request: dx.AnyRequest) -> None:
            out.extend((servo.return_delay, r) for r in servo.handle(request))

        if isinstance(req, dx.SyncRead) and req.fast:
            return self._fast_reply([(i, req.address, req.length) for i in req.ids], servos)
        if isinstance(req, dx.BulkRead) and req.fast:
            return self._fast_reply(list(req.entries), servos)
        if isinstance(req, dx.Ping) and req.id == dx.BROADCAST_ID:
            for s in sorted(servos, key=lambda s: s.id):
                run(s, req)
        elif isinstance(req, dx.SyncRead):
            for dxl_id in req.ids:  # each servo answers in the order listed
                for s in self._with_id(dxl_id, servos):
                    run(s, dx.SyncRead(req.address, req.length, (dxl_id,)))
        elif isinstance(req, dx.BulkRead):
            for entry in req.entries:
                for s in self._with_id(entry[0], servos):
                    run(s, dx.BulkRead((entry,)))
        else:
            for s in servos:
                run(s, req)
        return out

    def _fast_reply(
        self, slots: Sequence[tuple[int, int, int]], hearing: Sequence[EmulatedServo]
    ) -> list[tuple[float, bytes]]:
        """One packet for a Fast Sync/Bulk Read: the listed servos' slots, in the listed order.

        Emulator choice: on a real bus each servo appends its slot after the previous one, so
        when a listed servo does not answer, the packet stops before its slot (the master sees
        a truncated reply and times out); if the first one is missing nothing is sent.
        """
        entries: list[dx.FastStatusEntry] = []
        missing_at: int | None = None
        delay = 0.0
        by_id = self._by_id(hearing)
        for index, (dxl_id, address, length) in enumerate(slots):
            servos = by_id.get(dxl_id, [])
            entry = servos[0].fast_read_entry(address, length) if servos else None
            for extra in servos[1:]:
                extra.fast_read_entry(address, length)  # duplicates hear it too
            if entry is None:
                missing_at = index if missing_at is None else missing_at
                entry = dx.FastStatusEntry(dxl_id if dxl_id <= dx.MAX_ID else 0, 0, bytes(length))
            elif index == 0:
                delay = servos[0].return_delay
            entries.append(entry)
        if not entries or missing_at == 0:
            return []
        packet = dx.encode_fast_status(entries)
        if missing_at is not None:
            cut = 8 + sum(len(e.data) + 4 for e in entries[:missing_at])
            packet = packet[:cut]
        return [(delay, packet)]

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
                # Index 4 is the id; 7.. is instruction, error, params, CRC. Spare header + LEN.
                index = rng.choice([4, *range(7, len(raw))])
                raw[index] ^= rng.randrange(1, 256)
                packet = bytes(raw)
                stats.replies_corrupted += 1
            if self._chance(self.garbage_rate):
                garbage = bytes(rng.randrange(0xFF) for _ in range(rng.randint(1, 8)))
                stats.garbage_insertions += 1
                stats.garbage_inserted_bytes += len(garbage)
                packet = garbage + packet
            out.append((delay, packet))
        return out


__all__ = ["BusStats", "DynamixelBusEmulator", "EmulatedServo", "OperatingMode"]
