"""Trajectory execution: waypoints time-parameterised within joint limits, and base twists.

A planned trajectory is a list of intermediate configurations (docs/design.md §10: the IGA's six
configurations of four arm joints, SSGA-2's four). :class:`JointTrajectory` turns them into a
function of time that the control loop samples once per period; :class:`TrajectoryExecutor` holds
the one that is running and lets it be pre-empted (a new trajectory, an e-stop, a mode change)
without a jump in the commanded goal. For the mobile base, :func:`wheel_speeds` maps a twist to
the two wheel velocities of the differential drive and :class:`TwistRamp` limits its
acceleration.

Pure computation: numpy and the standard library, no threads, no I/O, no clock of its own —
every time is a float in seconds supplied by the caller (the control loop's monotonic clock).

Time parameterisation (rest to rest, synchronised)
--------------------------------------------------
Every segment between two successive configurations is a rest-to-rest move: **all joints stop
at every waypoint** (zero velocity there). This is the simple choice that keeps the limits
provably respected; blending through waypoints would be smoother but needs a proof per blend.

For a joint with limits ``v̄``, ``ā`` and displacement ``d`` the shortest rest-to-rest move is a
trapezoid, or a triangle when the joint never reaches ``v̄``::

    T_j = 2·√(|d|/ā)          if |d| ≤ v̄²/ā     (triangular)
    T_j = |d|/v̄ + v̄/ā         otherwise         (trapezoidal)

A segment lasts ``T = max_j T_j``, and every joint of the segment starts and ends together
(synchronised). A joint that could be faster is given the trapezoid of duration exactly ``T``
with the smallest peak acceleration that respects its velocity limit::

    v = min(v̄, 2|d|/T),   a = v² / (v·T − |d|),   t_a = v/a

Proof that this stays within the limits: ``v ≤ v̄`` by construction. Over ``v ∈ (|d|/T, 2|d|/T]``
the acceleration ``a(v) = v²/(vT − |d|)`` decreases as ``v`` grows, and ``T ≥ T_j`` is exactly the
condition ``a(min(v̄, 2|d|/T)) ≤ ā`` (in the triangular case ``a = 4|d|/T² ≤ 4|d|/T_j² = ā``; in
the trapezoidal case ``a = v̄²/(v̄T − |d|) ≤ v̄²/(v̄T_j − |d|) = ā``). The limiting joint gets its
own minimum-time profile back.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

Configuration = Mapping[str, float]
"""Joint positions by joint name, in radians."""


@dataclass(frozen=True, slots=True)
class JointLimits:
    """How fast a joint may be commanded to move: ``|q̇| ≤ velocity``, ``|q̈| ≤ acceleration``."""

    velocity: float  # rad/s
    acceleration: float  # rad/s²

    def __post_init__(self) -> None:
        for name, value in (("velocity", self.velocity), ("acceleration", self.acceleration)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"joint {name} limit {value!r}: expected a finite number > 0")


def minimum_move_time(distance: float, limits: JointLimits) -> float:
    """The shortest rest-to-rest time for ``|distance|`` rad within ``limits`` (see module)."""
    d = abs(distance)
    v, a = limits.velocity, limits.acceleration
    if d <= v * v / a:
        return 2.0 * math.sqrt(d / a)
    return d / v + v / a


class _Motion(Protocol):
    """A commanded motion of some joints, as a function of the time since it began."""

    @property
    def joints(self) -> tuple[str, ...]: ...

    @property
    def duration(self) -> float: ...

    @property
    def limits(self) -> Mapping[str, JointLimits]: ...

    def sample(self, t: float) -> dict[str, float]: ...

    def velocity(self, t: float) -> dict[str, float]: ...


@dataclass(frozen=True, slots=True)
class _Segment:
    """One synchronised rest-to-rest move; arrays are over the trajectory's joints."""

    begin: float  # s since the trajectory started
    duration: float
    q0: FloatArray
    q1: FloatArray  # the end configuration, returned exactly at the end
    sign: FloatArray  # sign of the displacement (0 for a joint that does not move)
    distance: FloatArray  # |q1 − q0|
    cruise: FloatArray  # peak speed v
    accel: FloatArray  # a
    ramp: FloatArray  # t_a, time spent accelerating (and decelerating)

    def travelled(self, tau: float) -> FloatArray:
        """Distance covered (≥ 0, per joint) ``tau`` seconds into the segment."""
        tail = self.duration - tau
        accelerating = 0.5 * self.accel * tau * tau
        cruising = 0.5 * self.distance + self.cruise * (tau - 0.5 * self.duration)
        decelerating = self.distance - 0.5 * self.accel * tail * tail
        s = np.where(
            tau < self.ramp, accelerating, np.where(tail < self.ramp, decelerating, cruising)
        )
        return np.asarray(s, dtype=np.float64)

    def speed(self, tau: float) -> FloatArray:
        tail = self.duration - tau
        s = np.where(
            tau < self.ramp,
            self.accel * tau,
            np.where(tail < self.ramp, self.accel * tail, self.cruise),
        )
        return np.asarray(s, dtype=np.float64)


