"""The emulated XM430 bus, driven only through protocol encode/parse, over memory and pty links.

Each test builds the bus on both link kinds (``link`` fixture) and talks to it as a master
would: encode a request, write it, read and parse the status packets. Physics and watchdog time
run on a ManualClock, so nothing here waits for simulated time to pass.
"""

from __future__ import annotations

import struct
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import pytest
import serial

from hubotd.protocol import dynamixel as dx
from hubotd.protocol.control_table import XM430_W350
from hubotd.sim_backend.dynamixel import DynamixelBusEmulator, EmulatedServo
from hubotd.sim_backend.physics import FirstOrderActuator, ManualClock
from hubotd.sim_backend.serial_links import BytePort, PtyLink, memory_serial_pair

E = dx.ErrorNumber
T = XM430_W350
GOAL = T["Goal_Position"].address
PRESENT = T["Present_Position"].address


def i32(value: int) -> bytes:
    return struct.pack("<i", value)


def as_i32(data: bytes) -> int:
    value: int = struct.unpack("<i", data)[0]
    return value


@dataclass
class Host:
    """The master side: writes requests, parses what comes back."""

    port: serial.Serial | BytePort
    parser: dx.PacketParser

    def send(self, request: dx.Request | bytes) -> None:
        self.port.write(request if isinstance(request, bytes) else request.encode())

    def recv(self, count: int, timeout: float = 1.0) -> list[dx.StatusPacket]:
        """Up to ``count`` status packets, waiting at most ``timeout`` for them."""
        got: list[dx.StatusPacket] = []
        deadline = time.monotonic() + timeout
        while len(got) < count and time.monotonic() < deadline:
            data = self.port.read(max(1, self.port.in_waiting))
            for packet in self.parser.feed(data):
                assert isinstance(packet, dx.StatusPacket)
                got.append(packet)
        return got

    def txn(self, request: dx.Request | bytes, count: int = 1) -> list[dx.StatusPacket]:
        self.send(request)
        replies = self.recv(count)
        assert len(replies) == count, f"expected {count} replies, got {replies}"
        return replies

    def one(self, request: dx.Request | bytes) -> dx.StatusPacket:
        return self.txn(request)[0]

    def read_int(self, dxl_id: int, name: str) -> int:
        reg = T[name]
        reply = self.one(dx.Read(dxl_id, reg.address, reg.size))
        assert reply.status.ok, reply.status.describe()
        return reg.decode(reply.params)

    def write_ok(self, dxl_id: int, name: str, value: int) -> None:
        reg = T[name]
        reply = self.one(dx.Write(dxl_id, reg.address, reg.encode(value)))
        assert reply.status.ok, f"write {name}={value}: {reply.status.describe()}"

    def silent_for(self, request: dx.Request | bytes, sentinel: int = 1) -> None:
        """Assert ``request`` gets no reply: the bus is sequential, so a ping sent right after
        it must be answered first (no fixed wait needed)."""
        self.send(request)
        reply = self.one(dx.Ping(sentinel))
        assert reply.id == sentinel and len(reply.params) == 3, reply


@dataclass
class Rig:
    host: Host
    bus: DynamixelBusEmulator
    clock: ManualClock

    def servo(self, dxl_id: int) -> EmulatedServo:
        return self.bus.servo(dxl_id)


LinkFactory = Callable[[], tuple[serial.Serial | BytePort, BytePort, Callable[[], None]]]


def _memory_link() -> tuple[serial.Serial | BytePort, BytePort, Callable[[], None]]:
    host, device = memory_serial_pair(timeout=0.05)

    def close() -> None:
        host.close()
        device.close()

    return host, device, close


def _pty_link() -> tuple[serial.Serial | BytePort, BytePort, Callable[[], None]]:
    link = PtyLink()
    host = serial.Serial(link.path, baudrate=1_000_000, timeout=0.05)

    def close() -> None:
        host.close()
        link.close()

    return host, link.device, close


@pytest.fixture(params=["memory", "pty"])
def link(request: pytest.FixtureRequest) -> LinkFactory:
    factory: LinkFactory = _memory_link if request.param == "memory" else _pty_link
    return factory


