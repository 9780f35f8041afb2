"""The PyBullet twin behind the emulated controllers, driven through the real drivers."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator

import numpy as np
import pybullet as p
import pytest

from hubotd.drivers.base import ControlMode, JointConfig, JointLimits
from hubotd.drivers.cansimple import ODriveBus
from hubotd.drivers.dynamixel import DynamixelBus, DynamixelBusConfig
from hubotd.sim_backend.robot import HUBOT_SERVOS, HUBOT_WHEELS, EmulatedRobot, build_robot

PERIOD = 0.01
ARM = JointLimits(-0.8, 2.4, velocity_max=2.0)
WHEEL = JointLimits(velocity_max=20.0)
WHEEL_RADIUS = 0.08  # the URDF's


def servo_joints() -> list[JointConfig]:
    return [JointConfig(n, i, limits=ARM) for n, i in HUBOT_SERVOS.items()]


def wheel_joints() -> list[JointConfig]:
    return [
        JointConfig(n, i, mode=ControlMode.VELOCITY, limits=WHEEL) for n, i in HUBOT_WHEELS.items()
    ]


def dxl_bus(robot: EmulatedRobot) -> DynamixelBus:
    if robot.link == "memory":
        return DynamixelBus(
            "dxl", servo_joints(), DynamixelBusConfig(port="memory"), port=robot.serial_port
        )
    return DynamixelBus("dxl", servo_joints(), DynamixelBusConfig(port=robot.serial_path))


@pytest.fixture
def pty_robot() -> Iterator[EmulatedRobot]:
    robot = build_robot(link="pty", physics="pybullet", clock="lockstep", period=PERIOD).start()
    try:
        yield robot
    finally:
        robot.stop()


def true_joint(robot: EmulatedRobot, name: str) -> float:
    world = robot.world
    assert world is not None
    with world.lock:
        return float(
            p.getJointState(world.robot, world.joint_index[name], physicsClientId=world.client)[0]
        )


def test_goal_over_a_pty_moves_the_simulated_joint_in_the_expected_time(
    pty_robot: EmulatedRobot,
) -> None:
    bus = dxl_bus(pty_robot)
    try:
        assert bus.configure() and bus.activate(), bus.last_error
        goal, vmax = 1.0, ARM.velocity_max
        world = pty_robot.world
        assert world is not None
        t_arrive = None
        t0 = world.sim_time
        for _ in range(200):  # about 2 s of simulated time, a control period per cycle
            states = bus.read()
            bus.write({"r_elbow": goal})
            if t_arrive is None and abs(true_joint(pty_robot, "r_elbow") - goal) < math.radians(1):
                # The twin's own clock: a read the driver retried on a loaded machine steps it
                # once more, so counting cycles would undercount the simulated time.
                t_arrive = world.sim_time - t0
        # The profile is capped at the joint's velocity limit (2 rad/s) with a fast ramp: about
        # goal / vmax, never faster.
        assert t_arrive is not None, "the joint never got within 1° of its goal"
        assert goal / vmax - 0.02 <= t_arrive <= goal / vmax + 0.25
        assert states["r_elbow"].position == pytest.approx(goal, abs=math.radians(1))
        # the other joints held still
        assert abs(true_joint(pty_robot, "l_elbow")) < math.radians(1)
        assert abs(states["r_elbow"].effort) > 0.0  # current is read back from the simulation
    finally:
        bus.shutdown()


def test_wheels_over_slcan_drive_the_base_forward(pty_robot: EmulatedRobot) -> None:
    dxl = dxl_bus(pty_robot)
    wheels = ODriveBus("can", wheel_joints(), can_kwargs=pty_robot.can_kwargs)
    world = pty_robot.world
    assert world is not None
    try:
        assert dxl.configure() and dxl.activate(), dxl.last_error
        assert wheels.configure() and wheels.activate(), wheels.last_error
        x0, y0, _ = world.base_pose()
        start = wheels.read()
        omega, cycles = 5.0, 200  # rad/s for about 2 s of simulated time
        t0 = world.sim_time
        for _ in range(cycles):
            dxl.read()  # the control cycle: advances the lockstep clock by one period
            wheels.read()
            wheels.write({"wheel_left": omega, "wheel_right": omega})
        x, y, yaw = world.base_pose()
        elapsed = world.sim_time - t0  # a read the driver retried steps the clock once more
        # v = ω·r once the 20 rad/s² ramp (0.25 s) is done: 0.8 m, less at most half the ramp's
        # share. The slcan frames reach the emulated drives on the twin's CAN thread, not in the
        # lockstep cycle, so how many cycles the ramp spans depends on the machine's load: the
        # bound allows anything from the whole ramp to none of it (0.05 m of wheel slip either
        # side), which still tells a base driven at ω from one that is not.
        full = omega * WHEEL_RADIUS * elapsed
        ramped = omega * WHEEL_RADIUS * (elapsed - 0.5 * omega / 20.0)
        assert ramped - 0.05 <= x - x0 <= full + 0.05, (x - x0, ramped, full)
        # Straight ahead. The two wheels' commands cross the slcan pty as separate frames, and
        # on a busy machine one can land a lockstep period after the other: a degree or two of
        # yaw is that, not a steering fault (which would be tens of degrees over 0.8 m).
        assert abs(y - y0) < 0.05 and abs(yaw) < 0.05
        # Odometry follows: the encoder estimates come over slcan on the pty, so on a busy
        # machine the latest one read can trail the simulation by a few hundred ms. Bring the
        # base to rest, then wait (in real time, the simulation standing still) until the
        # reading stops changing, and compare where the wheel says it is with where it is.
        for _ in range(100):
            dxl.read()
            wheels.read()
            wheels.write({"wheel_left": 0.0, "wheel_right": 0.0})
        x_rest = world.base_pose()[0]
        deadline, previous = time.monotonic() + 30.0, math.nan
        while True:
            position = wheels.read()["wheel_left"].position
            if abs(position - previous) < 1e-9:
                break
            assert time.monotonic() < deadline, "the wheel's encoder reading never settled"
            previous = position
            time.sleep(0.1)
        turned = position - start["wheel_left"].position
        assert turned * WHEEL_RADIUS == pytest.approx(x_rest - x0, abs=0.05)
    finally:
        wheels.shutdown()
        dxl.shutdown()


def _lockstep_run() -> tuple[np.ndarray, tuple[float, float, float]]:
    robot = build_robot(link="memory", physics="pybullet", clock="lockstep", period=PERIOD).start()
    bus = dxl_bus(robot)
    try:
        assert bus.configure() and bus.activate(), bus.last_error
        path = []
        for k in range(120):
            bus.read()
            bus.write(
                {
                    "r_shoulder_pitch": 0.8 * math.sin(0.05 * k),
                    "r_elbow": 0.5 + 0.3 * math.cos(0.07 * k),
                }
            )
            path.append([true_joint(robot, n) for n in ("r_shoulder_pitch", "r_elbow", "head_pan")])
        assert robot.world is not None
        return np.array(path), robot.world.base_pose()
    finally:
        bus.shutdown()
        robot.stop()


def test_lockstep_runs_are_deterministic() -> None:
    path_a, pose_a = _lockstep_run()
    path_b, pose_b = _lockstep_run()
    assert np.abs(path_a[-1, 0]) > 0.1  # it really moved
    assert np.array_equal(path_a, path_b)  # bit for bit
    assert pose_a == pose_b
