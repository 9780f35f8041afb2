"""Dynamixel Protocol 2.0 codec: the e-manual's own vectors, round trips, and the stream parser."""

from __future__ import annotations

import random
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hubotd.protocol import dynamixel as dx
from hubotd.protocol.errors import (
    ChecksumError,
    HeaderError,
    LengthError,
    NodeIdError,
    ParameterError,
    ProtocolError,
    UnknownCommandError,
)


def h(text: str) -> bytes:
    return bytes.fromhex(text)


# --------------------------------------------------------------------------- e-manual vectors


def test_crc_check_value() -> None:
    assert dx.crc16(b"123456789") == 0xFEE8


def test_crc_table_matches_bitwise_definition() -> None:
    def bitwise(data: bytes) -> int:
        crc = 0
        for b in data:
            crc ^= b << 8
            for _ in range(8):
                crc = ((crc << 1) ^ 0x8005) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
        return crc

    for data in (b"", b"\x00", b"\xff\xff\xfd\x00\x01\x03\x00\x01", bytes(range(256))):
        assert dx.crc16(data) == bitwise(data)
        assert dx.crc16_table(data) == bitwise(data)


def test_compiled_crc_agrees_with_the_table_on_random_data_and_running_values() -> None:
    # dx.crc16 is fastcrc's compiled CRC-16/UMTS; the table loop is the fallback without it.
    rng = random.Random(5)
    for n in range(0, 300, 7):
        data = bytes(rng.randrange(256) for _ in range(n))
        start = rng.randrange(0x10000)
        assert dx.crc16(data, start) == dx.crc16_table(data, start)
        assert dx.crc16(memoryview(bytearray(data))) == dx.crc16_table(data)


def test_running_crc_equals_crc_of_concatenation() -> None:
    a, b = b"\xff\xff\xfd\x00\xfe", b"\x55\x00\x03\x01\x02"
    assert dx.crc16(b, dx.crc16(a)) == dx.crc16(a + b)


EMANUAL_VECTORS = [
    # (request, bytes on the wire) from the e-manual's protocol2 page
    (dx.Ping(1), "FF FF FD 00 01 03 00 01 19 4E"),
    (dx.Ping(dx.BROADCAST_ID), "FF FF FD 00 FE 03 00 01 31 42"),
    (dx.Read(1, 132, 4), "FF FF FD 00 01 07 00 02 84 00 04 00 1D 15"),
    (dx.Write(1, 116, struct.pack("<I", 512)), "FF FF FD 00 01 09 00 03 74 00 00 02 00 00 CA 89"),
    (
        dx.RegWrite(1, 104, struct.pack("<I", 200)),
        "FF FF FD 00 01 09 00 04 68 00 C8 00 00 00 AE 8E",
    ),
    (dx.Action(1), "FF FF FD 00 01 03 00 05 02 CE"),
    (dx.FactoryReset(1, dx.FactoryResetMode.EXCEPT_ID), "FF FF FD 00 01 04 00 06 01 A1 E6"),
    (dx.Reboot(1), "FF FF FD 00 01 03 00 08 2F 4E"),
    (dx.Clear(1), "FF FF FD 00 01 08 00 10 01 44 58 4C 22 B1 DC"),
    (dx.SyncRead(132, 4, (1, 2)), "FF FF FD 00 FE 09 00 82 84 00 04 00 01 02 CE FA"),
    (
        dx.SyncWrite.of(116, 4, {1: struct.pack("<I", 150), 2: struct.pack("<I", 170)}),
        "FF FF FD 00 FE 11 00 83 74 00 04 00 01 96 00 00 00 02 AA 00 00 00 82 87",
    ),
    (
        dx.BulkRead(((1, 144, 2), (2, 146, 1))),
        "FF FF FD 00 FE 0D 00 92 01 90 00 02 00 02 92 00 01 00 1A 05",
    ),
    (
        dx.BulkWrite(((1, 32, b"\xa0\x00"), (2, 31, b"\x50"))),
        "FF FF FD 00 FE 10 00 93 01 20 00 02 00 A0 00 02 1F 00 01 00 50 B7 68",
    ),
]


@pytest.mark.parametrize(("request_", "wire"), EMANUAL_VECTORS, ids=lambda v: type(v).__name__)
def test_emanual_instruction_vectors(request_: dx.Request, wire: str) -> None:
    assert request_.encode() == h(wire)
    packet = dx.decode(h(wire))
    assert isinstance(packet, dx.InstructionPacket)
    assert dx.parse_request(packet) == request_


