"""Trajectory timing within joint limits, executor pre-emption and stop, base twist maths."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hubotd.service.trajectory import (
    JointLimits,
    JointTrajectory,
    TrajectoryExecutor,
    Twist,
    TwistRamp,
    body_twist,
    minimum_move_time,
    wheel_speeds,
)

DT = 1e-3  # the checks sample at 1 kHz, ten times the default control rate
# Finite differences of exactly-limited motion land on the limit up to float rounding:
# positions are O(1) rad, so a second difference over dt² carries ~1e-9 of noise.
V_TOL = 1e-9
A_TOL = 1e-6

JOINTS = ("j0", "j1", "j2", "j3")

angles = st.floats(-1.5, 1.5, allow_nan=False)
limit_sets = st.tuples(st.floats(0.5, 4.0), st.floats(1.0, 20.0)).map(
    lambda va: JointLimits(velocity=va[0], acceleration=va[1])
)


@st.composite
def trajectories(draw: st.DrawFn) -> JointTrajectory:
    n = draw(st.integers(1, len(JOINTS)))
    joints = JOINTS[:n]
    limits = {j: draw(limit_sets) for j in joints}
    start = {j: draw(angles) for j in joints}
    count = draw(st.integers(1, 4))
    waypoints = [{j: draw(angles) for j in joints} for _ in range(count)]
    return JointTrajectory(start, waypoints, limits)


def sampled(trajectory: JointTrajectory, t_end: float | None = None) -> np.ndarray:
    """Goals at 1 kHz from t = 0 to past the end, one row per sample, columns = joints."""
    end = trajectory.duration if t_end is None else t_end
    steps = math.ceil(end / DT) + 3
    rows = [trajectory.sample(k * DT) for k in range(steps)]
    return np.array([[row[j] for j in trajectory.joints] for row in rows])


def limit_arrays(joints: tuple[str, ...], limits: dict[str, JointLimits]) -> tuple[np.ndarray, ...]:
    vmax = np.array([limits[j].velocity for j in joints])
    amax = np.array([limits[j].acceleration for j in joints])
    return vmax, amax


def assert_within_limits(q: np.ndarray, vmax: np.ndarray, amax: np.ndarray) -> None:
    velocity = np.diff(q, axis=0) / DT
    acceleration = np.diff(q, n=2, axis=0) / DT**2
    assert (np.abs(velocity) <= vmax * (1 + V_TOL) + V_TOL).all(), np.abs(velocity).max(axis=0)
    assert (np.abs(acceleration) <= amax * (1 + A_TOL) + A_TOL).all(), np.abs(acceleration).max(
        axis=0
    )


# -- timing ----------------------------------------------------------------------------------


def test_a_long_move_is_a_trapezoid_and_a_short_one_a_triangle() -> None:
    limits = JointLimits(velocity=1.0, acceleration=2.0)
    assert minimum_move_time(1.0, limits) == pytest.approx(1.0 / 1.0 + 1.0 / 2.0)
    assert minimum_move_time(-0.2, limits) == pytest.approx(2 * math.sqrt(0.2 / 2.0))
    assert minimum_move_time(0.0, limits) == 0.0

    trajectory = JointTrajectory({"a": 0.0}, [{"a": 1.0}], {"a": limits})
    assert trajectory.duration == pytest.approx(1.5)
    assert trajectory.velocity(0.75)["a"] == pytest.approx(1.0)  # cruising at the limit
    assert trajectory.velocity(0.25)["a"] == pytest.approx(0.5)  # accelerating at 2 rad/s²
    assert trajectory.sample(0.75)["a"] == pytest.approx(0.5)  # symmetric: halfway at T/2


@settings(max_examples=40, deadline=None)
@given(trajectories())
def test_sampled_goals_never_exceed_the_velocity_and_acceleration_limits(
    trajectory: JointTrajectory,
) -> None:
    vmax, amax = limit_arrays(trajectory.joints, dict(trajectory.limits))
    assert_within_limits(sampled(trajectory), vmax, amax)
    for k in range(0, math.ceil(trajectory.duration / DT), 7):
        velocity = trajectory.velocity(k * DT)
        for j, v in velocity.items():
            assert abs(v) <= trajectory.limits[j].velocity * (1 + V_TOL)


@settings(max_examples=60, deadline=None)
@given(trajectories())
def test_the_start_every_waypoint_and_the_end_are_reached_exactly(
    trajectory: JointTrajectory,
) -> None:
    if trajectory.duration > 0:
        assert trajectory.sample(0.0) == trajectory.start
        assert trajectory.sample(-1.0) == trajectory.start
    # Where moves too small to advance the clock share a knot time, the last one is reached.
    reached = dict(zip(trajectory.knot_times[1:], trajectory.waypoints, strict=True))
    for t, waypoint in reached.items():
        assert trajectory.sample(t) == waypoint
    assert trajectory.sample(trajectory.duration) == trajectory.end == trajectory.waypoints[-1]
    assert trajectory.sample(trajectory.duration + 5.0) == trajectory.end
    assert trajectory.done(trajectory.duration) and trajectory.done(trajectory.duration + 1)
    assert trajectory.duration == 0.0 or not trajectory.done(trajectory.duration / 2)
    assert trajectory.velocity(trajectory.duration) == dict.fromkeys(trajectory.joints, 0.0)


@settings(max_examples=60, deadline=None)
@given(trajectories())
def test_segments_are_synchronised_and_as_short_as_the_slowest_joint_allows(
    trajectory: JointTrajectory,
) -> None:
    configurations = [trajectory.start, *trajectory.waypoints]
    knots = trajectory.knot_times
    for i in range(len(configurations) - 1):
        a, b = configurations[i], configurations[i + 1]
        t0, t1 = knots[i], knots[i + 1]
        slowest = max(minimum_move_time(b[j] - a[j], trajectory.limits[j]) for j in a)
        assert t1 - t0 == pytest.approx(slowest, rel=1e-12, abs=1e-12)
        if t1 - t0 < 4 * DT:
            continue
        # Every joint that moves is under way strictly inside the segment, at rest at its ends:
        # they all start together and arrive together.
        inside = [t0 + DT, 0.5 * (t0 + t1), t1 - DT]
        for j in a:
            if a[j] == b[j]:
                assert all(trajectory.sample(t)[j] == a[j] for t in inside)
                continue
            if abs(a[j] - b[j]) < 1e-9:
                continue  # a sub-nanoradian move may underflow to no visible velocity
            assert trajectory.velocity(t0)[j] == 0.0
            for t in inside:
                assert trajectory.velocity(t)[j] != 0.0
                q = trajectory.sample(t)[j]
                assert min(a[j], b[j]) < q < max(a[j], b[j])


def test_no_waypoints_or_repeated_waypoints_take_no_time() -> None:
    limits = {"a": JointLimits(1.0, 1.0)}
    assert JointTrajectory({"a": 0.3}, [], limits).duration == 0.0
    assert JointTrajectory({"a": 0.3}, [], limits).sample(1.0) == {"a": 0.3}
    repeated = JointTrajectory({"a": 0.0}, [{"a": 0.0}, {"a": 1.0}, {"a": 1.0}], limits)
    assert repeated.knot_times == (0.0, 0.0, 2.0, 2.0)
    assert repeated.sample(2.0) == {"a": 1.0}


@pytest.mark.parametrize(
    ("start", "waypoints", "limits", "message"),
    [
        ({"a": 0.0}, [{"a": 1.0}], {}, "no velocity/acceleration limits for joint a"),
        ({"a": 0.0}, [{"a": 1.0, "b": 0.0}], None, "waypoint 0: unknown b"),
        ({"a": 0.0, "b": 0.0}, [{"a": 1.0}], None, "waypoint 0: missing b"),
        ({"a": math.nan}, [], None, "trajectory start: joint a is not a finite"),
        ({"a": 0.0}, [{"a": 0.0}, {"a": math.inf}], None, "waypoint 1: joint a"),
        ({}, [], None, "at least one joint"),
    ],
)
def test_bad_trajectories_are_refused_with_the_reason(
    start: dict[str, float],
    waypoints: list[dict[str, float]],
    limits: dict[str, JointLimits] | None,
    message: str,
) -> None:
    if limits is None:
        limits = dict.fromkeys(("a", "b"), JointLimits(1.0, 1.0))
    with pytest.raises(ValueError, match=message):
        JointTrajectory(start, waypoints, limits)


@pytest.mark.parametrize(("velocity", "acceleration"), [(0.0, 1.0), (1.0, -1.0), (math.nan, 1)])
def test_limits_must_be_positive(velocity: float, acceleration: float) -> None:
    with pytest.raises(ValueError, match="expected a finite number > 0"):
        JointLimits(velocity, acceleration)


# -- the executor ----------------------------------------------------------------------------


def run(executor: TrajectoryExecutor, t0: float, t1: float) -> list[dict[str, float] | None]:
    return [executor.step(t0 + k * DT) for k in range(round((t1 - t0) / DT))]


def test_the_executor_streams_the_trajectory_and_ends_exactly_on_its_end() -> None:
    limits = {"a": JointLimits(1.0, 2.0), "b": JointLimits(0.5, 1.0)}
    trajectory = JointTrajectory({"a": 0.0, "b": 0.0}, [{"a": 1.0, "b": -0.3}], limits)
    executor = TrajectoryExecutor()
    assert not executor.active and executor.step(10.0) is None
    executor.start(trajectory, now=10.0)
    assert executor.active
    goals = run(executor, 10.0, 10.0 + trajectory.duration + 0.1)
    streamed = [g for g in goals if g is not None]
    assert streamed[0] == trajectory.start
    assert streamed[-1] == trajectory.end  # the final period writes the end exactly
    assert goals[-1] is None and not executor.active  # then nothing more
    assert executor.last_goal == trajectory.end
    assert len(streamed) in (
        round(trajectory.duration / DT) + 1,
        round(trajectory.duration / DT) + 2,
    )


def test_stop_holds_the_last_commanded_goal() -> None:
    limits = {"a": JointLimits(1.0, 2.0)}
    executor = TrajectoryExecutor()
    executor.start(JointTrajectory({"a": 0.0}, [{"a": 1.0}], limits), now=0.0)
    goals = run(executor, 0.0, 0.7)
    held = goals[-1]
    assert held is not None and 0.0 < held["a"] < 1.0
    executor.stop(now=0.7)
    assert not executor.active
    assert all(g is None for g in run(executor, 0.7, 2.0))  # nothing new is written...
    assert executor.last_goal == held  # ...so the servos hold what they last received


def test_brake_comes_to_rest_within_the_acceleration_limit_and_holds() -> None:
    limits = {"a": JointLimits(1.0, 2.0), "b": JointLimits(2.0, 0.5)}
    trajectory = JointTrajectory({"a": 0.0, "b": 0.0}, [{"a": 2.0, "b": -3.0}], limits)
    executor = TrajectoryExecutor()
    executor.start(trajectory, now=0.0)
    before = run(executor, 0.0, 1.5)
    executor.brake(now=1.5)
    after = run(executor, 1.5, 6.0)
    goals = [g for g in before + after if g is not None]
    assert after[-1] is None and not executor.active
    q = np.array([[g["a"], g["b"]] for g in goals])
    vmax, amax = limit_arrays(("a", "b"), limits)
    assert_within_limits(q, vmax, amax)
    assert np.allclose(q[-1], q[-2], atol=1e-12)  # at rest where it stopped
    assert abs(q[-1, 0]) < 2.0 and abs(q[-1, 1]) < 3.0  # short of the original end


@settings(max_examples=40, deadline=None)
@given(
    first=trajectories(),
    second=trajectories(),
    fraction=st.floats(0.0, 1.2),
)
def test_preemption_is_continuous_and_within_limits(
    first: JointTrajectory, second: JointTrajectory, fraction: float
) -> None:
    executor = TrajectoryExecutor()
    executor.start(first, now=100.0)
    switch = 100.0 + round(fraction * first.duration / DT) * DT
    goals = run(executor, 100.0, switch)
    executor.preempt(second, now=switch)
    braking = 4.0  # at most vmax/amax = 4 s of braking before the second trajectory starts
    goals += run(executor, switch, switch + braking + second.duration + 0.01)
    assert not executor.active
    streamed = [g for g in goals if g is not None]
    joints = tuple(sorted({*first.joints, *second.joints}))
    # Each joint moves under the limits of the motions it belongs to.
    vmax = np.array(
        [max(t.limits[j].velocity for t in (first, second) if j in t.joints) for j in joints]
    )
    amax = np.array(
        [max(t.limits[j].acceleration for t in (first, second) if j in t.joints) for j in joints]
    )
    # A period that does not name a joint leaves its last goal in force: carry it.
    last: dict[str, float] = {**second.start, **first.start}
    rows = []
    for g in streamed:
        last.update(g)
        rows.append([last[j] for j in joints])
    q = np.array(rows)
    assert_within_limits(q, vmax, amax)  # in particular no jump bigger than vmax·dt
    assert {j: executor.last_goal[j] for j in second.joints} == second.end


def test_preempting_an_idle_executor_starts_from_the_last_goal_not_the_stale_start() -> None:
    limits = {"a": JointLimits(1.0, 1.0)}
    executor = TrajectoryExecutor()
    executor.start(JointTrajectory({"a": 0.0}, [{"a": 0.5}], limits), now=0.0)
    run(executor, 0.0, 3.0)
    assert executor.last_goal == {"a": 0.5}
    stale = JointTrajectory({"a": 0.0}, [{"a": 1.0}], limits)  # planned from an old reading
    executor.preempt(stale, now=3.0)
    first = executor.step(3.0)
    assert first == {"a": 0.5}


# -- the base --------------------------------------------------------------------------------


def test_pure_translation_turns_both_wheels_alike() -> None:
    left, right = wheel_speeds(0.5, 0.0, wheel_radius=0.1, track=0.4)
    assert left == right == pytest.approx(5.0)


def test_pure_rotation_turns_the_wheels_opposite_and_left_turns_speed_up_the_right() -> None:
    left, right = wheel_speeds(0.0, 1.0, wheel_radius=0.1, track=0.4)
    assert right == pytest.approx(2.0)  # 1 rad/s · 0.2 m / 0.1 m
    assert left == pytest.approx(-2.0)


def test_saturated_wheels_scale_together_and_keep_the_curvature() -> None:
    free = wheel_speeds(1.0, 2.0, wheel_radius=0.1, track=0.4)
    left, right = wheel_speeds(1.0, 2.0, wheel_radius=0.1, track=0.4, max_wheel_speed=7.0)
    assert max(abs(left), abs(right)) == pytest.approx(7.0)
    assert left / right == pytest.approx(free[0] / free[1])
    with pytest.raises(ValueError, match="expected both > 0"):
        wheel_speeds(1.0, 0.0, wheel_radius=0.0, track=0.4)


@given(st.floats(-2, 2), st.floats(-5, 5))
def test_odometry_inverts_the_wheel_speeds(v: float, w: float) -> None:
    twist = body_twist(*wheel_speeds(v, w, 0.08, 0.35), wheel_radius=0.08, track=0.35)
    assert twist.v == pytest.approx(v, abs=1e-12)
    assert twist.w == pytest.approx(w, abs=1e-12)


def test_the_twist_ramp_limits_acceleration_and_keeps_the_arc() -> None:
    ramp = TwistRamp(linear_accel=0.5, angular_accel=1.0, max_linear=0.8, max_angular=2.0)
    target = Twist(v=0.4, w=0.2)
    previous = ramp.current
    history = []
    for _ in range(200):
        now = ramp.step(target, 0.01)
        assert abs(now.v - previous.v) <= 0.5 * 0.01 + 1e-12
        assert abs(now.w - previous.w) <= 1.0 * 0.01 + 1e-12
        if now.v:
            history.append(now.w / now.v)
        previous = now
    assert ramp.current == target
    assert history and all(r == pytest.approx(0.5) for r in history)  # constant curvature
    assert ramp.step(Twist(5.0, -9.0), 100.0) == Twist(0.8, -2.0)  # clamped to the maxima
    assert ramp.step(Twist(0.0, 0.0), 0.0) == Twist(0.8, -2.0)  # no time, no change
    ramp.reset()
    assert ramp.current == Twist()
    with pytest.raises(ValueError, match="linear acceleration"):
        TwistRamp(0.0, 1.0)


@settings(max_examples=40, deadline=None)
@given(trajectories())
def test_the_per_period_sample_is_the_segment_formula_to_the_bit(
    trajectory: JointTrajectory,
) -> None:
    # sample() evaluates _Segment.travelled's terms on plain floats (it runs once per control
    # period); it must give the very floats of the array form, or runs would drift apart.
    for segment in trajectory.segments:
        for tau in np.linspace(0.0, segment.duration, 9)[:-1]:
            t = segment.begin + float(tau)
            if t <= 0.0 or t >= trajectory.duration:
                continue
            if trajectory.segment_at(t) is not segment:
                continue  # a zero-length neighbour shares this time
            expected = segment.q0 + segment.sign * segment.travelled(t - segment.begin)
            got = trajectory.sample(t)
            assert [got[j] for j in trajectory.joints] == expected.tolist()
