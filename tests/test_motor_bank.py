"""The twin's fast paths give the same numbers and bytes as the general code they shortcut.

- :class:`MotorBank` (every servo's shaft of a bus in one object) against twelve
  :class:`FirstOrderActuator` objects asked at the same clock readings: equal to the bit.
- The emulated servos' short path for goal writes against the general firmware logic
  (``fast_paths = False``), on the same random request stream of cyclic reads and writes mixed
  with the state changes that decide them (torque, modes, limits, watchdog, hardware errors,
  reboots): the same reply bytes and the same control-table memory after every packet.
- The lockstep link: a bus served inline has answered before the master's write returns, runs
  no thread, and answers nothing once stopped.
"""

from __future__ import annotations

import random
import threading

import pytest

from hubotd.protocol import dynamixel as dx
from hubotd.protocol.control_table import XM430_W350 as T
from hubotd.sim_backend.dynamixel import DynamixelBusEmulator, EmulatedServo
from hubotd.sim_backend.motor_bank import MotorBank
from hubotd.sim_backend.physics import (
    ActuatorCommand,
    DriveMode,
    FirstOrderActuator,
    ManualClock,
)
from hubotd.sim_backend.serial_links import memory_serial_pair


def _random_command(rng: random.Random) -> ActuatorCommand:
    return ActuatorCommand(
        enabled=rng.random() < 0.85,
        mode=rng.choice(list(DriveMode)),
        position=rng.uniform(-2.0, 2.0),
        velocity=rng.uniform(-6.0, 6.0),
        max_velocity=rng.choice([0.0, 0.8, 1.5, 10.0]),
        max_acceleration=rng.choice([0.0, 5.0, 100.0]),
    )


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_bank_equals_one_actuator_per_shaft_to_the_bit(seed: int) -> None:
    rng = random.Random(seed)
    clock = ManualClock()
    bank = MotorBank(clock, n=12)
    objects = [FirstOrderActuator(clock) for _ in range(12)]
    resting = moving = 0
    for k in range(3000):
        if k % 83 == 0:
            for i in range(12):
                cmd = _random_command(rng)
                bank.joint(i).command(cmd)
                objects[i].command(cmd)
        if k % 400 == 7:  # stalls and extra heat, as the fault injection sets them
            i = rng.randrange(12)
            stalled, heat = rng.random() < 0.5, rng.choice([0.0, 2.0])
            bank.joint(i).stalled = objects[i].stalled = stalled
            bank.joint(i).extra_heating = objects[i].extra_heating = heat
        if k % 911 == 5:
            i = rng.randrange(12)
            bank.joint(i).set_position(0.25)
            objects[i].set_position(0.25)
        clock.advance(rng.choice([0.01, 0.02, 0.0031, 0.0]))
        for i in range(12):
            a, b = bank.joint(i).state(), objects[i].state()
            assert a == b, f"step {k}, shaft {i}: bank {a} != object {b}"
            resting += a.velocity == 0.0 and a.position == bank.goal(i)
            moving += a.velocity != 0.0
    # Both regimes were exercised: shafts on the move and shafts resting on their goals.
    assert resting > 200 and moving > 1000, (resting, moving)


def test_bank_rejects_an_empty_bank() -> None:
    with pytest.raises(ValueError, match="expected n >= 1"):
        MotorBank(ManualClock(), n=0)


# --------------------------------------------------------------------------- servo fast paths

IDS = (1, 2, 3, 4)
GOAL = T["Goal_Position"]
GOAL_VEL = T["Goal_Velocity"]


def _bus(fast: bool) -> tuple[DynamixelBusEmulator, ManualClock]:
    clock = ManualClock()
    bank = MotorBank(clock, n=len(IDS))
    servos = [EmulatedServo(i, T, bank.joint(k), clock) for k, i in enumerate(IDS)]
    for s in servos:
        s.fast_paths = fast
    _, device = memory_serial_pair()
    return DynamixelBusEmulator(device, servos), clock


def _u32(v: int) -> bytes:
    return (v & 0xFFFFFFFF).to_bytes(4, "little")


