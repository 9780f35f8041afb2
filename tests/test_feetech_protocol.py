"""Feetech SCS/STS codec and the STS3215 table: vectors from Feetech's own SDK, round trips, every
bad input, sign-magnitude against the SDK's macros, and the stream parser under fuzzing.

The SDK (``scservo_sdk``, the ``feetech-servo-sdk`` package) is driven through
:class:`RecordingPort`, a stand-in for its serial port only: its PacketHandler and group classes
build and parse every byte themselves.
"""

from __future__ import annotations

import itertools
import math
from typing import Any

import pytest
import scservo_sdk as scs
from hypothesis import given, settings
from hypothesis import strategies as st

from hubotd.protocol import control_table as ct
from hubotd.protocol import feetech as ft
from hubotd.protocol import feetech_table as ftt
from hubotd.protocol.errors import (
    ChecksumError,
    HeaderError,
    LengthError,
    NodeIdError,
    ParameterError,
    ProtocolError,
    UnknownCommandError,
)

INSTR, STATUS = ft.PacketKind.INSTRUCTION, ft.PacketKind.STATUS
T = ftt.STS3215


def h(text: str) -> bytes:
    return bytes.fromhex(text)


# --------------------------------------------------------------------------- the SDK as reference


class RecordingPort:
    """The serial port boundary of ``scservo_sdk.PortHandler``: what the SDK writes is recorded,
    what it reads comes from ``reply``. Nothing more arrives later, so a wait times out at once."""

    def __init__(self, reply: bytes = b"") -> None:
        self.written = bytearray()
        self.rx = bytearray(reply)
        self.is_using = False

    def clearPort(self) -> None:
        """Nothing stale to drop: the replies are given whole, before the SDK asks."""

    def writePort(self, packet: list[int]) -> int:
        self.written += bytes(packet)
        return len(packet)

    def readPort(self, length: int) -> bytes:
        chunk = bytes(self.rx[:length])
        del self.rx[:length]
        return chunk

    def setPacketTimeout(self, packet_length: int) -> None:
        """No clock to set: :meth:`isPacketTimeout` is always True (nothing arrives later)."""

    def setPacketTimeoutMillis(self, msec: float) -> None:
        """As :meth:`setPacketTimeout`."""

    def isPacketTimeout(self) -> bool:
        return True

    def getBaudRate(self) -> int:
        return 1_000_000


@pytest.fixture
def ph() -> Any:
    return scs.PacketHandler(0)  # STS/SMS: little-endian (it sets the SDK's global byte order)


def sdk_bytes(ph: Any, call: Any, reply: bytes = b"") -> tuple[bytes, Any]:
    port = RecordingPort(reply)
    result = call(ph, port)
    return bytes(port.written), result


def _sync_read_tx(ph: Any, port: Any) -> Any:
    group = scs.GroupSyncRead(port, ph, 56, 2)
    for servo_id in (1, 2, 6):
        group.addParam(servo_id)
    return group.txPacket()


def _sync_write_tx(ph: Any, port: Any) -> Any:
    group = scs.GroupSyncWrite(port, ph, 42, 2)
    group.addParam(1, [0x00, 0x08])
    group.addParam(4, [0xFF, 0x0F])
    return group.txPacket()


def _broadcast_ping_tx(ph: Any, port: Any) -> Any:
    # As LeRobot's FeetechMotorsBus._broadcast_ping: the SDK's ping refuses the broadcast id.
    packet = [0] * 6
    packet[scs.PKT_ID], packet[scs.PKT_LENGTH] = scs.BROADCAST_ID, 2
    packet[scs.PKT_INSTRUCTION] = scs.INST_PING
    return ph.txPacket(port, packet)


SDK_VECTORS = [
    # (what the SDK is asked to do, the request it must have put on the wire)
    (lambda ph, port: ph.readTxRx(port, 1, 56, 15), ft.Read(1, 56, 15)),
    (lambda ph, port: ph.read1ByteTxRx(port, 7, 63), ft.Read(7, 63, 1)),
    (lambda ph, port: ph.read2ByteTxRx(port, 2, 56), ft.Read(2, 56, 2)),
    (lambda ph, port: ph.write1ByteTxRx(port, 1, 55, 0), ft.Write(1, 55, b"\x00")),
    (lambda ph, port: ph.write2ByteTxRx(port, 3, 42, 2048), ft.Write(3, 42, h("00 08"))),
    (
        lambda ph, port: ph.write4ByteTxRx(port, 3, 42, 0x01020304),
        ft.Write(3, 42, h("04 03 02 01")),
    ),
    (
        lambda ph, port: ph.writeTxOnly(port, scs.BROADCAST_ID, 40, 1, [1]),
        ft.Write(ft.BROADCAST_ID, 40, b"\x01"),
    ),
    (
        lambda ph, port: ph.regWriteTxRx(port, 2, 41, 7, [50, 0xFF, 0x0F, 0, 0, 0x60, 0x09]),
        ft.RegWrite(2, 41, h("32 ff 0f 00 00 60 09")),
    ),
    (lambda ph, port: ph.action(port, scs.BROADCAST_ID), ft.Action()),
    (lambda ph, port: ph.action(port, 5), ft.Action(5)),
    (_sync_read_tx, ft.SyncRead(56, 2, (1, 2, 6))),
    (_sync_write_tx, ft.SyncWrite.of(42, 2, {1: h("00 08"), 4: h("ff 0f")})),
    (_broadcast_ping_tx, ft.Ping(ft.BROADCAST_ID)),
]


@pytest.mark.parametrize(("call", "request_"), SDK_VECTORS, ids=lambda v: type(v).__name__)
def test_sdk_instruction_vectors(ph: Any, call: Any, request_: ft.Request) -> None:
    wire, _ = sdk_bytes(ph, call)
    assert request_.encode() == wire
    packet = ft.decode_instruction(wire)
    assert ft.parse_request(packet) == request_
    assert ft.split_packets(wire, INSTR) == [packet]


