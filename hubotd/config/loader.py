"""Reading one TOML configuration file into the schema, with every problem of it reported at once.

This is where Hubot's tables are read (``[control]``, ``[database]``, ``[zenoh]``,
``[buses.<name>]``, ``[joints.<name>]``, ``[learning.*]``, ``[imitation.*]``) and where the rules
that span tables are checked: a joint on an unknown bus, an id used twice on a bus, a limit wider
than the URDF's, a watchdog shorter than a control period, a twin endpoints file. What the keys
are lives in :mod:`~hubotd.config.schema`; how a value is checked and a problem worded lives in
:mod:`~hubotd.config.validation`. This module joins the two: for each key, the expectation a
person reads when it is wrong.

Validation collects every problem of a file (unknown key, wrong type, value out of range, joint
on an unknown bus, id used twice on a bus, a limit wider than the URDF's, ...) and raises one
:class:`ConfigFileError` that lists them, one per line, each naming the file, the dotted key, the
value and what was expected. ``docs/config.md`` is the reference of every key.
"""

from __future__ import annotations

import json
import math
import os
import tomllib
import types
from collections.abc import Callable, Mapping, Sequence
from dataclasses import fields, replace
from pathlib import Path
from typing import Any, Final, NamedTuple, get_type_hints

from hubotd.api.ros2 import Ros2Params
from hubotd.api.session import (
    EXPOSED_LISTEN_EXPECTED,
    authentication,
    is_loopback,
    unauthenticated_listen,
)
from hubotd.config.schema import (
    BUS_NAME_PATTERN,
    CAN_INTERFACES,
    DEFAULT_ACCELERATION_MAX,
    DYNAMIXEL_BAUDRATES,
    ENDPOINT_PATTERN,
    JOINT_NAME_PATTERN,
    ODRIVE_DEFAULTS,
    ROBOT_ID_PATTERN,
    TWIN,
    BaseSettings,
    BusSettings,
    CANSimpleBusSettings,
    ControlSettings,
    DynamixelBusSettings,
    FeetechBusSettings,
    HubotConfig,
    ImitationSettings,
    JointSettings,
    LearningSettings,
    ODriveSettings,
    StopPolicy,
    ZenohSettings,
    default_database_path,
)
from hubotd.config.validation import (
    REQUIRED,
    Check,
    Conversion,
    Converter,
    Report,
    Required,
    Table,
    convert,
    is_int,
    is_number,
    one_line,
    resolve_path,
    show,
)
from hubotd.drivers.base import ControlMode, JointConfig, JointLimits, LimitPolicy
from hubotd.drivers.cansimple import DEFAULT_WATCHDOG_ENDPOINTS, WatchdogEndpoints
from hubotd.drivers.dynamixel import DynamixelBusConfig
from hubotd.drivers.errors import ConfigError
from hubotd.drivers.feetech import FeetechBusConfig
from hubotd.knowledge.params import (
    EvaluationParams,
    FSVFParams,
    SOMParams,
    TrialParams,
    WorkspaceBox,
)
from hubotd.planning.iga import IGAParams
from hubotd.planning.kinematics import URDF_PATH, UrdfJoint, parse_joints
from hubotd.protocol import cansimple as cs
from hubotd.protocol import dynamixel as dx
from hubotd.protocol import feetech as fe
from hubotd.protocol.control_table import MODELS, XM430_W350, model_by_name
from hubotd.protocol.feetech_table import OFFSET_MAX as FEETECH_OFFSET_MAX
from hubotd.recording.profiles import PROFILES
from hubotd.recording.recorder import RecordSettings
from hubotd.service.diagnosis import DiagnosisParams
from hubotd.sim_backend.layout import EMULATED_KINDS
from hubotd.sim_backend.realism import NAMES as REALISM_NAMES
from hubotd.sim_backend.realism import Realism
from hubotd.sim_backend.realism import load as load_realism

__all__ = ["ConfigFileError", "apply_endpoints", "load_config", "read_endpoints"]

#: Return Delay Time is a byte in 2 µs steps; 254 steps is the most the servo takes.
_RETURN_DELAY_MAX = XM430_W350["Return_Delay_Time"].si_max
#: The Bus Watchdog register is a byte in 20 ms steps, 1..127.
_BUS_WATCHDOG_MAX = XM430_W350["Bus_Watchdog"].si_max
#: Keys of a twin endpoints file's CAN entry that are :class:`CANSimpleBusSettings` fields.
_CAN_LINK_KEYS = ("interface", "channel", "bitrate")


# ---------------------------------------------------------------------------- errors


class ConfigFileError(ConfigError):
    """Every problem of one configuration, one per line (``problems``), raised once."""

    def __init__(self, path: str | os.PathLike[str], problems: Sequence[str]) -> None:
        self.path = Path(path)
        self.problems = list(problems)
        super().__init__("\n".join(self.problems))


def _raise_if_any(report: Report, path: str | os.PathLike[str]) -> None:
    """Raise every problem found as one error (the report is generic; this error is ours)."""
    if report.problems:
        raise ConfigFileError(path, report.problems)


def _frozen_map(items: Mapping[str, Any]) -> Mapping[str, Any]:
    return types.MappingProxyType(dict(items))


# ---------------------------------------------------------------------------- endpoints


