"""The daemon's configuration: one TOML file, read with ``tomllib`` into frozen, typed objects.

Everything the daemon is told about its robot comes through here (DESIGN.md §4.2): the robot id,
the control loop, the buses and their drivers' settings, the joints (bus, id, calibration,
limits, safe pose), the knowledge database, Zenoh, and overrides of the learning parameters. The
drivers and models never read a file: :class:`HubotConfig` hands them their own objects
(:meth:`HubotConfig.joint_configs`, :meth:`~HubotConfig.dynamixel_settings`,
:meth:`~HubotConfig.can_kwargs`, :meth:`~HubotConfig.odrive_settings`,
:meth:`~HubotConfig.iga_params`, ...).

Validation collects every problem of a file (unknown key, wrong type, value out of range, joint
on an unknown bus, id used twice on a bus, a limit wider than the URDF's, ...) and raises one
:class:`ConfigFileError` that lists them, one per line, each naming the file, the dotted key, the
value and what was expected. ``docs/config.md`` is the reference of every key.

A bus whose ``port`` (Dynamixel) or ``interface`` (CANSimple) is :data:`TWIN` is attached by the
daemon to the in-process twin (``hubotd run --sim``); a bus with ``endpoints_file`` takes its
port or CAN settings from the endpoints file a separate ``hubotd twin`` process writes.
"""

from __future__ import annotations

import difflib
import inspect
import ipaddress
import json
import math
import os
import re
import tomllib
import types
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from enum import Enum
from pathlib import Path
from typing import Any, Final, Literal, TypeVar, Union, get_args, get_origin, get_type_hints

import can
import zenoh

from drivers.base import ControlMode, JointConfig, JointLimits, LimitPolicy
from drivers.cansimple import DEFAULT_WATCHDOG_ENDPOINTS, ODriveBus, WatchdogEndpoints
from drivers.dynamixel import DynamixelBusConfig
from drivers.errors import ConfigError
from hubotd.behaviour import BehaviourParams
from hubotd.perception.glove import GloveParams
from hubotd.perception.motion import MotionParams
from hubotd.perception.ssga1 import SSGA1Params
from hubotd.planning.iga import IGAParams
from hubotd.planning.kinematics import URDF_PATH, UrdfJoint, parse_joints
from hubotd.planning.ssga2 import ImageToWorkspace, SSGA2Params
from hubotd.zenoh_config import DEFAULT_ENDPOINT
from knowledge.gesture_som import GestureSOMParams
from knowledge.params import FSVFParams, SOMParams, TrialParams, WorkspaceBox
from knowledge.snn import SNNParams
from protocol import cansimple as cs
from protocol import dynamixel as dx
from protocol.control_table import MODELS, model_by_name

__all__ = [
    "CAN_INTERFACES",
    "CONFIG_DIR",
    "DEFAULT_ACCELERATION_MAX",
    "DYNAMIXEL_BAUDRATES",
    "TWIN",
    "TWIN_BUSES",
    "BusSettings",
    "CANSimpleBusSettings",
    "ConfigFileError",
    "ControlSettings",
    "DynamixelBusSettings",
    "HubotConfig",
    "JointSettings",
    "LearningSettings",
    "ODriveSettings",
    "StopPolicy",
    "ZenohSettings",
    "apply_endpoints",
    "default_database_path",
    "load_config",
    "read_endpoints",
    "sim_config_path",
]

#: The sentinel of a bus attached to the in-process twin: ``port = "twin"`` on a Dynamixel bus,
#: ``interface = "twin"`` on a CANSimple bus. The daemon hands such a bus the twin's own link
#: (``EmulatedRobot.serial_port`` / ``EmulatedRobot.can_kwargs``) instead of opening anything.
TWIN: Final = "twin"

#: The buses the twin emulates (``sim_backend/robot.py``: ``EmulatedRobot.endpoints()``), by
#: name and kind: only these may carry the :data:`TWIN` sentinel.
TWIN_BUSES: Final[Mapping[str, str]] = types.MappingProxyType(
    {"dxl": "dynamixel", "can": "cansimple"}
)

#: The repository's ``config/`` directory (the project is installed editable).
CONFIG_DIR = Path(__file__).resolve().parents[1] / "config"

#: Baud rates of the Dynamixel X series (Baud Rate register values 0..7), bit/s.
DYNAMIXEL_BAUDRATES: Final = (
    9600,
    57600,
    115_200,
    1_000_000,
    2_000_000,
    3_000_000,
    4_000_000,
    4_500_000,
)
#: Return Delay Time is a byte in 2 µs steps; 254 steps is the most the servo takes.
_RETURN_DELAY_MAX = 254 * 2e-6
#: The Bus Watchdog register is a byte in 20 ms steps, 1..127.
_BUS_WATCHDOG_MAX = 127 * 0.02

_ROBOT_ID = re.compile(r"[A-Za-z0-9_-]+")
_BUS_NAME = re.compile(r"[A-Za-z0-9_-]+")
_JOINT_NAME = re.compile(r"[A-Za-z0-9_]+")
_ENDPOINT = re.compile(r"[a-z][a-z0-9-]*/\S+")
#: Zenoh link protocols whose address is a host on a network (others are local to the machine).
_NETWORK_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")
#: python-can interfaces a config may name. ``udp_multicast`` is left out: it would put the
#: robot's motor bus on the network (DESIGN.md §9).
CAN_INTERFACES: Final = tuple(sorted(set(can.VALID_INTERFACES) - {"udp_multicast"}))
#: Keys of a twin endpoints file's CAN entry that are :class:`CANSimpleBusSettings` fields.
_CAN_LINK_KEYS = ("interface", "channel", "bitrate")


# ---------------------------------------------------------------------------- errors


