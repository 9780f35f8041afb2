"""``hubotd odrive scan|clear-errors|set-node-id|watchdog`` against a real ``hubotd twin`` process.

The tools open the twin's slcan adapter (a pty) with python-can's real ``slcan`` interface, as
they would a USB-CAN adapter on the robot; the emulated ODrives behind it are nodes 0 and 1
(``config/sim.toml``). One twin serves the module, started with an axis error on node 1 one second
in; every test leaves the nodes where it found them. The tools run in this process through
``hubotd.cli.hubotd.main`` (the console script's own entry), and once as the installed script.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import pytest

from hubotd.cli.hubotd import main
from hubotd.drivers.base import ControlMode, JointConfig, JointLimits
from hubotd.drivers.cansimple import ODriveBus
from hubotd.protocol import cansimple as cs
from hubotd.sim_backend.odrive import EmulatedODrive
from hubotd.sim_backend.robot import HUBOT_WHEELS

HUBOTD = str(Path(sys.executable).parent / "hubotd")
NODES = sorted(HUBOT_WHEELS.values())  # [0, 1]


@pytest.fixture(scope="module")
def bus_args(tmp_path_factory: pytest.TempPathFactory) -> Iterator[list[str]]:
    """The bus options of the module's twin (``--interface slcan --channel … --bitrate …``)."""
    from support import twin as _twin

    tmp = tmp_path_factory.mktemp("odrive-twin")
    proc, endpoints = _twin(tmp, "--physics", "none", "--fault", "axis-error:1:motor_over_temp@1")
    try:
        can_ep = json.loads(endpoints.read_text())["can"]["can"]
        yield [
            "--interface",
            can_ep["interface"],
            "--channel",
            can_ep["channel"],
            "--bitrate",
            str(can_ep["bitrate"]),
        ]
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(10) == 0, "".join(p.read_text() for p in tmp.glob("*.log"))
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)


