"""Simulated people: posture heights, scripted hand (offer, gestures, seeded noise), placement.

Time is simulated: a ManualClock is advanced and the world synced, which runs the person's step
hook. Direction convention checked here: the person faces the robot, so their right-to-left is
the robot's left-to-right (world −y at bearing 0) and left-to-right in the camera image.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator

import numpy as np
import pybullet as p
import pytest

from hubotd.sim_backend.camera import HeadCamera
from hubotd.sim_backend.people import (
    GESTURE_DURATION,
    GESTURES,
    WAVE_CYCLES,
    SimulatedPerson,
    gesture_offsets,
)
from hubotd.sim_backend.physics import ManualClock
from hubotd.sim_backend.world import HubotWorld


@pytest.fixture
def clock() -> ManualClock:
    return ManualClock()


@pytest.fixture
def world(clock: ManualClock) -> Iterator[HubotWorld]:
    w = HubotWorld(clock)
    yield w
    w.close()


def run(world: HubotWorld, clock: ManualClock, seconds: float, step: float = 0.1) -> None:
    """Advance simulated time in control-period-like steps."""
    for _ in range(round(seconds / step)):
        clock.advance(step)
        world.sync()


def glove_body_position(person: SimulatedPerson) -> np.ndarray:
    pos, _ = p.getBasePositionAndOrientation(
        person.glove_body_id, physicsClientId=person.world.client
    )
    return np.array(pos)


def test_standing_and_seated_heights(world: HubotWorld) -> None:
    standing = SimulatedPerson(world, posture="standing")
    seated = SimulatedPerson(world, posture="seated", bearing=0.8, distance=1.0)
    assert standing.shoulder_position()[2] == pytest.approx(1.4, abs=0.05)
    assert seated.shoulder_position()[2] == pytest.approx(1.0, abs=0.05)
    # Hands at rest: hanging at the hip when standing, on the lap when seated; gestures happen
    # in front of the shoulder in both postures.
    assert 0.75 < standing.hand_position()[2] < 0.95
    assert 0.55 < seated.hand_position()[2] < 0.70
    assert standing.gesture_centre()[2] - seated.gesture_centre()[2] == pytest.approx(0.4, abs=0.01)
    for person in (standing, seated):
        assert np.allclose(glove_body_position(person), person.hand_position(), atol=1e-6)
    # The right shoulder (and so the glove) is on the robot's left when the person faces it.
    assert standing.shoulder_position()[1] > 0.15


def test_offer_hand_reaches_the_point_smoothly(world: HubotWorld, clock: ManualClock) -> None:
    person = SimulatedPerson(world, posture="seated")
    start = person.hand_position()
    target = np.array([0.45, 0.1, 0.9])
    motion = person.offer_hand(target, duration=1.0)
    assert motion.kind == "offer" and motion.end - motion.start == pytest.approx(1.0)
    distances = []
    for _ in range(10):
        run(world, clock, 0.1)
        distances.append(float(np.linalg.norm(person.hand_position() - target)))
        if len(distances) == 5:  # minimum jerk is symmetric: half-way in space at half time
            assert np.allclose(person.hand_position(), (start + target) / 2, atol=2e-3)
    assert all(b <= a + 1e-12 for a, b in itertools.pairwise(distances))
    assert distances[-1] <= 0.01
    assert np.allclose(glove_body_position(person), target, atol=0.01)
    run(world, clock, 0.5)  # and it stays there
    assert np.linalg.norm(person.hand_position() - target) <= 0.01


def test_a_new_movement_starts_where_the_hand_is(world: HubotWorld, clock: ManualClock) -> None:
    person = SimulatedPerson(world)
    person.offer_hand([0.5, 0.2, 1.2], duration=1.0)
    run(world, clock, 0.5)
    here = person.hand_position()
    motion = person.offer_hand([0.5, -0.1, 1.0], duration=1.0)
    assert np.allclose(motion.position(motion.start), here)


def stroke(world: HubotWorld, clock: ManualClock, person: SimulatedPerson, kind: str) -> np.ndarray:
    """Play a gesture to its end; its sampled path (n, 3) in the world."""
    motion = person.gesture(kind)  # type: ignore[arg-type]
    assert motion.kind == kind
    assert motion.end - motion.start == pytest.approx(GESTURE_DURATION[kind])
    path = motion.sample(200)
    run(world, clock, motion.end - world.sim_time + 0.1, step=0.05)
    # Played through the world's step hook, the hand ends where the script ends.
    assert np.allclose(person.hand_position(), path[-1], atol=1e-6)
    return path


def test_gesture_paths_have_their_extent_and_direction(
    world: HubotWorld, clock: ManualClock
) -> None:
    person = SimulatedPerson(world, distance=1.0, bearing=0.0)
    centre = person.gesture_centre()
    size = 0.25

    path = stroke(world, clock, person, "right-to-left")
    # The person's right-to-left is the robot's left-to-right: world y goes down, level.
    assert path[0, 1] - path[-1, 1] == pytest.approx(size, abs=1e-3)
    assert np.all(np.diff(path[:, 1]) <= 1e-9)
    assert np.ptp(path[:, 2]) < 1e-9 and np.ptp(path[:, 0]) < 1e-9
    assert np.allclose(path.mean(axis=0), centre, atol=0.01)
    camera = HeadCamera(world)
    u = camera.project(path[[0, -1]])[:, 0]
    assert u[1] > u[0]  # left to right in the robot's image

    path = stroke(world, clock, person, "top-to-bottom")
    assert path[0, 2] - path[-1, 2] == pytest.approx(size, abs=1e-3)
    assert np.all(np.diff(path[:, 2]) <= 1e-9) and np.ptp(path[:, 1]) < 1e-9

    path = stroke(world, clock, person, "circle")
    assert np.ptp(path[:, 1]) == pytest.approx(size, abs=2e-3)
    assert np.ptp(path[:, 2]) == pytest.approx(size, abs=2e-3)
    assert np.allclose(path[0], path[-1], atol=1e-6) and path[0, 2] == pytest.approx(
        np.max(path[:, 2])
    )
    radius = np.linalg.norm(path[:, 1:] - centre[1:], axis=1)
    assert np.allclose(radius, size / 2, atol=1e-6)
    quarter = path[50]  # a quarter turn from the top: toward the person's left = robot's −y
    assert quarter[1] < centre[1] - 0.1

    path = stroke(world, clock, person, "wave")
    assert np.ptp(path[:, 1]) == pytest.approx(size, abs=2e-3)
    assert 0.01 < np.ptp(path[:, 2]) < 0.2 * size  # a flat arc
    y = path[:, 1] - centre[1]
    peaks = np.sum((y[1:-1] > y[:-2]) & (y[1:-1] >= y[2:]))
    assert peaks == WAVE_CYCLES


def test_gesture_speed_and_bearing_rotate_and_scale(world: HubotWorld) -> None:
    person = SimulatedPerson(world, distance=1.2, bearing=-0.6)
    motion = person.gesture("right-to-left", speed=2.0, size=0.3)
    assert motion.end - motion.start == pytest.approx(GESTURE_DURATION["right-to-left"] / 2)
    start, end = motion.position(motion.start), motion.position(motion.end)
    # The stroke runs along the person's left axis, whatever their bearing.
    assert np.allclose((end - start) / 0.3, person.axes[:, 1], atol=1e-6)


def test_gesture_offsets_are_validated() -> None:
    assert set(GESTURES) == {"right-to-left", "top-to-bottom", "circle", "wave"}
    with pytest.raises(ValueError, match="gesture 'zigzag'"):
        gesture_offsets("zigzag", 0.5, 0.25)
    assert np.allclose(gesture_offsets("right-to-left", [0.0, 1.0], 0.2), [[-0.1, 0], [0.1, 0]])


def test_noise_is_reproducible_with_a_seed(world: HubotWorld) -> None:
    def noisy_paths(seed: int) -> list[np.ndarray]:
        person = SimulatedPerson(world, seed=seed)
        paths = [person.gesture(kind, noise=0.02).sample(100) for kind in ("circle", "wave")]
        person.remove()
        return paths

    first, again, other = noisy_paths(7), noisy_paths(7), noisy_paths(8)
    for a, b in zip(first, again, strict=True):
        assert np.array_equal(a, b)
    assert not np.allclose(first[0], other[0])
    clean = SimulatedPerson(world).gesture("circle").sample(100)
    deviation = first[0] - clean
    # About the requested standard deviation per axis (a few sinusoids: not exactly).
    assert 0.005 < float(np.std(deviation)) < 0.05
    assert float(np.max(np.abs(np.diff(deviation, axis=0)))) < 0.01  # smooth, not jitter


def test_two_people_at_different_bearings(world: HubotWorld) -> None:
    people = {
        bearing: SimulatedPerson(world, distance=1.0, bearing=bearing, seed=i)
        for i, bearing in enumerate((0.6, -0.6))
    }
    camera = HeadCamera(world, width=160, height=120)
    pan = world.actuator("head_pan")
    for bearing, person in people.items():
        assert np.linalg.norm(person.origin[:2]) == pytest.approx(1.0)
        assert math.atan2(person.origin[1], person.origin[0]) == pytest.approx(bearing)
        toward_robot = -person.origin[:2] / np.linalg.norm(person.origin[:2])
        assert np.allclose(person.axes[:2, 0], toward_robot)
        person.offer_hand(person.to_world([0.45, 0.0, 1.25]), duration=0.0)
    a, b = people[0.6], people[-0.6]
    assert np.linalg.norm(a.hand_position() - b.hand_position()) > 0.5
    for bearing, person in people.items():
        other = b if person is a else a
        pan.set_position(bearing)  # look at this person: their glove, not the other's
        seg = camera.render().segmentation
        assert np.count_nonzero(seg == person.glove_body_id) > 20
        assert np.count_nonzero(seg == other.glove_body_id) == 0
    # Removing one leaves the other animated.
    pan.set_position(0.6)
    bodies = list(a.body_ids)
    assert np.isin(bodies, camera.render().segmentation).sum() > 3
    a.remove()
    assert not np.isin(bodies, camera.render().segmentation).any()
    assert len(world.step_hooks) == 1


def test_bad_arguments_name_the_value(world: HubotWorld) -> None:
    with pytest.raises(ValueError, match="posture 'lying'"):
        SimulatedPerson(world, posture="lying")  # type: ignore[arg-type]
    person = SimulatedPerson(world)
    with pytest.raises(ValueError, match="offer_hand point"):
        person.offer_hand([1.0, 2.0])
    with pytest.raises(ValueError, match="gesture speed"):
        person.gesture("wave", speed=0.0)
    with pytest.raises(ValueError, match="gesture size"):
        person.gesture("circle", size=2.0)