@pytest.fixture
def make_rig(link: LinkFactory) -> Iterator[Callable[..., Rig]]:
    cleanups: list[Callable[[], None]] = []

    def make(ids: tuple[int, ...] = (1, 2, 3), **bus_options: float) -> Rig:
        clock = ManualClock()
        servos = [EmulatedServo(i, T, FirstOrderActuator(clock), clock) for i in ids]
        host_port, device, close = link()
        bus = DynamixelBusEmulator(device, servos, **bus_options)  # type: ignore[arg-type]
        bus.start()

        def cleanup() -> None:
            assert bus.stop(1.0)
            close()

        cleanups.append(cleanup)
        return Rig(Host(host_port, dx.PacketParser()), bus, clock)

    yield make
    for cleanup in cleanups:
        cleanup()


@pytest.fixture
def rig(make_rig: Callable[..., Rig]) -> Rig:
    # Listed out of order on purpose: broadcast ping must still answer in id order.
    return make_rig((3, 1, 2))


# --------------------------------------------------------------------------- basics


def test_ping_and_broadcast_ping_in_id_order(rig: Rig) -> None:
    reply = rig.host.one(dx.Ping(2))
    assert reply.id == 2 and reply.status.ok
    model, firmware = struct.unpack("<HB", reply.params)
    assert model == 1020 and firmware == T["Firmware_Version"].initial

    replies = rig.host.txn(dx.Ping(dx.BROADCAST_ID), count=3)
    assert [r.id for r in replies] == [1, 2, 3]
    assert all(struct.unpack("<HB", r.params)[0] == 1020 for r in replies)


def test_goal_position_write_read_round_trip(rig: Rig) -> None:
    assert rig.host.one(dx.Write(1, GOAL, i32(3000))).status.ok
    assert rig.host.read_int(1, "Goal_Position") == 3000
    assert rig.host.read_int(2, "Goal_Position") == T["Goal_Position"].initial  # untouched


def test_stuffed_value_round_trips(rig: Rig) -> None:
    # -131073 is FF FF FD FF on the wire: both the write and the read reply need stuffing.
    value = -131073
    assert T["Homing_Offset"].encode(value)[:3] == b"\xff\xff\xfd"
    rig.host.write_ok(1, "Homing_Offset", value)
    assert rig.host.read_int(1, "Homing_Offset") == value


def test_eeprom_refused_while_torque_on(rig: Rig) -> None:
    rig.host.write_ok(1, "Torque_Enable", 1)
    reply = rig.host.one(dx.Write(1, T["Return_Delay_Time"].address, b"\x00"))
    assert reply.status.number == E.ACCESS
    assert rig.host.read_int(1, "Return_Delay_Time") == 250
    rig.host.write_ok(1, "Torque_Enable", 0)
    rig.host.write_ok(1, "Return_Delay_Time", 0)
    assert rig.servo(1).return_delay == 0.0


def test_partial_read_only_and_undefined_writes(rig: Rig) -> None:
    assert rig.host.one(dx.Write(1, GOAL, b"\x00\x08")).status.number == E.DATA_LENGTH
    assert rig.host.one(dx.Write(1, GOAL + 1, b"\0\0\0")).status.number == E.DATA_LENGTH
    assert rig.host.one(dx.Write(1, PRESENT, i32(0))).status.number == E.ACCESS  # read-only
    assert rig.host.one(dx.Write(1, 14, b"\x00")).status.number == E.ACCESS  # undefined
    assert rig.host.one(dx.Write(1, 1000, b"\x00")).status.number == E.ACCESS  # beyond table
    assert rig.host.read_int(1, "Goal_Position") == 2048


def test_out_of_limit_values_are_refused_unchanged(rig: Rig) -> None:
    assert rig.host.one(dx.Write(1, GOAL, i32(4096))).status.number == E.DATA_LIMIT
    assert rig.host.one(dx.Write(1, GOAL, i32(-1))).status.number == E.DATA_LIMIT
    vel = T["Goal_Velocity"]
    assert rig.host.one(dx.Write(1, vel.address, vel.encode(351))).status.number == E.DATA_LIMIT
    assert rig.host.one(dx.Write(1, vel.address, vel.encode(-350))).status.ok
    cur = T["Goal_Current"]
    assert rig.host.one(dx.Write(1, cur.address, cur.encode(1194))).status.number == E.DATA_LIMIT
    wd = T["Bus_Watchdog"]
    assert rig.host.one(dx.Write(1, wd.address, wd.encode(-1))).status.number == E.DATA_LIMIT
    assert rig.host.read_int(1, "Goal_Position") == 2048
    # Extended position mode drops the single-turn limits.
    rig.host.write_ok(1, "Operating_Mode", 4)
    assert rig.host.one(dx.Write(1, GOAL, i32(10_000))).status.ok


