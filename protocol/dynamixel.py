"""Dynamixel Protocol 2.0: packets, CRC, byte stuffing and an incremental stream parser.

Everything a master (``drivers/dynamixel.py``) and a servo emulator (``sim_backend/``) need to
speak the protocol, with no I/O: build instruction packets, build status packets (including the
single-packet reply of Fast Sync/Bulk Read with its running CRCs), decode both directions, and
cut a byte stream that arrives in arbitrary chunks into packets while skipping garbage.

Facts are checked against the ROBOTIS e-manual's Protocol 2.0 page
(https://emanual.robotis.com/docs/en/dxl/protocol2/) and the official SDK; the test vectors in
``tests/test_dynamixel_protocol.py`` are the e-manual's own examples.

Packet layout (LEN counts every byte after itself, after stuffing)::

    instruction: FF FF FD 00 | ID | LEN_L LEN_H | INST | P1..Pn | CRC_L CRC_H
    status:      FF FF FD 00 | ID | LEN_L LEN_H | 55 | ERR | P1..Pn | CRC_L CRC_H
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from enum import IntEnum, IntFlag
from typing import ClassVar, Union

from hubotd.protocol.errors import (
    ChecksumError,
    HeaderError,
    LengthError,
    NodeIdError,
    ParameterError,
    UnknownCommandError,
)

HEADER = b"\xff\xff\xfd\x00"
#: The three bytes that byte stuffing protects; a fourth 0xFD after them is the stuffing byte.
_STUFF_PATTERN = b"\xff\xff\xfd"
_STUFFED = b"\xff\xff\xfd\xfd"

BROADCAST_ID = 0xFE
MAX_ID = 0xFC  # 253 (0xFD) and 255 (0xFF) are never ids, so they cannot look like header bytes

#: Bytes before the parameters: header (4) + id (1) + length (2) + instruction (1).
_PREFIX = 8
#: Smallest possible LEN: instruction + CRC.
_MIN_LENGTH = 3

#: Clear (0x10) option 0x01 must be followed by this fixed key (e-manual, "Clear").
CLEAR_MULTI_TURN_KEY = b"\x44\x58\x4c\x22"


class Instruction(IntEnum):
    """Instruction codes of Protocol 2.0 (e-manual, "Instruction")."""

    PING = 0x01
    READ = 0x02
    WRITE = 0x03
    REG_WRITE = 0x04
    ACTION = 0x05
    FACTORY_RESET = 0x06
    REBOOT = 0x08
    CLEAR = 0x10
    CONTROL_TABLE_BACKUP = 0x20
    STATUS = 0x55
    SYNC_READ = 0x82
    SYNC_WRITE = 0x83
    FAST_SYNC_READ = 0x8A
    BULK_READ = 0x92
    BULK_WRITE = 0x93
    FAST_BULK_READ = 0x9A


class ErrorNumber(IntEnum):
    """Bits 0-6 of a status packet's error byte: an error *number*, not flags."""

    NONE = 0
    RESULT_FAIL = 1
    INSTRUCTION = 2
    CRC = 3
    DATA_RANGE = 4
    DATA_LENGTH = 5
    DATA_LIMIT = 6
    ACCESS = 7


#: Bit 7 of the error byte: the device has a hardware fault; read Hardware Error Status (70).
ALERT_BIT = 0x80


class FactoryResetMode(IntEnum):
    """Parameter of Factory Reset (0x06)."""

    ALL = 0xFF
    EXCEPT_ID = 0x01
    EXCEPT_ID_AND_BAUD = 0x02


class HardwareError(IntFlag):
    """Hardware Error Status (address 70) bits of the X series."""

    INPUT_VOLTAGE = 0x01
    OVERHEATING = 0x04
    MOTOR_ENCODER = 0x08
    ELECTRICAL_SHOCK = 0x10
    OVERLOAD = 0x20


