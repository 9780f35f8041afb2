"""ODrive CANSimple (firmware 0.6.x) frame codec: arbitration ids, named values and payloads.

This module turns typed message values into :class:`Frame` values and back, for the ODrive
CANSimple protocol on 11-bit standard CAN ids (``arb_id = node_id << 5 | cmd_id``). It is shared
by the ODrive bus driver (``drivers/``) and the emulated ODrive of the twin (``sim_backend/``), so
both read and write exactly the same bytes.

It is pure: stdlib only, no python-can, no I/O, no threads. :class:`Frame` is a plain value object;
drivers convert it to and from ``can.Message``.

Units follow the wire: positions in rev, velocities in rev/s, torques in Nm, currents in A,
voltages in V, temperatures in degrees C and powers in W. All payloads are little-endian and floats
are IEEE-754 binary32, so a Python float that is sent comes back rounded to single precision. NaN
and infinities are valid floats on the wire and are passed through untouched.

Every error is a :class:`~hubotd.protocol.errors.ProtocolError` subclass: :func:`decode` never
raises anything else, whatever frame it is given.

Frame lengths: :func:`encode` always writes each message's full length (:attr:`Message.dlc`,
the DBC's). :func:`decode` reads frames as the firmware does (see :data:`MIN_DLC`): a command
frame may be shorter than that, down to the bytes of the fields the command cannot do without,
and the bytes it leaves out read as zero, because the firmware unpacks every command from an
8-byte buffer that starts zeroed (ODrive's own CAN guide sends Set_Axis_State as 4 bytes); bytes
beyond a command's fields are ignored, and an empty data frame of a Get_* message asks for it,
like an RTR frame. A frame too short for its command raises :class:`ShortFrameError`, and
:func:`decode_error_kind` names each kind of refusal for the counters of drivers and emulators.

Firmware 0.5.x (ODrive v3.6) uses a different command table (0x03-0x06, 0x0A, 0x10, 0x15, 0x19,
0x1C, 0x1D differ) and a different heartbeat layout; it is not supported here, except that the
0.5 empty (DLC 0) form of Reboot and Clear_Errors decodes, as the short-frame rule gives anyway.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum, IntFlag
from typing import ClassVar, Self, TypeVar

from hubotd.protocol.errors import (
    LengthError,
    NodeIdError,
    ParameterError,
    ProtocolError,
    UnknownCommandError,
)

__all__ = [
    "ARBITRATION_ID_MAX",
    "CAN_DLC_MAX",
    "CMD_ID_MAX",
    "INPUT_POS_FF_SCALE",
    "MESSAGE_TYPES",
    "MIN_DLC",
    "NODE_ID_MAX",
    "QUERYABLE_COMMANDS",
    "UNADDRESSED_NODE_ID",
    "Address",
    "AxisError",
    "AxisState",
    "BusVoltageCurrent",
    "ClearErrors",
    "Command",
    "ControlMode",
    "EncoderEstimates",
    "EnterDfu",
    "Estop",
    "Frame",
    "GetError",
    "Heartbeat",
    "InputMode",
    "Iq",
    "Message",
    "Powers",
    "ProcedureResult",
    "Query",
    "Reboot",
    "RebootAction",
    "RxSdo",
    "SdoOpcode",
    "SetAbsolutePosition",
    "SetAxisState",
    "SetControllerMode",
    "SetInputPos",
    "SetInputTorque",
    "SetInputVel",
    "SetLimits",
    "SetPosGain",
    "SetTrajAccelLimits",
    "SetTrajInertia",
    "SetTrajVelLimit",
    "SetVelGains",
    "ShortFrameError",
    "Temperature",
    "Torques",
    "TxSdo",
    "Version",
    "arbitration_id",
    "decode",
    "decode_error_kind",
    "describe_errors",
    "encode",
    "is_query",
    "query",
    "split_arbitration_id",
]

NODE_ID_MAX = 0x3F
"""Highest node id of the 11-bit scheme (6 bits)."""

UNADDRESSED_NODE_ID = 0x3F
"""Firmware 0.6: an ODrive with node id 0x3F is "unaddressed"; see :class:`Address`."""

CMD_ID_MAX = 0x1F
"""Highest command id (5 bits)."""

ARBITRATION_ID_MAX = 0x7FF
"""Highest 11-bit standard CAN id. Extended (29-bit) ids are not supported."""

CAN_DLC_MAX = 8
"""Classic CAN carries at most 8 data bytes."""

INPUT_POS_FF_SCALE = 0.001
"""Set_Input_Pos sends vel_ff and torque_ff as int16 counts of 0.001 rev/s and 0.001 Nm.

