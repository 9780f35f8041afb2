"""The twin built from a configuration: Hubot with its arms and head on Feetech STS3215 servos
(``config/hubot-sts.toml``) runs under ``hubotd run --sim`` and as ``hubotd twin --config``,
through the same daemon, drivers and API as the Dynamixel robot; Feetech's own SDK talks to the
twin's pty as it would to real servos; faults act on an STS3215 as that servo shows them; and
the default twin is the shipped ``config/sim.toml``, wired the same way.
"""

from __future__ import annotations

import json
import math
import signal
import threading
import time
from pathlib import Path
from typing import Any

import pytest
import scservo_sdk as scs
import zenoh
from support import REPO, client, free_endpoint, get, start, start_daemon, stop, twin

from hubotd.config import load_config
from hubotd.config.buses import build_buses, twin_layout
from hubotd.protocol.feetech_table import STS3215
from hubotd.sim_backend.layout import HUBOT_LAYOUT, TwinBus
from hubotd.sim_backend.physics import ManualClock
from hubotd.sim_backend.robot import EmulatedRobot, Fault

STS_CONFIG = REPO / "config" / "hubot-sts.toml"
SIM_CONFIG = REPO / "config" / "sim.toml"
#: Tries of one SDK exchange whose reply was lost: the twin is another process, but a loaded
#: machine can still delay its answer past the SDK's ~34 ms packet timeout.
SDK_TRIES = 5


def sts_layout() -> tuple[TwinBus, ...]:
    return twin_layout(load_config(STS_CONFIG))


def test_the_default_twin_is_the_shipped_sim_config() -> None:
    assert twin_layout(load_config(SIM_CONFIG)) == HUBOT_LAYOUT


def test_hubot_sts_puts_twelve_sts3215_on_one_bus_and_the_base_on_can() -> None:
    sts, base = sts_layout()
    assert (sts.name, sts.kind, sts.rate) == ("sts", "feetech", 1_000_000)
    assert sorted(sts.devices.values()) == list(range(1, 13))
    assert dict(sts.devices) == dict(HUBOT_LAYOUT[0].devices)  # the same joints, the same ids
    assert (base.name, base.kind, dict(base.devices)) == (
        "can",
        "cansimple",
        dict(HUBOT_LAYOUT[1].devices),
    )


def test_a_lockstep_sts_twin_advances_one_period_per_feedback_sync_read() -> None:
    config = load_config(STS_CONFIG)
    clock = ManualClock()
    robot = EmulatedRobot(link="memory", clock=clock, lockstep_period=0.01, layout=sts_layout())
    with robot:
        buses = {b.name: b for b in build_buses(config, robot)}
        sts = buses["sts"]
        try:
            assert sts.configure() and sts.activate(), sts.last_error
            before = clock.now()
            for _ in range(5):
                states = sts.read()
            assert clock.now() == pytest.approx(before + 0.05)
            assert all(s.ok for s in states.values()), states
        finally:
            sts.shutdown()


def test_faults_act_on_an_sts3215_as_it_shows_them() -> None:
    robot = EmulatedRobot(link="memory", layout=sts_layout())
    elbow = robot.servos["r_elbow"]
    robot.apply(Fault.parse("hw-error:4:overload"))
    assert elbow.overload  # the blocked horn: the OVERLOAD bit, then the protection
    robot.apply(Fault.parse("undervoltage:4"))
    assert elbow.voltage == pytest.approx(3.5)  # below the 4.0 V Min_Voltage_Limit
    robot.apply(Fault.parse("overheat:4"))
    assert elbow.temperature > STS3215["Max_Temperature_Limit"].initial
    # An STS3215 has no encoder bit: refused in words, nothing applied.
    with pytest.raises(ValueError, match="has no such error; expected overload"):
        robot.apply(Fault.parse("hw-error:4:encoder"))
    with pytest.raises(ValueError, match="servo 40 is not in this twin"):
        robot.check(Fault.parse("silent:40"))


def test_a_twin_without_a_serial_bus_has_no_lockstep_clock() -> None:
    base = (HUBOT_LAYOUT[1],)
    with pytest.raises(ValueError, match="lockstep needs a serial bus"):
        EmulatedRobot(link="memory", clock=ManualClock(), lockstep_period=0.01, layout=base)


def test_a_twin_bus_of_a_kind_without_an_emulator_is_refused() -> None:
    with pytest.raises(ValueError, match="no emulator of kind 'herkulex'"):
        TwinBus("arm", "herkulex", {"r_elbow": 4})
    with pytest.raises(ValueError, match="two devices share an id"):
        TwinBus("arm", "feetech", {"r_elbow": 4, "l_elbow": 4})