@dataclass(frozen=True, slots=True)
class StatusError:
    """A decoded status error byte."""

    alert: bool
    number: int

    @classmethod
    def from_byte(cls, value: int) -> StatusError:
        return cls(alert=bool(value & ALERT_BIT), number=value & 0x7F)

    def to_byte(self) -> int:
        return (ALERT_BIT if self.alert else 0) | (self.number & 0x7F)

    @property
    def ok(self) -> bool:
        """True when no error number is set (the alert bit may still be)."""
        return self.number == ErrorNumber.NONE

    def describe(self) -> str:
        try:
            name = ErrorNumber(self.number).name
        except ValueError:
            name = f"UNKNOWN_{self.number}"
        return name + (" + ALERT (hardware error)" if self.alert else "")


def describe_hardware_error(bits: int) -> list[str]:
    """The names of the Hardware Error Status bits set in ``bits`` (unknown bits in hex)."""
    names = [flag.name or "" for flag in HardwareError if bits & flag]
    unknown = bits & ~sum(HardwareError) & 0xFF
    if unknown:
        names.append(f"0x{unknown:02X}")
    return names


# --------------------------------------------------------------------------- CRC and stuffing


def _make_crc_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return tuple(table)


_CRC_TABLE = _make_crc_table()


def crc16_table(data: bytes | bytearray | memoryview, crc: int = 0) -> int:
    """CRC-16/BUYPASS by a 256-entry table, in Python: the reference, and the fallback."""
    table = _CRC_TABLE
    for b in data:
        crc = ((crc << 8) & 0xFFFF) ^ table[((crc >> 8) ^ b) & 0xFF]
    return crc


_umts: Callable[[bytes | bytearray | memoryview, int], int] | None
try:  # A compiled CRC: ~0.1 µs for a 176-byte reply against ~20 µs for the table loop.
    from fastcrc import crc16 as _fastcrc16

    _umts = _fastcrc16.umts  # CRC-16/UMTS is BUYPASS: poly 0x8005, init 0, no reflection
except ImportError:  # pragma: no cover - fastcrc ships wheels for every platform we run on
    _umts = None


def crc16(data: bytes | bytearray | memoryview, crc: int = 0) -> int:
    """CRC-16/BUYPASS (poly 0x8005, init 0, no reflection): check value 0xFEE8 for b"123456789".

    ``crc`` continues a running CRC, which Fast Sync Read replies need. Computed by ``fastcrc``
    where it is installed (a dependency), else by :func:`crc16_table`; tests check they agree.
    """
    if _umts is None:
        return crc16_table(data, crc)
    value: int = _umts(data, crc)
    return value


#: :func:`crc16` without the wrapper (the compiled function itself where fastcrc is installed),
#: for a loop that calls it once per Fast Sync Read slot: same arguments, same value.
crc16_fast: Callable[[bytes | bytearray | memoryview, int], int] = (
    _umts if _umts is not None else crc16_table
)


def stuff(body: bytes) -> bytes:
    """Insert 0xFD after every ``FF FF FD`` of the instruction/parameter field."""
    return body.replace(_STUFF_PATTERN, _STUFFED) if _STUFF_PATTERN in body else body


def unstuff(body: bytes) -> bytes:
    """Remove the stuffing byte from every ``FF FF FD FD``."""
    return body.replace(_STUFFED, _STUFF_PATTERN) if _STUFFED in body else body


def _check_id(dxl_id: int, *, allow_broadcast: bool = True) -> None:
    if not (0 <= dxl_id <= MAX_ID or (allow_broadcast and dxl_id == BROADCAST_ID)):
        allowed = f"0..{MAX_ID}" + (f" or {BROADCAST_ID} (broadcast)" if allow_broadcast else "")
        raise NodeIdError(f"Dynamixel id {dxl_id} is out of range: expected {allowed}")