def _plan_segment(
    begin: float, q0: FloatArray, q1: FloatArray, vmax: FloatArray, amax: FloatArray
) -> _Segment | None:
    delta = q1 - q0
    distance = np.abs(delta)
    moving = distance > 0.0
    if not moving.any():
        return None
    triangular = distance <= vmax * vmax / amax
    times = np.where(triangular, 2.0 * np.sqrt(distance / amax), distance / vmax + vmax / amax)
    duration = float(times.max())
    if duration <= 0.0:
        return None  # a denormal move whose time underflows: the waypoint is reached at once
    safe_distance = np.where(moving, distance, 1.0)  # avoids 0/0 for joints at rest
    cruise = np.minimum(vmax, 2.0 * safe_distance / duration)
    # The limiting joint's denominator is v̄²/ā up to rounding: fall back to ā where it is not
    # positive, and clamp, so rounding can never push a joint over its limit.
    slack = cruise * duration - safe_distance
    accel = np.divide(cruise * cruise, slack, out=amax.copy(), where=slack > 0.0)
    accel = np.minimum(accel, amax)
    # A displacement so small that v² underflows gives a = 0: it then jumps its ~1e-300 rad
    # at mid-segment instead of dividing by zero.
    half = np.full_like(q0, 0.5 * duration)
    ramp = np.minimum(np.divide(cruise, accel, out=half.copy(), where=accel > 0.0), half)
    zero = np.zeros_like(q0)
    return _Segment(
        begin=begin,
        duration=duration,
        q0=q0,
        q1=q1,
        sign=np.sign(delta),
        distance=distance,
        cruise=np.where(moving, cruise, zero),
        accel=np.where(moving, accel, zero),
        ramp=np.where(moving, ramp, zero),
    )


def _finite_configuration(
    label: str, configuration: Configuration, joints: Sequence[str]
) -> FloatArray:
    missing = [j for j in joints if j not in configuration]
    extra = sorted(set(configuration) - set(joints))
    if missing or extra:
        problems = []
        if missing:
            problems.append(f"missing {', '.join(missing)}")
        if extra:
            problems.append(f"unknown {', '.join(extra)}")
        raise ValueError(
            f"{label}: {'; '.join(problems)} (expected exactly the joints {', '.join(joints)})"
        )
    values = np.array([float(configuration[j]) for j in joints], dtype=np.float64)
    if not np.isfinite(values).all():
        bad = [j for j, x in zip(joints, values, strict=True) if not math.isfinite(x)]
        raise ValueError(f"{label}: joint {', '.join(bad)} is not a finite number of radians")
    return values


