"""Feetech's own SDK (``scservo_sdk``, the ``feetech-servo-sdk`` package LeRobot uses) as an
independent peer of the emulated STS3215 bus, over a pty.

If the SDK, written against real servos, can ping, read, write, reg-write, sync-write and
sync-read the emulator exactly as it would real ones (``PortHandler`` + ``PacketHandler(0)``,
the STS byte order), the emulator's framing, checksum, reply ids and reply timing are at least
what real hardware looks like to the most widely used master.

The SDK waits for a reply only about 34 ms (its ``setPacketTimeout``: the bytes' time plus
twice a 16 ms latency timer plus 2 ms), and the emulator is a thread of this process: on a
loaded machine a reply can miss that window. A lost reply is tried again, a few times, as
``tests/test_motors.py`` does for the Dynamixel SDK (every request here is idempotent); what
still fails after that fails the test.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from typing import Any

import pytest
import scservo_sdk as scs

from hubotd.protocol.feetech_table import LOCK_REGISTER, STS3215
from hubotd.sim_backend.feetech import EmulatedStsServo, FeetechBusEmulator
from hubotd.sim_backend.physics import FirstOrderActuator, MonotonicClock
from hubotd.sim_backend.serial_links import PtyLink

T = STS3215
ID = T["ID"].address
LOCK = T[LOCK_REGISTER].address
TORQUE = T["Torque_Enable"].address
ACCELERATION = T["Acceleration"].address
GOAL = T["Goal_Position"].address
SPEED = T["Goal_Velocity"].address
MAX_LIMIT = T["Max_Position_Limit"].address
PRESENT = T["Present_Position"].address
VOLTAGE = T["Present_Voltage"].address

#: Tries of one SDK exchange whose reply was lost (timed out, or cut short by the timeout).
SDK_TRIES = 5
_LOST = (scs.COMM_RX_TIMEOUT, scs.COMM_RX_CORRUPT)

#: (PortHandler, the packet handler, the bus); the SDK is untyped.
SdkBus = tuple[Any, Any, FeetechBusEmulator]


def tried(port: Any, exchange: Callable[[], Any]) -> Any:
    """``exchange()`` again while its reply is lost, up to :data:`SDK_TRIES` times.

    Its result is the SDK's return value: a tuple whose result code is second-last (reads:
    ``(data, result, error)``; writes: ``(result, error)``) or the code alone (group reads).
    A late reply of a lost try is dropped from the input first, so the next try reads its own.
    """
    for _ in range(SDK_TRIES):
        out = exchange()
        result = out if isinstance(out, int) else out[-2]
        if result not in _LOST:
            return out
        port.ser.reset_input_buffer()
    return out


@pytest.fixture
def sdk_bus() -> Iterator[SdkBus]:
    # The SDK's receive loop spins on read(timeout=0) holding the GIL; a short switch interval
    # lets the emulator thread answer well inside the SDK's ~34 ms packet timeout.
    old_interval = sys.getswitchinterval()
    sys.setswitchinterval(0.0005)
    clock = MonotonicClock()
    servos = [EmulatedStsServo(i, T, FirstOrderActuator(clock), clock) for i in (1, 2)]
    link = PtyLink()
    bus = FeetechBusEmulator(link.device, servos).start()
    port = scs.PortHandler(link.path)
    assert port.openPort()
    assert port.setBaudRate(1_000_000)
    try:
        yield port, scs.PacketHandler(0), bus
    finally:
        port.closePort()
        assert bus.stop(1.0)
        link.close()
        sys.setswitchinterval(old_interval)


def test_ping_read_write(sdk_bus: SdkBus) -> None:
    port, ph, _ = sdk_bus
    # ping() is a Ping and then a read of the model number at address 3.
    assert tried(port, lambda: ph.ping(port, 1)) == (777, scs.COMM_SUCCESS, 0)
    assert tried(port, lambda: ph.read2ByteTxRx(port, 2, PRESENT)) == (2048, scs.COMM_SUCCESS, 0)
    assert tried(port, lambda: ph.read1ByteTxRx(port, 2, VOLTAGE)) == (74, scs.COMM_SUCCESS, 0)

    assert tried(port, lambda: ph.write2ByteTxRx(port, 1, GOAL, 3000)) == (scs.COMM_SUCCESS, 0)
    assert tried(port, lambda: ph.read2ByteTxRx(port, 1, GOAL)) == (3000, scs.COMM_SUCCESS, 0)
    # The goal write switched the torque on, as a real STS3215's does.
    assert tried(port, lambda: ph.read1ByteTxRx(port, 1, TORQUE)) == (1, scs.COMM_SUCCESS, 0)

    # Sign-magnitude through the SDK's own macros.
    speed = scs.SCS_TOSCS(-300, 15)
    assert tried(port, lambda: ph.write2ByteTxRx(port, 2, SPEED, speed)) == (scs.COMM_SUCCESS, 0)
    value, result, _ = tried(port, lambda: ph.read2ByteTxRx(port, 2, SPEED))
    assert (scs.SCS_TOHOST(value, 15), result) == (-300, scs.COMM_SUCCESS)

    # An error bit comes back through the SDK: a goal beyond the angle limit.
    assert tried(port, lambda: ph.write2ByteTxRx(port, 2, MAX_LIMIT, 2500)) == (
        scs.COMM_SUCCESS,
        0,
    )
    result, error = tried(port, lambda: ph.write2ByteTxRx(port, 2, GOAL, 3000))
    assert (result, error) == (scs.COMM_SUCCESS, scs.ERRBIT_ANGLE)
    assert ph.getRxPacketError(error) == "[RxPacketError] Angle sen error!"


def test_sync_write_and_sync_read(sdk_bus: SdkBus) -> None:
    port, ph, _ = sdk_bus
    writer = scs.GroupSyncWrite(port, ph, ACCELERATION, 1)
    assert writer.addParam(1, [10]) and writer.addParam(2, [20])
    assert writer.txPacket() == scs.COMM_SUCCESS  # broadcast: the SDK waits for nothing
    reader = scs.GroupSyncRead(port, ph, ACCELERATION, 1)
    assert reader.addParam(2) and reader.addParam(1)
    assert tried(port, reader.txRxPacket) == scs.COMM_SUCCESS
    assert [reader.getData(i, ACCELERATION, 1) for i in (1, 2)] == [10, 20]

    # The feedback block of both (torque off: at rest where they started).
    feedback = scs.GroupSyncRead(port, ph, PRESENT, 15)
    assert feedback.addParam(1) and feedback.addParam(2)
    assert tried(port, feedback.txRxPacket) == scs.COMM_SUCCESS
    assert [feedback.getData(i, PRESENT, 2) for i in (1, 2)] == [2048, 2048]
    assert [feedback.getData(i, VOLTAGE, 1) for i in (1, 2)] == [74, 74]

    goals = scs.GroupSyncWrite(port, ph, GOAL, 2)
    assert goals.addParam(1, [0xD0, 0x07]) and goals.addParam(2, [0xB8, 0x0B])  # 2000, 3000
    assert goals.txPacket() == scs.COMM_SUCCESS
    reader = scs.GroupSyncRead(port, ph, GOAL, 2)
    assert reader.addParam(1) and reader.addParam(2)
    assert tried(port, reader.txRxPacket) == scs.COMM_SUCCESS
    assert [reader.getData(i, GOAL, 2) for i in (1, 2)] == [2000, 3000]


def test_reg_write_then_broadcast_action(sdk_bus: SdkBus) -> None:
    port, ph, _ = sdk_bus
    for servo_id, goal in ((1, 1000), (2, 1500)):
        data = [scs.SCS_LOBYTE(goal), scs.SCS_HIBYTE(goal)]
        result = tried(port, lambda i=servo_id, d=data: ph.regWriteTxRx(port, i, GOAL, 2, d))
        assert result == (scs.COMM_SUCCESS, 0)
    assert tried(port, lambda: ph.read2ByteTxRx(port, 1, GOAL)) == (2048, scs.COMM_SUCCESS, 0)
    assert ph.action(port, scs.BROADCAST_ID) == scs.COMM_SUCCESS
    assert tried(port, lambda: ph.read2ByteTxRx(port, 1, GOAL)) == (1000, scs.COMM_SUCCESS, 0)
    assert tried(port, lambda: ph.read2ByteTxRx(port, 2, GOAL)) == (1500, scs.COMM_SUCCESS, 0)


def test_id_change_as_lerobot_sets_a_servo_up(sdk_bus: SdkBus) -> None:
    port, ph, bus = sdk_bus
    assert tried(port, lambda: ph.write1ByteTxRx(port, 2, LOCK, 0)) == (scs.COMM_SUCCESS, 0)
    # Confirmed from the old id (the SDK would drop a reply from another id and time out). Not
    # retried as the other exchanges are: the write may have taken with its reply lost (the
    # emulator's thread late beside the suite), and a retry to id 2 would then find nobody.
    result = ph.write1ByteTxRx(port, 2, ID, 7)
    if result[0] in _LOST:
        port.ser.reset_input_buffer()
        assert bus.servo(7).id == 7  # it took: the reply alone was lost
    else:
        assert result == (scs.COMM_SUCCESS, 0)
    assert tried(port, lambda: ph.write1ByteTxRx(port, 7, LOCK, 1)) == (scs.COMM_SUCCESS, 0)
    assert tried(port, lambda: ph.ping(port, 7)) == (777, scs.COMM_SUCCESS, 0)
    bus.servo(7).power_cycle()  # written while unlocked: kept
    assert tried(port, lambda: ph.ping(port, 7)) == (777, scs.COMM_SUCCESS, 0)
    model, result, _ = ph.ping(port, 2)  # nobody answers at the old id: a timeout, not retried
    assert (model, result) == (0, scs.COMM_RX_TIMEOUT)