def _frame(dxl_id: int, body: bytes, *, stuffed: bool = True) -> bytes:
    """Header + id + LEN + body (+ stuffing) + CRC: the one place every packet is assembled."""
    if stuffed:
        body = stuff(body)
    length = len(body) + 2
    if length > 0xFFFF:
        raise LengthError(f"packet body of {len(body)} bytes does not fit the 16-bit LEN field")
    raw = HEADER + struct.pack("<BH", dxl_id, length) + body
    return raw + struct.pack("<H", crc16(raw))


# --------------------------------------------------------------------------- packets


@dataclass(frozen=True, slots=True)
class InstructionPacket:
    """A decoded instruction packet (master → device). ``params`` are unstuffed."""

    id: int
    instruction: int
    params: bytes = b""

    def encode(self) -> bytes:
        _check_id(self.id)
        return _frame(self.id, bytes((self.instruction,)) + self.params)


@dataclass(frozen=True, slots=True)
class StatusPacket:
    """A decoded status packet (device → master). ``params`` are unstuffed.

    A Fast Sync/Bulk Read reply is a status packet with id 0xFE whose body is not stuffed; it is
    kept here with ``raw`` so that :func:`decode_fast_status` can check its running CRCs.
    """

    id: int
    error: int
    params: bytes = b""
    raw: bytes = field(default=b"", compare=False, repr=False)

    @property
    def status(self) -> StatusError:
        return StatusError.from_byte(self.error)

    @property
    def is_fast_reply(self) -> bool:
        return self.id == BROADCAST_ID

    def encode(self) -> bytes:
        _check_id(self.id, allow_broadcast=False)
        return _frame(self.id, bytes((Instruction.STATUS, self.error)) + self.params)


Packet = Union[InstructionPacket, StatusPacket]  # noqa: UP007 - readable alias at runtime too


def encode_status(dxl_id: int, error: int = 0, params: bytes = b"") -> bytes:
    """The status packet a device sends: error byte (see :class:`StatusError`) and parameters."""
    return StatusPacket(dxl_id, error, params).encode()


@dataclass(frozen=True, slots=True)
class FastStatusEntry:
    """One device's slot in a Fast Sync/Bulk Read reply."""

    id: int
    error: int
    data: bytes


def encode_fast_status(entries: Sequence[FastStatusEntry]) -> bytes:
    """The single status packet (id 0xFE) that answers Fast Sync Read or Fast Bulk Read.

    Layout ``FF FF FD 00 FE LEN 55 [ERR ID DATA CRC]×n``: each slot's CRC is the running CRC of
    the whole packet up to that slot, and the last one doubles as the packet CRC. Not stuffed.
    """
    if not entries:
        raise ParameterError("a fast status reply needs at least one device entry")
    length = 1 + sum(len(e.data) + 4 for e in entries)
    if length > 0xFFFF:
        raise LengthError(f"fast status reply of LEN {length} does not fit the 16-bit LEN field")
    out = bytearray(HEADER)
    out += struct.pack("<BHB", BROADCAST_ID, length, Instruction.STATUS)
    crc = 0
    done = 0
    for entry in entries:
        if not 0 <= entry.id <= MAX_ID:
            _check_id(entry.id, allow_broadcast=False)  # raises, with the reason
        out.append(entry.error & 0xFF)
        out.append(entry.id)
        out += entry.data
        crc = crc16(out[done:], crc)
        done = len(out)  # the next slot's running CRC also covers this slot's CRC bytes
        out += crc.to_bytes(2, "little")
    return bytes(out)