class JointTrajectory:
    """Waypoints from ``start`` (the measured configuration), timed within joint limits.

    ``waypoints`` are the intermediate (and final) configurations to pass through, each naming
    exactly the joints of ``start``; ``limits`` gives every one of those joints its velocity and
    acceleration limit (extra entries are ignored). The timing is rest-to-rest and synchronised
    (see the module docstring): the robot stops at every waypoint. Repeated configurations are
    kept as waypoints but take no time.
    """

    __slots__ = (
        "_begins", "_columns", "_joints", "_knots", "_limits", "_segments", "_start", "_waypoints",
    )  # fmt: skip

    def __init__(
        self,
        start: Configuration,
        waypoints: Iterable[Configuration],
        limits: Mapping[str, JointLimits],
    ) -> None:
        self._joints = tuple(start)
        if not self._joints:
            raise ValueError("a trajectory needs at least one joint")
        missing = [j for j in self._joints if j not in limits]
        if missing:
            raise ValueError(f"no velocity/acceleration limits for joint {', '.join(missing)}")
        self._limits = {j: limits[j] for j in self._joints}
        vmax = np.array([self._limits[j].velocity for j in self._joints], dtype=np.float64)
        amax = np.array([self._limits[j].acceleration for j in self._joints], dtype=np.float64)

        self._start = _finite_configuration("trajectory start", start, self._joints)
        points = [
            _finite_configuration(f"waypoint {i}", w, self._joints) for i, w in enumerate(waypoints)
        ]
        self._waypoints = tuple(points)
        segments: list[_Segment] = []
        knots = [0.0]
        t = 0.0
        previous = self._start
        for q in points:
            segment = _plan_segment(t, previous, q, vmax, amax)
            if segment is not None:
                segments.append(segment)
                t += segment.duration
            knots.append(t)
            previous = q
        self._segments = tuple(segments)
        self._begins = tuple(s.begin for s in segments)
        self._knots = tuple(knots)
        self._columns = tuple(
            tuple(
                zip(
                    self._joints,
                    *(a.tolist() for a in (s.q0, s.sign, s.distance, s.cruise, s.accel, s.ramp)),
                    strict=True,
                )
            )
            for s in segments
        )

    # -- what it is --------------------------------------------------------------------------

    @property
    def joints(self) -> tuple[str, ...]:
        return self._joints

    @property
    def limits(self) -> Mapping[str, JointLimits]:
        return dict(self._limits)

    @property
    def start(self) -> dict[str, float]:
        return self._as_dict(self._start)

    @property
    def waypoints(self) -> tuple[dict[str, float], ...]:
        """The configurations after the start, in order."""
        return tuple(self._as_dict(q) for q in self._waypoints)

    @property
    def end(self) -> dict[str, float]:
        return self._as_dict(self._waypoints[-1] if self._waypoints else self._start)

    @property
    def knot_times(self) -> tuple[float, ...]:
        """When the start and each waypoint are reached (s since start; first is 0)."""
        return self._knots

    @property
    def duration(self) -> float:
        return self._knots[-1]

    def done(self, t: float) -> bool:
        """Whether the end has been reached ``t`` seconds after the start."""
        return t >= self.duration

    def from_start(self, start: Configuration) -> JointTrajectory:
        """The same waypoints and limits, starting from another configuration."""
        return JointTrajectory(start, self.waypoints, self._limits)

    @property
    def segments(self) -> tuple[_Segment, ...]:
        """The planned segments in time order (each joint's travel between two knots)."""
        return self._segments

    # -- sampling ----------------------------------------------------------------------------

    def segment_at(self, t: float) -> _Segment | None:
        """The segment under way at ``t``, None before the first or after the last."""
        if not self._segments or t <= 0.0 or t >= self.duration:
            return None
        i = bisect.bisect_right(self._begins, t) - 1
        return self._segments[i]

    def sample(self, t: float) -> dict[str, float]:
        """The goal configuration ``t`` seconds after the start (clamped to start and end).

        From :attr:`duration` on this is :attr:`end`, exactly.
        """
        if t >= self.duration:
            return self.end  # also for a trajectory of no duration: done(0) holds
        if t <= 0.0:
            return self.start
        i = bisect.bisect_right(self._begins, t) - 1
        if i < 0:
            return self.end
        segment = self._segments[i]
        tau = t - segment.begin
        if tau >= segment.duration:
            return self._as_dict(segment.q1)
        # Once per control period: _Segment.travelled's arithmetic, term for term (so the same
        # floats), on plain floats, which costs a fifth of a dozen ufunc calls on tiny arrays.
        duration = segment.duration
        tail = duration - tau
        out = {}
        for j, q0, sign, distance, cruise, accel, ramp in self._columns[i]:
            if tau < ramp:
                s = 0.5 * accel * tau * tau
            elif tail < ramp:
                s = distance - 0.5 * accel * tail * tail
            else:
                s = 0.5 * distance + cruise * (tau - 0.5 * duration)
            out[j] = q0 + sign * s
        return out

    def velocity(self, t: float) -> dict[str, float]:
        """The commanded joint velocities (rad/s) ``t`` seconds after the start."""
        segment = self.segment_at(t)
        if segment is None:
            return dict.fromkeys(self._joints, 0.0)
        return self._as_dict(segment.sign * segment.speed(t - segment.begin))

    def _as_dict(self, values: FloatArray) -> dict[str, float]:
        return {j: float(x) for j, x in zip(self._joints, values, strict=True)}

    def __repr__(self) -> str:
        return (
            f"JointTrajectory(joints={list(self._joints)}, waypoints={len(self._waypoints)}, "
            f"duration={self.duration:.3f}s)"
        )