class ConfigFileError(ConfigError):
    """Every problem of one configuration, one per line (``problems``), raised once."""

    def __init__(self, path: str | os.PathLike[str], problems: Sequence[str]) -> None:
        self.path = Path(path)
        self.problems = list(problems)
        super().__init__("\n".join(self.problems))


# ---------------------------------------------------------------------------- the objects


class StopPolicy(Enum):
    """What the daemon does with the motors when it stops (SIGTERM, ``hubotd run`` ending)."""

    HOLD = "hold"  # keep torque on at the present position
    PARK_THEN_TORQUE_OFF = "park_then_torque_off"  # move to the safe pose, then torque off


@dataclass(frozen=True, slots=True)
class ControlSettings:
    """The fixed-rate control loop and what happens on stop."""

    rate_hz: float = 100.0  # cycles per second (read all buses, behaviour step, write goals)
    stop_policy: StopPolicy = StopPolicy.PARK_THEN_TORQUE_OFF
    park_timeout_s: float = 3.0  # the bound on parking at the safe pose before torque goes off
    #: On e-stop: "hold" keeps torque on at the measured positions (an arm holding something
    #: does not drop it); "torque_off" cuts the motors' power (nothing can move under power).
    estop_policy: str = "hold"

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz


@dataclass(frozen=True, slots=True)
class ZenohSettings:
    """The daemon's Zenoh session (built by :func:`hubotd.zenoh_config.loopback_config`)."""

    listen: tuple[str, ...] = (DEFAULT_ENDPOINT,)
    connect: tuple[str, ...] = ()
    #: A user's JSON5 block (auth, TLS, access control) applied under the listen/connect
    #: endpoints above and the scouting switches, which always win.
    config_json5: str | None = None


@dataclass(frozen=True, slots=True)
class DynamixelBusSettings:
    """A Dynamixel Protocol 2.0 bus: the driver's own settings object and where they came from."""

    name: str
    config: DynamixelBusConfig
    endpoints_file: Path | None = None  # the twin endpoints file the port was read from

    @property
    def kind(self) -> Literal["dynamixel"]:
        return "dynamixel"

    @property
    def twin(self) -> bool:
        """True when the daemon attaches this bus to the in-process twin."""
        return self.config.port == TWIN


#: The keyword settings of :class:`drivers.cansimple.ODriveBus` that a config may set, with the
#: driver's own defaults (read from its signature, so the two cannot drift apart).
_ODRIVE_DEFAULTS: Final[Mapping[str, Any]] = types.MappingProxyType(
    {
        p.name: p.default
        for p in inspect.signature(ODriveBus.__init__).parameters.values()
        if p.kind is inspect.Parameter.KEYWORD_ONLY and p.name not in ("can_kwargs", "backoff")
    }
)


@dataclass(frozen=True, slots=True)
class ODriveSettings:
    """The keyword settings of :class:`drivers.cansimple.ODriveBus` (s, A, rad/s²)."""

    heartbeat_timeout: float = _ODRIVE_DEFAULTS["heartbeat_timeout"]
    fault_after: int = _ODRIVE_DEFAULTS["fault_after"]
    current_limit: float = _ODRIVE_DEFAULTS["current_limit"]
    watchdog_timeout: float = _ODRIVE_DEFAULTS["watchdog_timeout"]
    request_timeout: float = _ODRIVE_DEFAULTS["request_timeout"]
    estimate_timeout: float = _ODRIVE_DEFAULTS["estimate_timeout"]
    telemetry_period: float = _ODRIVE_DEFAULTS["telemetry_period"]
    send_timeout: float = _ODRIVE_DEFAULTS["send_timeout"]
    trap_accel: float = _ODRIVE_DEFAULTS["trap_accel"]
    #: None leaves the axis watchdog as it is configured on the ODrive.
    watchdog_endpoints: WatchdogEndpoints | None = _ODRIVE_DEFAULTS["watchdog_endpoints"]

    def kwargs(self) -> dict[str, Any]:
        """The keyword arguments of ``ODriveBus(name, joints, can_kwargs=..., **kwargs)``."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True, slots=True)
class CANSimpleBusSettings:
    """An ODrive CANSimple bus: the python-can link and the driver's settings."""

    name: str
    interface: str  # a python-can interface, or TWIN
    channel: str | int | None = None  # None: not passed (the interface's default)
    bitrate: int | None = 1_000_000  # bit/s; None: not passed
    #: Further ``can.Bus`` keyword arguments of the interface (``[buses.<name>.options]``).
    options: Mapping[str, str | int | float | bool] = field(
        default_factory=lambda: types.MappingProxyType({})
    )
    odrive: ODriveSettings = field(default_factory=ODriveSettings)
    endpoints_file: Path | None = None  # the twin endpoints file the link was read from

    @property
    def kind(self) -> Literal["cansimple"]:
        return "cansimple"

    @property
    def twin(self) -> bool:
        """True when the daemon attaches this bus to the in-process twin."""
        return self.interface == TWIN

    def can_kwargs(self) -> dict[str, Any]:
        """What goes to ``can.Bus`` (and ``ODriveBus(can_kwargs=...)``)."""
        if self.twin:
            raise ConfigError(
                f"bus {self.name!r} is attached to the in-process twin (interface = {TWIN!r}); "
                "it has no python-can settings of its own: use the twin's can_kwargs"
            )
        kwargs: dict[str, Any] = {"interface": self.interface}
        if self.channel is not None:
            kwargs["channel"] = self.channel
        if self.bitrate is not None:
            kwargs["bitrate"] = self.bitrate
        kwargs.update(self.options)
        return kwargs


BusSettings = DynamixelBusSettings | CANSimpleBusSettings