def decode_fast_status(packet: StatusPacket, lengths: Sequence[int]) -> list[FastStatusEntry]:
    """Split a fast reply into per-device entries, given each slot's data length in order.

    Every slot's running CRC is checked; a mismatch raises :class:`ChecksumError` naming the slot.
    """
    raw = packet.raw
    if not packet.is_fast_reply or len(raw) < _PREFIX + 2:
        raise HeaderError("not a fast status reply: expected a status packet with id 0xFE")
    expected = 1 + sum(n + 4 for n in lengths)
    length = raw[5] | raw[6] << 8
    if length != expected:
        raise LengthError(
            f"fast status reply LEN is {length}, expected {expected} "
            f"for slot lengths {list(lengths)}"
        )
    entries = []
    pos = _PREFIX
    crc = 0
    done = 0
    for index, n in enumerate(lengths):
        error, dxl_id = raw[pos], raw[pos + 1]
        data = raw[pos + 2 : pos + 2 + n]
        end = pos + 2 + n
        crc = crc16(raw[done:end], crc)
        got = raw[end] | raw[end + 1] << 8
        if got != crc:
            raise ChecksumError(
                f"fast status slot {index} (id {dxl_id}): CRC 0x{got:04X}, expected 0x{crc:04X}"
            )
        entries.append(FastStatusEntry(dxl_id, error, bytes(data)))
        done, pos = end, end + 2
    return entries


def decode(raw: bytes) -> Packet:
    """Decode exactly one packet. Raises a :class:`~hubotd.protocol.errors.ProtocolError`."""
    if len(raw) < _PREFIX + 2:
        raise LengthError(f"packet of {len(raw)} bytes is shorter than the minimum of 10")
    if raw[:4] != HEADER:
        raise HeaderError(f"packet starts with {raw[:4].hex(' ')}, expected ff ff fd 00")
    length = raw[5] | raw[6] << 8
    if length < _MIN_LENGTH or len(raw) != 7 + length:
        raise LengthError(f"LEN field says {length}, packet carries {len(raw) - 7} bytes after it")
    return _decode_checked(raw, check_crc=True)


def _decode_checked(raw: bytes, *, check_crc: bool) -> Packet:
    if check_crc:
        got = raw[-2] | raw[-1] << 8
        want = crc16(memoryview(raw)[:-2])
        if got != want:
            raise ChecksumError(f"packet CRC is 0x{got:04X}, expected 0x{want:04X}")
    dxl_id = raw[4]
    instruction = raw[7]
    if instruction == Instruction.STATUS:
        if len(raw) < _PREFIX + 3:
            raise LengthError("status packet has no error byte: expected LEN >= 4")
        if dxl_id == BROADCAST_ID:  # fast reply: not stuffed, params are the slots as sent
            return StatusPacket(dxl_id, raw[8], bytes(raw[9:-2]), bytes(raw))
        return StatusPacket(dxl_id, raw[8], unstuff(bytes(raw[9:-2])), bytes(raw))
    return InstructionPacket(dxl_id, instruction, unstuff(bytes(raw[8:-2])))


# --------------------------------------------------------------------------- instructions
#
# One small frozen class per instruction: built by the master, decoded by the emulator with
# :func:`parse_request`. ``encode()`` gives the bytes on the wire.


class Request:
    """Base of the typed instructions."""

    INSTRUCTION: ClassVar[Instruction]

    def to_packet(self) -> InstructionPacket:  # pragma: no cover - every subclass overrides
        raise NotImplementedError

    def encode(self) -> bytes:
        return self.to_packet().encode()

    def expects_reply(self) -> bool:
        """Whether a device answers this request with (at least) one status packet."""
        return True


@dataclass(frozen=True, slots=True)
class Ping(Request):
    INSTRUCTION: ClassVar[Instruction] = Instruction.PING
    id: int

    def to_packet(self) -> InstructionPacket:
        return InstructionPacket(self.id, Instruction.PING)


@dataclass(frozen=True, slots=True)
class Read(Request):
    INSTRUCTION: ClassVar[Instruction] = Instruction.READ
    id: int
    address: int
    length: int

    def to_packet(self) -> InstructionPacket:
        _check_id(self.id, allow_broadcast=False)
        return InstructionPacket(self.id, Instruction.READ, _u16(self.address, self.length))


