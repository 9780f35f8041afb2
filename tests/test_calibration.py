"""``hubotd motors calibrate`` (issue 19, item 2): the procedure over a real pty against the
emulated XM430s, with a scripted person who moves the twin's shafts by hand.

The person is the only stand-in: the bus driver, the packets, the servos' EEPROM and the
calibration file are real. The twin's shafts are set where a person would hold them (torque is
off, so nothing resists), as a hand would turn a real horn.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hubotd.config import load_config
from hubotd.config.loader import HOMING_OFFSET_MAX, ConfigFileError, calibration_path
from hubotd.config.motors import dynamixel_bus, write_calibration
from hubotd.drivers.dynamixel_calibration import CalibrationError, calibrate, homing_offset
from hubotd.planning.kinematics import parse_joints
from hubotd.sim_backend.robot import EmulatedRobot, build_robot

ARM = ("r_shoulder_pitch", "r_shoulder_roll", "r_shoulder_yaw", "r_elbow")
URDF = {j.name: (j.lower, j.upper) for j in parse_joints().values() if j.movable}
#: Where each horn sits at the zero pose, off the servo's own zero (rad): a real arm's horns are
#: never mounted at exactly 2048.
MOUNTING = {"r_shoulder_pitch": 0.3, "r_shoulder_roll": -0.7, "r_shoulder_yaw": 1.1,
            "r_elbow": -0.2}  # fmt: skip


class ScriptedPerson:
    """Holds the zero pose at ``wait``; at ``done`` sweeps the current joint, step by step,
    over ``sweep[name]`` (joint rad) before it confirms."""

    def __init__(self, robot: EmulatedRobot, sweep: dict[str, tuple[float, float]]) -> None:
        self.robot = robot
        self.sweep = sweep
        self.said: list[str] = []
        self._path: list[float] = []
        self._joint: str | None = None

    def _shaft(self, name: str, joint_rad: float) -> None:
        # Joint angle → the shaft's angle: the horn's mounting plus the joint (direction 1).
        servo = self.robot.servos[name]
        servo.actuator.set_position(MOUNTING[name] + joint_rad)  # type: ignore[attr-defined]

    def say(self, text: str) -> None:
        self.said.append(text)
        for name in ARM:
            if text.startswith(f"Move {name} "):
                self._joint = name
                lo, hi = self.sweep[name]
                self._path = list(np.linspace(0.0, lo, 5)) + list(np.linspace(lo, hi, 20))

    def show(self, text: str) -> None:
        self.said.append(text)

    def wait(self) -> None:  # the zero pose: every horn at its mounting angle
        for name in ARM:
            self._shaft(name, 0.0)
        time.sleep(0.1)  # a person holds the pose a moment before pressing Enter

    def done(self) -> bool:
        assert self._joint is not None
        if not self._path:
            self._shaft(self._joint, 0.0)  # and back to rest
            return True
        self._shaft(self._joint, self._path.pop(0))
        return False


@pytest.fixture
def twin(tmp_path: Path) -> Iterator[tuple[EmulatedRobot, Path]]:
    """The arm's four emulated servos on a pty, and a configuration that names that pty."""
    robot = build_robot(link="pty", physics="none", clock="realtime", servos=ARM, wheels=False)
    robot.start()
    port = robot.endpoints()["serial"]["dxl"]
    sim = (Path(__file__).resolve().parents[1] / "config" / "sim.toml").read_text()
    joints = sim[sim.index("[joints.r_shoulder_pitch]") : sim.index("# Left arm")]
    config = tmp_path / "robot.toml"
    config.write_text(
        f'robot_id = "calib"\n\n[buses.dxl]\nkind = "dynamixel"\nport = "{port}"\n'
        f'baudrate = 1_000_000\nmodel = "XM430-W350"\n\n{joints}'
    )
    try:
        yield robot, config
    finally:
        robot.stop()


def _calibrate(robot: EmulatedRobot, config: Path, sweep: dict[str, tuple[float, float]]) -> Any:
    bus = dynamixel_bus(load_config(config))
    bus.configure()
    try:
        person = ScriptedPerson(robot, sweep)
        return calibrate(bus, list(ARM), person, URDF, offset_max=HOMING_OFFSET_MAX), bus
    finally:
        bus.shutdown()


