"""The robot daemon's core: buses up, a fixed-rate control loop, commands, safety, shutdown.

``Daemon`` owns the motor buses (``drivers/``), a
:class:`~hubotd.service.control_loop.FixedRateTimer` and a bounded command queue. Other threads (the
Zenoh API, signal handlers) only *submit* commands or set flags; everything that touches a bus
happens on the control loop's thread, in this order each period::

    read every bus → apply queued commands → goals from the trajectory executor / twist →
    write goals → health, watchdog ping → sleep to the next deadline

Safety below the planner lives in the drivers (limits, watchdogs). Here:

- e-stop: the next cycle stops every motion and holds the measured positions (wheels at 0);
  goals stay cut until :class:`Reset`;
- a stale or faulted joint stops its part (the whole arm, the head, the base) where it is,
  and the daemon goes on with the others;
- stop (first SIGTERM/SIGINT): park at the safe pose within ``park_timeout``, then apply the
  stop policy (``hold``: leave the servos holding; ``park_then_torque_off``: torque off);
  a second signal forces torque off at once.
"""

from __future__ import annotations

import functools
import logging
import math
import os
import queue
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

from hubotd.drivers.base import ControlMode, JointConfig, LifecycleState, MotorBus
from hubotd.service.control_loop import FixedRateTimer
from hubotd.service.trajectory import JointLimits as MotionLimits
from hubotd.service.trajectory import JointTrajectory, TrajectoryExecutor

log = logging.getLogger(__name__)


class DaemonState(Enum):
    STARTING = "starting"
    RUNNING = "running"
    ESTOPPED = "estopped"
    STOPPING = "stopping"
    STOPPED = "stopped"
    FAILED = "failed"


# --------------------------------------------------------------------------- commands


@dataclass(frozen=True, slots=True)
class Estop:
    """Cut every goal now and hold."""


@dataclass(frozen=True, slots=True)
class Reset:
    """Leave e-stop, clear faults (reboot servos with hardware errors), resume holding."""


@dataclass(frozen=True, slots=True)
class MoveJoints:
    """Go through ``waypoints`` (joint name → rad), time-parameterised within the limits."""

    waypoints: tuple[Mapping[str, float], ...]


@dataclass(frozen=True, slots=True)
class Brake:
    """Bring the running motion to rest within the acceleration limits (a mode change)."""


@dataclass(frozen=True, slots=True)
class SetTwist:
    """Base velocity: ``v`` m/s forward, ``w`` rad/s counter-clockwise.

    With ``timeout_s`` the twist is a stream's (ROS 2's ``cmd_vel``): it lapses to a stop that
    long after the loop applied it unless another twist comes, so a teleop that dies, or a link
    that drops, stops the base. Without it (``cmd/base``) it holds until the next command."""

    v: float
    w: float
    timeout_s: float | None = None


@dataclass(frozen=True, slots=True)
class Recover:
    """Clear one joint's device fault while the others run: a Dynamixel servo is rebooted
    (its RAM settings restored, then it holds where it is), an ODrive axis gets Clear_Errors and
    closed loop again. Its part stays stopped until the device reports healthy."""

    joint: str


Command = Estop | Reset | MoveJoints | SetTwist | Brake | Recover


@dataclass(frozen=True, slots=True)
class Park:
    """Not a command anyone submits: the loop's own start of the park after a stop request,
    as :attr:`Daemon.on_command` reports it (a recording's ``daemon/commands``)."""


@dataclass(frozen=True, slots=True)
class BaseGeometry:
    """A differential-drive base: its left and right wheel joints (velocity joints), the wheel
    radius and the distance between the wheels (the configuration's ``[base]``)."""

    wheels: tuple[str, str]
    wheel_radius: float = 0.08
    track: float = 0.46
    max_linear: float = 0.5  # m/s: a walking pace near people
    max_angular: float = 1.5  # rad/s


# --------------------------------------------------------------------------- the daemon


@dataclass(slots=True)
class Health:
    """What the health report says; refreshed every cycle."""

    state: str = DaemonState.STARTING.value
    cycles: int = 0
    rate_hz: float = 0.0
    overruns: int = 0
    max_cycle_ms: float = 0.0
    buses: dict[str, dict[str, Any]] = field(default_factory=dict)
    faults: dict[str, str] = field(default_factory=dict)
    stopped_parts: list[str] = field(default_factory=list)


@dataclass(slots=True)
class Odometry:
    """Dead reckoning of the base from the measured wheel velocities (m, rad, m/s, rad/s)."""

    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0
    v: float = 0.0
    w: float = 0.0