def test_undefined_instruction_and_malformed_parameters(rig: Rig) -> None:
    unknown = dx.InstructionPacket(1, 0x20).encode()  # backup: not on the XM430
    assert rig.host.one(unknown).status.number == E.INSTRUCTION
    short_read = dx.InstructionPacket(1, dx.Instruction.READ, b"\x84\x00\x04").encode()
    assert rig.host.one(short_read).status.number == E.DATA_LENGTH
    assert rig.bus.stats.invalid_requests == 2


def test_status_return_level_1(rig: Rig) -> None:
    rig.host.write_ok(1, "Status_Return_Level", 1)  # the level in force when it arrived: 2
    rig.host.silent_for(dx.Write(1, GOAL, i32(1000)), sentinel=2)
    assert rig.host.read_int(1, "Goal_Position") == 1000  # the write did happen; reads answer
    assert rig.host.one(dx.Ping(1)).status.ok


def test_broadcast_write_and_read_are_not_answered(rig: Rig) -> None:
    rig.host.silent_for(dx.Write(dx.BROADCAST_ID, GOAL, i32(1234)))
    # dx.Read refuses a broadcast id, so build the packet by hand.
    read = dx.InstructionPacket(dx.BROADCAST_ID, dx.Instruction.READ, struct.pack("<HH", GOAL, 4))
    rig.host.silent_for(read.encode())
    assert [rig.host.read_int(i, "Goal_Position") for i in (1, 2, 3)] == [1234] * 3


def test_reg_write_then_action(rig: Rig) -> None:
    assert rig.host.one(dx.RegWrite(1, GOAL, i32(1500))).status.ok
    assert rig.host.read_int(1, "Registered_Instruction") == 1
    assert rig.host.read_int(1, "Goal_Position") == 2048  # held until Action
    assert rig.host.one(dx.Action(1)).status.ok
    assert rig.host.read_int(1, "Goal_Position") == 1500
    assert rig.host.read_int(1, "Registered_Instruction") == 0
    assert rig.host.one(dx.Action(1)).status.number == E.INSTRUCTION  # nothing registered


# --------------------------------------------------------------------------- group instructions


def test_sync_write_then_sync_read_in_listed_order(rig: Rig) -> None:
    goals = {1: 1000, 2: 2000, 3: 3000}
    rig.host.silent_for(dx.SyncWrite.of(GOAL, 4, {i: i32(v) for i, v in goals.items()}))
    replies = rig.host.txn(dx.SyncRead(GOAL, 4, (3, 1, 2)), count=3)
    assert [r.id for r in replies] == [3, 1, 2]
    assert {r.id: as_i32(r.params) for r in replies} == goals


def test_fast_sync_read_is_one_packet_with_running_crcs(rig: Rig) -> None:
    rig.host.silent_for(dx.SyncWrite.of(GOAL, 4, {1: i32(111), 2: i32(222), 3: i32(333)}))
    (reply,) = rig.host.txn(dx.SyncRead(GOAL, 4, (2, 3, 1), fast=True))
    assert reply.id == dx.BROADCAST_ID
    entries = dx.decode_fast_status(reply, [4, 4, 4])  # checks every slot's running CRC
    assert [(e.id, as_i32(e.data)) for e in entries] == [(2, 222), (3, 333), (1, 111)]
    # Nothing else came: one packet only.
    rig.host.silent_for(b"")


def test_fast_bulk_read_mixed_slots(rig: Rig) -> None:
    rig.host.write_ok(2, "LED", 1)
    entries = ((1, PRESENT, 4), (2, T["LED"].address, 1))
    (reply,) = rig.host.txn(dx.BulkRead(entries, fast=True))
    slots = dx.decode_fast_status(reply, [4, 1])
    assert [(s.id, s.data) for s in slots] == [(1, i32(2048)), (2, b"\x01")]