def test_checksum_of_the_shortest_packet(ph: Any) -> None:
    # ~(1 + 2 + 1) & 0xFF = 0xFB; the header is not summed.
    assert ft.checksum(h("01 02 01")) == 0xFB
    assert ft.Ping(1).encode() == h("ff ff 01 02 01 fb")
    # the SDK's ping sends exactly that, then reads the model number at address 3
    reply = ft.encode_status(1) + ft.encode_status(1, 0, ft.u16(777))
    wire, (model, result, error) = sdk_bytes(ph, lambda ph, port: ph.ping(port, 1), reply)
    assert wire == ft.Ping(1).encode() + ft.Read(1, 3, 2).encode()
    assert (model, result, error) == (777, scs.COMM_SUCCESS, 0)
    assert T["Model_Number"].address == 3


def test_sdk_reads_our_status_packets(ph: Any) -> None:
    data = bytes(range(15))
    reply = ft.encode_status(4, ft.StatusError.OVERLOAD, data)
    _, (got, result, error) = sdk_bytes(ph, lambda ph, port: ph.readTxRx(port, 4, 56, 15), reply)
    assert (bytes(got), result, error) == (data, scs.COMM_SUCCESS, 0x20)
    assert ph.getRxPacketError(error) == "[RxPacketError] Overload error!"
    _, (value, result, _) = sdk_bytes(
        ph, lambda ph, port: ph.read2ByteTxRx(port, 4, 56), ft.encode_status(4, 0, h("34 12"))
    )
    assert (value, result) == (0x1234, scs.COMM_SUCCESS)


def test_sync_read_is_answered_by_each_servo_in_the_order_of_the_ids(ph: Any) -> None:
    request = ft.SyncRead(56, 2, (3, 1, 2))
    data = {1: ft.u16(100), 2: ft.u16(200), 3: ft.u16(300)}
    reply = ft.encode_sync_read_replies(request, data, errors={2: ft.StatusError.OVERHEAT})
    packets = ft.split_packets(reply, STATUS)
    assert [p.id for p in packets] == [3, 1, 2]
    assert all(isinstance(p, ft.StatusPacket) for p in packets)
    port = RecordingPort(reply)
    group = scs.GroupSyncRead(port, ph, 56, 2)
    for servo_id in request.ids:
        group.addParam(servo_id)
    assert group.txRxPacket() == scs.COMM_SUCCESS
    assert bytes(port.written) == request.encode()
    assert [group.getData(i, 56, 2) for i in (1, 2, 3)] == [100, 200, 300]
    status = [p for p in packets if isinstance(p, ft.StatusPacket)]
    matched = ft.match_sync_read_replies(request, status)
    assert list(matched) == [3, 1, 2] and matched[2].errors == ft.StatusError.OVERHEAT


def test_sync_read_replies_leave_absent_servos_silent_and_check_lengths() -> None:
    request = ft.SyncRead(56, 2, (1, 2))
    assert ft.encode_sync_read_replies(request, {2: b"\x01\x02"}) == ft.encode_status(
        2, 0, b"\x01\x02"
    )
    with pytest.raises(ParameterError, match="id 1 is 3 bytes, expected 2"):
        ft.encode_sync_read_replies(request, {1: b"\x00\x00\x00"})
    with pytest.raises(ParameterError, match=r"ids \[9\] that were not asked"):
        ft.encode_sync_read_replies(request, {9: b"\x00\x00"})
    with pytest.raises(ParameterError, match="id 7, which was not asked"):
        ft.match_sync_read_replies(request, [ft.StatusPacket(7, 0, b"\x00\x00")])
    with pytest.raises(ParameterError, match="second reply from id 1"):
        ft.match_sync_read_replies(request, [ft.StatusPacket(1, 0, b"\0\0")] * 2)
    with pytest.raises(ParameterError, match="carries 1 bytes, expected 2"):
        ft.match_sync_read_replies(request, [ft.StatusPacket(1, 0, b"\0")])
    assert ft.match_sync_read_replies(request, []) == {}


@pytest.mark.parametrize(
    ("prefix", "bad_length"),
    [
        (b"\xff", 0),  # FF FF FF: id 0xFF, above 0xFD
        (h("ff ff fe 02 00"), 0),  # id 0xFE: a servo never answers as broadcast
        (h("ff ff 01 fb 00"), 1),  # LENGTH 251, above RXPACKET_MAX_LEN
        (h("ff ff 01 02 80"), 0),  # error byte above 0x7F
    ],
)
def test_the_sdks_rules_for_dropping_a_leading_byte(
    ph: Any, prefix: bytes, bad_length: int
) -> None:
    status = ft.encode_status(1, 0, h("00 08"))
    port = RecordingPort(prefix + status)
    rx, result = ph.rxPacket(port)
    assert (bytes(rx), result) == (status, scs.COMM_SUCCESS)
    parser = ft.PacketParser(STATUS)
    assert parser.feed(prefix + status) == [ft.decode_status(status)]
    assert parser.stats.bad_length == bad_length and parser.stats.bad_checksum == 0
    assert parser.stats.garbage_bytes == len(prefix)


def test_instructions_the_pypi_sdk_lacks_follow_feetechs_newer_sources() -> None:
    # FTServo src/SCS.cpp Reset/Recal: writeBuf(ID, 0, NULL, 0, INST) -> FF FF ID 02 INST ~sum.
    # FTServo_Python reOfsCal: LENGTH 4, the position's low then high byte.
    def by_hand(servo_id: int, inst: int, params: bytes = b"") -> bytes:
        body = bytes((servo_id, len(params) + 2, inst)) + params
        return b"\xff\xff" + body + bytes((~sum(body) & 0xFF,))

    assert ft.Reset(1).encode() == by_hand(1, 0x0A) == h("ff ff 01 02 0a f2")
    assert ft.Recovery(2).encode() == by_hand(2, 0x06)
    assert ft.Calibrate(1).encode() == by_hand(1, 0x0B)
    assert ft.Calibrate(1, 1024).encode() == by_hand(1, 0x0B, h("00 04"))
    for request in (ft.Reset(1), ft.Recovery(2), ft.Calibrate(1), ft.Calibrate(3, 2048)):
        assert ft.parse_request(ft.decode_instruction(request.encode())) == request