#: s: how often the drives' watchdogs are fitted to the loop's longest gap between writes (the
#: longest of the last two such windows): long enough to see a stall of the loaded machine
#: twice, short enough that a window widened for a passing load narrows within half a minute.
_GAP_WINDOW_S = 5.0


class Daemon:
    """Buses + control loop + commands. Construct, :meth:`startup`, :meth:`run`, done."""

    def __init__(
        self,
        buses: Iterable[MotorBus],
        *,
        rate_hz: float = 100.0,
        stop_policy: str = "park_then_torque_off",
        estop_policy: str = "hold",
        realtime_priority: int = 0,
        park_timeout: float = 3.0,
        base: BaseGeometry | None = None,
        parts: Mapping[str, Sequence[str]] | None = None,
        acceleration: float = 4.0,
        accelerations: Mapping[str, float] | None = None,
        paced: bool = True,
        on_cycle: Callable[[Daemon], None] | None = None,
        watchdog_ping: Callable[[], object] | None = None,
        clock: Callable[[], float] | None = None,
    ) -> None:
        if stop_policy not in ("hold", "park_then_torque_off"):
            raise ValueError(f"stop policy {stop_policy!r}: expected hold or park_then_torque_off")
        self.buses = list(buses)
        self.rate_hz = rate_hz
        self.period = 1.0 / rate_hz
        if estop_policy not in ("hold", "torque_off"):
            raise ValueError(f"e-stop policy {estop_policy!r}: expected hold or torque_off")
        self.stop_policy = stop_policy
        self.estop_policy = estop_policy
        if not 0 <= realtime_priority <= 99:
            raise ValueError(f"real-time priority {realtime_priority}: expected 0 or 1..99")
        self.realtime_priority = realtime_priority
        self.park_timeout = park_timeout
        #: The differential-drive base that :class:`SetTwist` drives, or None (no base: a
        #: twist is ignored, and the API refuses it).
        self.base = base
        #: Which joints move and stop together, by part name (the configuration's ``[parts]``):
        #: a faulted or stale joint stops its whole part. Each joint is in one part; a joint
        #: no part names is a part of its own.
        self.parts: dict[str, tuple[str, ...]] = {n: tuple(j) for n, j in (parts or {}).items()}
        #: Joint acceleration limit (rad/s²) for time-parameterising trajectories: the arms
        #: carry nothing heavy, and 4 rad/s² keeps a handover motion gentle to watch.
        self.acceleration = acceleration
        self._accelerations = dict(accelerations or {})
        self.paced = paced
        self.on_cycle = on_cycle
        self.watchdog_ping = watchdog_ping
        #: Called on the loop's thread with (cycle, command) for every command the loop takes:
        #: the e-stops and resets it applies, each queued command (also one it then ignores).
        #: The recorder's daemon/commands channel, which ``hubotd replay`` re-drives.
        self.on_command: Callable[[int, Command | Park], None] | None = None
        #: The loop's time, when given (``hubotd replay`` replays a recording's clock);
        #: otherwise see :meth:`now`.
        self._clock = clock
        self.state = DaemonState.STARTING
        self.health = Health()
        #: Per bus, the seconds its read and write took this cycle, and their smoothed mean in
        #: ms (state/health's ``cycle_ms``: which bus takes the loop's time).
        self._bus_s: dict[str, float] = {}
        self._bus_ms: dict[str, float] = {}
        self.odometry = Odometry()
        self._commands: queue.Queue[Command] = queue.Queue(maxsize=64)
        # The e-stop and reset path: not a queue, so it can never be full. A request bumps a
        # ticket; the loop reads the flags at the start of every cycle (and again before it
        # writes goals), applies them, and records the last ticket it applied.
        self._safety = threading.Condition(threading.Lock())
        self._estop_ticket = 0  # the last e-stop requested
        self._reset_ticket = 0  # the last reset requested
        self._applied_ticket = 0  # the last e-stop or reset the loop applied
        #: The cycle in which the loop last applied an e-stop or reset (:attr:`cycles` then).
        self.applied_cycle = -1
        self._pending_estop = False
        self._pending_reset = False
        # Where each joint of the running motion is going: a motion that pre-empts it and does
        # not name a joint keeps that joint's goal (docs/api.md, cmd/joints).
        self._motion_goal: dict[str, float] = {}
        self._stop = threading.Event()
        self._force_off = threading.Event()
        self._joint_bus: dict[str, MotorBus] = {}
        self._configs: dict[str, JointConfig] = {}
        for bus in self.buses:
            for name, cfg in bus.joints.items():
                if name in self._joint_bus:
                    raise ValueError(f"joint {name!r} is on two buses")
                self._joint_bus[name] = bus
                self._configs[name] = cfg
        self._part: dict[str, str] = {}
        for part, names in self.parts.items():
            for n in names:
                if n in self._part:
                    raise ValueError(f"joint {n!r} is in two parts ({self._part[n]}, {part})")
                self._part[n] = part
        for name in self._configs:
            if name not in self._part:
                self.parts[name] = (name,)
                self._part[name] = name
        if base is not None:
            for wheel in base.wheels:
                wheel_cfg = self._configs.get(wheel)
                if wheel_cfg is None or wheel_cfg.mode is not ControlMode.VELOCITY:
                    raise ValueError(f"base wheel {wheel!r}: expected a velocity joint of a bus")
        #: The parts the wheels are in: the base stops when one of them is stopped.
        self._base_parts = frozenset(self._part[w] for w in base.wheels) if base else frozenset()
        self.positions: dict[str, float] = {}
        self._hold: dict[str, float] = {}  # position goals being held
        #: The goals of the last cycle's write, joint side (rad; rad/s for a velocity joint).
        self._last_goals: dict[str, float] = {}
        # Streams the running motion; a new one pre-empts it without a jump in goal or speed.
        self._executor = TrajectoryExecutor()
        self._twist = (0.0, 0.0)
        #: When the twist lapses to a stop (the loop's clock), or None: it holds.
        self._twist_until: float | None = None
        self._wheels = (0.0, 0.0)
        self.timer: FixedRateTimer | None = None
        self._cycles = 0
        self._fed_at = -math.inf
        for bus in self.buses:
            bus.keepalive = functools.partial(self._feed_others, bus)
        # The longest gap between two writes of goals, over the current and the previous
        # window of _GAP_WINDOW_S: what the drives' watchdogs are sized from (fit_watchdog).
        self._last_write: float | None = None
        self._gap_now = self._gap_before = 0.0
        self._gap_since = 0.0

    # ------------------------------------------------------------------ public, any thread

    def now(self) -> float:
        """The control loop's time: the monotonic clock when paced; when unpaced (lockstep
        experiments, faster than real time), one period per cycle."""
        if self._clock is not None:
            return self._clock()
        return time.monotonic() if self.paced else self._cycles * self.period

    @property
    def estopped(self) -> bool:
        return self.state is DaemonState.ESTOPPED

    @property
    def goals(self) -> Mapping[str, float]:
        """The goals the last cycle wrote, by joint (rad, or rad/s for a velocity joint): what
        the robot was commanded, beside the positions it measured (``state/joints`` ``goal``,
        a recording's action). A joint absent was sent nothing."""
        return self._last_goals

    @property
    def cycles(self) -> int:
        """Cycles completed: during a cycle, that cycle's index (0 for the first)."""
        return self._cycles

    def submit(self, command: Command) -> None:
        """Queue a command for the control loop; raises queue.Full when 64 are waiting.

        :class:`Estop` and :class:`Reset` never wait in that queue and are never refused: they
        go the way of :meth:`request_estop` and :meth:`request_reset`.
        """
        if isinstance(command, Estop):
            self.request_estop()
        elif isinstance(command, Reset):
            self.request_reset()
        else:
            self._commands.put_nowait(command)

    def request_estop(self) -> int:
        """Stop the robot at the start of the next cycle, whatever else is queued. Any thread;
        never blocks on the loop, never refused. Returns a ticket for :meth:`wait_applied`."""
        with self._safety:
            self._estop_ticket = max(self._estop_ticket, self._reset_ticket) + 1
            self._pending_estop, self._pending_reset = True, False  # a later reset is void
            return self._estop_ticket

    def request_reset(self) -> int:
        """Clear faults and leave the e-stop at the start of the next cycle (after an e-stop
        requested before it). Any thread; never refused. Returns a ticket."""
        with self._safety:
            self._reset_ticket = max(self._estop_ticket, self._reset_ticket) + 1
            self._pending_reset = True
            return self._reset_ticket

    def wait_applied(self, ticket: int, timeout: float) -> bool:
        """Whether the loop applied the request ``ticket`` (or a later one) within ``timeout``."""
        with self._safety:
            return self._safety.wait_for(lambda: self._applied_ticket >= ticket, timeout)

    def request_stop(self) -> None:
        """First signal: park and stop. A second one forces torque off at once."""
        if self._stop.is_set():
            self._force_off.set()
            log.warning("second stop request: torque off now")
        self._stop.set()

    @property
    def wheel_goals(self) -> tuple[float, float]:
        """The base's wheel speeds (rad/s, left and right) the loop wrote last."""
        return self._wheels

    @property
    def joints(self) -> dict[str, JointConfig]:
        return dict(self._configs)

    def stopped_part_of(self, joints: Iterable[str]) -> str | None:
        """Why a command to ``joints`` cannot move them, or None: the first of their parts that
        holds because one of its joints is faulted or stale, with the faults the loop last saw.
        Any thread (it reads the health the loop published)."""
        h = self.health
        stopped, faults = h.stopped_parts, h.faults  # replaced each cycle, never mutated
        for part in sorted({self._part.get(n, "") for n in joints} & set(stopped)):
            why = ", ".join(f"{n} {faults[n]}" for n in self.parts[part] if n in faults)
            return f"the {part.replace('_', ' ')} is stopped ({why or 'not answering'})"
        return None

    # ------------------------------------------------------------------ lifecycle

    def startup(self) -> None:
        """Configure and activate every bus; a bus that fails is reported and left out, but
        with no bus up at all the daemon fails."""
        up = []
        for bus in self.buses:
            if bus.configure() and bus.activate():
                up.append(bus)
                continue
            log.error("bus %s did not come up: %s", bus.name, bus.last_error)
            bus.shutdown()
        if not up:
            self.state = DaemonState.FAILED
            raise RuntimeError(
                "no bus came up: "
                + "; ".join(f"{b.name}: {b.last_error or 'failed'}" for b in self.buses)
            )
        self.buses = up
        self._joint_bus = {n: b for n, b in self._joint_bus.items() if b in up}
        for bus in up:
            for name, state in bus.read().items():
                self.positions[name] = state.position
                if self._configs[name].mode is ControlMode.POSITION:
                    self._hold[name] = state.position  # start where the joints are
        self.state = DaemonState.RUNNING
        log.info("daemon running: %d buses, %d joints", len(up), len(self._joint_bus))

    def feed_watchdogs(self) -> None:
        """Write the held goals once, without reading: between :meth:`startup` and :meth:`run`
        the start-up builds the API and the threads, which on a loaded machine takes longer
        than a drive's watchdog window (the wheels faulted before the first cycle). Only on the
        thread that will run the loop, before it runs; goals are what the loop would write."""
        if self.state is DaemonState.RUNNING:
            self._write(self._goals(self.now(), set()))

    def _feed_others(self, busy: MotorBus) -> None:
        """While ``busy`` runs a long transition (a reset's configure, a rebuild), write the
        held goals to every other active bus, at most once a period: a reset of the servos
        with a dead one took over a second here, and the wheels' watchdog tripped meanwhile.
        The loop's thread (the transition runs on it); nothing is read."""
        now = time.monotonic()
        if now - self._fed_at < self.period:
            return
        self._fed_at = now
        goals = dict(self._hold)
        if self.base is not None:
            goals.update(zip(self.base.wheels, self._wheels, strict=True))
        for bus in self.buses:
            if bus is busy or bus.state is not LifecycleState.ACTIVE:
                continue
            mine = {n: v for n, v in goals.items() if n in bus.joints}
            try:
                bus.write(mine)
            except Exception as exc:
                log.error("bus %s: feeding its watchdog failed: %s", bus.name, exc)

    def run(self) -> None:
        """The control loop, until a stop is requested; then park and shut down."""
        self.timer = FixedRateTimer(self.rate_hz)
        if self.realtime_priority:
            self._go_realtime()
        try:
            while not self._stop.is_set():
                self.cycle()
                if self.paced:
                    self.timer.wait()
            self._park()
        finally:
            self.shutdown()

    def _go_realtime(self) -> None:
        """SCHED_FIFO for this thread only (Linux applies it to the calling thread): the loop
        then runs whenever it is ready, ahead of every normal thread, the API's and the
        planner's in this process included. Refused without CAP_SYS_NICE (or an RLIMIT_RTPRIO
        that allows it): the loop runs on, under the normal scheduler, and says so."""
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.realtime_priority))
        except (OSError, AttributeError) as exc:
            log.warning(
                "real-time priority %d refused (%s): the control loop runs under the normal "
                "scheduler (give the service CAP_SYS_NICE or LimitRTPRIO)",
                self.realtime_priority,
                exc,
            )
            return
        log.info("control loop at SCHED_FIFO priority %d", self.realtime_priority)

    def cycle(self) -> None:
        """One control period: read, commands, goals, write, health."""
        timer = self.timer
        if timer is not None:
            timer.begin()
        self._apply_safety()  # first: an e-stop never waits for the bus reads
        states = self._read_all()
        self._apply_safety()  # and one that came in while they ran is not a cycle late
        self._apply_commands()
        stopped = self._stopped_parts(states)
        goals = self._goals(self.now(), stopped)
        self._write(goals)
        self._last_goals = goals
        self._report(states, stopped)
        if self.watchdog_ping is not None:
            self.watchdog_ping()  # from the loop itself: a stalled loop stops the pings
        if self.on_cycle is not None:
            self.on_cycle(self)
        self._cycles += 1

    def shutdown(self) -> None:
        """Apply the stop policy and close the buses. Safe to call twice, and before startup."""
        if self.state is DaemonState.STOPPED:
            return
        if self.state is DaemonState.STARTING and all(
            b.state is LifecycleState.UNCONFIGURED for b in self.buses
        ):
            self.state = DaemonState.STOPPED  # nothing was opened: nothing to stop or say
            return
        # E-stopped with the hold policy, the servos hold where the e-stop left them: turning
        # the torque off would let the arms fall, which is a motion too. A second stop request
        # (force off) still turns it off.
        holding = self.state is DaemonState.ESTOPPED and self.estop_policy == "hold"
        if holding and not self._force_off.is_set() and self.stop_policy != "hold":
            log.warning("e-stopped: the servos keep holding, torque on; stop again for torque off")
        self.state = DaemonState.STOPPING
        for bus in self.buses:
            if (self.stop_policy == "hold" or holding) and not self._force_off.is_set():
                bus.release()  # the servos keep holding, torque on
            else:
                bus.shutdown()  # torque off, close
        self.state = DaemonState.STOPPED
        log.info("daemon stopped")

    # ------------------------------------------------------------------ the loop's parts

    def _read_all(self) -> dict[str, Any]:
        states: dict[str, Any] = {}
        for bus in self.buses:
            if bus.state not in (LifecycleState.INACTIVE, LifecycleState.ACTIVE):
                states.update(bus.states())  # a bus in error waits for a reset
                continue
            started = time.perf_counter()
            try:
                states.update(bus.read())
            except Exception as exc:  # a driver bug must not stop the other buses
                log.exception("bus %s: read failed: %s", bus.name, exc)
            self._bus_s[bus.name] = time.perf_counter() - started
        for name, s in states.items():
            if not s.stale:
                self.positions[name] = s.position
        return states

    def _apply_safety(self) -> None:
        with self._safety:
            estop, reset = self._pending_estop, self._pending_reset
            ticket = max(self._estop_ticket, self._reset_ticket)
            self._pending_estop = self._pending_reset = False
        if not (estop or reset):
            return
        if estop:
            self._estop()
        if reset:
            self._reset()
        # Told after they are applied, and never able to stop them (the recorder's hook).
        if estop:
            self._tell(Estop())
        if reset:
            self._tell(Reset())
        with self._safety:
            self._applied_ticket = max(self._applied_ticket, ticket)
            self.applied_cycle = self._cycles
            self._safety.notify_all()

    def _apply_commands(self) -> None:
        while True:
            try:
                command = self._commands.get_nowait()
            except queue.Empty:
                return
            self._tell(command)
            if isinstance(command, Recover) and self.state is not DaemonState.STOPPING:
                # A faulted device is not moving: clearing it is allowed in an e-stop too.
                bus = self._joint_bus.get(command.joint)
                why = "no such joint" if bus is None else bus.request_recovery(command.joint)
                if why:
                    log.warning("recover %s: %s", command.joint, why)
                else:
                    log.info("recover %s: started", command.joint)
            elif self.state in (DaemonState.ESTOPPED, DaemonState.STOPPING):
                log.warning("command %s ignored: %s", type(command).__name__, self.state.value)
            elif isinstance(command, MoveJoints):
                self._start_trajectory(command.waypoints)
            elif isinstance(command, Brake):
                self._executor.brake(self.now())
                self._motion_goal.clear()
                self._twist = (0.0, 0.0)
            elif isinstance(command, SetTwist):
                b = self.base
                if b is None:
                    log.warning("twist ignored: this robot has no base ([base] in its config)")
                    continue
                v = max(-b.max_linear, min(b.max_linear, command.v))
                w = max(-b.max_angular, min(b.max_angular, command.w))
                self._twist = (v, w)
                self._twist_until = (
                    None if command.timeout_s is None else self.now() + command.timeout_s
                )

    def _tell(self, command: Command | Park) -> None:
        """:attr:`on_command`, if set; whatever it does, the loop goes on (the safety path
        never depends on a recording)."""
        if self.on_command is None:
            return
        try:
            self.on_command(self._cycles, command)
        except Exception as exc:
            log.error("on_command (%s): %s", type(command).__name__, exc)

    def _estop(self) -> None:
        if self.state is DaemonState.ESTOPPED:
            return  # already stopped: a repeated e-stop changes nothing
        log.warning("e-stop")
        self.state = DaemonState.ESTOPPED
        self._executor.stop(self.now())
        self._motion_goal.clear()
        self._twist = (0.0, 0.0)
        self._wheels = (0.0, 0.0)
        for name, cfg in self._configs.items():
            if cfg.mode is ControlMode.POSITION and name in self.positions:
                self._hold[name] = self.positions[name]
        if self.estop_policy == "torque_off":
            for bus in self.buses:
                bus.estop()  # torque off / disarm every motor; the bus stops taking goals

    def _reset(self) -> None:
        if self.state is DaemonState.RUNNING and not self._needs_reset():
            # Nothing to clear: the running motion goes on. A reset used to drop it every time,
            # so a client sending resets in a loop held the robot still.
            log.debug("reset: nothing faulted, nothing to do")
            return
        log.info("reset: clearing faults")
        for bus in self.buses:
            try:
                self._reset_bus(bus)
            except Exception as exc:  # a driver bug in one bus must not end the loop
                log.exception("reset: bus %s: %s", bus.name, exc)
        self._executor.stop(self.now())
        self._motion_goal.clear()
        self.state = DaemonState.RUNNING

    def _needs_reset(self) -> bool:
        """Whether a reset has anything to do while running: a bus not active, a faulted joint,
        or a device left out at the last configure."""
        return any(
            bus.state is not LifecycleState.ACTIVE
            or bus.absent
            or any(s.fault for s in bus.states().values())
            for bus in self.buses
        )

    def _reset_bus(self, bus: MotorBus) -> None:
        """Bring one bus back as far as it comes: a bus that cannot be configured stays in
        error (its joints faulted with the reason, so their parts hold) and the others run."""
        faulted = [n for n, s in bus.states().items() if s.fault]
        if bus.reset_clears_all and bus.state is not LifecycleState.ACTIVE:
            # Such a device (an ODrive) keeps its e-stop until its errors are cleared;
            # clearing is harmless, so a reset clears every one.
            faulted = list(bus.joints)
        if not faulted and bus.state is LifecycleState.ACTIVE:
            return
        if bus.state is LifecycleState.ACTIVE:
            bus.deactivate()
        if bus.state is LifecycleState.INACTIVE and bus.absent:
            bus.cleanup()  # a device left out at the last configure: look for it again
        if bus.state is LifecycleState.ERROR:
            bus.recover()
        if bus.state is LifecycleState.UNCONFIGURED and not bus.configure():
            log.error("reset: bus %s stays stopped: %s", bus.name, bus.last_error)
        if bus.state is LifecycleState.INACTIVE:
            faulted = [n for n in faulted if n not in bus.absent]
            result = bus.clear_faults(faulted) if faulted else {}
            for name, why in result.items():
                if why:
                    log.warning("reset: %s still faulted: %s", name, why)
            if not bus.activate():
                log.error("reset: bus %s stays stopped: %s", bus.name, bus.last_error)
        for name, why in bus.absent.items():
            log.warning("reset: %s left out: %s", name, why)
        if bus.state not in (LifecycleState.INACTIVE, LifecycleState.ACTIVE):
            return  # nothing to read: its joints carry the bus's fault
        for name, s in bus.read().items():
            self.positions[name] = s.position
            if self._configs[name].mode is ControlMode.POSITION:
                self._hold[name] = s.position

    def _start_trajectory(self, waypoints: tuple[Mapping[str, float], ...]) -> None:
        unknown = sorted({n for w in waypoints for n in w} - set(self._configs))
        if unknown:
            log.warning("trajectory refused: unknown joints %s", unknown)
            return
        named = {n for w in waypoints for n in w}
        # Joints of the running motion that this one does not name keep going to their goals.
        carried = (
            {n: q for n, q in self._motion_goal.items() if n not in named}
            if self._executor.active
            else {}
        )
        names = sorted(named | set(carried))
        # From where the goals are now (the hold is updated from a running motion every
        # cycle): a pre-empted motion continues without a jump.
        start = {n: self._hold.get(n, self.positions.get(n, 0.0)) for n in names}
        points = []
        previous = dict(start)
        for i, w in enumerate(waypoints):  # a waypoint that leaves a joint out keeps it
            previous = {
                **previous,
                **(carried if i == 0 else {}),
                **{n: float(v) for n, v in w.items()},
            }
            points.append(previous)
        if self._begin_motion(start, points):
            self._motion_goal = dict(points[-1]) if points else {}

    def _begin_motion(self, start: Mapping[str, float], points: list[dict[str, float]]) -> bool:
        limits = {
            n: MotionLimits(
                self._configs[n].limits.velocity_max,
                self._accelerations.get(n, self.acceleration),
            )
            for n in start
        }
        try:
            trajectory = JointTrajectory(start, points, limits)
        except ValueError as exc:
            log.warning("trajectory refused: %s", exc)
            return False
        if self._executor.active:
            self._executor.preempt(trajectory, self.now())
        else:
            self._executor.start(trajectory, self.now())
        return True

    def _stopped_parts(self, states: Mapping[str, Any]) -> set[str]:
        """The parts with a joint that is faulted or stale in this cycle's ``states``."""
        bad = set()
        for part, names in self.parts.items():
            for n in names:
                if n not in self._joint_bus:
                    continue
                st = states.get(n)
                if st is None:  # not read this cycle: what its bus last had
                    st = self._joint_bus[n].states()[n]
                if not st.ok:
                    bad.add(part)
                    break
        return bad

    def _goals(self, now: float, stopped: set[str]) -> dict[str, float]:
        if self.state in (DaemonState.RUNNING, DaemonState.STOPPING):  # STOPPING: the park
            for name, value in (self._executor.step(now) or {}).items():
                if self._part.get(name) not in stopped:
                    self._hold[name] = value
        goals = dict(self._hold)
        for part in stopped:  # a part with a bad joint holds where it is
            for n in self.parts[part]:
                cfg = self._configs.get(n)
                if n in self.positions and cfg is not None and cfg.mode is ControlMode.POSITION:
                    goals[n] = self._hold[n] = self.positions[n]
        if self.base is not None:
            goals.update(zip(self.base.wheels, self._wheel_goals(self.base, stopped), strict=True))
        return goals

    def _wheel_goals(self, b: BaseGeometry, stopped: set[str]) -> tuple[float, float]:
        if self.state is not DaemonState.RUNNING or not self._base_parts.isdisjoint(stopped):
            self._wheels = (0.0, 0.0)
            return self._wheels
        if self._twist_until is not None and self.now() >= self._twist_until:
            self._twist, self._twist_until = (0.0, 0.0), None  # the stream stopped: so do we
        v, w = self._twist
        target = ((v - w * b.track / 2) / b.wheel_radius, (v + w * b.track / 2) / b.wheel_radius)
        # Ramp the wheels within the acceleration limit (rad/s² at the wheel).
        step = 20.0 * self.period
        self._wheels = tuple(  # type: ignore[assignment]
            cur + max(-step, min(step, tgt - cur))
            for cur, tgt in zip(self._wheels, target, strict=True)
        )
        return self._wheels

    def _fit_watchdogs(self) -> None:
        """Measure the gap since the last write of goals and, every window, give the buses the
        longest one of the last two windows to size their drives' watchdogs from. Only when
        paced: unpaced (lockstep), time is cycles and the twin's watchdogs run on the same
        clock, so every gap is one period."""
        if not self.paced:
            return
        now = time.monotonic()
        if self._last_write is not None:
            self._gap_now = max(self._gap_now, now - self._last_write)
        self._last_write = now
        if now - self._gap_since < _GAP_WINDOW_S:
            return
        longest = max(self._gap_now, self._gap_before)
        self._gap_before, self._gap_now, self._gap_since = self._gap_now, 0.0, now
        for bus in self.buses:
            try:
                bus.fit_watchdog(longest)
            except Exception as exc:  # sizing a watchdog must never stop the loop
                log.exception("bus %s: fitting its watchdog failed: %s", bus.name, exc)

    def _write(self, goals: Mapping[str, float]) -> None:
        self._fit_watchdogs()
        by_bus: dict[MotorBus, dict[str, float]] = {}
        for name, value in goals.items():
            bus = self._joint_bus.get(name)
            if bus is not None:
                by_bus.setdefault(bus, {})[name] = value
        for bus, bus_goals in by_bus.items():
            if bus.state is not LifecycleState.ACTIVE:
                continue
            started = time.perf_counter()
            try:
                bus.write(bus_goals)
            except Exception as exc:
                log.exception("bus %s: write failed: %s", bus.name, exc)
            self._bus_s[bus.name] = self._bus_s.get(bus.name, 0.0) + time.perf_counter() - started

    def _integrate_odometry(self, states: Mapping[str, Any]) -> None:
        b, o = self.base, self.odometry
        if b is None:
            return
        left, right = states.get(b.wheels[0]), states.get(b.wheels[1])
        if left is None or right is None or left.stale or right.stale:
            return
        o.v = b.wheel_radius * (left.velocity + right.velocity) / 2.0
        o.w = b.wheel_radius * (right.velocity - left.velocity) / b.track
        o.x += o.v * math.cos(o.yaw) * self.period
        o.y += o.v * math.sin(o.yaw) * self.period
        o.yaw = math.atan2(math.sin(o.yaw + o.w * self.period), math.cos(o.yaw + o.w * self.period))

    def _report(self, states: Mapping[str, Any], stopped: set[str]) -> None:
        self._integrate_odometry(states)
        h = self.health
        h.state = self.state.value
        if self.timer is not None:
            s = self.timer.stats
            h.cycles = s.cycles
            h.rate_hz = s.rate_hz(time.monotonic())
            h.overruns = s.overruns
            h.max_cycle_ms = s.max_cycle_s * 1e3
        h.faults = {n: st.fault for n, st in states.items() if st.fault}
        h.stopped_parts = sorted(stopped)
        for name, spent in self._bus_s.items():  # smoothed over ~20 cycles
            ms = self._bus_ms.get(name)
            self._bus_ms[name] = spent * 1e3 if ms is None else ms + 0.05 * (spent * 1e3 - ms)
        self._bus_s.clear()
        h.buses = {
            b.name: {
                "state": b.state.value,
                **b.counters(),
                **b.link(),
                **({"cycle_ms": round(self._bus_ms[b.name], 3)} if b.name in self._bus_ms else {}),
            }
            for b in self.buses
        }

    def begin_park(self) -> dict[str, float]:
        """Enter ``stopping`` and start the motion to the safe pose; the joints it moves.

        :meth:`run` calls it (through the park) after a stop request; ``hubotd replay`` calls
        it at the cycle a recording's ``Park`` entry names. Loop thread only."""
        self.state = DaemonState.STOPPING
        self._twist = (0.0, 0.0)
        safe = {
            n: c.safe_position
            for n, c in self._configs.items()
            if c.mode is ControlMode.POSITION and n in self._joint_bus
        }
        if not safe:
            return safe
        self._tell(Park())
        start = {n: self._hold.get(n, self.positions.get(n, 0.0)) for n in safe}
        self._begin_motion(start, [safe])
        return safe

    def _park(self) -> None:
        """Go to the safe pose within ``park_timeout`` (unless told to stop at once)."""
        if self._force_off.is_set() or self.state is DaemonState.FAILED:
            return
        self._apply_safety()  # an e-stop sent just before the stop request still counts
        if self.state is DaemonState.ESTOPPED:
            # An e-stopped robot does not move again until a person resets it, not even to
            # park: the joints stay as the e-stop left them (see shutdown()).
            log.warning("e-stopped: not parking; the joints stay where the e-stop left them")
            return
        safe = self.begin_park()
        if not safe:
            return
        deadline = time.monotonic() + self.park_timeout
        timer = FixedRateTimer(self.rate_hz)
        self.timer = timer
        while time.monotonic() < deadline and not self._force_off.is_set():
            self.cycle()
            if self.estopped:  # (a property: mypy must not take the state as narrowed here)
                log.warning("park stopped by an e-stop")
                return
            if not self._executor.active and all(
                abs(self.positions.get(n, math.inf) - q) < 0.02 for n, q in safe.items()
            ):
                log.info("parked")
                break
            if self.paced:
                timer.wait()
        else:
            if self._force_off.is_set():
                log.warning("park cut short: torque off now")
            else:
                log.warning("park did not finish within %.1f s", self.park_timeout)
        self.state = DaemonState.STOPPING
