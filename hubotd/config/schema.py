"""The schema of the daemon's configuration: every key a file may set, as frozen, typed objects.

Everything the daemon is told about its robot is one of these (docs/design.md §5): the robot id,
the control loop, the buses and their drivers' settings, the joints (bus, id, calibration,
limits, safe pose), the knowledge database, Zenoh, and overrides of the learning and imitation
parameters. The drivers and models never read a file: :class:`HubotConfig` hands them their own
objects (:meth:`HubotConfig.joint_configs`, :meth:`~HubotConfig.dynamixel_settings`,
:meth:`~HubotConfig.can_kwargs`, :meth:`~HubotConfig.odrive_settings`,
:meth:`~HubotConfig.iga_params`, ...), which is why this module imports their classes and keeps
their defaults (read from the drivers where they define them, so the two cannot drift apart).

This module says what a valid configuration *is*; :mod:`~hubotd.config.loader` reads a file into
it and words what is wrong with one. ``docs/config.md`` is the reference of every key.

A bus whose ``port`` (Dynamixel) or ``interface`` (CANSimple) is :data:`TWIN` is attached by the
daemon to the in-process twin (``hubotd run --sim``); a bus with ``endpoints_file`` takes its
port or CAN settings from the endpoints file a separate ``hubotd twin`` process writes.
"""

from __future__ import annotations

import inspect
import os
import re
import types
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from enum import Enum
from pathlib import Path
from typing import Any, ClassVar, Final, Literal, Self

import can

from hubotd import resources
from hubotd.api.payloads import DEFAULT_QUERY_RATE, DEFAULT_RESET_RATE, MAX_PAYLOAD_BYTES
from hubotd.api.ros2 import Ros2Params
from hubotd.api.session import (
    DEFAULT_ENDPOINT,
    EXPOSED_LISTEN_EXPECTED,
    authentication,
    unauthenticated_listen,
)
from hubotd.behaviours.coordinator import BehaviourParams
from hubotd.drivers.base import JointConfig
from hubotd.drivers.cansimple import ODriveBus, WatchdogEndpoints
from hubotd.drivers.dynamixel import DynamixelBusConfig
from hubotd.drivers.errors import ConfigError
from hubotd.drivers.feetech import FeetechBusConfig
from hubotd.knowledge.gesture_som import GestureSOMParams
from hubotd.knowledge.params import EvaluationParams, FSVFParams, SOMParams, TrialParams
from hubotd.knowledge.snn import SNNParams
from hubotd.perception.glove import GloveParams
from hubotd.perception.locate import HandTargetParams
from hubotd.perception.motion import MotionParams
from hubotd.perception.ssga1 import SSGA1Params
from hubotd.planning.iga import IGAParams
from hubotd.planning.ssga2 import ImageToWorkspace, SSGA2Params
from hubotd.recording.profiles import PROFILES
from hubotd.recording.recorder import RecordSettings
from hubotd.service.diagnosis import DiagnosisParams
from hubotd.sim_backend.realism import Realism

__all__ = [
    "BUS_NAME_PATTERN",
    "CAN_INTERFACES",
    "CONFIG_DIR",
    "DEFAULT_ACCELERATION_MAX",
    "DYNAMIXEL_BAUDRATES",
    "ENDPOINT_PATTERN",
    "JOINT_NAME_PATTERN",
    "ODRIVE_DEFAULTS",
    "ROBOT_ID_PATTERN",
    "TWIN",
    "BaseSettings",
    "BusSettings",
    "CANSimpleBusSettings",
    "ControlSettings",
    "DynamixelBusSettings",
    "FeetechBusSettings",
    "HubotConfig",
    "ImitationSettings",
    "JointSettings",
    "LearningSettings",
    "ODriveSettings",
    "StopPolicy",
    "ZenohSettings",
    "default_database_path",
    "sim_config_path",
]