This matches the firmware defaults ``input_vel_scale = input_torque_scale = 1000``; an ODrive
configured with other scales would read these fields differently.
"""
_FF_COUNTS_PER_UNIT = 1000  # 1 / INPUT_POS_FF_SCALE, kept exact so 1.234 -> 1234 without drift
_I16_MIN = -0x8000
_I16_MAX = 0x7FFF


# --------------------------------------------------------------------------------------------
# Command ids and named values
# --------------------------------------------------------------------------------------------


class Command(IntEnum):
    """CANSimple command ids of firmware 0.6.x (0x08, 0x0A, 0x10 and 0x1E are unassigned)."""

    GET_VERSION = 0x00
    HEARTBEAT = 0x01
    ESTOP = 0x02
    GET_ERROR = 0x03
    RX_SDO = 0x04
    TX_SDO = 0x05
    ADDRESS = 0x06
    SET_AXIS_STATE = 0x07
    GET_ENCODER_ESTIMATES = 0x09
    SET_CONTROLLER_MODE = 0x0B
    SET_INPUT_POS = 0x0C
    SET_INPUT_VEL = 0x0D
    SET_INPUT_TORQUE = 0x0E
    SET_LIMITS = 0x0F
    SET_TRAJ_VEL_LIMIT = 0x11
    SET_TRAJ_ACCEL_LIMITS = 0x12
    SET_TRAJ_INERTIA = 0x13
    GET_IQ = 0x14
    GET_TEMPERATURE = 0x15
    REBOOT = 0x16
    GET_BUS_VOLTAGE_CURRENT = 0x17
    CLEAR_ERRORS = 0x18
    SET_ABSOLUTE_POSITION = 0x19
    SET_POS_GAIN = 0x1A
    SET_VEL_GAINS = 0x1B
    GET_TORQUES = 0x1C
    GET_POWERS = 0x1D
    ENTER_DFU_MODE = 0x1F


QUERYABLE_COMMANDS: frozenset[Command] = frozenset(
    {
        Command.GET_VERSION,
        Command.HEARTBEAT,
        Command.GET_ERROR,
        Command.ADDRESS,
        Command.GET_ENCODER_ESTIMATES,
        Command.GET_IQ,
        Command.GET_TEMPERATURE,
        Command.GET_BUS_VOLTAGE_CURRENT,
        Command.GET_TORQUES,
        Command.GET_POWERS,
    }
)
"""Commands an ODrive sends and that a master may request with an RTR frame (:func:`query`)."""

# Ids that 0.6 leaves unassigned but 0.5 used, to make the error message more helpful.
_LEGACY_05_NAMES: dict[int, str] = {
    0x0A: "Get_Encoder_Count",
    0x10: "Start_Anticogging",
}


class AxisState(IntEnum):
    """``ODrive.Axis.AxisState`` (Heartbeat byte 4, Set_Axis_State)."""

    UNDEFINED = 0
    IDLE = 1
    STARTUP_SEQUENCE = 2
    FULL_CALIBRATION_SEQUENCE = 3
    MOTOR_CALIBRATION = 4
    ENCODER_INDEX_SEARCH = 6
    ENCODER_OFFSET_CALIBRATION = 7
    CLOSED_LOOP_CONTROL = 8
    LOCKIN_SPIN = 9
    ENCODER_DIR_FIND = 10
    HOMING = 11
    ENCODER_HALL_POLARITY_CALIBRATION = 12
    ENCODER_HALL_PHASE_CALIBRATION = 13
    ANTICOGGING_CALIBRATION = 14


class ControlMode(IntEnum):
    """``ODrive.Controller.ControlMode`` (Set_Controller_Mode bytes 0-3)."""

    VOLTAGE = 0
    TORQUE = 1
    VELOCITY = 2
    POSITION = 3


class InputMode(IntEnum):
    """``ODrive.Controller.InputMode`` (Set_Controller_Mode bytes 4-7)."""

    INACTIVE = 0
    PASSTHROUGH = 1
    VEL_RAMP = 2
    POS_FILTER = 3
    MIX_CHANNELS = 4
    TRAP_TRAJ = 5
    TORQUE_RAMP = 6
    MIRROR = 7
    TUNING = 8


class ProcedureResult(IntEnum):
    """``ODrive.ProcedureResult`` (Heartbeat byte 5): outcome of the last procedure."""

    SUCCESS = 0
    BUSY = 1
    CANCELLED = 2
    DISARMED = 3
    NO_RESPONSE = 4
    POLE_PAIR_CPR_MISMATCH = 5
    PHASE_RESISTANCE_OUT_OF_RANGE = 6
    PHASE_INDUCTANCE_OUT_OF_RANGE = 7
    UNBALANCED_PHASES = 8
    INVALID_MOTOR_TYPE = 9
    ILLEGAL_HALL_STATE = 10
    TIMEOUT = 11
    HOMING_WITHOUT_ENDSTOP = 12
    INVALID_STATE = 13
    NOT_CALIBRATED = 14
    NOT_CONVERGING = 15


class RebootAction(IntEnum):
    """Reboot byte 0 (firmware 0.6). SAVE/ERASE_CONFIGURATION require the axis to be IDLE."""

    REBOOT = 0
    SAVE_CONFIGURATION = 1
    ERASE_CONFIGURATION = 2
    ENTER_DFU = 3


class SdoOpcode(IntEnum):
    """RxSdo byte 0."""

    READ = 0
    WRITE = 1


class AxisError(IntFlag):
    """``ODrive.Error`` bits of firmware 0.6 (Heartbeat Axis_Error, Get_Error fields)."""

    INITIALIZING = 0x1
    SYSTEM_LEVEL = 0x2
    TIMING_ERROR = 0x4
    MISSING_ESTIMATE = 0x8
    BAD_CONFIG = 0x10
    DRV_FAULT = 0x20
    MISSING_INPUT = 0x40
    DC_BUS_OVER_VOLTAGE = 0x100
    DC_BUS_UNDER_VOLTAGE = 0x200
    DC_BUS_OVER_CURRENT = 0x400
    DC_BUS_OVER_REGEN_CURRENT = 0x800
    CURRENT_LIMIT_VIOLATION = 0x1000
    MOTOR_OVER_TEMP = 0x2000
    INVERTER_OVER_TEMP = 0x4000
    VELOCITY_LIMIT_VIOLATION = 0x8000
    POSITION_LIMIT_VIOLATION = 0x10000
    WATCHDOG_TIMER_EXPIRED = 0x1000000
    ESTOP_REQUESTED = 0x2000000
    SPINOUT_DETECTED = 0x4000000
    BRAKE_RESISTOR_DISARMED = 0x8000000
    THERMISTOR_DISCONNECTED = 0x10000000
    CALIBRATION_ERROR = 0x40000000


_AXIS_ERROR_NAMES: dict[int, str] = {
    member.value: member.name for member in AxisError if member.name
}


def describe_errors(bits: int) -> list[str]:
    """Names of the :class:`AxisError` bits set in ``bits``, lowest bit first.

    Bits that firmware 0.6 does not define are given as hex, e.g. ``"0x00000080"``.
    """
    if isinstance(bits, bool) or not isinstance(bits, int) or bits < 0:
        raise ParameterError(f"error bits must be a non-negative integer, got {bits!r}")
    names: list[str] = []
    for position in range(bits.bit_length()):
        bit = 1 << position
        if bits & bit:
            names.append(_AXIS_ERROR_NAMES.get(bit, f"0x{bit:08X}"))
    return names


_E = TypeVar("_E", bound=IntEnum)


def _enum_or_int(enum_cls: type[_E], value: int) -> _E | int:
    """``enum_cls(value)`` if that value has a name, else the plain int (never raises)."""
    try:
        return enum_cls(value)
    except ValueError:
        return value


# --------------------------------------------------------------------------------------------
# Arbitration ids
# --------------------------------------------------------------------------------------------

# Note: node 0's Get_Version (cmd 0x00) is arbitration id 0x000, the same id as the CANopen NMT
# command, and node 0x38's Get_Version is 0x700 (CANopen heartbeat of node 0). Node ids with
# n % 4 != 0 never collide with CANopen nodes 1-31. A frame with id 0x000 on a mixed bus is
# therefore ambiguous; this codec always reads it as CANSimple.


def _check_node_id(node_id: int) -> None:
    if isinstance(node_id, bool) or not isinstance(node_id, int) or not 0 <= node_id <= NODE_ID_MAX:
        raise NodeIdError(
            f"CANSimple node id must be an integer in 0..{NODE_ID_MAX}, got {node_id!r}"
        )


def arbitration_id(node_id: int, cmd_id: int) -> int:
    """The 11-bit CAN id ``node_id << 5 | cmd_id`` (node 1, cmd 0x0C -> 0x2C).

    Any 5-bit ``cmd_id`` is accepted here, assigned or not; :func:`decode` judges the table.
    """
    _check_node_id(node_id)
    if isinstance(cmd_id, bool) or not isinstance(cmd_id, int) or not 0 <= cmd_id <= CMD_ID_MAX:
        raise ParameterError(
            f"CANSimple command id must be an integer in 0..0x{CMD_ID_MAX:02X}, got {cmd_id!r}"
        )
    return node_id << 5 | cmd_id


def split_arbitration_id(arb_id: int) -> tuple[int, int]:
    """``(node_id, cmd_id)`` of an 11-bit CAN id.

    Raises :class:`NodeIdError` for ids outside 0..0x7FF: their node field would not fit 6 bits
    (29-bit extended ids are not supported).
    """
    if isinstance(arb_id, bool) or not isinstance(arb_id, int):
        raise ParameterError(f"arbitration id must be an integer, got {arb_id!r}")
    if not 0 <= arb_id <= ARBITRATION_ID_MAX:
        raise NodeIdError(
            f"arbitration id {arb_id:#x} is not an 11-bit standard id"
            f" (0..0x{ARBITRATION_ID_MAX:X}); its node field {arb_id >> 5} exceeds {NODE_ID_MAX}"
        )
    return arb_id >> 5, arb_id & CMD_ID_MAX


# --------------------------------------------------------------------------------------------
# Frame
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Frame:
    """One classic CAN frame with an 11-bit id, independent of python-can.

    ``dlc`` defaults to ``len(data)``; for an RTR frame (``is_remote``) it is the requested DLC and
    ``data`` is empty. ``data`` given as bytearray/memoryview is stored as bytes.
    """

    arbitration_id: int
    data: bytes = b""
    is_remote: bool = False
    dlc: int | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.data, bytes):
            object.__setattr__(self, "data", bytes(self.data))
        if self.dlc is None:
            object.__setattr__(self, "dlc", len(self.data))


# --------------------------------------------------------------------------------------------
# Messages
# --------------------------------------------------------------------------------------------


class Message:
    """Base of every CANSimple payload value. Each subclass knows its command and its DLC."""

    __slots__ = ()

    command: ClassVar[Command]
    dlc: ClassVar[int]
    _struct: ClassVar[struct.Struct]

    def payload(self) -> bytes:
        """The frame's data: ``dlc`` bytes. ParameterError for a value out of its range."""
        data = self._pack()
        if len(data) != self.dlc:  # pragma: no cover - guards the table above
            raise LengthError(f"{self.command.name} encoded to {len(data)} bytes, not {self.dlc}")
        return data

    def _pack(self) -> bytes:
        raise NotImplementedError

    @classmethod
    def _unpack(cls, data: bytes) -> Self:
        raise NotImplementedError

    def _packed(self, *values: object) -> bytes:
        """``self._struct.pack(*values)`` with range/type problems reported as ParameterError."""
        try:
            return self._struct.pack(*values)
        except (struct.error, OverflowError, TypeError) as exc:
            raise ParameterError(f"cannot encode {self!r} as {self.command.name}: {exc}") from exc