def test_a_calibration_round_trip_homes_the_zero_pose_and_records_the_range(
    twin: tuple[EmulatedRobot, Path],
) -> None:
    robot, config = twin
    # A previous, bad calibration left a huge offset in every servo (LeRobot's overflow case):
    # this one must start from the servos' own positions, not add to it.
    for servo in robot.servos.values():
        servo.poke("Homing_Offset", 900_000)
    sweep = {n: (URDF[n][0] + 0.1, URDF[n][1] - 0.1) for n in ARM}
    results, _bus = _calibrate(robot, config, sweep)
    for r in results:
        # The offset undoes the horn's mounting: 2048 − (2048 + mounting/pulse).
        pulse = 2 * math.pi / 4096
        assert r.homing_offset == pytest.approx(-MOUNTING[r.name] / pulse, abs=1.5), r
        lo, hi = sweep[r.name]
        lo, hi = min(lo, 0.0), max(hi, 0.0)  # the hand starts from the zero pose
        # The margin inside each end, but never past the safe position (0.0 for every arm
        # joint: the elbow's is its straight hard stop).
        assert r.position_min == pytest.approx(min(lo + 0.05, 0.0), abs=0.003)
        assert r.position_max == pytest.approx(max(hi - 0.05, 0.0), abs=0.003)
    path = write_calibration(config, results)
    assert path == calibration_path(config)
    loaded = load_config(config)  # the calibration lies over the configuration's joints
    for r in results:
        j = loaded.joints[r.name].config
        assert (j.homing_offset, j.limits.position_min, j.limits.position_max) == (
            r.homing_offset, r.position_min, r.position_max,
        )  # fmt: skip
    # The daemon's configure writes the same offset back, and the zero pose reads 0 rad.
    for servo in robot.servos.values():
        servo.poke("Homing_Offset", 0)
    bus = dynamixel_bus(loaded)
    bus.configure()
    try:
        positions = bus.read()
        for name in ARM:
            assert abs(positions[name].position) < 0.003, (name, positions[name])
    finally:
        bus.shutdown()
    # Calibrating again gives the same offsets (never a sum), and the old file is kept.
    again, _ = _calibrate(robot, config, sweep)
    assert [r.homing_offset for r in again] == [r.homing_offset for r in results]
    write_calibration(config, again)
    assert path.with_name(path.name + ".bak").exists()


def test_a_range_wider_than_the_urdfs_is_refused(twin: tuple[EmulatedRobot, Path]) -> None:
    robot, config = twin
    sweep = {n: (URDF[n][0] + 0.1, URDF[n][1] - 0.1) for n in ARM}
    sweep["r_shoulder_pitch"] = (URDF["r_shoulder_pitch"][0] - 0.4, 1.0)  # past the URDF
    with pytest.raises(CalibrationError, match="wider than the URDF"):
        _calibrate(robot, config, sweep)
    assert not calibration_path(config).exists()  # nothing written


def test_a_joint_barely_moved_is_refused(twin: tuple[EmulatedRobot, Path]) -> None:
    robot, config = twin
    sweep = {n: (URDF[n][0] + 0.1, URDF[n][1] - 0.1) for n in ARM}
    sweep["r_shoulder_pitch"] = (0.0, 0.05)
    with pytest.raises(CalibrationError, match="moved only"):
        _calibrate(robot, config, sweep)


def test_an_offset_beyond_the_xm430s_range_is_refused() -> None:
    assert homing_offset(2148, 2048, "j", HOMING_OFFSET_MAX) == -100
    with pytest.raises(CalibrationError, match="reboot it"):
        homing_offset(2048 + HOMING_OFFSET_MAX + 1, 2048, "j", HOMING_OFFSET_MAX)


def test_a_calibration_file_may_set_only_calibration_keys(tmp_path: Path) -> None:
    sim = (Path(__file__).resolve().parents[1] / "config" / "sim.toml").read_text()
    config = tmp_path / "sim.toml"
    config.write_text(sim)
    calibration_path(config).write_text("[joints.r_elbow]\nid = 9\n")
    with pytest.raises(ConfigFileError, match="cannot be calibrated"):
        load_config(config)
    calibration_path(config).write_text("[joints.r_elbow]\nposition_max = 3.0\n")
    with pytest.raises(ConfigFileError, match="position_max"):  # wider than the URDF's 2.4
        load_config(config)
    calibration_path(config).write_text("[joints.r_knee]\nposition_max = 1.0\n")
    with pytest.raises(ConfigFileError, match="not a joint"):
        load_config(config)