@pytest.mark.parametrize(
    ("dxl_id", "error", "params", "wire"),
    [
        (1, 0, h("06 04 26"), "FF FF FD 00 01 07 00 55 00 06 04 26 65 5D"),
        (2, 0, h("06 04 26"), "FF FF FD 00 02 07 00 55 00 06 04 26 6F 6D"),
        (1, 0, h("A6 00 00 00"), "FF FF FD 00 01 08 00 55 00 A6 00 00 00 8C C0"),
        (2, 0, h("1F 08 00 00"), "FF FF FD 00 02 08 00 55 00 1F 08 00 00 BA BE"),
        (1, 0, b"", "FF FF FD 00 01 04 00 55 00 A1 0C"),
        (1, 0, h("77 00"), "FF FF FD 00 01 06 00 55 00 77 00 C3 69"),
        (2, 0, h("24"), "FF FF FD 00 02 05 00 55 00 24 8B A9"),
    ],
)
def test_emanual_status_vectors(dxl_id: int, error: int, params: bytes, wire: str) -> None:
    assert dx.encode_status(dxl_id, error, params) == h(wire)
    packet = dx.decode(h(wire))
    assert packet == dx.StatusPacket(dxl_id, error, params)


def test_stuffing_of_goal_position_round_trips() -> None:
    # 0x00FDFFFF is the little-endian byte run FF FF FD 00: the one value that needs stuffing.
    write = dx.Write(1, 116, struct.pack("<I", 0x00FDFFFF))
    wire = write.encode()
    body = wire[7:-2]
    assert b"\xff\xff\xfd\xfd" in body  # the stuffing byte was inserted
    assert wire[5] | wire[6] << 8 == 1 + 2 + 4 + 1 + 2  # LEN counts the stuffing byte
    assert dx.crc16(wire[:-2]) == struct.unpack("<H", wire[-2:])[0]  # CRC over stuffed bytes
    packet = dx.decode(wire)
    assert isinstance(packet, dx.InstructionPacket)
    assert dx.parse_request(packet) == write
    # and the same value in a status packet (the servo reading it back)
    status = dx.encode_status(1, 0, struct.pack("<I", 0x00FDFFFF))
    assert dx.decode(status) == dx.StatusPacket(1, 0, struct.pack("<I", 0x00FDFFFF))


def test_stuff_and_unstuff() -> None:
    assert dx.stuff(h("FF FF FD")) == h("FF FF FD FD")
    assert dx.stuff(h("01 FF FF FD 00 FF FF FD")) == h("01 FF FF FD FD 00 FF FF FD FD")
    assert dx.unstuff(dx.stuff(h("FF FF FD FD"))) == h("FF FF FD FD")
    assert dx.stuff(h("FF FD FF")) == h("FF FD FF")


# --------------------------------------------------------------------------- error byte


def test_status_error_byte() -> None:
    e = dx.StatusError.from_byte(0x87)
    assert e.alert and e.number == dx.ErrorNumber.ACCESS
    assert e.to_byte() == 0x87
    assert e.describe() == "ACCESS + ALERT (hardware error)"
    assert dx.StatusError.from_byte(0x80).ok
    assert not dx.StatusError.from_byte(0x03).ok
    assert dx.StatusPacket(3, 0x84).status.number == dx.ErrorNumber.DATA_RANGE


def test_hardware_error_names() -> None:
    bits = dx.HardwareError.OVERHEATING | dx.HardwareError.OVERLOAD
    assert dx.describe_hardware_error(bits) == ["OVERHEATING", "OVERLOAD"]
    assert dx.describe_hardware_error(0x42) == ["0x42"]
    assert dx.describe_hardware_error(0) == []


# --------------------------------------------------------------------------- fast replies