def test_which_requests_are_answered() -> None:
    assert ft.Ping(ft.BROADCAST_ID).expects_reply()  # every servo answers a broadcast ping
    assert ft.SyncRead(56, 2, (1,)).expects_reply()
    assert not ft.SyncWrite.of(42, 2, {1: b"\0\0"}).expects_reply()
    assert not ft.Write(ft.BROADCAST_ID, 40, b"\x01").expects_reply()
    assert ft.Write(1, 40, b"\x01").expects_reply()
    assert not ft.Action().expects_reply() and ft.Action(1).expects_reply()
    assert not ft.Reset(ft.BROADCAST_ID).expects_reply()


# --------------------------------------------------------------------------- error byte


def test_status_error_bits_match_the_sdk_and_read_in_words() -> None:
    assert ft.StatusError.VOLTAGE == scs.ERRBIT_VOLTAGE
    assert ft.StatusError.ANGLE == scs.ERRBIT_ANGLE
    assert ft.StatusError.OVERHEAT == scs.ERRBIT_OVERHEAT
    assert ft.StatusError.OVERCURRENT == scs.ERRBIT_OVERELE
    assert ft.StatusError.OVERLOAD == scs.ERRBIT_OVERLOAD
    assert ft.describe_error(0x2D) == [
        "input voltage out of range",
        "overheating",
        "over-current",
        "overload",
    ]
    assert ft.describe_error(0x02) == ["angle sensor error"]
    assert ft.describe_error(0x10) == ["unknown error bits 0x10"]
    assert ft.describe_error(0) == []
    assert ft.StatusPacket(1, 0x24).describe() == ["overheating", "overload"]
    assert ft.StatusPacket(1).ok and not ft.StatusPacket(1, 1).ok


# --------------------------------------------------------------------------- sign-magnitude


@pytest.mark.parametrize("sign_bit", [10, 11, 15])
def test_sign_magnitude_agrees_with_the_sdk_macros(sign_bit: int) -> None:
    limit = (1 << sign_bit) - 1
    values = range(-limit, limit + 1) if sign_bit < 15 else range(-limit, limit + 1, 7)
    for value in itertools.chain(values, (-limit, limit)):
        raw = ft.to_sign_magnitude(value, sign_bit)
        assert raw == scs.SCS_TOSCS(value, sign_bit)
        assert ft.from_sign_magnitude(raw, sign_bit) == value == scs.SCS_TOHOST(raw, sign_bit)
    # negative zero: the sign bit alone reads as 0, as in the SDK
    assert (
        ft.from_sign_magnitude(1 << sign_bit, sign_bit)
        == 0
        == scs.SCS_TOHOST(1 << sign_bit, sign_bit)
    )


def test_sign_magnitude_known_values() -> None:
    assert ft.to_sign_magnitude(-100, 15) == 0x8064
    assert ft.to_sign_magnitude(-2047, 11) == 0x0FFF
    assert ft.from_sign_magnitude(0x0FFF, 11) == -2047
    assert ft.from_sign_magnitude(0x0400 | 1000, 10) == -1000


def test_sign_magnitude_refuses_what_it_cannot_hold() -> None:
    with pytest.raises(ParameterError, match=r"expected -2047\.\.2047"):
        ft.to_sign_magnitude(2048, 11)
    with pytest.raises(ParameterError, match=r"-32768 does not fit"):
        ft.to_sign_magnitude(-32768, 15)
    with pytest.raises(ParameterError, match=r"0x1000 is not sign-magnitude .* bit 11"):
        ft.from_sign_magnitude(0x1000, 11)  # a bit above the sign bit
    with pytest.raises(ParameterError, match="sign bit 0"):
        ft.to_sign_magnitude(1, 0)
    with pytest.raises(ParameterError, match="sign bit 32"):
        ft.from_sign_magnitude(1, 32)


@given(st.integers(1, 31).flatmap(lambda b: st.tuples(st.just(b), st.integers(0, (2 << b) - 1))))
def test_sign_magnitude_decode_matches_scs_tohost(bit_and_raw: tuple[int, int]) -> None:
    sign_bit, raw = bit_and_raw
    value = ft.from_sign_magnitude(raw, sign_bit)
    assert value == scs.SCS_TOHOST(raw, sign_bit)
    if raw != 1 << sign_bit:  # negative zero encodes back as plain 0
        assert ft.to_sign_magnitude(value, sign_bit) == raw


def test_u16_is_little_endian_like_the_sdk() -> None:
    assert ft.u16(0x1234) == bytes((scs.SCS_LOBYTE(0x1234), scs.SCS_HIBYTE(0x1234)))
    assert ft.from_u16(h("34 12")) == scs.SCS_MAKEWORD(0x34, 0x12) == 0x1234
    with pytest.raises(ParameterError, match="65536 does not fit"):
        ft.u16(65536)
    with pytest.raises(ParameterError, match="3 bytes for a 16-bit value"):
        ft.from_u16(b"\0\0\0")


# --------------------------------------------------------------------------- bad input