def elbow_position(session: zenoh.Session, robot_id: str, timeout: float = 10.0) -> float:
    """The r_elbow position of the next state/joints sample."""
    got: list[float] = []
    ready = threading.Event()

    def on(sample: zenoh.Sample) -> None:
        got.append(json.loads(sample.payload.to_bytes())["joints"]["r_elbow"]["position"])
        ready.set()

    sub = session.declare_subscriber(f"hubot/{robot_id}/state/joints", on)
    try:
        assert ready.wait(timeout), "no state/joints sample"
    finally:
        sub.undeclare()
    return got[-1]


def move_elbow(session: zenoh.Session, robot_id: str, goal: float) -> float:
    """Command r_elbow to ``goal`` in manual mode; where it is once it gets there."""
    assert get(session, f"hubot/{robot_id}/cmd/mode", {"mode": "manual"})["ok"]
    assert get(session, f"hubot/{robot_id}/cmd/joints", {"goals": {"r_elbow": goal}})["ok"]
    deadline = time.monotonic() + 60  # an upper bound for a loaded machine
    position = math.nan
    while time.monotonic() < deadline:
        position = elbow_position(session, robot_id)
        if abs(position - goal) < 0.02:
            break
        time.sleep(0.1)
    return position


def test_hubotd_run_sim_drives_the_sts_robot(tmp_path: Path) -> None:
    daemon = start_daemon(tmp_path, robot_id="sts", config=STS_CONFIG)
    try:
        with daemon.session() as s:
            assert move_elbow(s, "sts", 0.6) == pytest.approx(0.6, abs=0.02), daemon.tail()
        assert "sts (feetech, 12), can (cansimple, 2)" in daemon.text()
        assert stop(daemon.proc) == 0, daemon.tail()
    finally:
        stop(daemon.proc, signal.SIGKILL)


def sdk_try(port: Any, exchange: Any) -> Any:
    """``exchange()`` again while its reply is lost (see :data:`SDK_TRIES`)."""
    for _ in range(SDK_TRIES):
        out = exchange()
        if out[-2] not in (scs.COMM_RX_TIMEOUT, scs.COMM_RX_CORRUPT):
            return out
        port.ser.reset_input_buffer()
    return out


def test_hubotd_twin_config_sts_serves_feetechs_sdk_then_a_daemon(tmp_path: Path) -> None:
    proc, endpoints_file = twin(tmp_path, "--config", str(STS_CONFIG), "--physics", "none")
    try:
        endpoints = json.loads(endpoints_file.read_text())
        assert set(endpoints["serial"]) == {"sts"} and set(endpoints["can"]) == {"can"}
        path = endpoints["serial"]["sts"]
        # Feetech's own SDK, as on a real bus: each servo answers a ping with the STS3215's
        # model number and its position reads back in range.
        port = scs.PortHandler(path)
        assert port.openPort() and port.setBaudRate(1_000_000)
        try:
            handler = scs.PacketHandler(0)
            for servo_id in (1, 4, 12):
                model, result, error = sdk_try(port, lambda i=servo_id: handler.ping(port, i))
                assert (model, result, error) == (STS3215.model_number, scs.COMM_SUCCESS, 0)
            address = STS3215["Present_Position"].address
            value, result, _ = sdk_try(port, lambda: handler.read2ByteTxRx(port, 4, address))
            assert result == scs.COMM_SUCCESS and 0 <= value < 4096
        finally:
            port.closePort()
        # A daemon whose buses point at the twin's endpoints drives it as hardware.
        text = STS_CONFIG.read_text()
        text = text.replace('port = "twin"', f'endpoints_file = "{endpoints_file}"')
        text = text.replace('interface = "twin"', f'endpoints_file = "{endpoints_file}"')
        endpoint = free_endpoint()
        text = text.replace('listen = ["tcp/127.0.0.1:7447"]', f'listen = ["{endpoint}"]')
        config = tmp_path / "robot.toml"
        config.write_text(text)
        daemon = start(["run", "--config", str(config), "--db", str(tmp_path / "k.db")], tmp_path)
        try:
            with client(endpoint) as s:
                deadline = time.monotonic() + 90
                while not list(s.liveliness().get("hubot/hubot/alive", timeout=1.0)):
                    assert daemon.poll() is None and time.monotonic() < deadline
                    time.sleep(0.2)
                assert move_elbow(s, "hubot", 0.5) == pytest.approx(0.5, abs=0.02)
            assert stop(daemon) == 0
        finally:
            stop(daemon, signal.SIGKILL)
    finally:
        assert stop(proc) == 0
