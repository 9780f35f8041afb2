"""The motor-driver abstraction: joints by name, SI units, a lifecycle, limits below the planner.

A :class:`MotorBus` owns the motors on one bus (a Dynamixel serial port, a CAN bus). It follows
ros2_control's hardware-component lifecycle::

    UNCONFIGURED --configure--> INACTIVE --activate--> ACTIVE
         ^                        |  ^                   |
         +-------cleanup----------+  +----deactivate-----+
    any --shutdown--> FINALIZED          any failure --> ERROR --recover--> UNCONFIGURED

Every transition returns True on success and False on failure (the reason is in
:attr:`MotorBus.last_error`), and never hangs: bus drivers put a timeout on every call.

What lives here, for every bus alike:

- conversion between motor angles and joint angles: ``joint = direction * (motor - offset)``,
  so ``offset`` is the motor angle (rad, from the motor's own zero) at the joint's zero;
- position limits (clamp or refuse, per joint) and velocity limits for velocity goals; the
  motors' own velocity limits (profile velocity, ODrive vel_limit) are armed by the bus drivers;
- stale and fault tracking: a missing reading holds the last good value and marks the joint
  stale; ``fault_after`` consecutive misses turn it into a fault; one bad motor never stops the
  others from being read;
- on activate, one good read first, and goals start at the measured positions (no jump to a
  stale goal);
- on any error path, torque off on every motor, ignoring the failure of any one.

Bus drivers implement the ``_do_*`` hooks.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from enum import Enum
from types import MappingProxyType
from typing import Any, ClassVar, NamedTuple

from hubotd.drivers.errors import ConfigError, DriverError, HubotError, LifecycleError

log = logging.getLogger(__name__)

#: Builds a JointState from a tuple of all its fields, skipping NamedTuple's keyword handling
#: (the cyclic read's constructor: every field is given, in order).
_new_state = tuple.__new__


class LifecycleState(Enum):
    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"
    FINALIZED = "finalized"
    ERROR = "error"


class ControlMode(Enum):
    """What a joint's goals mean."""

    POSITION = "position"  # goal in rad (arm joints, head, grippers)
    VELOCITY = "velocity"  # goal in rad/s (wheels)


class LimitPolicy(Enum):
    """What write() does with a goal outside the joint's limits."""

    CLAMP = "clamp"  # send the nearest allowed value and report it
    REFUSE = "refuse"  # send nothing for that joint and report why


@dataclass(frozen=True, slots=True)
class JointLimits:
    """Joint-side limits (after offset and direction). Positions in rad, velocity in rad/s."""

    position_min: float = -math.pi
    position_max: float = math.pi
    velocity_max: float = 1.0
    effort_max: float | None = None

    def __post_init__(self) -> None:
        for name in ("position_min", "position_max", "velocity_max"):
            value = getattr(self, name)
            if not math.isfinite(value):
                raise ConfigError(f"joint limit {name}={value!r}: expected a finite number")
        if self.position_min > self.position_max:
            raise ConfigError(
                f"joint limits: position_min {self.position_min} > position_max "
                f"{self.position_max}; expected min <= max"
            )
        if self.velocity_max <= 0:
            raise ConfigError(f"joint limit velocity_max={self.velocity_max}: expected > 0")


