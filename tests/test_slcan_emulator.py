"""The slcan adapter emulator against python-can's real ``slcan`` interface (and raw pyserial).

The host side is exactly what the daemon uses with a USB-CAN adapter: python-can's ``slcanBus``
over pyserial on the pty; the far side is a python-can ``virtual`` bus (the ``peer``).
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Iterator

import can
import pytest
import serial

from hubotd.sim_backend.can_links import virtual_link
from hubotd.sim_backend.slcan import SlcanEmulator


@pytest.fixture
def link() -> Iterator[tuple[SlcanEmulator, can.BusABC]]:
    """A started emulator bridged to a fresh virtual channel, and a peer bus on that channel."""
    kwargs, bridge = virtual_link()
    peer = can.Bus(**kwargs)
    emulator = SlcanEmulator(bridge)
    emulator.start()
    try:
        yield emulator, peer
    finally:
        emulator.stop()
        peer.shutdown()
        bridge.shutdown()


@pytest.fixture
def host(link: tuple[SlcanEmulator, can.BusABC]) -> Iterator[can.BusABC]:
    emulator, _ = link
    bus = can.Bus(interface="slcan", channel=emulator.path, bitrate=1_000_000, sleep_after_open=0)
    try:
        yield bus
    finally:
        try:
            bus.shutdown()
        except can.CanError:  # after unplug() the closing "C" cannot be written
            bus.serialPortOrig.close()  # type: ignore[attr-defined]


class Collector(can.Listener):
    """Keeps every frame and every receive error; on_error keeps the Notifier thread alive."""

    def __init__(self) -> None:
        self.frames: list[can.Message] = []
        self.errors: list[Exception] = []
        self.changed = threading.Event()

    def on_message_received(self, msg: can.Message) -> None:
        self.frames.append(msg)
        self.changed.set()

    def on_error(self, exc: Exception) -> None:
        self.errors.append(exc)


def wait_until(condition: object, timeout: float = 10.0) -> bool:
    # An upper bound for a loaded machine, never a measured figure: beside a CPU hog the pty's
    # reader and the Notifier's thread took more than 2 s to be scheduled once (a CI flake).
    assert callable(condition)
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if condition():
            return True
        time.sleep(0.005)
    return bool(condition())


FRAMES = [
    can.Message(
        arbitration_id=0x02C, data=b"\x01\x02\x03\x04\x05\x06\x07\x08", is_extended_id=False
    ),
    can.Message(arbitration_id=0x123, data=b"", is_extended_id=False),
    can.Message(arbitration_id=0x1ABCDEF0, data=b"\xaa\xbb", is_extended_id=True),
    can.Message(arbitration_id=0x029, is_remote_frame=True, dlc=8, is_extended_id=False),
    can.Message(arbitration_id=0x00012345, is_remote_frame=True, dlc=3, is_extended_id=True),
]


def same_frame(a: can.Message, b: can.Message) -> bool:
    return (
        a.arbitration_id == b.arbitration_id
        and a.is_extended_id == b.is_extended_id
        and a.is_remote_frame == b.is_remote_frame
        and a.dlc == b.dlc
        and (a.is_remote_frame or bytes(a.data) == bytes(b.data))
    )


def test_version_and_serial_number(host: can.BusABC) -> None:
    assert host.get_version(1.0) == (10, 13)  # type: ignore[attr-defined]
    assert host.get_serial_number(1.0) == "EMU1"  # type: ignore[attr-defined]


def test_frames_cross_both_ways(link: tuple[SlcanEmulator, can.BusABC], host: can.BusABC) -> None:
    emulator, peer = link
    for frame in FRAMES:
        host.send(frame, timeout=0.5)
        got = peer.recv(timeout=1.0)
        assert got is not None and same_frame(got, frame), (frame, got)
    for frame in FRAMES:
        peer.send(frame)
        got = host.recv(timeout=1.0)
        assert got is not None and same_frame(got, frame), (frame, got)
    # The host may read a line before the emulator has counted it: wait for the counters.
    assert wait_until(lambda: emulator.counters["frames_to_host"] == len(FRAMES))
    assert emulator.counters["frames_to_bus"] == len(FRAMES)


def test_acks_are_drained_by_a_notifier_3000_frames(
    link: tuple[SlcanEmulator, can.BusABC], host: can.BusABC
) -> None:
    """Every transmit is acked with z\\r; without a reader the pty fills after ~1,850 frames."""
    emulator, peer = link
    collector = Collector()
    notifier = can.Notifier(host, [collector], timeout=0.05)
    try:
        for i in range(3000):
            host.send(can.Message(arbitration_id=i & 0x7FF, data=i.to_bytes(2, "little")), 0.5)
        assert wait_until(lambda: emulator.counters["frames_to_bus"] == 3000)
        received = []
        while (msg := peer.recv(timeout=0.2)) is not None:
            received.append(int.from_bytes(msg.data, "little"))
        assert received == list(range(3000))
        # And the other way, with the same Notifier reading.
        for i in range(1000):
            peer.send(can.Message(arbitration_id=0x100, data=i.to_bytes(2, "little")))
        assert wait_until(lambda: len(collector.frames) == 1000)
        assert [int.from_bytes(m.data, "little") for m in collector.frames] == list(range(1000))
        assert collector.errors == []
        assert emulator.counters["host_overruns"] == 0
    finally:
        notifier.stop()


def test_garbage_line_is_survived_by_a_listener_with_on_error(
    link: tuple[SlcanEmulator, can.BusABC], host: can.BusABC
) -> None:
    emulator, peer = link
    collector = Collector()
    notifier = can.Notifier(host, [collector], timeout=0.05)
    try:
        emulator.inject_garbage(b"tXYZ8NOTHEX")
        assert wait_until(lambda: len(collector.errors) == 1)
        assert isinstance(collector.errors[0], ValueError)  # python-can issue #1821
        peer.send(can.Message(arbitration_id=0x42, data=b"\x01"))
        assert wait_until(lambda: len(collector.frames) == 1), "the reader thread is alive"
        assert collector.frames[0].arbitration_id == 0x42
    finally:
        notifier.stop()


def test_lawicel_commands_on_the_raw_port(link: tuple[SlcanEmulator, can.BusABC]) -> None:
    emulator, peer = link
    port = serial.Serial(emulator.path, timeout=0.5)
    try:

        def ask(line: bytes, expect_len: int) -> bytes:
            port.write(line)
            return bytes(port.read(expect_len))

        assert ask(b"t1230\r", 1) == b"\a", "closed channel refuses transmits"
        assert ask(b"S8\r", 1) == b"\r"
        assert ask(b"s031C\r", 1) == b"\r"
        assert ask(b"S9\r", 1) == b"\a"
        assert ask(b"V\r", 6) == b"V1013\r"
        assert ask(b"N\r", 6) == b"NEMU1\r"
        assert ask(b"F\r", 4) == b"F00\r"
        assert ask(b"O\r", 1) == b"\r"
        assert ask(b"O\r", 1) == b"\a", "already open"
        assert ask(b"S6\r", 1) == b"\a", "bit rate only while closed"
        assert ask(b"t12\r", 1) == b"\a"
        assert ask(b"t1232AA\r", 1) == b"\a", "DLC 2 needs 4 hex digits"
        assert ask(b"t8001\r", 1) == b"\a", "0x800 is not an 11-bit id"
        assert ask(b"Q\r", 1) == b"\a"
        assert ask(b"t1232AABB\r", 2) == b"z\r"
        assert ask(b"T1ABCDEF01CC\r", 2) == b"Z\r"
        assert ask(b"r1238\r", 2) == b"z\r"
        got = [peer.recv(timeout=0.5) for _ in range(3)]
        assert [m.arbitration_id for m in got if m] == [0x123, 0x1ABCDEF0, 0x123]
        assert ask(b"C\r", 1) == b"\r"
        peer.send(can.Message(arbitration_id=0x55, data=b""))
        assert port.read(1) == b"", "nothing is delivered while the channel is closed"
        assert emulator.counters["bad_lines"] == 3
    finally:
        port.close()


def test_unplug_makes_the_host_fail(
    link: tuple[SlcanEmulator, can.BusABC], host: can.BusABC
) -> None:
    emulator, _ = link
    assert os.path.realpath(emulator.path) == emulator.pty_path
    host.send(can.Message(arbitration_id=0x10, data=b""), timeout=0.5)
    emulator.unplug()
    # The adapter's link vanishes first, so nobody can open the pty number once it is reused.
    assert not os.path.lexists(emulator.path)
    with pytest.raises(can.CanError):
        can.Bus(interface="slcan", channel=emulator.path, bitrate=1_000_000, sleep_after_open=0)
    with pytest.raises(can.CanError):
        host.recv(timeout=0.2)
    # python-can wraps the write error in a CanError, except when a changed write timeout makes
    # pyserial reconfigure the port first: then pyserial's SerialException (an OSError) escapes.
    with pytest.raises((can.CanError, OSError)):
        host.send(can.Message(arbitration_id=0x10, data=b""), timeout=0.2)
    emulator.unplug()  # idempotent
    emulator.stop()