def test_bulk_write_then_bulk_read(rig: Rig) -> None:
    led = T["LED"].address
    rig.host.silent_for(dx.BulkWrite(((1, GOAL, i32(1777)), (3, led, b"\x01"))))
    replies = rig.host.txn(dx.BulkRead(((3, led, 1), (1, GOAL, 4), (2, led, 1))), count=3)
    assert [(r.id, r.params) for r in replies] == [(3, b"\x01"), (1, i32(1777)), (2, b"\x00")]


# --------------------------------------------------------------------------- faults and resets


def test_reboot_clears_injected_hardware_error_and_alert(rig: Rig) -> None:
    rig.host.write_ok(1, "Torque_Enable", 1)
    rig.servo(1).inject_hardware_error(dx.HardwareError.OVERLOAD)
    ping = rig.host.one(dx.Ping(1))
    assert ping.status.alert and ping.status.ok
    status = rig.host.one(dx.Read(1, T["Hardware_Error_Status"].address, 1))
    assert status.params == bytes((dx.HardwareError.OVERLOAD,))
    assert rig.host.one(dx.Read(1, T["Torque_Enable"].address, 1)).params == b"\x00"  # shutdown
    refused = rig.host.one(dx.Write(1, T["Torque_Enable"].address, b"\x01"))
    assert refused.status.number == E.RESULT_FAIL and refused.status.alert
    assert not rig.host.one(dx.Ping(2)).status.alert  # the others are fine

    reboot = rig.host.one(dx.Reboot(1))
    assert reboot.status.ok and reboot.status.alert  # sent before the restart
    after = rig.host.one(dx.Ping(1))
    assert not after.status.alert
    assert rig.host.read_int(1, "Hardware_Error_Status") == 0
    rig.host.write_ok(1, "Torque_Enable", 1)


def test_reboot_resets_ram_keeps_eeprom(rig: Rig) -> None:
    rig.host.write_ok(1, "Return_Delay_Time", 10)  # EEPROM
    rig.host.write_ok(1, "LED", 1)  # RAM
    rig.host.write_ok(1, "Torque_Enable", 1)
    assert rig.host.one(dx.Reboot(1)).status.ok
    assert rig.host.read_int(1, "LED") == 0
    assert rig.host.read_int(1, "Torque_Enable") == 0
    assert rig.host.read_int(1, "Return_Delay_Time") == 10


def test_overheating_raised_by_temperature(rig: Rig) -> None:
    # Ambient is 25 °C; a 20 °C limit is exceeded at once and Overheating is in Shutdown.
    rig.host.write_ok(1, "Temperature_Limit", 20)
    ping = rig.host.one(dx.Ping(1))
    assert ping.status.alert
    assert rig.host.read_int(1, "Hardware_Error_Status") & dx.HardwareError.OVERHEATING
    assert rig.host.one(dx.Write(1, T["Torque_Enable"].address, b"\x01")).status.number == (
        E.RESULT_FAIL
    )


def test_factory_reset_modes(rig: Rig) -> None:
    rig.host.write_ok(2, "Return_Delay_Time", 7)
    rig.host.silent_for(dx.FactoryReset(dx.BROADCAST_ID, dx.FactoryResetMode.ALL))
    assert rig.host.read_int(2, "Return_Delay_Time") == 7  # broadcast full reset ignored
    reply = rig.host.one(dx.FactoryReset(2, dx.FactoryResetMode.EXCEPT_ID))
    assert reply.id == 2 and reply.status.ok
    assert rig.host.read_int(2, "Return_Delay_Time") == 250
    assert rig.host.one(dx.FactoryReset(2, 0x07)).status.number == E.DATA_RANGE