def _to_i16_counts(message: Message, name: str, value: float) -> int:
    """Scale a Set_Input_Pos feed-forward term to int16 counts of INPUT_POS_FF_SCALE."""
    try:
        counts = round(value * _FF_COUNTS_PER_UNIT)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ParameterError(
            f"{message.command.name} {name}={value!r} cannot be scaled: {exc}"
        ) from exc
    if not _I16_MIN <= counts <= _I16_MAX:
        raise ParameterError(
            f"{message.command.name} {name}={value!r} scales to {counts} counts of"
            f" {INPUT_POS_FF_SCALE}, outside int16 {_I16_MIN}..{_I16_MAX}"
        )
    return counts


def _check_sdo_value(message: Message, value: bytes) -> bytes:
    if not isinstance(value, bytes | bytearray | memoryview) or len(value) != 4:
        raise ParameterError(
            f"{message.command.name} value must be exactly 4 bytes (little-endian), got {value!r}"
        )
    return bytes(value)


@dataclass(frozen=True, slots=True)
class Version(Message):
    """Get_Version (0x00, ODrive->): protocol, hardware and firmware version bytes."""

    command: ClassVar[Command] = Command.GET_VERSION
    dlc: ClassVar[int] = 8
    _struct: ClassVar[struct.Struct] = struct.Struct("<8B")

    protocol_version: int
    hw_major: int
    hw_minor: int
    hw_variant: int
    fw_major: int
    fw_minor: int
    fw_revision: int
    fw_unreleased: int

    def _pack(self) -> bytes:
        return self._packed(
            self.protocol_version,
            self.hw_major,
            self.hw_minor,
            self.hw_variant,
            self.fw_major,
            self.fw_minor,
            self.fw_revision,
            self.fw_unreleased,
        )

    @classmethod
    def _unpack(cls, data: bytes) -> Self:
        return cls(*cls._struct.unpack(data))