def test_fast_status_running_crc_and_decode() -> None:
    entries = [
        dx.FastStatusEntry(3, 0, struct.pack("<I", 0x12345678)),
        dx.FastStatusEntry(7, 0x80, struct.pack("<I", 0xFFFFFDFF)),  # data with header-like bytes
        dx.FastStatusEntry(4, 0, struct.pack("<I", 2048)),
    ]
    wire = dx.encode_fast_status(entries)
    assert wire[4] == dx.BROADCAST_ID and wire[7] == 0x55
    assert wire[5] | wire[6] << 8 == 1 + 3 * (4 + 4)
    # each slot's CRC is the CRC of everything before it
    for end in (8 + 6, 8 + 8 + 6, 8 + 16 + 6):
        assert struct.unpack("<H", wire[end : end + 2])[0] == dx.crc16(wire[:end])
    packet = dx.decode(wire)
    assert isinstance(packet, dx.StatusPacket) and packet.is_fast_reply
    assert dx.decode_fast_status(packet, [4, 4, 4]) == entries


def test_fast_status_bad_slot_crc_is_named() -> None:
    entries = [dx.FastStatusEntry(1, 0, b"\x01\x02"), dx.FastStatusEntry(2, 0, b"\x03\x04")]
    wire = bytearray(dx.encode_fast_status(entries))
    wire[8 + 4] ^= 0x01  # first slot's CRC...
    wire[-2:] = struct.pack("<H", dx.crc16(wire[:-2]))  # ...with a packet CRC that matches
    packet = dx.decode(bytes(wire))
    assert isinstance(packet, dx.StatusPacket)
    with pytest.raises(ChecksumError, match="slot 0"):
        dx.decode_fast_status(packet, [2, 2])
    with pytest.raises(LengthError):
        dx.decode_fast_status(packet, [2, 3])


def test_fast_bulk_read_with_unequal_lengths() -> None:
    entries = [dx.FastStatusEntry(1, 0, b"\x77\x00"), dx.FastStatusEntry(2, 0, b"\x24")]
    packet = dx.decode(dx.encode_fast_status(entries))
    assert isinstance(packet, dx.StatusPacket)
    assert dx.decode_fast_status(packet, [2, 1]) == entries
    assert dx.BulkRead(((1, 144, 2), (2, 146, 1)), fast=True).to_packet().instruction == 0x9A


def test_fast_sync_read_request() -> None:
    req = dx.SyncRead(132, 4, (3, 7, 4), fast=True)
    packet = dx.decode(req.encode())
    assert isinstance(packet, dx.InstructionPacket)
    assert packet.instruction == dx.Instruction.FAST_SYNC_READ
    assert dx.parse_request(packet) == req


# --------------------------------------------------------------------------- decode errors


def test_decode_errors_name_the_problem() -> None:
    good = dx.Ping(1).encode()
    with pytest.raises(ChecksumError, match="expected 0x4E19"):
        dx.decode(good[:-2] + b"\x00\x00")
    with pytest.raises(HeaderError):
        dx.decode(b"\xff\xff\xfd\x01" + good[4:])
    with pytest.raises(LengthError):
        dx.decode(good[:-1])
    with pytest.raises(NodeIdError, match="253"):
        dx.Ping(253).encode()
    with pytest.raises(NodeIdError):
        dx.Read(dx.BROADCAST_ID, 0, 1).encode()
    with pytest.raises(ParameterError, match="expected 4"):
        dx.SyncWrite(116, 4, ((1, b"\x00\x00"),)).encode()


@pytest.mark.parametrize(
    ("packet", "error"),
    [
        (dx.InstructionPacket(1, 0x02, b"\x84\x00\x04"), ParameterError),
        (dx.InstructionPacket(1, 0x03, b"\x74\x00"), ParameterError),
        (dx.InstructionPacket(1, 0x07, b""), UnknownCommandError),
        (dx.InstructionPacket(0xFE, 0x83, b"\x74\x00\x04\x00\x01\x00\x00"), ParameterError),
        (dx.InstructionPacket(0xFE, 0x92, b"\x01\x90\x00\x02"), ParameterError),
        (dx.InstructionPacket(0xFE, 0x93, b"\x01\x20\x00\x05\x00\xa0"), ParameterError),
    ],
)
def test_parse_request_rejects_malformed_parameters(
    packet: dx.InstructionPacket, error: type[Exception]
) -> None:
    with pytest.raises(error):
        dx.parse_request(packet)


# --------------------------------------------------------------------------- property tests

ids = st.integers(0, dx.MAX_ID)
addresses = st.integers(0, 0xFFFF)
payload = st.binary(min_size=1, max_size=64)


