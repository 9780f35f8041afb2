"""The Feetech STS3215 control table as data, its baud rates, and its feedback block in SI units.

The same :class:`~hubotd.protocol.control_table.ControlTable` the Dynamixel driver uses: a
Feetech driver reads and writes registers by name and converts with each register's scale, and
an emulated servo builds its memory from :meth:`ControlTable.initial_memory`. The models live in
their own registry (:data:`FEETECH_MODELS`), apart from Dynamixel's ``MODELS``: the two buses
share no model numbers, and a scan of one must never match a model of the other.

Sources: ``/work/shared/reference/feetech.md`` for every register it lists (its table was
checked against the sources below, and wins where they differ); Feetech's SDKs for addresses
and encodings (the ``feetech-servo-sdk`` package; github.com/ftservo/FTServo
``src/SMS_STS.h``/``.cpp``; github.com/ftservo/FTServo_Python ``scservo_sdk/sms_sts.py``);
LeRobot's ``lerobot/motors/feetech/tables.py`` for the registers those leave out, the model
number and the sign bits. The register names are LeRobot's, which are also the Dynamixel
table's where the meaning is the same (``Goal_Position``, ``Present_Position``,
``Torque_Enable``, ``Homing_Offset``, ...), so code and calibration files written for either
read naturally.

Factory values neither the SDK nor LeRobot gives are marked *chosen* below with the reason: most
are the values copies of Feetech's STS memory table agree on (not checked against Feetech's own
manual here), picked so that an emulated servo starts as a new one would.

Two things differ from a Dynamixel: signed registers are sign-magnitude (``sign_bit``; the
homing offset has an encoding of its own, :class:`OffsetRegister`), and the EEPROM area
(addresses below 40, and LeRobot's "factory" area from 80) keeps a write across a power cycle
only while ``Lock`` (55) is 0 (locked, it takes effect and is lost at power-off); the SDK does
not unlock for you.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from enum import IntEnum

from hubotd.protocol.control_table import Access, Area, ControlTable, Register
from hubotd.protocol.errors import ParameterError
from hubotd.protocol.feetech import Read, SyncRead

R, RW = Access.READ, Access.READ_WRITE
EE, RAM = Area.EEPROM, Area.RAM

#: Position steps per turn of the STS3215's magnetic encoder (LeRobot MODEL_RESOLUTION: 4096).
STEPS_PER_TURN = 4096
_STEP = 2.0 * math.pi / STEPS_PER_TURN  # rad per step; speeds are steps/s, so rad/s per unit
#: The middle of the range: Torque_Enable 128 makes the present position read as this
#: (SMS_STS.cpp ``CalibrationOfs``), and position registers read 0 rad here, as on a Dynamixel.
MIDDLE = 2048
#: Acceleration counts 100 steps/s² (8.8 °/s²): FTServo examples/SMS_STS/WritePos/WritePos.ino
#: ("A=50*8.7deg/s^2", and its delay formula's ``A*100``); the SDK's code does not say.
_ACC_UNIT = 100.0 * _STEP
#: Present_Current and Protection_Current count 6.5 mA. Not in the SDK or LeRobot: the unit
#: copies of Feetech's STS memory table give ("当前电流 (6.5mA)"), and the one FTServo's HLS
#: examples use for their current limit ("T=500*6.5=3250mA"). Chosen for want of a better
#: source; worth checking against a meter before anything depends on it.
_CURRENT_UNIT = 6.5e-3
#: Load, torque limits: 1000 is 100 %. FTServo SMS_STS.h ``ReadLoad``: "the percentage of the
#: voltage driven to the motor (0~1000)", i.e. the duty cycle, not a measured torque.
_PERMILLE = 0.1

#: Torque_Enable values: 1 drives the motor; 128 calibrates (SMS_STS.cpp ``CalibrationOfs``).
TORQUE_OFF = 0
TORQUE_ON = 1
TORQUE_CALIBRATE_MIDDLE = 128

#: The Lock register: an EEPROM write survives a power cycle only while it is 0 (sms_sts.py
#: ``unLockEprom`` / ``LockEprom`` write 0 / 1). Locked, the write still takes effect at once
#: and is lost at the next power-on (Feetech's STS memory table, address 55: "with the lock flag
#: at 1 a write is still accepted and takes effect immediately, but it does not survive
#: power-off"), which is stricter than "ignored": a setup that forgets to unlock looks right
#: until the servo is switched off.
LOCK_REGISTER = "Lock"
UNLOCKED = 0
LOCKED = 1


class OperatingMode(IntEnum):
    """Operating_Mode (33) values (LeRobot ``feetech.py`` OperatingMode)."""

    POSITION = 0
    VELOCITY = 1  # constant speed, Goal_Velocity with its sign in bit 15
    PWM = 2  # open loop, driven by Goal_Time (44)
    STEP = 3  # step servo, Goal_Position counts steps


#: Baud_Rate (6) index → bit/s, as the reference gives it: Feetech's SMS_STS_1M ...
#: SMS_STS_38400 (FTServo_Python sms_sts.py; FTServo src/INST.h agrees, and goes on with 8-11 =
#: 19,200 ... 4,800, which no SMS/STS source lists). LeRobot's STS_SMS_SERIES_BAUDRATE_TABLE
#: gives 57,600, 38,400 and 19,200 for indexes 5-7, which disagrees with the vendor; the vendor
#: is followed. (The PyPI SDK's PortHandler cannot open 76,800: its getCFlagBaud list lacks it.)
BAUD_RATES: Mapping[int, int] = {
    0: 1_000_000,
    1: 500_000,
    2: 250_000,
    3: 128_000,
    4: 115_200,
    5: 76_800,
    6: 57_600,
    7: 38_400,
}


def baud_rate(index: int) -> int:
    """The bit rate of a Baud_Rate index."""
    try:
        return BAUD_RATES[index]
    except KeyError:
        raise ParameterError(
            f"Baud_Rate index {index} is undefined: expected 0..{max(BAUD_RATES)}"
        ) from None


def baud_index(rate: int) -> int:
    """The Baud_Rate index of a bit rate."""
    for index, value in BAUD_RATES.items():
        if value == rate:
            return index
    known = ", ".join(f"{v:,}" for v in BAUD_RATES.values())
    raise ParameterError(f"{rate:,} bit/s is not an STS baud rate: expected one of {known}")


# --------------------------------------------------------------------------- Homing_Offset

#: The largest offset magnitude Homing_Offset (31) holds, in steps: "offset of -4095~4095"
#: (Feetech's STS memory table, address 31).
OFFSET_MAX = 4095
_OFFSET_SIGN = 0x800  # bit 11: negative
_OFFSET_HIGH = 0x1000  # bit 12: 2048 more
_OFFSET_LOW = 0x7FF  # bits 0-10: the magnitude below 2048
_OFFSET_BITS = 0x1FFF  # every bit the encoding uses


def encode_offset(offset: int) -> int:
    """The raw Homing_Offset of an offset in steps, -4095..4095: the servo's own encoding.

    "0~2047 represents 0~2047; 2048~4095 represents 0~-2047; 4096~6143 represents 2048~4095;
    6144~8191 represents -2048~-4095" (Feetech's STS memory table, address 31): the magnitude
    below 2048 in bits 0-10, the sign in bit 11 and 2048 more in bit 12. Offsets of magnitude
    below 2048 are stored exactly as the sign-magnitude encoding with the sign in bit 11 that
    LeRobot's encodings table gives (so a servo it calibrated reads the same here); only
    magnitudes from 2048 need bit 12. :class:`ParameterError` beyond ±4095.
    """
    magnitude = abs(offset)
    if magnitude > OFFSET_MAX:
        raise ParameterError(
            f"Homing_Offset {offset} is outside -{OFFSET_MAX}..{OFFSET_MAX} steps (one turn)"
        )
    raw = magnitude if magnitude < 2048 else _OFFSET_HIGH | (magnitude - 2048)
    return raw | _OFFSET_SIGN if offset < 0 else raw


def decode_offset(raw: int) -> int:
    """The offset in steps of a raw Homing_Offset (the inverse of :func:`encode_offset`).

    Bits above 12 are refused (:class:`ParameterError`) rather than ignored: the encoding never
    sets them, so they mean the bytes are not a Homing_Offset. Bit 11 alone (negative zero)
    reads as 0.
    """
    if not 0 <= raw <= _OFFSET_BITS:
        raise ParameterError(
            f"raw value 0x{raw:X} is not a Homing_Offset: expected 0..0x{_OFFSET_BITS:X} "
            "(sign in bit 11, 2048 more in bit 12)"
        )
    magnitude = (raw & _OFFSET_LOW) + (2048 if raw & _OFFSET_HIGH else 0)
    return -magnitude if raw & _OFFSET_SIGN else magnitude


def calibration_offset(actual: int, target: int) -> int:
    """The Homing_Offset that makes a servo whose actual position is ``actual`` read ``target``.

    Present_Position = actual - offset, modulo a turn, so the offset is (actual - target) mod
    4096; computed from the actual position each time, never added to the offset the servo had,
    so repeated calibrations give the same offset and cannot overflow the register
    (``/work/shared/reference/feetech.md``, "homing offsets written repeatedly can overflow the
    range"). The representative chosen is the one in -2047..2048: every offset but +2048 (one
    reading in 4096) then fits the 11-bit magnitude that LeRobot's tools also decode.
    """
    return (actual - target + 2047) % STEPS_PER_TURN - 2047


def actual_position(present: int, offset: int) -> int:
    """The actual (encoder) position of a servo that reads ``present`` with ``offset`` applied:
    Present_Position + Homing_Offset, modulo a turn."""
    return (present + offset) % STEPS_PER_TURN


class OffsetRegister(Register):
    """Homing_Offset (31): two bytes in the servo's own encoding (:func:`encode_offset`), which
    neither two's complement nor a plain sign bit describes. The table, the driver and the
    emulated servo all read and write it through this class."""

    __slots__ = ()

    @property
    def raw_min(self) -> int:
        return -OFFSET_MAX

    @property
    def raw_max(self) -> int:
        return OFFSET_MAX

    def _encoding(self) -> str:
        return "STS offset: sign in bit 11, 2048 more in bit 12"

    def encode(self, raw: int) -> bytes:
        self.check(raw)
        return encode_offset(raw).to_bytes(self.size, "little")

    def decode(self, data: bytes | bytearray | memoryview) -> int:
        if len(data) != self.size:
            raise ParameterError(f"{self.name}: {len(data)} bytes, expected {self.size}")
        try:
            return decode_offset(int.from_bytes(data, "little"))
        except ParameterError as exc:
            raise ParameterError(f"{self.name}: {exc}") from None


def _position(
    name: str,
    address: int,
    access: Access,
    area: Area,
    initial: int,
    *,
    sign_bit: int | None = None,
) -> Register:
    """A 2-byte position register in rad, 0 at :data:`MIDDLE`."""
    return Register(
        name, address, 2, access, area, initial, unit="rad", scale=_STEP, zero=MIDDLE,
        sign_bit=sign_bit,
    )  # fmt: skip


def _sts_registers(model_number: int) -> list[Register]:
    """The SMS/STS memory map. Addresses: LeRobot's STS_SMS_SERIES_CONTROL_TABLE, which agrees
    with every SMS_STS_* address of FTServo's SMS_STS.h; sign bits: LeRobot's
    STS_SMS_SERIES_ENCODINGS_TABLE and SMS_STS.cpp (``ReadLoad`` bit 10, ``ReadCurrent`` bit 15).
    """
    return [
        # ---- EEPROM, read only
        # chosen: no source gives the factory firmware; an emulated servo reports 0.0.
        Register("Firmware_Major_Version", 0, 1, R, EE, 0),
        Register("Firmware_Minor_Version", 1, 1, R, EE, 0),
        # SMS_STS_MODEL_L/H; the SDK's ping reads it from here (protocol_packet_handler.py).
        Register("Model_Number", 3, 2, R, EE, model_number),
        # ---- EEPROM, read/write (kept only while Lock is 0)
        # chosen: 1, the factory id the vendor's examples all address.
        Register("ID", 5, 1, RW, EE, 1, valid=(0, 0xFC)),
        # 0: 1 Mbit/s, the SDK's DEFAULT_BAUDRATE (port_handler.py) and LeRobot's.
        Register("Baud_Rate", 6, 1, RW, EE, 0, valid=(0, max(BAUD_RATES))),
        # 2 µs per unit; 250 (500 µs) from the factory (LeRobot configure_motors, which sets 0).
        Register("Return_Delay_Time", 7, 1, RW, EE, 250, unit="s", scale=2e-6),
        # 1: every instruction but a broadcast is answered; 0: only reads and pings
        # (FTServo SCS.cpp: ``Level = 1`` and ``Ack``).
        Register("Response_Status_Level", 8, 1, RW, EE, 1, valid=(0, 1)),
        # chosen: the whole turn, as LeRobot's calibration defaults (0, 4095).
        _position("Min_Position_Limit", 9, RW, EE, 0),
        _position("Max_Position_Limit", 11, RW, EE, 4095),
        # chosen: 70 °C, 8.0 V, 4.0 V as copies of the table give them (the 7.4 V STS3215).
        Register("Max_Temperature_Limit", 13, 1, RW, EE, 70, unit="degC"),
        Register("Max_Voltage_Limit", 14, 1, RW, EE, 80, unit="V", scale=0.1),
        Register("Min_Voltage_Limit", 15, 1, RW, EE, 40, unit="V", scale=0.1),
        # 1000 = 100 %, the value LeRobot writes (calibration_defaults DEFAULT_MAX_TORQUE).
        Register("Max_Torque_Limit", 16, 2, RW, EE, 1000, unit="%", scale=_PERMILLE),
        # Special-function bits; bit 4 (0x10) is the angle feedback mode, which LeRobot clears
        # so positions stay in 0..4095. chosen: 12 as copies of the table give it (bit 4 clear).
        Register("Phase", 18, 1, RW, EE, 12),
        # chosen: the copies' factory values; kept raw (bit fields and gains without SI units).
        Register("Unloading_Condition", 19, 1, RW, EE, 44),
        Register("LED_Alarm_Condition", 20, 1, RW, EE, 47),
        Register("P_Coefficient", 21, 1, RW, EE, 32),
        Register("D_Coefficient", 22, 1, RW, EE, 32),
        Register("I_Coefficient", 23, 1, RW, EE, 0),
        # LeRobot makes this 2 bytes (24-25); copies of Feetech's table make 25 a separate
        # integral limit. LeRobot is followed: nothing here writes 25 on its own.
        Register("Minimum_Startup_Force", 24, 2, RW, EE, 16, unit="%", scale=_PERMILLE),
        # Dead bands in steps (SMS_STS_CW_DEAD/CCW_DEAD). chosen: 1 step each, as the copies.
        Register("CW_Dead_Zone", 26, 1, RW, EE, 1, unit="rad", scale=_STEP),
        Register("CCW_Dead_Zone", 27, 1, RW, EE, 1, unit="rad", scale=_STEP),
        # chosen: 500 (3.25 A) as the copies give it; the unit is Present_Current's.
        Register("Protection_Current", 28, 2, RW, EE, 500, unit="A", scale=_CURRENT_UNIT),
        Register("Angular_Resolution", 30, 1, RW, EE, 1),
        # SMS_STS_OFS_L/H: Present_Position = actual position - Homing_Offset (LeRobot), in
        # the servo's own encoding (OffsetRegister, encode_offset).
        OffsetRegister("Homing_Offset", 31, 2, RW, EE, 0, unit="rad", scale=_STEP),
        Register("Operating_Mode", 33, 1, RW, EE, int(OperatingMode.POSITION), valid=(0, 3)),
        # chosen: the copies' factory values; percentages as the copies give them, times raw
        # (the copies say 10 ms units; unconfirmed, so no SI scale is claimed).
        Register("Protective_Torque", 34, 1, RW, EE, 20, unit="%"),
        Register("Protection_Time", 35, 1, RW, EE, 200),
        Register("Overload_Torque", 36, 1, RW, EE, 80, unit="%"),
        Register("Velocity_closed_loop_P_proportional_coefficient", 37, 1, RW, EE, 10),
        Register("Over_Current_Protection_Time", 38, 1, RW, EE, 200),
        Register("Velocity_closed_loop_I_integral_coefficient", 39, 1, RW, EE, 200),
        # ---- RAM, read/write
        # 0 off, 1 on, 128 calibrate: the present position becomes MIDDLE.
        Register("Torque_Enable", 40, 1, RW, RAM, TORQUE_OFF),
        Register("Acceleration", 41, 1, RW, RAM, 0, unit="rad/s^2", scale=_ACC_UNIT),
        # chosen: MIDDLE, where the emulated servo's Present_Position starts.
        _position("Goal_Position", 42, RW, RAM, MIDDLE, sign_bit=15),
        # Its meaning depends on the mode (a time in position mode, SMS_STS_GOAL_TIME; the
        # open-loop drive in PWM mode, LeRobot): kept raw.
        Register("Goal_Time", 44, 2, RW, RAM, 0),
        # SMS_STS_GOAL_SPEED, in steps/s (50 steps/s = 0.732 rev/min). FTServo's examples
        # are not consistent here: a comment counting "V=60*0.732 rpm" beside a write of 2400.
        Register("Goal_Velocity", 46, 2, RW, RAM, 0, unit="rad/s", scale=_STEP, sign_bit=15),
        # chosen: 1000 (100 %), as Max_Torque_Limit.
        Register("Torque_Limit", 48, 2, RW, RAM, 1000, unit="%", scale=_PERMILLE),
        # chosen: LOCKED, so an emulated servo, like a powered-up real one per the reference's
        # pitfall, ignores EEPROM writes until a driver unlocks it.
        Register(LOCK_REGISTER, 55, 1, RW, RAM, LOCKED, valid=(0, 1)),
        # ---- RAM, read only: the feedback block 56..70 (FEEDBACK_ADDRESS, FEEDBACK_LENGTH)
        _position("Present_Position", 56, R, RAM, MIDDLE, sign_bit=15),
        Register("Present_Velocity", 58, 2, R, RAM, 0, unit="rad/s", scale=_STEP, sign_bit=15),
        Register("Present_Load", 60, 2, R, RAM, 0, unit="%", scale=_PERMILLE, sign_bit=10),
        # chosen: 7.4 V and 25 °C, an idle 7.4 V servo at room temperature.
        Register("Present_Voltage", 62, 1, R, RAM, 74, unit="V", scale=0.1),
        Register("Present_Temperature", 63, 1, R, RAM, 25, unit="degC"),
        # The error bits of the status byte (StatusError), as a register (LeRobot "Status").
        Register("Status", 65, 1, R, RAM, 0),
        Register("Moving", 66, 1, R, RAM, 0),
        Register("Present_Current", 69, 2, R, RAM, 0, unit="A", scale=_CURRENT_UNIT, sign_bit=15),
        # ---- LeRobot's "factory" area, kept raw (meanings vary between firmware versions).
        # chosen: EEPROM, as factory settings persist; LeRobot writes Maximum_Acceleration
        # (configure_motors), so an emulated servo must hold it.
        Register("Moving_Velocity_Threshold", 80, 1, RW, EE, 0),
        Register("DTs", 81, 1, RW, EE, 0),  # ms, per LeRobot
        Register("Velocity_Unit_factor", 82, 1, RW, EE, 0),
        Register("Hts", 83, 1, RW, EE, 0),  # ns, firmware 2.54 and later (LeRobot)
        Register("Maximum_Velocity_Limit", 84, 1, RW, EE, 0),
        Register("Maximum_Acceleration", 85, 1, RW, EE, 0),
        Register("Acceleration_Multiplier", 86, 1, RW, EE, 0),
    ]


def sts_series(model: str, model_number: int) -> ControlTable:
    """A control table of the SMS/STS series: the shared memory map, this model's number."""
    return ControlTable(
        model,
        model_number,
        tuple(_sts_registers(model_number)),
        fast_read_min_firmware=None,  # a Dynamixel instruction: Feetech has no Fast Sync Read
        # Unknown for the STS3215: effort is reported as Present_Load (drive %) instead.
        torque_constant=0.0,
    )


