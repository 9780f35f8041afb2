"""The Feetech transport against emulated STS3215 servos, on an in-memory link and on a pty:
every exchange the bus driver and the setup tools build on, and what a damaged line does."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from dataclasses import dataclass

import pytest

from hubotd.drivers.errors import BusTimeoutError, ConfigError, DriverError
from hubotd.drivers.feetech import FeetechBusConfig, FeetechTransport
from hubotd.protocol import feetech as fe
from hubotd.protocol.feetech_table import FEEDBACK_ADDRESS, FEEDBACK_LENGTH, STS3215
from hubotd.sim_backend.feetech import EmulatedStsServo, FeetechBusEmulator
from hubotd.sim_backend.physics import MonotonicClock
from hubotd.sim_backend.serial_links import PtyLink, memory_serial_pair

IDS = (1, 2, 3)


@dataclass
class Rig:
    emulator: FeetechBusEmulator
    transport: FeetechTransport

    def servo(self, servo_id: int) -> EmulatedStsServo:
        return self.emulator.servo(servo_id)


#: The emulator answers from a thread: beside the rest of the suite on two cores it can be
#: scheduled several ms late, past the 10 ms a servo needs, and a sync read then lost every reply
#: after the first. These tests are about what the transport does with the replies, not about
#: how fast they come, so they wait 0.2 s.
CONFIG = FeetechBusConfig(port="memory", timeout=0.2)


@pytest.fixture(params=["memory", "pty"])
def rig(request: pytest.FixtureRequest) -> Iterator[Rig]:
    clock = MonotonicClock()
    servos = [EmulatedStsServo(i, clock=clock) for i in IDS]
    if request.param == "memory":
        master, device = memory_serial_pair("sts")
        emulator = FeetechBusEmulator(device, servos).start()
        transport = FeetechTransport("sts", CONFIG, port=master)  # type: ignore[arg-type]
        closers = [master.close, device.close]
    else:
        pty = PtyLink()
        emulator = FeetechBusEmulator(pty.device, servos).start()
        transport = FeetechTransport("sts", dataclasses.replace(CONFIG, port=pty.path))
        closers = [pty.close]
    transport.open()
    try:
        yield Rig(emulator, transport)
    finally:
        transport.close()
        emulator.stop()
        for close in closers:
            close()


def test_ping_read_and_write_a_servo(rig: Rig) -> None:
    t = rig.transport
    assert all(t.ping(i) for i in IDS) and not t.ping(9)
    model = STS3215["Model_Number"]
    raw = t.read(2, model.address, model.size, what="Model_Number")
    assert model.decode(raw) == STS3215.model_number == 777
    acc = STS3215["Acceleration"]
    t.write(2, acc.address, acc.encode(40))
    assert acc.decode(t.read(2, acc.address, acc.size)) == 40
    assert rig.servo(2).peek("Acceleration") == 40 and rig.servo(1).peek("Acceleration") != 40


def test_sync_read_and_write_every_servo_in_one_exchange(rig: Rig) -> None:
    t = rig.transport
    goal = STS3215["Goal_Position"]
    t.sync_write(goal.address, goal.size, [(i, goal.encode(1000 + 100 * i)) for i in IDS])
    # Nothing answers a Sync Write: the Sync Read after it is served after it (one bus).
    data, errors = t.sync_read(IDS, FEEDBACK_ADDRESS, FEEDBACK_LENGTH)
    assert sorted(data) == list(IDS) and errors == {}
    assert all(len(block) == FEEDBACK_LENGTH for block in data.values())
    assert [rig.servo(i).peek("Goal_Position") for i in IDS] == [1100, 1200, 1300]


def test_a_silent_servo_leaves_its_slot_empty_and_the_others_are_read(rig: Rig) -> None:
    rig.servo(2).silent = True
    data, _ = rig.transport.sync_read(IDS, FEEDBACK_ADDRESS, FEEDBACK_LENGTH)
    assert sorted(data) == [1, 3]  # the servo after the silent one is still read
    assert rig.transport.counters()["timeouts"] >= 1
    with pytest.raises(BusTimeoutError, match=r"id 2 gave no valid answer to Read after 2 tries"):
        rig.transport.read(2, 3, 2, retries=1)


def test_an_error_bit_in_a_reply_is_named(rig: Rig) -> None:
    rig.servo(3).voltage = 3.0  # below the STS3215's minimum input voltage
    data, errors = rig.transport.sync_read(IDS, FEEDBACK_ADDRESS, FEEDBACK_LENGTH)
    assert sorted(data) == list(IDS) and errors[3] & fe.StatusError.VOLTAGE
    with pytest.raises(DriverError, match=r"id 3 answered Read with .*voltage"):
        rig.transport.read(3, 3, 2)


def test_damaged_replies_are_counted_and_retries_recover(rig: Rig) -> None:
    rig.emulator.corrupt_rate = 0.3
    rig.emulator.garbage_rate = 0.3
    model = STS3215["Model_Number"]
    for _ in range(20):
        assert model.decode(rig.transport.read(1, model.address, 2, retries=10)) == 777
    counts = rig.transport.counters()
    assert counts["checksum_errors"] > 0 and counts["garbage_bytes"] > 0 and counts["retries"] > 0


def test_the_config_refuses_what_cannot_work() -> None:
    with pytest.raises(ConfigError, match=r"baudrate=12345: expected one of 1000000, 500000"):
        FeetechBusConfig(port="x", baudrate=12345)
    with pytest.raises(ConfigError, match=r"timeout=0: expected 0 < timeout <= 1 s"):
        FeetechBusConfig(port="x", timeout=0)