def requests() -> st.SearchStrategy[dx.Request]:
    data_len = st.integers(1, 8)
    sync_write = data_len.flatmap(
        lambda n: st.builds(
            lambda addr, pairs: dx.SyncWrite(addr, n, tuple(pairs.items())),
            addresses,
            st.dictionaries(ids, st.binary(min_size=n, max_size=n), min_size=1, max_size=12),
        )
    )
    return st.one_of(
        st.builds(dx.Ping, st.one_of(ids, st.just(dx.BROADCAST_ID))),
        st.builds(dx.Read, ids, addresses, st.integers(0, 0xFFFF)),
        st.builds(dx.Write, ids, addresses, payload),
        st.builds(dx.RegWrite, ids, addresses, payload),
        st.builds(dx.Action, ids),
        st.builds(dx.FactoryReset, ids, st.sampled_from(list(dx.FactoryResetMode))),
        st.builds(dx.Reboot, ids),
        st.builds(dx.Clear, ids),
        st.builds(
            dx.SyncRead,
            addresses,
            st.integers(1, 64),
            st.lists(ids, min_size=1, max_size=20).map(tuple),
            st.booleans(),
        ),
        sync_write,
        st.builds(
            dx.BulkRead,
            st.lists(
                st.tuples(ids, addresses, st.integers(0, 0xFFFF)), min_size=1, max_size=12
            ).map(tuple),
            st.booleans(),
        ),
        st.builds(
            dx.BulkWrite,
            st.lists(st.tuples(ids, addresses, payload), min_size=1, max_size=8).map(tuple),
        ),
    )


@given(requests())
def test_every_request_round_trips(request_: dx.Request) -> None:
    wire = request_.encode()
    packet = dx.decode(wire)
    assert isinstance(packet, dx.InstructionPacket)
    assert dx.parse_request(packet) == request_
    assert dx.split_packets(wire) == [packet]


@given(ids, st.integers(0, 0xFF), st.binary(max_size=128))
def test_every_status_round_trips(dxl_id: int, error: int, params: bytes) -> None:
    wire = dx.encode_status(dxl_id, error, params)
    assert dx.decode(wire) == dx.StatusPacket(dxl_id, error, params)


@given(st.lists(st.tuples(ids, st.integers(0, 0xFF)), min_size=1, max_size=12), st.data())
def test_every_fast_reply_round_trips(slots: list[tuple[int, int]], data: st.DataObject) -> None:
    lengths = data.draw(st.lists(st.integers(0, 16), min_size=len(slots), max_size=len(slots)))
    entries = [
        dx.FastStatusEntry(i, e, data.draw(st.binary(min_size=n, max_size=n)))
        for (i, e), n in zip(slots, lengths, strict=True)
    ]
    wire = dx.encode_fast_status(entries)
    (packet,) = dx.split_packets(wire)
    assert isinstance(packet, dx.StatusPacket)
    assert dx.decode_fast_status(packet, lengths) == entries


@given(st.binary(max_size=64))
def test_stuffing_is_invertible(body: bytes) -> None:
    stuffed = dx.stuff(body)
    assert dx.unstuff(stuffed) == body
    # a stuffed body never contains a header
    assert dx.HEADER not in stuffed


# --------------------------------------------------------------------------- stream parser


def test_parser_takes_one_byte_at_a_time() -> None:
    wire = dx.Ping(1).encode() + dx.encode_status(1, 0, h("06 04 26"))
    parser = dx.PacketParser()
    out = []
    for b in wire:
        out += parser.feed(bytes((b,)))
    assert [type(p) for p in out] == [dx.InstructionPacket, dx.StatusPacket]
    assert parser.pending == 0 and parser.stats.packets == 2 and parser.stats.errors() == 0


def test_parser_counts_each_kind_of_error() -> None:
    ping = dx.Ping(1).encode()
    bad_crc = ping[:-1] + bytes((ping[-1] ^ 0xFF,))
    bad_len = dx.HEADER + b"\x01\x01\x00\x01"  # LEN 1 < minimum 3
    # cut short: it announces more bytes than follow it, and a valid ping starts inside its span
    truncated = dx.Write(2, 224, bytes(40)).encode()[:12]
    stream = b"\x00\x13\x37" + bad_crc + bad_len + truncated + ping
    parser = dx.PacketParser()
    assert parser.feed(stream) == [dx.decode(ping)]
    s = parser.stats
    assert (s.bad_crc, s.bad_length, s.truncated) == (1, 1, 1)
    assert s.garbage_bytes >= 3
    assert parser.pending == 0