def test_decode_errors_name_the_problem() -> None:
    ping = ft.Ping(1).encode()
    status = ft.encode_status(1, 0, h("00 08"))
    with pytest.raises(ChecksumError, match="checksum is 0x00, expected 0xFB"):
        ft.decode_instruction(ping[:-1] + b"\x00")
    with pytest.raises(HeaderError, match="starts with ff fe, expected ff ff"):
        ft.decode_status(b"\xff\xfe" + status[2:])
    with pytest.raises(LengthError, match="5 bytes is shorter than the minimum of 6"):
        ft.decode_instruction(ping[:-1])
    with pytest.raises(LengthError, match="says 4, the packet carries 3"):
        ft.decode_status(status[:-1])
    with pytest.raises(LengthError, match="LENGTH field is 1, below the minimum of 2"):
        ft.decode_status(h("ff ff 01 01 00 fd"))
    with pytest.raises(LengthError, match="LENGTH field is 251, above the limit of 250"):
        ft.decode_status(h("ff ff 01 fb") + bytes(251))
    with pytest.raises(NodeIdError, match=r"id 254 is out of range: expected 0\.\.252$"):
        ft.decode_status(h("ff ff fe 02 00 ff"))
    with pytest.raises(NodeIdError, match="id 253 is out of range"):
        ft.decode_instruction(h("ff ff fd 02 01 ff"))
    with pytest.raises(UnknownCommandError, match="undefined instruction 0x07: expected one of"):
        ft.decode_instruction(h("ff ff 01 02 07 f5"))
    with pytest.raises(ParameterError, match="error byte 0x80 from id 1 is out of range"):
        ft.decode_status(h("ff ff 01 02 80 7c"))


def test_encode_errors_name_the_problem() -> None:
    with pytest.raises(NodeIdError, match=r"id 253 is out of range: expected 0\.\.252 or 254"):
        ft.Ping(253)
    with pytest.raises(NodeIdError, match=r"expected 0\.\.252$"):
        ft.Read(ft.BROADCAST_ID, 56, 2)
    with pytest.raises(NodeIdError, match=r"expected 0\.\.252$"):
        ft.encode_status(ft.BROADCAST_ID)
    with pytest.raises(ParameterError, match="error byte 0x80"):
        ft.encode_status(1, 0x80)
    with pytest.raises(UnknownCommandError, match="0x07"):
        ft.InstructionPacket(1, 0x07).encode()
    with pytest.raises(ParameterError, match=r"read of 0 bytes from id 1: expected 1\.\.248"):
        ft.Read(1, 56, 0)
    with pytest.raises(ParameterError, match="read of 249 bytes"):
        ft.Read(1, 0, 249)
    with pytest.raises(ParameterError, match="read address 256 does not fit one byte"):
        ft.Read(1, 256, 1)
    with pytest.raises(ParameterError, match="WRITE to id 1: no data bytes"):
        ft.Write(1, 42, b"")
    with pytest.raises(ParameterError, match="REG_WRITE to id 1: no data bytes"):
        ft.RegWrite(1, 42, b"")
    with pytest.raises(ParameterError, match="data for id 2 is 1 bytes, expected 2"):
        ft.SyncWrite.of(42, 2, {1: b"\0\0", 2: b"\0"})
    with pytest.raises(ParameterError, match="sync write: id 1 appears twice"):
        ft.SyncWrite(42, 1, ((1, b"\0"), (1, b"\1")))
    with pytest.raises(ParameterError, match="sync read: id 3 appears twice"):
        ft.SyncRead(56, 2, (3, 3))
    with pytest.raises(ParameterError, match="sync read: no ids"):
        ft.SyncRead(56, 2, ())
    with pytest.raises(ParameterError, match="no servos"):
        ft.SyncWrite(42, 2, ())
    with pytest.raises(NodeIdError, match="254"):
        ft.SyncRead(56, 2, (1, ft.BROADCAST_ID))
    with pytest.raises(ParameterError, match="70000 does not fit"):
        ft.Calibrate(1, 70000)
    with pytest.raises(LengthError, match="249 parameter bytes make LENGTH 251"):
        ft.Write(1, 0, bytes(248)).encode()
    assert len(ft.Write(1, 0, bytes(247)).encode()) == 254  # LENGTH 250: the largest packet


@pytest.mark.parametrize(
    ("packet", "error", "message"),
    [
        (ft.InstructionPacket(1, 0x01, b"\x00"), ParameterError, "PING to id 1: 1 parameter"),
        (ft.InstructionPacket(1, 0x02, b"\x38"), ParameterError, "expected 2 \\(address, length"),
        (ft.InstructionPacket(1, 0x02, b"\x38\x00"), ParameterError, "read of 0 bytes"),
        (ft.InstructionPacket(0xFE, 0x02, b"\x38\x02"), NodeIdError, "id 254"),
        (ft.InstructionPacket(1, 0x03, b"\x2a"), ParameterError, "expected at least 2"),
        (ft.InstructionPacket(1, 0x05, b"\x00"), ParameterError, "ACTION to id 1"),
        (ft.InstructionPacket(1, 0x0A, b"\x00"), ParameterError, "RESET to id 1"),
        (ft.InstructionPacket(1, 0x06, b"\x00"), ParameterError, "RECOVERY to id 1"),
        (ft.InstructionPacket(1, 0x0B, b"\x00"), ParameterError, "expected 0 .* or 2"),
        (ft.InstructionPacket(1, 0x82, b"\x38\x02\x01"), NodeIdError, "broadcast id 254"),
        (ft.InstructionPacket(0xFE, 0x82, b"\x38\x02"), ParameterError, "one id or more"),
        (ft.InstructionPacket(0xFE, 0x82, b"\x38\x02\x01\x01"), ParameterError, "twice"),
        (ft.InstructionPacket(0xFE, 0x83, b"\x2a\x02\x01\x00"), ParameterError, "multiple"),
        (ft.InstructionPacket(0xFE, 0x83, b"\x2a\x00\x01"), ParameterError, "multiple"),
        (ft.InstructionPacket(0xFE, 0x83, b"\x2a\x02"), ParameterError, "multiple"),
        (ft.InstructionPacket(0xFE, 0x83, b"\x2a"), ParameterError, "expected at least 2"),
        (ft.InstructionPacket(1, 0x07), UnknownCommandError, "undefined instruction 0x07"),
    ],
)
def test_parse_request_rejects_malformed_parameters(
    packet: ft.InstructionPacket, error: type[Exception], message: str
) -> None:
    with pytest.raises(error, match=message):
        ft.parse_request(packet)