@dataclass(frozen=True, slots=True)
class Write(Request):
    INSTRUCTION: ClassVar[Instruction] = Instruction.WRITE
    id: int
    address: int
    data: bytes

    def to_packet(self) -> InstructionPacket:
        return InstructionPacket(self.id, self.INSTRUCTION, _u16(self.address) + self.data)

    def expects_reply(self) -> bool:
        return self.id != BROADCAST_ID


@dataclass(frozen=True, slots=True)
class RegWrite(Request):
    INSTRUCTION: ClassVar[Instruction] = Instruction.REG_WRITE
    id: int
    address: int
    data: bytes

    def to_packet(self) -> InstructionPacket:
        return InstructionPacket(self.id, self.INSTRUCTION, _u16(self.address) + self.data)

    def expects_reply(self) -> bool:
        return self.id != BROADCAST_ID


@dataclass(frozen=True, slots=True)
class Action(Request):
    INSTRUCTION: ClassVar[Instruction] = Instruction.ACTION
    id: int

    def to_packet(self) -> InstructionPacket:
        return InstructionPacket(self.id, Instruction.ACTION)

    def expects_reply(self) -> bool:
        return self.id != BROADCAST_ID


@dataclass(frozen=True, slots=True)
class FactoryReset(Request):
    INSTRUCTION: ClassVar[Instruction] = Instruction.FACTORY_RESET
    id: int
    mode: int = FactoryResetMode.EXCEPT_ID_AND_BAUD

    def to_packet(self) -> InstructionPacket:
        return InstructionPacket(self.id, Instruction.FACTORY_RESET, bytes((self.mode,)))

    def expects_reply(self) -> bool:
        return self.id != BROADCAST_ID


@dataclass(frozen=True, slots=True)
class Reboot(Request):
    INSTRUCTION: ClassVar[Instruction] = Instruction.REBOOT
    id: int

    def to_packet(self) -> InstructionPacket:
        return InstructionPacket(self.id, Instruction.REBOOT)

    def expects_reply(self) -> bool:
        return self.id != BROADCAST_ID


@dataclass(frozen=True, slots=True)
class Clear(Request):
    """Clear (0x10); option 0x01 resets the multi-turn position and carries a fixed key."""

    INSTRUCTION: ClassVar[Instruction] = Instruction.CLEAR
    id: int
    option: int = 0x01
    key: bytes = CLEAR_MULTI_TURN_KEY

    def to_packet(self) -> InstructionPacket:
        return InstructionPacket(self.id, Instruction.CLEAR, bytes((self.option,)) + self.key)

    def expects_reply(self) -> bool:
        return self.id != BROADCAST_ID


@dataclass(frozen=True, slots=True)
class SyncRead(Request):
    """Sync Read (0x82), or Fast Sync Read (0x8A) when ``fast``: same address/length for all."""

    INSTRUCTION: ClassVar[Instruction] = Instruction.SYNC_READ
    address: int
    length: int
    ids: tuple[int, ...]
    fast: bool = False

    def to_packet(self) -> InstructionPacket:
        for dxl_id in self.ids:
            _check_id(dxl_id, allow_broadcast=False)
        inst = Instruction.FAST_SYNC_READ if self.fast else Instruction.SYNC_READ
        return InstructionPacket(
            BROADCAST_ID, inst, _u16(self.address, self.length) + bytes(self.ids)
        )


