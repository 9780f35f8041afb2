"""``hubotd twin`` as its own process, driven by the real drivers over its pty and slcan links.

This is the cross-process path a daemon takes against the twin: nothing is shared but the
devices named in the endpoints file.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from hubotd.drivers.base import ControlMode, JointConfig, JointLimits, LifecycleState
from hubotd.drivers.cansimple import ODriveBus
from hubotd.drivers.dynamixel import DynamixelBus, DynamixelBusConfig
from hubotd.sim_backend.robot import HUBOT_SERVOS, HUBOT_WHEELS, EmulatedRobot, Fault

HUBOTD = str(Path(sys.executable).parent / "hubotd")
ARM = JointLimits(-2.0, 2.0, velocity_max=3.0)
WHEEL = JointLimits(velocity_max=20.0)


def servo_joints() -> list[JointConfig]:
    return [JointConfig(name, i, limits=ARM) for name, i in HUBOT_SERVOS.items()]


def wheel_joints() -> list[JointConfig]:
    return [
        JointConfig(name, n, mode=ControlMode.VELOCITY, limits=WHEEL)
        for name, n in HUBOT_WHEELS.items()
    ]


def start_twin(
    tmp_path: Path, *extra: str, link: str = "pty"
) -> tuple[subprocess.Popen[str], dict[str, object]]:
    endpoints = tmp_path / "endpoints.json"
    log = tmp_path / "twin.log"
    with log.open("w") as log_file:  # the child keeps its own copy of the descriptor
        proc = subprocess.Popen(
            [
                HUBOTD,
                "twin",
                "--physics",
                "none",
                "--link",
                link,
                "--endpoints",
                str(endpoints),
                *extra,
            ],
            # A file, not a pipe: nobody drains a pipe while the twin runs, and a full one would
            # stall it.
            stdout=log_file,
            stderr=subprocess.STDOUT,
            text=True,
        )
    deadline = time.monotonic() + 20
    while not endpoints.exists():
        if proc.poll() is not None or time.monotonic() > deadline:
            out = log.read_text()
            proc.kill()
            pytest.fail(f"hubotd twin did not write {endpoints}: {out}")
        time.sleep(0.05)
    return proc, json.loads(endpoints.read_text())


@pytest.fixture
def twin(tmp_path: Path) -> Iterator[tuple[subprocess.Popen[str], dict[str, object], Path]]:
    proc, endpoints = start_twin(tmp_path)
    try:
        yield proc, endpoints, tmp_path / "endpoints.json"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)


def test_endpoints_file_has_the_documented_shape(
    twin: tuple[subprocess.Popen[str], dict[str, object], Path],
) -> None:
    proc, endpoints, _ = twin
    assert endpoints["pid"] == proc.pid
    serial_ep = endpoints["serial"]
    can_ep = endpoints["can"]
    assert isinstance(serial_ep, dict) and isinstance(can_ep, dict)
    assert os.path.exists(serial_ep["dxl"])
    assert can_ep["can"]["interface"] == "slcan"
    assert os.path.exists(can_ep["can"]["channel"])
    assert can_ep["can"]["bitrate"] == 1_000_000


def test_drivers_run_the_whole_robot_across_processes(
    twin: tuple[subprocess.Popen[str], dict[str, object], Path],
) -> None:
    proc, endpoints, path = twin
    serial_ep, can_ep = endpoints["serial"], endpoints["can"]
    assert isinstance(serial_ep, dict) and isinstance(can_ep, dict)
    dxl = DynamixelBus("dxl", servo_joints(), DynamixelBusConfig(port=serial_ep["dxl"]))
    wheels = ODriveBus("can", wheel_joints(), can_kwargs={**can_ep["can"], "sleep_after_open": 0})
    try:
        assert dxl.configure() and dxl.activate(), dxl.last_error
        assert wheels.configure() and wheels.activate(), wheels.last_error
        assert set(dxl.read()) == set(HUBOT_SERVOS)
        t0 = time.monotonic()
        start = wheels.read()["wheel_left"].position
        while time.monotonic() - t0 < 1.0:
            dxl.read()
            dxl.write({"r_elbow": 0.8, "head_pan": -0.5})
            wheels.read()
            wheels.write({"wheel_left": 5.0, "wheel_right": -5.0})
            time.sleep(0.01)
        s = dxl.read()
        assert s["r_elbow"].position == pytest.approx(0.8, abs=0.02)
        assert s["head_pan"].position == pytest.approx(-0.5, abs=0.02)
        w = wheels.read()
        assert w["wheel_left"].ok and w["wheel_left"].velocity == pytest.approx(5.0, abs=0.5)
        assert w["wheel_right"].velocity == pytest.approx(-5.0, abs=0.5)
        # about v·t minus the ramp (20 rad/s² → 0.25 s to reach 5 rad/s)
        assert 3.0 < w["wheel_left"].position - start < 6.0
    finally:
        dxl.shutdown()
        wheels.shutdown()
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(10) == 0
    assert not path.exists()  # the twin removes its endpoints file on the way out


def test_faults_injected_from_the_command_line(tmp_path: Path) -> None:
    proc, endpoints = start_twin(
        tmp_path, "--fault", "silent:3@0.6", "--fault", "heartbeat-stop:1@0.6"
    )
    serial_ep, can_ep = endpoints["serial"], endpoints["can"]
    assert isinstance(serial_ep, dict) and isinstance(can_ep, dict)
    dxl = DynamixelBus(
        "dxl", servo_joints(), DynamixelBusConfig(port=serial_ep["dxl"], fault_after=3)
    )
    wheels = ODriveBus("can", wheel_joints(), can_kwargs={**can_ep["can"], "sleep_after_open": 0})
    try:
        assert dxl.configure() and dxl.activate(), dxl.last_error
        assert wheels.configure() and wheels.activate(), wheels.last_error
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline:
            s, w = dxl.read(), wheels.read()
            wheels.write({"wheel_left": 1.0, "wheel_right": 1.0})
            if s["r_shoulder_yaw"].fault and w["wheel_right"].fault:
                break
            time.sleep(0.02)
        assert "no response" in s["r_shoulder_yaw"].fault
        assert w["wheel_right"].fault == "heartbeat lost"
        assert s["r_elbow"].ok and w["wheel_left"].ok  # the others keep working
    finally:
        dxl.shutdown()
        wheels.shutdown()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(10) == 0


def test_bad_fault_spec_is_a_usage_error(tmp_path: Path) -> None:
    out = subprocess.run(
        [HUBOTD, "twin", "--endpoints", str(tmp_path / "e.json"), "--fault", "silent:99"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert out.returncode == 2
    # The twin has servos 1-12: a fault on another is refused before anything starts.
    assert "servo 99 is not in this twin (its servos: 1, 2, 3" in out.stderr


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("melt:1", "unknown fault kind"),
        ("hw-error:3:rust", "expected one of"),
        ("corrupt:1.5", "outside 0..1"),
        ("axis-error:1:bad_luck", "axis error 'bad_luck'"),
        ("silent:3@soon", "not a number"),
        ("silent:300", "expected 0..252"),
    ],
)
def test_fault_grammar_errors_name_the_problem(spec: str, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        Fault.parse(spec)


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("unplug:usb", "expected a bus of this twin: dxl or can"),
        ("unplug:dxl", "needs a pty link"),
        ("heartbeat-stop:5", "no ODrive node 5"),
        ("slcan-garbage", "needs the pty link"),
    ],
)
def test_a_fault_on_what_the_twin_lacks_is_refused_naming_what_it_has(
    spec: str, message: str
) -> None:
    robot = EmulatedRobot(link="memory")  # Hubot's layout: dxl and can, ODrive nodes 0 and 1
    with pytest.raises(ValueError, match=message):
        robot.check(Fault.parse(spec))


def test_in_process_robot_with_memory_links() -> None:
    with EmulatedRobot(link="memory") as robot:
        dxl = DynamixelBus(
            "dxl", servo_joints(), DynamixelBusConfig(port="memory"), port=robot.serial_port
        )
        wheels = ODriveBus("can", wheel_joints(), can_kwargs=robot.can_kwargs)
        try:
            assert dxl.configure() and dxl.activate(), dxl.last_error
            assert wheels.configure() and wheels.activate(), wheels.last_error
            robot.apply(Fault.parse("hw-error:9:overheating"))
            deadline = time.monotonic() + 2
            while time.monotonic() < deadline and not dxl.read()["head_pan"].fault:
                time.sleep(0.01)
            assert dxl.states()["head_pan"].fault == "hardware error: OVERHEATING"
            assert math.isfinite(wheels.read()["wheel_left"].position)
            assert dxl.state is LifecycleState.ACTIVE
        finally:
            dxl.shutdown()
            wheels.shutdown()


@pytest.mark.vcan
def test_twin_on_vcan0(tmp_path: Path) -> None:
    proc, endpoints = start_twin(tmp_path, link="vcan")
    can_ep = endpoints["can"]
    assert isinstance(can_ep, dict)
    assert can_ep["can"] == {"interface": "socketcan", "channel": "vcan0", "bitrate": 1_000_000}
    wheels = ODriveBus(
        "can", wheel_joints(), can_kwargs={"interface": "socketcan", "channel": "vcan0"}
    )
    try:
        assert wheels.configure() and wheels.activate(), wheels.last_error
        assert all(s.ok for s in wheels.read().values())
    finally:
        wheels.shutdown()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(10) == 0