class _Brake:
    """Every joint decelerates at its acceleration limit from its current velocity to rest.

    Used to leave a motion without a jump in position or velocity; joints stop independently
    (each as soon as it can), so the stopping point is reached in ``max_j |v_j|/a_j`` seconds.
    """

    __slots__ = ("_a", "_joints", "_limits", "_p0", "_stop", "_v0", "duration")

    def __init__(
        self,
        position: Configuration,
        velocity: Configuration,
        limits: Mapping[str, JointLimits],
    ) -> None:
        self._joints = tuple(position)
        self._limits = {j: limits[j] for j in self._joints}
        self._p0 = np.array([position[j] for j in self._joints], dtype=np.float64)
        self._v0 = np.array([velocity[j] for j in self._joints], dtype=np.float64)
        self._a = np.array([self._limits[j].acceleration for j in self._joints], dtype=np.float64)
        self._stop = np.abs(self._v0) / self._a
        self.duration = float(self._stop.max()) if self._joints else 0.0

    @property
    def joints(self) -> tuple[str, ...]:
        return self._joints

    @property
    def limits(self) -> Mapping[str, JointLimits]:
        return self._limits

    def sample(self, t: float) -> dict[str, float]:
        tc = np.clip(t, 0.0, self._stop)
        q = self._p0 + self._v0 * tc - 0.5 * np.sign(self._v0) * self._a * tc * tc
        return {j: float(x) for j, x in zip(self._joints, q, strict=True)}

    def velocity(self, t: float) -> dict[str, float]:
        tc = np.clip(t, 0.0, self._stop)
        v = self._v0 - np.sign(self._v0) * self._a * tc
        return {j: float(x) for j, x in zip(self._joints, v, strict=True)}


@dataclass(frozen=True, slots=True)
class _Scheduled:
    begin: float  # executor time (the caller's clock) at which the motion's t = 0
    motion: _Motion