@dataclass(frozen=True, slots=True)
class SyncWrite(Request):
    """Sync Write (0x83): ``(id, data)`` pairs, every data of ``length`` bytes. No reply."""

    INSTRUCTION: ClassVar[Instruction] = Instruction.SYNC_WRITE
    address: int
    length: int
    data: tuple[tuple[int, bytes], ...]

    @classmethod
    def of(cls, address: int, length: int, data: Mapping[int, bytes]) -> SyncWrite:
        return cls(address, length, tuple(data.items()))

    def to_packet(self) -> InstructionPacket:
        parts = [_u16(self.address, self.length)]
        for dxl_id, chunk in self.data:
            _check_id(dxl_id, allow_broadcast=False)
            if len(chunk) != self.length:
                raise ParameterError(
                    f"sync write data for id {dxl_id} is {len(chunk)} bytes, expected {self.length}"
                )
            parts.append(bytes((dxl_id,)))
            parts.append(chunk)
        return InstructionPacket(BROADCAST_ID, Instruction.SYNC_WRITE, b"".join(parts))

    def expects_reply(self) -> bool:
        return False


@dataclass(frozen=True, slots=True)
class BulkRead(Request):
    """Bulk Read (0x92), or Fast Bulk Read (0x9A): ``(id, address, length)`` per device."""

    INSTRUCTION: ClassVar[Instruction] = Instruction.BULK_READ
    entries: tuple[tuple[int, int, int], ...]
    fast: bool = False

    def to_packet(self) -> InstructionPacket:
        parts = []
        for dxl_id, address, length in self.entries:
            _check_id(dxl_id, allow_broadcast=False)
            parts.append(bytes((dxl_id,)) + _u16(address, length))
        inst = Instruction.FAST_BULK_READ if self.fast else Instruction.BULK_READ
        return InstructionPacket(BROADCAST_ID, inst, b"".join(parts))


@dataclass(frozen=True, slots=True)
class BulkWrite(Request):
    """Bulk Write (0x93): ``(id, address, data)`` per device. No reply."""

    INSTRUCTION: ClassVar[Instruction] = Instruction.BULK_WRITE
    entries: tuple[tuple[int, int, bytes], ...]

    def to_packet(self) -> InstructionPacket:
        parts = []
        for dxl_id, address, chunk in self.entries:
            _check_id(dxl_id, allow_broadcast=False)
            parts.append(bytes((dxl_id,)) + _u16(address, len(chunk)) + chunk)
        return InstructionPacket(BROADCAST_ID, Instruction.BULK_WRITE, b"".join(parts))

    def expects_reply(self) -> bool:
        return False


AnyRequest = Union[  # noqa: UP007
    Ping, Read, Write, RegWrite, Action, FactoryReset, Reboot, Clear, SyncRead, SyncWrite,
    BulkRead, BulkWrite,
]  # fmt: skip


def _u16(*values: int) -> bytes:
    for v in values:
        if not 0 <= v <= 0xFFFF:
            raise ParameterError(f"value {v} does not fit an unsigned 16-bit field (0..65535)")
    return struct.pack(f"<{len(values)}H", *values)


def _need(packet: InstructionPacket, n: int, what: str, *, exact: bool = True) -> None:
    got = len(packet.params)
    if (got != n) if exact else (got < n):
        name = _instruction_name(packet.instruction)
        rel = "" if exact else "at least "
        raise ParameterError(
            f"{name} to id {packet.id}: {got} parameter bytes, expected {rel}{n} ({what})"
        )


def _instruction_name(code: int) -> str:
    try:
        return Instruction(code).name
    except ValueError:
        return f"instruction 0x{code:02X}"