def read_endpoints(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The JSON endpoints file of ``hubotd twin --endpoints FILE``; ConfigError if unusable."""
    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigFileError(
            p,
            [
                f"{p}: no such endpoints file: expected the file a running "
                "`hubotd twin --endpoints FILE` writes once its devices answer"
            ],
        ) from None
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise ConfigFileError(
            p, [f"{p}: unreadable endpoints file: {one_line(str(exc))}; expected JSON"]
        ) from None
    if not isinstance(data, dict):
        raise ConfigFileError(p, [f"{p}: {show(data)}: expected a JSON object"])
    return data


def _bus_from_endpoints(
    bus: BusSettings,
    endpoints: Mapping[str, Any],
    report: Report,
    where: str,
    source: Path | None,
) -> BusSettings:
    """``bus`` with its port or CAN link taken from a twin's endpoints (problems → report)."""
    section = bus.endpoints_section
    entries = endpoints.get(section)
    if not isinstance(entries, Mapping) or bus.name not in entries:
        have = ", ".join(entries) if isinstance(entries, Mapping) else "none"
        report.note(
            where,
            f"the endpoints have no {section}.{bus.name} entry for {bus.kind} bus "
            f"{bus.name!r} (their {section} entries: {have})",
        )
        return bus
    attach = BUS_KINDS[bus.kind].attach
    return attach(
        bus, endpoints[section][bus.name], report, f"{where} {section}.{bus.name}", source
    )


def _serial_endpoint(
    bus: DynamixelBusSettings | FeetechBusSettings,
    entry: object,
    report: Report,
    key: str,
    source: Path | None,
) -> BusSettings:
    """A serial bus on the twin's pty ``entry``."""
    if not isinstance(entry, str) or not entry or entry == TWIN:
        report.bad(key, entry, "the path of the twin's serial device (a pty)")
        return bus
    return bus.with_port(entry, source)


def _can_endpoint(
    bus: CANSimpleBusSettings, entry: object, report: Report, key: str, source: Path | None
) -> BusSettings:
    """A CAN bus on the twin's link ``entry`` (interface, channel, bitrate, options)."""
    if not isinstance(entry, Mapping):
        report.bad(key, entry, "an object with interface, channel, bitrate")
        return bus
    interface = entry.get("interface")
    channel = entry.get("channel")
    bitrate = entry.get("bitrate")
    problems = len(report.problems)
    if interface not in CAN_INTERFACES:
        report.bad(f"{key}.interface", interface, "a python-can interface")
    if channel is not None and not isinstance(channel, str | int):
        report.bad(f"{key}.channel", channel, "a string or an integer")
    if bitrate is not None and not is_int(bitrate):
        report.bad(f"{key}.bitrate", bitrate, "an integer (bit/s)")
    options = {k: v for k, v in entry.items() if k not in _CAN_LINK_KEYS}
    for k, v in options.items():
        if not isinstance(v, str | int | float | bool):
            report.bad(f"{key}.{k}", v, "a string, number or boolean")
    if len(report.problems) > problems:
        return bus
    return replace(
        bus,
        interface=str(interface),
        channel=channel,
        bitrate=bitrate,
        options=_frozen_map(options),
        endpoints_file=source,
    )


def apply_endpoints(
    config: HubotConfig,
    endpoints: Mapping[str, Any],
    *,
    source: str | os.PathLike[str] | None = None,
) -> HubotConfig:
    """A copy of ``config`` whose every bus is on a separate twin's links.

    ``endpoints`` is what ``hubotd twin --endpoints FILE`` writes (:func:`read_endpoints`)::

        {"serial": {"dxl": "/dev/pts/3"},
         "can": {"can": {"interface": "slcan", "channel": "/dev/pts/4", "bitrate": 1000000}}}

    A Dynamixel bus takes its ``port`` from ``serial.<bus name>``; a CANSimple bus takes
    interface, channel and bitrate from ``can.<bus name>`` (its ``options`` are replaced by any
    further keys there, since they belonged to the other interface). Every bus must have an
    entry: a bus left on hardware while the rest drives the twin would be a surprise.
    """
    where = str(source) if source is not None else "endpoints"
    report = Report(str(config.source))
    src = Path(source) if source is not None else None
    buses = {
        name: _bus_from_endpoints(bus, endpoints, report, where, src)
        for name, bus in config.buses.items()
    }
    _raise_if_any(report, config.source)
    return replace(config, buses=_frozen_map(buses))


# ---------------------------------------------------------------------------- sections


def _control(top: Table) -> ControlSettings:
    d = ControlSettings()
    t = top.table("control")
    if t is None:
        return d
    rate = t.number("rate_hz", d.rate_hz, "a rate in Hz, 1..1000", lambda v: 1 <= v <= 1000)
    policy = t.choice("stop_policy", d.stop_policy.value, [p.value for p in StopPolicy])
    park = t.number(
        "park_timeout_s", d.park_timeout_s, "a time in s, 0 < t <= 60", lambda v: 0 < v <= 60
    )
    estop = t.choice("estop_policy", d.estop_policy, ["hold", "torque_off"])
    rt = t.integer(
        "realtime_priority",
        d.realtime_priority,
        "0 (the normal scheduler) or a SCHED_FIFO priority 1..99",
        lambda v: 0 <= v <= 99,
    )
    t.finish()
    return ControlSettings(
        rate_hz=d.rate_hz if rate is None else rate,
        stop_policy=d.stop_policy if policy is None else StopPolicy(policy),
        park_timeout_s=d.park_timeout_s if park is None else park,
        estop_policy=d.estop_policy if estop is None else estop,
        realtime_priority=d.realtime_priority if rt is None else rt,
    )


def _parts(top: Table, joints: Mapping[str, JointSettings]) -> dict[str, tuple[str, ...]]:
    """``[parts]``: part name = [joint, ...]; each joint of the configuration in one part at
    most (a joint no part names is a part of its own)."""
    t = top.table("parts")
    if t is None:
        return {}
    out: dict[str, tuple[str, ...]] = {}
    owner: dict[str, str] = {}
    for name in list(t.data):
        if not BUS_NAME_PATTERN.fullmatch(name):
            t.report.bad(t.dotted(name), name, "a part name of letters, digits, '_' or '-'")
            t.known.append(name)
            continue
        members = t.list_of(
            name,
            (),
            "a list of joint names",
            lambda v: isinstance(v, str) and v in joints,
            f"a joint of [joints] ({', '.join(joints)})",
        )
        for joint in members:
            if joint in owner:
                t.report.bad(
                    t.dotted(name),
                    joint,
                    f"a joint in one part only ({joint} is in {owner[joint]})",
                )
            owner.setdefault(joint, name)
        if members:
            out[name] = tuple(dict.fromkeys(members))
    t.finish()
    return out


def _twin(top: Table, base_dir: Path) -> Realism:
    """``[twin]``: how rough the in-process twin's wires are (``realism``: a shipped profile's
    name or a TOML file, relative to this file); the profile itself is read and checked now,
    so a bad one is refused with the configuration."""
    t = top.table("twin")
    if t is None:
        return Realism()
    spec = t.string("realism", "ideal", f"one of {', '.join(REALISM_NAMES)} or a TOML file")
    t.finish()
    if spec is None:
        return Realism()
    try:
        return load_realism(spec if spec in REALISM_NAMES else resolve_path(base_dir, spec))
    except ValueError as exc:
        t.report.note("twin.realism", str(exc))
        return Realism()


def _base(top: Table, joints: Mapping[str, JointSettings]) -> BaseSettings | None:
    """``[base]``: the differential-drive base's wheel joints (left, right) and geometry."""
    t = top.table("base")
    if t is None:
        return None
    velocity = [n for n, j in joints.items() if j.config.mode is ControlMode.VELOCITY]
    wheels = t.value(
        "wheels",
        REQUIRED,
        lambda v: (
            isinstance(v, list)
            and len(v) == 2
            and len(set(v)) == 2
            and all(isinstance(w, str) and w in velocity for w in v)
        ),
        tuple,
        f"[left, right]: two velocity joints of [joints] ({', '.join(velocity) or 'none'})",
    )
    d = BaseSettings(wheels=("", ""))
    positive = "a length in m, 0 < x <= 10"
    radius = t.number("wheel_radius", d.wheel_radius, positive, lambda v: 0 < v <= 10)
    track = t.number("track", d.track, positive, lambda v: 0 < v <= 10)
    linear = t.number(
        "max_linear", d.max_linear, "a speed in m/s, 0 < v <= 10", lambda v: 0 < v <= 10
    )
    angular = t.number(
        "max_angular", d.max_angular, "a rate in rad/s, 0 < w <= 20", lambda v: 0 < v <= 20
    )
    t.finish()
    if wheels is None:
        return None
    return BaseSettings(
        wheels=(wheels[0], wheels[1]),
        wheel_radius=d.wheel_radius if radius is None else radius,
        track=d.track if track is None else track,
        max_linear=d.max_linear if linear is None else linear,
        max_angular=d.max_angular if angular is None else angular,
    )


def _database(top: Table, base_dir: Path) -> Path:
    t = top.table("database")
    if t is None:
        return default_database_path()
    text = t.string("path", None, "a file path (relative to the config file's directory)", bool)
    t.finish()
    return default_database_path() if text is None else resolve_path(base_dir, text)


def _record(top: Table, base_dir: Path) -> RecordSettings | None:
    """``[record]``: None when absent (nothing recorded unless ``--record`` asks)."""
    t = top.table("record")
    if t is None:
        return None
    d = RecordSettings(directory=None)
    text = t.string(
        "directory", REQUIRED, "a directory path (relative to the config file's directory)", bool
    )
    mib = t.number(
        "max_file_mib",
        d.max_file_bytes / 2**20,
        "a file size in MiB, 1..65536",
        lambda v: 1 <= v <= 65536,
    )
    age = t.number(
        "max_file_s", d.max_file_s, "a file age in s, 10..604800", lambda v: 10 <= v <= 604800
    )
    size = t.integer(
        "queue_size", d.queue_size, "messages, 100..10000000", lambda v: 100 <= v <= 10_000_000
    )
    flush = t.number("flush_s", d.flush_s, "a time in s, 0.05..60", lambda v: 0.05 <= v <= 60)

    def flag(name: str, default: bool) -> bool:
        value = t.value(name, default, lambda v: isinstance(v, bool), bool, "true or false")
        return default if value is None else value

    raw = flag("raw", d.raw)
    candump = flag("candump", d.candump)
    live = flag("live", d.live)
    host = t.string("live_host", d.live_host, "an IP address, e.g. 127.0.0.1", bool)
    port = t.integer("live_port", d.live_port, "a TCP port, 1..65535", lambda v: 1 <= v <= 65535)
    camera = t.number(
        "camera_fps", d.camera_fps, "frames per second, 0 (off) .. 30", lambda v: 0 <= v <= 30
    )
    profile = t.choice("profile", d.profile, PROFILES)
    t.finish()
    if host is not None and not is_loopback(f"tcp/{host}:1"):
        t.report.note(
            t.dotted("live_host"),
            f"{host!r} is not loopback: the live view has no authentication, so it binds "
            "127.0.0.1 only; reach it from elsewhere through an SSH tunnel (docs/recording.md)",
        )
    return RecordSettings(
        directory=None if text is None else resolve_path(base_dir, text),
        max_file_bytes=int((mib if mib is not None else d.max_file_bytes / 2**20) * 2**20),
        max_file_s=age if age is not None else d.max_file_s,
        queue_size=size if size is not None else d.queue_size,
        flush_s=flush if flush is not None else d.flush_s,
        raw=raw,
        candump=candump,
        live=live,
        live_host=host if host is not None else d.live_host,
        live_port=port if port is not None else d.live_port,
        camera_fps=camera if camera is not None else d.camera_fps,
        profile=profile if profile is not None else d.profile,
    )


def _is_loopback(endpoint: str) -> bool:
    return is_loopback(endpoint)


def _endpoints(t: Table, name: str, default: tuple[str, ...]) -> tuple[str, ...]:
    """A list of Zenoh endpoints; a list that is not one keeps ``default`` (reported)."""
    return t.list_of(
        name,
        default,
        'a list of Zenoh endpoints "PROTOCOL/ADDRESS", e.g. ["tcp/127.0.0.1:7447"]',
        lambda v: isinstance(v, str) and bool(ENDPOINT_PATTERN.fullmatch(v)),
        'an endpoint "PROTOCOL/ADDRESS"',
    )


def _zenoh(top: Table) -> ZenohSettings:
    d = ZenohSettings()
    t = top.table("zenoh")
    if t is None:
        return d
    listen = _endpoints(t, "listen", d.listen)
    connect = _endpoints(t, "connect", d.connect)
    block = t.string("config_json5", None, "a JSON5 object as a string, e.g. '''{...}'''")
    max_bytes = t.integer(
        "max_payload_bytes",
        d.max_payload_bytes,
        "a payload size in bytes, 1024..16777216",
        lambda v: 1024 <= v <= 16 * 1024 * 1024,
    )
    rate = t.number(
        "query_rate",
        d.query_rate,
        "queries per second per key and sender, 1..100000",
        lambda v: 1 <= v <= 100_000,
    )
    reset_rate = t.number(
        "reset_rate",
        d.reset_rate,
        "resets per second per sender, 0.1..100000",
        lambda v: 0.1 <= v <= 100_000,
    )
    t.finish()
    usrpwd = mtls = False
    if block is not None:
        try:
            usrpwd, mtls = authentication(block)
        except Exception as exc:  # zenoh raises ZError, not a subclass of anything useful
            reason = one_line(str(exc))
            t.report.bad(t.dotted("config_json5"), block, f"a valid JSON5 zenoh config ({reason})")
            block = None
    if not listen and not connect:
        t.report.note(
            t.dotted("listen"), "no endpoint to listen on or connect to: expected at least one"
        )
    # Mutual TLS only guards tls/quic links; any other link needs usrpwd.
    for i in unauthenticated_listen(listen, usrpwd=usrpwd, mtls=mtls):
        t.report.bad(f"{t.dotted('listen')}[{i}]", listen[i], EXPOSED_LISTEN_EXPECTED)
    return ZenohSettings(
        listen=listen,
        connect=connect,
        config_json5=block,
        max_payload_bytes=max_bytes if max_bytes is not None else d.max_payload_bytes,
        query_rate=rate if rate is not None else d.query_rate,
        reset_rate=reset_rate if reset_rate is not None else d.reset_rate,
    )


def _dynamixel_field_defaults() -> dict[str, Any]:
    return {f.name: f.default for f in fields(DynamixelBusConfig)}


#: Per DynamixelBusConfig field: (TOML type check, converter, expectation, range check).
_DXL_KEYS: Final[Mapping[str, tuple[Check, Callable[[Any], Any], str, Check | None]]] = {
    "baudrate": (
        is_int,
        int,
        "a Dynamixel baud rate in bit/s: " + ", ".join(str(b) for b in DYNAMIXEL_BAUDRATES),
        lambda v: v in DYNAMIXEL_BAUDRATES,
    ),
    "model": (
        lambda v: isinstance(v, str),
        str,
        "a Dynamixel model: " + ", ".join(t.model for t in MODELS.values()),
        lambda v: any(t.model.lower() == v.lower() for t in MODELS.values()),
    ),
    "timeout": (is_number, float, "a time in s, 0 < t <= 1", lambda v: 0 < v <= 1.0),
    "retries": (is_int, int, "an integer 0..10", lambda v: 0 <= v <= 10),
    "setup_timeout": (is_number, float, "a time in s, 0 < t <= 2", lambda v: 0 < v <= 2.0),
    "setup_retries": (is_int, int, "an integer 0..10", lambda v: 0 <= v <= 10),
    "fault_after": (is_int, int, "an integer 1..1000 (reads)", lambda v: 1 <= v <= 1000),
    "return_delay": (
        is_number,
        float,
        f"a time in s, 0..{_RETURN_DELAY_MAX:.6f} (2 µs steps)",
        lambda v: 0 <= v <= _RETURN_DELAY_MAX,
    ),
    "bus_watchdog": (
        is_number,
        float,
        f"a time in s, 0 (off) .. {_BUS_WATCHDOG_MAX:.2f} (20 ms steps)",
        lambda v: 0 <= v <= _BUS_WATCHDOG_MAX,
    ),
    "profile_acceleration": (
        is_number,
        float,
        "an acceleration in rad/s² >= 0 (0 = the servo's maximum)",
        lambda v: v >= 0,
    ),
    "slow_every": (is_int, int, "an integer 2..1000 (cycles)", lambda v: 2 <= v <= 1000),
    "probe_every": (is_int, int, "an integer 1..10000 (cycles)", lambda v: 1 <= v <= 10_000),
    "fast_read": (lambda v: isinstance(v, bool), bool, "true or false (omit: automatic)", None),
}

_ODRIVE_TIMES: Final = {
    "heartbeat_timeout": "a time in s, 0 < t <= 10",
    "watchdog_timeout": "a time in s, 0 < t <= 10",
    "request_timeout": "a time in s, 0 < t <= 10",
    "estimate_timeout": "a time in s, 0 < t <= 10",
    "telemetry_period": "a time in s, 0 < t <= 10",
    "send_timeout": "a time in s, 0 < t <= 10",
    "watchdog_max": "a time in s, 0 < t <= 10, at least watchdog_timeout",
}


def _endpoints_file(t: Table, base_dir: Path) -> tuple[Path | None, dict[str, Any] | None]:
    text = t.string("endpoints_file", None, "the path of a `hubotd twin` endpoints file", bool)
    if text is None:
        return None, None
    path = resolve_path(base_dir, text)
    try:
        return path, read_endpoints(path)
    except ConfigFileError as exc:
        reason = exc.problems[0].split(": ", 1)[1]
        t.report.bad(t.dotted("endpoints_file"), text, f"a readable endpoints file ({reason})")
        return path, None


def _attach_endpoints(
    t: Table, bus: BusSettings, endpoints: Mapping[str, Any], path: Path
) -> BusSettings | None:
    """``bus`` on the links an endpoints file names, or None (with the problem reported)."""
    before = len(t.report.problems)
    where = f"{t.dotted('endpoints_file')} ({path})"
    found = _bus_from_endpoints(bus, endpoints, t.report, where, path)
    return None if len(t.report.problems) > before else found


def _dynamixel_bus(t: Table, name: str, base_dir: Path) -> BusSettings | None:
    defaults = _dynamixel_field_defaults()
    port_expected = f"a serial port path, or {TWIN!r} (the in-process twin)"
    port = t.string("port", None, port_expected, bool)
    endpoints_path, endpoints = _endpoints_file(t, base_dir)
    kwargs: dict[str, Any] = {}
    hints = get_type_hints(DynamixelBusConfig)
    for key in defaults:
        if key == "port":
            continue
        if key in _DXL_KEYS:
            is_type, convert, expected, check = _DXL_KEYS[key]
            kwargs[key] = t.value(key, defaults[key], is_type, convert, expected, check)
            continue
        # A setting the driver gained after this table was written: typed by its annotation,
        # range-checked by DynamixelBusConfig itself.
        t.known.append(key)
        kwargs[key] = defaults[key]
        if t.has(key):
            good, converted, expected = _convert(t.data[key], hints[key])
            kwargs[key] = converted if good else None
            if not good:
                t.report.bad(t.dotted(key), t.data[key], expected)
    t.finish()
    bad = any(kwargs[k] is None and t.has(k) for k in kwargs)
    return _serial_bus(
        t,
        port,
        port_expected,
        (endpoints_path, endpoints),
        None if bad else lambda at: DynamixelBusSettings(name, DynamixelBusConfig(at, **kwargs)),
    )


def _serial_bus(
    t: Table,
    port: str | None,
    port_expected: str,
    endpoints: tuple[Path | None, dict[str, Any] | None],
    make: Callable[[str], BusSettings] | None,
) -> BusSettings | None:
    """The end of every serial kind's parser: exactly one of ``port`` and ``endpoints_file``,
    the settings made on the port (``make``; None when a key was reported bad already, so only
    the link is checked), and a twin's endpoints attached."""
    endpoints_path, entries = endpoints
    if t.has("port") and t.has("endpoints_file"):
        t.report.bad(t.dotted("endpoints_file"), t.data["endpoints_file"], "port or it, not both")
        return None
    if not t.has("port") and not t.has("endpoints_file"):
        t.report.missing(t.dotted("port"), f"{port_expected}; or an endpoints_file")
        return None
    if make is None:
        return None
    try:
        bus = make(port or TWIN)
    except ConfigError as exc:
        t.report.note(t.key, str(exc))
        return None
    if endpoints_path is not None:
        return None if entries is None else _attach_endpoints(t, bus, entries, endpoints_path)
    return None if port is None else bus


def _feetech_bus(t: Table, name: str, base_dir: Path) -> BusSettings | None:
    """A ``kind = "feetech"`` table: its port (or endpoints file) and the driver's settings,
    each typed by its annotation and range-checked by FeetechBusConfig itself."""
    port_expected = f"a serial port path, or {TWIN!r} (the in-process twin)"
    port = t.string("port", None, port_expected, bool)
    endpoints_path, endpoints = _endpoints_file(t, base_dir)
    hints = get_type_hints(FeetechBusConfig)
    kwargs: dict[str, Any] = {}
    for f in fields(FeetechBusConfig):
        if f.name == "port":
            continue
        t.known.append(f.name)
        kwargs[f.name] = f.default
        if t.has(f.name):
            good, converted, expected = _convert(t.data[f.name], hints[f.name])
            kwargs[f.name] = converted if good else None
            if not good:
                t.report.bad(t.dotted(f.name), t.data[f.name], expected)
    t.finish()
    bad = any(v is None for v in kwargs.values())
    return _serial_bus(
        t,
        port,
        port_expected,
        (endpoints_path, endpoints),
        None if bad else lambda at: FeetechBusSettings(name, FeetechBusConfig(at, **kwargs)),
    )


def _watchdog_endpoints(
    t: Table, base_dir: Path, real: bool
) -> WatchdogEndpoints | Required | None:
    """``watchdog_endpoints``: {flat_endpoints = FILE}, {timeout, enable}, or "unchanged";
    REQUIRED = bad. A real bus (not the twin) must say which: the ids differ between firmware
    builds, and the twin's defaults written to a real ODrive would set something else."""
    name = "watchdog_endpoints"
    t.known.append(name)
    expected = (
        '{flat_endpoints = "FILE"} (the ODrive firmware\'s flat_endpoints.json: its ids, only for '
        "the firmware and board it names), {timeout = ID, enable = ID} (ids checked against that "
        'file), or "unchanged" (the watchdog as set with odrivetool and saved)'
    )
    if not t.has(name):
        if real:
            t.report.missing(t.dotted(name), f"on a real CAN bus: {expected}")
            return REQUIRED
        return DEFAULT_WATCHDOG_ENDPOINTS
    raw = t.data[name]
    if raw == "unchanged":
        return None
    if (
        isinstance(raw, dict)
        and set(raw) == {"flat_endpoints"}
        and isinstance(raw["flat_endpoints"], str)
    ):
        path = Path(raw["flat_endpoints"])
        try:
            return WatchdogEndpoints.from_flat_endpoints(
                path if path.is_absolute() else base_dir / path
            )
        except ValueError as exc:
            t.report.bad(t.dotted(name), raw, f"{expected}; {exc}")
            return REQUIRED
    if (
        not isinstance(raw, dict)
        or set(raw) != {"timeout", "enable"}
        or not all(is_int(v) and 0 <= v <= 0xFFFF for v in raw.values())
    ):
        t.report.bad(t.dotted(name), raw, expected)
        return REQUIRED
    return WatchdogEndpoints(timeout=raw["timeout"], enable=raw["enable"])


#: python-can interfaces that cannot open anything without a channel (a device or a port).
_CHANNEL_NEEDED: Final = ("socketcan", "slcan", "serial")


def _cansimple_bus(t: Table, name: str, base_dir: Path) -> BusSettings | None:
    interfaces = (*CAN_INTERFACES, TWIN)
    interface = t.string(
        "interface",
        None,
        f"a python-can interface ({', '.join(CAN_INTERFACES)}; not udp_multicast, which puts "
        f"the motor bus on the network) or {TWIN!r}",
        lambda v: v in interfaces,
    )
    channel = t.value(
        "channel",
        None,
        lambda v: isinstance(v, str | int) and not isinstance(v, bool),
        lambda v: v,
        "a CAN channel: a string (can0, a device path) or an integer",
    )
    bitrate = t.integer(
        "bitrate",
        1_000_000,
        "a CAN bit rate in bit/s, 10000..1000000",
        lambda v: 10_000 <= v <= 1_000_000,
    )
    endpoints_path, endpoints = _endpoints_file(t, base_dir)
    options: dict[str, Any] = {}
    opt = t.table("options")
    if opt is not None:
        opt.known.extend(opt.data)  # free-form: passed through to can.Bus
        for key, value in opt.data.items():
            if key in _CAN_LINK_KEYS:
                opt.report.bad(opt.dotted(key), value, f"no {key} here: set {t.dotted(key)}")
            elif not isinstance(value, str | int | float | bool):
                opt.report.bad(opt.dotted(key), value, "a string, number or boolean")
            else:
                options[key] = value
    odrive: dict[str, Any] = {}
    for key, expected in _ODRIVE_TIMES.items():
        odrive[key] = t.number(key, ODRIVE_DEFAULTS[key], expected, lambda v: 0 < v <= 10)
    odrive["current_limit"] = t.number(
        "current_limit",
        ODRIVE_DEFAULTS["current_limit"],
        "a current in A, 0 < I <= 120",
        lambda v: 0 < v <= 120,
    )
    odrive["trap_accel"] = t.number(
        "trap_accel",
        ODRIVE_DEFAULTS["trap_accel"],
        "an acceleration in rad/s², 0 < a <= 10000",
        lambda v: 0 < v <= 10_000,
    )
    odrive["watchdog_margin"] = t.number(
        "watchdog_margin",
        ODRIVE_DEFAULTS["watchdog_margin"],
        "a factor 1..20 (times the loop's longest gap)",
        lambda v: 1 <= v <= 20,
    )
    if (
        odrive["watchdog_max"] is not None
        and odrive["watchdog_timeout"] is not None
        and odrive["watchdog_max"] < odrive["watchdog_timeout"]
    ):
        t.report.bad(
            t.dotted("watchdog_max"),
            odrive["watchdog_max"],
            f"at least watchdog_timeout ({odrive['watchdog_timeout']:g} s)",
        )
        odrive["watchdog_max"] = None
    odrive["fault_after"] = t.integer(
        "fault_after",
        ODRIVE_DEFAULTS["fault_after"],
        "an integer 1..1000 (reads)",
        lambda v: 1 <= v <= 1000,
    )
    real = not t.has("endpoints_file") and t.data.get("interface") != TWIN
    watchdog = _watchdog_endpoints(t, base_dir, real)
    t.finish()
    link_keys = [k for k in (*_CAN_LINK_KEYS, "options") if t.has(k)]
    if t.has("endpoints_file") and link_keys:
        t.report.bad(
            t.dotted("endpoints_file"),
            t.data["endpoints_file"],
            f"either it or {', '.join(link_keys)}, not both",
        )
        return None
    if not t.has("endpoints_file") and not t.has("interface"):
        t.report.missing(
            t.dotted("interface"),
            f"a python-can interface (e.g. socketcan), {TWIN!r}, or an endpoints_file",
        )
        return None
    if (
        isinstance(watchdog, Required)
        or any(v is None for v in odrive.values())
        or any(v is None and t.has(k) for k, v in (("channel", channel), ("bitrate", bitrate)))
        or (t.has("interface") and interface is None)
        or (opt is None and t.has("options"))
    ):
        return None
    bus = CANSimpleBusSettings(
        name,
        interface=interface or TWIN,
        channel=channel,
        bitrate=bitrate,
        options=_frozen_map(options),
        odrive=ODriveSettings(watchdog_endpoints=watchdog, **odrive),
    )
    if endpoints_path is not None:
        if endpoints is None:
            return None
        return _attach_endpoints(t, replace(bus, bitrate=None), endpoints, endpoints_path)
    if interface in _CHANNEL_NEEDED and channel is None:
        t.report.missing(t.dotted("channel"), f"the channel of interface {interface!r}")
        return None
    return bus


class BusKind(NamedTuple):
    """How the configuration reads one bus kind: ``parse`` a ``[buses.<name>]`` table of it
    (the settings, or None with the problems reported), ``attach`` it to the entry of a twin's
    endpoints file (its settings' ``endpoints_section``) for that bus."""

    parse: Callable[[Table, str, Path], BusSettings | None]
    attach: Callable[[Any, object, Report, str, Path | None], BusSettings]
    #: A joint's ``id`` on a bus of the kind: what it is, and the largest (the least is 0).
    device_id: tuple[str, int]


#: The bus kinds a configuration may name, keyed by ``kind`` (each has its driver in
#: hubotd.config.buses.BUILDERS). A new motor family is a driver module, its settings class in
#: hubotd.config.schema, and an entry here and there.
BUS_KINDS: Final[Mapping[str, BusKind]] = types.MappingProxyType(
    {
        "dynamixel": BusKind(_dynamixel_bus, _serial_endpoint, ("a Dynamixel id", dx.MAX_ID)),
        "cansimple": BusKind(
            _cansimple_bus, _can_endpoint, ("a CANSimple node id", cs.NODE_ID_MAX)
        ),
        "feetech": BusKind(_feetech_bus, _serial_endpoint, ("a Feetech id", fe.MAX_ID)),
    }
)


def _buses(top: Table, base_dir: Path) -> tuple[dict[str, BusSettings], dict[str, str]]:
    """The buses that validated, and the kind of every bus named (for the joints' checks)."""
    buses: dict[str, BusSettings] = {}
    kinds: dict[str, str] = {}
    t = top.table("buses", required=True)
    if t is None:
        return buses, kinds
    t.known.extend(t.data)
    if not t.data:
        t.report.missing(f"{t.key}.<name>", "at least one [buses.<name>] table")
    for name, raw in t.data.items():
        key = t.dotted(name)
        if not isinstance(raw, dict):
            one_of = " or ".join(json.dumps(k) for k in BUS_KINDS)
            t.report.bad(key, raw, f"a table [{key}] with kind = {one_of}")
            continue
        if not BUS_NAME_PATTERN.fullmatch(name):
            t.report.bad(key, name, "a bus name of letters, digits, '_' or '-'")
        b = Table(t.report, key, raw)
        known = ", ".join(json.dumps(k) for k in BUS_KINDS)
        kind = b.string(
            "kind",
            REQUIRED,
            f"a bus kind a driver module provides: {known}",
            lambda v: v in BUS_KINDS,
        )
        kinds[name] = kind or ""
        if kind is None:
            continue  # its other keys cannot be checked without knowing what it is
        bus = BUS_KINDS[kind].parse(b, name, base_dir)
        if bus is None:
            continue
        if bus.twin and kind not in EMULATED_KINDS:
            twin = ", ".join(sorted(EMULATED_KINDS))
            b.report.bad(
                b.dotted(bus.link_key),
                TWIN,
                f"a real link: the twin emulates only the bus kinds {twin}",
            )
            continue
        buses[name] = bus
    return buses, kinds


def _joint(
    t: Table,
    name: str,
    kinds: Mapping[str, str],
    urdf: Mapping[str, UrdfJoint],
) -> JointSettings | None:
    bus = t.string("bus", REQUIRED, "the name of a [buses.<name>] table", bool)
    kind = kinds.get(bus or "")
    if bus is not None and bus not in kinds:
        known = ", ".join(kinds) or "none"
        t.report.bad(t.dotted("bus"), bus, f"one of the configured buses ({known})")
    # A joint on a bus that did not parse is still checked against the widest id range.
    known_kind = BUS_KINDS.get(kind or "")
    id_what, id_max = known_kind.device_id if known_kind else ("an id", dx.MAX_ID)
    device_id = t.integer("id", REQUIRED, f"{id_what} 0..{id_max}", lambda v: 0 <= v <= id_max)
    mode = t.choice("mode", ControlMode.POSITION.value, [m.value for m in ControlMode])
    offset = t.number(
        "offset",
        0.0,
        "a motor angle in rad (calibration data), |offset| <= 2π",
        lambda v: abs(v) <= 2 * math.pi,
    )
    direction = t.integer("direction", 1, "1 or -1", lambda v: v in (1, -1))
    homing_max = HOMING_OFFSETS_MAX.get(kind or "")
    homing = t.integer(
        "homing_offset",
        None,
        "a servo's Homing_Offset in its own units (hubotd motors calibrate writes it): on a "
        f"dynamixel bus pulses, |n| <= {HOMING_OFFSET_MAX} (the XM430's range); on a feetech "
        f"bus steps, |n| <= {FEETECH_OFFSET_MAX} (the STS3215's)",
        lambda v: homing_max is not None and abs(v) <= homing_max,
    )

    ref = urdf.get(name)
    if ref is not None and not ref.movable:
        t.report.note(t.key, f"joint {name!r} is fixed in the URDF: expected a movable joint")
        ref = None
    # Limits default to the URDF's; a config may narrow them, never widen them. A continuous
    # joint (the wheels) has no position limits in the URDF: it gets JointLimits' ±π, which
    # only matter in position mode. A joint the URDF does not name must state its limits.
    fallback = JointLimits()

    def urdf_limit(value: float | None) -> float | None:
        return value if value is not None and math.isfinite(value) else None

    lo = urdf_limit(ref.lower if ref else None)
    hi = urdf_limit(ref.upper if ref else None)
    vel = urdf_limit(ref.velocity if ref else None)
    eff = urdf_limit(ref.effort if ref else None)

    def default(urdf_value: float | None, own: float | None) -> float | Required | None:
        if urdf_value is not None:
            return urdf_value
        return own if ref is not None else REQUIRED

    def bound(what: str, urdf_value: float | None, side: str) -> str:
        """``what`` and the URDF's bound on it, e.g. "a position in rad >= the URDF's -0.8"."""
        if urdf_value is None:
            return what if ref is not None else f"{what} (the URDF has no joint {name!r})"
        return f"{what}{side} the URDF's {urdf_value:g} (narrower is allowed, wider is not)"

    pmin = t.number(
        "position_min",
        default(lo, fallback.position_min),
        bound("a position in rad", lo, " >="),
        lambda v: lo is None or v >= lo,
    )
    pmax = t.number(
        "position_max",
        default(hi, fallback.position_max),
        bound("a position in rad", hi, " <="),
        lambda v: hi is None or v <= hi,
    )
    vmax = t.number(
        "velocity_max",
        default(vel, fallback.velocity_max),
        bound("a speed in rad/s > 0", vel, ", <="),
        lambda v: v > 0 and (vel is None or v <= vel),
    )
    emax = t.number(
        "effort_max",
        eff,
        bound("a torque in N·m > 0", eff, ", <="),
        lambda v: v > 0 and (eff is None or v <= eff),
    )
    amax = t.number(
        "acceleration_max",
        DEFAULT_ACCELERATION_MAX,
        "an acceleration in rad/s², 0 < a <= 1000",
        lambda v: 0 < v <= 1000,
    )
    safe = t.number("safe_position", 0.0, "a position in rad within the joint's limits")
    policy = t.choice("limit_policy", LimitPolicy.CLAMP.value, [p.value for p in LimitPolicy])
    models = ", ".join(m.model for m in MODELS.values())
    model = t.string(
        "model",
        None,
        f"a Dynamixel model ({models}), and only on a dynamixel bus",
        lambda v: (
            kind == "dynamixel" and any(m.model.lower() == v.lower() for m in MODELS.values())
        ),
    )
    t.finish()

    if pmin is not None and pmax is not None and pmin > pmax:
        t.report.bad(t.dotted("position_min"), pmin, f"<= position_max ({pmax})")
        return None
    if (
        mode == ControlMode.POSITION.value
        and safe is not None
        and pmin is not None
        and pmax is not None
        and not pmin <= safe <= pmax
    ):
        t.report.bad(t.dotted("safe_position"), safe, f"a position in rad within [{pmin}, {pmax}]")
        return None
    if (
        bus is None
        or kind is None
        or device_id is None
        or mode is None
        or offset is None
        or direction is None
        or pmin is None
        or pmax is None
        or vmax is None
        or amax is None
        or safe is None
        or policy is None
        or (t.has("effort_max") and emax is None)
        or (t.has("model") and model is None)
        or (t.has("homing_offset") and homing is None)
        or not JOINT_NAME_PATTERN.fullmatch(name)
    ):
        return None
    try:
        config = JointConfig(
            name=name,
            device_id=device_id,
            mode=ControlMode(mode),
            offset=offset,
            direction=direction,
            limits=JointLimits(pmin, pmax, vmax, emax),
            safe_position=safe,
            limit_policy=LimitPolicy(policy),
            model=model_by_name(model).model if model else None,
            homing_offset=homing,
        )
    except (ConfigError, ValueError) as exc:
        t.report.note(t.key, str(exc))
        return None
    return JointSettings(bus=bus, config=config, acceleration_max=amax)


def _joints(
    top: Table, kinds: Mapping[str, str], urdf: Mapping[str, UrdfJoint]
) -> dict[str, JointSettings]:
    joints: dict[str, JointSettings] = {}
    t = top.table("joints", required=True)
    if t is None:
        return joints
    t.known.extend(t.data)
    if not t.data:
        t.report.missing(f"{t.key}.<name>", "at least one [joints.<name>] table")
    taken: dict[tuple[str, int], str] = {}
    for name, raw in t.data.items():
        key = t.dotted(name)
        if not JOINT_NAME_PATTERN.fullmatch(name):
            t.report.bad(key, name, "a joint name of letters, digits and '_'")
        if not isinstance(raw, dict):
            t.report.bad(key, raw, f"a table [{key}] with bus, id, ...")
            continue
        j = Table(t.report, key, raw)
        joint = _joint(j, name, kinds, urdf)
        # Duplicate ids are checked on the raw values, so that they are found even when
        # something else about the joint is wrong too.
        bus, device_id = raw.get("bus"), raw.get("id")
        if isinstance(bus, str) and isinstance(device_id, int) and is_int(device_id):
            other = taken.setdefault((bus, device_id), name)
            if other != name:
                j.report.bad(
                    j.dotted("id"),
                    device_id,
                    f"an id not used by another joint on bus {bus!r} ({other} has id {device_id})",
                )
                continue
        if joint is not None:
            joints[name] = joint
    return joints


_LEARNING: Final[Mapping[str, type[Any]]] = {
    "iga": IGAParams,
    "som": SOMParams,
    "fsvf": FSVFParams,
    "trials": TrialParams,
}

_IMITATION: Final[Mapping[str, type[Any]]] = {
    f.name: f.default_factory  # type: ignore[misc]
    for f in fields(ImitationSettings)
}


def _workspace_box(value: Any) -> Conversion:
    """A ``{lower = [x, y, z], upper = [x, y, z]}`` table as a :class:`WorkspaceBox`."""
    expected = "a table {lower = [x, y, z], upper = [x, y, z]} in metres, upper > lower"
    if not isinstance(value, dict) or set(value) != {"lower", "upper"}:
        return False, None, expected
    corners = [convert(value[k], tuple[float, float, float]) for k in ("lower", "upper")]
    if not all(ok for ok, _, _ in corners):
        return False, None, expected
    try:
        return True, WorkspaceBox(corners[0][1], corners[1][1]), expected
    except ValueError:
        return False, None, expected


#: The parameter fields of a class of this project that :func:`convert` cannot know.
_CONVERTERS: Final[Mapping[Any, Converter]] = {WorkspaceBox: _workspace_box}


def _convert(value: Any, hint: Any) -> Conversion:
    """(ok, converted, expectation) of a TOML value for a parameter field of type ``hint``."""
    return convert(value, hint, _CONVERTERS)


def _learning(top: Table) -> LearningSettings:
    return LearningSettings(**_param_tables(top, "learning", _LEARNING))


def _imitation(top: Table) -> ImitationSettings:
    return ImitationSettings(**_param_tables(top, "imitation", _IMITATION))


def _diagnosis(top: Table) -> DiagnosisParams:
    """``[diagnosis]``: its fields override :class:`DiagnosisParams`'s by name."""
    made = _param_tables(top, "", {"diagnosis": DiagnosisParams})
    params: DiagnosisParams = made.get("diagnosis", DiagnosisParams())
    return params


def _ros2(top: Table) -> Ros2Params:
    """``[ros2]``: its fields override :class:`Ros2Params`'s by name."""
    made = _param_tables(top, "", {"ros2": Ros2Params})
    params: Ros2Params = made.get("ros2", Ros2Params())
    return params


def _evaluation(top: Table) -> EvaluationParams:
    """``[evaluation]``: its fields override :class:`EvaluationParams`'s by name."""
    made = _param_tables(top, "", {"evaluation": EvaluationParams})
    params: EvaluationParams = made.get("evaluation", EvaluationParams())
    return params


def _param_tables(top: Table, name: str, classes: Mapping[str, type[Any]]) -> dict[str, Any]:
    """``[name.section]`` tables (``[section]`` for the name ""), each overriding fields of one
    frozen dataclass by name."""
    t = top.table(name) if name else top
    if t is None:
        return {}
    made: dict[str, Any] = {}
    for section, cls in classes.items():
        s = t.table(section)
        if s is None:
            continue
        hints = get_type_hints(cls)
        overrides: dict[str, Any] = {}
        ok = True
        for f in fields(cls):
            s.known.append(f.name)
            if f.name not in s.data:
                continue
            good, converted, expected = _convert(s.data[f.name], hints[f.name])
            if good:
                overrides[f.name] = converted
            else:
                s.report.bad(s.dotted(f.name), s.data[f.name], expected)
                ok = False
        s.finish()
        # Built even when a field was unusable (without it), so that the dataclass's own range
        # checks of the other fields are reported too.
        try:
            params = cls(**overrides)
            if ok:
                made[section] = params
        except (ValueError, TypeError) as exc:
            values = ", ".join(f"{k} = {show(s.data[k])}" for k in overrides)
            s.report.note(s.key, f"{exc} (given: {values})")
    if name:  # the top table is finished by the loader, once every table has been read
        t.finish()
    return made


def _check_watchdogs(
    report: Report, control: ControlSettings, buses: Mapping[str, BusSettings]
) -> None:
    """A watchdog shorter than a control period would stop the motors between two cycles."""
    period = control.period_s
    for name, bus in buses.items():
        watchdog = bus.watchdog()
        if watchdog is None:
            continue
        key, value = watchdog
        if value <= period:
            report.bad(
                f"buses.{name}.{key}",
                value,
                f"more than the control period ({period:g} s at control.rate_hz = "
                f"{control.rate_hz:g}), or the motors stop between two cycles",
            )


# ---------------------------------------------------------------------------- entry point


#: The XM430's Homing_Offset range (e-manual, address 20): ±1,044,479 pulses, ±255 turns.
HOMING_OFFSET_MAX = XM430_W350["Homing_Offset"].valid_max
#: The largest |Homing_Offset| of each servo kind that has one (the STS3215's: ±4095 steps).
HOMING_OFFSETS_MAX: Final[Mapping[str, int]] = types.MappingProxyType(
    {"dynamixel": HOMING_OFFSET_MAX, "feetech": FEETECH_OFFSET_MAX}
)
#: The keys a calibration file may set per joint (what ``hubotd motors calibrate`` measures).
CALIBRATION_KEYS = ("homing_offset", "position_min", "position_max")


def calibration_path(config: Path) -> Path:
    """The calibration file beside a configuration: ``hubot.toml`` → ``hubot.calibration.toml``."""
    return config.with_name(f"{config.stem}.calibration.toml")


def _merge_calibration(source: Path, data: dict[str, Any]) -> None:
    """Lay the calibration file beside ``source`` (if any) over its ``[joints.*]`` tables, so
    that every rule of the configuration (the URDF's limits above all) judges the measured
    values too. A calibration key the file may not set, or a joint the configuration lacks, is
    refused with the calibration file's name."""
    path = calibration_path(source)
    if not path.exists():
        return
    try:
        calib = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigFileError(source, [f"{path}: {one_line(str(exc))}: expected TOML"]) from None
    problems = []
    joints = data.get("joints") if isinstance(data.get("joints"), dict) else {}
    extra = sorted(set(calib) - {"joints", "calibrated"})
    if extra:
        problems.append(f"{path}: unknown table(s) {extra}: expected [joints.<name>] only")
    for name, values in (calib.get("joints") or {}).items():
        target = joints.get(name) if isinstance(joints, dict) else None
        if not isinstance(target, dict) or not isinstance(values, dict):
            problems.append(f"{path}: joints.{name}: not a joint of {source.name}")
            continue
        bad = sorted(set(values) - set(CALIBRATION_KEYS))
        if bad:
            problems.append(
                f"{path}: joints.{name}: {bad} cannot be calibrated: expected "
                f"{', '.join(CALIBRATION_KEYS)}"
            )
            continue
        target.update(values)
    if problems:
        raise ConfigFileError(source, problems)


def load_config(path: str | os.PathLike[str], *, urdf: Path = URDF_PATH) -> HubotConfig:
    """Read and validate one configuration file; :class:`ConfigFileError` lists every problem.

    Relative paths in the file (``database.path``, ``endpoints_file``) are relative to the
    file's directory. Joint limits default to the URDF's (``urdf``) for joints it names.
    """
    source = Path(path)
    report = Report(str(source))
    if source.is_dir():
        raise ConfigFileError(
            source, [f"{source}: a directory: expected a TOML configuration file"]
        )
    try:
        text = source.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigFileError(
            source, [f"{source}: no such file: expected a TOML configuration"]
        ) from None
    except UnicodeDecodeError:
        raise ConfigFileError(
            source, [f"{source}: not text (binary data): expected a UTF-8 TOML configuration"]
        ) from None
    except OSError as exc:
        raise ConfigFileError(
            source, [f"{source}: unreadable ({one_line(str(exc))}): expected UTF-8 TOML"]
        ) from None
    if not text.strip():
        # One line, not the three missing tables: an empty file is one mistake (a failed copy,
        # a redirect that truncated the file), and the example is where to start from.
        raise ConfigFileError(
            source,
            [
                f"{source}: empty: expected a TOML configuration "
                "(`hubotd config example` prints one)"
            ],
        )
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigFileError(source, [f"{source}: not valid TOML: {exc}"]) from None
    _merge_calibration(source, data)
    base_dir = source.resolve().parent
    top = Table(report, "", data)
    robot_id = top.string(
        "robot_id",
        REQUIRED,
        "a robot id of letters, digits, '_' or '-' (the Zenoh key prefix hubot/<id>/)",
        lambda v: bool(ROBOT_ID_PATTERN.fullmatch(v)),
    )
    control = _control(top)
    database_path = _database(top, base_dir)
    zenoh = _zenoh(top)
    buses, kinds = _buses(top, base_dir)
    joints = _joints(top, kinds, parse_joints(urdf))
    learning = _learning(top)
    imitation = _imitation(top)
    evaluation = _evaluation(top)
    diagnosis = _diagnosis(top)
    ros2 = _ros2(top)
    realism = _twin(top, base_dir)
    record = _record(top, base_dir)
    parts = _parts(top, joints)
    base = _base(top, joints)
    top.finish()
    _check_watchdogs(report, control, buses)
    if ros2.enabled and ros2.zenoh_mode == "client" and not zenoh.connect:
        # A client's only link is the router it connects to.
        report.note(
            "ros2.zenoh_mode",
            '"client" connects to the robot\'s rmw_zenohd: expected its endpoint in '
            '[zenoh] connect (e.g. ["tcp/127.0.0.1:7447"]), which is empty',
        )
    if evaluation.mode == "pairwise" and learning.fsvf.target != "baseline":
        # Pairwise scores are relative to their trial: only their differences from a unit's
        # recent mean mean anything, which is what the "baseline" target learns from.
        report.note(
            "evaluation.mode",
            'mode "pairwise" gives scores relative to the trial: it needs [learning.fsvf] '
            f'target = "baseline" (it is {learning.fsvf.target!r})',
        )
    _raise_if_any(report, source)
    assert robot_id is not None
    return HubotConfig(
        source=source,
        robot_id=robot_id,
        control=control,
        database_path=database_path,
        zenoh=zenoh,
        buses=_frozen_map(buses),
        joints=_frozen_map(joints),
        learning=learning,
        imitation=imitation,
        evaluation=evaluation,
        diagnosis=diagnosis,
        ros2=ros2,
        realism=realism,
        record=record,
        parts=types.MappingProxyType(parts),
        base=base,
    )