def odrive(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    """``hubotd odrive ARGV…`` in this process: (exit code, stdout, stderr)."""
    capsys.readouterr()
    try:
        code = main(["odrive", *argv])
    except SystemExit as exc:  # argparse's usage errors
        code = int(exc.code or 0)
    out, err = capsys.readouterr()
    return code, out, err


def scan(capsys: pytest.CaptureFixture[str], bus_args: list[str]) -> dict[int, dict[str, Any]]:
    code, out, err = odrive(capsys, "scan", *bus_args, "--json")
    assert code == 0, err
    return {row["node"]: row for row in json.loads(out)}


# ------------------------------------------------------------------------------ scan


def test_scan_lists_the_twins_two_nodes(
    capsys: pytest.CaptureFixture[str], bus_args: list[str]
) -> None:
    rows = scan(capsys, bus_args)
    assert sorted(rows) == NODES
    for node, row in rows.items():
        assert {"node", "axis_state", "axis_error"} <= set(row)
        assert row["axis_state"] == "IDLE"
        assert row["heartbeats"] >= 2  # 0.5 s of 100 ms heartbeats, with margin for a slow host
        assert row["version"] == {"firmware": "0.6.10", "hardware": "4.4.58", "protocol": 2}
        assert row["serial_number"] == f"{0x3A0000000000 + node:012X}"
    code, out, _ = odrive(capsys, "scan", *bus_args)
    assert code == 0
    assert out.splitlines()[0].split()[:3] == ["node", "state", "axis"]
    assert [line.split()[0] for line in out.splitlines()[1:]] == ["0", "1"]


def test_the_installed_script_scans_too(bus_args: list[str]) -> None:
    out = subprocess.run(
        [HUBOTD, "odrive", "scan", *bus_args, "--json", "--listen", "0.3"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert out.returncode == 0, out.stderr
    assert sorted(row["node"] for row in json.loads(out.stdout)) == NODES


# ------------------------------------------------------------------------------ clear-errors


def test_an_injected_axis_error_shows_in_scan_and_clear_errors_clears_it(
    capsys: pytest.CaptureFixture[str], bus_args: list[str]
) -> None:
    deadline = time.monotonic() + 5  # the fault comes 1 s after the twin started
    while (row := scan(capsys, bus_args)[1])["axis_error"] != ["MOTOR_OVER_TEMP"]:
        assert time.monotonic() < deadline, row
    assert row["axis_error_bits"] == cs.AxisError.MOTOR_OVER_TEMP
    code, out, _ = odrive(capsys, "scan", *bus_args)
    assert "MOTOR_OVER_TEMP" in out.splitlines()[2]  # node 1's line, in words

    code, out, err = odrive(capsys, "clear-errors", *bus_args, "--node", "1")
    assert code == 0, err
    assert out.strip() == (
        "node 1: cleared MOTOR_OVER_TEMP; its heartbeat shows no errors (state IDLE)"
    )
    rows = scan(capsys, bus_args)
    assert rows[1]["axis_error"] == [] and rows[0]["axis_error"] == []


def test_clear_errors_on_a_silent_node_fails_naming_it(
    capsys: pytest.CaptureFixture[str], bus_args: list[str]
) -> None:
    code, _, err = odrive(capsys, "clear-errors", *bus_args, "--node", "7", "--timeout", "0.2")
    assert code == 1
    assert "node 7: no heartbeat within 0.2 s" in err


# ------------------------------------------------------------------------------ set-node-id


def test_set_node_id_moves_a_node_and_a_scan_sees_the_new_id_only(
    capsys: pytest.CaptureFixture[str], bus_args: list[str]
) -> None:
    code, out, err = odrive(capsys, "set-node-id", *bus_args, "--node", "0", "--to", "9")
    try:
        assert code == 0, err
        assert out.startswith("node 0 (ODrive 3A0000000000) is now node 9")
        assert "Not saved" in out
        rows = scan(capsys, bus_args)
        assert sorted(rows) == [1, 9]
        assert rows[9]["serial_number"] == "3A0000000000"
    finally:  # back, saved this time (the axis is IDLE; the emulator keeps ids without NVM)
        code, out, err = odrive(
            capsys, "set-node-id", *bus_args, "--node", "9", "--to", "0", "--save"
        )
    assert code == 0, err
    assert out.rstrip().endswith("saved (save_configuration). Update the joint's id in the config.")
    assert sorted(scan(capsys, bus_args)) == NODES


def test_set_node_id_refuses_a_taken_id(
    capsys: pytest.CaptureFixture[str], bus_args: list[str]
) -> None:
    code, out, err = odrive(capsys, "set-node-id", *bus_args, "--node", "0", "--to", "1")
    assert code == 1
    assert out == ""
    assert "node id 1 is taken: ODrive 3A0000000001 answers as node 1; nothing was changed" in err
    assert sorted(scan(capsys, bus_args)) == NODES


# ------------------------------------------------------------------------------ watchdog


def flat_endpoints(path: Path, fw: str, timeout_id: int, enable_id: int) -> Path:
    """A file in the ODrive's flat_endpoints.json format with the two watchdog endpoints."""
    path.write_text(
        json.dumps(
            {
                "fw_version": fw,
                "hw_version": "4.4.58",
                "endpoints": {
                    "axis0.config.watchdog_timeout": {"id": timeout_id, "type": "float"},
                    "axis0.config.enable_watchdog": {"id": enable_id, "type": "bool"},
                },
            }
        )
    )
    return path


def test_watchdog_reads_what_the_driver_armed(
    capsys: pytest.CaptureFixture[str], bus_args: list[str], tmp_path: Path
) -> None:
    kwargs = dict(zip(bus_args[::2], bus_args[1::2], strict=True))
    wheels = ODriveBus(
        "can",
        [
            JointConfig(name, node, mode=ControlMode.VELOCITY, limits=JointLimits(velocity_max=20))
            for name, node in HUBOT_WHEELS.items()
        ],
        can_kwargs={
            "interface": kwargs["--interface"],
            "channel": kwargs["--channel"],
            "bitrate": int(kwargs["--bitrate"]),
        },
        watchdog_timeout=0.25,
    )
    try:
        assert wheels.configure(), wheels.last_error  # writes and reads back 200/201
    finally:
        wheels.shutdown()  # the tools and the driver must not share the adapter

    code, out, err = odrive(capsys, "watchdog", *bus_args, "--node", "0", "--json")
    assert code == 0, err
    report = json.loads(out)
    assert report["watchdog_timeout"] == {
        "path": "axis0.config.watchdog_timeout",
        "endpoint": 200,
        "value": 0.25,
    }
    assert report["enable_watchdog"]["value"] is True
    assert report["verified"] is False  # no flat_endpoints.json: the ids are only the driver's

    good = flat_endpoints(tmp_path / "good.json", "0.6.10", 200, 201)
    code, out, err = odrive(
        capsys, "watchdog", *bus_args, "--node", "1", "--endpoints-json", str(good)
    )
    assert code == 0, err
    assert "endpoint ids checked against" in out and "the driver's match" in out

    old = flat_endpoints(tmp_path / "old.json", "0.6.9", 200, 201)
    code, _, err = odrive(
        capsys, "watchdog", *bus_args, "--node", "1", "--endpoints-json", str(old)
    )
    assert code == 1
    assert "is for firmware 0.6.9 on hardware 4.4.58, node 1 runs firmware 0.6.10" in err

    other = flat_endpoints(tmp_path / "other.json", "0.6.10", 153, 154)
    code, _, err = odrive(
        capsys,
        "watchdog",
        *bus_args,
        "--node",
        "1",
        "--endpoints-json",
        str(other),
        "--timeout",
        "0.2",
    )
    assert code == 1
    assert "no answer to the read of endpoint(s) 153, 154" in err


# ------------------------------------------------------------------------------ no twin


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["scan", "--channel", "x"], "the following arguments are required: --interface"),
        (["scan", "--interface", "tcp", "--channel", "x"], "unknown python-can interface 'tcp'"),
        (["scan", "--interface", "slcan", "--channel", "x", "--listen", "0"], "expected a number"),
        (["scan", "--interface", "slcan", "--channel", "x", "--bitrate", "fast"], "not a bit rate"),
        (["clear-errors", "--interface", "virtual", "--channel", "x"], "required: --node"),
        (
            ["clear-errors", "--interface", "virtual", "--channel", "x", "--node", "64"],
            "64 is not a CANSimple node id: expected 0..62 (63 = 0x3F is the broadcast",
        ),
        (
            ["set-node-id", "--interface", "virtual", "--channel", "x", "--node", "2", "--to", "2"],
            "--to 2 is the node's id already (--node 2): expected another id",
        ),
        (
            ["watchdog", "--interface", "virtual", "--channel", "x", "--node", "0",
             "--endpoints-json", "/nonexistent/flat_endpoints.json"],
            "--endpoints-json /nonexistent/flat_endpoints.json: cannot be read",
        ),
    ],
)  # fmt: skip
def test_bad_arguments_exit_2_naming_the_problem(
    capsys: pytest.CaptureFixture[str], argv: list[str], message: str
) -> None:
    code, out, err = odrive(capsys, *argv)
    assert code == 2
    assert message in err
    assert out == ""


