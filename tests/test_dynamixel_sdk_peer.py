"""The official ROBOTIS dynamixel_sdk as an independent peer of the emulated bus, over a pty.

If the SDK (written against real servos) can ping, read, write, sync-read and broadcast-ping the
emulator, the emulator's framing, CRC, stuffing and reply timing are at least what real
hardware looks like to the most widely used master.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from typing import Any

import dynamixel_sdk as sdk
import pytest

from hubotd.protocol.control_table import XM430_W350
from hubotd.sim_backend.dynamixel import DynamixelBusEmulator, EmulatedServo
from hubotd.sim_backend.physics import FirstOrderActuator, MonotonicClock
from hubotd.sim_backend.serial_links import PtyLink

T = XM430_W350
PRESENT = T["Present_Position"].address
GOAL = T["Goal_Position"].address

#: (PortHandler, PacketHandler, bus); the SDK is untyped.
SdkBus = tuple[Any, Any, DynamixelBusEmulator]


@pytest.fixture
def sdk_bus() -> Iterator[SdkBus]:
    # The SDK's receive loop spins on read(timeout=0) holding the GIL; a short switch interval
    # lets the emulator thread answer well inside the SDK's ~34 ms packet timeout.
    old_interval = sys.getswitchinterval()
    sys.setswitchinterval(0.0005)
    clock = MonotonicClock()
    servos = [EmulatedServo(i, T, FirstOrderActuator(clock), clock) for i in (1, 2)]
    link = PtyLink()
    bus = DynamixelBusEmulator(link.device, servos).start()
    port = sdk.PortHandler(link.path)
    assert port.openPort()
    assert port.setBaudRate(1_000_000)
    try:
        yield port, sdk.PacketHandler(2.0), bus
    finally:
        port.closePort()
        assert bus.stop(1.0)
        link.close()
        sys.setswitchinterval(old_interval)


def test_ping_read_write(sdk_bus: SdkBus) -> None:
    port, ph, _ = sdk_bus
    model, result, error = ph.ping(port, 1)
    assert (model, result, error) == (1020, sdk.COMM_SUCCESS, 0)

    value, result, error = ph.read4ByteTxRx(port, 2, PRESENT)
    assert (value, result, error) == (2048, sdk.COMM_SUCCESS, 0)

    result, error = ph.write4ByteTxRx(port, 1, GOAL, 3000)
    assert (result, error) == (sdk.COMM_SUCCESS, 0)
    value, result, error = ph.read4ByteTxRx(port, 1, GOAL)
    assert (value, result, error) == (3000, sdk.COMM_SUCCESS, 0)

    # A value whose bytes are FF FF FD FF: the SDK stuffs it, the emulator must unstuff, and
    # the read reply is stuffed again.
    offset = T["Homing_Offset"].address
    result, error = ph.write4ByteTxRx(port, 1, offset, 0xFFFDFFFF)
    assert (result, error) == (sdk.COMM_SUCCESS, 0)
    value, result, _ = ph.read4ByteTxRx(port, 1, offset)
    assert (value, result) == (0xFFFDFFFF, sdk.COMM_SUCCESS)

    # An error number comes back through the SDK too: Data Limit for an out-of-range goal.
    result, error = ph.write4ByteTxRx(port, 1, GOAL, 5000)
    assert (result, error) == (sdk.COMM_SUCCESS, 6)


def test_sync_read_and_fast_sync_read(
    sdk_bus: SdkBus,
) -> None:
    port, ph, _ = sdk_bus
    assert ph.write4ByteTxRx(port, 2, GOAL, 1000) == (sdk.COMM_SUCCESS, 0)
    group = sdk.GroupSyncRead(port, ph, GOAL, 4)
    assert group.addParam(1) and group.addParam(2)
    assert group.txRxPacket() == sdk.COMM_SUCCESS
    assert [group.getData(i, GOAL, 4) for i in (1, 2)] == [2048, 1000]

    present = sdk.GroupSyncRead(port, ph, PRESENT, 4)
    assert present.addParam(1) and present.addParam(2)
    assert present.fastSyncRead() == sdk.COMM_SUCCESS
    assert [present.getData(i, PRESENT, 4) for i in (1, 2)] == [2048, 2048]


def test_broadcast_ping_finds_both(sdk_bus: SdkBus) -> None:
    port, ph, _ = sdk_bus
    found, result = ph.broadcastPing(port)
    assert result == sdk.COMM_SUCCESS
    assert sorted(found) == [1, 2]
    assert all(found[i][0] == 1020 for i in (1, 2))
