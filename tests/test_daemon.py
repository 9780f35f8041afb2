"""The daemon's control loop against the in-process twin (PyBullet, lockstep), through the
real drivers: motion, e-stop, a faulted part, reset, park and the stop policies."""

from __future__ import annotations

import math
from collections.abc import Iterator

import pytest

from hubotd.drivers.base import ControlMode, JointConfig, JointLimits, LifecycleState
from hubotd.drivers.cansimple import ODriveBus
from hubotd.drivers.dynamixel import DynamixelBus, DynamixelBusConfig
from hubotd.service.daemon import (
    BaseGeometry,
    Daemon,
    DaemonState,
    Estop,
    MoveJoints,
    Reset,
    SetTwist,
)
from hubotd.sim_backend.robot import HUBOT_SERVOS, HUBOT_WHEELS, EmulatedRobot, Fault, build_robot

PERIOD = 0.01
#: Hubot's parts, as config/sim.toml names them: the daemon takes the robot as data.
PARTS = {
    "right_arm": ("r_shoulder_pitch", "r_shoulder_roll", "r_shoulder_yaw", "r_elbow"),
    "left_arm": ("l_shoulder_pitch", "l_shoulder_roll", "l_shoulder_yaw", "l_elbow"),
    "grippers": ("r_gripper", "l_gripper"),
    "head": ("head_pan", "head_tilt"),
    "base": ("wheel_left", "wheel_right"),
}
BASE = BaseGeometry(wheels=("wheel_left", "wheel_right"))


def make(robot: EmulatedRobot, **kw: object) -> Daemon:
    arm = JointLimits(-0.8, 2.4, velocity_max=2.0)
    servos = [JointConfig(n, i, limits=arm, safe_position=0.0) for n, i in HUBOT_SERVOS.items()]
    wheels = [
        JointConfig(n, i, mode=ControlMode.VELOCITY, limits=JointLimits(velocity_max=20.0))
        for n, i in HUBOT_WHEELS.items()
    ]
    dxl = DynamixelBus(
        "dxl", servos, DynamixelBusConfig(port="memory", fault_after=3), port=robot.serial_port
    )
    can = ODriveBus("can", wheels, can_kwargs=robot.can_kwargs)
    return Daemon(
        [dxl, can],
        rate_hz=1 / PERIOD,
        paced=False,
        parts=PARTS,
        base=BASE,
        **kw,  # type: ignore[arg-type]
    )


@pytest.fixture
def robot() -> Iterator[EmulatedRobot]:
    r = build_robot(link="memory", physics="pybullet", clock="lockstep", period=PERIOD).start()
    try:
        yield r
    finally:
        r.stop()


def run(daemon: Daemon, seconds: float) -> None:
    for _ in range(round(seconds / PERIOD)):
        daemon.cycle()


def test_moves_a_joint_through_a_trajectory(robot: EmulatedRobot) -> None:
    d = make(robot)
    d.startup()
    try:
        assert d.state is DaemonState.RUNNING
        d.submit(MoveJoints(({"r_elbow": 0.6, "r_shoulder_pitch": 0.5}, {"r_elbow": 1.2})))
        run(d, 3.0)
        assert d.positions["r_elbow"] == pytest.approx(1.2, abs=0.02)
        assert d.positions["r_shoulder_pitch"] == pytest.approx(0.5, abs=0.02)
        assert d.health.faults == {}
    finally:
        d.shutdown()