def parse_request(packet: InstructionPacket) -> AnyRequest:
    """Turn a decoded instruction packet into its typed request (the emulator's entry point).

    Raises :class:`UnknownCommandError` for an undefined instruction (a device answers it with
    Instruction Error) and :class:`ParameterError` for malformed parameters (Data Length Error).
    """
    inst, p, dxl_id = packet.instruction, packet.params, packet.id
    if inst == Instruction.PING:
        return Ping(dxl_id)
    if inst == Instruction.READ:
        _need(packet, 4, "address, length")
        address, length = struct.unpack("<HH", p)
        return Read(dxl_id, address, length)
    if inst in (Instruction.WRITE, Instruction.REG_WRITE):
        _need(packet, 3, "address and at least one data byte", exact=False)
        cls = Write if inst == Instruction.WRITE else RegWrite
        return cls(dxl_id, p[0] | p[1] << 8, p[2:])
    if inst == Instruction.ACTION:
        return Action(dxl_id)
    if inst == Instruction.FACTORY_RESET:
        _need(packet, 1, "reset mode")
        return FactoryReset(dxl_id, p[0])
    if inst == Instruction.REBOOT:
        return Reboot(dxl_id)
    if inst == Instruction.CLEAR:
        _need(packet, 1, "option and key", exact=False)
        return Clear(dxl_id, p[0], p[1:])
    if inst in (Instruction.SYNC_READ, Instruction.FAST_SYNC_READ):
        _need(packet, 5, "address, length, one id or more", exact=False)
        address, length = struct.unpack_from("<HH", p)
        return SyncRead(address, length, tuple(p[4:]), fast=inst == Instruction.FAST_SYNC_READ)
    if inst == Instruction.SYNC_WRITE:
        _need(packet, 4, "address, length", exact=False)
        address, length = struct.unpack_from("<HH", p)
        body = p[4:]
        stride = length + 1
        if length == 0 or len(body) % stride:
            raise ParameterError(
                f"SYNC_WRITE: {len(body)} bytes after address/length is not a multiple of "
                f"1 + data length ({stride})"
            )
        pairs = tuple((body[i], body[i + 1 : i + stride]) for i in range(0, len(body), stride))
        return SyncWrite(address, length, pairs)
    if inst in (Instruction.BULK_READ, Instruction.FAST_BULK_READ):
        if not p or len(p) % 5:
            raise ParameterError(
                f"{_instruction_name(inst)}: {len(p)} parameter bytes, expected a multiple of 5 "
                "(id, address, length per device)"
            )
        entries = tuple(
            (p[i], p[i + 1] | p[i + 2] << 8, p[i + 3] | p[i + 4] << 8) for i in range(0, len(p), 5)
        )
        return BulkRead(entries, fast=inst == Instruction.FAST_BULK_READ)
    if inst == Instruction.BULK_WRITE:
        entries_w: list[tuple[int, int, bytes]] = []
        i = 0
        while i < len(p):
            if i + 5 > len(p):
                raise ParameterError(f"BULK_WRITE: entry at byte {i} is truncated (needs 5 bytes)")
            address, length = p[i + 1] | p[i + 2] << 8, p[i + 3] | p[i + 4] << 8
            if i + 5 + length > len(p):
                raise ParameterError(
                    f"BULK_WRITE: entry for id {p[i]} announces {length} data bytes, "
                    f"{len(p) - i - 5} present"
                )
            entries_w.append((p[i], address, p[i + 5 : i + 5 + length]))
            i += 5 + length
        if not entries_w:
            raise ParameterError("BULK_WRITE: no entries, expected at least one")
        return BulkWrite(tuple(entries_w))
    raise UnknownCommandError(f"undefined instruction 0x{inst:02X} to id {dxl_id}")


# --------------------------------------------------------------------------- stream parser


@dataclass(slots=True)
class ParserStats:
    """What the stream parser saw, by kind. A driver reports these as bus error counters."""

    packets: int = 0
    garbage_bytes: int = 0  # bytes skipped while looking for a header
    bad_crc: int = 0
    bad_length: int = 0  # LEN field below the minimum or above the parser's limit
    truncated: int = 0  # a packet cut short by the start of another, valid, one

    def errors(self) -> int:
        return self.bad_crc + self.bad_length + self.truncated