#: The STS3215, model number 777 (LeRobot MODEL_NUMBER_TABLE).
STS3215 = sts_series("STS3215", 777)

FEETECH_MODELS: dict[int, ControlTable] = {}


def register_feetech_model(table: ControlTable) -> None:
    """Make a Feetech model known to a Feetech driver's scan and to the emulator."""
    FEETECH_MODELS[table.model_number] = table


def feetech_model_by_number(model_number: int) -> ControlTable:
    try:
        return FEETECH_MODELS[model_number]
    except KeyError:
        known = ", ".join(f"{t.model} ({n})" for n, t in sorted(FEETECH_MODELS.items()))
        raise ParameterError(
            f"unknown Feetech model number {model_number}: known models are {known}"
        ) from None


def feetech_model_by_name(model: str) -> ControlTable:
    for t in FEETECH_MODELS.values():
        if t.model.lower() == model.lower():
            return t
    known = ", ".join(t.model for t in FEETECH_MODELS.values())
    raise ParameterError(f"unknown Feetech model {model!r}: known models are {known}")


register_feetech_model(STS3215)


# --------------------------------------------------------------------------- feedback block

#: Present_Position (56) to Present_Current (69-70) in one read: 15 bytes (FTServo SMS_STS.h
#: ``Mem[SMS_STS_PRESENT_CURRENT_H - SMS_STS_PRESENT_POSITION_L + 1]``, read by ``FeedBack``).
FEEDBACK_ADDRESS = 56
FEEDBACK_LENGTH = 15


