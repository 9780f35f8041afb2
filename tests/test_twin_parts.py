"""Part of the twin: only some servos on the bus, without the ODrives (the handover experiment's
``--twin arm``), and the configuration cut down to the joints it carries."""

from __future__ import annotations

import threading

import pytest

from hubotd.app import App, AppConfig, TwinOptions
from hubotd.config.loader import load_config
from hubotd.config.schema import sim_config_path
from hubotd.drivers.dynamixel import DynamixelBus
from hubotd.drivers.errors import ConfigError
from hubotd.protocol import dynamixel as dx
from hubotd.service.daemon import SetTwist
from hubotd.sim_backend.robot import HUBOT_SERVOS, Fault, build_robot

ARM = ("r_shoulder_pitch", "r_shoulder_roll", "r_shoulder_yaw", "r_elbow")


def test_a_partial_twin_answers_for_its_servos_only_and_has_no_odrives() -> None:
    robot = build_robot(
        link="memory", physics="none", clock="lockstep", period=0.02, servos=ARM, wheels=False
    ).start()
    try:
        config = load_config(sim_config_path())
        arm = config.only_joints(ARM)
        bus = DynamixelBus(
            "dxl", arm.joint_configs("dxl"), arm.dynamixel_settings("dxl"), port=robot.serial_port
        )
        bus.configure()  # opens the port and finds every configured servo
        assert sorted(bus.scan()) == sorted(HUBOT_SERVOS[n] for n in ARM)
        bus.shutdown()
        # A broadcast ping: the four arm servos answer, nobody else (the others are unplugged).
        assert robot.dxl_bus is not None
        replies = robot.dxl_bus.process(dx.Ping(dx.BROADCAST_ID).to_packet().encode())
        answered = [p.id for r in replies for p in dx.PacketParser().feed(r)]
        assert sorted(answered) == sorted(HUBOT_SERVOS[n] for n in ARM)
        whole = DynamixelBus(
            "dxl", config.joint_configs("dxl"), config.dynamixel_settings("dxl"),
            port=robot.serial_port,
        )  # fmt: skip
        assert whole.configure() is False  # the left arm, head and grippers are unplugged
        assert "id 5 (l_shoulder_pitch) missing" in whole.last_error
        assert robot.axes == {}
        left_pitch = HUBOT_SERVOS["l_shoulder_pitch"]
        with pytest.raises(ValueError, match=f"servo {left_pitch} is not in this twin"):
            robot.apply(Fault("silent", (str(left_pitch),)))
        with pytest.raises(ValueError, match="no ODrive node 0"):
            robot.apply(Fault("heartbeat-stop", ("0",)))
    finally:
        robot.stop()


def _drive_the_base(cycles: int) -> tuple[dict[str, float], set[str]]:
    """The whole lockstep twin under the daemon, the base driven forward: (wheel positions
    after ``cycles`` cycles, the names of the threads that ran meanwhile beyond the test's)."""
    before = {t.name for t in threading.enumerate()}
    config = load_config(sim_config_path())
    app = App(AppConfig(config, twin=TwinOptions(physics="none"), rate_hz=50, paced=False)).open()
    daemon = app.daemon_
    try:
        app.start_buses()
        daemon.submit(SetTwist(0.2, 0.3))
        seen: set[str] = set()
        for _ in range(cycles):
            daemon.cycle()
            seen |= {t.name for t in threading.enumerate()} - before
        states = {n: s for b in daemon.buses for n, s in b.states().items()}
        assert not states["wheel_left"].stale and not states["wheel_left"].fault
        assert daemon.odometry.x > 0.0  # the base went forward: the ODrives took the goals
        return {n: daemon.positions[n] for n in ("wheel_left", "wheel_right")}, seen
    finally:
        app.close()


def test_the_whole_lockstep_twin_runs_no_thread_and_repeats_its_wheels_to_the_bit() -> None:
    first, threads = _drive_the_base(60)
    # The Dynamixel bus is served in the daemon's thread and the CAN link delivers frames as
    # they are sent: no emulator thread, no CAN reader thread, nothing that timing could reorder.
    assert threads == set(), threads
    second, _ = _drive_the_base(60)
    assert first == second  # the same cycles, the same simulated wheel motion, to the bit
    assert first["wheel_left"] != 0.0


def test_unknown_servo_names_are_refused_with_the_known_ones() -> None:
    with pytest.raises(ValueError, match="servos r_wrist: this twin's servos are r_shoulder_pitch"):
        build_robot(physics="none", servos=("r_elbow", "r_wrist"))


def test_a_config_cut_to_some_joints_keeps_only_their_buses() -> None:
    config = load_config(sim_config_path())
    arm = config.only_joints(ARM)
    assert list(arm.joints) == list(ARM)
    assert list(arm.buses) == ["dxl"]  # the CAN bus carries none of them
    assert [j.name for j in arm.joint_configs("dxl")] == list(ARM)
    assert arm.control == config.control and arm.learning == config.learning
    with pytest.raises(ConfigError, match="no joint r_wrist; the joints are r_shoulder_pitch"):
        config.only_joints(("r_elbow", "r_wrist"))
