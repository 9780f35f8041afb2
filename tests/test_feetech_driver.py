"""The Feetech bus driver against emulated STS3215 servos, on an in-memory link and on a pty:
the lifecycle, goals and the servos' own limits, faults in words, recovery, and the refusals."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from hubotd.drivers.base import ControlMode, JointConfig, JointLimits, LifecycleState
from hubotd.drivers.errors import ConfigError
from hubotd.drivers.feetech import FeetechBus, FeetechBusConfig
from hubotd.drivers.supervisor import Backoff
from hubotd.protocol import feetech as fe
from hubotd.protocol.control_table import Area
from hubotd.protocol.feetech_table import LOCK_REGISTER, STS3215, sts_series
from hubotd.sim_backend.feetech import EmulatedStsServo, FeetechBusEmulator
from hubotd.sim_backend.physics import MonotonicClock
from hubotd.sim_backend.serial_links import PtyLink, memory_serial_pair

NAMES = {1: "shoulder_pan", 2: "shoulder_lift", 3: "elbow_flex"}
LIMITS = JointLimits(position_min=-1.5, position_max=1.5, velocity_max=3.0)


def joints(ids: dict[int, str] = NAMES) -> list[JointConfig]:
    return [JointConfig(name, i, limits=LIMITS) for i, name in ids.items()]


@dataclass
class Rig:
    emulator: FeetechBusEmulator
    make_bus: Callable[..., FeetechBus]

    def servo(self, servo_id: int) -> EmulatedStsServo:
        return self.emulator.servo(servo_id)


def _rig(link: str, servos: list[EmulatedStsServo]) -> Iterator[Rig]:
    buses: list[FeetechBus] = []
    closers: list[Callable[[], None]] = []
    if link == "memory":
        master, device = memory_serial_pair("sts")
        emulator = FeetechBusEmulator(device, servos).start()
        closers += [master.close, device.close]

        def make(js: list[JointConfig] | None = None, **kw: object) -> FeetechBus:
            config = FeetechBusConfig(port="memory", **kw)  # type: ignore[arg-type]
            bus = FeetechBus("sts", js or joints(), config, port=master)  # type: ignore[arg-type]
            buses.append(bus)
            return bus
    else:
        pty = PtyLink()
        emulator = FeetechBusEmulator(pty.device, servos).start()
        closers.append(pty.close)

        def make(js: list[JointConfig] | None = None, **kw: object) -> FeetechBus:
            config = FeetechBusConfig(port=pty.path, **kw)  # type: ignore[arg-type]
            bus = FeetechBus("sts", js or joints(), config)
            buses.append(bus)
            return bus

    try:
        yield Rig(emulator, make)
    finally:
        for b in buses:
            b.shutdown()
        emulator.stop()
        for close in closers:
            close()


def _servos() -> list[EmulatedStsServo]:
    clock = MonotonicClock()
    return [EmulatedStsServo(i, clock=clock) for i in NAMES]


@pytest.fixture(params=["memory", "pty"])
def rig(request: pytest.FixtureRequest) -> Iterator[Rig]:
    yield from _rig(request.param, _servos())


def wait_for(pred: Callable[[], bool], bus: FeetechBus, goals: dict[str, float] | None = None,
             limit: float = 5.0) -> bool:  # fmt: skip
    """Cycles as the control loop runs them (read, then the goals) until ``pred`` holds; the
    limit is a deadline for a loaded machine, not a measured time."""
    deadline = time.monotonic() + limit
    while time.monotonic() < deadline:
        bus.read()
        if goals:
            bus.write(goals)
        if pred():
            return True
        time.sleep(0.005)
    return False


def test_configure_writes_the_eeprom_only_where_a_servo_holds_another_value(rig: Rig) -> None:
    eeprom = {r.address for r in STS3215.registers if r.area is Area.EEPROM}
    lock = STS3215[LOCK_REGISTER].address
    writes: list[tuple[int, int]] = []

    def record(request: fe.AnyRequest) -> None:
        if isinstance(request, fe.Write) and (request.address in eeprom or request.address == lock):
            writes.append((request.id, request.address))

    rig.emulator.on_request = record
    first = rig.make_bus()
    assert first.configure(), first.last_error
    first.shutdown()
    assert {i for i, _ in writes} == set(NAMES)  # factory servos: the limits differ
    writes.clear()
    # Every servo holds the settings now: a second start writes no EEPROM byte, unlocks nothing.
    again = rig.make_bus()
    assert again.configure(), again.last_error
    again.shutdown()
    assert writes == []
    # A changed limit on one joint: that servo alone is unlocked, written and locked again.
    narrower = [JointConfig(n, i, limits=LIMITS) for i, n in NAMES.items() if i != 3]
    narrower.append(JointConfig(NAMES[3], 3, limits=JointLimits(-1.0, 1.5, 3.0)))
    third = rig.make_bus(narrower)
    assert third.configure(), third.last_error
    low = STS3215["Min_Position_Limit"].address
    assert writes == [(3, lock), (3, low), (3, lock)]
    assert rig.servo(3).locked


def test_configure_activate_read_and_the_servos_own_settings(rig: Rig) -> None:
    bus = rig.make_bus()
    assert bus.configure(), bus.last_error
    states = bus.read()
    assert set(states) == set(NAMES.values())
    assert all(
        s.ok and abs(s.position) < 0.01 and math.isfinite(s.velocity) for s in states.values()
    )
    assert bus.activate(), bus.last_error
    assert all(rig.servo(i).torque_enabled for i in NAMES)
    servo = rig.servo(1)
    assert servo.peek("Return_Delay_Time") == 0 and servo.peek("Operating_Mode") == 0
    # the joint's limits are the servo's own angle limits, below the planner
    assert (
        servo.peek("Max_Position_Limit") == round(1.5 / STS3215["Max_Position_Limit"].scale) + 2048
    )
    assert (
        servo.peek("Min_Position_Limit") == round(-1.5 / STS3215["Min_Position_Limit"].scale) + 2048
    )
    assert servo.locked  # the EEPROM is locked again after the settings
    health = bus.read()["shoulder_pan"].details
    assert health["voltage"] == pytest.approx(7.4) and health["error"] == []


def test_a_goal_moves_the_joint_and_the_limit_clamps_it(rig: Rig) -> None:
    bus = rig.make_bus()
    assert bus.configure() and bus.activate(), bus.last_error
    result = bus.write({"elbow_flex": 0.5, "shoulder_pan": 2.0})
    assert result.sent == {"elbow_flex": 0.5, "shoulder_pan": 1.5}
    goals = {"elbow_flex": 0.5, "shoulder_pan": 1.5}
    assert wait_for(lambda: abs(bus.states()["elbow_flex"].position - 0.5) < 0.01, bus, goals)
    assert wait_for(lambda: abs(bus.states()["shoulder_pan"].position - 1.5) < 0.01, bus, goals)


def test_every_missing_servo_and_wrong_model_is_named_at_once() -> None:
    other = sts_series("STS3250", 999)  # a model this bus is not configured for
    servos = [EmulatedStsServo(1), EmulatedStsServo(2, other)]
    for rig in _rig("memory", servos):
        bus = rig.make_bus(setup_retries=0)
        assert not bus.configure() and bus.state is LifecycleState.ERROR
        assert "id 3 (elbow_flex) missing" in bus.last_error
        assert (
            "id 2 (shoulder_lift) answers model number 999 (a model hubotd has no table for), "
            "expected STS3215 (777)"
        ) in bus.last_error


def test_a_silent_servo_goes_stale_then_faulted_and_the_others_keep_working(rig: Rig) -> None:
    bus = rig.make_bus(fault_after=3)
    assert bus.configure() and bus.activate()
    held = bus.read()["shoulder_lift"].position
    rig.servo(2).silent = True
    s = bus.read()
    assert s["shoulder_lift"].stale and s["shoulder_lift"].position == held
    for _ in range(3):
        s = bus.read()
    assert "no response for 3 consecutive reads" in s["shoulder_lift"].fault
    goals = {"elbow_flex": 0.4}
    assert wait_for(lambda: abs(bus.states()["elbow_flex"].position - 0.4) < 0.01, bus, goals)
    rig.servo(2).silent = False
    assert wait_for(lambda: bus.states()["shoulder_lift"].ok, bus)


def test_an_error_bit_is_the_joints_fault_in_words(rig: Rig) -> None:
    bus = rig.make_bus()
    assert bus.configure() and bus.activate()
    rig.servo(3).voltage = 3.0
    assert wait_for(lambda: "voltage" in bus.states()["elbow_flex"].fault, bus)
    rig.servo(3).voltage = 7.4
    assert wait_for(lambda: bus.states()["elbow_flex"].ok, bus)


def test_a_torque_loss_is_a_fault_and_a_recovery_turns_torque_back_on(rig: Rig) -> None:
    bus = rig.make_bus(slow_every=2)
    assert bus.configure() and bus.activate()
    rig.servo(1).poke("Torque_Enable", 0)  # the servo drops its torque by itself
    assert wait_for(lambda: "torque loss" in bus.states()["shoulder_pan"].fault, bus)
    assert bus.request_recovery("shoulder_pan") == ""
    assert rig.servo(1).torque_enabled
    assert wait_for(lambda: bus.states()["shoulder_pan"].ok, bus)


def test_damaged_replies_are_survived(rig: Rig) -> None:
    bus = rig.make_bus(fault_after=10)
    assert bus.configure() and bus.activate()
    rig.emulator.corrupt_rate = 0.1
    rig.emulator.garbage_rate = 0.2
    goals = {"elbow_flex": -0.3}
    assert wait_for(lambda: abs(bus.states()["elbow_flex"].position + 0.3) < 0.01, bus, goals)
    counts = bus.counters()
    assert counts["checksum_errors"] > 0 and counts["garbage_bytes"] > 0


def test_deactivate_and_estop_turn_torque_off(rig: Rig) -> None:
    bus = rig.make_bus()
    assert bus.configure() and bus.activate()
    assert bus.deactivate() and bus.state is LifecycleState.INACTIVE
    assert not any(rig.servo(i).torque_enabled for i in NAMES)
    assert bus.activate() and all(rig.servo(i).torque_enabled for i in NAMES)
    bus.estop()
    assert not any(rig.servo(i).torque_enabled for i in NAMES)


def test_a_velocity_joint_is_refused_without_a_servo_watchdog() -> None:
    wheel = JointConfig("wheel", 1, mode=ControlMode.VELOCITY, limits=LIMITS)
    with pytest.raises(ConfigError, match=r"expected position \(an STS servo has no command"):
        FeetechBus("sts", [wheel], FeetechBusConfig(port="x"))
    with pytest.raises(ConfigError, match=r"Feetech id 300 out of range 0..252"):
        FeetechBus("sts", [JointConfig("j", 300, limits=LIMITS)], FeetechBusConfig(port="x"))


def test_an_unplugged_adapter_is_survived_and_the_bus_rebuilt(tmp_path: Path) -> None:
    """The USB adapter and the servos' power go away (the pty closes, the servos restart) and
    come back at the same path: the bus is rebuilt, holds where the arm is and drives again."""
    stable = tmp_path / "ttySTS"  # like a /dev/serial/by-id symlink
    servos = _servos()
    pty = PtyLink()
    stable.symlink_to(pty.path)
    emulator = FeetechBusEmulator(pty.device, servos).start()
    bus = FeetechBus(
        "sts", joints(), FeetechBusConfig(port=str(stable), fault_after=3),
        backoff=Backoff(initial=0.05, maximum=0.05),
    )  # fmt: skip
    second = None
    try:
        assert bus.configure() and bus.activate(), bus.last_error
        emulator.stop()
        pty.close()
        stable.unlink()
        for servo in servos:
            servo.power_cycle()  # torque off, RAM (the speed, the goal) at power-on values
        for _ in range(5):
            states = bus.read()  # never raises
            bus.write({"elbow_flex": 0.2})
        assert all(s.stale for s in states.values())
        assert bus.supervisor.dead
        second = PtyLink()
        stable.symlink_to(second.path)
        emulator = FeetechBusEmulator(second.device, servos).start()
        assert wait_for(lambda: all(s.ok for s in bus.states().values()), bus, limit=10.0)
        assert bus.counters()["rebuilds"] == 1
        assert bus.state is LifecycleState.ACTIVE
        assert all(s.torque_enabled for s in servos)
        # the joint's speed is back (Goal_Velocity is RAM), and the arm follows goals again
        speed = STS3215["Goal_Velocity"]
        assert servos[2].peek("Goal_Velocity") == speed.from_si(LIMITS.velocity_max)
        assert wait_for(
            lambda: abs(bus.states()["elbow_flex"].position - 0.2) < 0.01,
            bus, goals={"elbow_flex": 0.2}, limit=10.0,
        )  # fmt: skip
        assert not bus.states()["elbow_flex"].fault  # no torque-loss fault from the restart
    finally:
        bus.shutdown()
        emulator.stop()
        for link in (pty, second):
            if link is not None:
                link.close()