@dataclass(frozen=True, slots=True)
class Heartbeat(Message):
    """Heartbeat (0x01, ODrive->, cyclic 100 ms by default).

    Byte 0-3 axis_error (u32, :class:`AxisError` bits), byte 4 axis_state, byte 5 procedure_result,
    byte 6 bit 0 trajectory_done; byte 7 reserved.
    """

    command: ClassVar[Command] = Command.HEARTBEAT
    dlc: ClassVar[int] = 8
    _struct: ClassVar[struct.Struct] = struct.Struct("<IBBBx")

    axis_error: int
    axis_state: AxisState | int
    procedure_result: ProcedureResult | int
    trajectory_done: bool

    def _pack(self) -> bytes:
        flags = 1 if self.trajectory_done else 0
        return self._packed(self.axis_error, self.axis_state, self.procedure_result, flags)

    @classmethod
    def _unpack(cls, data: bytes) -> Self:
        axis_error, state, result, flags = cls._struct.unpack(data)
        return cls(
            axis_error,
            _enum_or_int(AxisState, state),
            _enum_or_int(ProcedureResult, result),
            bool(flags & 0x01),
        )


@dataclass(frozen=True, slots=True)
class Estop(Message):
    """Estop (0x02, ->ODrive): disarm the axis with ESTOP_REQUESTED. No payload."""

    command: ClassVar[Command] = Command.ESTOP
    dlc: ClassVar[int] = 0
    _struct: ClassVar[struct.Struct] = struct.Struct("<")

    def _pack(self) -> bytes:
        return b""

    @classmethod
    def _unpack(cls, data: bytes) -> Self:
        return cls()


@dataclass(frozen=True, slots=True)
class GetError(Message):
    """Get_Error (0x03, ODrive->): active error bits and the bits that disarmed the axis."""

    command: ClassVar[Command] = Command.GET_ERROR
    dlc: ClassVar[int] = 8
    _struct: ClassVar[struct.Struct] = struct.Struct("<II")

    active_errors: int
    disarm_reason: int

    def _pack(self) -> bytes:
        return self._packed(self.active_errors, self.disarm_reason)

    @classmethod
    def _unpack(cls, data: bytes) -> Self:
        return cls(*cls._struct.unpack(data))


@dataclass(frozen=True, slots=True)
class RxSdo(Message):
    """RxSdo (0x04, ->ODrive): read or write an endpoint of ``flat_endpoints.json``.

    ``value`` is the endpoint's value as 4 raw little-endian bytes; its type (float, uint32, ...)
    comes from the endpoint table, which this codec does not know. Byte 3 is reserved.
    """

    command: ClassVar[Command] = Command.RX_SDO
    dlc: ClassVar[int] = 8
    _struct: ClassVar[struct.Struct] = struct.Struct("<BHx4s")

    opcode: SdoOpcode | int
    endpoint_id: int
    value: bytes = b"\x00\x00\x00\x00"

    def _pack(self) -> bytes:
        return self._packed(self.opcode, self.endpoint_id, _check_sdo_value(self, self.value))

    @classmethod
    def _unpack(cls, data: bytes) -> Self:
        opcode, endpoint_id, value = cls._struct.unpack(data)
        return cls(_enum_or_int(SdoOpcode, opcode), endpoint_id, value)


@dataclass(frozen=True, slots=True)
class TxSdo(Message):
    """TxSdo (0x05, ODrive->): the answer to an RxSdo read (and to writes on fw >= 0.6.11).

    Bytes 0 and 3 are reserved.
    """

    command: ClassVar[Command] = Command.TX_SDO
    dlc: ClassVar[int] = 8
    _struct: ClassVar[struct.Struct] = struct.Struct("<xHx4s")

    endpoint_id: int
    value: bytes

    def _pack(self) -> bytes:
        return self._packed(self.endpoint_id, _check_sdo_value(self, self.value))

    @classmethod
    def _unpack(cls, data: bytes) -> Self:
        return cls(*cls._struct.unpack(data))


@dataclass(frozen=True, slots=True)
class Address(Message):
    """Address (0x06, both ways): node id and 48-bit serial number, for discovery/assignment.

    An ODrive answers an Address query (RTR, or an empty data frame, both decoded as
    ``Query(Command.ADDRESS)``) with its node id and serial number; a master sends this message
    to give the ODrive with that serial number a new node id. Node id 0x3F means unaddressed.
    """

    command: ClassVar[Command] = Command.ADDRESS
    dlc: ClassVar[int] = 8
    _struct: ClassVar[struct.Struct] = struct.Struct("<BIHx")  # u8, then u48 as u32 + u16

    node_id: int
    serial_number: int

    def _pack(self) -> bytes:
        _check_node_id(self.node_id)
        serial = self.serial_number
        if isinstance(serial, bool) or not isinstance(serial, int) or not 0 <= serial < 1 << 48:
            raise ParameterError(
                f"{self.command.name} serial_number must be a 48-bit unsigned integer, got"
                f" {serial!r}"
            )
        return self._packed(self.node_id, serial & 0xFFFFFFFF, serial >> 32)

    @classmethod
    def _unpack(cls, data: bytes) -> Self:
        node_id, serial_low, serial_high = cls._struct.unpack(data)
        _check_node_id(node_id)
        return cls(node_id, serial_high << 32 | serial_low)


@dataclass(frozen=True, slots=True)
class SetAxisState(Message):
    """Set_Axis_State (0x07, ->ODrive): request an :class:`AxisState` (u32)."""

    command: ClassVar[Command] = Command.SET_AXIS_STATE
    dlc: ClassVar[int] = 8
    _struct: ClassVar[struct.Struct] = struct.Struct("<I4x")

    requested_state: AxisState | int

    def _pack(self) -> bytes:
        return self._packed(self.requested_state)

    @classmethod
    def _unpack(cls, data: bytes) -> Self:
        (state,) = cls._struct.unpack(data)
        return cls(_enum_or_int(AxisState, state))


