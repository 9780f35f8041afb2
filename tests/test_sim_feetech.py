"""The emulated STS3215 bus, driven only through the Feetech codec, over memory and pty links.

Each bus test runs on both link kinds (``link`` fixture) and talks to the bus as a master
would: encode a request, write it, read and parse the status packets. Physics and protection
timers run on a ManualClock, so nothing here waits for simulated time to pass; a reply that
must not come is shown by a Ping sent after it being answered first (the bus is sequential).
"""

from __future__ import annotations

import random
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import pytest
import serial

from hubotd.protocol import feetech as fe
from hubotd.protocol.feetech_table import (
    FEEDBACK_ADDRESS,
    FEEDBACK_LENGTH,
    STS3215,
    decode_feedback,
)
from hubotd.sim_backend.feetech import (
    ASYNC_WRITE_FLAG_ADDRESS,
    GOAL_IN_FORCE_ADDRESS,
    EmulatedStsServo,
    FeetechBusEmulator,
    calibration_offset,
    decode_offset,
    encode_offset,
)
from hubotd.sim_backend.physics import (
    ActuatorCommand,
    ActuatorState,
    FirstOrderActuator,
    ManualClock,
)
from hubotd.sim_backend.serial_links import BytePort, PtyLink, memory_serial_pair

T = STS3215
S = fe.StatusError
STEP = T["Present_Position"].scale  # rad per step
GOAL = T["Goal_Position"].address


@dataclass
class Host:
    """The master side: writes requests, parses the status packets that come back."""

    port: serial.Serial | BytePort
    parser: fe.PacketParser

    def send(self, request: fe.Request | bytes) -> None:
        self.port.write(request if isinstance(request, bytes) else request.encode())

    def recv(self, count: int, timeout: float = 1.0) -> list[fe.StatusPacket]:
        got: list[fe.StatusPacket] = []
        deadline = time.monotonic() + timeout
        while len(got) < count and time.monotonic() < deadline:
            data = self.port.read(max(1, self.port.in_waiting))
            for packet in self.parser.feed(data):
                assert isinstance(packet, fe.StatusPacket)
                got.append(packet)
        return got

    def txn(self, request: fe.Request | bytes, count: int = 1) -> list[fe.StatusPacket]:
        self.send(request)
        replies = self.recv(count)
        assert len(replies) == count, f"expected {count} replies, got {replies}"
        return replies

    def one(self, request: fe.Request | bytes) -> fe.StatusPacket:
        return self.txn(request)[0]

    def read(self, servo_id: int, name: str) -> int:
        reg = T[name]
        reply = self.one(fe.Read(servo_id, reg.address, reg.size))
        assert reply.id == servo_id and len(reply.params) == reg.size, reply
        if name == "Homing_Offset":
            return decode_offset(fe.from_u16(reply.params))
        return reg.decode(reply.params)

    def write(self, servo_id: int, name: str, value: int) -> fe.StatusPacket:
        reg = T[name]
        reply = self.one(fe.Write(servo_id, reg.address, reg.encode(value)))
        assert reply.id == servo_id and reply.params == b"", reply
        return reply

    def write_ok(self, servo_id: int, name: str, value: int) -> None:
        reply = self.write(servo_id, name, value)
        assert reply.ok, f"write {name}={value}: {reply.describe()}"

    def silent_for(self, request: fe.Request | bytes, sentinel: int = 1) -> None:
        """Assert ``request`` gets no reply: a Ping sent after it is answered first."""
        self.send(request)
        reply = self.one(fe.Ping(sentinel))
        assert reply.id == sentinel and reply.params == b"", reply


@dataclass
class Rig:
    host: Host
    bus: FeetechBusEmulator
    clock: ManualClock
    set_line_rate: Callable[[int], None]

    def servo(self, servo_id: int) -> EmulatedStsServo:
        return self.bus.servo(servo_id)


Link = tuple[serial.Serial | BytePort, BytePort, Callable[[], None], bool]


def _memory_link() -> Link:
    host, device = memory_serial_pair(timeout=0.05)

    def close() -> None:
        host.close()
        device.close()

    return host, device, close, False


def _pty_link() -> Link:
    link = PtyLink()
    host = serial.Serial(link.path, baudrate=1_000_000, timeout=0.05)

    def close() -> None:
        host.close()
        link.close()

    return host, link.device, close, True


@pytest.fixture(params=["memory", "pty"])
def link(request: pytest.FixtureRequest) -> Callable[[], Link]:
    return _memory_link if request.param == "memory" else _pty_link


