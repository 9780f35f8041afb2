"""``hubotd motors calibrate`` on a Feetech bus: the procedure over a real pty against emulated
STS3215 servos, with a scripted hand that turns their shafts (torque is off, nothing resists),
and the command line as its own process with the hand in this one.

The person is the only stand-in: the bus driver, the packets, the servos' EEPROM and its lock,
the calibration file and the configuration that loads it are real.
"""

from __future__ import annotations

import math
import os
import re
import subprocess
import threading
import tomllib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from support import HUBOTD

from hubotd.config import load_config
from hubotd.config.loader import calibration_path
from hubotd.config.motors import calibrate_bus, motor_bus, write_calibration
from hubotd.drivers.base import JointConfig, JointLimits
from hubotd.drivers.errors import ConfigError
from hubotd.drivers.feetech import FeetechBus, FeetechBusConfig
from hubotd.planning.kinematics import parse_joints
from hubotd.protocol import feetech as fe
from hubotd.protocol.feetech_table import STS3215
from hubotd.sim_backend.feetech import EmulatedStsServo, FeetechBusEmulator
from hubotd.sim_backend.serial_links import PtyLink

ARM = {"r_shoulder_pitch": 1, "r_shoulder_roll": 2, "r_shoulder_yaw": 3, "r_elbow": 4}
URDF = {j.name: (j.lower, j.upper) for j in parse_joints().values() if j.movable}
STEP = 2 * math.pi / 4096
OFFSET = STS3215["Homing_Offset"]
#: Where each horn sits at the zero pose, off the servo's middle (rad). The yaw's half turn needs
#: an offset of 2048 steps, which only the servo's bit 12 holds.
MOUNTING = {"r_shoulder_pitch": 0.3, "r_shoulder_roll": -0.7, "r_shoulder_yaw": math.pi,
            "r_elbow": -2.5}  # fmt: skip
#: The offset that undoes each mounting: Present_Position = actual - offset reads 2048 there.
EXPECTED = {n: round(m / STEP) for n, m in MOUNTING.items()}


@dataclass
class Arm:
    servos: dict[str, EmulatedStsServo]
    emulator: FeetechBusEmulator
    config: Path

    def hold(self, name: str, joint_rad: float) -> None:
        """The hand: the joint's shaft to ``joint_rad`` from the zero pose (direction 1)."""
        self.servos[name].actuator.set_position(MOUNTING[name] + joint_rad)  # type: ignore[attr-defined]

    def zero_pose(self) -> None:
        for name in self.servos:
            self.hold(name, 0.0)


@pytest.fixture
def arm(tmp_path: Path) -> Iterator[Arm]:
    """The arm's four STS3215s on a pty, and a configuration whose ``sts`` bus names it."""
    servos = {name: EmulatedStsServo(i) for name, i in ARM.items()}
    link = PtyLink()
    emulator = FeetechBusEmulator(link.device, list(servos.values())).start()
    joints = "".join(f'\n[joints.{n}]\nbus = "sts"\nid = {i}\n' for n, i in ARM.items())
    config = tmp_path / "robot.toml"
    config.write_text(
        f'robot_id = "sts"\n\n[buses.sts]\nkind = "feetech"\nport = "{link.path}"\n'
        f"baudrate = 1_000_000\n{joints}"
    )
    try:
        yield Arm(servos, emulator, config)
    finally:
        emulator.stop()
        link.close()


class ScriptedHand:
    """A person: at ``wait`` holds the zero pose; at ``done`` sweeps the joint being asked for,
    step by step over ``sweep[name]``, then back to the zero pose, and confirms."""

    def __init__(self, arm: Arm, sweep: dict[str, tuple[float, float]]) -> None:
        self.arm, self.sweep = arm, sweep
        self.said: list[str] = []
        self._path: list[float] = []
        self._joint = ""

    def say(self, text: str) -> None:
        self.said.append(text)
        match = re.match(r"Move (\w+) by hand", text)
        if match:
            self._joint = match.group(1)
            lo, hi = self.sweep[self._joint]
            self._path = [*np.linspace(0.0, lo, 4), *np.linspace(lo, hi, 12)]

    def show(self, text: str) -> None:
        self.said.append(text)

    def wait(self) -> None:
        self.arm.zero_pose()

    def done(self) -> bool:
        if not self._path:
            self.arm.hold(self._joint, 0.0)
            return True
        self.arm.hold(self._joint, float(self._path.pop(0)))
        return False