class PacketParser:
    """Incremental Protocol 2.0 stream parser.

    :meth:`feed` takes bytes in any chunking and returns the complete packets found, in order.
    Garbage before a header is skipped; a packet with a bad CRC or an impossible LEN is counted
    and dropped, and the search resumes one byte after its header, so a valid packet that
    follows the damage is never lost. A packet that is still incomplete is given up as soon as a
    complete, CRC-valid packet is found starting inside its announced span (a cut-short packet
    would otherwise hold back everything behind it until its announced length arrived).
    """

    def __init__(self, max_length: int = 4096) -> None:
        if max_length < _MIN_LENGTH:
            raise ValueError(f"max_length must be at least {_MIN_LENGTH}, got {max_length}")
        self.max_length = max_length
        self.stats = ParserStats()
        self._buf = bytearray()

    @property
    def pending(self) -> int:
        """Bytes held back waiting for the rest of a packet."""
        return len(self._buf)

    def clear(self) -> None:
        """Forget buffered bytes (a master does this before a new transaction)."""
        self.stats.garbage_bytes += len(self._buf)
        self._buf.clear()

    def feed(self, data: bytes | bytearray | memoryview) -> list[Packet]:
        buf = self._buf
        buf += data
        out: list[Packet] = []
        pos = 0
        stats = self.stats
        while True:
            start = buf.find(HEADER, pos)
            if start < 0:
                # Keep a possible partial header (up to 3 bytes) for the next chunk.
                keep = _partial_header_len(buf)
                stats.garbage_bytes += len(buf) - pos - keep
                pos = len(buf) - keep
                break
            stats.garbage_bytes += start - pos
            pos = start
            status, packet, end = self._try_at(buf, start)
            if status is _OK:
                assert packet is not None
                out.append(packet)
                stats.packets += 1
                pos = end
            elif status is _BAD_LENGTH:
                stats.bad_length += 1
                stats.garbage_bytes += 1
                pos = start + 1
            elif status is _BAD_CRC:
                stats.bad_crc += 1
                stats.garbage_bytes += 1
                pos = start + 1
            else:  # incomplete
                if self._valid_packet_inside(buf, start, end):
                    stats.truncated += 1
                    stats.garbage_bytes += 1
                    pos = start + 1
                    continue
                break
        del buf[:pos]
        return out

    def _try_at(self, buf: bytearray, start: int) -> tuple[object, Packet | None, int]:
        """Classify the candidate packet at ``start``; ``end`` is its announced end."""
        if len(buf) < start + 7:
            return _INCOMPLETE, None, start + 7
        length = buf[start + 5] | buf[start + 6] << 8
        if length < _MIN_LENGTH or length > self.max_length:
            return _BAD_LENGTH, None, start + 1
        end = start + 7 + length
        if len(buf) < end:
            return _INCOMPLETE, None, end
        raw = bytes(buf[start:end])
        if (raw[-2] | raw[-1] << 8) != crc16(memoryview(raw)[:-2]):
            return _BAD_CRC, None, end
        try:
            packet = _decode_checked(raw, check_crc=False)
        except LengthError:
            return _BAD_LENGTH, None, start + 1
        return _OK, packet, end

    def _valid_packet_inside(self, buf: bytearray, start: int, end: int) -> bool:
        j = buf.find(HEADER, start + 1, min(end, len(buf)))
        while j >= 0:
            status, _, _ = self._try_at(buf, j)
            if status is _OK:
                return True
            j = buf.find(HEADER, j + 1, min(end, len(buf)))
        return False


_OK = object()
_BAD_LENGTH = object()
_BAD_CRC = object()
_INCOMPLETE = object()


def _partial_header_len(buf: bytearray) -> int:
    for k in (3, 2, 1):
        if len(buf) >= k and buf[-k:] == HEADER[:k]:
            return k
    return 0


def split_packets(data: bytes) -> list[Packet]:
    """Convenience: every packet in one complete byte string."""
    return PacketParser().feed(data)


def iter_encode(requests: Iterable[Request]) -> bytes:
    """The bytes of several requests sent back to back."""
    return b"".join(r.encode() for r in requests)