class TrajectoryExecutor:
    """Streams the goals of the running trajectory, one call of :meth:`step` per control period.

    The commanded goal never jumps while a motion runs: :meth:`preempt` first brings every
    moving joint to rest within its acceleration limit, from the goal and velocity commanded at
    that instant, and the new trajectory then starts from where they stopped. :meth:`stop` is the
    e-stop: from the next period on nothing new is commanded, so the servos hold the last goal
    written (:attr:`last_goal`). :meth:`brake` is the gentle stop for a mode change.

    :meth:`step` returns the goals to write this period, or None when there is nothing to write
    (idle, finished, stopped). The period in which a trajectory finishes returns its end
    configuration exactly; later periods return None.
    """

    __slots__ = ("_last_goal", "_plan")

    def __init__(self) -> None:
        self._plan: list[_Scheduled] = []
        self._last_goal: dict[str, float] = {}

    @property
    def active(self) -> bool:
        """Whether a motion (a trajectory or a brake) is still being streamed."""
        return bool(self._plan)

    @property
    def last_goal(self) -> dict[str, float]:
        """The last goal returned by :meth:`step`, per joint (what the servos now hold)."""
        return dict(self._last_goal)

    def start(self, trajectory: JointTrajectory, now: float) -> None:
        """Run ``trajectory`` from ``now``, from its own start (the measured configuration).

        If a motion is still running this is a :meth:`preempt`: a running executor never jumps.
        """
        if self._plan:
            self.preempt(trajectory, now)
            return
        self._plan = [_Scheduled(now, trajectory)]

    def preempt(self, trajectory: JointTrajectory, now: float) -> None:
        """Replace whatever runs with ``trajectory``, continuing from the commanded point.

        The joints of the running motion brake to rest first (within their acceleration
        limits); ``trajectory`` then starts from where they stopped. Its other joints start
        from their last commanded goal if they have one, else from ``trajectory``'s own start.
        Joints of the running motion that ``trajectory`` does not name are kept in it, held
        where they came to rest, so that their rest position is commanded too.
        """
        plan: list[_Scheduled] = []
        begin = now
        origin: dict[str, float] = {}
        limits: dict[str, JointLimits] = {}
        brake = self._brake_at(now)
        if brake is not None:
            origin = brake.sample(brake.duration)
            limits = dict(brake.limits)
            if brake.duration > 0.0:
                plan.append(_Scheduled(now, brake))
                begin = now + brake.duration
        known = {**self._last_goal, **origin}
        start = {j: known.get(j, x) for j, x in trajectory.start.items()}
        held = {j: x for j, x in origin.items() if j not in start}
        rebased = JointTrajectory(
            {**start, **held},
            [{**w, **held} for w in trajectory.waypoints],
            {**limits, **trajectory.limits},
        )
        plan.append(_Scheduled(begin, rebased))
        self._plan = plan

    def brake(self, now: float) -> None:
        """Bring the moving joints to rest within their acceleration limits, then hold."""
        brake = self._brake_at(now)
        self._plan = [_Scheduled(now, brake)] if brake is not None else []

    def stop(self, now: float) -> None:
        """E-stop: command nothing more; the last goal written stays in force."""
        del now  # the stop is immediate; the argument keeps the calls uniform
        self._plan = []

    def step(self, now: float) -> dict[str, float] | None:
        """The goals to write in the period starting at ``now``, or None for none."""
        while len(self._plan) > 1 and now >= self._plan[1].begin:
            del self._plan[0]
        if not self._plan:
            return None
        current = self._plan[0]
        t = now - current.begin
        goal = current.motion.sample(t)
        if len(self._plan) == 1 and t >= current.motion.duration:
            self._plan = []
        self._last_goal.update(goal)
        return goal

    def _current(self, now: float) -> tuple[_Motion, float] | None:
        for scheduled in reversed(self._plan):
            if now >= scheduled.begin or scheduled is self._plan[0]:
                return scheduled.motion, now - scheduled.begin
        return None

    def _brake_at(self, now: float) -> _Brake | None:
        current = self._current(now)
        if current is None:
            return None
        motion, t = current
        return _Brake(motion.sample(t), motion.velocity(t), motion.limits)