def test_a_missing_adapter_exits_1_naming_it(capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = odrive(capsys, "scan", "--interface", "slcan", "--channel", "/nonexistent/tty")
    assert code == 1
    assert "cannot open the CAN bus slcan /nonexistent/tty" in err


def test_no_odrive_on_the_bus_exits_1(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = odrive(
        capsys, "scan", "--interface", "virtual", "--channel", "hubotd-test-empty", "--json",
        "--listen", "0.2",
    )  # fmt: skip
    assert code == 1
    assert json.loads(out) == []
    assert "no ODrive heard on virtual hubotd-test-empty in 0.2 s" in err


def test_moving_onto_an_occupied_id_leaves_the_other_odrive_unaddressed(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """The emulator does what firmware 0.6 does when another tool hands out a taken id: the
    ODrive that had it vacates it. The scan lists the mover, and names the unaddressed one."""
    channel = "hubotd-test-address"
    emulator_bus = can.Bus(interface="virtual", channel=channel)
    master = can.Bus(interface="virtual", channel=channel)
    odrives = EmulatedODrive(emulator_bus, [0, 1])
    try:
        odrives.start()
        serial0 = odrives[0].serial_number
        frame = cs.encode(cs.UNADDRESSED_NODE_ID, cs.Address(1, serial0))
        master.send(can.Message(arbitration_id=frame.arbitration_id, data=frame.data,
                                is_extended_id=False), timeout=0.1)  # fmt: skip
        deadline = time.monotonic() + 2
        while odrives.axes[0].node_id != 1:
            assert time.monotonic() < deadline
            time.sleep(0.01)
        assert odrives.axes[1].node_id == cs.UNADDRESSED_NODE_ID
        code, out, err = odrive(
            capsys, "scan", "--interface", "virtual", "--channel", channel, "--json"
        )
        assert code == 0, err
        assert [(row["node"], row["serial_number"]) for row in json.loads(out)] == [
            (1, f"{serial0:012X}")
        ]
        serial1 = odrives.axes[1].serial_number
        assert f"note: ODrive {serial1:012X} answered the discovery (unaddressed)" in err
    finally:
        odrives.stop()
        master.shutdown()
        emulator_bus.shutdown()


def test_the_driver_writes_file_ids_only_to_the_files_firmware(
    capsys: pytest.CaptureFixture[str], bus_args: list[str], tmp_path: Path
) -> None:
    """``watchdog_endpoints`` from a flat_endpoints.json: configure checks each node's
    Get_Version against the file before any write, and refuses another build with nothing
    written."""
    from hubotd.drivers.cansimple import WatchdogEndpoints

    kwargs = dict(zip(bus_args[::2], bus_args[1::2], strict=True))

    def wheels(eps: WatchdogEndpoints, timeout: float) -> ODriveBus:
        return ODriveBus(
            "can",
            [
                JointConfig(n, node, mode=ControlMode.VELOCITY, limits=JointLimits(velocity_max=20))
                for n, node in HUBOT_WHEELS.items()
            ],
            can_kwargs={
                "interface": kwargs["--interface"],
                "channel": kwargs["--channel"],
                "bitrate": int(kwargs["--bitrate"]),
            },
            watchdog_timeout=timeout,
            watchdog_endpoints=eps,
        )

    def armed_timeout(node: str) -> float:
        code, out, err = odrive(capsys, "watchdog", *bus_args, "--node", node, "--json")
        assert code == 0, err
        return float(json.loads(out)["watchdog_timeout"]["value"])

    old = WatchdogEndpoints.from_flat_endpoints(
        flat_endpoints(tmp_path / "old.json", "0.6.9", 200, 201)
    )
    bus = wheels(old, 0.4)
    try:
        assert not bus.configure()
        assert "runs firmware 0.6.10" in bus.last_error and "nothing was written" in bus.last_error
    finally:
        bus.shutdown()
    assert armed_timeout("0") != 0.4  # the other build's ids were never written to
    good = WatchdogEndpoints.from_flat_endpoints(
        flat_endpoints(tmp_path / "good.json", "0.6.10", 200, 201)
    )
    bus = wheels(good, 0.4)
    try:
        assert bus.configure(), bus.last_error
    finally:
        bus.shutdown()
    assert armed_timeout("0") == pytest.approx(0.4)