@dataclass(frozen=True, slots=True)
class JointConfig:
    """One joint on one bus: which motor, how its angle maps to the joint's, and its limits."""

    name: str
    device_id: int
    mode: ControlMode = ControlMode.POSITION
    offset: float = 0.0
    direction: int = 1
    limits: JointLimits = field(default_factory=JointLimits)
    safe_position: float = 0.0
    limit_policy: LimitPolicy = LimitPolicy.CLAMP
    model: str | None = None  # expected device model, checked by the start-up scan
    #: The servo's Homing_Offset in its own units (Dynamixel pulses, written at every
    #: configure; Feetech STS steps, written when the servo holds another), verified by reading
    #: back; set by ``hubotd motors calibrate`` (None: leave the servo's own value).
    homing_offset: int | None = None

    def __post_init__(self) -> None:
        if not self.name or not self.name.replace("_", "").isalnum():
            raise ConfigError(f"joint name {self.name!r}: expected letters, digits, underscores")
        if self.direction not in (1, -1):
            raise ConfigError(f"joint {self.name}: direction={self.direction!r}, expected 1 or -1")
        if not math.isfinite(self.offset):
            raise ConfigError(f"joint {self.name}: offset={self.offset!r}, expected a number")
        lim = self.limits
        if self.mode is ControlMode.POSITION and not (
            lim.position_min <= self.safe_position <= lim.position_max
        ):
            raise ConfigError(
                f"joint {self.name}: safe_position {self.safe_position} is outside its limits "
                f"[{lim.position_min}, {lim.position_max}]"
            )

    def to_joint(self, motor: float) -> float:
        return self.direction * (motor - self.offset)

    def to_motor(self, joint: float) -> float:
        return self.direction * joint + self.offset

    def velocity_to_joint(self, motor_velocity: float) -> float:
        return self.direction * motor_velocity

    def velocity_to_motor(self, joint_velocity: float) -> float:
        return self.direction * joint_velocity


# Not frozen: a driver makes one per motor per cycle and hands it straight to the base class
# (a frozen dataclass takes several times longer to build). Nobody changes one after that.
@dataclass(slots=True)
class MotorReading:
    """What a bus driver read from one motor, in motor-side SI units."""

    position: float  # rad (wheels: accumulated rad)
    velocity: float  # rad/s
    effort: float  # N·m (estimated from current where the motor reports current)
    temperature: float  # °C
    fault: str = ""  # the device's own fault report in words ("" = none)
    #: What the device says about its health beyond the fault, JSON-ready, by the driver's own
    #: names (a Dynamixel: voltage, torque_enabled, hardware_error; an ODrive: axis_error,
    #: disarm_reason, procedure_result): published per joint in ``state/health``.
    details: Mapping[str, Any] = field(default_factory=dict)


#: An empty, read-only ``details`` (a state's default; the drivers' too: shared, never mutated).
NO_DETAILS: Mapping[str, Any] = MappingProxyType({})


# A NamedTuple, not a frozen dataclass: every bus makes one per joint per cycle, and a frozen
# dataclass's __init__ (object.__setattr__ per field) costs ~1.7 µs against ~0.2 µs for a tuple
# (docs/twin.md, "The master's own cost"). Immutable all the same; ``_replace`` for changes.
class JointState(NamedTuple):
    """A joint's state by name, joint-side SI units; ``timestamp`` is time.monotonic()."""

    name: str
    position: float
    velocity: float
    effort: float
    temperature: float
    timestamp: float
    stale: bool = False  # this cycle's read failed: values are the last good ones
    fault: str = ""  # "" when healthy; else what is wrong, in words
    details: Mapping[str, Any] = NO_DETAILS  # MotorReading.details, last read

    @property
    def ok(self) -> bool:
        return not self.stale and not self.fault


@dataclass(frozen=True, slots=True)
class WriteResult:
    """What write() actually did: goals sent (joint side, after clamping), and what it changed."""

    sent: dict[str, float]
    clamped: dict[str, tuple[float, float]]  # name -> (requested, sent)
    refused: dict[str, str]  # name -> why nothing was sent


@dataclass(slots=True)
class _JointTrack:
    config: JointConfig
    state: JointState
    misses: int = 0
    good_reads: int = 0
    goal: float | None = None
    # The config's numbers the cyclic read and write use, looked up once (a JointConfig never
    # changes for the bus's life): direction, the motor-side offset of a goal (the offset for a
    # position, 0 for a velocity), and the goal's allowed range.
    direction: float = 1.0
    offset: float = 0.0
    goal_offset: float = 0.0
    low: float = 0.0
    high: float = 0.0

    def __post_init__(self) -> None:
        cfg = self.config
        lim = cfg.limits
        self.direction = float(cfg.direction)
        self.offset = cfg.offset
        if cfg.mode is ControlMode.POSITION:
            self.goal_offset, self.low, self.high = cfg.offset, lim.position_min, lim.position_max
        else:
            self.goal_offset, self.low, self.high = 0.0, -lim.velocity_max, lim.velocity_max