#: The sentinel of a bus attached to the in-process twin: ``port = "twin"`` on a Dynamixel bus,
#: ``interface = "twin"`` on a CANSimple bus. The daemon hands such a bus the twin's own link
#: (``EmulatedRobot.serial_port`` / ``EmulatedRobot.can_kwargs``) instead of opening anything.
TWIN: Final = "twin"

#: The shipped configurations' directory (package data: ``sim.toml``, ``hubot.toml``, ``people/``).
CONFIG_DIR = resources.config_dir()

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

#: What a robot id may be: it is the Zenoh key prefix ``hubot/<id>/``.
ROBOT_ID_PATTERN: Final = re.compile(r"[A-Za-z0-9_-]+")
#: What a ``[buses.<name>]`` name may be.
BUS_NAME_PATTERN: Final = re.compile(r"[A-Za-z0-9_-]+")
#: What a ``[joints.<name>]`` name may be (the URDF's joint names).
JOINT_NAME_PATTERN: Final = re.compile(r"[A-Za-z0-9_]+")
#: A Zenoh endpoint, ``PROTOCOL/ADDRESS``.
ENDPOINT_PATTERN: Final = re.compile(r"[a-z][a-z0-9-]*/\S+")
#: python-can interfaces a config may name. ``udp_multicast`` is left out: it would put the
#: robot's motor bus on the network (docs/design.md §12).
CAN_INTERFACES: Final = tuple(sorted(set(can.VALID_INTERFACES) - {"udp_multicast"}))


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
    #: SCHED_FIFO priority (1..99) of the control loop's thread alone, or 0 for the normal
    #: scheduler. The loop then runs before the API's, the planner's and other processes'
    #: threads whenever it is ready (hubotd.service.daemon: Daemon.run).
    realtime_priority: int = 0

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz


@dataclass(frozen=True, slots=True)
class BaseSettings:
    """``[base]``: the differential-drive base (``cmd/base``), or None in a robot without one.

    ``wheels`` names the left and the right wheel joint (velocity joints of the configuration);
    the geometry turns a twist into wheel speeds and bounds it."""

    wheels: tuple[str, str]
    wheel_radius: float = 0.08  # m, the URDF's wheels
    track: float = 0.46  # m between the wheels' contact points, the URDF's
    max_linear: float = 0.5  # m/s: a walking pace near people
    max_angular: float = 1.5  # rad/s


@dataclass(frozen=True, slots=True)
class ZenohSettings:
    """The daemon's Zenoh session (built by :func:`hubotd.api.session.loopback_config`)."""

    listen: tuple[str, ...] = (DEFAULT_ENDPOINT,)
    connect: tuple[str, ...] = ()
    #: A user's JSON5 block (auth, TLS, access control) applied under the listen/connect
    #: endpoints above and the scouting switches, which always win.
    config_json5: str | None = None
    #: The largest request payload the API decodes, bytes (hubotd.api.payloads).
    max_payload_bytes: int = MAX_PAYLOAD_BYTES
    #: Queries per second each queryable answers each sender in full; cmd/estop is exempt,
    #: cmd/reset has reset_rate.
    query_rate: float = DEFAULT_QUERY_RATE
    #: cmd/reset queries per second answered in full, per sender.
    reset_rate: float = DEFAULT_RESET_RATE


def setting_text(v: Any) -> str:
    """A setting's value as the text output shows it (TOML's booleans, short floats)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)


class _SerialBusSettings:
    """What every bus kind on a serial port says the same way: its link is ``config.port``
    (``TWIN`` there: the in-process twin), given by the ``serial`` section of a twin's
    endpoints file, and its settings are the driver's own dataclass, ``config``."""

    __slots__ = ()
    config: DynamixelBusConfig | FeetechBusConfig

    #: The key that names the link, and the section of a twin's endpoints file that gives it.
    link_key: ClassVar[str] = "port"
    endpoints_section: ClassVar[str] = "serial"

    @property
    def twin(self) -> bool:
        """True when the daemon attaches this bus to the in-process twin."""
        return self.config.port == TWIN

    def link(self) -> str:
        """Where the bus is, in words."""
        return f"port {self.config.port}"

    def driver_settings(self) -> tuple[Any, tuple[str, ...]]:
        """The driver's settings dataclass, and the fields of it that :meth:`link` says."""
        return self.config, ("port",)

    def as_dict(self) -> dict[str, Any]:
        """The kind's own settings as plain JSON-able data."""
        return dict(_plain(self.config))

    def with_port(self, port: str, endpoints_file: Path | None) -> Self:
        """This bus on ``port``, as a twin's endpoints file (``endpoints_file``) names it."""
        config = replace(self.config, port=port)
        return replace(self, config=config, endpoints_file=endpoints_file)  # type: ignore[type-var]


