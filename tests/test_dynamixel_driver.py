"""The Dynamixel driver against emulated XM430s, over every serial link: in-memory pair and pty.

The driver code is the production one; the servos are the twin's firmware-level emulators, so
every byte goes through the real codec on both sides.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from hubotd.drivers.base import JointConfig, JointLimits, LifecycleState, LimitPolicy
from hubotd.drivers.dynamixel import DynamixelBus, DynamixelBusConfig
from hubotd.drivers.errors import LifecycleError
from hubotd.drivers.supervisor import Backoff
from hubotd.protocol.control_table import XM430_W210, XM430_W350
from hubotd.protocol.dynamixel import HardwareError
from hubotd.sim_backend.dynamixel import DynamixelBusEmulator, EmulatedServo
from hubotd.sim_backend.physics import MonotonicClock
from hubotd.sim_backend.serial_links import PtyLink, memory_serial_pair

NAMES = {1: "r_shoulder_pitch", 2: "r_shoulder_roll", 3: "r_shoulder_yaw", 4: "r_elbow"}
LIMITS = JointLimits(position_min=-1.5, position_max=1.5, velocity_max=3.0)


def joints(ids: dict[int, str] = NAMES, **kw: object) -> list[JointConfig]:
    return [JointConfig(name, i, limits=LIMITS, **kw) for i, name in ids.items()]  # type: ignore[arg-type]


@dataclass
class Rig:
    emulator: DynamixelBusEmulator
    make_bus: Callable[..., DynamixelBus]

    def servo(self, dxl_id: int) -> EmulatedServo:
        return self.emulator.servo(dxl_id)


def _servos(tables: dict[int, object] | None = None) -> list[EmulatedServo]:
    clock = MonotonicClock()
    out = []
    for i in NAMES:
        table = (tables or {}).get(i, XM430_W350)
        out.append(EmulatedServo(i, table, clock=clock))  # type: ignore[arg-type]
    return out


@pytest.fixture(params=["memory", "pty"])
def link(request: pytest.FixtureRequest) -> Iterator[str]:
    yield request.param


def _rig(link: str, servos: list[EmulatedServo]) -> Iterator[Rig]:
    buses: list[DynamixelBus] = []
    if link == "memory":
        master, device = memory_serial_pair("dxl")
        emulator = DynamixelBusEmulator(device, servos).start()

        def make(js: list[JointConfig] | None = None, **kw: object) -> DynamixelBus:
            bus = DynamixelBus(
                "dxl",
                js or joints(),
                DynamixelBusConfig(port="memory", **kw),
                port=master,  # type: ignore[arg-type]
            )
            buses.append(bus)
            return bus

        try:
            yield Rig(emulator, make)
        finally:
            for b in buses:
                b.shutdown()
            emulator.stop()
            master.close()
            device.close()
    else:
        pty = PtyLink()
        emulator = DynamixelBusEmulator(pty.device, servos).start()

        def make(js: list[JointConfig] | None = None, **kw: object) -> DynamixelBus:
            bus = DynamixelBus("dxl", js or joints(), DynamixelBusConfig(port=pty.path, **kw))  # type: ignore[arg-type]
            buses.append(bus)
            return bus

        try:
            yield Rig(emulator, make)
        finally:
            for b in buses:
                b.shutdown()
            emulator.stop()
            pty.close()


@pytest.fixture
def rig(link: str) -> Iterator[Rig]:
    yield from _rig(link, _servos())


def wait_for(
    pred: Callable[[], bool],
    bus: DynamixelBus | None = None,
    limit: float = 2.0,
    goals: dict[str, float] | None = None,
) -> bool:
    """Run cycles as the control loop would (~200 Hz: read, then stream ``goals``) until
    ``pred`` holds. Goals are streamed, not sent once: a servo whose bus watchdog tripped
    (a starved test process) is re-armed holding its present position."""
    deadline = time.monotonic() + limit
    while time.monotonic() < deadline:
        if bus is not None:
            bus.read()
            if goals:
                bus.write(goals)
        if pred():
            return True
        time.sleep(0.005)
    return False


# --------------------------------------------------------------------------- lifecycle


def test_configure_activate_read(rig: Rig) -> None:
    bus = rig.make_bus()
    assert bus.configure(), bus.last_error
    assert bus.state is LifecycleState.INACTIVE
    assert bus.uses_fast_read
    states = bus.read()
    assert set(states) == set(NAMES.values())
    for s in states.values():
        assert s.ok and abs(s.position) < 0.01 and math.isfinite(s.velocity)
    assert bus.activate(), bus.last_error
    assert all(rig.servo(i).torque_enabled for i in NAMES)
    assert all(rig.servo(i).peek("Bus_Watchdog") == 5 for i in NAMES)  # 100 ms / 20 ms
    assert rig.servo(1).peek("Return_Delay_Time") == 0


def test_write_moves_the_joint_and_reports_what_was_sent(rig: Rig) -> None:
    bus = rig.make_bus()
    assert bus.configure() and bus.activate(), bus.last_error
    result = bus.write({"r_elbow": 0.5, "r_shoulder_pitch": 2.0})
    assert result.sent == {"r_elbow": 0.5, "r_shoulder_pitch": 1.5}
    assert result.clamped == {"r_shoulder_pitch": (2.0, 1.5)}
    goals = {"r_elbow": 0.5, "r_shoulder_pitch": 1.5}
    assert wait_for(lambda: abs(bus.states()["r_elbow"].position - 0.5) < 0.01, bus, goals=goals)
    assert wait_for(
        lambda: abs(bus.states()["r_shoulder_pitch"].position - 1.5) < 0.01, bus, goals=goals
    )
    # the servo's own limits were armed too
    assert rig.servo(1).peek("Max_Position_Limit") == XM430_W350["Max_Position_Limit"].from_si(1.5)


def test_refuse_policy_and_bad_values(rig: Rig) -> None:
    bus = rig.make_bus(joints(limit_policy=LimitPolicy.REFUSE))
    assert bus.configure() and bus.activate(), bus.last_error
    result = bus.write({"r_elbow": 3.0, "r_shoulder_yaw": float("nan"), "r_shoulder_roll": 0.2})
    assert result.sent == {"r_shoulder_roll": 0.2}
    assert "outside" in result.refused["r_elbow"]
    assert "finite" in result.refused["r_shoulder_yaw"]


def test_offset_and_direction(rig: Rig) -> None:
    js = [JointConfig("r_elbow", 4, offset=0.3, direction=-1, limits=LIMITS)]
    bus = rig.make_bus(js)
    assert bus.configure() and bus.activate(), bus.last_error
    assert bus.states()["r_elbow"].position == pytest.approx(0.3, abs=0.01)  # -(0 - 0.3)
    bus.write({"r_elbow": 0.0})
    bus.read()  # a sync write has no reply; a read behind it shows it was processed
    motor = XM430_W350["Goal_Position"].to_si(rig.servo(4).peek("Goal_Position"))
    assert motor == pytest.approx(0.3, abs=0.002)


def test_activation_starts_at_the_measured_position(rig: Rig) -> None:
    rig.servo(2).actuator.set_position(0.7)
    rig.servo(2).poke("Goal_Position", 0)  # a stale goal far away must not be applied
    bus = rig.make_bus()
    assert bus.configure() and bus.activate(), bus.last_error
    goal = XM430_W350["Goal_Position"].to_si(rig.servo(2).peek("Goal_Position"))
    assert goal == pytest.approx(0.7, abs=0.002)
    time.sleep(0.1)
    assert bus.read()["r_shoulder_roll"].position == pytest.approx(0.7, abs=0.01)


def test_operating_mode_is_rewritten_at_configure(rig: Rig) -> None:
    rig.servo(3).poke("Operating_Mode", 1)
    bus = rig.make_bus()
    assert bus.configure(), bus.last_error
    assert rig.servo(3).peek("Operating_Mode") == 3


def test_writes_need_the_active_state(rig: Rig) -> None:
    bus = rig.make_bus()
    with pytest.raises(LifecycleError, match="unconfigured"):
        bus.read()
    assert bus.configure()
    with pytest.raises(LifecycleError, match="expected active"):
        bus.write({"r_elbow": 0.1})
    assert not bus.cleanup() or bus.state is LifecycleState.UNCONFIGURED
    assert not bus.activate() and "not allowed" in bus.last_error


def test_estop_turns_torque_off_and_stops_goals(rig: Rig) -> None:
    bus = rig.make_bus()
    assert bus.configure() and bus.activate()
    bus.estop()
    assert bus.state is LifecycleState.INACTIVE
    assert not any(rig.servo(i).torque_enabled for i in NAMES)
    with pytest.raises(LifecycleError):
        bus.write({"r_elbow": 0.1})


def test_shutdown_is_idempotent_and_turns_torque_off(rig: Rig) -> None:
    bus = rig.make_bus()
    assert bus.configure() and bus.activate()
    assert bus.shutdown() and bus.shutdown()
    assert bus.state is LifecycleState.FINALIZED
    assert not any(rig.servo(i).torque_enabled for i in NAMES)


def test_fast_read_is_not_used_on_old_firmware(rig: Rig) -> None:
    rig.servo(2).poke("Firmware_Version", 44)
    bus = rig.make_bus()
    assert bus.configure(), bus.last_error
    assert not bus.uses_fast_read
    assert all(s.ok for s in bus.read().values())


# --------------------------------------------------------------------------- start-up scan


def test_scan_reports_every_missing_id_at_once(rig: Rig) -> None:
    js = joints({**NAMES, 7: "l_shoulder_pitch", 8: "l_shoulder_roll"})
    bus = rig.make_bus(js, setup_retries=0)
    assert not bus.configure()
    assert bus.state is LifecycleState.ERROR
    assert "id 7 (l_shoulder_pitch) missing" in bus.last_error
    assert "id 8 (l_shoulder_roll) missing" in bus.last_error


def test_scan_reports_wrong_models(link: str) -> None:
    for rig in _rig(link, _servos({2: XM430_W210, 3: XM430_W210})):
        bus = rig.make_bus()
        assert not bus.configure()
        assert "id 2 (r_shoulder_roll) is a XM430-W210, expected XM430-W350" in bus.last_error
        assert "id 3 (r_shoulder_yaw)" in bus.last_error


def test_recover_from_error_state(rig: Rig) -> None:
    rig.servo(4).silent = True
    bus = rig.make_bus(setup_retries=0)
    assert not bus.configure()
    assert bus.recover() and bus.state is LifecycleState.UNCONFIGURED
    rig.servo(4).silent = False
    assert bus.configure() and bus.activate(), bus.last_error


# --------------------------------------------------------------------------- faults


def test_silent_servo_goes_stale_then_faulted_and_others_keep_working(rig: Rig) -> None:
    bus = rig.make_bus(fault_after=3, probe_every=4)
    assert bus.configure() and bus.activate()
    held = bus.read()["r_shoulder_yaw"].position
    rig.servo(3).silent = True
    s = bus.read()
    assert s["r_shoulder_yaw"].stale and not s["r_shoulder_yaw"].fault
    assert s["r_shoulder_yaw"].position == held  # last good value held
    assert not s["r_elbow"].stale
    for _ in range(3):
        s = bus.read()
    assert "no response for 3 consecutive reads" in s["r_shoulder_yaw"].fault
    assert "faulted" in bus.write({"r_shoulder_yaw": 0.3, "r_elbow": 0.4}).refused["r_shoulder_yaw"]
    # the healthy joints still move
    assert wait_for(
        lambda: abs(bus.states()["r_elbow"].position - 0.4) < 0.01, bus, goals={"r_elbow": 0.4}
    )
    # a silent servo is only probed every probe_every cycles, so the others keep their rate
    timeouts = bus.counters()["timeouts"]
    for _ in range(8):
        bus.read()
    # 2 probes (and maybe a slow read), each up to 3 timeouts (fast read, fallback, retry),
    # instead of 3 timeouts in every one of the 8 cycles
    assert bus.counters()["timeouts"] - timeouts <= 9
    rig.servo(3).silent = False
    assert wait_for(lambda: bus.states()["r_shoulder_yaw"].ok, bus, 1.0)
    assert bus.counters()["fast_read_fallbacks"] > 0


def test_corrupted_and_dropped_replies_are_survived(rig: Rig) -> None:
    bus = rig.make_bus(fault_after=5)
    assert bus.configure() and bus.activate()
    rig.emulator.corrupt_rate = 0.15
    rig.emulator.drop_rate = 0.15
    rig.emulator.garbage_rate = 0.2
    stale = 0
    for k in range(60):
        states = bus.read()
        stale += sum(s.stale for s in states.values())
        assert not any(s.fault for s in states.values()), states
        bus.write({"r_elbow": 0.01 * (k % 10)})
    rig.emulator.corrupt_rate = rig.emulator.drop_rate = rig.emulator.garbage_rate = 0.0
    c = bus.counters()
    assert c["crc_errors"] > 0 and c["retries"] > 0
    assert stale < 60 * 4 * 0.2  # retries recover most cycles
    assert all(s.ok for s in bus.read().values())


@pytest.mark.parametrize(
    ("bits", "words"),
    [(HardwareError.OVERLOAD, "OVERLOAD"), (HardwareError.OVERHEATING, "OVERHEATING")],
)
def test_hardware_error_is_reported_and_cleared_by_reboot(
    rig: Rig, bits: HardwareError, words: str
) -> None:
    bus = rig.make_bus()
    assert bus.configure() and bus.activate()
    rig.servo(2).inject_hardware_error(bits)
    assert wait_for(lambda: bool(bus.states()["r_shoulder_roll"].fault), bus, 1.0)
    s = bus.read()
    assert s["r_shoulder_roll"].fault == f"hardware error: {words}"
    assert not rig.servo(2).torque_enabled  # the servo's own shutdown
    assert s["r_elbow"].ok
    assert "faulted" in bus.write({"r_shoulder_roll": 0.2}).refused["r_shoulder_roll"]
    assert bus.deactivate(), bus.last_error
    assert bus.clear_faults() == {"r_shoulder_roll": ""}
    assert rig.servo(2).hardware_error == 0
    assert bus.counters()["reboots"] == 1
    assert bus.activate(), bus.last_error
    assert bus.read()["r_shoulder_roll"].ok
    assert rig.servo(2).torque_enabled
    assert rig.servo(2).peek("Bus_Watchdog") == 5  # RAM settings restored after the reboot


def test_overheating_from_temperature_is_reported(rig: Rig) -> None:
    bus = rig.make_bus(slow_every=2)
    assert bus.configure() and bus.activate()
    rig.servo(1).poke("Temperature_Limit", 20)  # below ambient: the servo overheats at once
    assert wait_for(lambda: "OVERHEATING" in bus.states()["r_shoulder_pitch"].fault, bus, 1.0)
    assert math.isfinite(bus.states()["r_elbow"].temperature)


def test_bus_watchdog_stops_servos_of_a_hung_daemon_and_is_rearmed(rig: Rig) -> None:
    bus = rig.make_bus(bus_watchdog=0.06, slow_every=2)
    assert bus.configure() and bus.activate()
    bus.write({"r_elbow": 0.2})
    time.sleep(0.2)  # the daemon "hangs": nothing on the bus for longer than the watchdog
    assert wait_for(lambda: all(rig.servo(i).watchdog_tripped for i in NAMES), None, 1.0)
    # back to work: the driver notices the trip and re-arms with the goal at the present position
    assert wait_for(lambda: not any(rig.servo(i).watchdog_tripped for i in NAMES), bus, 1.0)
    assert bus.counters()["watchdog_trips"] == len(NAMES)
    assert wait_for(
        lambda: abs(bus.states()["r_elbow"].position + 0.3) < 0.01, bus, goals={"r_elbow": -0.3}
    )


def test_port_that_cannot_be_opened_is_named() -> None:
    bus = DynamixelBus("dxl", joints(), DynamixelBusConfig(port="/dev/does-not-exist"))
    assert not bus.configure()
    assert "cannot open serial port '/dev/does-not-exist'" in bus.last_error


def test_unplugged_adapter_is_survived_and_the_bus_rebuilt(tmp_path: Path) -> None:
    """The USB adapter disappears (the pty goes away) and comes back at the same path."""
    stable = tmp_path / "ttyDXL"  # like a /dev/serial/by-id symlink
    servos = _servos()
    pty = PtyLink()
    stable.symlink_to(pty.path)
    emulator = DynamixelBusEmulator(pty.device, servos).start()
    bus = DynamixelBus(
        "dxl",
        joints(),
        DynamixelBusConfig(port=str(stable), fault_after=3),
        backoff=Backoff(initial=0.05, maximum=0.05),
    )
    second = None
    try:
        assert bus.configure() and bus.activate(), bus.last_error
        emulator.stop()
        pty.close()
        stable.unlink()
        for _ in range(5):
            states = bus.read()  # never raises
            bus.write({"r_elbow": 0.2})
        assert all(s.stale for s in states.values())
        assert all("no response" in s.fault for s in states.values())
        assert bus.supervisor.dead
        # plugged back in: same servos, a new pty behind the same path
        second = PtyLink()
        stable.symlink_to(second.path)
        emulator = DynamixelBusEmulator(second.device, servos).start()
        assert wait_for(lambda: all(s.ok for s in bus.states().values()), bus, 3.0)
        assert bus.counters()["rebuilds"] == 1
        assert bus.state is LifecycleState.ACTIVE
        assert all(servos[i].torque_enabled for i in range(4))
        assert wait_for(
            lambda: abs(bus.states()["r_elbow"].position - 0.2) < 0.01, bus, goals={"r_elbow": 0.2}
        )
    finally:
        bus.shutdown()
        emulator.stop()
        pty.close()
        if second is not None:
            second.close()


def test_one_housekeeping_read_carries_torque_watchdog_voltage_and_temperature(rig: Rig) -> None:
    """Indirect Address 1-5 point the housekeeping read at the four registers, so it is one
    read every ``slow_every`` cycles; a reset loses the mapping, and the torque loss still shows."""
    bus = rig.make_bus(slow_every=4)
    assert bus.configure() and bus.activate(), bus.last_error
    t = XM430_W350
    volts = t["Present_Input_Voltage"].address
    targets = [t["Torque_Enable"].address, t["Bus_Watchdog"].address, volts, volts + 1]
    targets.append(t["Present_Temperature"].address)
    for i in NAMES:
        assert [rig.servo(i).peek(f"Indirect_Address_{k}") for k in range(1, 6)] == targets
    rig.servo(1).input_voltage = 11.1
    before = bus.counters()["transactions"]
    for _ in range(40):
        bus.read()
    # 40 cyclic reads and one housekeeping read every 4th cycle: no other round trip.
    assert bus.counters()["transactions"] - before == 50
    assert bus.states()["r_shoulder_pitch"].details["voltage"] == pytest.approx(11.1)
    assert bus.states()["r_elbow"].details["voltage"] == pytest.approx(12.0)
    assert all(s.details["torque_enabled"] for s in bus.states().values())
    assert all(math.isfinite(s.temperature) for s in bus.states().values())
    rig.servo(4).brown_out()  # RAM back to its initial values: torque off, the mapping gone
    assert wait_for(lambda: "torque loss" in bus.states()["r_elbow"].fault, bus, 1.0)
    elbow = bus.states()["r_elbow"]
    assert elbow.details["torque_enabled"] is False
    assert elbow.details["voltage"] == pytest.approx(12.0)  # not the 0 V of the lost mapping
    assert not any(s.fault for n, s in bus.states().items() if n != "r_elbow")