# --------------------------------------------------------------------------- round trips

ids = st.integers(0, ft.MAX_ID)
any_id = st.one_of(ids, st.just(ft.BROADCAST_ID))
addresses = st.integers(0, 0xFF)
payload = st.binary(min_size=1, max_size=40)


def requests(data: st.SearchStrategy[bytes] = payload) -> st.SearchStrategy[ft.Request]:
    data_len = st.integers(1, 8)
    sync_write = data_len.flatmap(
        lambda n: st.builds(
            lambda addr, pairs: ft.SyncWrite(addr, n, tuple(pairs.items())),
            addresses,
            st.dictionaries(ids, st.binary(min_size=n, max_size=n), min_size=1, max_size=8),
        )
    )
    return st.one_of(
        st.builds(ft.Ping, any_id),
        st.builds(ft.Read, ids, addresses, st.integers(1, ft.MAX_READ_LENGTH)),
        st.builds(ft.Write, any_id, addresses, data),
        st.builds(ft.RegWrite, any_id, addresses, data),
        st.builds(ft.Action, any_id),
        st.builds(ft.Recovery, any_id),
        st.builds(ft.Reset, any_id),
        st.builds(ft.Calibrate, any_id, st.one_of(st.none(), st.integers(0, 0xFFFF))),
        st.builds(
            ft.SyncRead,
            addresses,
            st.integers(1, ft.MAX_READ_LENGTH),
            st.lists(ids, min_size=1, max_size=12, unique=True).map(tuple),
        ),
        sync_write,
    )


statuses = st.builds(
    ft.StatusPacket, ids, st.integers(0, ft.MAX_ERROR_BYTE), st.binary(max_size=64)
)


@settings(max_examples=150)
@given(requests())
def test_every_request_round_trips(request_: ft.Request) -> None:
    wire = request_.encode()
    packet = ft.decode_instruction(wire)
    assert ft.parse_request(packet) == request_
    assert ft.split_packets(wire, INSTR) == [packet]


@settings(max_examples=150)
@given(statuses)
def test_every_status_round_trips(status: ft.StatusPacket) -> None:
    wire = status.encode()
    assert ft.decode_status(wire) == status
    assert ft.split_packets(wire, STATUS) == [status]


@settings(max_examples=100, deadline=None)
@given(statuses)
def test_the_sdk_parses_every_status_we_encode(status: ft.StatusPacket) -> None:
    port = RecordingPort(status.encode())
    rx, result = scs.PacketHandler(0).rxPacket(port)
    assert result == scs.COMM_SUCCESS
    assert (rx[scs.PKT_ID], rx[scs.PKT_ERROR], bytes(rx[scs.PKT_PARAMETER0 : -1])) == (
        status.id,
        status.error,
        status.params,
    )


@settings(max_examples=100, deadline=None)
@given(ids, addresses, st.binary(min_size=1, max_size=40))
def test_the_sdk_writes_what_we_encode(servo_id: int, address: int, data: bytes) -> None:
    ph = scs.PacketHandler(0)
    wire, _ = sdk_bytes(ph, lambda ph, port: ph.writeTxRx(port, servo_id, address, len(data), data))
    assert wire == ft.Write(servo_id, address, data).encode()
    wire, _ = sdk_bytes(
        ph, lambda ph, port: ph.regWriteTxOnly(port, servo_id, address, len(data), data)
    )
    assert wire == ft.RegWrite(servo_id, address, data).encode()


def test_one_stream_reads_differently_by_direction() -> None:
    # FF FF 01 02 01 FB is a ping to id 1 and a voltage-error status from id 1: no marker tells.
    wire = h("ff ff 01 02 01 fb")
    assert ft.split_packets(wire, INSTR) == [ft.InstructionPacket(1, ft.Instruction.PING)]
    assert ft.split_packets(wire, STATUS) == [ft.StatusPacket(1, ft.StatusError.VOLTAGE)]
    # a sync write's instruction byte 0x83 can never start a status packet
    sync = ft.SyncWrite.of(42, 2, {1: b"\0\x08"}).encode()
    assert ft.split_packets(sync, STATUS) == []
    assert len(ft.split_packets(sync, INSTR)) == 1


# --------------------------------------------------------------------------- stream parser


def test_parser_takes_one_byte_at_a_time() -> None:
    wire = ft.encode_status(1) + ft.encode_status(2, 0, h("00 08 ff ff 00"))
    parser = ft.PacketParser(STATUS)
    out = []
    for b in wire:
        out += parser.feed(bytes((b,)))
    assert out == [ft.StatusPacket(1), ft.StatusPacket(2, 0, h("00 08 ff ff 00"))]
    assert parser.pending == 0 and parser.stats.packets == 2 and parser.stats.errors() == 0


def test_parser_counts_each_kind_of_error() -> None:
    ping = ft.Ping(1).encode()
    bad_checksum = ping[:-1] + bytes((ping[-1] ^ 0xFF,))
    bad_length = h("ff ff 01 01 01")  # LENGTH 1 < minimum 2
    # cut short: it announces more bytes than follow it, and a valid ping starts inside its span
    truncated = ft.Write(2, 42, bytes(40)).encode()[:12]
    stream = b"\x00\x13\x37" + bad_checksum + bad_length + truncated + ping
    parser = ft.PacketParser(INSTR)
    assert parser.feed(stream) == [ft.decode_instruction(ping)]
    s = parser.stats
    assert (s.bad_checksum, s.bad_length, s.truncated, s.packets) == (1, 1, 1, 1)
    assert s.garbage_bytes == len(stream) - len(ping)
    assert parser.pending == 0


