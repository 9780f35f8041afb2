"""The simple motor model for every servo on a bus at once: one bank, stepped together.

:class:`~hubotd.sim_backend.physics.FirstOrderActuator` is one shaft: a Python object integrated
on its own whenever it is asked, several times per control cycle. A bus of twelve of them spent
most of a lockstep control cycle in those sub-steps (docs/twin.md, "Profile"). :class:`MotorBank`
holds the same model for ``n`` shafts as columns (position, velocity, acceleration,
temperature, and the command each was given), integrates all of them once per clock reading,
and does not step a shaft that rests on its goal. :meth:`MotorBank.joint` gives each emulated
servo an :class:`~hubotd.sim_backend.physics.Actuator` view of its row.

Same model, same numbers: the equations are FirstOrderActuator's, term for term, so a bank and
twelve objects asked at the same clock readings agree to the bit (``tests/test_motor_bank.py``).
One difference by design: the bank integrates every shaft whenever any of them is asked, so
shafts share their sub-step boundaries; objects asked at different moments split time
differently and agree only to rounding.

Why not numpy: measured on this machine, one vectorised sub-step for 12 shafts costs 17-30 µs
(a dozen ufunc calls on tiny arrays), 10 sub-steps per 20 ms cycle whatever moves: 0.31 ms a
cycle against 0.40 ms for the objects. This loop costs about 1.2 µs per moving shaft and
sub-step, and a resting shaft almost nothing.

Pure computation: no I/O, no threads. The clock decides what "now" is.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence

from hubotd.sim_backend.physics import (
    _REST_POSITION,
    _REST_SPEED,
    ActuatorCommand,
    ActuatorState,
    Clock,
    DriveMode,
    MotorModelParams,
)

_OFF, _POSITION, _VELOCITY = 0, 1, 2
#: Stall current of an XM430 at 12 V (as FirstOrderActuator).
_STALL_CURRENT = 2.3


class MotorBank:
    """``n`` first-order shafts (velocity- and acceleration-limited followers), stepped together.

    The state and the commands are per-shaft columns (position, velocity, acceleration,
    temperature; enabled, mode, goal, profile limits). A shaft at rest
    (exactly on its position goal, or torque off, or a zero velocity goal, and not moving) is
    not stepped: its position and velocity cannot change, only its temperature, which follows
    the same Euler steps.
    """

    #: Integration sub-step bound, as FirstOrderActuator's (keeps the model stable).
    MAX_STEP = 0.002

    def __init__(
        self,
        clock: Clock,
        params: Sequence[MotorModelParams] | MotorModelParams | None = None,
        n: int | None = None,
    ) -> None:
        if params is None or isinstance(params, MotorModelParams):
            if n is None or n < 1:
                raise ValueError(f"a bank of {n!r} shafts: expected n >= 1")
            plist = [params or MotorModelParams()] * n
        else:
            plist = list(params)
            if not plist:
                raise ValueError("a bank of 0 shafts: expected at least one parameter set")
        self.clock = clock
        self.params = tuple(plist)
        self.n = n = len(plist)
        self.pos = [0.0] * n
        self.vel = [0.0] * n
        self.acc = [0.0] * n
        self.temp = [p.ambient_temperature for p in plist]
        self._commands = [ActuatorCommand()] * n
        # Per shaft, what the step needs of its command: (kind, goal, vmax, amax).
        self._drive: list[tuple[int, float, float, float]] = [
            (_OFF, 0.0, p.max_velocity, p.max_acceleration) for p in plist
        ]
        #: Extra heat in °C/s per shaft (overheating injection), and stalled shafts (overload).
        self.extra_heating = [0.0] * n
        self.stalled = [False] * n
        self._t = clock.now()
        self._lock = threading.Lock()
        self._joints = [BankJoint(self, i) for i in range(n)]

    def joint(self, index: int) -> BankJoint:
        """The :class:`~hubotd.sim_backend.physics.Actuator` of shaft ``index``."""
        return self._joints[index]

    # ------------------------------------------------------------------ per shaft

    def command(self, index: int, cmd: ActuatorCommand) -> None:
        with self._lock:
            self._integrate()
            self._commands[index] = cmd
            p = self.params[index]
            vmax = min(cmd.max_velocity, p.max_velocity) if cmd.max_velocity > 0 else p.max_velocity
            amax = (
                min(cmd.max_acceleration, p.max_acceleration)
                if cmd.max_acceleration > 0
                else p.max_acceleration
            )
            if not cmd.enabled or cmd.mode is DriveMode.CURRENT:
                self._drive[index] = (_OFF, 0.0, vmax, amax)
            elif cmd.mode is DriveMode.POSITION:
                self._drive[index] = (_POSITION, cmd.position, vmax, amax)
            else:
                self._drive[index] = (_VELOCITY, max(-vmax, min(vmax, cmd.velocity)), vmax, amax)

    def goal(self, index: int) -> float:
        """What shaft ``index``'s last command drives it to: the position (rad) in position
        mode, the velocity (rad/s, within its limit) in velocity mode, 0.0 when it is off."""
        with self._lock:
            return self._drive[index][1]

    def set_position(self, index: int, position: float) -> None:
        with self._lock:
            self._integrate()
            self.pos[index] = position
            self.vel[index] = 0.0

    def set_stalled(self, index: int, value: bool) -> None:
        with self._lock:
            self._integrate()
            self.stalled[index] = value

    def set_extra_heating(self, index: int, value: float) -> None:
        with self._lock:
            self._integrate()
            self.extra_heating[index] = value

    def state(self, index: int) -> ActuatorState:
        with self._lock:
            self._integrate()
            vel = self.vel[index]
            current = 0.0
            if self._commands[index].enabled:
                p = self.params[index]
                current = math.copysign(p.idle_current, vel or 1.0)
                current += p.current_per_acceleration * self.acc[index]
                if self.stalled[index]:
                    current = math.copysign(_STALL_CURRENT, current)
            return ActuatorState(self.pos[index], vel, current, self.temp[index])

    # ------------------------------------------------------------------ all shafts

    def _integrate(self) -> None:
        now = self.clock.now()
        dt_total = now - self._t
        if dt_total <= 1e-12:
            self._t = now
            return
        self._t = now
        steps: list[float] = []
        while dt_total > 1e-12:
            dt = min(dt_total, self.MAX_STEP)
            dt_total -= dt
            steps.append(dt)
        for i in range(self.n):
            self._advance(i, steps)

    def _advance(self, i: int, steps: list[float]) -> None:
        # FirstOrderActuator._step, sub-step by sub-step, for shaft i.
        p = self.params[i]
        kind, goal, vmax, amax = self._drive[i]
        pos, vel, acc, temp = self.pos[i], self.vel[i], self.acc[i], self.temp[i]
        stalled, extra = self.stalled[i], self.extra_heating[i]
        enabled = self._commands[i].enabled
        idle, cpa, heating = p.idle_current, p.current_per_acceleration, p.heating
        ambient, cooling, gain = p.ambient_temperature, p.cooling_time, p.position_gain
        if (
            vel == 0.0
            and acc == 0.0
            and (
                (kind == _POSITION and pos == goal)
                or (kind == _OFF)
                or (kind == _VELOCITY and goal == 0.0)
                or (stalled and kind != _POSITION)
            )
        ):
            # At rest: the step leaves position, velocity and acceleration as they are (no
            # demand, or none it can follow -> dv = 0); only the temperature moves.
            current = (_STALL_CURRENT if stalled else idle) if enabled else 0.0
            heat = heating * current * current + extra
            for dt in steps:
                temp += (heat - (temp - ambient) / cooling) * dt
            self.temp[i] = temp
            return
        sqrt, copysign = math.sqrt, math.copysign
        # min()/max() written out as comparisons (the same value, ties included; cheaper).
        for dt in steps:
            if stalled:
                target = 0.0
                vel = 0.0
            elif kind == _POSITION:
                error = goal - pos
                magnitude = abs(error)
                stop_speed = sqrt(2.0 * amax * magnitude)
                speed = vmax
                toward = gain * magnitude
                if toward < speed:
                    speed = toward
                if stop_speed < speed:
                    speed = stop_speed
                target = copysign(speed, error)
            elif kind == _VELOCITY:
                target = goal
            else:
                target = 0.0
            limit = amax * dt
            dv = target - vel
            if dv > limit:
                dv = limit
            elif dv < -limit:
                dv = -limit
            acc = dv / dt
            vel += dv
            pos += vel * dt
            if kind == _POSITION and abs(goal - pos) <= _REST_POSITION and abs(vel) <= _REST_SPEED:
                pos, vel, acc = goal, 0.0, 0.0  # settled (see _REST_POSITION)
            current = idle + abs(cpa * acc) if enabled else 0.0
            if stalled and enabled:
                current = _STALL_CURRENT
            heat = heating * current * current + extra
            temp += (heat - (temp - ambient) / cooling) * dt
        self.pos[i], self.vel[i], self.acc[i], self.temp[i] = pos, vel, acc, temp


class BankJoint:
    """One shaft of a :class:`MotorBank`, as an :class:`~hubotd.sim_backend.physics.Actuator`."""

    def __init__(self, bank: MotorBank, index: int) -> None:
        self.bank = bank
        self.index = index
        self.clock = bank.clock

    def __repr__(self) -> str:
        return f"<BankJoint {self.index} of {self.bank.n}>"

    @property
    def params(self) -> MotorModelParams:
        return self.bank.params[self.index]

    def command(self, cmd: ActuatorCommand) -> None:
        self.bank.command(self.index, cmd)

    def state(self) -> ActuatorState:
        return self.bank.state(self.index)

    def set_position(self, position: float) -> None:
        self.bank.set_position(self.index, position)

    @property
    def stalled(self) -> bool:
        return bool(self.bank.stalled[self.index])

    @stalled.setter
    def stalled(self, value: bool) -> None:
        self.bank.set_stalled(self.index, value)

    @property
    def extra_heating(self) -> float:
        return float(self.bank.extra_heating[self.index])

    @extra_heating.setter
    def extra_heating(self, value: float) -> None:
        self.bank.set_extra_heating(self.index, value)


__all__ = ["BankJoint", "MotorBank"]