def test_clear_multi_turn_refused_while_moving(rig: Rig) -> None:
    rig.host.write_ok(1, "Operating_Mode", 4)
    rig.host.write_ok(1, "Torque_Enable", 1)
    rig.host.write_ok(1, "Goal_Position", 2048 + 4096 + 100)
    rig.clock.advance(0.5)  # mid-move
    assert rig.host.one(dx.Clear(1)).status.number == E.RESULT_FAIL
    rig.clock.advance(5.0)
    assert abs(rig.host.read_int(1, "Present_Position") - (2048 + 4096 + 100)) <= 2
    assert rig.host.one(dx.Clear(1)).status.ok
    assert 0 <= rig.host.read_int(1, "Present_Position") < 4096
    bad_key = dx.Clear(1, key=b"\x00\x00\x00\x00")
    assert rig.host.one(bad_key).status.number == E.DATA_RANGE


def test_operating_mode_change_resets_profile_and_goal_limits(rig: Rig) -> None:
    rig.host.write_ok(1, "Profile_Velocity", 100)
    rig.host.write_ok(1, "Operating_Mode", 1)
    assert rig.host.read_int(1, "Profile_Velocity") == 0
    assert rig.host.read_int(1, "Goal_PWM") == rig.host.read_int(1, "PWM_Limit")
    assert rig.host.read_int(1, "Goal_Current") == rig.host.read_int(1, "Current_Limit")
    assert rig.host.one(dx.Write(1, T["Operating_Mode"].address, b"\x02")).status.number == (
        E.DATA_LIMIT
    )


def test_bus_watchdog_trips_on_the_servo_clock(rig: Rig) -> None:
    host, clock = rig.host, rig.clock
    host.write_ok(1, "Torque_Enable", 1)
    host.write_ok(1, "Bus_Watchdog", 5)  # 100 ms
    host.write_ok(1, "Goal_Position", 3000)
    clock.advance(0.09)
    assert host.read_int(1, "Bus_Watchdog") == 5  # in time; the read re-arms the interval
    clock.advance(0.09)
    assert host.read_int(2, "Bus_Watchdog") == 0  # traffic to another id does not feed it
    assert not rig.servo(1).watchdog_tripped
    clock.advance(0.02)  # 110 ms since servo 1 last heard from the master
    # No packet now: the bus thread's own poll must notice, on the servos' clock.
    deadline = time.monotonic() + 1.0
    while not rig.servo(1).watchdog_tripped and time.monotonic() < deadline:
        time.sleep(0.001)
    assert rig.servo(1).watchdog_tripped
    assert host.read_int(1, "Bus_Watchdog") == -1
    assert host.one(dx.Read(1, T["Bus_Watchdog"].address, 1)).params == b"\xff"
    stopped_at = host.read_int(1, "Present_Position")
    assert 2048 < stopped_at < 3000  # it was moving, then stopped
    clock.advance(1.0)
    assert abs(host.read_int(1, "Present_Position") - stopped_at) <= 30  # stops, holds
    held = host.read_int(1, "Present_Position")
    clock.advance(1.0)
    assert host.read_int(1, "Present_Position") == held
    refused = host.one(dx.Write(1, GOAL, i32(2500)))
    assert refused.status.number == EmulatedServo.WATCHDOG_GOAL_ERROR
    host.write_ok(1, "Bus_Watchdog", 0)
    host.write_ok(1, "Goal_Position", 2500)
    clock.advance(3.0)
    assert abs(host.read_int(1, "Present_Position") - 2500) <= 2


def test_goal_position_moves_present_position_over_manual_time(rig: Rig) -> None:
    host, clock = rig.host, rig.clock
    host.write_ok(1, "Torque_Enable", 1)
    host.write_ok(1, "Goal_Position", 3048)
    assert host.read_int(1, "Present_Position") == 2048  # no time has passed
    trace = []
    for _ in range(15):
        clock.advance(0.1)
        trace.append(host.read_int(1, "Present_Position"))
    assert trace[:4] == sorted(trace[:4]) and 2048 < trace[0] < 3048  # on its way
    assert all(abs(p - 3048) <= 2 for p in trace[-5:])  # arrived and stays
    assert host.read_int(1, "Moving") == 0
    assert host.read_int(2, "Present_Position") == 2048  # torque off: stayed