@dataclass(frozen=True, slots=True)
class Feedback:
    """One servo's feedback block in SI units."""

    position: float  # rad, 0 at MIDDLE (Present_Position)
    speed: float  # rad/s (Present_Velocity)
    load: float  # % of full drive, signed (Present_Load)
    voltage: float  # V (Present_Voltage)
    temperature: float  # degC (Present_Temperature)
    moving: bool  # Moving
    current: float  # A, signed (Present_Current)


_FEEDBACK_FIELDS = {
    "position": "Present_Position",
    "speed": "Present_Velocity",
    "load": "Present_Load",
    "voltage": "Present_Voltage",
    "temperature": "Present_Temperature",
    "current": "Present_Current",
}


def decode_feedback_raw(
    data: bytes | bytearray | memoryview, table: ControlTable = STS3215
) -> dict[str, int]:
    """The raw value of every register in a feedback block, by register name.

    The gaps (64, 67-68) are skipped. Raises :class:`ParameterError` for a block that is not
    :data:`FEEDBACK_LENGTH` bytes or a value that is not valid sign-magnitude.
    """
    if len(data) != FEEDBACK_LENGTH:
        raise ParameterError(
            f"feedback block of {len(data)} bytes, expected {FEEDBACK_LENGTH} "
            f"(addresses {FEEDBACK_ADDRESS}..{FEEDBACK_ADDRESS + FEEDBACK_LENGTH - 1})"
        )
    view = memoryview(data)
    out = {}
    for r in table.covering(FEEDBACK_ADDRESS, FEEDBACK_LENGTH):
        offset = r.address - FEEDBACK_ADDRESS
        out[r.name] = r.decode(view[offset : offset + r.size])
    return out


def decode_feedback(
    data: bytes | bytearray | memoryview, table: ControlTable = STS3215
) -> Feedback:
    """A feedback block (the data of :func:`feedback_read`'s reply) in SI units, in one call."""
    raw = decode_feedback_raw(data, table)
    si = {field: table[name].to_si(raw[name]) for field, name in _FEEDBACK_FIELDS.items()}
    return Feedback(moving=bool(raw["Moving"]), **si)


def feedback_read(servo_id: int) -> Read:
    """The Read of one servo's feedback block."""
    return Read(servo_id, FEEDBACK_ADDRESS, FEEDBACK_LENGTH)


def feedback_sync_read(ids: tuple[int, ...]) -> SyncRead:
    """The Sync Read of several servos' feedback blocks (each answers with its own packet)."""
    return SyncRead(FEEDBACK_ADDRESS, FEEDBACK_LENGTH, ids)