SWEEP = {n: (URDF[n][0] + 0.1, URDF[n][1] - 0.1) for n in ARM}


def calibrate_once(arm: Arm) -> list[int]:
    bus = motor_bus(load_config(arm.config))
    assert isinstance(bus, FeetechBus)
    assert bus.configure(), bus.last_error
    try:
        results = calibrate_bus(bus, list(ARM), ScriptedHand(arm, SWEEP), 0.05)
    finally:
        bus.shutdown()
    write_calibration(arm.config, results)
    return [r.homing_offset for r in results]


def test_calibrating_three_times_gives_the_same_offsets_and_they_survive_a_power_cycle(
    arm: Arm,
) -> None:
    # A stale offset in every servo, one of them in the bit-12 half of the encoding: the new
    # offset comes from the actual position, never on top of it.
    for servo in arm.servos.values():
        servo.poke("Homing_Offset", -3000)
    offsets = [calibrate_once(arm) for _ in range(3)]
    assert offsets[0] == offsets[1] == offsets[2] == [EXPECTED[n] for n in ARM]
    assert EXPECTED["r_shoulder_yaw"] == 2048  # stored as 0x1000, beyond a plain sign bit 11
    assert all(-2047 <= o <= 2048 for o in offsets[0])
    yaw = arm.servos["r_shoulder_yaw"]
    assert yaw.memory[OFFSET.address : OFFSET.address + 2] == bytes.fromhex("0010")
    # Written with the EEPROM unlocked, and locked again: kept across a power cycle.
    for name, servo in arm.servos.items():
        assert servo.locked
        servo.power_cycle()
        assert servo.position_offset == EXPECTED[name], name
    # The file holds the offsets (as the servos store them, in steps) and the limits, and the
    # configuration loads with it.
    path = calibration_path(arm.config)
    written = tomllib.loads(path.read_text())["joints"]
    assert set(written) == set(ARM)
    assert all(
        set(v) == {"homing_offset", "position_min", "position_max"} for v in written.values()
    )
    assert {n: v["homing_offset"] for n, v in written.items()} == EXPECTED
    assert path.with_name(path.name + ".bak").exists()
    loaded = load_config(arm.config)
    for name in ARM:
        joint = loaded.joints[name].config
        limits = joint.limits
        assert joint.homing_offset == EXPECTED[name]
        assert (limits.position_min, limits.position_max) == (
            written[name]["position_min"], written[name]["position_max"],
        )  # fmt: skip
        hi = SWEEP[name][1]
        assert limits.position_max == pytest.approx(max(hi - 0.05, 0.0), abs=0.003)
    # After the power cycle the daemon's driver reads the zero pose as 0 rad.
    arm.zero_pose()
    bus = motor_bus(loaded)
    assert bus.configure(), bus.last_error
    try:
        positions = bus.read()
        assert all(abs(positions[n].position) < 0.003 for n in ARM), positions
    finally:
        bus.shutdown()


def _joint(name: str, homing: int | None) -> JointConfig:
    return JointConfig(name, ARM[name], limits=JointLimits(-1.0, 1.0, 2.0), homing_offset=homing)