def test_homing_offset_and_reverse_mode(rig: Rig) -> None:
    host = rig.host
    host.write_ok(1, "Homing_Offset", 100)
    assert host.read_int(1, "Present_Position") == 2148  # Present = Actual + Homing Offset
    host.write_ok(1, "Drive_Mode", 1)
    host.write_ok(1, "Torque_Enable", 1)
    host.write_ok(1, "Goal_Position", 2148 + 500)
    rig.clock.advance(2.0)
    assert abs(host.read_int(1, "Present_Position") - 2648) <= 2
    assert rig.servo(1).actuator.state().position < 0  # reverse: the shaft turned the other way


def test_silent_servo_gives_no_reply(rig: Rig) -> None:
    rig.servo(2).silent = True
    rig.host.silent_for(dx.Ping(2), sentinel=1)
    rig.host.silent_for(dx.Read(2, GOAL, 4), sentinel=3)
    replies = rig.host.txn(dx.Ping(dx.BROADCAST_ID), count=2)
    assert [r.id for r in replies] == [1, 3]
    rig.host.silent_for(b"")  # and nothing late


def test_fast_sync_read_stops_before_a_missing_servo(rig: Rig) -> None:
    # On a real bus each servo appends its slot; a silent one leaves the reply cut short.
    rig.servo(3).silent = True
    rig.host.silent_for(dx.SyncRead(GOAL, 4, (1, 3, 2), fast=True))
    assert rig.host.parser.stats.truncated == 1  # the header and slot 1 came, then nothing


# --------------------------------------------------------------------------- byte faults


def _blast_pings(rig: Rig, count: int = 200) -> list[dx.StatusPacket]:
    """Send ``count`` pings back to back; collect every reply the bus wrote."""
    rig.host.send(b"".join(dx.Ping(1).encode() for _ in range(count)))
    got: list[dx.StatusPacket] = []

    def settled() -> bool:
        st = rig.bus.stats
        return st.instructions == count and st.replies == st.replies_sent + st.replies_dropped

    deadline = time.monotonic() + 5.0
    quiet_since: float | None = None
    while time.monotonic() < deadline:
        data = rig.host.port.read(max(1, rig.host.port.in_waiting))
        got += [p for p in rig.host.parser.feed(data) if isinstance(p, dx.StatusPacket)]
        if data or not settled():
            quiet_since = None
        elif quiet_since is None:
            quiet_since = time.monotonic()
        elif time.monotonic() - quiet_since > 0.02:  # everything written has been read
            break
    return got


def test_corrupt_rate_gives_crc_errors(make_rig: Callable[..., Rig]) -> None:
    rig = make_rig((1,), corrupt_rate=0.1, fault_rng_seed=7)
    got = _blast_pings(rig)
    corrupted = rig.bus.stats.replies_corrupted
    assert 5 <= corrupted <= 40  # binomial(200, 0.1): mean 20, sd 4.2
    assert len(got) == 200 - corrupted
    assert rig.host.parser.stats.bad_crc == corrupted


def test_drop_rate_loses_replies(make_rig: Callable[..., Rig]) -> None:
    rig = make_rig((1,), drop_rate=0.25, fault_rng_seed=3)
    got = _blast_pings(rig)
    dropped = rig.bus.stats.replies_dropped
    assert 25 <= dropped <= 75  # mean 50, sd 6.1
    assert len(got) == 200 - dropped
    assert rig.host.parser.stats.errors() == 0


def test_garbage_between_replies_is_skipped(make_rig: Callable[..., Rig]) -> None:
    rig = make_rig((1,), garbage_rate=0.3, fault_rng_seed=11)
    got = _blast_pings(rig)
    assert len(got) == 200
    stats = rig.bus.stats
    assert 30 <= stats.garbage_insertions <= 90
    assert rig.host.parser.stats.garbage_bytes == stats.garbage_inserted_bytes


def test_fault_injection_is_deterministic_per_seed() -> None:
    def run(seed: int) -> tuple[int, int, bytes]:
        clock = ManualClock()
        servo = EmulatedServo(1, T, FirstOrderActuator(clock), clock)
        _host, device = memory_serial_pair()
        bus = DynamixelBusEmulator(device, [servo], fault_rng_seed=seed, corrupt_rate=0.2)
        bus.drop_rate = 0.2
        out = b"".join(bus.process(b"".join(dx.Ping(1).encode() for _ in range(200))))
        return bus.stats.replies_corrupted, bus.stats.replies_dropped, out

    assert run(5) == run(5)
    assert run(5) != run(6)