def test_parser_rejects_lengths_above_its_limit() -> None:
    parser = dx.PacketParser(max_length=64)
    big = dx.Write(1, 224, bytes(100)).encode()
    ping = dx.Ping(3).encode()
    assert parser.feed(big + ping) == [dx.decode(ping)]
    assert parser.stats.bad_length == 1


def test_parser_keeps_a_partial_header_between_chunks() -> None:
    wire = dx.Ping(5).encode()
    parser = dx.PacketParser()
    assert parser.feed(b"\x10\x20" + wire[:3]) == []
    assert parser.pending == 3
    assert parser.feed(wire[3:]) == [dx.decode(wire)]


def test_parser_clear_drops_buffered_bytes() -> None:
    parser = dx.PacketParser()
    parser.feed(dx.Ping(1).encode()[:6])
    parser.clear()
    assert parser.pending == 0
    assert parser.feed(dx.Ping(2).encode()) == [dx.decode(dx.Ping(2).encode())]


def _damage(kind: int, wire: bytes, noise: bytes, where: int, bit: int) -> bytes:
    if kind == 0:  # garbage
        return noise
    if kind == 1:  # truncation: a packet cut off anywhere after its first byte
        return wire[: 1 + where % (len(wire) - 1)]
    flipped = bytearray(wire)  # a bit flip anywhere in the packet
    flipped[where % len(wire)] ^= 1 << bit
    return bytes(flipped)


# Derandomized: a 16-bit CRC accepts one random span in 65,536, so a truly random run would now
# and then meet a damaged span that is a "valid" packet by chance and fail for no fault of the
# parser. Fixed examples keep CI deterministic while still covering every kind of damage.
@settings(max_examples=300, deadline=None, derandomize=True)
@given(
    st.lists(
        st.tuples(
            requests(),
            st.booleans(),  # damage before this packet?
            st.integers(0, 2),
            st.binary(min_size=1, max_size=40),
            st.integers(0, 1000),
            st.integers(0, 7),
        ),
        min_size=1,
        max_size=12,
    ),
    st.lists(st.integers(1, 17), min_size=1, max_size=40),
)
def test_fuzz_parser_recovers_every_valid_packet(
    items: list[tuple[dx.Request, bool, int, bytes, int, int]], chunk_sizes: list[int]
) -> None:
    """Garbage, truncated packets and bit flips between valid packets, fed in random chunks:
    the parser never raises, and every valid packet comes out, in order."""
    stream = bytearray()
    expected = []
    for req, damaged, kind, noise, where, bit in items:
        wire = req.encode()
        if damaged:
            stream += _damage(kind, wire, noise, where, bit)
        stream += wire
        expected.append(dx.decode(wire))
    parser = dx.PacketParser()
    got: list[dx.Packet] = []
    pos, i = 0, 0
    while pos < len(stream):
        n = chunk_sizes[i % len(chunk_sizes)]
        got += parser.feed(bytes(stream[pos : pos + n]))
        pos += n
        i += 1
    # Nothing extra either: a truncated prefix is never complete and CRC-16 catches every
    # single-bit flip, so the damage itself never passes for a packet.
    assert got == expected
    assert parser.pending < len(dx.HEADER)  # at most a trailing byte that could start a header


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=600), st.integers(1, 64))
def test_fuzz_parser_never_raises_on_garbage(data: bytes, chunk: int) -> None:
    parser = dx.PacketParser()
    for i in range(0, len(data), chunk):
        for packet in parser.feed(data[i : i + chunk]):
            assert isinstance(packet, dx.InstructionPacket | dx.StatusPacket)
    assert parser.pending <= len(data)


@settings(max_examples=200, deadline=None)
@given(st.binary(min_size=10, max_size=80))
def test_decode_raises_only_protocol_errors(data: bytes) -> None:
    raw = dx.HEADER + data[4:]
    try:
        packet = dx.decode(raw)
    except ProtocolError as exc:
        assert str(exc)  # every error explains itself
        return
    assert packet.id == raw[4]
    if isinstance(packet, dx.InstructionPacket):
        try:
            assert dx.parse_request(packet).INSTRUCTION in dx.Instruction
        except ProtocolError as exc:
            assert str(exc)