def test_the_driver_writes_a_configured_offset_only_where_the_servo_holds_another(
    arm: Arm,
) -> None:
    port = str(tomllib.loads(arm.config.read_text())["buses"]["sts"]["port"])
    writes: list[int] = []

    def record(request: fe.AnyRequest) -> None:
        if isinstance(request, fe.Write) and request.address == OFFSET.address:
            writes.append(request.id)

    # The roll's servo was calibrated to 300 before (saved: written unlocked).
    roll = arm.servos["r_shoulder_roll"]
    lock = STS3215["Lock"].address
    for request in (fe.Write(2, lock, b"\x00"), fe.Write(2, OFFSET.address, OFFSET.encode(300)),
                    fe.Write(2, lock, b"\x01")):  # fmt: skip
        roll.handle(request)
    arm.emulator.on_request = record
    joints = [_joint("r_shoulder_pitch", -2500), _joint("r_shoulder_roll", 300),
              _joint("r_elbow", None)]  # fmt: skip
    bus = FeetechBus("sts", joints, FeetechBusConfig(port=port))
    try:
        assert bus.configure(), bus.last_error
    finally:
        bus.shutdown()
    # The pitch's servo (a replacement, say) gets its offset; the roll's holds it already and is
    # not written to; the elbow has none configured.
    assert writes == [ARM["r_shoulder_pitch"]]
    for servo in arm.servos.values():
        servo.power_cycle()
    assert arm.servos["r_shoulder_pitch"].position_offset == -2500
    assert roll.position_offset == 300 and arm.servos["r_elbow"].position_offset == 0
    with pytest.raises(ConfigError, match=r"homing_offset 4096 .* expected -4095\.\.4095"):
        FeetechBus("sts", [_joint("r_elbow", 4096)], FeetechBusConfig(port=port))


# ----------------------------------------------------------------------------- the command line


class Terminal:
    """A ``hubotd motors calibrate`` process and what it has printed so far."""

    def __init__(self, args: list[str]) -> None:
        self.proc = subprocess.Popen(
            [HUBOTD, "motors", "calibrate", *args],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )
        self.out = ""
        self._cond = threading.Condition()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        fd = self.proc.stdout.fileno()
        while chunk := os.read(fd, 4096):
            with self._cond:
                self.out += chunk.decode()
                self._cond.notify_all()

    def wait_for(self, seen: Callable[[str], bool], what: str, limit: float = 60.0) -> None:
        """Until the output so far satisfies ``seen`` (a deadline for a loaded machine, not a
        measured time)."""
        with self._cond:
            if not self._cond.wait_for(lambda: seen(self.out) or self.proc.poll() is not None,
                                       limit):  # fmt: skip
                raise AssertionError(f"no {what} within {limit} s: {self.out!r}")
            assert seen(self.out), f"the process ended before {what}: {self.out!r}"

    def enter(self) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(b"\n")
        self.proc.stdin.flush()

    def shown(self) -> tuple[float, float]:
        """The live min and max the last status line shows."""
        lines = re.findall(r"min ([+-]\d+\.\d+)  max ([+-]\d+\.\d+)", self.out)
        return (float(lines[-1][0]), float(lines[-1][1])) if lines else (math.inf, -math.inf)


def test_calibrate_on_the_command_line_with_a_hand_in_this_process(arm: Arm) -> None:
    arm.servos["r_elbow"].poke("Homing_Offset", 4000)  # stale, and beyond a plain sign bit 11
    arm.zero_pose()
    term = Terminal(["--config", str(arm.config), "--joints", "r_elbow"])
    try:
        term.wait_for(lambda out: "zero pose" in out, "zero-pose prompt")
        term.enter()
        term.wait_for(lambda out: "Move r_elbow by hand" in out, "sweep prompt")
        lo, hi = 0.0, 2.2
        arm.hold("r_elbow", hi)
        term.wait_for(lambda _: term.shown()[1] >= hi - 0.01, "the sweep's top shown")
        arm.hold("r_elbow", lo)
        term.wait_for(lambda _: term.shown()[0] <= lo + 0.01, "the sweep's bottom shown")
        term.enter()
        assert term.proc.wait(60) == 0, term.proc.stderr.read() if term.proc.stderr else ""
    finally:
        if term.proc.poll() is None:
            term.proc.kill()
    assert f"Homing offsets written: r_elbow {EXPECTED['r_elbow']}" in term.out
    assert "calibration of 1 joint(s) written to" in term.out
    written = tomllib.loads(calibration_path(arm.config).read_text())["joints"]["r_elbow"]
    assert written["position_max"] == pytest.approx(hi - 0.05, abs=0.003)
    assert written["homing_offset"] == EXPECTED["r_elbow"]
    servo = arm.servos["r_elbow"]
    servo.power_cycle()
    assert servo.position_offset == EXPECTED["r_elbow"]