@dataclass(frozen=True, slots=True)
class EncoderEstimates(Message):
    """Get_Encoder_Estimates (0x09, ODrive->, cyclic 10 ms by default): pos [rev], vel [rev/s]."""

    command: ClassVar[Command] = Command.GET_ENCODER_ESTIMATES
    dlc: ClassVar[int] = 8
    _struct: ClassVar[struct.Struct] = struct.Struct("<ff")

    pos: float
    vel: float

    def _pack(self) -> bytes:
        return self._packed(self.pos, self.vel)

    @classmethod
    def _unpack(cls, data: bytes) -> Self:
        return cls(*cls._struct.unpack(data))


@dataclass(frozen=True, slots=True)
class SetControllerMode(Message):
    """Set_Controller_Mode (0x0B, ->ODrive): control mode u32 and input mode u32."""

    command: ClassVar[Command] = Command.SET_CONTROLLER_MODE
    dlc: ClassVar[int] = 8
    _struct: ClassVar[struct.Struct] = struct.Struct("<II")

    control_mode: ControlMode | int
    input_mode: InputMode | int

    def _pack(self) -> bytes:
        return self._packed(self.control_mode, self.input_mode)

    @classmethod
    def _unpack(cls, data: bytes) -> Self:
        control_mode, input_mode = cls._struct.unpack(data)
        return cls(_enum_or_int(ControlMode, control_mode), _enum_or_int(InputMode, input_mode))


@dataclass(frozen=True, slots=True)
class SetInputPos(Message):
    """Set_Input_Pos (0x0C, ->ODrive): pos f32 [rev], vel_ff [rev/s] and torque_ff [Nm].

    The feed-forward terms travel as int16 counts of :data:`INPUT_POS_FF_SCALE` (0.001), so they
    are limited to +-32.767 and rounded to the nearest 0.001; values that do not fit raise
    :class:`ParameterError` on encode.
    """

    command: ClassVar[Command] = Command.SET_INPUT_POS
    dlc: ClassVar[int] = 8
    _struct: ClassVar[struct.Struct] = struct.Struct("<fhh")

    pos: float
    vel_ff: float = 0.0
    torque_ff: float = 0.0

    def _pack(self) -> bytes:
        vel_counts = _to_i16_counts(self, "vel_ff", self.vel_ff)
        torque_counts = _to_i16_counts(self, "torque_ff", self.torque_ff)
        return self._packed(self.pos, vel_counts, torque_counts)

    @classmethod
    def _unpack(cls, data: bytes) -> Self:
        pos, vel_counts, torque_counts = cls._struct.unpack(data)
        return cls(pos, vel_counts / _FF_COUNTS_PER_UNIT, torque_counts / _FF_COUNTS_PER_UNIT)


@dataclass(frozen=True, slots=True)
class SetInputVel(Message):
    """Set_Input_Vel (0x0D, ->ODrive): vel f32 [rev/s], torque_ff f32 [Nm]."""

    command: ClassVar[Command] = Command.SET_INPUT_VEL
    dlc: ClassVar[int] = 8
    _struct: ClassVar[struct.Struct] = struct.Struct("<ff")

    vel: float
    torque_ff: float = 0.0

    def _pack(self) -> bytes:
        return self._packed(self.vel, self.torque_ff)

    @classmethod
    def _unpack(cls, data: bytes) -> Self:
        return cls(*cls._struct.unpack(data))


@dataclass(frozen=True, slots=True)
class SetInputTorque(Message):
    """Set_Input_Torque (0x0E, ->ODrive): torque f32 [Nm]."""

    command: ClassVar[Command] = Command.SET_INPUT_TORQUE
    dlc: ClassVar[int] = 8
    _struct: ClassVar[struct.Struct] = struct.Struct("<f4x")

    torque: float

    def _pack(self) -> bytes:
        return self._packed(self.torque)

    @classmethod
    def _unpack(cls, data: bytes) -> Self:
        return cls(*cls._struct.unpack(data))


@dataclass(frozen=True, slots=True)
class SetLimits(Message):
    """Set_Limits (0x0F, ->ODrive): velocity_limit f32 [rev/s], current_limit f32 [A]."""

    command: ClassVar[Command] = Command.SET_LIMITS
    dlc: ClassVar[int] = 8
    _struct: ClassVar[struct.Struct] = struct.Struct("<ff")

    velocity_limit: float
    current_limit: float

    def _pack(self) -> bytes:
        return self._packed(self.velocity_limit, self.current_limit)

    @classmethod
    def _unpack(cls, data: bytes) -> Self:
        return cls(*cls._struct.unpack(data))


@dataclass(frozen=True, slots=True)
class SetTrajVelLimit(Message):
    """Set_Traj_Vel_Limit (0x11, ->ODrive): trap_traj vel_limit f32 [rev/s]."""

    command: ClassVar[Command] = Command.SET_TRAJ_VEL_LIMIT
    dlc: ClassVar[int] = 8
    _struct: ClassVar[struct.Struct] = struct.Struct("<f4x")

    vel_limit: float

    def _pack(self) -> bytes:
        return self._packed(self.vel_limit)

    @classmethod
    def _unpack(cls, data: bytes) -> Self:
        return cls(*cls._struct.unpack(data))


@dataclass(frozen=True, slots=True)
class SetTrajAccelLimits(Message):
    """Set_Traj_Accel_Limits (0x12, ->ODrive): accel and decel limits f32 [rev/s^2]."""

    command: ClassVar[Command] = Command.SET_TRAJ_ACCEL_LIMITS
    dlc: ClassVar[int] = 8
    _struct: ClassVar[struct.Struct] = struct.Struct("<ff")

    accel: float
    decel: float

    def _pack(self) -> bytes:
        return self._packed(self.accel, self.decel)

    @classmethod
    def _unpack(cls, data: bytes) -> Self:
        return cls(*cls._struct.unpack(data))