def test_rx_drop_rate_loses_instructions(make_rig: Callable[..., Rig]) -> None:
    rig = make_rig((1,), rx_drop_rate=0.2, fault_rng_seed=1)
    got = _blast_pings(rig)
    stats = rig.bus.stats
    assert 15 <= stats.rx_dropped <= 65
    assert len(got) == 200 - stats.rx_dropped == stats.replies_sent


def test_id_change_is_confirmed_from_the_old_id(rig: Rig) -> None:
    reply = rig.host.one(dx.Write(2, T["ID"].address, b"\x07"))
    assert reply.id == 2 and reply.status.ok
    assert rig.host.one(dx.Ping(7)).id == 7
    rig.host.silent_for(dx.Ping(2), sentinel=1)


def test_secondary_id_acts_without_replying(rig: Rig) -> None:
    for dxl_id in (1, 2):
        rig.host.write_ok(dxl_id, "Secondary_ID", 9)
    rig.host.silent_for(dx.Write(9, T["LED"].address, b"\x01"))
    assert [rig.host.read_int(i, "LED") for i in (1, 2, 3)] == [1, 1, 0]
    rig.host.silent_for(dx.Write(9, T["Return_Delay_Time"].address, b"\x00"))
    assert rig.host.read_int(1, "Return_Delay_Time") == 250  # EEPROM not via secondary id


def test_indirect_address_maps_present_position(rig: Rig) -> None:
    for k in range(4):
        rig.host.write_ok(1, f"Indirect_Address_{k + 1}", PRESENT + k)
    data = T["Indirect_Data_1"].address
    reply = rig.host.one(dx.Read(1, data, 4))
    assert as_i32(reply.params) == 2048
    # Writing through indirect data obeys the target's rules: Present Position is read-only.
    for k in range(4):
        rig.host.write_ok(1, f"Indirect_Address_{k + 1}", GOAL + k)
    assert rig.host.one(dx.Write(1, data, i32(1500))).status.ok
    assert rig.host.read_int(1, "Goal_Position") == 1500
    assert rig.host.one(dx.Write(1, data, b"\x00\x01")).status.number == E.DATA_LENGTH


# --------------------------------------------------------------------------- the links themselves


def test_memory_serial_timeouts_follow_pyserial() -> None:
    a, b = memory_serial_pair()
    b.timeout = 0
    assert b.read(4) == b""  # non-blocking
    a.write(b"xy")
    assert b.in_waiting == 2
    b.timeout = 0.02
    t0 = time.monotonic()
    assert b.read(4) == b"xy"  # waited for 4, returned what came
    assert time.monotonic() - t0 >= 0.015
    b.timeout = None  # blocks until the bytes are all there
    timer = threading.Timer(0.01, a.write, args=(b"abcd",))
    timer.start()
    assert b.read(4) == b"abcd"
    timer.join()
    a.write(b"zz")
    b.reset_input_buffer()
    assert b.in_waiting == 0


def test_memory_serial_close_wakes_a_blocked_reader() -> None:
    _a, b = memory_serial_pair()
    errors: list[BaseException] = []

    def reader() -> None:
        try:
            b.read(1)
        except serial.SerialException as exc:
            errors.append(exc)

    thread = threading.Thread(target=reader)
    thread.start()
    time.sleep(0.01)
    b.close()
    thread.join(1.0)
    assert not thread.is_alive() and len(errors) == 1
    assert not b.is_open
    with pytest.raises(serial.SerialException):
        b.write(b"x")


def test_pty_link_is_raw_both_ways_and_survives_client_reopen() -> None:
    every_byte = bytes(range(256))
    with PtyLink(timeout=0.5) as link:
        for _ in range(2):  # the second round reopens the client: no EIO on the master
            client = serial.Serial(link.path, timeout=0.5)
            client.write(every_byte)
            assert link.device.read(256) == every_byte
            link.device.write(every_byte * 8)  # more than one read's worth
            assert client.read(256 * 8) == every_byte * 8
            client.close()
        link.device.timeout = 0
        assert link.device.read(1) == b""
    link.close()  # idempotent
    with pytest.raises(serial.SerialException):
        link.device.read(1)