@dataclass(frozen=True, slots=True)
class DynamixelBusSettings(_SerialBusSettings):
    """A Dynamixel Protocol 2.0 bus: the driver's own settings object and where they came from."""

    name: str
    config: DynamixelBusConfig
    endpoints_file: Path | None = None  # the twin endpoints file the port was read from

    @property
    def kind(self) -> Literal["dynamixel"]:
        return "dynamixel"

    def watchdog(self) -> tuple[str, float] | None:
        """The key and value (s) of the devices' own command watchdog, None when it is off."""
        value = self.config.bus_watchdog
        return ("bus_watchdog", value) if value else None


#: The keyword settings of :class:`hubotd.drivers.cansimple.ODriveBus` that a config may set, with
#: the driver's own defaults (read from its signature, so the two cannot drift apart).
ODRIVE_DEFAULTS: Final[Mapping[str, Any]] = types.MappingProxyType(
    {
        p.name: p.default
        for p in inspect.signature(ODriveBus.__init__).parameters.values()
        if p.kind is inspect.Parameter.KEYWORD_ONLY and p.name not in ("can_kwargs", "backoff")
    }
)


@dataclass(frozen=True, slots=True)
class ODriveSettings:
    """The keyword settings of :class:`hubotd.drivers.cansimple.ODriveBus` (s, A, rad/s²)."""

    heartbeat_timeout: float = ODRIVE_DEFAULTS["heartbeat_timeout"]
    fault_after: int = ODRIVE_DEFAULTS["fault_after"]
    current_limit: float = ODRIVE_DEFAULTS["current_limit"]
    watchdog_timeout: float = ODRIVE_DEFAULTS["watchdog_timeout"]
    request_timeout: float = ODRIVE_DEFAULTS["request_timeout"]
    estimate_timeout: float = ODRIVE_DEFAULTS["estimate_timeout"]
    telemetry_period: float = ODRIVE_DEFAULTS["telemetry_period"]
    send_timeout: float = ODRIVE_DEFAULTS["send_timeout"]
    trap_accel: float = ODRIVE_DEFAULTS["trap_accel"]
    #: The widest the axis watchdog is made when the loop's gaps need more than watchdog_timeout.
    watchdog_max: float = ODRIVE_DEFAULTS["watchdog_max"]
    #: The window is this many times the loop's longest gap between goals lately.
    watchdog_margin: float = ODRIVE_DEFAULTS["watchdog_margin"]
    #: None leaves the axis watchdog as it is configured on the ODrive.
    watchdog_endpoints: WatchdogEndpoints | None = ODRIVE_DEFAULTS["watchdog_endpoints"]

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

    link_key: ClassVar[str] = "interface"
    endpoints_section: ClassVar[str] = "can"

    @property
    def kind(self) -> Literal["cansimple"]:
        return "cansimple"

    @property
    def twin(self) -> bool:
        """True when the daemon attaches this bus to the in-process twin."""
        return self.interface == TWIN

    def link(self) -> str:
        """Where the bus is, in words."""
        text = f"interface {self.interface}"
        if self.channel is not None:
            text += f", channel {self.channel}"
        if self.bitrate is not None:
            text += f", {self.bitrate} bit/s"
        for key, value in self.options.items():
            text += f", {key}={setting_text(value)}"
        return text

    def watchdog(self) -> tuple[str, float] | None:
        """The key and value (s) of the axes' command watchdog."""
        return "watchdog_timeout", self.odrive.watchdog_timeout

    def driver_settings(self) -> tuple[Any, tuple[str, ...]]:
        """The driver's settings dataclass, and the fields of it that :meth:`link` says."""
        return self.odrive, ()

    def as_dict(self) -> dict[str, Any]:
        """The kind's own settings as plain JSON-able data."""
        link = {"interface": self.interface, "channel": self.channel, "bitrate": self.bitrate}
        return {**link, "options": dict(self.options), **_plain(self.odrive)}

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