def test_estop_holds_and_reset_resumes(robot: EmulatedRobot) -> None:
    d = make(robot)
    d.startup()
    try:
        d.submit(MoveJoints(({"r_elbow": 2.0},)))
        run(d, 0.4)
        moving = d.positions["r_elbow"]
        assert 0.1 < moving < 1.9
        d.submit(Estop())
        run(d, 0.05)  # within a few periods the goals are cut
        held = d.positions["r_elbow"]
        run(d, 1.0)
        assert d.state is DaemonState.ESTOPPED
        assert d.positions["r_elbow"] == pytest.approx(held, abs=0.03)  # holds, no drift on
        d.submit(MoveJoints(({"r_elbow": 0.0},)))  # ignored while e-stopped
        run(d, 0.5)
        assert d.positions["r_elbow"] == pytest.approx(held, abs=0.03)
        d.submit(Reset())
        d.submit(MoveJoints(({"r_elbow": 0.3},)))
        run(d, 2.0)
        assert d.state is DaemonState.RUNNING
        assert d.positions["r_elbow"] == pytest.approx(0.3, abs=0.02)
    finally:
        d.shutdown()


def test_a_faulted_joint_stops_its_part_and_the_rest_goes_on(robot: EmulatedRobot) -> None:
    d = make(robot)
    d.startup()
    try:
        robot.apply(Fault.parse("silent:3"))  # r_shoulder_yaw
        d.submit(MoveJoints(({"r_elbow": 1.0, "l_elbow": 1.0},)))
        run(d, 2.0)
        assert "right_arm" in d.health.stopped_parts
        assert "no response" in d.health.faults["r_shoulder_yaw"]
        assert d.positions["l_elbow"] == pytest.approx(1.0, abs=0.02)  # the other arm moved
        assert d.positions["r_elbow"] < 0.5  # the right arm stopped where it was
    finally:
        d.shutdown()


def test_base_twist_drives_the_wheels(robot: EmulatedRobot) -> None:
    d = make(robot)
    d.startup()
    world = robot.world
    assert world is not None
    try:
        x0 = world.base_pose()[0]
        d.submit(SetTwist(0.3, 0.0))
        run(d, 2.0)
        assert world.base_pose()[0] - x0 == pytest.approx(0.3 * 2.0, abs=0.15)
        d.submit(Estop())
        run(d, 0.5)
        assert abs(d.wheel_goals[0]) == 0.0
    finally:
        d.shutdown()


@pytest.mark.parametrize("policy", ["park_then_torque_off", "hold"])
def test_stop_parks_at_the_safe_pose_then_applies_the_policy(
    robot: EmulatedRobot, policy: str
) -> None:
    d = make(robot, stop_policy=policy)
    d.startup()
    d.submit(MoveJoints(({"r_elbow": 1.0, "head_pan": 0.4},)))
    run(d, 1.5)
    d.request_stop()
    d.run()  # the stop was requested already: park, then shut down
    assert d.state is DaemonState.STOPPED
    assert all(b.state is LifecycleState.FINALIZED for b in d.buses)
    servo = robot.servos["r_elbow"]
    angle = servo.actuator.state().position
    assert abs(angle) < math.radians(3)  # parked at the safe pose
    assert servo.torque_enabled is (policy == "hold")
    assert servo.peek("Bus_Watchdog") == 0 or policy != "hold"


def test_second_stop_request_forces_torque_off_without_parking(robot: EmulatedRobot) -> None:
    d = make(robot, stop_policy="hold")
    d.startup()
    d.submit(MoveJoints(({"r_elbow": 1.0},)))
    run(d, 1.5)
    d.request_stop()
    d.request_stop()
    d.run()
    servo = robot.servos["r_elbow"]
    assert not servo.torque_enabled
    assert servo.actuator.state().position > 0.5  # it did not park first


def test_estop_with_the_torque_off_policy_cuts_power_and_reset_restores_it(
    robot: EmulatedRobot,
) -> None:
    d = make(robot, estop_policy="torque_off")
    d.startup()
    try:
        d.submit(Estop())
        run(d, 0.05)
        assert not robot.servos["r_elbow"].torque_enabled
        assert all(b.state is LifecycleState.INACTIVE for b in d.buses)
        d.submit(Reset())
        d.submit(MoveJoints(({"r_elbow": 0.4},)))
        run(d, 1.5)
        assert robot.servos["r_elbow"].torque_enabled
        assert d.positions["r_elbow"] == pytest.approx(0.4, abs=0.02)
    finally:
        d.shutdown()