class Recovery(NamedTuple):
    """A command that clears one faulted device: its name under ``cmd/``, the payload field
    that names the joint, and what the device is (for the refusals)."""

    command: str
    field: str
    device: str


class MotorBus(ABC):
    """Base of the bus drivers: lifecycle, joint bookkeeping, limits, stale/fault tracking."""

    #: The format of the raw traffic a recorder can tap through ``wire_tap`` ("dynamixel":
    #: ("tx"|"rx", bytes) of a Protocol 2.0 port; "can": ("tx"|"rx", python-can frame));
    #: "" for a bus with nothing to tap. The recorder picks its tap by this, not by class.
    wire: ClassVar[str] = ""
    #: Called with every unit of raw traffic of that format, on the thread that sent or
    #: received it (the recorder's raw/<bus> channels); it must not block. None: no tap.
    wire_tap: Callable[[str, Any], None] | None = None
    #: The API command that clears one faulted device of this bus while it runs
    #: (:meth:`request_recovery`), None when only cmd/reset does.
    recovery: ClassVar[Recovery | None] = None
    #: True when a reset must clear every device of a stopped bus, not only the faulted ones
    #: (an ODrive e-stopped keeps ESTOP_REQUESTED until its errors are cleared).
    reset_clears_all: ClassVar[bool] = False

    def __init__(self, name: str, joints: Iterable[JointConfig], *, fault_after: int = 5) -> None:
        joint_list = list(joints)
        names = [j.name for j in joint_list]
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise ConfigError(f"bus {name!r}: joint names used twice: {', '.join(dupes)}")
        ids = [j.device_id for j in joint_list]
        dup_ids = sorted({i for i in ids if ids.count(i) > 1})
        if dup_ids:
            raise ConfigError(f"bus {name!r}: device ids used twice: {dup_ids}")
        if fault_after < 1:
            raise ConfigError(f"bus {name!r}: fault_after={fault_after}, expected >= 1")
        self.name = name
        self.fault_after = fault_after
        self.state = LifecycleState.UNCONFIGURED
        self.last_error = ""
        self._came_up = False  # activated at least once
        #: Joints whose device did not answer the last configure, by name, with the reason.
        #: Only a bus that has come up before configures without them (a reset, a rebuild of
        #: a dead port): one dead servo must not take every other joint of its bus down with
        #: it. They stay faulted, so their part holds, until a configure finds them again.
        self.absent: dict[str, str] = {}
        #: Called by a driver between the steps of a long transition (a configure's scan and
        #: settings, a rebuild), on the thread that runs it: the daemon feeds the other buses'
        #: watchdogs there, so one bus's reset never starves another's drives. None: nothing.
        self.keepalive: Callable[[], None] | None = None
        self._lock = threading.RLock()  # one per bus: transitions, reads and writes serialise
        now = time.monotonic()
        self._joints: dict[str, _JointTrack] = {
            j.name: _JointTrack(j, JointState(j.name, 0.0, 0.0, 0.0, 0.0, now, stale=True))
            for j in joint_list
        }

    # ------------------------------------------------------------------ introspection

    @property
    def joints(self) -> dict[str, JointConfig]:
        return {n: t.config for n, t in self._joints.items()}

    def joint(self, name: str) -> JointConfig:
        try:
            return self._joints[name].config
        except KeyError:
            raise ConfigError(
                f"bus {self.name!r} has no joint {name!r}; its joints are {', '.join(self._joints)}"
            ) from None

    def states(self) -> dict[str, JointState]:
        """The last states read, without touching the bus."""
        with self._lock:
            return {n: t.state for n, t in self._joints.items()}

    def counters(self) -> dict[str, int]:
        """Error counters of the bus, by kind (the bus drivers add their own)."""
        return {}

    def link(self) -> dict[str, Any]:
        """How the bus's link performs, for state/health and its diagnosis: a serial bus gives
        its ``port`` and the smoothed ``round_trip_ms`` and ``wire_ms`` of its exchanges."""
        return {}

    # ------------------------------------------------------------------ lifecycle

    def configure(self) -> bool:
        """Open the bus, scan, write the motors' configuration. UNCONFIGURED → INACTIVE."""
        return self._transition(
            "configure", (LifecycleState.UNCONFIGURED,), LifecycleState.INACTIVE, self._configure
        )

    def activate(self) -> bool:
        """One good read, goals = measured positions, torque on. INACTIVE → ACTIVE."""
        return self._transition(
            "activate", (LifecycleState.INACTIVE,), LifecycleState.ACTIVE, self._activate
        )

    def deactivate(self) -> bool:
        """Torque off (or hold, per driver), stop accepting goals. ACTIVE → INACTIVE."""
        return self._transition(
            "deactivate", (LifecycleState.ACTIVE,), LifecycleState.INACTIVE, self._do_deactivate
        )

    def cleanup(self) -> bool:
        """Close the bus. INACTIVE → UNCONFIGURED."""
        return self._transition(
            "cleanup", (LifecycleState.INACTIVE,), LifecycleState.UNCONFIGURED, self._do_cleanup
        )

    def recover(self) -> bool:
        """Leave ERROR: torque off everywhere, close the bus. ERROR → UNCONFIGURED."""
        return self._transition(
            "recover", (LifecycleState.ERROR,), LifecycleState.UNCONFIGURED, self._recover
        )

    def release(self) -> bool:
        """Close the bus and leave the motors holding their last goal, torque on.

        The motors' own watchdogs are disarmed first where the driver can (a Dynamixel's Bus
        Watchdog would otherwise stop the servo as soon as the daemon is gone). This is the
        ``hold`` stop policy; :meth:`shutdown` is the safe default.
        """
        with self._lock:
            if self.state is LifecycleState.FINALIZED:
                return True
            try:
                self._do_disarm_watchdogs()
                self._do_cleanup()
            except Exception as exc:
                log.warning("bus %s: release failed (%s); turning torque off", self.name, exc)
                return self.shutdown()
            self.state = LifecycleState.FINALIZED
            return True

    def _do_disarm_watchdogs(self) -> None:
        """Disarm the motors' own communication watchdogs (drivers that have one override)."""
        return

    def shutdown(self) -> bool:
        """Torque off and close, from any state. Safe to call twice."""
        with self._lock:
            if self.state is LifecycleState.FINALIZED:
                return True
            self.torque_off_all()
            try:
                self._do_cleanup()
            except Exception as exc:  # shutdown must finish whatever the bus does
                log.warning("bus %s: cleanup during shutdown failed: %s", self.name, exc)
            self.state = LifecycleState.FINALIZED
            return True

    def _transition(
        self,
        what: str,
        allowed: tuple[LifecycleState, ...],
        target: LifecycleState,
        action: Callable[[], None],
    ) -> bool:
        with self._lock:
            if self.state not in allowed:
                self.last_error = (
                    f"{what} is not allowed in state {self.state.value}; "
                    f"expected {' or '.join(s.value for s in allowed)}"
                )
                return False
            self._keep_alive()
            try:
                action()
            except HubotError as exc:
                self._fail(f"{what} failed: {exc}")
                return False
            except Exception as exc:  # a driver bug must still leave the motors safe
                log.exception("bus %s: %s failed unexpectedly", self.name, what)
                self._fail(f"{what} failed: {type(exc).__name__}: {exc}")
                return False
            self.state = target
            self.last_error = ""
            if target is LifecycleState.ACTIVE:
                self._came_up = True
            return True

    def _fail(self, reason: str) -> None:
        self.last_error = reason
        # Until the bus has come up once, its caller reports a failure with the bus's name
        # (Daemon.startup: "bus NAME did not come up: REASON"); an ERROR here as well made the
        # start-up say each failure twice. Later failures (a reset, a recovery) are logged here.
        log.log(logging.ERROR if self._came_up else logging.DEBUG, "bus %s: %s", self.name, reason)
        self.state = LifecycleState.ERROR
        self.torque_off_all()
        # Nothing is read in ERROR: the last states would still look healthy, and the parts of
        # these joints would not know they are stopped, nor why. A configure clears it.
        for t in self._joints.values():
            t.goal = None
            t.state = t.state._replace(stale=True, fault=t.state.fault or f"bus error: {reason}")

    def _configure(self) -> None:
        self.absent = {}
        self._do_configure()
        now = time.monotonic()
        absent = self.absent
        for name, t in self._joints.items():
            t.misses = t.good_reads = 0
            t.goal = None
            t.state = t.state._replace(timestamp=now, stale=True, fault=absent.get(name, ""))

    def _keep_alive(self) -> None:
        """:attr:`keepalive`, if set; whatever it raises is logged, and the transition goes on."""
        if self.keepalive is None:
            return
        try:
            self.keepalive()
        except Exception as exc:
            log.error("bus %s: keepalive failed: %s", self.name, exc)

    def fit_watchdog(self, longest_gap: float) -> None:
        """Size the motors' own watchdog from the control loop's longest gap between two goals
        lately (s). Drivers whose watchdog window is set from outside override it (ODrive);
        the default leaves the watchdog as configured."""
        return

    def _mark_absent(self) -> None:
        """Fault the joints of :attr:`absent` with their reason (a rebuild found them gone)."""
        for name, why in self.absent.items():
            t = self._joints[name]
            t.state = t.state._replace(stale=True, fault=why)

    @property
    def came_up(self) -> bool:
        """Whether the bus has been active at least once (a later configure may then leave a
        device that does not answer out, see :attr:`absent`)."""
        return self._came_up

    def _activate(self) -> None:
        # Nothing is written before one good read: the goal starts where the joint is.
        self._read()
        missing = [n for n, t in self._joints.items() if t.good_reads == 0]
        if len(missing) == len(self._joints):
            raise DriverError(f"no joint answered the activation read ({', '.join(missing)})")
        for name in missing:
            log.warning("bus %s: joint %s gave no reading; it stays disabled", self.name, name)
        start = {}
        for n, t in self._joints.items():
            if t.good_reads and not t.state.fault:
                t.goal = t.state.position if t.config.mode is ControlMode.POSITION else 0.0
                start[n] = t.goal
        self._do_activate(start)

    def _recover(self) -> None:
        self.torque_off_all()
        self._do_cleanup()

    # ------------------------------------------------------------------ cyclic I/O

    def read(self) -> dict[str, JointState]:
        """Read every joint (INACTIVE or ACTIVE). Missing motors are held stale, never raised."""
        with self._lock:
            if self.state not in (LifecycleState.INACTIVE, LifecycleState.ACTIVE):
                raise LifecycleError(
                    f"bus {self.name!r}: read() in state {self.state.value}; "
                    "expected inactive or active"
                )
            self._read()
            return {n: t.state for n, t in self._joints.items()}

    def _read(self) -> None:
        readings = self._do_read()
        now = time.monotonic()
        get = readings.get
        for name, t in self._joints.items():
            reading = get(name)
            if reading is None:
                t.misses += 1
                fault = t.state.fault
                if t.misses >= self.fault_after and not fault:
                    fault = f"no response for {t.misses} consecutive reads"
                    log.warning("bus %s: joint %s: %s", self.name, name, fault)
                t.state = t.state._replace(timestamp=now, stale=True, fault=fault)
                continue
            # A motor that answers again clears its communication fault; a device fault is what
            # the device itself reports (a Dynamixel keeps its hardware error until rebooted).
            t.misses = 0
            t.good_reads += 1
            d = t.direction  # JointConfig.to_joint and velocity_to_joint, on the hot path
            t.state = _new_state(
                JointState,
                (
                    name,
                    d * (reading.position - t.offset),
                    d * reading.velocity,
                    d * reading.effort,
                    reading.temperature,
                    now,
                    False,
                    reading.fault,
                    reading.details,
                ),
            )

    def write(self, goals: Mapping[str, float]) -> WriteResult:
        """Send goals by joint name (rad or rad/s by the joint's mode), limits applied first.

        Raises :class:`LifecycleError` outside ACTIVE and :class:`ConfigError` for an unknown
        joint name. A joint that is faulted or has never been read is refused, not raised.
        """
        with self._lock:
            if self.state is not LifecycleState.ACTIVE:
                raise LifecycleError(
                    f"bus {self.name!r}: write() in state {self.state.value}; expected active"
                )
            sent: dict[str, float] = {}
            clamped: dict[str, tuple[float, float]] = {}
            refused: dict[str, str] = {}
            motor_goals: dict[str, float] = {}
            joints = self._joints
            for name, value in goals.items():
                t = joints.get(name)
                if t is None:
                    raise ConfigError(
                        f"bus {self.name!r} has no joint {name!r}; "
                        f"its joints are {', '.join(self._joints)}"
                    )
                # The cycle's usual goal: a float within the limits (a NaN fails the
                # comparison and an infinity is outside) for a joint read and not faulted.
                # to_motor / velocity_to_motor by the track's numbers; the rest goes the long way.
                if (
                    type(value) is float
                    and t.low <= value <= t.high
                    and t.good_reads
                    and not t.state.fault
                ):
                    sent[name] = value
                    motor_goals[name] = t.direction * value + t.goal_offset
                    continue
                why = self._refusal(t, value)
                if why:
                    refused[name] = why
                    continue
                goal = self._limit(t.config, value)
                if goal is None:
                    lim = t.config.limits
                    refused[name] = (
                        f"goal {value} outside [{lim.position_min}, {lim.position_max}]"
                        if t.config.mode is ControlMode.POSITION
                        else f"goal {value} rad/s beyond ±{lim.velocity_max}"
                    )
                    continue
                if goal != value:
                    clamped[name] = (value, goal)
                sent[name] = goal
                motor_goals[name] = (
                    t.config.to_motor(goal)
                    if t.config.mode is ControlMode.POSITION
                    else t.config.velocity_to_motor(goal)
                )
            if motor_goals:
                self._do_write(motor_goals)
                for name in motor_goals:
                    self._joints[name].goal = sent[name]
            return WriteResult(sent, clamped, refused)

    def _refusal(self, t: _JointTrack, value: float) -> str:
        if not isinstance(value, int | float) or not math.isfinite(value):
            return f"goal {value!r} is not a finite number"
        if t.state.fault:
            return f"joint is faulted: {t.state.fault}"
        if t.good_reads == 0:
            return "joint has not been read successfully yet"
        return ""

    @staticmethod
    def _limit(cfg: JointConfig, value: float) -> float | None:
        lim = cfg.limits
        if cfg.mode is ControlMode.POSITION:
            lo, hi = lim.position_min, lim.position_max
        else:
            lo, hi = -lim.velocity_max, lim.velocity_max
        if lo <= value <= hi:
            return float(value)
        if cfg.limit_policy is LimitPolicy.REFUSE:
            return None
        return min(max(float(value), lo), hi)

    # ------------------------------------------------------------------ safety

    def torque_off_all(self) -> list[str]:
        """Best effort: torque off / disarm every motor; returns the joints that did not confirm.

        Never raises: it is what every error path calls.
        """
        self._keep_alive()
        try:
            failed = self._do_torque_off(list(self._joints))
        except Exception as exc:
            if self._never_opened():
                log.debug("bus %s: never opened, no torque to turn off (%s)", self.name, exc)
            else:
                log.warning("bus %s: torque off failed: %s", self.name, exc)
            return list(self._joints)
        if failed and self._never_opened():
            # Nothing on this bus was ever reached, so nothing was turned on: no warning per
            # motor for a bus that never opened (a missing adapter, no SocketCAN).
            log.debug("bus %s: never opened, no torque to turn off", self.name)
            return failed
        for name in failed:
            log.warning("bus %s: joint %s did not confirm torque off", self.name, name)
        return failed

    def _never_opened(self) -> bool:
        """True while the bus has never opened (drivers that know override it); torque-off
        failures are then not warned about, since no motor could have been reached."""
        return False

    def estop(self) -> None:
        """Cut every goal now: torque off / disarm all motors, then stop accepting goals."""
        with self._lock:
            self.torque_off_all()
            if self.state is LifecycleState.ACTIVE:
                self.state = LifecycleState.INACTIVE
            for t in self._joints.values():
                t.goal = None

    def clear_faults(self, names: Iterable[str] | None = None) -> dict[str, str]:
        """Try to clear the faults of ``names`` (default: every faulted joint).

        Returns {joint: "" if cleared, else why not}. Clearing needs the bus INACTIVE (a reboot
        turns torque off), so call it before activate().
        """
        with self._lock:
            if self.state is not LifecycleState.INACTIVE:
                raise LifecycleError(
                    f"bus {self.name!r}: clear_faults() in state {self.state.value}; "
                    "expected inactive"
                )
            targets = (
                list(names)
                if names is not None
                else [n for n, t in self._joints.items() if t.state.fault]
            )
            for n in targets:
                self.joint(n)
            result = self._do_clear_faults(targets)
            for n, why in result.items():
                if not why:
                    t = self._joints[n]
                    t.misses = 0
                    t.state = t.state._replace(fault="")
            return result

    def request_recovery(self, name: str) -> str:
        """Start clearing one joint's device fault while the bus runs (a Dynamixel reboot, an
        ODrive's Clear_Errors): "" when started, else why not. Non-blocking: the joint's fault
        clears in its state once the device reports healthy again. The control loop's thread."""
        with self._lock:
            if self.state not in (LifecycleState.INACTIVE, LifecycleState.ACTIVE):
                return f"bus {self.name!r} is {self.state.value}"
            self.joint(name)  # ConfigError for a joint of another bus
            return self._do_request_recovery(name)

    def _do_request_recovery(self, name: str) -> str:
        return f"bus {self.name!r} cannot clear a device fault while it runs; use reset"

    # ------------------------------------------------------------------ driver hooks

    @abstractmethod
    def _do_configure(self) -> None:
        """Open the bus, scan for every motor (all problems in one error), write configuration."""

    @abstractmethod
    def _do_activate(self, start: Mapping[str, float]) -> None:
        """Write the start goals (joint side, by name) and enable torque / closed loop."""

    @abstractmethod
    def _do_deactivate(self) -> None:
        """Disable torque / go idle."""

    @abstractmethod
    def _do_cleanup(self) -> None:
        """Close the bus. Must be safe to call when it is not open."""

    @abstractmethod
    def _do_read(self) -> dict[str, MotorReading | None]:
        """One reading per joint name, None for a motor that did not answer this cycle."""

    @abstractmethod
    def _do_write(self, goals: Mapping[str, float]) -> None:
        """Send motor-side goals (rad or rad/s) for the named joints."""

    @abstractmethod
    def _do_torque_off(self, names: list[str]) -> list[str]:
        """Torque off each named motor, continuing past failures; return those that failed."""

    @abstractmethod
    def _do_clear_faults(self, names: list[str]) -> dict[str, str]:
        """Clear the named motors' faults (reboot, clear errors): {name: "" or why not}."""
