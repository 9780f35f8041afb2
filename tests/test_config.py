"""The configuration layer: shipped files, bad files, defaults, converters, endpoints."""

from __future__ import annotations

import argparse
import inspect
import json
import re
from dataclasses import fields
from pathlib import Path

import pytest

from hubotd.api.ros2 import Ros2Params
from hubotd.api.session import DEFAULT_ENDPOINT
from hubotd.cli.hubotd import check_config as config_cli
from hubotd.config import (
    CONFIG_DIR,
    TWIN,
    ConfigFileError,
    HubotConfig,
    ODriveSettings,
    StopPolicy,
    apply_endpoints,
    default_database_path,
    load_config,
    read_endpoints,
    sim_config_path,
)
from hubotd.drivers.base import ControlMode, JointConfig, LimitPolicy
from hubotd.drivers.cansimple import ODriveBus
from hubotd.drivers.dynamixel import DynamixelBus, DynamixelBusConfig
from hubotd.drivers.errors import ConfigError
from hubotd.knowledge.params import FSVFParams, SOMParams, WorkspaceBox
from hubotd.planning.iga import IGAParams
from hubotd.planning.kinematics import parse_joints
from hubotd.sim_backend.robot import HUBOT_SERVOS, HUBOT_WHEELS, build_robot

REAL = CONFIG_DIR / "hubot.toml"
SIM = sim_config_path()
DOCS = Path(__file__).resolve().parents[1] / "docs" / "config.md"
URDF = parse_joints()

#: The smallest valid robot: one bus, two joints.
BASE = """
robot_id = "r1"

[buses.dxl]
kind = "dynamixel"
port = "/dev/ttyUSB0"

[joints.r_elbow]
bus = "dxl"
id = 4

[joints.head_pan]
bus = "dxl"
id = 9
"""