@dataclass(frozen=True, slots=True)
class SetTrajInertia(Message):
    """Set_Traj_Inertia (0x13, ->ODrive): inertia f32 [Nm/(rev/s^2)]."""

    command: ClassVar[Command] = Command.SET_TRAJ_INERTIA
    dlc: ClassVar[int] = 8
    _struct: ClassVar[struct.Struct] = struct.Struct("<f4x")

    inertia: float

    def _pack(self) -> bytes:
        return self._packed(self.inertia)

    @classmethod
    def _unpack(cls, data: bytes) -> Self:
        return cls(*cls._struct.unpack(data))


@dataclass(frozen=True, slots=True)
class Iq(Message):
    """Get_Iq (0x14, ODrive->): Iq setpoint and measured f32 [A]."""

    command: ClassVar[Command] = Command.GET_IQ
    dlc: ClassVar[int] = 8
    _struct: ClassVar[struct.Struct] = struct.Struct("<ff")

    setpoint: float
    measured: float

    def _pack(self) -> bytes:
        return self._packed(self.setpoint, self.measured)

    @classmethod
    def _unpack(cls, data: bytes) -> Self:
        return cls(*cls._struct.unpack(data))


@dataclass(frozen=True, slots=True)
class Temperature(Message):
    """Get_Temperature (0x15, ODrive->): FET and motor temperature f32 [degrees C]."""

    command: ClassVar[Command] = Command.GET_TEMPERATURE
    dlc: ClassVar[int] = 8
    _struct: ClassVar[struct.Struct] = struct.Struct("<ff")

    fet: float
    motor: float

    def _pack(self) -> bytes:
        return self._packed(self.fet, self.motor)

    @classmethod
    def _unpack(cls, data: bytes) -> Self:
        return cls(*cls._struct.unpack(data))


@dataclass(frozen=True, slots=True)
class Reboot(Message):
    """Reboot (0x16, ->ODrive): byte 0 is a :class:`RebootAction` (DLC 1; DLC 0 in 0.5)."""

    command: ClassVar[Command] = Command.REBOOT
    dlc: ClassVar[int] = 1
    _struct: ClassVar[struct.Struct] = struct.Struct("<B")

    action: RebootAction | int = RebootAction.REBOOT

    def _pack(self) -> bytes:
        return self._packed(self.action)

    @classmethod
    def _unpack(cls, data: bytes) -> Self:
        (action,) = cls._struct.unpack(data)
        return cls(_enum_or_int(RebootAction, action))


@dataclass(frozen=True, slots=True)
class BusVoltageCurrent(Message):
    """Get_Bus_Voltage_Current (0x17, ODrive->): DC bus voltage f32 [V] and current f32 [A]."""

    command: ClassVar[Command] = Command.GET_BUS_VOLTAGE_CURRENT
    dlc: ClassVar[int] = 8
    _struct: ClassVar[struct.Struct] = struct.Struct("<ff")

    voltage: float
    current: float

    def _pack(self) -> bytes:
        return self._packed(self.voltage, self.current)

    @classmethod
    def _unpack(cls, data: bytes) -> Self:
        return cls(*cls._struct.unpack(data))


@dataclass(frozen=True, slots=True)
class ClearErrors(Message):
    """Clear_Errors (0x18, ->ODrive): byte 0 identify (1 = blink the LED) (DLC 1; DLC 0 in 0.5)."""

    command: ClassVar[Command] = Command.CLEAR_ERRORS
    dlc: ClassVar[int] = 1
    _struct: ClassVar[struct.Struct] = struct.Struct("<B")

    identify: bool = False

    def _pack(self) -> bytes:
        return self._packed(1 if self.identify else 0)

    @classmethod
    def _unpack(cls, data: bytes) -> Self:
        (identify,) = cls._struct.unpack(data)
        return cls(identify != 0)


@dataclass(frozen=True, slots=True)
class SetAbsolutePosition(Message):
    """Set_Absolute_Position (0x19, ->ODrive): set the position estimate, pos f32 [rev]."""

    command: ClassVar[Command] = Command.SET_ABSOLUTE_POSITION
    dlc: ClassVar[int] = 8
    _struct: ClassVar[struct.Struct] = struct.Struct("<f4x")

    pos: float

    def _pack(self) -> bytes:
        return self._packed(self.pos)

    @classmethod
    def _unpack(cls, data: bytes) -> Self:
        return cls(*cls._struct.unpack(data))


@dataclass(frozen=True, slots=True)
class SetPosGain(Message):
    """Set_Pos_Gain (0x1A, ->ODrive): pos_gain f32 [(rev/s)/rev]."""

    command: ClassVar[Command] = Command.SET_POS_GAIN
    dlc: ClassVar[int] = 8
    _struct: ClassVar[struct.Struct] = struct.Struct("<f4x")

    pos_gain: float

    def _pack(self) -> bytes:
        return self._packed(self.pos_gain)

    @classmethod
    def _unpack(cls, data: bytes) -> Self:
        return cls(*cls._struct.unpack(data))


@dataclass(frozen=True, slots=True)
class SetVelGains(Message):
    """Set_Vel_Gains (0x1B, ->ODrive): vel_gain f32 [Nm/(rev/s)], vel_integrator_gain f32."""

    command: ClassVar[Command] = Command.SET_VEL_GAINS
    dlc: ClassVar[int] = 8
    _struct: ClassVar[struct.Struct] = struct.Struct("<ff")

    vel_gain: float
    vel_integrator_gain: float

    def _pack(self) -> bytes:
        return self._packed(self.vel_gain, self.vel_integrator_gain)

    @classmethod
    def _unpack(cls, data: bytes) -> Self:
        return cls(*cls._struct.unpack(data))


@dataclass(frozen=True, slots=True)
class Torques(Message):
    """Get_Torques (0x1C, ODrive->): torque target and estimate f32 [Nm]."""

    command: ClassVar[Command] = Command.GET_TORQUES
    dlc: ClassVar[int] = 8
    _struct: ClassVar[struct.Struct] = struct.Struct("<ff")

    target: float
    estimate: float

    def _pack(self) -> bytes:
        return self._packed(self.target, self.estimate)

    @classmethod
    def _unpack(cls, data: bytes) -> Self:
        return cls(*cls._struct.unpack(data))