#: rad/s². The acceleration limit of a joint that does not set ``acceleration_max``: an arm
#: joint reaches its 1.5 rad/s in 0.3 s, smooth for a person within reach.
DEFAULT_ACCELERATION_MAX: Final = 5.0


@dataclass(frozen=True, slots=True)
class JointSettings:
    """One joint: its bus, the driver's joint object (id, calibration, limits), and the
    acceleration limit the trajectory executor plans within (rad/s²; not a driver setting)."""

    bus: str
    config: JointConfig
    acceleration_max: float = DEFAULT_ACCELERATION_MAX

    @property
    def name(self) -> str:
        return self.config.name


@dataclass(frozen=True, slots=True)
class LearningSettings:
    """The learning parameters: the papers' tables unless the config overrides a field."""

    iga: IGAParams = field(default_factory=IGAParams)
    som: SOMParams = field(default_factory=SOMParams)
    fsvf: FSVFParams = field(default_factory=FSVFParams)
    trials: TrialParams = field(default_factory=TrialParams)


@dataclass(frozen=True, slots=True)
class ImitationSettings:
    """The imitation and behaviour parameters (seed 2004): the paper's tables where it gives
    them, each other value with its reason next to its field."""

    glove: GloveParams = field(default_factory=GloveParams)
    ssga1: SSGA1Params = field(default_factory=SSGA1Params)
    motion: MotionParams = field(default_factory=MotionParams)
    snn: SNNParams = field(default_factory=SNNParams)
    gesture_som: GestureSOMParams = field(default_factory=GestureSOMParams)
    ssga2: SSGA2Params = field(default_factory=SSGA2Params)
    mapping: ImageToWorkspace = field(default_factory=ImageToWorkspace)
    behaviour: BehaviourParams = field(default_factory=BehaviourParams)


def _frozen_map(items: Mapping[str, Any]) -> Mapping[str, Any]:
    return types.MappingProxyType(dict(items))


@dataclass(frozen=True, slots=True)
class HubotConfig:
    """The whole validated configuration of one robot."""

    source: Path  # the file it was read from
    robot_id: str
    control: ControlSettings
    database_path: Path
    zenoh: ZenohSettings
    buses: Mapping[str, BusSettings]  # in file order
    joints: Mapping[str, JointSettings]  # in file order
    learning: LearningSettings = field(default_factory=LearningSettings)
    imitation: ImitationSettings = field(default_factory=ImitationSettings)

    # -------------------------------------------------------------- for the drivers

    def bus(self, name: str) -> BusSettings:
        try:
            return self.buses[name]
        except KeyError:
            raise ConfigError(
                f"{self.source}: no bus {name!r}; the buses are {', '.join(self.buses)}"
            ) from None

    def joint_configs(self, bus_name: str) -> list[JointConfig]:
        """The joints of one bus, in file order, as the bus driver takes them."""
        self.bus(bus_name)
        return [j.config for j in self.joints.values() if j.bus == bus_name]

    def dynamixel_settings(self, bus: str) -> DynamixelBusConfig:
        settings = self.bus(bus)
        if not isinstance(settings, DynamixelBusSettings):
            raise ConfigError(f"{self.source}: bus {bus!r} is {settings.kind}, not dynamixel")
        return settings.config

    def _can_bus(self, bus: str) -> CANSimpleBusSettings:
        settings = self.bus(bus)
        if not isinstance(settings, CANSimpleBusSettings):
            raise ConfigError(f"{self.source}: bus {bus!r} is {settings.kind}, not cansimple")
        return settings

    def can_kwargs(self, bus: str) -> dict[str, Any]:
        """``can.Bus`` keyword arguments of a CANSimple bus (not for a twin bus)."""
        return self._can_bus(bus).can_kwargs()

    def odrive_settings(self, bus: str) -> dict[str, Any]:
        """``ODriveBus`` keyword settings of a CANSimple bus (besides ``can_kwargs``)."""
        return self._can_bus(bus).odrive.kwargs()

    def iga_params(self) -> IGAParams:
        return self.learning.iga

    def som_params(self) -> SOMParams:
        return self.learning.som

    def fsvf_params(self) -> FSVFParams:
        return self.learning.fsvf

    def trial_params(self) -> TrialParams:
        return self.learning.trials

    @property
    def twin_buses(self) -> list[str]:
        """The buses the daemon attaches to the in-process twin."""
        return [name for name, b in self.buses.items() if b.twin]

    # -------------------------------------------------------------- command-line overrides

    def override(
        self,
        *,
        robot_id: str | None = None,
        database_path: str | os.PathLike[str] | None = None,
        zenoh_listen: Sequence[str] | None = None,
    ) -> HubotConfig:
        """A copy with ``hubotd run``'s ``--robot-id``, ``--db`` and ``--zenoh-listen`` applied."""
        problems = []
        if robot_id is not None and not _ROBOT_ID.fullmatch(robot_id):
            problems.append(f"--robot-id {robot_id!r}: expected letters, digits, '_' or '-'")
        for endpoint in zenoh_listen or ():
            if not _ENDPOINT.fullmatch(endpoint):
                problems.append(f"--zenoh-listen {endpoint!r}: expected PROTOCOL/ADDRESS")
        if problems:
            raise ConfigError("\n".join(problems))
        config = self
        if robot_id is not None:
            config = replace(config, robot_id=robot_id)
        if database_path is not None:
            config = replace(config, database_path=Path(database_path).expanduser())
        if zenoh_listen is not None:
            config = replace(config, zenoh=replace(config.zenoh, listen=tuple(zenoh_listen)))
        return config

    # -------------------------------------------------------------- for people

    def as_dict(self) -> dict[str, Any]:
        """The resolved configuration as plain JSON-able data (``hubotd check-config --json``)."""
        buses: dict[str, Any] = {}
        for name, bus in self.buses.items():
            entry: dict[str, Any] = {"kind": bus.kind, "twin": bus.twin}
            entry["endpoints_file"] = str(bus.endpoints_file) if bus.endpoints_file else None
            if isinstance(bus, DynamixelBusSettings):
                entry.update(_plain(bus.config))
            else:
                entry.update(
                    interface=bus.interface,
                    channel=bus.channel,
                    bitrate=bus.bitrate,
                    options=dict(bus.options),
                )
                entry.update(_plain(bus.odrive))
            buses[name] = entry
        joints: dict[str, Any] = {}
        for name, joint in self.joints.items():
            c = joint.config
            joints[name] = {
                "bus": joint.bus,
                "id": c.device_id,
                "mode": c.mode.value,
                "offset": c.offset,
                "direction": c.direction,
                "position_min": c.limits.position_min,
                "position_max": c.limits.position_max,
                "velocity_max": c.limits.velocity_max,
                "effort_max": c.limits.effort_max,
                "acceleration_max": joint.acceleration_max,
                "safe_position": c.safe_position,
                "limit_policy": c.limit_policy.value,
                "model": c.model,
            }
        return {
            "source": str(self.source),
            "robot_id": self.robot_id,
            "control": {
                "rate_hz": self.control.rate_hz,
                "period_s": self.control.period_s,
                "stop_policy": self.control.stop_policy.value,
                "park_timeout_s": self.control.park_timeout_s,
                "estop_policy": self.control.estop_policy,
            },
            "database": {"path": str(self.database_path)},
            "zenoh": {
                "listen": list(self.zenoh.listen),
                "connect": list(self.zenoh.connect),
                "config_json5": self.zenoh.config_json5,
            },
            "buses": buses,
            "joints": joints,
            "learning": {
                "iga": _plain(self.learning.iga),
                "som": _plain(self.learning.som),
                "fsvf": _plain(self.learning.fsvf),
                "trials": _plain(self.learning.trials),
            },
            "imitation": {
                f.name: _plain(getattr(self.imitation, f.name)) for f in fields(self.imitation)
            },
        }