@pytest.fixture
def make_rig(link: Callable[[], Link]) -> Iterator[Callable[..., Rig]]:
    cleanups: list[Callable[[], None]] = []

    def make(ids: tuple[int, ...] = (1, 2, 3), **bus_options: Any) -> Rig:
        clock = ManualClock()
        servos = [EmulatedStsServo(i, T, FirstOrderActuator(clock), clock) for i in ids]
        host_port, device, close, is_pty = link()
        bus = FeetechBusEmulator(device, servos, **bus_options).start()

        def cleanup() -> None:
            assert bus.stop(1.0)
            close()

        def set_line_rate(rate: int) -> None:
            if is_pty:  # the client's termios, which the bus reads from its end
                assert isinstance(host_port, serial.Serial)
                host_port.baudrate = rate
            else:
                bus.baudrate = rate

        cleanups.append(cleanup)
        host = Host(host_port, fe.PacketParser(fe.PacketKind.STATUS))
        return Rig(host, bus, clock, set_line_rate)

    yield make
    for cleanup in cleanups:
        cleanup()


@pytest.fixture
def rig(make_rig: Callable[..., Rig]) -> Rig:
    # Listed out of order on purpose: a broadcast Ping is still answered in id order.
    return make_rig((3, 1, 2))


def _wait_until(condition: Callable[[], bool], timeout: float = 2.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, "timed out waiting"
        time.sleep(0.001)


def _blocked(servo: EmulatedStsServo, theta: float) -> None:
    """Turn the shaft by hand to ``theta`` (rad from the encoder's middle)."""
    servo.actuator.set_position(theta)


# --------------------------------------------------------------------------- basics


def test_ping_answers_and_the_model_number_is_777(rig: Rig) -> None:
    reply = rig.host.one(fe.Ping(2))
    assert (reply.id, reply.error, reply.params) == (2, 0, b"")
    # The SDK's ping reads the model number from address 3 right after.
    assert rig.host.read(2, "Model_Number") == 777
    replies = rig.host.txn(fe.Ping(fe.BROADCAST_ID), count=3)
    assert [r.id for r in replies] == [1, 2, 3]


def test_ram_read_write_round_trip(rig: Rig) -> None:
    host = rig.host
    host.write_ok(1, "Acceleration", 50)
    host.write_ok(1, "Goal_Velocity", -300)  # sign-magnitude, bit 15
    host.write_ok(1, "Torque_Limit", 500)
    assert host.read(1, "Acceleration") == 50
    assert host.read(1, "Goal_Velocity") == -300
    raw = host.one(fe.Read(1, T["Goal_Velocity"].address, 2)).params
    assert fe.from_u16(raw) == 0x8000 | 300
    assert host.read(1, "Torque_Limit") == 500
    assert host.read(2, "Acceleration") == 0 and host.read(2, "Torque_Limit") == 1000


def test_feedback_block_reads_the_present_values(rig: Rig) -> None:
    reply = rig.host.one(fe.Read(1, FEEDBACK_ADDRESS, FEEDBACK_LENGTH))
    fb = decode_feedback(reply.params)
    assert fb.position == 0.0 and fb.speed == 0.0 and not fb.moving
    assert fb.voltage == pytest.approx(7.4) and fb.temperature == 25
    # Past the table: read as zeros (no error bit exists for it).
    assert rig.host.one(fe.Read(1, 240, 10)).params == bytes(10)


def test_read_only_registers_and_gaps_ignore_writes(rig: Rig) -> None:
    host = rig.host
    assert host.write(1, "Model_Number", 1234).ok  # answered, not taken
    assert host.read(1, "Model_Number") == 777
    assert host.one(fe.Write(1, T["Present_Position"].address, fe.u16(100))).ok
    assert host.read(1, "Present_Position") == 2048
    assert host.one(fe.Write(1, 50, b"\x07")).ok  # undefined 50..54
    assert host.one(fe.Read(1, 50, 1)).params == b"\x00"


def test_eeprom_write_while_locked_acts_but_is_not_kept(rig: Rig) -> None:
    host, servo = rig.host, rig.servo(1)
    assert host.read(1, "Lock") == 1 and servo.locked
    # Locked: the write takes effect at once (the wiki's measurement), until a power cycle.
    host.write_ok(1, "Return_Delay_Time", 0)
    assert host.read(1, "Return_Delay_Time") == 0 and servo.return_delay == 0.0
    servo.power_cycle()
    assert host.read(1, "Return_Delay_Time") == 250
    # Unlocked: kept.
    host.write_ok(1, "Lock", 0)
    host.write_ok(1, "Return_Delay_Time", 0)
    host.write_ok(1, "Lock", 1)
    # Locked again: lost again.
    host.write_ok(1, "Min_Position_Limit", 100)
    assert host.read(1, "Min_Position_Limit") == 100
    servo.power_cycle()
    assert host.read(1, "Return_Delay_Time") == 0
    assert host.read(1, "Min_Position_Limit") == 0
    assert host.read(1, "Lock") == 1  # RAM: locked again at power on


def test_id_change_is_confirmed_from_the_old_id(rig: Rig) -> None:
    host = rig.host
    host.write_ok(2, "Lock", 0)
    reply = host.write(2, "ID", 7)
    assert reply.id == 2 and reply.ok
    host.silent_for(fe.Ping(2), sentinel=1)
    host.write_ok(7, "Lock", 1)  # the re-lock goes to the new id (the wiki's procedure)
    rig.servo(7).power_cycle()
    assert host.one(fe.Ping(7)).id == 7  # saved: written while unlocked


def test_baud_rate_change_answers_at_the_old_rate_then_listens_at_the_new(rig: Rig) -> None:
    host = rig.host
    assert host.write(2, "Baud_Rate", 4).ok  # 115,200 bit/s; the reply still comes
    host.silent_for(fe.Ping(2), sentinel=1)
    rig.set_line_rate(115_200)
    assert host.one(fe.Ping(2)).id == 2
    host.silent_for(fe.Ping(1), sentinel=2)  # the others are at 1 Mbit/s
    rig.set_line_rate(500_000)  # nobody's rate: noise to every servo
    seen = rig.bus.stats.instructions
    host.send(fe.Ping(fe.BROADCAST_ID))
    _wait_until(lambda: rig.bus.stats.instructions > seen)  # read at that rate
    rig.set_line_rate(1_000_000)
    assert [r.id for r in host.txn(fe.Ping(fe.BROADCAST_ID), count=2)] == [1, 3]
    assert rig.bus.stats.unheard == 1


def test_reg_write_then_action(rig: Rig) -> None:
    host = rig.host
    for servo_id, goal in ((1, 1000), (2, 3000)):
        assert host.one(fe.RegWrite(servo_id, GOAL, fe.u16(goal))).ok
    assert host.read(1, "Goal_Position") == 2048  # held until Action
    assert host.one(fe.Read(1, ASYNC_WRITE_FLAG_ADDRESS, 1)).params == b"\x01"
    host.silent_for(fe.Action())  # broadcast: no reply
    assert [host.read(i, "Goal_Position") for i in (1, 2, 3)] == [1000, 3000, 2048]
    assert host.one(fe.Read(1, ASYNC_WRITE_FLAG_ADDRESS, 1)).params == b"\x00"
    assert host.one(fe.Action(1)).ok  # nothing registered: nothing done, answered


def test_sync_write_then_sync_read_in_the_order_asked(rig: Rig) -> None:
    host = rig.host
    address = T["Acceleration"].address
    host.silent_for(fe.SyncWrite.of(address, 1, {1: b"\x0a", 2: b"\x14", 3: b"\x1e"}))
    replies = host.txn(fe.SyncRead(address, 1, (3, 1, 2)), count=3)
    assert [(r.id, r.params) for r in replies] == [(3, b"\x1e"), (1, b"\x0a"), (2, b"\x14")]
    # An id nobody has leaves its slot empty; the others still answer.
    replies = host.txn(fe.SyncRead(address, 1, (2, 9, 1)), count=2)
    assert [r.id for r in replies] == [2, 1]
    rig.servo(1).silent = True
    replies = host.txn(fe.SyncRead(address, 1, (1, 3)), count=1)
    assert [r.id for r in replies] == [3]


def test_broadcast_write_acts_everywhere_and_is_not_answered(rig: Rig) -> None:
    rig.host.silent_for(fe.Write(fe.BROADCAST_ID, T["Acceleration"].address, b"\x21"))
    assert [rig.host.read(i, "Acceleration") for i in (1, 2, 3)] == [0x21] * 3


def test_response_status_level_0_answers_only_reads_and_pings(rig: Rig) -> None:
    host = rig.host
    host.write_ok(1, "Response_Status_Level", 0)  # the level when the packet came: answered
    host.silent_for(fe.Write(1, T["Acceleration"].address, b"\x05"), sentinel=2)
    assert host.read(1, "Acceleration") == 5
    assert host.one(fe.Ping(1)).id == 1


def test_silent_servo_acts_but_never_answers(rig: Rig) -> None:
    rig.servo(2).silent = True
    rig.host.silent_for(fe.Ping(2), sentinel=1)
    rig.host.silent_for(fe.Write(2, T["Acceleration"].address, b"\x09"), sentinel=3)
    assert rig.servo(2).peek("Acceleration") == 9
    assert [r.id for r in rig.host.txn(fe.Ping(fe.BROADCAST_ID), count=2)] == [1, 3]


def test_malformed_and_unknown_instructions_do_not_stop_the_bus(rig: Rig) -> None:
    host = rig.host
    undefined = bytes((1, 2, 0x08))  # REBOOT, which the codec does not define
    host.silent_for(fe.HEADER + undefined + bytes((fe.checksum(undefined),)))
    host.silent_for(fe.InstructionPacket(1, fe.Instruction.READ, b"\x38").encode())
    host.silent_for(fe.InstructionPacket(1, fe.Instruction.SYNC_READ, b"\x38\x02\x01").encode())
    bad = bytearray(fe.Ping(1).encode())
    bad[-1] ^= 0x55
    host.silent_for(bytes(bad) + bytes(range(0x10, 0x30)))
    stats = rig.bus.stats
    assert stats.invalid_requests == 2 and stats.bad_checksum == 1
    assert stats.garbage_bytes >= 0x20 + len(undefined) + 2
    assert rig.bus.running and rig.bus.error is None


def test_a_servo_alone_ignores_packets_that_do_not_parse() -> None:
    clock = ManualClock()
    servo = EmulatedStsServo(1, T, FirstOrderActuator(clock), clock)
    assert servo.handle_packet(fe.InstructionPacket(1, 0x08)) == []  # undefined
    assert servo.handle_packet(fe.InstructionPacket(1, fe.Instruction.READ)) == []  # no params
    assert servo.handle_packet(fe.InstructionPacket(1, fe.Instruction.CALIBRATE, b"\x01")) == []
    assert servo.handle_packet(fe.InstructionPacket(1, fe.Instruction.PING)) != []


def test_random_packets_never_stop_the_bus() -> None:
    rng = random.Random(0)
    clock = ManualClock()
    servos = [EmulatedStsServo(i, T, FirstOrderActuator(clock), clock) for i in (1, 2)]
    _host, device = memory_serial_pair()
    bus = FeetechBusEmulator(device, servos)
    codes = [int(i) for i in fe.Instruction]
    for _ in range(3000):
        servo_id = rng.choice((1, 2, fe.BROADCAST_ID, rng.randrange(256)))
        params = bytes(rng.randrange(256) for _ in range(rng.randrange(8)))
        body = bytes((servo_id, len(params) + 2, rng.choice(codes))) + params
        noise = bytes(rng.randrange(256) for _ in range(rng.randrange(3)))
        for reply in bus.process(noise + fe.HEADER + body + bytes((fe.checksum(body),))):
            fe.decode_status(reply)  # every reply is a well-formed status packet
        clock.advance(rng.random() * 0.01)
    assert bus.stats.packets > 2000


# --------------------------------------------------------------------------- the shaft


def test_goal_write_switches_torque_on_and_moves_the_shaft(rig: Rig) -> None:
    host, clock = rig.host, rig.clock
    assert host.read(1, "Torque_Enable") == 0
    host.write_ok(1, "Goal_Position", 3000)
    assert host.read(1, "Torque_Enable") == 1  # "sets 40 Torque switch to 1 automatically"
    assert host.read(1, "Present_Position") == 2048  # no time has passed
    clock.advance(0.1)
    assert 2048 < host.read(1, "Present_Position") < 3000
    assert host.read(1, "Moving") == 1 and host.read(1, "Present_Velocity") > 0
    clock.advance(3.0)
    assert abs(host.read(1, "Present_Position") - 3000) <= 1
    assert host.read(1, "Moving") == 0 and host.read(1, "Present_Velocity") == 0
    assert host.read(2, "Present_Position") == 2048  # torque off: stayed


def test_goal_speed_and_acceleration_limit_the_move() -> None:
    clock = ManualClock()
    servo = EmulatedStsServo(1, T, FirstOrderActuator(clock), clock)
    servo.handle(fe.Write(1, T["Goal_Velocity"].address, fe.u16(200)))  # 200 steps/s
    servo.handle(fe.Write(1, GOAL, fe.u16(3048)))
    clock.advance(1.0)
    assert 2048 + 150 < servo.peek("Present_Position") < 2048 + 201
    assert servo.peek("Present_Velocity") == 200
    servo.handle(fe.Write(1, T["Acceleration"].address, b"\x01"))  # 100 steps/s²
    servo.handle(fe.Write(1, T["Goal_Velocity"].address, fe.u16(0)))  # 0: the highest speed
    servo.handle(fe.Write(1, GOAL, fe.u16(1048)))
    clock.advance(1.0)
    assert servo.peek("Present_Velocity") > -201  # still braking at 100 steps/s²


def test_torque_on_holds_the_present_position(rig: Rig) -> None:
    servo = rig.servo(1)
    _blocked(servo, 300 * STEP)
    rig.host.write_ok(1, "Torque_Enable", 1)
    assert rig.host.read(1, "Goal_Position") == 2348
    rig.clock.advance(1.0)
    assert rig.host.read(1, "Present_Position") == 2348


def test_velocity_mode_turns_at_the_goal_speed() -> None:
    clock = ManualClock()
    servo = EmulatedStsServo(1, T, FirstOrderActuator(clock), clock)
    servo.handle(fe.Write(1, T["Operating_Mode"].address, b"\x01"))
    servo.handle(fe.Write(1, T["Goal_Velocity"].address, fe.u16(0x8000 | 100)))  # -100 steps/s
    servo.handle(fe.Write(1, T["Torque_Enable"].address, b"\x01"))
    clock.advance(1.0)
    assert servo.peek("Present_Velocity") == -100
    assert servo.peek("Present_Position") < 2048


def test_angle_limits_clamp_the_goal_and_raise_the_angle_bit(rig: Rig) -> None:
    host = rig.host
    host.write_ok(1, "Min_Position_Limit", 1500)
    host.write_ok(1, "Max_Position_Limit", 2500)
    reply = host.write(1, "Goal_Position", 3000)
    assert reply.errors == S.ANGLE
    assert host.one(fe.Ping(1)).errors == S.ANGLE  # stands while the goal is beyond
    goal_in_force = host.one(fe.Read(1, GOAL_IN_FORCE_ADDRESS, 2)).params
    assert fe.from_u16(goal_in_force) == 2500
    rig.clock.advance(3.0)
    assert abs(host.read(1, "Present_Position") - 2500) <= 1
    assert host.write(1, "Goal_Position", 1000).errors == S.ANGLE
    rig.clock.advance(3.0)
    assert abs(host.read(1, "Present_Position") - 1500) <= 1
    assert host.write(1, "Goal_Position", 2000).ok  # within: cleared
    assert host.one(fe.Ping(1)).ok


# --------------------------------------------------------------------------- offset, calibration


def test_offset_encoding_matches_the_table_and_covers_4095() -> None:
    # One encoding for the table's register (the driver's reads and writes) and the emulator.
    reg = T["Homing_Offset"]
    for value in range(-4095, 4096):
        raw = encode_offset(value)
        assert decode_offset(raw) == value and raw < 8192
        assert fe.u16(raw) == reg.encode(value) and reg.decode(fe.u16(raw)) == value
    assert decode_offset(4096) == 2048 and decode_offset(6144) == -2048
    with pytest.raises(ValueError):
        encode_offset(4096)
    # What the emulated servo does with a value the table writes beyond 2047.
    clock = ManualClock()
    servo = EmulatedStsServo(1, T, FirstOrderActuator(clock), clock)
    servo.handle(fe.Write(1, reg.address, reg.encode(3000)))
    assert servo.position_offset == 3000
    assert servo.peek("Present_Position") == (2048 - 3000) % 4096


def test_homing_offset_written_by_the_master_is_subtracted(rig: Rig) -> None:
    host = rig.host
    host.write_ok(1, "Homing_Offset", -100)
    assert host.read(1, "Present_Position") == 2148  # present = actual - offset
    host.write_ok(1, "Homing_Offset", 2047)
    assert host.read(1, "Present_Position") == 1
    host.write_ok(1, "Homing_Offset", 0)
    # LeRobot's half turn: offset = reading - 2047 from the raw reading (offset 0).
    _blocked(rig.servo(1), -1500 * STEP)
    position = host.read(1, "Present_Position")
    assert position == 548
    host.write_ok(1, "Homing_Offset", position - 2047)
    assert host.read(1, "Present_Position") == 2047
    # Bit 12 adds 2048 (the wiki's encoding): +2048 makes actual 548 read 548 - 2048 + 4096.
    assert host.one(fe.Write(1, T["Homing_Offset"].address, fe.u16(0x1000))).ok
    assert host.read(1, "Present_Position") == 2596


def test_torque_128_makes_the_present_position_the_middle(rig: Rig) -> None:
    host, servo = rig.host, rig.servo(1)
    _blocked(servo, 700 * STEP)
    assert host.read(1, "Present_Position") == 2748
    host.write_ok(1, "Torque_Enable", 128)
    assert host.read(1, "Present_Position") == 2048
    assert host.read(1, "Homing_Offset") == 700  # actual 2748 - 2048
    assert host.read(1, "Torque_Enable") == 0  # a command, not a state
    servo.power_cycle()  # the firmware saves it, though the lock is on
    assert host.read(1, "Homing_Offset") == 700 and host.read(1, "Present_Position") == 2048
    # Torque on: the shaft holds still through a calibration, goal 2048 does not move it.
    host.write_ok(1, "Torque_Enable", 1)
    _blocked(servo, 900 * STEP)
    host.write_ok(1, "Goal_Position", 2248)
    rig.clock.advance(1.0)
    host.write_ok(1, "Torque_Enable", 128)
    assert host.read(1, "Torque_Enable") == 1
    assert host.read(1, "Goal_Position") == 2048
    rig.clock.advance(1.0)
    assert host.read(1, "Present_Position") == 2048


def test_repeated_calibrations_never_overflow_the_offset() -> None:
    clock = ManualClock()
    servo = EmulatedStsServo(1, T, FirstOrderActuator(clock), clock)
    for k in range(-9000, 9000, 97):  # four turns either way, both ends of the encoder included
        for steps in (k, 2048, -2048, 2047):
            servo.actuator.set_position(steps * STEP)
            if steps % 2:
                servo.handle(fe.Write(1, T["Torque_Enable"].address, bytes((128,))))
            else:
                servo.handle(fe.Calibrate(1))
            assert servo.peek("Present_Position") == 2048
            offset = servo.position_offset
            assert -2047 <= offset <= 2048
            raw = fe.from_u16(servo.memory[31:33])
            assert raw < 8192 and decode_offset(raw) == offset
    assert calibration_offset(2048, 2048) == 0 and calibration_offset(0, 2048) == 2048


def test_calibrate_instruction_with_and_without_a_position(rig: Rig) -> None:
    host = rig.host
    _blocked(rig.servo(1), -500 * STEP)
    assert host.one(fe.Calibrate(1)).ok
    assert host.read(1, "Present_Position") == 2048
    assert host.one(fe.Calibrate(1, 1000)).ok
    assert host.read(1, "Present_Position") == 1000
    assert host.read(1, "Homing_Offset") == 1548 - 1000


# --------------------------------------------------------------------------- errors, protections


def test_voltage_and_overheat_bits_and_the_overheat_protection(rig: Rig) -> None:
    host, servo = rig.host, rig.servo(1)
    servo.voltage = 9.0  # above Max_Voltage_Limit 8.0 V
    assert host.one(fe.Ping(1)).errors == S.VOLTAGE
    assert host.read(1, "Present_Voltage") == 90
    servo.voltage = 7.4
    assert host.one(fe.Ping(1)).ok  # voltage does not unload by default: not latched
    host.write_ok(1, "Torque_Enable", 1)
    servo.temperature = 75  # above Max_Temperature_Limit 70 °C
    assert host.one(fe.Ping(1)).errors == S.OVERHEAT
    assert host.read(1, "Torque_Enable") == 0  # Unloading_Condition bit 2 (factory 44)
    servo.temperature = None  # cooled down
    assert host.one(fe.Ping(1)).errors == S.OVERHEAT  # latched
    assert host.one(fe.Reset(1)).ok
    assert host.one(fe.Ping(1)).ok


def test_overload_fault_turns_the_torque_off_after_the_protection_time(rig: Rig) -> None:
    host, servo, clock = rig.host, rig.servo(1), rig.clock
    host.write_ok(1, "Torque_Enable", 1)
    servo.overload = True
    assert host.one(fe.Ping(1)).errors == S.OVERLOAD  # set as soon as it crosses
    assert host.read(1, "Present_Load") == 1000 and host.read(1, "Torque_Enable") == 1
    clock.advance(1.9)  # Protection_Time 200 = 2 s
    assert host.read(1, "Torque_Enable") == 1
    clock.advance(0.2)
    assert host.read(1, "Torque_Enable") == 0
    assert host.read(1, "Present_Load") == 0
    servo.overload = False
    assert host.read(1, "Status") == S.OVERLOAD  # latched, in every status packet
    assert host.write(1, "Acceleration", 1).errors == S.OVERLOAD
    servo.power_cycle()
    assert host.one(fe.Ping(1)).ok


def test_overload_without_unloading_holds_the_protective_torque(rig: Rig) -> None:
    host, servo, clock = rig.host, rig.servo(1), rig.clock
    host.write_ok(1, "Lock", 0)
    host.write_ok(1, "Unloading_Condition", 44 & ~S.OVERLOAD)
    host.write_ok(1, "Torque_Enable", 1)
    servo.overload = True
    clock.advance(2.1)
    assert host.read(1, "Torque_Enable") == 1
    assert host.read(1, "Present_Load") == 200  # Protective_Torque 20 %
    assert host.one(fe.Ping(1)).errors == S.OVERLOAD
    servo.overload = False
    assert host.one(fe.Ping(1)).ok
    assert host.read(1, "Present_Load") < 200


class _HotActuator:
    """An actuator whose shaft draws a fixed current (a physics engine's stalled joint)."""

    def __init__(self, current: float) -> None:
        self.current = current
        self.enabled = False

    def command(self, cmd: ActuatorCommand) -> None:
        self.enabled = cmd.enabled

    def state(self) -> ActuatorState:
        return ActuatorState(0.0, 0.0, self.current if self.enabled else 0.0, 30.0)

    def set_position(self, position: float) -> None:
        """A stalled shaft stays where it is, whatever it is told."""


def test_over_current_protection_on_an_actuator_reported_current() -> None:
    clock = ManualClock()
    actuator = _HotActuator(4.0)  # above Protection_Current 500 × 6.5 mA = 3.25 A
    servo = EmulatedStsServo(1, T, actuator, clock)
    servo.handle(fe.Write(1, T["Torque_Enable"].address, b"\x01"))
    assert servo.status & S.OVERCURRENT and servo.peek("Present_Current") == 615
    clock.advance(2.0)  # Over_Current_Protection_Time 200 = 2 s
    servo.poll()  # what the bus does every few milliseconds
    assert not servo.torque_enabled and not actuator.enabled
    assert servo.status & S.OVERCURRENT  # latched
    assert servo.peek("Present_Temperature") == 30


# --------------------------------------------------------------------------- resets


def test_recovery_restores_the_eeprom_except_the_id(rig: Rig) -> None:
    host = rig.host
    host.write_ok(2, "Lock", 0)
    host.write_ok(2, "ID", 5)
    host.write_ok(5, "Return_Delay_Time", 0)
    host.write_ok(5, "Max_Position_Limit", 3000)
    host.write_ok(5, "Acceleration", 7)
    assert host.one(fe.Recovery(5)).id == 5
    assert host.read(5, "Return_Delay_Time") == 250
    assert host.read(5, "Max_Position_Limit") == 4095
    assert host.read(5, "Acceleration") == 7  # RAM: untouched
    rig.servo(5).power_cycle()
    assert host.read(5, "Return_Delay_Time") == 250 and host.one(fe.Ping(5)).id == 5


def test_power_cycle_loads_the_torque_limit_and_locks(rig: Rig) -> None:
    host = rig.host
    host.write_ok(1, "Lock", 0)
    host.write_ok(1, "Max_Torque_Limit", 600)
    host.write_ok(1, "Torque_Enable", 1)
    assert host.read(1, "Torque_Limit") == 1000
    rig.servo(1).power_cycle()
    assert host.read(1, "Torque_Limit") == 600  # "written to address 48 at power-on"
    assert host.read(1, "Torque_Enable") == 0 and host.read(1, "Lock") == 1


# --------------------------------------------------------------------------- the bus


def test_return_delay_is_register_7_in_2_us_units(make_rig: Callable[..., Rig]) -> None:
    slept: list[float] = []
    rig = make_rig((1,), sleep=slept.append)
    rig.host.one(fe.Ping(1))
    rig.host.write_ok(1, "Return_Delay_Time", 0)  # answered after the old delay
    rig.host.one(fe.Ping(1))  # no delay at all
    assert slept == [pytest.approx(500e-6), pytest.approx(500e-6)]


def _blast_pings(rig: Rig, count: int = 200) -> list[fe.StatusPacket]:
    """Send ``count`` pings back to back; collect every reply the bus wrote."""
    rig.host.send(b"".join(fe.Ping(1).encode() for _ in range(count)))
    got: list[fe.StatusPacket] = []

    def settled() -> bool:
        st = rig.bus.stats
        return st.instructions == count and st.replies == st.replies_sent + st.replies_dropped

    deadline = time.monotonic() + 5.0
    quiet_since: float | None = None
    while time.monotonic() < deadline:
        data = rig.host.port.read(max(1, rig.host.port.in_waiting))
        got += [p for p in rig.host.parser.feed(data) if isinstance(p, fe.StatusPacket)]
        if data or not settled():
            quiet_since = None
        elif quiet_since is None:
            quiet_since = time.monotonic()
        elif time.monotonic() - quiet_since > 0.02:  # everything written has been read
            break
    return got


def test_corrupt_rate_gives_checksum_failures(make_rig: Callable[..., Rig]) -> None:
    rig = make_rig((1,), corrupt_rate=0.1, fault_rng_seed=7, honour_return_delay=False)
    got = _blast_pings(rig)
    corrupted = rig.bus.stats.replies_corrupted
    assert 5 <= corrupted <= 40  # binomial(200, 0.1): mean 20, sd 4.2
    assert len(got) == 200 - corrupted
    assert rig.host.parser.stats.bad_checksum == corrupted


def test_drop_rate_loses_replies(make_rig: Callable[..., Rig]) -> None:
    rig = make_rig((1,), drop_rate=0.25, fault_rng_seed=3, honour_return_delay=False)
    got = _blast_pings(rig)
    dropped = rig.bus.stats.replies_dropped
    assert 25 <= dropped <= 75  # mean 50, sd 6.1
    assert len(got) == 200 - dropped
    assert rig.host.parser.stats.errors() == 0


def test_garbage_before_replies_is_skipped(make_rig: Callable[..., Rig]) -> None:
    rig = make_rig((1,), garbage_rate=0.3, fault_rng_seed=11, honour_return_delay=False)
    got = _blast_pings(rig)
    assert len(got) == 200
    stats = rig.bus.stats
    assert 30 <= stats.garbage_insertions <= 90
    assert rig.host.parser.stats.garbage_bytes == stats.garbage_inserted_bytes


def test_rx_drop_rate_loses_instructions(make_rig: Callable[..., Rig]) -> None:
    rig = make_rig((1,), rx_drop_rate=0.2, fault_rng_seed=1, honour_return_delay=False)
    got = _blast_pings(rig)
    stats = rig.bus.stats
    assert 15 <= stats.rx_dropped <= 65
    assert len(got) == 200 - stats.rx_dropped == stats.replies_sent


def test_fault_injection_is_deterministic_per_seed() -> None:
    def run(seed: int) -> tuple[int, int, bytes]:
        clock = ManualClock()
        servo = EmulatedStsServo(1, T, FirstOrderActuator(clock), clock)
        _host, device = memory_serial_pair()
        bus = FeetechBusEmulator(device, [servo], fault_rng_seed=seed, corrupt_rate=0.2)
        bus.drop_rate = bus.garbage_rate = 0.2
        out = b"".join(bus.process(b"".join(fe.Ping(1).encode() for _ in range(200))))
        return bus.stats.replies_corrupted, bus.stats.replies_dropped, out

    assert run(5) == run(5)
    assert run(5) != run(6)


def test_process_counts_what_the_parser_saw_and_calls_the_hook() -> None:
    clock = ManualClock()
    servos = [EmulatedStsServo(i, T, FirstOrderActuator(clock), clock) for i in (1, 2)]
    _host, device = memory_serial_pair()
    bus = FeetechBusEmulator(device, servos)
    seen: list[fe.AnyRequest] = []
    bus.on_request = seen.append
    bad = bytearray(fe.Ping(2).encode())
    bad[-1] ^= 1
    replies = bus.process(b"\x00\x01\x02" + fe.Ping(1).encode() + bytes(bad) + fe.Ping(2).encode())
    assert [fe.decode_status(r).id for r in replies] == [1, 2]
    stats = bus.stats
    assert (stats.packets, stats.bad_checksum, stats.instructions) == (2, 1, 2)
    assert stats.garbage_bytes == 3 + len(bad)  # the leading noise, the damaged packet
    assert seen == [fe.Ping(1), fe.Ping(2)]
    # A sync read is answered servo by servo, in the order asked.
    replies = bus.process(fe.SyncRead(56, 2, (2, 1)).encode())
    assert [fe.decode_status(r).id for r in replies] == [2, 1]


def test_inline_bus_answers_before_the_write_returns() -> None:
    clock = ManualClock()
    host, device = memory_serial_pair(timeout=0)
    bus = FeetechBusEmulator(device, [EmulatedStsServo(1, T, FirstOrderActuator(clock), clock)])
    bus.start_inline()
    try:
        host.write(fe.Read(1, 3, 2).encode())
        reply = fe.decode_status(host.read(host.in_waiting))  # there already: no wait
        assert fe.from_u16(reply.params) == 777
        bus.poll()
        assert bus.stats.polls == 1
    finally:
        assert bus.stop()
        assert not bus.running


def test_the_servos_fast_register_path_agrees_with_the_table_on_every_value() -> None:
    """The emulated servo reads and stores its plain registers without the general Register
    path (for speed): on every raw value each of them holds, and every value it may store
    (saturated at the register's range), it gives what the table's own codec gives."""
    from hubotd.sim_backend.feetech import _clip, _plain_codec

    servo = EmulatedStsServo(1)
    plain = [r for r in STS3215.registers if _plain_codec(r) is not None]
    assert {"Goal_Position", "Present_Position", "Present_Velocity", "Torque_Limit"} <= {
        r.name for r in plain
    }
    for r in plain:
        for raw in range(1 << (8 * r.size)):
            data = raw.to_bytes(r.size, "little")
            servo._mem[r.address : r.address + r.size] = data  # noqa: SLF001
            assert servo._get(r.name) == r.decode(data), (r.name, raw)  # noqa: SLF001
        step = max(1, (r.raw_max - r.raw_min) // 3000)
        for value in [*range(r.raw_min - 3, r.raw_max + 4, step), r.raw_max, r.raw_max + 1]:
            servo._put(r.name, value)  # noqa: SLF001
            stored = bytes(servo._mem[r.address : r.address + r.size])  # noqa: SLF001
            assert stored == r.encode(_clip(r, value)), (r.name, value)