def _random_request(rng: random.Random) -> bytes:
    """Mostly the cyclic requests, with the state changes that decide their outcome."""
    ids = tuple(rng.sample(IDS, rng.randint(1, len(IDS))))
    kind = rng.random()
    if kind < 0.3:
        return dx.SyncRead(126, 10, ids, fast=rng.random() < 0.8).encode()
    if kind < 0.55:
        values = [rng.choice([rng.randint(0, 4095), rng.randint(-5000, 9000)]) for _ in ids]
        data = tuple(zip(ids, map(_u32, values), strict=True))
        return dx.SyncWrite(GOAL.address, 4, data).encode()
    if kind < 0.62:
        values = [rng.randint(-400, 400) for _ in ids]
        data = tuple(zip(ids, map(_u32, values), strict=True))
        return dx.SyncWrite(GOAL_VEL.address, 4, data).encode()
    target = rng.choice(IDS)
    choices = [
        dx.Write(target, T["Torque_Enable"].address, bytes([rng.randint(0, 1)])),
        dx.Write(target, T["Operating_Mode"].address, bytes([rng.choice([1, 3, 4])])),
        dx.Write(target, T["Drive_Mode"].address, bytes([rng.choice([0, 1, 4, 8, 9])])),
        dx.Write(target, T["Bus_Watchdog"].address, bytes([rng.choice([0, 0, 2])])),
        dx.Write(target, T["Profile_Velocity"].address, _u32(rng.choice([0, 50, 300]))),
        dx.Write(target, T["Homing_Offset"].address, _u32(rng.choice([0, 1024, -700]))),
        dx.Write(target, T["Min_Position_Limit"].address, _u32(rng.choice([0, 1000]))),
        dx.Write(target, GOAL.address, _u32(rng.randint(0, 4095))),
        dx.Read(target, 120, 27),
        dx.Read(target, 224, 4),  # Indirect Data: the general read path
        dx.Reboot(target),
    ]
    return rng.choice(choices).encode()


@pytest.mark.parametrize("seed", [11, 12])
def test_servo_fast_paths_send_the_same_bytes_as_the_general_firmware_logic(seed: int) -> None:
    fast_bus, fast_clock = _bus(fast=True)
    slow_bus, slow_clock = _bus(fast=False)
    rng = random.Random(seed)
    answered = 0
    goal_writes = {"taken": 0, "refused": 0}
    for step in range(2500):
        if rng.random() < 0.3:
            dt = rng.choice([0.001, 0.01, 0.05])
            fast_clock.advance(dt)
            slow_clock.advance(dt)
        if step % 700 == 350:  # an error that sets the Alert bit and turns torque off
            victim = rng.choice(IDS)
            for bus in (fast_bus, slow_bus):
                bus.servo(victim).inject_hardware_error(dx.HardwareError.OVERLOAD)
        packet = _random_request(rng)
        before = [fast_bus.servo(i).memory for i in IDS]
        a, b = fast_bus.process(packet), slow_bus.process(packet)
        if packet[7] == dx.Instruction.SYNC_WRITE and packet[8] == GOAL.address:
            after = [fast_bus.servo(i).memory for i in IDS]
            goal = slice(GOAL.address, GOAL.address + 4)
            changed = any(x[goal] != y[goal] for x, y in zip(before, after, strict=True))
            goal_writes["taken" if changed else "refused"] += 1
        assert a == b, f"step {step}: {packet.hex(' ')}"
        for i in IDS:
            assert fast_bus.servo(i).memory == slow_bus.servo(i).memory, f"step {step}, id {i}"
        answered += bool(a)
    assert answered > 500
    # Goals were taken and refused (limits, a tripped watchdog): both outcomes were compared.
    assert goal_writes["taken"] > 100 and goal_writes["refused"] > 20, goal_writes


# --------------------------------------------------------------------------- inline serving


def test_an_inline_bus_has_answered_before_the_write_returns_and_has_no_thread() -> None:
    clock = ManualClock()
    servos = [EmulatedServo(i, T, FirstOrderActuator(clock), clock) for i in IDS]
    master, device = memory_serial_pair()
    master.timeout = 0  # a read never waits: what is there is all there is
    bus = DynamixelBusEmulator(device, servos).start_inline()
    threads = {t.name for t in threading.enumerate()}
    assert bus.name not in threads and bus.running
    try:
        master.write(dx.SyncRead(126, 10, IDS, fast=True).encode())
        reply = dx.decode(master.read(8 + len(IDS) * 14))  # already there
        assert isinstance(reply, dx.StatusPacket)
        entries = dx.decode_fast_status(reply, [10] * len(IDS))
        assert [e.id for e in entries] == list(IDS)
        master.write(dx.Write(2, GOAL.address, _u32(3000)).encode())
        status = dx.decode(master.read(11))
        assert isinstance(status, dx.StatusPacket) and status.id == 2 and status.error == 0
        assert bus.servo(2).peek("Goal_Position") == 3000
    finally:
        assert bus.stop()
    assert not bus.running
    master.write(dx.Ping(1).encode())  # stopped: nobody answers any more
    assert master.read(14) == b""