def test_parser_rejects_lengths_above_its_limit() -> None:
    parser = ft.PacketParser(INSTR, max_length=32)
    big = ft.Write(1, 42, bytes(40)).encode()
    ping = ft.Ping(3).encode()
    assert parser.feed(big + ping) == [ft.decode_instruction(ping)]
    assert parser.stats.bad_length == 1
    with pytest.raises(ValueError, match="max_length"):
        ft.PacketParser(INSTR, max_length=1)


def test_parser_keeps_a_partial_header_between_chunks() -> None:
    wire = ft.encode_status(5, 0, b"\x01")
    parser = ft.PacketParser(STATUS)
    assert parser.feed(b"\x10\x20" + wire[:1]) == []
    assert parser.pending == 1 and parser.stats.garbage_bytes == 2
    assert parser.feed(wire[1:]) == [ft.decode_status(wire)]


def test_parser_clear_drops_buffered_bytes() -> None:
    parser = ft.PacketParser(STATUS)
    parser.feed(ft.encode_status(1, 0, b"\x01\x02")[:5])
    parser.clear()
    assert parser.pending == 0 and parser.stats.garbage_bytes == 5
    assert parser.feed(ft.encode_status(2)) == [ft.StatusPacket(2)]


def test_a_packet_cut_anywhere_never_costs_the_next_one() -> None:
    """Every cut point of a long packet, fed whole and byte by byte: the packets behind it all
    come out (a cut packet announces a span that the next packets fill)."""
    long = ft.encode_status(2, 0, bytes(range(40)))
    behind = [
        ft.StatusPacket(1, 0, ft.u16(2048)),
        ft.StatusPacket(3),
        ft.StatusPacket(4, 0, b"\x07"),
    ]
    tail = b"".join(p.encode() for p in behind) * 3
    for cut in range(1, len(long)):
        stream = long[:cut] + tail
        for chunk in (len(stream), 1):
            parser = ft.PacketParser(STATUS)
            got = []
            for i in range(0, len(stream), chunk):
                got += parser.feed(stream[i : i + chunk])
            assert got == behind * 3, (cut, chunk)


def _no_inner_header(wire: bytes) -> bool:
    # On this unstuffed wire a packet may carry FF FF; one that holds a whole valid packet is
    # ambiguous (see PacketParser's docstring), so the fuzzing below keeps to packets without.
    return ft.HEADER not in wire[1:]


def _safe_damage(kind: int, wire: bytes, noise: bytes, where: int, bit: int) -> bytes:
    """Damage that cannot pass for a packet by chance (an 8-bit checksum passes one damaged
    span in 256, so a flipped LENGTH or a long cut is left to the deterministic test above)."""
    if kind == 0:  # line noise without 0xFF: no header can start in it
        return noise.replace(b"\xff", b"\x7f")
    if kind == 1:  # a run of 0xFF: the SDK's FF FF FF case
        return b"\xff" * (1 + where % 4)
    if kind == 2:  # a packet cut before its LENGTH byte
        return wire[: 1 + where % 3]
    index = where % len(wire)  # one flipped bit, not in LENGTH, never making a 0xFF
    if index == 3:
        index = 4
    flipped = bytearray(wire)
    if flipped[index] ^ (1 << bit) == 0xFF:
        bit = (bit + 1) % 8
    flipped[index] ^= 1 << bit
    return bytes(flipped)


@settings(max_examples=150, deadline=None)
@given(
    st.sampled_from(ft.PacketKind),
    st.data(),
    st.lists(st.integers(1, 17), min_size=1, max_size=30),
)
def test_fuzz_parser_recovers_every_valid_packet(
    kind: ft.PacketKind, data: st.DataObject, chunk_sizes: list[int]
) -> None:
    """Garbage, short cuts and bit flips between valid packets, fed in random chunks: the parser
    never raises, and every valid packet comes out, in order, with nothing else."""
    packets = st.builds(lambda r: r.to_packet(), requests()) if kind is INSTR else statuses
    items = data.draw(
        st.lists(
            st.tuples(
                packets.filter(lambda p: _no_inner_header(p.encode())),
                st.booleans(),  # damage before this packet?
                st.integers(0, 3),
                st.binary(min_size=1, max_size=30),
                st.integers(0, 1000),
                st.integers(0, 7),
            ),
            min_size=1,
            max_size=10,
        )
    )
    stream = bytearray()
    expected = []
    for packet, damaged, damage, noise, where, bit in items:
        wire = packet.encode()
        if damaged:
            stream += _safe_damage(damage, wire, noise, where, bit)
        stream += wire
        expected.append(packet)
    parser = ft.PacketParser(kind)
    got: list[ft.Packet] = []
    pos, i = 0, 0
    while pos < len(stream):
        n = chunk_sizes[i % len(chunk_sizes)]
        got += parser.feed(bytes(stream[pos : pos + n]))
        pos += n
        i += 1
    assert got == expected
    assert parser.pending <= 1  # at most a trailing 0xFF that could start a header


@settings(max_examples=150, deadline=None)
@given(st.sampled_from(ft.PacketKind), st.binary(max_size=600), st.integers(1, 64))
def test_fuzz_parser_never_raises_on_garbage(kind: ft.PacketKind, data: bytes, chunk: int) -> None:
    parser = ft.PacketParser(kind)
    in_packets = 0
    for i in range(0, len(data), chunk):
        for packet in parser.feed(data[i : i + chunk]):
            # whatever comes out is a well-formed packet of the direction asked for
            assert ft.decode(packet.encode(), kind) == packet
            in_packets += len(packet.params) + 6
    # every byte is accounted for: skipped, in a packet, or held back for the next chunk
    assert parser.stats.garbage_bytes + in_packets + parser.pending == len(data)