def _plain(obj: Any) -> Any:
    """Dataclasses, enums, tuples and paths as JSON-able values (not recursing into dicts' keys)."""
    if hasattr(obj, "__dataclass_fields__"):
        return {f.name: _plain(getattr(obj, f.name)) for f in fields(obj)}
    if isinstance(obj, Enum):
        return obj.value
    if isinstance(obj, tuple | list):
        return [_plain(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, Mapping):
        return {str(k): _plain(v) for k, v in obj.items()}
    return obj


# ---------------------------------------------------------------------------- paths


def default_database_path(environ: Mapping[str, str] | None = None) -> Path:
    """``$XDG_STATE_HOME/hubotd/knowledge.db``, or ``~/.local/state/hubotd/knowledge.db``.

    A relative ``XDG_STATE_HOME`` is ignored, as the XDG Base Directory spec requires.
    """
    env = os.environ if environ is None else environ
    state = env.get("XDG_STATE_HOME", "")
    base = Path(state) if state and Path(state).is_absolute() else Path.home() / ".local" / "state"
    return base / "hubotd" / "knowledge.db"


def sim_config_path() -> Path:
    """The shipped configuration of ``hubotd run --sim``: every bus on the in-process twin."""
    return CONFIG_DIR / "sim.toml"


# ---------------------------------------------------------------------------- reading helpers


class _Required(Enum):
    REQUIRED = "required"


REQUIRED: Final = _Required.REQUIRED
T = TypeVar("T")
Check = Callable[[Any], bool]


def _show(value: object, limit: int = 80) -> str:
    """A value as it would be written in TOML, shortened for one line of an error."""
    if isinstance(value, bool):
        text = "true" if value else "false"
    elif isinstance(value, str):
        text = json.dumps(value, ensure_ascii=False)
    elif isinstance(value, int | float):
        text = repr(value)
    elif isinstance(value, list | tuple):
        text = "[" + ", ".join(_show(v, limit) for v in value) + "]"
    elif isinstance(value, Mapping):
        text = "{" + ", ".join(f"{k} = {_show(v, limit)}" for k, v in value.items()) + "}"
    else:
        text = str(value)
    return text if len(text) <= limit else text[: limit - 1] + "…"


def _one_line(text: str, limit: int = 200) -> str:
    flat = " ".join(text.split())
    return flat if len(flat) <= limit else flat[: limit - 1] + "…"


class _Report:
    """The problems found so far, each one line naming the file, the key, the value, the want."""

    def __init__(self, file: str) -> None:
        self.file = file
        self.problems: list[str] = []

    def bad(self, key: str, value: object, expected: str) -> None:
        self.problems.append(f"{self.file}: {key} = {_show(value)}: expected {expected}")

    def missing(self, key: str, expected: str) -> None:
        self.problems.append(f"{self.file}: {key} is missing: expected {expected}")

    def unknown(self, key: str, value: object, known: Sequence[str]) -> None:
        leaf = key.rsplit(".", 1)[-1]
        hint = difflib.get_close_matches(leaf, known, n=1)
        expected = f"one of {', '.join(known)}" if known else "no keys here"
        if hint:
            expected = f"{hint[0]!r} ({expected})"
        self.problems.append(
            f"{self.file}: {key} = {_show(value)}: unknown key; expected {expected}"
        )

    def note(self, key: str, message: str) -> None:
        self.problems.append(f"{self.file}: {key}: {message}")

    def raise_if_any(self, path: str | os.PathLike[str]) -> None:
        if self.problems:
            raise ConfigFileError(path, self.problems)


def _is_number(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _is_int(v: object) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


class _Table:
    """One TOML table being read: each getter records its key as known and any problem."""

    def __init__(self, report: _Report, key: str, data: Mapping[str, Any]) -> None:
        self.report = report
        self.key = key
        self.data = data
        self.known: list[str] = []

    def dotted(self, name: str) -> str:
        return f"{self.key}.{name}" if self.key else name

    def has(self, name: str) -> bool:
        return name in self.data

    def value(
        self,
        name: str,
        default: T | _Required | None,
        is_type: Check,
        convert: Callable[[Any], T],
        expected: str,
        ok: Check | None = None,
    ) -> T | None:
        """The value of ``name`` (converted), its default when absent, None when unusable."""
        if name not in self.known:
            self.known.append(name)
        if name not in self.data:
            if default is REQUIRED:
                self.report.missing(self.dotted(name), expected)
                return None
            return default
        raw = self.data[name]
        if not is_type(raw):
            self.report.bad(self.dotted(name), raw, expected)
            return None
        converted = convert(raw)
        if ok is not None and not ok(converted):
            self.report.bad(self.dotted(name), raw, expected)
            return None
        return converted

    def number(
        self, name: str, default: float | _Required | None, expected: str, ok: Check | None = None
    ) -> float | None:
        return self.value(name, default, _is_number, float, expected, ok)

    def integer(
        self, name: str, default: int | _Required | None, expected: str, ok: Check | None = None
    ) -> int | None:
        return self.value(name, default, _is_int, int, expected, ok)

    def string(
        self, name: str, default: str | _Required | None, expected: str, ok: Check | None = None
    ) -> str | None:
        return self.value(name, default, lambda v: isinstance(v, str), str, expected, ok)

    def choice(self, name: str, default: str | _Required, choices: Sequence[str]) -> str | None:
        expected = " or ".join(json.dumps(c) for c in choices)
        return self.string(name, default, expected, lambda v: v in choices)

    def endpoints(self, name: str, default: tuple[str, ...]) -> tuple[str, ...]:
        expected = 'a list of Zenoh endpoints "PROTOCOL/ADDRESS", e.g. ["tcp/127.0.0.1:7447"]'
        values = self.value(name, default, lambda v: isinstance(v, list | tuple), tuple, expected)
        if values is None:
            return default
        good = []
        for i, item in enumerate(values):
            if isinstance(item, str) and _ENDPOINT.fullmatch(item):
                good.append(item)
            else:
                self.report.bad(f"{self.dotted(name)}[{i}]", item, 'an endpoint "PROTOCOL/ADDRESS"')
        return tuple(good)

    def table(self, name: str, *, required: bool = False) -> _Table | None:
        """A sub-table (None when absent or not a table)."""
        if name not in self.known:
            self.known.append(name)
        if name not in self.data:
            if required:
                self.report.missing(self.dotted(name), f"a [{self.dotted(name)}] table")
            return None
        raw = self.data[name]
        if not isinstance(raw, dict):
            self.report.bad(self.dotted(name), raw, f"a table [{self.dotted(name)}]")
            return None
        return _Table(self.report, self.dotted(name), raw)

    def finish(self) -> None:
        """Report every key nobody asked for."""
        for name, raw in self.data.items():
            if name not in self.known:
                self.report.unknown(self.dotted(name), raw, self.known)


def _resolve(base_dir: Path, text: str) -> Path:
    path = Path(text).expanduser()
    return path if path.is_absolute() else base_dir / path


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
            p, [f"{p}: unreadable endpoints file: {_one_line(str(exc))}; expected JSON"]
        ) from None
    if not isinstance(data, dict):
        raise ConfigFileError(p, [f"{p}: {_show(data)}: expected a JSON object"])
    return data


def _bus_from_endpoints(
    bus: BusSettings,
    endpoints: Mapping[str, Any],
    report: _Report,
    where: str,
    source: Path | None,
) -> BusSettings:
    """``bus`` with its port or CAN link taken from a twin's endpoints (problems → report)."""
    section = "serial" if isinstance(bus, DynamixelBusSettings) else "can"
    entries = endpoints.get(section)
    if not isinstance(entries, Mapping) or bus.name not in entries:
        have = ", ".join(entries) if isinstance(entries, Mapping) else "none"
        report.note(
            where,
            f"the endpoints have no {section}.{bus.name} entry for {bus.kind} bus "
            f"{bus.name!r} (their {section} entries: {have})",
        )
        return bus
    entry = entries[bus.name]
    key = f"{where} {section}.{bus.name}"
    if isinstance(bus, DynamixelBusSettings):
        if not isinstance(entry, str) or not entry or entry == TWIN:
            report.bad(key, entry, "the path of the twin's serial device (a pty)")
            return bus
        return replace(bus, config=replace(bus.config, port=entry), endpoints_file=source)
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
    if bitrate is not None and not _is_int(bitrate):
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
    report = _Report(str(config.source))
    src = Path(source) if source is not None else None
    buses = {
        name: _bus_from_endpoints(bus, endpoints, report, where, src)
        for name, bus in config.buses.items()
    }
    report.raise_if_any(config.source)
    return replace(config, buses=_frozen_map(buses))


# ---------------------------------------------------------------------------- sections


def _control(top: _Table) -> ControlSettings:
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
    t.finish()
    return ControlSettings(
        rate_hz=d.rate_hz if rate is None else rate,
        stop_policy=d.stop_policy if policy is None else StopPolicy(policy),
        park_timeout_s=d.park_timeout_s if park is None else park,
        estop_policy=d.estop_policy if estop is None else estop,
    )


def _database(top: _Table, base_dir: Path) -> Path:
    t = top.table("database")
    if t is None:
        return default_database_path()
    text = t.string("path", None, "a file path (relative to the config file's directory)", bool)
    t.finish()
    return default_database_path() if text is None else _resolve(base_dir, text)


def _is_loopback(endpoint: str) -> bool:
    protocol, _, address = endpoint.partition("/")
    if protocol not in _NETWORK_PROTOCOLS:
        return True  # unix sockets, pipes, serial: local to the machine
    address = re.split(r"[?#]", address, maxsplit=1)[0]
    host = address.rpartition(":")[0].strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name: assume it is on the network


def _zenoh(top: _Table) -> ZenohSettings:
    d = ZenohSettings()
    t = top.table("zenoh")
    if t is None:
        return d
    listen = t.endpoints("listen", d.listen)
    connect = t.endpoints("connect", d.connect)
    block = t.string("config_json5", None, "a JSON5 object as a string, e.g. '''{...}'''")
    t.finish()
    usrpwd = mtls = False
    if block is not None:
        try:
            cfg = zenoh.Config.from_json5(block)
        except Exception as exc:  # zenoh raises ZError, not a subclass of anything useful
            reason = _one_line(str(exc))
            t.report.bad(t.dotted("config_json5"), block, f"a valid JSON5 zenoh config ({reason})")
            block = None
        else:
            usrpwd = bool(json.loads(cfg.get_json("transport/auth/usrpwd/dictionary_file")))
            mtls = json.loads(cfg.get_json("transport/link/tls/enable_mtls")) is True
    if not listen and not connect:
        t.report.note(
            t.dotted("listen"), "no endpoint to listen on or connect to: expected at least one"
        )
    for i, endpoint in enumerate(listen):
        if _is_loopback(endpoint):
            continue
        # Mutual TLS only guards tls/quic links; any other link needs usrpwd.
        tls_link = endpoint.split("/", 1)[0] in ("tls", "quic")
        if usrpwd or (tls_link and mtls):
            continue
        t.report.bad(
            f"{t.dotted('listen')}[{i}]",
            endpoint,
            "a loopback endpoint, or authentication in zenoh.config_json5: "
            "transport.auth.usrpwd.dictionary_file for any link, or enable_mtls for a "
            "tls/quic link; remote use is opt-in and authenticated",
        )
    return ZenohSettings(listen=listen, connect=connect, config_json5=block)


def _dynamixel_field_defaults() -> dict[str, Any]:
    return {f.name: f.default for f in fields(DynamixelBusConfig)}


#: Per DynamixelBusConfig field: (TOML type check, converter, expectation, range check).
_DXL_KEYS: Final[Mapping[str, tuple[Check, Callable[[Any], Any], str, Check | None]]] = {
    "baudrate": (
        _is_int,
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
    "timeout": (_is_number, float, "a time in s, 0 < t <= 1", lambda v: 0 < v <= 1.0),
    "retries": (_is_int, int, "an integer 0..10", lambda v: 0 <= v <= 10),
    "setup_timeout": (_is_number, float, "a time in s, 0 < t <= 2", lambda v: 0 < v <= 2.0),
    "setup_retries": (_is_int, int, "an integer 0..10", lambda v: 0 <= v <= 10),
    "fault_after": (_is_int, int, "an integer 1..1000 (reads)", lambda v: 1 <= v <= 1000),
    "return_delay": (
        _is_number,
        float,
        f"a time in s, 0..{_RETURN_DELAY_MAX:.6f} (2 µs steps)",
        lambda v: 0 <= v <= _RETURN_DELAY_MAX,
    ),
    "bus_watchdog": (
        _is_number,
        float,
        f"a time in s, 0 (off) .. {_BUS_WATCHDOG_MAX:.2f} (20 ms steps)",
        lambda v: 0 <= v <= _BUS_WATCHDOG_MAX,
    ),
    "profile_acceleration": (
        _is_number,
        float,
        "an acceleration in rad/s² >= 0 (0 = the servo's maximum)",
        lambda v: v >= 0,
    ),
    "slow_every": (_is_int, int, "an integer 2..1000 (cycles)", lambda v: 2 <= v <= 1000),
    "probe_every": (_is_int, int, "an integer 1..10000 (cycles)", lambda v: 1 <= v <= 10_000),
    "fast_read": (lambda v: isinstance(v, bool), bool, "true or false (omit: automatic)", None),
}

_ODRIVE_TIMES: Final = {
    "heartbeat_timeout": "a time in s, 0 < t <= 10",
    "watchdog_timeout": "a time in s, 0 < t <= 10",
    "request_timeout": "a time in s, 0 < t <= 10",
    "estimate_timeout": "a time in s, 0 < t <= 10",
    "telemetry_period": "a time in s, 0 < t <= 10",
    "send_timeout": "a time in s, 0 < t <= 10",
}


def _endpoints_file(t: _Table, base_dir: Path) -> tuple[Path | None, dict[str, Any] | None]:
    text = t.string("endpoints_file", None, "the path of a `hubotd twin` endpoints file", bool)
    if text is None:
        return None, None
    path = _resolve(base_dir, text)
    try:
        return path, read_endpoints(path)
    except ConfigFileError as exc:
        reason = exc.problems[0].split(": ", 1)[1]
        t.report.bad(t.dotted("endpoints_file"), text, f"a readable endpoints file ({reason})")
        return path, None


def _attach_endpoints(
    t: _Table, bus: BusSettings, endpoints: Mapping[str, Any], path: Path
) -> BusSettings | None:
    """``bus`` on the links an endpoints file names, or None (with the problem reported)."""
    before = len(t.report.problems)
    where = f"{t.dotted('endpoints_file')} ({path})"
    found = _bus_from_endpoints(bus, endpoints, t.report, where, path)
    return None if len(t.report.problems) > before else found


def _dynamixel_bus(t: _Table, name: str, base_dir: Path) -> BusSettings | None:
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
    if t.has("port") and t.has("endpoints_file"):
        t.report.bad(t.dotted("endpoints_file"), t.data["endpoints_file"], "port or it, not both")
        return None
    if not t.has("port") and not t.has("endpoints_file"):
        t.report.missing(t.dotted("port"), f"{port_expected}; or an endpoints_file")
        return None
    if any(kwargs[k] is None and t.has(k) for k in kwargs):
        return None
    try:
        config = DynamixelBusConfig(port=port or TWIN, **kwargs)
    except ConfigError as exc:
        t.report.note(t.key, str(exc))
        return None
    bus = DynamixelBusSettings(name, config)
    if endpoints_path is not None:
        return None if endpoints is None else _attach_endpoints(t, bus, endpoints, endpoints_path)
    return None if port is None else bus


def _watchdog_endpoints(t: _Table) -> WatchdogEndpoints | _Required | None:
    """``watchdog_endpoints``: a table {timeout, enable}, or "unchanged"; REQUIRED = bad."""
    name = "watchdog_endpoints"
    t.known.append(name)
    expected = '{timeout = ID, enable = ID} (flat_endpoints.json ids 0..65535) or "unchanged"'
    if not t.has(name):
        return DEFAULT_WATCHDOG_ENDPOINTS
    raw = t.data[name]
    if raw == "unchanged":
        return None
    if (
        not isinstance(raw, dict)
        or set(raw) != {"timeout", "enable"}
        or not all(_is_int(v) and 0 <= v <= 0xFFFF for v in raw.values())
    ):
        t.report.bad(t.dotted(name), raw, expected)
        return REQUIRED
    return WatchdogEndpoints(timeout=raw["timeout"], enable=raw["enable"])


#: python-can interfaces that cannot open anything without a channel (a device or a port).
_CHANNEL_NEEDED: Final = ("socketcan", "slcan", "serial")


def _cansimple_bus(t: _Table, name: str, base_dir: Path) -> BusSettings | None:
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
        odrive[key] = t.number(key, _ODRIVE_DEFAULTS[key], expected, lambda v: 0 < v <= 10)
    odrive["current_limit"] = t.number(
        "current_limit",
        _ODRIVE_DEFAULTS["current_limit"],
        "a current in A, 0 < I <= 120",
        lambda v: 0 < v <= 120,
    )
    odrive["trap_accel"] = t.number(
        "trap_accel",
        _ODRIVE_DEFAULTS["trap_accel"],
        "an acceleration in rad/s², 0 < a <= 10000",
        lambda v: 0 < v <= 10_000,
    )
    odrive["fault_after"] = t.integer(
        "fault_after",
        _ODRIVE_DEFAULTS["fault_after"],
        "an integer 1..1000 (reads)",
        lambda v: 1 <= v <= 1000,
    )
    watchdog = _watchdog_endpoints(t)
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
        isinstance(watchdog, _Required)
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


def _buses(top: _Table, base_dir: Path) -> tuple[dict[str, BusSettings], dict[str, str]]:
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
            t.report.bad(key, raw, f'a table [{key}] with kind = "dynamixel" or "cansimple"')
            continue
        if not _BUS_NAME.fullmatch(name):
            t.report.bad(key, name, "a bus name of letters, digits, '_' or '-'")
        b = _Table(t.report, key, raw)
        kind = b.choice("kind", REQUIRED, ("dynamixel", "cansimple"))
        kinds[name] = kind or ""
        if kind is None:
            continue  # its other keys cannot be checked without knowing what it is
        bus: BusSettings | None = (
            _dynamixel_bus(b, name, base_dir)
            if kind == "dynamixel"
            else _cansimple_bus(b, name, base_dir)
        )
        if bus is None:
            continue
        if bus.twin and TWIN_BUSES.get(name) != kind:
            twin = ", ".join(f"{n} ({k})" for n, k in TWIN_BUSES.items())
            b.report.bad(
                b.dotted("port" if kind == "dynamixel" else "interface"),
                TWIN,
                f"a real link: the twin emulates only the buses {twin}",
            )
            continue
        buses[name] = bus
    return buses, kinds


def _joint(
    t: _Table,
    name: str,
    kinds: Mapping[str, str],
    urdf: Mapping[str, UrdfJoint],
) -> JointSettings | None:
    bus = t.string("bus", REQUIRED, "the name of a [buses.<name>] table", bool)
    kind = kinds.get(bus or "")
    if bus is not None and bus not in kinds:
        known = ", ".join(kinds) or "none"
        t.report.bad(t.dotted("bus"), bus, f"one of the configured buses ({known})")
    id_max = cs.NODE_ID_MAX if kind == "cansimple" else dx.MAX_ID
    id_what = "a CANSimple node id" if kind == "cansimple" else "a Dynamixel id"
    device_id = t.integer("id", REQUIRED, f"{id_what} 0..{id_max}", lambda v: 0 <= v <= id_max)
    mode = t.choice("mode", ControlMode.POSITION.value, [m.value for m in ControlMode])
    offset = t.number(
        "offset",
        0.0,
        "a motor angle in rad (calibration data), |offset| <= 2π",
        lambda v: abs(v) <= 2 * math.pi,
    )
    direction = t.integer("direction", 1, "1 or -1", lambda v: v in (1, -1))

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

    def default(urdf_value: float | None, own: float | None) -> float | _Required | None:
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
        or not _JOINT_NAME.fullmatch(name)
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
        )
    except (ConfigError, ValueError) as exc:
        t.report.note(t.key, str(exc))
        return None
    return JointSettings(bus=bus, config=config, acceleration_max=amax)


def _joints(
    top: _Table, kinds: Mapping[str, str], urdf: Mapping[str, UrdfJoint]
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
        if not _JOINT_NAME.fullmatch(name):
            t.report.bad(key, name, "a joint name of letters, digits and '_'")
        if not isinstance(raw, dict):
            t.report.bad(key, raw, f"a table [{key}] with bus, id, ...")
            continue
        j = _Table(t.report, key, raw)
        joint = _joint(j, name, kinds, urdf)
        # Duplicate ids are checked on the raw values, so that they are found even when
        # something else about the joint is wrong too.
        bus, device_id = raw.get("bus"), raw.get("id")
        if isinstance(bus, str) and isinstance(device_id, int) and _is_int(device_id):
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


_NOUNS: Final[Mapping[Any, str]] = {bool: "boolean", int: "integer", float: "number", str: "string"}


def _convert(value: Any, hint: Any) -> tuple[bool, Any, str]:
    """(ok, converted, expectation) of a TOML value for a dataclass field of type ``hint``."""
    origin, args = get_origin(hint), get_args(hint)
    if origin in (Union, types.UnionType) and type(None) in args:
        inner = [a for a in args if a is not type(None)]
        if len(inner) == 1:
            return _convert(value, inner[0])
    if hint is bool:
        return isinstance(value, bool), value, "true or false"
    if hint is int:
        return _is_int(value), value, "an integer"
    if hint is float:
        return _is_number(value), float(value) if _is_number(value) else None, "a number"
    if hint is str:
        return isinstance(value, str), value, "a string"
    if origin is tuple and all(a in _NOUNS or a is Ellipsis for a in args):
        if len(args) == 2 and args[1] is Ellipsis:
            expected = f"a list of {_NOUNS[args[0]]}s"
            items = args[:1] * (len(value) if isinstance(value, list) else 0)
        else:
            nouns = "/".join(sorted({_NOUNS[a] for a in args}))
            expected = f"a list of {len(args)} {nouns}s"
            items = args
        if not isinstance(value, list) or len(value) != len(items):
            return False, None, expected
        converted = [_convert(v, a) for v, a in zip(value, items, strict=True)]
        if not all(ok for ok, _, _ in converted):
            return False, None, expected
        return True, tuple(c for _, c, _ in converted), expected
    if hint is WorkspaceBox:
        expected = "a table {lower = [x, y, z], upper = [x, y, z]} in metres, upper > lower"
        if not isinstance(value, dict) or set(value) != {"lower", "upper"}:
            return False, None, expected
        corners = [_convert(value[k], tuple[float, float, float]) for k in ("lower", "upper")]
        if not all(ok for ok, _, _ in corners):
            return False, None, expected
        try:
            return True, WorkspaceBox(corners[0][1], corners[1][1]), expected
        except ValueError:
            return False, None, expected
    return False, None, "nothing: this field cannot be set from a file"


def _learning(top: _Table) -> LearningSettings:
    return LearningSettings(**_param_tables(top, "learning", _LEARNING))


def _imitation(top: _Table) -> ImitationSettings:
    return ImitationSettings(**_param_tables(top, "imitation", _IMITATION))


def _param_tables(top: _Table, name: str, classes: Mapping[str, type[Any]]) -> dict[str, Any]:
    """``[name.section]`` tables, each overriding fields of one frozen dataclass by name."""
    t = top.table(name)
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
            values = ", ".join(f"{k} = {_show(s.data[k])}" for k in overrides)
            s.report.note(s.key, f"{exc} (given: {values})")
    t.finish()
    return made


def _check_watchdogs(
    report: _Report, control: ControlSettings, buses: Mapping[str, BusSettings]
) -> None:
    """A watchdog shorter than a control period would stop the motors between two cycles."""
    period = control.period_s
    for name, bus in buses.items():
        if isinstance(bus, DynamixelBusSettings):
            key, value = "bus_watchdog", bus.config.bus_watchdog
            if value == 0:
                continue
        else:
            key, value = "watchdog_timeout", bus.odrive.watchdog_timeout
        if value <= period:
            report.bad(
                f"buses.{name}.{key}",
                value,
                f"more than the control period ({period:g} s at control.rate_hz = "
                f"{control.rate_hz:g}), or the motors stop between two cycles",
            )


# ---------------------------------------------------------------------------- entry point


def load_config(path: str | os.PathLike[str], *, urdf: Path = URDF_PATH) -> HubotConfig:
    """Read and validate one configuration file; :class:`ConfigFileError` lists every problem.

    Relative paths in the file (``database.path``, ``endpoints_file``) are relative to the
    file's directory. Joint limits default to the URDF's (``urdf``) for joints it names.
    """
    source = Path(path)
    report = _Report(str(source))
    try:
        text = source.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigFileError(
            source, [f"{source}: no such file: expected a TOML configuration"]
        ) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigFileError(
            source, [f"{source}: unreadable ({_one_line(str(exc))}): expected UTF-8 TOML"]
        ) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigFileError(source, [f"{source}: not valid TOML: {exc}"]) from None
    base_dir = source.resolve().parent
    top = _Table(report, "", data)
    robot_id = top.string(
        "robot_id",
        REQUIRED,
        "a robot id of letters, digits, '_' or '-' (the Zenoh key prefix hubot/<id>/)",
        lambda v: bool(_ROBOT_ID.fullmatch(v)),
    )
    control = _control(top)
    database_path = _database(top, base_dir)
    zenoh = _zenoh(top)
    buses, kinds = _buses(top, base_dir)
    joints = _joints(top, kinds, parse_joints(urdf))
    learning = _learning(top)
    imitation = _imitation(top)
    top.finish()
    _check_watchdogs(report, control, buses)
    report.raise_if_any(source)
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
    )