@dataclass(frozen=True, slots=True)
class Powers(Message):
    """Get_Powers (0x1D, ODrive->): electrical and mechanical power f32 [W]."""

    command: ClassVar[Command] = Command.GET_POWERS
    dlc: ClassVar[int] = 8
    _struct: ClassVar[struct.Struct] = struct.Struct("<ff")

    electrical: float
    mechanical: float

    def _pack(self) -> bytes:
        return self._packed(self.electrical, self.mechanical)

    @classmethod
    def _unpack(cls, data: bytes) -> Self:
        return cls(*cls._struct.unpack(data))


@dataclass(frozen=True, slots=True)
class EnterDfu(Message):
    """Enter_DFU_Mode (0x1F, ->ODrive): no payload."""

    command: ClassVar[Command] = Command.ENTER_DFU_MODE
    dlc: ClassVar[int] = 0
    _struct: ClassVar[struct.Struct] = struct.Struct("<")

    def _pack(self) -> bytes:
        return b""

    @classmethod
    def _unpack(cls, data: bytes) -> Self:
        return cls()


@dataclass(frozen=True, slots=True)
class Query:
    """A master's request for a Get_* message: an RTR frame with the reply's id and DLC."""

    command: Command

    def __post_init__(self) -> None:
        if self.command not in QUERYABLE_COMMANDS:
            raise ParameterError(
                f"{self.command!r} cannot be queried; only ODrive-sent commands can:"
                f" {', '.join(sorted(c.name for c in QUERYABLE_COMMANDS))}"
            )
        object.__setattr__(self, "command", Command(self.command))


MESSAGE_TYPES: dict[Command, type[Message]] = {
    cls.command: cls
    for cls in (
        Version,
        Heartbeat,
        Estop,
        GetError,
        RxSdo,
        TxSdo,
        Address,
        SetAxisState,
        EncoderEstimates,
        SetControllerMode,
        SetInputPos,
        SetInputVel,
        SetInputTorque,
        SetLimits,
        SetTrajVelLimit,
        SetTrajAccelLimits,
        SetTrajInertia,
        Iq,
        Temperature,
        Reboot,
        BusVoltageCurrent,
        ClearErrors,
        SetAbsolutePosition,
        SetPosGain,
        SetVelGains,
        Torques,
        Powers,
        EnterDfu,
    )
}
"""The payload class of every command."""


# --------------------------------------------------------------------------------------------
# Frame lengths
# --------------------------------------------------------------------------------------------

MIN_DLC: dict[Command, int] = {
    # Commands to the ODrive. The firmware reads each field from an 8-byte buffer that starts
    # zeroed, whatever the DLC, so a short frame means what its zero-filled form means. A frame
    # must still carry every field the command cannot do without: a missing one would not read
    # as "unchanged" but as 0, a different command from the one meant (input mode 0 is
    # INACTIVE, a current limit of 0 stops the motor). Fields that may be left out are the ones
    # whose 0 is their neutral value: feed-forward terms, flags, the Reboot action (0 = reboot).
    Command.ESTOP: 0,  # no payload
    Command.RX_SDO: 3,  # opcode u8 and endpoint id u16; a write also needs its value (below)
    Command.ADDRESS: 7,  # node id u8 and the 48-bit serial number; byte 7 is reserved
    Command.SET_AXIS_STATE: 4,  # the requested state, u32 (ODrive's CAN guide sends 4 bytes)
    Command.SET_CONTROLLER_MODE: 8,  # control mode and input mode, both u32, both needed
    Command.SET_INPUT_POS: 4,  # pos f32; vel_ff and torque_ff (i16 each) default to 0
    Command.SET_INPUT_VEL: 4,  # vel f32; torque_ff f32 defaults to 0
    Command.SET_INPUT_TORQUE: 4,  # torque f32
    Command.SET_LIMITS: 8,  # velocity limit and current limit, both needed
    Command.SET_TRAJ_VEL_LIMIT: 4,
    Command.SET_TRAJ_ACCEL_LIMITS: 8,  # accel and decel, both needed
    Command.SET_TRAJ_INERTIA: 4,
    Command.REBOOT: 0,  # the action byte defaults to 0, REBOOT (0.5 sent no byte at all)
    Command.CLEAR_ERRORS: 0,  # the identify byte defaults to 0, no blinking (0.5: no byte)
    Command.SET_ABSOLUTE_POSITION: 4,
    Command.SET_POS_GAIN: 4,
    Command.SET_VEL_GAINS: 8,  # vel gain and vel integrator gain, both needed
    Command.ENTER_DFU_MODE: 0,  # no payload
    # Messages the ODrive sends are always whole on the wire: anything else is damage. An empty
    # data frame of a Get_* message is a request for it (decode() gives a Query), as an RTR is.
    Command.GET_VERSION: 8,
    Command.HEARTBEAT: 8,
    Command.GET_ERROR: 8,
    Command.TX_SDO: 8,
    Command.GET_ENCODER_ESTIMATES: 8,
    Command.GET_IQ: 8,
    Command.GET_TEMPERATURE: 8,
    Command.GET_BUS_VOLTAGE_CURRENT: 8,
    Command.GET_TORQUES: 8,
    Command.GET_POWERS: 8,
}
"""The fewest data bytes :func:`decode` accepts in a data frame of each command.

A command frame from ``MIN_DLC[command]`` up to 8 bytes decodes as its zero-filled form (bytes
beyond the command's :attr:`Message.dlc` are ignored), which is how firmware 0.6 reads it; one
shorter raises :class:`ShortFrameError`. An RxSdo write must also carry at least one byte of its
value (5 bytes): the codec does not know the endpoint's type, and the firmware reads the value's
missing high bytes as zero, as here.
"""

_RX_SDO_WRITE_MIN_DLC = 5
_EMPTY_QUERY_IDS: frozenset[int] = frozenset(int(c) for c in QUERYABLE_COMMANDS)


class ShortFrameError(LengthError):
    """A CANSimple data frame shorter than the fields its command needs (see :data:`MIN_DLC`)."""