@settings(max_examples=150, deadline=None)
@given(st.sampled_from(ft.PacketKind), st.binary(min_size=4, max_size=60))
def test_decode_raises_only_protocol_errors(kind: ft.PacketKind, data: bytes) -> None:
    raw = ft.HEADER + data[2:]
    try:
        packet = ft.decode(raw, kind)
    except ProtocolError as exc:
        assert str(exc)  # every error explains itself
        return
    assert packet.id == raw[2]
    if isinstance(packet, ft.InstructionPacket):
        try:
            assert ft.parse_request(packet).INSTRUCTION in ft.Instruction
        except ProtocolError as exc:
            assert str(exc)


# --------------------------------------------------------------------------- STS3215 table

# (name, address, size, access, area): every row of /work/shared/reference/feetech.md's table
REFERENCE = [
    ("Model_Number", 3, 2, "R", "EEPROM"),
    ("ID", 5, 1, "RW", "EEPROM"),
    ("Baud_Rate", 6, 1, "RW", "EEPROM"),
    ("Min_Position_Limit", 9, 2, "RW", "EEPROM"),
    ("Max_Position_Limit", 11, 2, "RW", "EEPROM"),
    ("CW_Dead_Zone", 26, 1, "RW", "EEPROM"),
    ("CCW_Dead_Zone", 27, 1, "RW", "EEPROM"),
    ("Homing_Offset", 31, 2, "RW", "EEPROM"),
    ("Operating_Mode", 33, 1, "RW", "EEPROM"),
    ("Torque_Enable", 40, 1, "RW", "RAM"),
    ("Acceleration", 41, 1, "RW", "RAM"),
    ("Goal_Position", 42, 2, "RW", "RAM"),
    ("Goal_Time", 44, 2, "RW", "RAM"),
    ("Goal_Velocity", 46, 2, "RW", "RAM"),
    ("Torque_Limit", 48, 2, "RW", "RAM"),
    ("Lock", 55, 1, "RW", "RAM"),
    ("Present_Position", 56, 2, "R", "RAM"),
    ("Present_Velocity", 58, 2, "R", "RAM"),
    ("Present_Load", 60, 2, "R", "RAM"),
    ("Present_Voltage", 62, 1, "R", "RAM"),
    ("Present_Temperature", 63, 1, "R", "RAM"),
    ("Moving", 66, 1, "R", "RAM"),
    ("Present_Current", 69, 2, "R", "RAM"),
]


@pytest.mark.parametrize(("name", "address", "size", "access", "area"), REFERENCE)
def test_register_facts(name: str, address: int, size: int, access: str, area: str) -> None:
    r = T[name]
    assert (r.address, r.size, r.access.value, r.area.value) == (address, size, access, area)
    assert T.at(address) is r


def test_sign_bits_follow_lerobots_encodings_table_and_the_sdk() -> None:
    # LeRobot STS_SMS_SERIES_ENCODINGS_TABLE; SMS_STS.cpp ReadLoad (bit 10), ReadCurrent (15).
    # Homing_Offset has the servo's own encoding (sign in bit 11, bit 12 worth 2048), which
    # agrees with LeRobot's sign bit 11 below 2048: tested below.
    signed = {r.name: r.sign_bit for r in T.registers if r.sign_bit is not None}
    assert isinstance(T["Homing_Offset"], ftt.OffsetRegister)
    assert signed == {
        "Goal_Position": 15,
        "Goal_Velocity": 15,
        "Present_Position": 15,
        "Present_Velocity": 15,
        "Present_Load": 10,
        "Present_Current": 15,
    }
    assert not any(r.signed for r in T.registers)  # nothing is two's complement here


def test_eeprom_and_ram_areas_and_no_overlaps() -> None:
    regs = sorted(T.registers, key=lambda r: r.address)
    for r in regs:
        assert (r.area is ct.Area.EEPROM) == (r.address < 40 or r.address >= 80), r.name
    for a, b in itertools.pairwise(regs):
        assert a.address + a.size <= b.address, (a.name, b.name)
    assert T.size == 87


def test_initial_memory_holds_the_factory_values() -> None:
    mem = T.initial_memory()
    assert mem[3:5] == h("09 03")  # 777, little-endian
    assert T["Model_Number"].decode(mem[3:5]) == 777
    assert mem[T["ID"].address] == 1
    assert mem[T["Baud_Rate"].address] == 0  # 1 Mbit/s
    assert mem[T["Return_Delay_Time"].address] == 250  # LeRobot: 500 µs from the factory
    assert T["Max_Position_Limit"].decode(mem[11:13]) == 4095
    assert mem[T[ftt.LOCK_REGISTER].address] == ftt.LOCKED
    assert T["Present_Position"].decode(mem[56:58]) == ftt.MIDDLE
    assert mem[T["Operating_Mode"].address] == ftt.OperatingMode.POSITION


def test_si_conversions() -> None:
    pos = T["Present_Position"]
    assert pos.to_si(2048) == 0.0
    assert pos.to_si(3072) == pytest.approx(math.pi / 2)
    assert pos.from_si(-math.pi / 2) == 1024
    assert T["Present_Velocity"].to_si(4096) == pytest.approx(2 * math.pi)  # steps/s
    assert T["Present_Velocity"].to_si(-50) == pytest.approx(-0.732 * 2 * math.pi / 60, rel=1e-3)
    assert T["Goal_Velocity"].from_si(-math.pi) == -2048
    assert T["Acceleration"].to_si(50) == pytest.approx(math.radians(50 * 8.79), rel=1e-3)
    assert T["Present_Voltage"].to_si(74) == pytest.approx(7.4)
    assert T["Present_Temperature"].to_si(41) == 41
    assert T["Present_Load"].to_si(-500) == pytest.approx(-50.0)
    assert T["Present_Current"].to_si(100) == pytest.approx(0.65)
    assert T["Torque_Limit"].to_si(1000) == pytest.approx(100.0)
    assert T["Return_Delay_Time"].to_si(250) == pytest.approx(500e-6)
    assert T["Homing_Offset"].to_si(-1024) == pytest.approx(-math.pi / 2)