# -- the mobile base -----------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Twist:
    """A planar base velocity (REP-103): ``v`` forward along x in m/s, ``w`` about z in rad/s
    (counter-clockwise seen from above, i.e. turning left, is positive)."""

    v: float = 0.0
    w: float = 0.0


def wheel_speeds(
    v: float,
    w: float,
    wheel_radius: float,
    track: float,
    *,
    max_wheel_speed: float | None = None,
) -> tuple[float, float]:
    """The (left, right) wheel velocities in rad/s of a differential drive moving at (v, w).

    ``track`` is the distance between the wheels' contact points (m). A wheel turning forward
    moves the base forward. With ``max_wheel_speed`` (rad/s), both wheels are scaled down
    together when one would exceed it, so the base keeps the commanded curvature.
    """
    if not (wheel_radius > 0 and track > 0):
        raise ValueError(
            f"wheel radius {wheel_radius!r} m and track {track!r} m: expected both > 0"
        )
    half = 0.5 * track * w
    left = (v - half) / wheel_radius
    right = (v + half) / wheel_radius
    if max_wheel_speed is not None:
        fastest = max(abs(left), abs(right))
        if fastest > max_wheel_speed:
            scale = max_wheel_speed / fastest
            left, right = left * scale, right * scale
    return left, right


def body_twist(left: float, right: float, wheel_radius: float, track: float) -> Twist:
    """The base twist from the (left, right) wheel velocities in rad/s (inverse of
    :func:`wheel_speeds`), for odometry."""
    if not (wheel_radius > 0 and track > 0):
        raise ValueError(
            f"wheel radius {wheel_radius!r} m and track {track!r} m: expected both > 0"
        )
    return Twist(v=0.5 * wheel_radius * (left + right), w=wheel_radius * (right - left) / track)


class TwistRamp:
    """Limits how fast the commanded base twist may change (and, optionally, its size).

    Each :meth:`step` moves the current twist toward the target by at most
    ``linear_accel·dt`` in v and ``angular_accel·dt`` in w. Both components change in
    proportion and arrive together, so a ramp from rest follows the target's arc rather than
    first driving straight and then turning.
    """

    __slots__ = ("_current", "angular_accel", "linear_accel", "max_angular", "max_linear")

    def __init__(
        self,
        linear_accel: float,
        angular_accel: float,
        *,
        max_linear: float = math.inf,
        max_angular: float = math.inf,
    ) -> None:
        for name, value in (
            ("linear acceleration", linear_accel),
            ("angular acceleration", angular_accel),
        ):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"base {name} limit {value!r}: expected a finite number > 0")
        for name, value in (("linear speed", max_linear), ("angular speed", max_angular)):
            if not value > 0:
                raise ValueError(f"base {name} limit {value!r}: expected a number > 0")
        self.linear_accel = linear_accel
        self.angular_accel = angular_accel
        self.max_linear = max_linear
        self.max_angular = max_angular
        self._current = Twist()

    @property
    def current(self) -> Twist:
        return self._current

    def reset(self, twist: Twist | None = None) -> None:
        """Set the current twist without ramping (e.g. to rest after an e-stop)."""
        self._current = twist if twist is not None else Twist()

    def step(self, target: Twist, dt: float) -> Twist:
        """The twist to command ``dt`` seconds after the previous one, toward ``target``."""
        v_goal = min(max(target.v, -self.max_linear), self.max_linear)
        w_goal = min(max(target.w, -self.max_angular), self.max_angular)
        dv = v_goal - self._current.v
        dw = w_goal - self._current.w
        needed = max(abs(dv) / self.linear_accel, abs(dw) / self.angular_accel)
        if dt <= 0.0 or needed == 0.0:
            return self._current
        if needed <= dt:
            self._current = Twist(v_goal, w_goal)
        else:
            fraction = dt / needed
            self._current = Twist(self._current.v + dv * fraction, self._current.w + dw * fraction)
        return self._current