def decode_error_kind(exc: ProtocolError) -> str:
    """A short, stable name for what :func:`decode` refused, for per-kind counters.

    ``"short_frame"`` (:class:`ShortFrameError`), ``"unknown_command"`` (a command id not in the
    0.6 table), ``"bad_node_id"`` (an id beyond 11 bits, or an Address naming a node above
    0x3F), ``"bad_length"`` (a DLC beyond 8, a DLC that disagrees with the data, data in an RTR
    frame), ``"bad_frame"`` (anything else, e.g. an RTR for a command the ODrive does not send).
    """
    if isinstance(exc, ShortFrameError):
        return "short_frame"
    if isinstance(exc, UnknownCommandError):
        return "unknown_command"
    if isinstance(exc, NodeIdError):
        return "bad_node_id"
    if isinstance(exc, LengthError):
        return "bad_length"
    return "bad_frame"


# --------------------------------------------------------------------------------------------
# Encode / decode
# --------------------------------------------------------------------------------------------


def query(node_id: int, command: Command) -> Frame:
    """The RTR frame that asks ``node_id`` for a Get_* message (no data, DLC of the reply).

    Raises :class:`ParameterError` for commands the ODrive does not send.
    """
    request = Query(command)
    return Frame(
        arbitration_id(node_id, request.command),
        b"",
        is_remote=True,
        dlc=MESSAGE_TYPES[request.command].dlc,
    )


def encode(node_id: int, message: Message | Query) -> Frame:
    """The frame that carries ``message`` to or from ``node_id`` (a :class:`Query` gives RTR)."""
    if isinstance(message, Query):
        return query(node_id, message.command)
    if not isinstance(message, Message):
        raise ParameterError(f"not a CANSimple message: {message!r}")
    return Frame(arbitration_id(node_id, message.command), message.payload())


def is_query(frame: Frame) -> bool:
    """Whether ``frame`` is a request for a Get_* message: an RTR frame, or an empty data frame
    of a message the ODrive sends (Address included), which the firmware answers the same way.

    Only looks at the frame's shape; :func:`decode` validates it.
    """
    if frame.is_remote:
        return True
    empty = not frame.data and not frame.dlc
    return empty and frame.arbitration_id & CMD_ID_MAX in _EMPTY_QUERY_IDS


def _command_of(node_id: int, cmd_id: int, arb_id: int) -> Command:
    try:
        return Command(cmd_id)
    except ValueError:
        legacy = _LEGACY_05_NAMES.get(cmd_id)
        hint = f" (it was {legacy} in firmware 0.5)" if legacy else ""
        raise UnknownCommandError(
            f"command id 0x{cmd_id:02X} (arbitration id 0x{arb_id:03X}, node {node_id}) is not"
            f" in the CANSimple 0.6 table{hint}"
        ) from None


def decode(frame: Frame) -> tuple[int, Message | Query]:
    """``(node_id, message)`` carried by ``frame``; RTR frames give ``Query(command)``.

    Data frames are read as firmware 0.6 reads them (see :data:`MIN_DLC`): an empty frame of a
    Get_* message is a ``Query``; a command frame at least ``MIN_DLC[command]`` long decodes as
    its zero-filled form, bytes past the command's fields ignored.

    Raises only :class:`~hubotd.protocol.errors.ProtocolError` subclasses: :class:`NodeIdError` for
    ids beyond 11 bits, :class:`UnknownCommandError` for command ids not in the 0.6 table,
    :class:`ShortFrameError` for a frame too short for its command, :class:`LengthError` for
    other impossible lengths, :class:`ParameterError` for other malformed frames (e.g. an RTR
    for a command the ODrive does not send). :func:`decode_error_kind` names each.
    """
    node_id, cmd_id = split_arbitration_id(frame.arbitration_id)
    command = _command_of(node_id, cmd_id, frame.arbitration_id)
    data = frame.data
    if not isinstance(data, bytes):
        raise ParameterError(f"frame data must be bytes, got {type(data).__name__}")
    dlc = len(data) if frame.dlc is None else frame.dlc
    if isinstance(dlc, bool) or not isinstance(dlc, int) or not 0 <= dlc <= CAN_DLC_MAX:
        raise LengthError(
            f"{command.name} frame for node {node_id} has DLC {dlc!r}, classic CAN allows 0..8"
        )

    if frame.is_remote:
        if data:
            raise LengthError(
                f"{command.name} RTR frame for node {node_id} carries {len(data)} data bytes,"
                " expected 0"
            )
        if command not in QUERYABLE_COMMANDS:
            raise ParameterError(
                f"RTR frame for {command.name} (node {node_id}): only ODrive-sent commands can"
                " be queried"
            )
        # The firmware answers an RTR whatever DLC it asks for, so any DLC 0..8 is accepted.
        return node_id, Query(command)

    if dlc != len(data):
        raise LengthError(
            f"{command.name} frame for node {node_id} has DLC {dlc} but {len(data)} data bytes"
        )
    if dlc == 0 and command in QUERYABLE_COMMANDS:
        # The firmware answers an empty data frame of a Get_* message (and an empty Address
        # frame: discovery) as it answers the RTR form.
        return node_id, Query(command)
    minimum = MIN_DLC[command]
    if command is Command.RX_SDO and dlc >= minimum and data[0] == SdoOpcode.WRITE:
        minimum = _RX_SDO_WRITE_MIN_DLC
    if dlc < minimum:
        what = "an RxSdo write" if minimum == _RX_SDO_WRITE_MIN_DLC else command.name
        raise ShortFrameError(
            f"{command.name} (0x{command:02X}) frame for node {node_id}: DLC {dlc} received,"
            f" {what} needs at least {minimum} (up to 8)"
        )
    cls = MESSAGE_TYPES[command]
    # What the firmware reads: the frame's bytes over a zeroed buffer, up to the command's own
    # length; any bytes beyond its fields are not looked at.
    payload = data[: cls.dlc].ljust(cls.dlc, b"\x00")
    try:
        return node_id, cls._unpack(payload)
    except struct.error as exc:  # pragma: no cover - sizes are fixed above
        raise LengthError(f"{command.name} payload {data.hex()} does not unpack: {exc}") from exc
