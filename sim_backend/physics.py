"""What moves an emulated motor: the pluggable physics behind the emulated controllers.

An emulated controller (XM430, ODrive axis) speaks its wire protocol and keeps its control
table; what its shaft does is delegated to an :class:`Actuator`. The controller tells it the
command (torque on/off, position or velocity goal, profile limits) and asks it for the present
state. This module has the simple model used when there is no physics engine
(``--physics none``): a velocity- and acceleration-limited first-order follower. The PyBullet
twin provides actuators backed by simulated joints with the same interface.

Time: actuators do not run their own threads. The :class:`Clock` decides what "now" is:
:class:`MonotonicClock` for real time, :class:`ManualClock` for lockstep tests and experiments
that advance time explicitly. An actuator integrates up to ``clock.now()`` whenever it is asked
for its state or given a new command, so its state is always current and deterministic for a
given sequence of clock readings.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from enum import Enum
from typing import Protocol


class Clock(Protocol):
    def now(self) -> float:
        """Seconds, monotonic."""
        ...


class MonotonicClock:
    """Real time."""

    def now(self) -> float:
        return time.monotonic()


class ManualClock:
    """Time that only moves when told to: lockstep simulation and deterministic tests."""

    def __init__(self, start: float = 0.0) -> None:
        self._t = start
        self._lock = threading.Lock()

    def now(self) -> float:
        # Reading one float attribute is atomic in CPython; only advance() needs the lock (read
        # many times a cycle by every emulated motor, the lock cost more than the rest of now()).
        return self._t

    def advance(self, dt: float) -> float:
        if dt < 0 or not math.isfinite(dt):
            raise ValueError(f"clock step {dt!r}: expected a finite number >= 0")
        with self._lock:
            self._t += dt
            return self._t


class DriveMode(Enum):
    POSITION = "position"
    VELOCITY = "velocity"
    CURRENT = "current"  # torque control; the simple model treats it as "no position control"


# Not frozen: these are made several times per control cycle for every emulated motor, and a
# frozen dataclass takes 4-8 times longer to build (0.7-1.4 µs against 0.18 µs). Treat them as
# values all the same: nobody changes one after making it.
@dataclass(slots=True)
class ActuatorCommand:
    """What the controller asks the shaft to do (SI, motor side)."""

    enabled: bool = False  # torque on / closed loop
    mode: DriveMode = DriveMode.POSITION
    position: float = 0.0  # rad, for POSITION
    velocity: float = 0.0  # rad/s, for VELOCITY
    max_velocity: float = 0.0  # rad/s, 0 = the actuator's own maximum
    max_acceleration: float = 0.0  # rad/s², 0 = the actuator's own maximum


@dataclass(slots=True)
class ActuatorState:
    position: float  # rad
    velocity: float  # rad/s
    current: float  # A
    temperature: float  # °C


class Actuator(Protocol):
    """The physics side of one emulated motor."""

    def command(self, cmd: ActuatorCommand) -> None: ...

    def state(self) -> ActuatorState: ...

    def set_position(self, position: float) -> None:
        """Teleport the shaft (start-up pose, Clear of the multi-turn count)."""
        ...


@dataclass(frozen=True, slots=True)
class MotorModelParams:
    """Parameters of the simple model. Defaults: an XM430-W350-like servo unloaded at 12 V.

    The XM430-W350's no-load speed is 46 rev/min ≈ 4.8 rad/s; 40 rad/s² reaches it in ~0.12 s,
    about what a lightly loaded arm joint does. Current is modelled as a holding current plus a
    part proportional to acceleration, enough for a non-zero, moving effort reading.
    Temperature rises with current squared and relaxes to ambient with a 300 s time constant:
    0.1 °C/s per A² gives a steady rise of 30 °C per A², so a servo held near its stall current
    (~2 A) passes the 80 °C limit within minutes, as a real XM430 does, while ordinary motion
    warms it by a few degrees.
    """

    max_velocity: float = 4.8
    max_acceleration: float = 40.0
    position_gain: float = 20.0  # 1/s: velocity demand per rad of position error
    idle_current: float = 0.05  # A with torque on and no motion
    current_per_acceleration: float = 0.01  # A per rad/s²
    ambient_temperature: float = 25.0  # °C
    heating: float = 0.1  # °C/s per A²
    cooling_time: float = 300.0  # s


#: A position-controlled shaft this close to its goal and this slow is at rest on it (snapped
#: exactly onto the goal): 1e-9 rad is a millionth of an encoder pulse (1.5e-3 rad), so nothing
#: readable changes, and a resting shaft needs no more integration (the P-loop alone would only
#: approach the goal geometrically, for ever). Shared with :class:`~hubotd.sim_backend.
#: motor_bank.MotorBank`.
_REST_POSITION = 1e-9
_REST_SPEED = 1e-9


class FirstOrderActuator:
    """Velocity- and acceleration-limited follower: the motor model when there is no physics.

    Position mode: velocity demand = gain × error, capped by the profile velocity, reached
    within the acceleration limit. Velocity mode: ramps to the goal velocity. Torque off: the
    shaft coasts to rest under the acceleration limit (a back-driven gear train stops quickly).
    """

    def __init__(
        self,
        clock: Clock,
        params: MotorModelParams | None = None,
        position: float = 0.0,
    ) -> None:
        self.clock = clock
        self.params = params or MotorModelParams()
        self._cmd = ActuatorCommand()
        self._pos = position
        self._vel = 0.0
        self._acc = 0.0
        self._temp = self.params.ambient_temperature
        self._t = clock.now()
        self._lock = threading.Lock()
        #: Extra heat in °C/s, for fault injection (overheating) by the twin.
        self.extra_heating = 0.0
        #: When set, the shaft cannot move (a stall, for overload injection).
        self.stalled = False

    def command(self, cmd: ActuatorCommand) -> None:
        with self._lock:
            self._integrate()
            self._cmd = cmd

    def set_position(self, position: float) -> None:
        with self._lock:
            self._integrate()
            self._pos = position
            self._vel = 0.0

    def state(self) -> ActuatorState:
        with self._lock:
            self._integrate()
            p = self.params
            current = 0.0
            if self._cmd.enabled:
                current = math.copysign(p.idle_current, self._vel or 1.0)
                current += p.current_per_acceleration * self._acc
            if self.stalled and self._cmd.enabled:
                current = math.copysign(2.3, current)  # stall current of an XM430 at 12 V
            return ActuatorState(self._pos, self._vel, current, self._temp)

    # Integration in small sub-steps keeps the model stable whatever the polling rate.
    _MAX_STEP = 0.002

    def _integrate(self) -> None:
        now = self.clock.now()
        dt_total = now - self._t
        self._t = now
        while dt_total > 1e-12:
            dt = min(dt_total, self._MAX_STEP)
            dt_total -= dt
            self._step(dt)

    def _step(self, dt: float) -> None:
        p, cmd = self.params, self._cmd
        vmax = min(cmd.max_velocity, p.max_velocity) if cmd.max_velocity > 0 else p.max_velocity
        amax = (
            min(cmd.max_acceleration, p.max_acceleration)
            if cmd.max_acceleration > 0
            else p.max_acceleration
        )
        if self.stalled:
            target_vel = 0.0
            self._vel = 0.0
        elif not cmd.enabled or cmd.mode is DriveMode.CURRENT:
            target_vel = 0.0
        elif cmd.mode is DriveMode.POSITION:
            error = cmd.position - self._pos
            # The fastest speed from which the shaft can still stop at the goal.
            stop_speed = math.sqrt(2.0 * amax * abs(error))
            target_vel = math.copysign(min(vmax, p.position_gain * abs(error), stop_speed), error)
        else:
            target_vel = max(-vmax, min(vmax, cmd.velocity))
        dv = max(-amax * dt, min(amax * dt, target_vel - self._vel))
        self._acc = dv / dt if dt > 0 else 0.0
        self._vel += dv
        self._pos += self._vel * dt
        if (
            cmd.enabled
            and cmd.mode is DriveMode.POSITION
            and abs(cmd.position - self._pos) <= _REST_POSITION
            and abs(self._vel) <= _REST_SPEED
        ):
            self._pos, self._vel, self._acc = cmd.position, 0.0, 0.0
        current = p.idle_current + abs(p.current_per_acceleration * self._acc) if cmd.enabled else 0
        if self.stalled and cmd.enabled:
            current = 2.3
        heat = p.heating * current * current + self.extra_heating
        self._temp += (heat - (self._temp - p.ambient_temperature) / p.cooling_time) * dt
