"""The Dynamixel driver's lean cyclic I/O (``_LeanFd``): the fd of a pyserial POSIX port, read and
written directly, with pyserial's failure semantics. Real ptys and pipes, no stand-ins.

The driver's behaviour over it is covered by every ``pty`` case of test_dynamixel_driver.py
(the port opened by path takes the lean path; the ``memory`` cases take pyserial's duck type).
"""

from __future__ import annotations

import os
import threading
import time

import pytest
import serial

from hubotd.drivers.base import JointConfig, JointLimits
from hubotd.drivers.dynamixel import DynamixelBus, DynamixelBusConfig, _LeanFd
from hubotd.protocol.control_table import XM430_W350
from hubotd.sim_backend.dynamixel import DynamixelBusEmulator, EmulatedServo
from hubotd.sim_backend.physics import MonotonicClock
from hubotd.sim_backend.serial_links import PtyLink


class _PipePort:
    """Just what _LeanFd takes of a pyserial port: its ``fd`` (here a pipe's read end)."""

    def __init__(self, fd: int) -> None:
        self.fd = fd

    def write(self, data: bytes) -> int:  # pragma: no cover - a pipe's read end is not written
        raise AssertionError("not written in these tests")


def test_a_readable_port_that_reads_nothing_is_reported_as_disconnected() -> None:
    read_end, write_end = os.pipe()
    os.write(write_end, b"\xff\xff")
    os.close(write_end)  # end of file: select says readable, read returns b""
    lean = _LeanFd(_PipePort(read_end))
    try:
        with pytest.raises(serial.SerialException, match="returned no data"):
            lean.read(10, timeout=1.0)
    finally:
        os.close(read_end)


def test_a_read_returns_what_came_before_its_timeout() -> None:
    read_end, write_end = os.pipe()
    lean = _LeanFd(_PipePort(read_end))
    try:
        os.write(write_end, b"abc")
        assert lean.read(3, timeout=1.0) == b"abc"  # all of it: at once
        os.write(write_end, b"de")
        assert lean.read(5, timeout=0.05) == b"de"  # short: what there was when time ran out
        assert lean.read(1, timeout=0.0) == b""
        assert lean.in_waiting() == 0
        os.write(write_end, b"xyz")
        assert lean.in_waiting() == 3
    finally:
        os.close(read_end)
        os.close(write_end)


def test_a_write_larger_than_the_pty_buffer_is_finished_whole_and_in_order() -> None:
    link = PtyLink()
    port = serial.Serial(link.path, timeout=0.1)
    data = bytes(range(256)) * 1024  # 256 KiB: many times a pty's buffer
    received = bytearray()

    def drain() -> None:
        deadline = time.monotonic() + 30.0
        while len(received) < len(data) and time.monotonic() < deadline:
            time.sleep(0.001)  # slowly, so the master's os.write takes only part of it
            received.extend(link.device.read(65536))

    link.device.timeout = 0.05
    reader = threading.Thread(target=drain, daemon=True)
    reader.start()
    try:
        _LeanFd(port).write(data)
        reader.join(30.0)
        assert bytes(received) == data
    finally:
        port.close()
        link.close()


def test_a_bus_opened_by_path_reads_and_writes_through_the_fd() -> None:
    link = PtyLink()
    servos = [EmulatedServo(i, XM430_W350, clock=MonotonicClock()) for i in (1, 2)]
    emulator = DynamixelBusEmulator(link.device, servos).start()
    limits = JointLimits(-1.5, 1.5, velocity_max=3.0)
    joints = [JointConfig("a", 1, limits=limits), JointConfig("b", 2, limits=limits)]
    bus = DynamixelBus("dxl", joints, DynamixelBusConfig(port=link.path))
    try:
        assert bus.configure() and bus.activate(), bus.last_error
        fd = bus.transport.lean_fd
        assert fd is not None and fd == bus.transport.port.fd  # type: ignore[union-attr]
        before = bus.counters()["transactions"]
        for _ in range(20):
            assert all(s.ok for s in bus.read().values())
            bus.write({"a": 0.3, "b": -0.2})
        assert bus.counters()["transactions"] - before >= 40
        assert bus.counters()["timeouts"] == 0
        goal = XM430_W350["Goal_Position"]
        assert servos[0].peek("Goal_Position") == goal.from_si(0.3)
        assert servos[1].peek("Goal_Position") == goal.from_si(-0.2)
    finally:
        bus.shutdown()
        emulator.stop()
        link.close()
    assert bus.transport.lean_fd is None  # the fd went with the port