def write(tmp_path: Path, text: str, name: str = "robot.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def problems(tmp_path: Path, text: str) -> list[str]:
    path = write(tmp_path, text)
    with pytest.raises(ConfigFileError) as info:
        load_config(path)
    assert str(info.value).splitlines() == info.value.problems
    assert isinstance(info.value, ConfigError)
    for line in info.value.problems:
        assert line.startswith(f"{path}: "), line
    return info.value.problems


def check_config(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="hubotd")
    config_cli.add_parser(parser.add_subparsers())
    args = parser.parse_args(["check-config", *argv])
    return int(args.handler(args))


# ---------------------------------------------------------------------------- shipped files


@pytest.mark.parametrize("path", [REAL, SIM], ids=["hubot.toml", "sim.toml"])
def test_shipped_files_describe_the_robot_of_the_design(path: Path) -> None:
    config = load_config(path)
    assert config.robot_id == "hubot"
    assert config.control.rate_hz == 100
    assert config.control.stop_policy is StopPolicy.PARK_THEN_TORQUE_OFF
    assert config.zenoh.listen == (DEFAULT_ENDPOINT,)
    assert list(config.buses) == ["dxl", "can"]
    ids = {name: j.config.device_id for name, j in config.joints.items()}
    assert ids == {**HUBOT_SERVOS, **HUBOT_WHEELS}
    assert {n for n, j in config.joints.items() if j.bus == "dxl"} == set(HUBOT_SERVOS)
    assert {n for n, j in config.joints.items() if j.bus == "can"} == set(HUBOT_WHEELS)
    for name, joint in config.joints.items():
        c = joint.config
        assert c.offset == 0.0 and c.direction == 1, name  # calibration is data, not yet measured
        if name in HUBOT_WHEELS:
            assert c.mode is ControlMode.VELOCITY
        else:
            assert c.mode is ControlMode.POSITION
            assert c.safe_position == 0.0  # arms hanging, head ahead, grippers closed
            assert c.limits.position_min == URDF[name].lower
            assert c.limits.position_max == URDF[name].upper
        assert 0 < c.limits.velocity_max <= URDF[name].velocity


def test_the_sim_config_is_the_real_robot_on_the_twin() -> None:
    real, sim = load_config(REAL), load_config(SIM)
    assert sim.twin_buses == ["dxl", "can"] and real.twin_buses == []
    assert sim.dynamixel_settings("dxl").port == TWIN
    assert sim.buses["can"].twin and sim.buses["can"].kind == "cansimple"
    assert sim.joints == real.joints
    assert sim.database_path == default_database_path()
    assert real.database_path == Path("/var/lib/hubotd/knowledge.db")
    assert real.dynamixel_settings("dxl").port.startswith("/dev/serial/by-id/")
    assert real.can_kwargs("can") == {
        "interface": "socketcan",
        "channel": "can0",
        "bitrate": 1_000_000,
    }


def test_the_converters_build_the_drivers() -> None:
    config = load_config(REAL)
    dxl = DynamixelBus("dxl", config.joint_configs("dxl"), config.dynamixel_settings("dxl"))
    assert list(dxl.joints) == list(HUBOT_SERVOS)
    assert all(isinstance(j, JointConfig) for j in config.joint_configs("can"))
    odrive = ODriveBus(
        "can",
        config.joint_configs("can"),
        can_kwargs=config.can_kwargs("can"),
        **config.odrive_settings("can"),
    )
    assert list(odrive.joints) == list(HUBOT_WHEELS)
    with pytest.raises(ConfigError, match="not cansimple"):
        config.can_kwargs("dxl")
    with pytest.raises(ConfigError, match="no bus 'nope'"):
        config.joint_configs("nope")
    with pytest.raises(ConfigError, match="in-process twin"):
        load_config(SIM).can_kwargs("can")


def test_the_sim_config_drives_the_in_process_twin() -> None:
    config = load_config(SIM)
    robot = build_robot(link="memory", physics="none").start()
    buses = [
        DynamixelBus(
            "dxl",
            config.joint_configs("dxl"),
            config.dynamixel_settings("dxl"),
            port=robot.serial_port,
        ),
        ODriveBus(
            "can",
            config.joint_configs("can"),
            can_kwargs=robot.can_kwargs,
            **config.odrive_settings("can"),
        ),
    ]
    try:
        for bus in buses:
            assert bus.configure(), bus.last_error
            assert bus.activate(), bus.last_error
            states = bus.read()
            assert all(s.ok for s in states.values()), states
    finally:
        for bus in buses:
            bus.shutdown()
        robot.stop()


def test_the_config_schema_follows_the_drivers(tmp_path: Path) -> None:
    params = inspect.signature(ODriveBus.__init__).parameters.values()
    kwonly = {p.name for p in params if p.kind is inspect.Parameter.KEYWORD_ONLY}
    # Wiring, not settings: the bus, the rebuild back-off, the clock (the twin's in lockstep).
    assert {f.name for f in fields(ODriveSettings)} == kwonly - {"can_kwargs", "backoff", "clock"}
    defaults = {p.name: p.default for p in params if p.kind is inspect.Parameter.KEYWORD_ONLY}
    for f in fields(ODriveSettings):
        assert f.default == defaults[f.name], f.name
    # every driver setting can be set from a file (and a new one is checked by the driver)
    toml = BASE.replace('port = "/dev/ttyUSB0"', 'port = "/dev/ttyUSB0"\nprobe_every = 7')
    assert load_config(write(tmp_path, toml)).dynamixel_settings("dxl").probe_every == 7


# ---------------------------------------------------------------------------- check-config


@pytest.mark.parametrize("path", [REAL, SIM], ids=["hubot.toml", "sim.toml"])
def test_check_config_prints_the_resolved_robot(
    path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert check_config([str(path)]) == 0
    out = capsys.readouterr().out
    assert "joints (14)" in out
    for name in (*HUBOT_SERVOS, *HUBOT_WHEELS):
        assert re.search(rf"^\s+{name}\s", out, re.MULTILINE), name
    assert "robot id   hubot" in out
    assert "100 Hz" in out and DEFAULT_ENDPOINT in out
    assert "bus dxl" in out and "bus can" in out and "bus_watchdog 0.1 s" in out

    assert check_config([str(path), "--json"]) == 0
    resolved = json.loads(capsys.readouterr().out)
    assert len(resolved["joints"]) == 14
    assert resolved["joints"]["r_elbow"] | {"bus": "dxl", "id": 4} == resolved["joints"]["r_elbow"]
    assert resolved["control"]["rate_hz"] == 100
    assert resolved["buses"]["dxl"]["kind"] == "dynamixel"
    assert resolved["learning"]["iga"]["population"] == IGAParams().population


def test_check_config_reports_every_problem_and_exits_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = write(tmp_path, BASE.replace('robot_id = "r1"', 'robot_id = "r 1"\ncolour = 1'))
    assert check_config([str(bad)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.splitlines()
    assert len(lines) == 2
    assert 'robot_id = "r 1"' in lines[0] and "colour = 1: unknown key" in lines[1]
    assert check_config([str(tmp_path / "missing.toml")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_check_config_is_a_hubotd_subcommand_once_wired() -> None:
    from hubotd.cli import hubotd as cli

    args = cli.build_parser().parse_args(["check-config", str(REAL)])
    assert args.command == "check-config" and args.handler is config_cli.run
    assert cli.main(["check-config", str(REAL)]) == 0


# ---------------------------------------------------------------------------- bad files

BAD_FILES = {
    "unknown top-level key": (
        'colour = "red"\n' + BASE,
        ['colour = "red": unknown key', "robot_id, control"],
    ),
    "unknown key in a joint": (
        BASE.replace("id = 4", "id = 4\noffest = 0.1"),
        ["joints.r_elbow.offest = 0.1: unknown key; expected 'offset'"],
    ),
    "wrong type": (
        BASE + '[control]\nrate_hz = "fast"\n',
        ['control.rate_hz = "fast": expected a rate in Hz, 1..1000'],
    ),
    "out-of-range rate": (
        BASE + "[control]\nrate_hz = 5000\n",
        ["control.rate_hz = 5000: expected a rate in Hz, 1..1000"],
    ),
    "joint on an unknown bus": (
        BASE.replace('bus = "dxl"\nid = 9', 'bus = "dxl2"\nid = 9'),
        ['joints.head_pan.bus = "dxl2": expected one of the configured buses (dxl)'],
    ),
    "duplicate id on a bus": (
        BASE.replace("id = 9", "id = 4"),
        ["joints.head_pan.id = 4: expected an id not used by another joint on bus 'dxl'"],
    ),
    "limit wider than the URDF": (
        BASE.replace("id = 4", "id = 4\nposition_max = 3.0"),
        ["joints.r_elbow.position_max = 3.0: expected a position in rad <= the URDF's 2.4"],
    ),
    "velocity wider than the URDF": (
        BASE.replace("id = 4", "id = 4\nvelocity_max = 9.0"),
        ["joints.r_elbow.velocity_max = 9.0: expected a speed in rad/s > 0, <= the URDF's 4.8"],
    ),
    "bad robot id": (
        BASE.replace('"r1"', '"robot/1"'),
        ['robot_id = "robot/1": expected a robot id of letters, digits'],
    ),
    "missing robot id": (
        BASE.replace('robot_id = "r1"', ""),
        ["robot_id is missing: expected a robot id"],
    ),
    "unknown learning field": (
        BASE + "[learning.iga]\npopulaton = 100\n",
        ["learning.iga.populaton = 100: unknown key; expected 'population'"],
    ),
    "learning value out of the dataclass's range": (
        BASE + "[learning.iga]\ncrossover_rate = 1.5\n",
        ["learning.iga: IGA crossover_rate 1.5: expected 0 … 1"],
    ),
    "missing endpoints_file": (
        BASE.replace('port = "/dev/ttyUSB0"', 'endpoints_file = "twin-endpoints.json"'),
        ['buses.dxl.endpoints_file = "twin-endpoints.json": expected a readable endpoints file'],
    ),
    "unknown bus kind": (
        BASE.replace('kind = "dynamixel"', 'kind = "rs485"'),
        ['buses.dxl.kind = "rs485": expected a bus kind a driver module provides: "dynamixel"'],
    ),
    "bad baud rate": (
        BASE.replace('port = "/dev/ttyUSB0"', 'port = "/dev/ttyUSB0"\nbaudrate = 12345'),
        ["buses.dxl.baudrate = 12345: expected a Dynamixel baud rate"],
    ),
    "safe pose outside the limits": (
        BASE.replace("id = 4", "id = 4\nsafe_position = 2.5"),
        ["joints.r_elbow.safe_position = 2.5: expected a position in rad within [0.0, 2.4]"],
    ),
    "bad enum": (
        BASE.replace("id = 4", 'id = 4\nmode = "torque"'),
        ['joints.r_elbow.mode = "torque": expected "position" or "velocity"'],
    ),
    "bus watchdog shorter than the period": (
        BASE.replace('port = "/dev/ttyUSB0"', 'port = "/dev/ttyUSB0"\nbus_watchdog = 0.02')
        + "[control]\nrate_hz = 40\n",
        ["buses.dxl.bus_watchdog = 0.02: expected more than the control period (0.025 s"],
    ),
    "listening beyond loopback without authentication": (
        BASE + '[zenoh]\nlisten = ["tcp/0.0.0.0:7447"]\n',
        ['zenoh.listen[0] = "tcp/0.0.0.0:7447": expected a loopback endpoint, or authentication'],
    ),
    "udp_multicast CAN": (
        BASE + '[buses.can]\nkind = "cansimple"\ninterface = "udp_multicast"\n',
        ['buses.can.interface = "udp_multicast": expected a python-can interface'],
    ),
    "not TOML": (
        BASE + "[control\n",
        ["not valid TOML"],
    ),
}


@pytest.mark.parametrize("case", list(BAD_FILES))
def test_a_bad_file_names_the_key_the_value_and_the_expectation(tmp_path: Path, case: str) -> None:
    text, expected = BAD_FILES[case]
    found = problems(tmp_path, text)
    for fragment in expected:
        assert any(fragment in line for line in found), (fragment, found)


def test_every_problem_of_a_file_is_reported_at_once(tmp_path: Path) -> None:
    text = """
robot_id = "bad id"
colour = "red"

[control]
rate_hz = 0
stop_policy = "drop"

[buses.dxl]
kind = "dynamixel"
port = "/dev/ttyUSB0"
timeout = "fast"

[joints.r_elbow]
bus = "dxl"
id = 4
position_max = 3.0
offest = 0.1

[joints.l_elbow]
bus = "dxl"
id = 4

[joints.head_pan]
bus = "nobus"
id = 9

[learning.som]
grid = [3, 4, 3]
"""
    found = problems(tmp_path, text)
    expected = [
        'robot_id = "bad id"',
        'colour = "red": unknown key',
        "control.rate_hz = 0",
        'control.stop_policy = "drop"',
        'buses.dxl.timeout = "fast"',
        "joints.r_elbow.position_max = 3.0",
        "joints.r_elbow.offest = 0.1: unknown key",
        "joints.l_elbow.id = 4",
        'joints.head_pan.bus = "nobus"',
        "learning.som.grid = [3, 4, 3]: unknown key; expected one of grid_shape",
    ]
    assert len(found) == len(expected), found
    for fragment, line in zip(sorted(expected), sorted(found), strict=True):
        assert fragment in line, (fragment, line)


# ---------------------------------------------------------------------------- defaults


def test_joint_limits_default_to_the_urdf_and_may_be_narrowed(tmp_path: Path) -> None:
    text = BASE.replace("id = 9", "id = 9\nposition_min = -1.0\nvelocity_max = 2.0")
    config = load_config(write(tmp_path, text))
    elbow = config.joints["r_elbow"].config.limits
    urdf = URDF["r_elbow"]
    assert (elbow.position_min, elbow.position_max) == (urdf.lower, urdf.upper)
    assert elbow.velocity_max == urdf.velocity and elbow.effort_max == urdf.effort
    head = config.joints["head_pan"].config.limits
    assert (head.position_min, head.position_max, head.velocity_max) == (
        -1.0,
        URDF["head_pan"].upper,
        2.0,
    )


def test_a_joint_the_urdf_does_not_know_must_state_its_limits(tmp_path: Path) -> None:
    extra = '\n[joints.tail]\nbus = "dxl"\nid = 20\n'
    found = problems(tmp_path, BASE + extra)
    assert [line.split(": ", 1)[1].split(" is missing")[0] for line in found] == [
        "joints.tail.position_min",
        "joints.tail.position_max",
        "joints.tail.velocity_max",
    ]
    limits = "position_min = -1.0\nposition_max = 1.0\nvelocity_max = 1.0\n"
    config = load_config(write(tmp_path, BASE + extra + limits))
    assert config.joints["tail"].config.limits.position_max == 1.0


def test_defaults_of_an_almost_empty_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "state"))
    config = load_config(write(tmp_path, BASE))
    assert config.control.rate_hz == 100.0
    assert config.control.stop_policy is StopPolicy.PARK_THEN_TORQUE_OFF
    assert config.control.park_timeout_s == 3.0
    assert config.database_path == tmp_path / "state" / "hubotd" / "knowledge.db"
    assert config.zenoh.listen == ("tcp/127.0.0.1:7447",) and config.zenoh.connect == ()
    assert config.zenoh.config_json5 is None
    assert config.dynamixel_settings("dxl") == DynamixelBusConfig(port="/dev/ttyUSB0")
    joint = config.joints["r_elbow"].config
    assert joint.mode is ControlMode.POSITION and joint.limit_policy is LimitPolicy.CLAMP
    assert (joint.offset, joint.direction, joint.safe_position) == (0.0, 1, 0.0)
    assert config.iga_params() == IGAParams()
    assert config.som_params() == SOMParams() and config.fsvf_params() == FSVFParams()
    monkeypatch.delenv("XDG_STATE_HOME")
    assert default_database_path() == Path.home() / ".local/state/hubotd/knowledge.db"
    relative = {"XDG_STATE_HOME": "relative/dir"}  # ignored, as the XDG spec says
    assert default_database_path(relative) == Path.home() / ".local/state/hubotd/knowledge.db"


def test_relative_paths_are_relative_to_the_config_file(tmp_path: Path) -> None:
    config = load_config(write(tmp_path, BASE + '[database]\npath = "data/k.db"\n'))
    assert config.database_path == tmp_path.resolve() / "data" / "k.db"


def test_learning_overrides_reach_the_dataclasses(tmp_path: Path) -> None:
    text = (
        BASE
        + """
[learning.iga]
population = 120
init_noise = [0.2, 0.2, 0.1, 0.1]
keep_seed = false

[learning.som]
grid_shape = [2, 3, 2]
learning_rate_start = 0.5
init_box = { lower = [0.1, -0.5, 0.5], upper = [0.7, 0.2, 1.2] }

[learning.fsvf]
sets_per_axis = 5
learning_rate = 0.1
"""
    )
    config = load_config(write(tmp_path, text))
    iga = config.iga_params()
    assert iga == IGAParams(population=120, init_noise=(0.2, 0.2, 0.1, 0.1), keep_seed=False)
    som = config.som_params()
    assert som.grid_shape == (2, 3, 2) and som.units == 12 and som.learning_rate_start == 0.5
    assert som.init_box == WorkspaceBox((0.1, -0.5, 0.5), (0.7, 0.2, 1.2))
    assert config.fsvf_params() == FSVFParams(sets_per_axis=5, learning_rate=0.1)
    found = problems(tmp_path, BASE + '[learning.fsvf]\nsets_per_axis = "seven"\n')
    assert found == [
        f'{tmp_path / "robot.toml"}: learning.fsvf.sets_per_axis = "seven": expected an integer'
    ]


# ---------------------------------------------------------------------------- endpoints

ENDPOINTS = {
    "serial": {"dxl": "/dev/pts/7"},
    "can": {"can": {"interface": "slcan", "channel": "/tmp/x/ttySLCAN0", "bitrate": 1_000_000}},
    "pid": 1234,
}


def test_apply_endpoints_puts_every_bus_on_the_separate_twin() -> None:
    real = load_config(REAL)
    config = apply_endpoints(real, ENDPOINTS)
    assert isinstance(config, HubotConfig) and config is not real
    assert config.dynamixel_settings("dxl").port == "/dev/pts/7"
    assert config.dynamixel_settings("dxl").baudrate == real.dynamixel_settings("dxl").baudrate
    assert config.can_kwargs("can") == ENDPOINTS["can"]["can"]
    assert config.odrive_settings("can") == real.odrive_settings("can")
    assert config.joints == real.joints and config.twin_buses == []
    assert real.dynamixel_settings("dxl").port.startswith("/dev/serial/by-id/")  # untouched
    # the sim config's sentinels are replaced as well
    assert apply_endpoints(load_config(SIM), ENDPOINTS).twin_buses == []


def test_apply_endpoints_without_a_bus_names_it() -> None:
    with pytest.raises(ConfigFileError) as info:
        apply_endpoints(load_config(REAL), {"serial": {"dxl": "/dev/pts/7"}})
    assert len(info.value.problems) == 1
    assert "no can.can entry for cansimple bus 'can'" in info.value.problems[0]


def test_an_endpoints_file_in_the_config(tmp_path: Path) -> None:
    (tmp_path / "twin.json").write_text(json.dumps(ENDPOINTS))
    text = """
robot_id = "r1"

[buses.dxl]
kind = "dynamixel"
endpoints_file = "twin.json"
bus_watchdog = 0.2

[buses.can]
kind = "cansimple"
endpoints_file = "twin.json"

[joints.r_elbow]
bus = "dxl"
id = 4

[joints.wheel_left]
bus = "can"
id = 0
mode = "velocity"
"""
    config = load_config(write(tmp_path, text))
    dxl = config.buses["dxl"]
    assert dxl.endpoints_file == tmp_path.resolve() / "twin.json"
    assert config.dynamixel_settings("dxl").port == "/dev/pts/7"
    assert config.dynamixel_settings("dxl").bus_watchdog == 0.2
    assert config.can_kwargs("can") == ENDPOINTS["can"]["can"]
    assert read_endpoints(tmp_path / "twin.json") == ENDPOINTS

    both = text.replace("bus_watchdog = 0.2", 'bus_watchdog = 0.2\nport = "x"')
    found = problems(tmp_path, both)
    assert found == [
        f'{tmp_path / "robot.toml"}: buses.dxl.endpoints_file = "twin.json": '
        "expected port or it, not both"
    ]
    (tmp_path / "twin.json").write_text("{not json")
    found = problems(tmp_path, text)
    assert len(found) == 2 and all("unreadable endpoints file" in line for line in found)


# ---------------------------------------------------------------------------- the rest


def test_zenoh_settings(tmp_path: Path) -> None:
    auth = '{ transport: { auth: { usrpwd: { dictionary_file: "/etc/hubotd/users.txt" } } } }'
    text = (
        BASE
        + f"""
[zenoh]
listen = ["tcp/192.0.2.10:7447", "tcp/127.0.0.1:7447"]
connect = ["tcp/127.0.0.1:7450"]
config_json5 = '{auth}'
"""
    )
    z = load_config(write(tmp_path, text)).zenoh
    assert z.listen == ("tcp/192.0.2.10:7447", "tcp/127.0.0.1:7447")
    assert z.connect == ("tcp/127.0.0.1:7450",) and z.config_json5 == auth
    found = problems(tmp_path, BASE + "[zenoh]\nlisten = []\nconfig_json5 = '{bad'\n")
    assert len(found) == 2
    assert 'zenoh.config_json5 = "{bad": expected a valid JSON5 zenoh config' in found[0]
    assert "no endpoint to listen on or connect to" in found[1]


def test_command_line_overrides() -> None:
    config = load_config(SIM).override(
        robot_id="r2", database_path="/tmp/k.db", zenoh_listen=["tcp/127.0.0.1:17447"]
    )
    assert config.robot_id == "r2" and config.database_path == Path("/tmp/k.db")
    assert config.zenoh.listen == ("tcp/127.0.0.1:17447",)
    with pytest.raises(ConfigError, match="--robot-id 'a b'"):
        load_config(SIM).override(robot_id="a b")


def test_every_key_is_documented() -> None:
    doc = DOCS.read_text()
    keys = {
        "robot_id",
        "rate_hz",
        "stop_policy",
        "park_timeout_s",
        "path",
        "listen",
        "connect",
        "config_json5",
        "kind",
        "endpoints_file",
        "interface",
        "channel",
        "bitrate",
        "options",
        "bus",
        "id",
        "mode",
        "offset",
        "direction",
        "position_min",
        "position_max",
        "velocity_max",
        "effort_max",
        "acceleration_max",
        "safe_position",
        "limit_policy",
        "model",
    }
    keys |= {f.name for f in fields(DynamixelBusConfig)}
    keys |= {f.name for f in fields(ODriveSettings)}
    for cls in (IGAParams, SOMParams, FSVFParams, Ros2Params):
        keys |= {f.name for f in fields(cls)}
    missing = sorted(k for k in keys if f"`{k}`" not in doc)
    assert not missing, f"docs/config.md does not describe {missing}"


def test_mutual_tls_does_not_guard_a_plain_tcp_endpoint(tmp_path: Path) -> None:
    """mTLS protects tls links only: a non-loopback tcp listener needs usrpwd."""
    mtls_only = (
        '{transport: {link: {tls: {enable_mtls: true, root_ca_certificate: "/x/ca.pem", '
        'listen_certificate: "/x/c.pem", listen_private_key: "/x/k.pem"}}}}'
    )
    path = tmp_path / "robot.toml"
    text = SIM.read_text().replace(
        'listen = ["tcp/127.0.0.1:7447"]',
        f'listen = ["tcp/0.0.0.0:7447", "tls/0.0.0.0:7448"]\nconfig_json5 = \'{mtls_only}\'',
    )
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_config(path)
    message = str(err.value)
    assert "zenoh.listen[0] = 'tcp/0.0.0.0:7447'" in message or "tcp/0.0.0.0:7447" in message
    assert "tls/0.0.0.0:7448" not in message  # the tls link is guarded by mTLS


def test_homing_offset_is_in_each_servo_familys_own_range(tmp_path: Path) -> None:
    feetech = BASE.replace('kind = "dynamixel"', 'kind = "feetech"')
    # An STS3215 holds ±4095 steps: the largest is taken, one more is refused naming the range.
    ok = load_config(write(tmp_path, feetech.replace("id = 4", "id = 4\nhoming_offset = -4095")))
    assert ok.joints["r_elbow"].config.homing_offset == -4095
    [line] = problems(tmp_path, feetech.replace("id = 4", "id = 4\nhoming_offset = 4096"))
    assert "joints.r_elbow.homing_offset = 4096" in line and "|n| <= 4095" in line
    # A Dynamixel servo's range is its own (±1,044,479 pulses).
    big = load_config(write(tmp_path, BASE.replace("id = 4", "id = 4\nhoming_offset = 100000")))
    assert big.joints["r_elbow"].config.homing_offset == 100_000
    # An ODrive axis has no Homing_Offset at all.
    can = BASE + '[buses.can]\nkind = "cansimple"\ninterface = "socketcan"\nchannel = "can0"\n'
    can += 'watchdog_endpoints = "unchanged"\n'
    can += '[joints.wheel_left]\nbus = "can"\nid = 0\nmode = "velocity"\nhoming_offset = 5\n'
    [line] = problems(tmp_path, can)
    assert "joints.wheel_left.homing_offset = 5" in line


def test_ros2_table_is_checked_and_client_mode_needs_a_router(tmp_path: Path) -> None:
    sim = (CONFIG_DIR / "sim.toml").read_text()
    on = load_config(write(tmp_path, sim + '\n[ros2]\nenabled = true\nnamespace = "lab"\n'))
    assert on.ros2.enabled and on.ros2.namespace == "lab" and on.ros2.zenoh_mode == "router"
    assert not load_config(CONFIG_DIR / "sim.toml").ros2.enabled  # off unless asked for
    assert load_config(CONFIG_DIR / "sim.toml").override(ros2=True).ros2.enabled
    for table, expected in (
        ("domain_id = 999", "domain_id 999: expected 0..232"),
        ('zenoh_mode = "peer"', "zenoh_mode 'peer': expected one of router, client"),
        ("speed = 3", "ros2.speed"),
        ('zenoh_mode = "client"', "[zenoh] connect"),
    ):
        found = problems(tmp_path, sim + f"\n[ros2]\nenabled = true\n{table}\n")
        assert len(found) == 1 and expected in found[0], found
