"""Tests of the ODrive CANSimple 0.6 codec (protocol/cansimple.py)."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hubotd.protocol.cansimple import (
    MESSAGE_TYPES,
    MIN_DLC,
    QUERYABLE_COMMANDS,
    Address,
    AxisError,
    AxisState,
    BusVoltageCurrent,
    ClearErrors,
    Command,
    ControlMode,
    EncoderEstimates,
    EnterDfu,
    Estop,
    Frame,
    GetError,
    Heartbeat,
    InputMode,
    Iq,
    Message,
    Powers,
    ProcedureResult,
    Query,
    Reboot,
    RebootAction,
    RxSdo,
    SdoOpcode,
    SetAbsolutePosition,
    SetAxisState,
    SetControllerMode,
    SetInputPos,
    SetInputTorque,
    SetInputVel,
    SetLimits,
    SetPosGain,
    SetTrajAccelLimits,
    SetTrajInertia,
    SetTrajVelLimit,
    SetVelGains,
    ShortFrameError,
    Temperature,
    Torques,
    TxSdo,
    Version,
    arbitration_id,
    decode,
    decode_error_kind,
    describe_errors,
    encode,
    is_query,
    query,
    split_arbitration_id,
)
from hubotd.protocol.errors import (
    LengthError,
    NodeIdError,
    ParameterError,
    ProtocolError,
    UnknownCommandError,
)

# The 0.6 table of the reference: cmd id -> (name, DLC).
TABLE_06: dict[int, tuple[str, int]] = {
    0x00: ("GET_VERSION", 8),
    0x01: ("HEARTBEAT", 8),
    0x02: ("ESTOP", 0),
    0x03: ("GET_ERROR", 8),
    0x04: ("RX_SDO", 8),
    0x05: ("TX_SDO", 8),
    0x06: ("ADDRESS", 8),
    0x07: ("SET_AXIS_STATE", 8),
    0x09: ("GET_ENCODER_ESTIMATES", 8),
    0x0B: ("SET_CONTROLLER_MODE", 8),
    0x0C: ("SET_INPUT_POS", 8),
    0x0D: ("SET_INPUT_VEL", 8),
    0x0E: ("SET_INPUT_TORQUE", 8),
    0x0F: ("SET_LIMITS", 8),
    0x11: ("SET_TRAJ_VEL_LIMIT", 8),
    0x12: ("SET_TRAJ_ACCEL_LIMITS", 8),
    0x13: ("SET_TRAJ_INERTIA", 8),
    0x14: ("GET_IQ", 8),
    0x15: ("GET_TEMPERATURE", 8),
    0x16: ("REBOOT", 1),
    0x17: ("GET_BUS_VOLTAGE_CURRENT", 8),
    0x18: ("CLEAR_ERRORS", 1),
    0x19: ("SET_ABSOLUTE_POSITION", 8),
    0x1A: ("SET_POS_GAIN", 8),
    0x1B: ("SET_VEL_GAINS", 8),
    0x1C: ("GET_TORQUES", 8),
    0x1D: ("GET_POWERS", 8),
    0x1F: ("ENTER_DFU_MODE", 0),
}
UNASSIGNED_06 = (0x08, 0x0A, 0x10, 0x1E)
ODRIVE_SENT = {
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

NODES = st.integers(0, 63)
F32 = st.floats(width=32, allow_nan=False)
U8 = st.integers(0, 0xFF)
U16 = st.integers(0, 0xFFFF)
U32 = st.integers(0, 0xFFFF_FFFF)
U48 = st.integers(0, (1 << 48) - 1)
SDO_VALUE = st.binary(min_size=4, max_size=4)
FF_COUNTS = st.integers(-32768, 32767)

# One strategy per message type (SetInputPos has its own test because of the i16 scaling).
STRATEGIES: dict[type[Message], st.SearchStrategy[Message]] = {
    Version: st.builds(Version, U8, U8, U8, U8, U8, U8, U8, U8),
    Heartbeat: st.builds(Heartbeat, U32, U8, U8, st.booleans()),
    Estop: st.just(Estop()),
    GetError: st.builds(GetError, U32, U32),
    RxSdo: st.builds(RxSdo, U8, U16, SDO_VALUE),
    TxSdo: st.builds(TxSdo, U16, SDO_VALUE),
    Address: st.builds(Address, NODES, U48),
    SetAxisState: st.builds(SetAxisState, U32),
    EncoderEstimates: st.builds(EncoderEstimates, F32, F32),
    SetControllerMode: st.builds(SetControllerMode, U32, U32),
    SetInputVel: st.builds(SetInputVel, F32, F32),
    SetInputTorque: st.builds(SetInputTorque, F32),
    SetLimits: st.builds(SetLimits, F32, F32),
    SetTrajVelLimit: st.builds(SetTrajVelLimit, F32),
    SetTrajAccelLimits: st.builds(SetTrajAccelLimits, F32, F32),
    SetTrajInertia: st.builds(SetTrajInertia, F32),
    Iq: st.builds(Iq, F32, F32),
    Temperature: st.builds(Temperature, F32, F32),
    Reboot: st.builds(Reboot, U8),
    BusVoltageCurrent: st.builds(BusVoltageCurrent, F32, F32),
    ClearErrors: st.builds(ClearErrors, st.booleans()),
    SetAbsolutePosition: st.builds(SetAbsolutePosition, F32),
    SetPosGain: st.builds(SetPosGain, F32),
    SetVelGains: st.builds(SetVelGains, F32, F32),
    Torques: st.builds(Torques, F32, F32),
    Powers: st.builds(Powers, F32, F32),
    EnterDfu: st.just(EnterDfu()),
}

# One hand-made instance per message type, for exhaustive node loops and DLC tests.
SAMPLES: dict[type[Message], Message] = {
    Version: Version(2, 4, 4, 58, 0, 6, 10, 0),
    Heartbeat: Heartbeat(0, AxisState.IDLE, ProcedureResult.SUCCESS, False),
    Estop: Estop(),
    GetError: GetError(int(AxisError.DRV_FAULT), int(AxisError.ESTOP_REQUESTED)),
    RxSdo: RxSdo(SdoOpcode.READ, 0x123),
    TxSdo: TxSdo(0x123, struct.pack("<f", 1.5)),
    Address: Address(0x3F, 0x3A_1B2C_3D4E),
    SetAxisState: SetAxisState(AxisState.CLOSED_LOOP_CONTROL),
    EncoderEstimates: EncoderEstimates(1.5, -0.25),
    SetControllerMode: SetControllerMode(ControlMode.POSITION, InputMode.TRAP_TRAJ),
    SetInputPos: SetInputPos(10.5, 1.234, -0.5),
    SetInputVel: SetInputVel(2.5, 0.125),
    SetInputTorque: SetInputTorque(-0.75),
    SetLimits: SetLimits(20.0, 10.0),
    SetTrajVelLimit: SetTrajVelLimit(5.0),
    SetTrajAccelLimits: SetTrajAccelLimits(2.0, 3.0),
    SetTrajInertia: SetTrajInertia(0.0625),
    Iq: Iq(1.0, 0.5),
    Temperature: Temperature(35.5, 40.25),
    Reboot: Reboot(RebootAction.SAVE_CONFIGURATION),
    BusVoltageCurrent: BusVoltageCurrent(24.0, 1.5),
    ClearErrors: ClearErrors(identify=True),
    SetAbsolutePosition: SetAbsolutePosition(0.0),
    SetPosGain: SetPosGain(20.0),
    SetVelGains: SetVelGains(0.16, 0.32),
    Torques: Torques(0.5, 0.25),
    Powers: Powers(12.0, 10.0),
    EnterDfu: EnterDfu(),
}

BY_COMMAND = sorted(MESSAGE_TYPES.values(), key=lambda cls: cls.command)


def _name(cls: type[Message]) -> str:
    return cls.__name__


# ---------------------------------------------------------------------------------------------
# Tables
# ---------------------------------------------------------------------------------------------


def test_command_table_matches_reference() -> None:
    assert {int(c): c.name for c in Command} == {k: v[0] for k, v in TABLE_06.items()}
    assert set(range(32)) - {int(c) for c in Command} == set(UNASSIGNED_06)


def test_every_command_has_a_message_type_with_the_reference_dlc() -> None:
    assert set(MESSAGE_TYPES) == set(Command)
    for command, cls in MESSAGE_TYPES.items():
        assert cls.command is command
        assert cls.dlc == TABLE_06[command][1], command.name
        assert cls._struct.size == cls.dlc, command.name
    assert set(STRATEGIES) | {SetInputPos} == set(MESSAGE_TYPES.values())
    assert set(SAMPLES) == set(MESSAGE_TYPES.values())


def test_constants() -> None:
    from hubotd.protocol import cansimple

    assert cansimple.NODE_ID_MAX == 0x3F
    assert cansimple.UNADDRESSED_NODE_ID == 0x3F
    assert cansimple.CMD_ID_MAX == 0x1F
    assert set(QUERYABLE_COMMANDS) == ODRIVE_SENT


def test_named_values() -> None:
    assert AxisState.CLOSED_LOOP_CONTROL.value == 8
    assert AxisState.ENCODER_INDEX_SEARCH.value == 6
    assert 5 not in {s.value for s in AxisState}
    assert AxisState.ANTICOGGING_CALIBRATION.value == 14
    assert [m.value for m in ControlMode] == [0, 1, 2, 3]
    assert [m.value for m in InputMode] == list(range(9))
    assert InputMode.TRAP_TRAJ.value == 5
    assert [m.value for m in ProcedureResult] == list(range(16))
    assert ProcedureResult.NOT_CONVERGING.value == 15
    assert [m.value for m in RebootAction] == [0, 1, 2, 3]
    assert AxisError.WATCHDOG_TIMER_EXPIRED.value == 0x0100_0000
    assert AxisError.ESTOP_REQUESTED.value == 0x0200_0000
    assert AxisError.DC_BUS_UNDER_VOLTAGE.value == 0x200
    assert AxisError.CURRENT_LIMIT_VIOLATION.value == 0x1000
    assert AxisError.MOTOR_OVER_TEMP.value == 0x2000
    assert AxisError.CALIBRATION_ERROR.value == 0x4000_0000
    assert len(AxisError) == 22
    assert {m.name: m.value for m in AxisState} == {
        "UNDEFINED": 0,
        "IDLE": 1,
        "STARTUP_SEQUENCE": 2,
        "FULL_CALIBRATION_SEQUENCE": 3,
        "MOTOR_CALIBRATION": 4,
        "ENCODER_INDEX_SEARCH": 6,
        "ENCODER_OFFSET_CALIBRATION": 7,
        "CLOSED_LOOP_CONTROL": 8,
        "LOCKIN_SPIN": 9,
        "ENCODER_DIR_FIND": 10,
        "HOMING": 11,
        "ENCODER_HALL_POLARITY_CALIBRATION": 12,
        "ENCODER_HALL_PHASE_CALIBRATION": 13,
        "ANTICOGGING_CALIBRATION": 14,
    }
    assert {m.name: m.value for m in AxisError} == {
        "INITIALIZING": 0x1,
        "SYSTEM_LEVEL": 0x2,
        "TIMING_ERROR": 0x4,
        "MISSING_ESTIMATE": 0x8,
        "BAD_CONFIG": 0x10,
        "DRV_FAULT": 0x20,
        "MISSING_INPUT": 0x40,
        "DC_BUS_OVER_VOLTAGE": 0x100,
        "DC_BUS_UNDER_VOLTAGE": 0x200,
        "DC_BUS_OVER_CURRENT": 0x400,
        "DC_BUS_OVER_REGEN_CURRENT": 0x800,
        "CURRENT_LIMIT_VIOLATION": 0x1000,
        "MOTOR_OVER_TEMP": 0x2000,
        "INVERTER_OVER_TEMP": 0x4000,
        "VELOCITY_LIMIT_VIOLATION": 0x8000,
        "POSITION_LIMIT_VIOLATION": 0x10000,
        "WATCHDOG_TIMER_EXPIRED": 0x1000000,
        "ESTOP_REQUESTED": 0x2000000,
        "SPINOUT_DETECTED": 0x4000000,
        "BRAKE_RESISTOR_DISARMED": 0x8000000,
        "THERMISTOR_DISCONNECTED": 0x10000000,
        "CALIBRATION_ERROR": 0x40000000,
    }


def test_describe_errors() -> None:
    assert describe_errors(0) == []
    bits = AxisError.ESTOP_REQUESTED | AxisError.DC_BUS_UNDER_VOLTAGE
    assert describe_errors(bits) == ["DC_BUS_UNDER_VOLTAGE", "ESTOP_REQUESTED"]
    assert describe_errors(0x80 | 0x1) == ["INITIALIZING", "0x00000080"]
    assert describe_errors(0x8000_0000) == ["0x80000000"]
    with pytest.raises(ParameterError):
        describe_errors(-1)


# ---------------------------------------------------------------------------------------------
# Arbitration ids
# ---------------------------------------------------------------------------------------------


def test_arbitration_id_known_vector() -> None:
    assert arbitration_id(1, 0x0C) == 0x2C
    assert arbitration_id(3, Command.SET_INPUT_VEL) == 0x6D
    assert arbitration_id(0x3F, 0x1F) == 0x7FF
    assert split_arbitration_id(0x2C) == (1, 0x0C)
    assert split_arbitration_id(0x7FF) == (63, 31)


def test_arbitration_id_round_trips_for_every_node_and_cmd() -> None:
    seen = set()
    for node in range(64):
        for cmd in range(32):
            arb = arbitration_id(node, cmd)
            assert 0 <= arb <= 0x7FF
            assert split_arbitration_id(arb) == (node, cmd)
            seen.add(arb)
    assert len(seen) == 0x800


@pytest.mark.parametrize("node", [64, -1, 0x100])
def test_node_id_out_of_range(node: int) -> None:
    with pytest.raises(NodeIdError, match=str(node)):
        arbitration_id(node, 0x01)
    with pytest.raises(NodeIdError):
        encode(node, Estop())
    with pytest.raises(NodeIdError):
        query(node, Command.HEARTBEAT)


@pytest.mark.parametrize("cmd", [32, -1])
def test_cmd_id_out_of_range(cmd: int) -> None:
    with pytest.raises(ParameterError, match="command id"):
        arbitration_id(1, cmd)


@pytest.mark.parametrize("arb", [0x800, 0x1FFF_FFFF, -1])
def test_arbitration_id_beyond_11_bits(arb: int) -> None:
    with pytest.raises(NodeIdError, match="11-bit"):
        split_arbitration_id(arb)
    with pytest.raises(NodeIdError, match="11-bit"):
        decode(Frame(arb, bytes(8)))


def test_node_0_get_version_is_id_0x000() -> None:
    # Same id as CANopen NMT; the codec reads it as CANSimple.
    frame = encode(0, Version(2, 4, 4, 58, 0, 6, 10, 0))
    assert frame.arbitration_id == 0x000
    assert decode(Frame(0x000, bytes(8))) == (0, Version(0, 0, 0, 0, 0, 0, 0, 0))


# ---------------------------------------------------------------------------------------------
# Known byte layouts
# ---------------------------------------------------------------------------------------------


def test_set_input_vel_hand_built_frame() -> None:
    expected = Frame(0x6D, struct.pack("<ff", 2.5, 0.0))
    frame = encode(3, SetInputVel(vel=2.5, torque_ff=0.0))
    assert frame == expected
    assert frame.dlc == 8
    assert not frame.is_remote
    assert decode(expected) == (3, SetInputVel(2.5, 0.0))


def test_heartbeat_byte_layout() -> None:
    errors = int(AxisError.ESTOP_REQUESTED | AxisError.INITIALIZING)
    message = Heartbeat(errors, AxisState.CLOSED_LOOP_CONTROL, ProcedureResult.CANCELLED, True)
    frame = encode(2, message)
    assert frame.arbitration_id == 0x41
    data = frame.data
    assert len(data) == 8
    assert struct.unpack_from("<I", data, 0)[0] == errors
    assert data[4] == 8
    assert data[5] == 2
    assert data[6] & 0x01 == 1
    assert data[7] == 0

    done_off = encode(2, Heartbeat(0, AxisState.IDLE, ProcedureResult.SUCCESS, False)).data
    assert done_off == bytes([0, 0, 0, 0, 1, 0, 0, 0])

    # Hand-built: other bits of byte 6 and byte 7 are reserved and ignored.
    raw = struct.pack("<IBBBB", 0x200, 1, 0, 0xFE, 0xAA)
    node, decoded = decode(Frame(0x21, raw))
    assert node == 1
    assert decoded == Heartbeat(0x200, AxisState.IDLE, ProcedureResult.SUCCESS, False)
    assert isinstance(decoded, Heartbeat)
    assert decoded.axis_state is AxisState.IDLE
    assert decoded.procedure_result is ProcedureResult.SUCCESS


def test_heartbeat_unknown_state_stays_int() -> None:
    _, decoded = decode(Frame(0x21, struct.pack("<IBBBx", 0, 5, 200, 1)))
    assert isinstance(decoded, Heartbeat)
    assert decoded.axis_state == 5
    assert not isinstance(decoded.axis_state, AxisState)
    assert decoded.procedure_result == 200
    assert decoded.trajectory_done is True


def test_set_input_pos_scaling() -> None:
    frame = encode(1, SetInputPos(pos=3.0, vel_ff=1.234, torque_ff=-0.5))
    assert frame.arbitration_id == 0x2C
    assert frame.data == struct.pack("<fhh", 3.0, 1234, -500)
    assert struct.unpack_from("<h", frame.data, 4)[0] == 1234
    _, decoded = decode(frame)
    assert isinstance(decoded, SetInputPos)
    assert decoded.pos == 3.0
    assert math.isclose(decoded.vel_ff, 1.234, abs_tol=1e-9)
    assert math.isclose(decoded.torque_ff, -0.5, abs_tol=1e-9)


@pytest.mark.parametrize("value", [32.768, -32.769, 1e9, math.inf, math.nan])
def test_set_input_pos_out_of_i16_raises(value: float) -> None:
    with pytest.raises(ParameterError, match="vel_ff"):
        encode(1, SetInputPos(0.0, vel_ff=value))
    with pytest.raises(ParameterError, match="torque_ff"):
        encode(1, SetInputPos(0.0, torque_ff=value))


def test_set_input_pos_i16_limits_fit() -> None:
    frame = encode(1, SetInputPos(0.0, 32.767, -32.768))
    assert frame.data[4:] == struct.pack("<hh", 32767, -32768)


def test_other_layouts() -> None:
    assert encode(0, Reboot(RebootAction.ERASE_CONFIGURATION)).data == b"\x02"
    assert encode(0, Reboot()).data == b"\x00"
    assert encode(0, ClearErrors(identify=True)).data == b"\x01"
    assert encode(0, ClearErrors()).data == b"\x00"
    assert encode(0, Estop()).data == b""
    assert encode(0, EnterDfu()).dlc == 0
    assert encode(0, SetAxisState(AxisState.HOMING)).data == struct.pack("<I", 11) + bytes(4)
    assert encode(0, SetInputTorque(0.5)).data == struct.pack("<f", 0.5) + bytes(4)
    assert encode(0, SetControllerMode(ControlMode.VELOCITY, InputMode.VEL_RAMP)).data == (
        struct.pack("<II", 2, 2)
    )
    assert encode(0, Version(2, 4, 4, 58, 0, 6, 10, 1)).data == bytes([2, 4, 4, 58, 0, 6, 10, 1])
    assert encode(0, GetError(0x1000, 0x2000)).data == struct.pack("<II", 0x1000, 0x2000)
    value = struct.pack("<f", 1.5)
    assert encode(0, RxSdo(SdoOpcode.WRITE, 0x1234, value)).data == b"\x01\x34\x12\x00" + value
    assert encode(0, TxSdo(0x1234, value)).data == b"\x00\x34\x12\x00" + value
    serial = 0x0123_4567_89AB
    assert encode(0x3F, Address(5, serial)).data == b"\x05" + serial.to_bytes(6, "little") + b"\x00"


def test_nan_is_a_valid_float() -> None:
    frame = encode(4, EncoderEstimates(math.nan, math.inf))
    node, decoded = decode(frame)
    assert node == 4
    assert isinstance(decoded, EncoderEstimates)
    assert math.isnan(decoded.pos)
    assert decoded.vel == math.inf
    _, raw = decode(Frame(arbitration_id(4, Command.GET_IQ), b"\xff\xff\xff\x7f" * 2))
    assert isinstance(raw, Iq)
    assert math.isnan(raw.setpoint)
    assert math.isnan(raw.measured)


def test_frame_defaults() -> None:
    frame = Frame(0x21, bytearray(b"\x01\x02"))  # type: ignore[arg-type]
    assert frame.data == b"\x01\x02"
    assert type(frame.data) is bytes
    assert frame.dlc == 2
    assert frame.is_remote is False
    assert Frame(0x21).dlc == 0
    assert Frame(0x21, is_remote=True, dlc=8).dlc == 8


# ---------------------------------------------------------------------------------------------
# Round trips
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("cls", [c for c in BY_COMMAND if c in STRATEGIES], ids=_name)
@given(data=st.data())
def test_round_trip(cls: type[Message], data: st.DataObject) -> None:
    node = data.draw(NODES, label="node")
    message = data.draw(STRATEGIES[cls], label="message")
    frame = encode(node, message)
    assert frame.arbitration_id == node << 5 | cls.command
    assert not frame.is_remote
    assert len(frame.data) == frame.dlc == cls.dlc
    assert not is_query(frame) or cls is Address
    assert decode(frame) == (node, message)


@given(node=NODES, pos=F32, vel_counts=FF_COUNTS, torque_counts=FF_COUNTS)
def test_round_trip_set_input_pos(
    node: int, pos: float, vel_counts: int, torque_counts: int
) -> None:
    message = SetInputPos(pos, vel_counts / 1000, torque_counts / 1000)
    frame = encode(node, message)
    assert frame.arbitration_id == node << 5 | 0x0C
    assert struct.unpack("<fhh", frame.data)[1:] == (vel_counts, torque_counts)
    decoded_node, decoded = decode(frame)
    assert decoded_node == node
    assert isinstance(decoded, SetInputPos)
    assert decoded.pos == pos
    assert math.isclose(decoded.vel_ff, vel_counts / 1000, rel_tol=0, abs_tol=1e-9)
    assert math.isclose(decoded.torque_ff, torque_counts / 1000, rel_tol=0, abs_tol=1e-9)


@pytest.mark.parametrize("cls", BY_COMMAND, ids=_name)
def test_round_trip_every_node(cls: type[Message]) -> None:
    message = SAMPLES[cls]
    for node in range(64):
        frame = encode(node, message)
        assert split_arbitration_id(frame.arbitration_id) == (node, cls.command)
        decoded_node, decoded = decode(frame)
        assert decoded_node == node
        assert type(decoded) is cls
        assert encode(node, decoded) == frame


# ---------------------------------------------------------------------------------------------
# Errors
# ---------------------------------------------------------------------------------------------


# The minimum DLC of each command, as decided from what firmware 0.6 needs (docs/twin.md).
MIN_DLC_06: dict[Command, int] = (
    {
        Command.ESTOP: 0,
        Command.RX_SDO: 3,
        Command.ADDRESS: 7,
        Command.SET_AXIS_STATE: 4,
        Command.SET_CONTROLLER_MODE: 8,
        Command.SET_INPUT_POS: 4,
        Command.SET_INPUT_VEL: 4,
        Command.SET_INPUT_TORQUE: 4,
        Command.SET_LIMITS: 8,
        Command.SET_TRAJ_VEL_LIMIT: 4,
        Command.SET_TRAJ_ACCEL_LIMITS: 8,
        Command.SET_TRAJ_INERTIA: 4,
        Command.REBOOT: 0,
        Command.CLEAR_ERRORS: 0,
        Command.SET_ABSOLUTE_POSITION: 4,
        Command.SET_POS_GAIN: 4,
        Command.SET_VEL_GAINS: 8,
        Command.ENTER_DFU_MODE: 0,
    }
    | {c: 8 for c in ODRIVE_SENT - {Command.ADDRESS}}
    | {Command.TX_SDO: 8}
)
SENT_ONLY_BY_ODRIVE = (ODRIVE_SENT - {Command.ADDRESS}) | {Command.TX_SDO}
COMMANDS_TO_ODRIVE = [c for c in BY_COMMAND if c.command not in SENT_ONLY_BY_ODRIVE]


def test_min_dlc_table() -> None:
    assert MIN_DLC == MIN_DLC_06
    for command, minimum in MIN_DLC.items():
        assert 0 <= minimum <= MESSAGE_TYPES[command].dlc, command.name


@pytest.mark.parametrize("cls", BY_COMMAND, ids=_name)
def test_frames_shorter_than_the_minimum_raise_short_frame_error(cls: type[Message]) -> None:
    minimum = MIN_DLC[cls.command]
    for dlc in range(minimum):
        if dlc == 0 and cls.command in ODRIVE_SENT:
            continue  # an empty Get_* frame is a query (below)
        frame = Frame(arbitration_id(9, cls.command), bytes(range(1, dlc + 1)))
        with pytest.raises(ShortFrameError) as info:
            decode(frame)
        text = str(info.value)
        assert f"at least {minimum}" in text
        assert f"DLC {dlc}" in text
        assert cls.command.name in text
        assert isinstance(info.value, LengthError)  # a kind of length error, for old callers
        assert decode_error_kind(info.value) == "short_frame"


def test_the_can_guides_4_byte_set_axis_state() -> None:
    # ODrive's CAN guide: data=struct.pack('<I', 8) for CLOSED_LOOP_CONTROL.
    frame = Frame(arbitration_id(0, Command.SET_AXIS_STATE), struct.pack("<I", 8))
    assert decode(frame) == (0, SetAxisState(AxisState.CLOSED_LOOP_CONTROL))


def test_optional_fields_left_out_read_as_zero() -> None:
    vel = Frame(arbitration_id(1, Command.SET_INPUT_VEL), struct.pack("<f", 2.5))
    assert decode(vel) == (1, SetInputVel(2.5, 0.0))
    pos = Frame(arbitration_id(1, Command.SET_INPUT_POS), struct.pack("<fh", 3.0, 1234))
    assert decode(pos) == (1, SetInputPos(3.0, 1.234, 0.0))
    torque = Frame(arbitration_id(1, Command.SET_INPUT_TORQUE), struct.pack("<f", -0.5))
    assert decode(torque) == (1, SetInputTorque(-0.5))
    serial = 0x0123_4567_89AB
    address = Frame(arbitration_id(0x3F, Command.ADDRESS), b"\x05" + serial.to_bytes(6, "little"))
    assert decode(address) == (0x3F, Address(5, serial))


def test_bytes_beyond_a_commands_fields_are_ignored() -> None:
    assert decode(Frame(arbitration_id(2, Command.ESTOP), bytes(8))) == (2, Estop())
    assert decode(Frame(arbitration_id(2, Command.ENTER_DFU_MODE), b"\x01")) == (2, EnterDfu())
    reboot = Frame(arbitration_id(2, Command.REBOOT), b"\x01" + bytes(7))
    assert decode(reboot) == (2, Reboot(RebootAction.SAVE_CONFIGURATION))
    clear = Frame(arbitration_id(2, Command.CLEAR_ERRORS), b"\x01\xff")
    assert decode(clear) == (2, ClearErrors(identify=True))


def test_rx_sdo_write_needs_one_value_byte() -> None:
    arb = arbitration_id(1, Command.RX_SDO)
    assert decode(Frame(arb, b"\x00\x34\x12")) == (1, RxSdo(SdoOpcode.READ, 0x1234, bytes(4)))
    for short in (b"\x01\x34\x12", b"\x01\x34\x12\x00"):
        with pytest.raises(ShortFrameError, match="RxSdo write needs at least 5"):
            decode(Frame(arb, short))
    bool_write = Frame(arb, b"\x01\x34\x12\x00\x01")
    assert decode(bool_write) == (1, RxSdo(SdoOpcode.WRITE, 0x1234, b"\x01\x00\x00\x00"))


@pytest.mark.parametrize("cls", COMMANDS_TO_ODRIVE, ids=_name)
@given(data=st.data())
def test_a_short_command_frame_means_its_zero_filled_form(
    cls: type[Message], data: st.DataObject
) -> None:
    # How the firmware reads a frame: its bytes over a zeroed 8-byte buffer.
    payload = data.draw(st.binary(min_size=8, max_size=8), label="payload")
    dlc = data.draw(st.integers(MIN_DLC[cls.command], 8), label="dlc")
    arb = arbitration_id(data.draw(NODES, label="node"), cls.command)
    short = Frame(arb, payload[:dlc])
    filled = Frame(arb, payload[:dlc].ljust(8, b"\x00")[: cls.dlc])
    if cls is RxSdo and payload[0] == SdoOpcode.WRITE and dlc < 5:
        # A write must carry its value's first byte: the firmware refuses a shorter one, even
        # though the zero-filled frame would decode.
        with pytest.raises(ShortFrameError, match="RxSdo write needs at least 5"):
            decode(short)
        return
    try:
        expected = decode(filled)
    except ProtocolError as exc:  # an RxSdo write without a value byte, an Address node > 0x3F
        with pytest.raises(type(exc)):
            decode(short)
        return
    # Compared as the frames they encode to: a NaN field is not equal to itself.
    assert encode(*decode(short)) == encode(*expected)


@pytest.mark.parametrize("command", sorted(ODRIVE_SENT), ids=lambda c: c.name)
def test_an_empty_data_frame_of_a_get_message_is_a_query(command: Command) -> None:
    frame = Frame(arbitration_id(4, command), b"")
    assert is_query(frame)
    assert decode(frame) == (4, Query(command))


@pytest.mark.parametrize(
    ("frame", "kind"),
    [
        (Frame(arbitration_id(1, Command.SET_INPUT_VEL), b"\x00\x00"), "short_frame"),
        (Frame(arbitration_id(1, Command.HEARTBEAT), bytes(5)), "short_frame"),
        (Frame(arbitration_id(1, 0x08), bytes(8)), "unknown_command"),
        (Frame(0x800, bytes(8)), "bad_node_id"),
        (Frame(arbitration_id(1, Command.ADDRESS), b"\x40" + bytes(7)), "bad_node_id"),
        (Frame(arbitration_id(1, Command.SET_INPUT_VEL), bytes(4), dlc=8), "bad_length"),
        (Frame(arbitration_id(1, Command.HEARTBEAT), b"\x00", is_remote=True), "bad_length"),
        (Frame(arbitration_id(1, Command.ESTOP), is_remote=True), "bad_frame"),
    ],
    ids=lambda v: v if isinstance(v, str) else "",
)
def test_decode_error_kinds(frame: Frame, kind: str) -> None:
    with pytest.raises(ProtocolError) as info:
        decode(frame)
    assert decode_error_kind(info.value) == kind


def test_legacy_empty_reboot_and_clear_errors() -> None:
    assert decode(Frame(arbitration_id(2, Command.REBOOT), b"")) == (2, Reboot(RebootAction.REBOOT))
    assert decode(Frame(arbitration_id(2, Command.CLEAR_ERRORS))) == (2, ClearErrors(False))
    # Encode always produces the 0.6 form.
    assert encode(2, Reboot()).dlc == 1
    assert encode(2, ClearErrors()).dlc == 1


def test_empty_address_data_frame_is_a_query() -> None:
    frame = Frame(arbitration_id(0x3F, Command.ADDRESS), b"")
    assert is_query(frame)
    assert decode(frame) == (0x3F, Query(Command.ADDRESS))


def test_dlc_disagreeing_with_data_length() -> None:
    with pytest.raises(LengthError, match="DLC 8 but 4 data bytes"):
        decode(Frame(0x6D, bytes(4), dlc=8))
    with pytest.raises(LengthError, match=r"0\.\.8"):
        decode(Frame(0x6D, bytes(8), dlc=9))


@pytest.mark.parametrize("cmd", UNASSIGNED_06)
def test_unknown_command(cmd: int) -> None:
    arb = arbitration_id(5, cmd)
    for frame in (Frame(arb, bytes(8)), Frame(arb), Frame(arb, is_remote=True, dlc=8)):
        with pytest.raises(UnknownCommandError, match=f"0x{cmd:02X}"):
            decode(frame)


def test_address_payload_node_id_out_of_range() -> None:
    with pytest.raises(NodeIdError):
        encode(1, Address(64, 1))
    with pytest.raises(NodeIdError):
        decode(Frame(arbitration_id(1, Command.ADDRESS), b"\x40" + bytes(7)))


@pytest.mark.parametrize(
    "message",
    [
        Heartbeat(0, 256, 0, False),
        Heartbeat(-1, 0, 0, False),
        SetAxisState(1 << 32),
        SetInputVel(1e40),
        SetLimits("fast", 1.0),  # type: ignore[arg-type]
        RxSdo(SdoOpcode.READ, 1, b"\x00\x00\x00"),
        TxSdo(0x1_0000, bytes(4)),
        Address(1, 1 << 48),
        Version(256, 0, 0, 0, 0, 0, 0, 0),
        Reboot(-1),
    ],
    ids=repr,
)
def test_encode_rejects_unencodable_values(message: Message) -> None:
    with pytest.raises(ParameterError):
        encode(1, message)


def test_encode_rejects_non_messages() -> None:
    with pytest.raises(ParameterError):
        encode(1, "hello")  # type: ignore[arg-type]


# ---------------------------------------------------------------------------------------------
# RTR queries
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("command", sorted(ODRIVE_SENT), ids=lambda c: c.name)
def test_query_round_trip(command: Command) -> None:
    frame = query(7, command)
    assert frame.is_remote
    assert frame.data == b""
    assert frame.dlc == MESSAGE_TYPES[command].dlc == 8
    assert frame.arbitration_id == 7 << 5 | command
    assert is_query(frame)
    assert decode(frame) == (7, Query(command))
    assert encode(7, Query(command)) == frame


@pytest.mark.parametrize("command", sorted(set(Command) - ODRIVE_SENT), ids=lambda c: c.name)
def test_query_of_a_command_the_odrive_does_not_send(command: Command) -> None:
    with pytest.raises(ParameterError, match=command.name):
        query(7, command)
    with pytest.raises(ParameterError):
        decode(Frame(arbitration_id(7, command), is_remote=True, dlc=8))


def test_query_accepts_int_and_rejects_data_in_rtr() -> None:
    assert Query(0x09).command is Command.GET_ENCODER_ESTIMATES  # type: ignore[arg-type]
    with pytest.raises(LengthError):
        decode(Frame(arbitration_id(1, Command.HEARTBEAT), b"\x00", is_remote=True))
    # The firmware answers an RTR whatever DLC it asks for.
    assert decode(Frame(0x21, is_remote=True, dlc=0)) == (1, Query(Command.HEARTBEAT))


def test_is_query_false_for_data_frames() -> None:
    assert not is_query(encode(1, SetInputVel(1.0)))
    assert not is_query(encode(1, Address(1, 2)))
    assert not is_query(encode(1, Heartbeat(0, AxisState.IDLE, ProcedureResult.SUCCESS, False)))
    assert not is_query(Frame(arbitration_id(1, Command.SET_INPUT_VEL), b""))  # too short
    assert not is_query(Frame(arbitration_id(1, Command.ESTOP), b""))  # a command


# ---------------------------------------------------------------------------------------------
# Fuzz
# ---------------------------------------------------------------------------------------------


@settings(max_examples=2000)
@given(
    arb=st.integers(0, 0x7FF),
    data=st.binary(max_size=8),
    remote=st.booleans(),
    dlc=st.none() | st.integers(0, 15),
)
def test_decode_arbitrary_frames(arb: int, data: bytes, remote: bool, dlc: int | None) -> None:
    frame = Frame(arb, data, is_remote=remote, dlc=dlc)
    try:
        node, message = decode(frame)
    except ProtocolError as exc:
        assert str(exc)  # every error names what was wrong
        return
    assert node == arb >> 5
    assert isinstance(message, Message | Query)
    assert message.command == arb & 0x1F
    again = encode(node, message)
    assert again.arbitration_id == arb
    assert again.is_remote == isinstance(message, Query)


@settings(max_examples=1000)
@given(data=st.data())
def test_decode_well_sized_frames_always_succeeds(data: st.DataObject) -> None:
    node = data.draw(NODES, label="node")
    cls = data.draw(st.sampled_from(BY_COMMAND), label="cls")
    payload = data.draw(st.binary(min_size=cls.dlc, max_size=cls.dlc), label="payload")
    frame = Frame(arbitration_id(node, cls.command), payload)
    if cls is Address and payload[0] > 0x3F:
        with pytest.raises(NodeIdError):
            decode(frame)
        return
    decoded_node, decoded = decode(frame)
    assert decoded_node == node
    assert type(decoded) is cls