@dataclass(frozen=True, slots=True)
class FeetechBusSettings(_SerialBusSettings):
    """A Feetech SCS/STS bus (STS3215 servos): the driver's settings and where they came from."""

    name: str
    config: FeetechBusConfig
    endpoints_file: Path | None = None  # the twin endpoints file the port was read from

    @property
    def kind(self) -> Literal["feetech"]:
        return "feetech"

    def watchdog(self) -> tuple[str, float] | None:
        """None: an STS servo has no command watchdog (the driver refuses velocity joints)."""
        return None


BusSettings = DynamixelBusSettings | CANSimpleBusSettings | FeetechBusSettings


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
    #: The hand-to-hand target from vision (seed 2005's robot reaches for the hand it sees).
    hand_target: HandTargetParams = field(default_factory=HandTargetParams)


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
    #: ``[evaluation]``: who scores the hand-to-hand candidates (a panel of raters).
    evaluation: EvaluationParams = field(default_factory=EvaluationParams)
    #: ``[diagnosis]``: when state/health's figures are a problem worth its words.
    diagnosis: DiagnosisParams = field(default_factory=DiagnosisParams)
    #: ``[record]``: the session recording (``docs/recording.md``), None when not recorded.
    record: RecordSettings | None = None
    #: ``[parts]``: which joints move and stop together (a fault stops its whole part), by
    #: part name; a joint no part names is a part of its own (its name).
    parts: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    #: ``[base]``: the differential-drive base, None when the robot has none.
    base: BaseSettings | None = None
    #: ``[ros2]``: the daemon as a ROS 2 node in rmw_zenoh's format (off by default).
    ros2: Ros2Params = field(default_factory=Ros2Params)
    #: ``[twin] realism``: how rough the in-process twin's wires are (``hubotd run --sim``).
    realism: Realism = field(default_factory=Realism)

    def part_map(self) -> dict[str, tuple[str, ...]]:
        """Every joint in exactly one part: the named parts, then each other joint alone."""
        out = {name: tuple(joints) for name, joints in self.parts.items()}
        named = {j for joints in out.values() for j in joints}
        for joint in self.joints:
            if joint not in named:
                out[joint] = (joint,)
        return out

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

    def feetech_settings(self, bus: str) -> FeetechBusConfig:
        settings = self.bus(bus)
        if not isinstance(settings, FeetechBusSettings):
            raise ConfigError(f"{self.source}: bus {bus!r} is {settings.kind}, not feetech")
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

    def only_joints(self, names: Collection[str]) -> HubotConfig:
        """A copy with only the joints ``names`` and the buses that carry them (in file order).

        For a run that moves part of the robot on a twin of that part alone (the handover
        experiment's ``--twin arm``). Raises :class:`ConfigError` naming a joint not in the file.
        """
        missing = [n for n in names if n not in self.joints]
        if missing:
            raise ConfigError(
                f"{self.source}: no joint {', '.join(missing)}; the joints are "
                f"{', '.join(self.joints)}"
            )
        joints = {n: j for n, j in self.joints.items() if n in names}
        used = {j.bus for j in joints.values()}
        buses = {n: b for n, b in self.buses.items() if n in used}
        return replace(self, joints=joints, buses=buses)

    # -------------------------------------------------------------- command-line overrides

    def override(
        self,
        *,
        robot_id: str | None = None,
        database_path: str | os.PathLike[str] | None = None,
        zenoh_listen: Sequence[str] | None = None,
        record: str | os.PathLike[str] | None = None,
        live: bool = False,
        ros2: bool = False,
        record_profile: str | None = None,
    ) -> HubotConfig:
        """A copy with ``hubotd run``'s ``--robot-id``, ``--db``, ``--zenoh-listen``, ``--record``,
        ``--live``, ``--ros2`` and ``--record-profile`` applied (``--live`` without a recording
        directory is a live view alone; ``--ros2`` turns ``[ros2]`` on with the file's other
        settings; ``--record-profile`` sets ``[record] profile`` of a recording to files, which
        ``--record`` or the file's ``[record]`` must ask for)."""
        problems = []
        if record_profile is not None:
            if record_profile not in PROFILES:
                problems.append(
                    f"--record-profile {record_profile!r}: expected one of {', '.join(PROFILES)}"
                )
            elif record is None and (self.record is None or self.record.directory is None):
                problems.append(
                    f"--record-profile {record_profile}: nothing is recorded to files: expected "
                    "--record DIR too, or a [record] table with a directory"
                )
        if robot_id is not None and not ROBOT_ID_PATTERN.fullmatch(robot_id):
            problems.append(f"--robot-id {robot_id!r}: expected letters, digits, '_' or '-'")
        for endpoint in zenoh_listen or ():
            if not ENDPOINT_PATTERN.fullmatch(endpoint):
                problems.append(f"--zenoh-listen {endpoint!r}: expected PROTOCOL/ADDRESS")
        if zenoh_listen:
            # The rule of the file's zenoh.listen: beyond loopback only with authentication,
            # which only the file's zenoh.config_json5 can turn on.
            usrpwd, mtls = authentication(self.zenoh.config_json5)
            for i in unauthenticated_listen(zenoh_listen, usrpwd=usrpwd, mtls=mtls):
                problems.append(
                    f"--zenoh-listen {zenoh_listen[i]!r}: expected {EXPOSED_LISTEN_EXPECTED} "
                    f"(in {self.source})"
                )
        if problems:
            raise ConfigError("\n".join(problems))
        config = self
        if robot_id is not None:
            config = replace(config, robot_id=robot_id)
        if database_path is not None:
            config = replace(config, database_path=Path(database_path).expanduser())
        if zenoh_listen is not None:
            config = replace(config, zenoh=replace(config.zenoh, listen=tuple(zenoh_listen)))
        if record is not None or live:
            rec = config.record or RecordSettings(directory=None)
            if record is not None:
                rec = replace(rec, directory=Path(record).expanduser())
            config = replace(config, record=replace(rec, live=rec.live or live))
        if record_profile is not None and config.record is not None:
            config = replace(config, record=replace(config.record, profile=record_profile))
        if ros2:
            config = replace(config, ros2=replace(config.ros2, enabled=True))
        return config

    # -------------------------------------------------------------- for people

    def as_dict(self) -> dict[str, Any]:
        """The resolved configuration as plain JSON-able data (``hubotd check-config --json``)."""
        buses: dict[str, Any] = {}
        for name, bus in self.buses.items():
            entry: dict[str, Any] = {"kind": bus.kind, "twin": bus.twin}
            entry["endpoints_file"] = str(bus.endpoints_file) if bus.endpoints_file else None
            entry.update(bus.as_dict())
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
                "realtime_priority": self.control.realtime_priority,
            },
            "database": {"path": str(self.database_path)},
            "zenoh": _plain(self.zenoh),
            "buses": buses,
            "joints": joints,
            "parts": {name: list(j) for name, j in self.part_map().items()},
            "base": None if self.base is None else _plain(self.base),
            "learning": {
                "iga": _plain(self.learning.iga),
                "som": _plain(self.learning.som),
                "fsvf": _plain(self.learning.fsvf),
                "trials": _plain(self.learning.trials),
            },
            "imitation": {
                f.name: _plain(getattr(self.imitation, f.name)) for f in fields(self.imitation)
            },
            "evaluation": _plain(self.evaluation),
            "diagnosis": _plain(self.diagnosis),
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