def test_sign_magnitude_registers_encode_as_the_sdk_does() -> None:
    goal = T["Goal_Position"]
    assert goal.encode(-100) == ft.u16(scs.SCS_TOSCS(-100, 15)) == h("64 80")
    assert goal.decode(h("64 80")) == -100 == scs.SCS_TOHOST(0x8064, 15)
    assert (goal.raw_min, goal.raw_max) == (-32767, 32767)
    offset = T["Homing_Offset"]
    assert offset.encode(-2047) == h("ff 0f") == ft.u16(scs.SCS_TOSCS(-2047, 11))
    assert (offset.raw_min, offset.raw_max) == (-4095, 4095)
    # From 2048 on, the servo's bit 12 (Feetech's STS memory table, address 31), which a plain
    # sign bit 11 cannot hold: 2048 = 0x1000, -4095 = 0x1FFF.
    assert offset.encode(2048) == h("00 10") and offset.decode(h("00 10")) == 2048
    assert offset.encode(-4095) == h("ff 1f") and offset.decode(h("00 18")) == -2048
    with pytest.raises(
        ParameterError,
        match=r"Homing_Offset: raw value 4096 outside -4095\.\.4095 "
        r"\(2-byte STS offset: sign in bit 11, 2048 more in bit 12\)",
    ):
        offset.encode(4096)
    with pytest.raises(ParameterError, match="Homing_Offset: raw value 0x2000 is not a Homing"):
        offset.decode(h("00 20"))
    with pytest.raises(ParameterError, match="Present_Load"):
        T["Present_Load"].decode(h("00 08"))  # bit 11 set above the load's sign bit 10


@given(st.integers(-4095, 4095))
def test_homing_offset_round_trips(raw: int) -> None:
    reg = T["Homing_Offset"]
    assert reg.decode(reg.encode(raw)) == raw
    assert reg.from_si(reg.to_si(raw)) == raw
    assert ftt.decode_offset(ftt.encode_offset(raw)) == raw
    if abs(raw) < 2048:  # LeRobot's (and the SDK's) sign-magnitude with the sign in bit 11
        assert reg.encode(raw) == ft.u16(scs.SCS_TOSCS(raw, 11))


def test_register_refuses_a_contradictory_encoding() -> None:
    with pytest.raises(ValueError, match="exclude each other"):
        ct.Register("X", 0, 2, ct.Access.READ, ct.Area.RAM, signed=True, sign_bit=15)
    with pytest.raises(ValueError, match="sign bit 16 outside a 2-byte register"):
        ct.Register("X", 0, 2, ct.Access.READ, ct.Area.RAM, sign_bit=16)


def test_baud_rate_table() -> None:
    assert [ftt.baud_rate(i) for i in range(8)] == [
        1_000_000, 500_000, 250_000, 128_000, 115_200, 76_800, 57_600, 38_400,
    ]  # fmt: skip
    assert ftt.baud_index(115_200) == 4
    assert T["Baud_Rate"].valid == (0, 7)
    with pytest.raises(ParameterError, match=r"index 8 is undefined: expected 0\.\.7"):
        ftt.baud_rate(8)
    with pytest.raises(ParameterError, match="19,200 bit/s is not an STS baud rate"):
        ftt.baud_index(19_200)


def test_feetech_models_have_their_own_registry() -> None:
    assert ftt.feetech_model_by_number(777) is T
    assert ftt.feetech_model_by_name("sts3215") is T
    assert 777 not in ct.MODELS and 1020 not in ftt.FEETECH_MODELS
    with pytest.raises(
        ParameterError,
        match="unknown Feetech model number 1020: known models are STS3215 \\(777\\)",
    ):
        ftt.feetech_model_by_number(1020)
    with pytest.raises(ParameterError, match="unknown Feetech model 'XM430-W350'"):
        ftt.feetech_model_by_name("XM430-W350")


def test_feedback_block_decodes_in_one_call(ph: Any) -> None:
    assert (
        T.span("Present_Position", "Present_Current")
        == (
            ftt.FEEDBACK_ADDRESS,
            ftt.FEEDBACK_LENGTH,
        )
        == (56, 15)
    )
    mem = T.initial_memory()
    for name, raw in [
        ("Present_Position", 3072),
        ("Present_Velocity", -4096),
        ("Present_Load", -250),
        ("Present_Voltage", 121),
        ("Present_Temperature", 38),
        ("Moving", 1),
        ("Present_Current", 200),
    ]:
        r = T[name]
        mem[r.address : r.address + r.size] = r.encode(raw)
    block = bytes(mem[56:71])
    # the bytes a servo answers with, through the SDK's own read
    reply = ft.encode_status(1, 0, block)
    wire, (data, result, _) = sdk_bytes(ph, lambda ph, port: ph.readTxRx(port, 1, 56, 15), reply)
    assert wire == ftt.feedback_read(1).encode() and result == scs.COMM_SUCCESS
    fb = ftt.decode_feedback(bytes(data))
    assert fb == ftt.Feedback(
        position=pytest.approx(math.pi / 2),
        speed=pytest.approx(-2 * math.pi),
        load=pytest.approx(-25.0),
        voltage=pytest.approx(12.1),
        temperature=38,
        moving=True,
        current=pytest.approx(1.3),
    )
    raw = ftt.decode_feedback_raw(block)
    assert raw["Present_Velocity"] == -4096 and raw["Status"] == 0
    assert ftt.feedback_sync_read((1, 2)) == ft.SyncRead(56, 15, (1, 2))
    with pytest.raises(ParameterError, match="feedback block of 14 bytes, expected 15"):
        ftt.decode_feedback(block[:-1])
