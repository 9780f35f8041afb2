"""Hand detection (glove HSV mask + SSGA-1) and differential extraction on the twin's images.

Ground truth is the glove's centre projected with the camera's own matrices
(``camera.project(person.hand_position())``). Time is simulated (a ManualClock); every servo is
held where it is put and the wheels at zero velocity, so the camera stays where the test aims
it (with torque off the arms sink and the base turns a little, which moves the view).
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import cv2
import numpy as np
import numpy.typing as npt
import pytest

from hubotd.perception.glove import GloveParams, glove_mask
from hubotd.perception.motion import (
    MotionParams,
    differential_mask,
    extract_motion,
    moving_region,
)
from hubotd.perception.ssga1 import (
    Detection,
    HandDetector,
    SSGA1Params,
    detect_hand,
    mask_integral,
    star_mask,
    star_pixel_counts,
    star_vertices,
)
from hubotd.sim_backend.camera import HeadCamera
from hubotd.sim_backend.people import SimulatedPerson
from hubotd.sim_backend.physics import ActuatorCommand, DriveMode, ManualClock
from hubotd.sim_backend.robot import HUBOT_SERVOS, HUBOT_WHEELS
from hubotd.sim_backend.world import HubotWorld

SIZES = [(160, 120), (320, 240)]  # the paper's image size, and the twin camera's default
HEAD_POSES = [(0.0, 0.0), (0.3, 0.0), (-0.3, 0.2)]
#: Glove positions in the camera's frame (forward, left, up), m: on the axis and off it, all
#: in front of the person's torso (0.8 m away), which would hide a glove further out.
GLOVE_IN_CAMERA = [(0.5, 0.0, 0.0), (0.45, 0.12, -0.08), (0.4, -0.1, 0.05)]
TOLERANCE_PX = 3.0
FloatArray = npt.NDArray[np.float64]


@pytest.fixture
def clock() -> ManualClock:
    return ManualClock()


@pytest.fixture
def world(clock: ManualClock) -> Iterator[HubotWorld]:
    w = HubotWorld(clock)
    yield w
    w.close()


@pytest.fixture
def person(world: HubotWorld) -> SimulatedPerson:
    return SimulatedPerson(world, distance=0.8, bearing=0.0, posture="standing", seed=3)


def hold_robot(world: HubotWorld, pan: float = 0.0, tilt: float = 0.0) -> None:
    """Every servo held (the head at pan/tilt, the rest at 0), the wheels at zero velocity."""
    for name in HUBOT_SERVOS:
        position = {"head_pan": pan, "head_tilt": tilt}.get(name, 0.0)
        actuator = world.actuator(name)
        actuator.set_position(position)
        actuator.command(ActuatorCommand(enabled=True, position=position))
    for name in HUBOT_WHEELS:
        world.actuator(name).command(
            ActuatorCommand(enabled=True, mode=DriveMode.VELOCITY, velocity=0.0)
        )
    world.sync()


def advance(world: HubotWorld, clock: ManualClock, seconds: float) -> None:
    clock.advance(seconds)
    world.sync()


def in_front_of_camera(camera: HeadCamera, local: tuple[float, float, float]) -> FloatArray:
    eye, rotation = camera.pose()
    point: FloatArray = eye + rotation @ np.array(local)
    return point


def truth(camera: HeadCamera, person: SimulatedPerson) -> FloatArray:
    pixel: FloatArray = camera.project(person.hand_position()[None, :])[0]
    return pixel


def error(detection: Detection, expected: FloatArray) -> float:
    return float(np.hypot(*(np.array(detection.centre) - expected)))


def look_at(world: HubotWorld, camera: HeadCamera, point: FloatArray) -> None:
    """Hold the head so that the camera looks (about) at ``point``."""
    eye, _ = camera.pose()
    dx, dy, dz = point - eye
    hold_robot(world, pan=math.atan2(dy, dx), tilt=-math.atan2(dz, math.hypot(dx, dy)))


# (a) an offered hand, fresh detector, one image ----------------------------------------------


@pytest.mark.parametrize(("width", "height"), SIZES)
def test_detects_an_offered_hand_within_3_px(
    world: HubotWorld, person: SimulatedPerson, width: int, height: int
) -> None:
    camera = HeadCamera(world, width=width, height=height)
    errors = []
    for k, (pan, tilt) in enumerate(HEAD_POSES):
        hold_robot(world, pan, tilt)
        for j, local in enumerate(GLOVE_IN_CAMERA):
            person.offer_hand(in_front_of_camera(camera, local), duration=0.0)
            frame = camera.render()
            detector = HandDetector(SSGA1Params(), np.random.default_rng(10 * k + j))
            detection = detect_hand(frame.rgb, detector)
            assert detection.found
            assert detector.evaluations == 300  # Table 1, one image
            errors.append(error(detection, truth(camera, person)))
    assert max(errors) <= TOLERANCE_PX, np.round(errors, 2)


# (b) tracking a gesture ---------------------------------------------------------------------


@pytest.mark.parametrize(("width", "height"), SIZES)
def test_tracks_a_right_to_left_gesture(
    world: HubotWorld,
    clock: ManualClock,
    person: SimulatedPerson,
    width: int,
    height: int,
) -> None:
    camera = HeadCamera(world, width=width, height=height)
    look_at(world, camera, person.gesture_centre())
    detector = HandDetector(SSGA1Params(), np.random.default_rng(4))
    person.offer_hand(person.gesture_centre(), duration=0.0)  # raised, ready to gesture
    motion = person.gesture("right-to-left", noise=0.01)
    errors, found = [], []
    for _ in range(30):  # every 50 ms for 1.5 s: the approach, the stroke and the hold
        advance(world, clock, 0.05)
        detection = detect_hand(camera.render().rgb, detector)
        errors.append(error(detection, truth(camera, person)))
        found.append(detection.found)
    assert world.sim_time >= motion.end  # the whole stroke was seen
    assert all(found)
    within = np.mean(np.array(errors) <= TOLERANCE_PX)
    assert within >= 0.9, np.round(errors, 1)


def test_finds_the_hand_again_after_a_jump(world: HubotWorld, person: SimulatedPerson) -> None:
    # A dropped frame or a head turn: the hand is far from where the population was.
    camera = HeadCamera(world, width=160, height=120)
    hold_robot(world)
    detector = HandDetector(SSGA1Params(), np.random.default_rng(5))
    person.offer_hand(in_front_of_camera(camera, (0.45, 0.12, -0.08)), duration=0.0)
    for _ in range(3):
        assert detect_hand(camera.render().rgb, detector).found
    person.offer_hand(in_front_of_camera(camera, (0.45, -0.1, 0.08)), duration=0.0)
    assert detector.tracking  # the next image starts from the old population ...
    detection = detect_hand(camera.render().rgb, detector)
    assert error(detection, truth(camera, person)) <= TOLERANCE_PX  # ... and still finds it


def test_glove_mask_is_the_glove_and_nothing_else(
    world: HubotWorld, person: SimulatedPerson
) -> None:
    # A seated person (chair, trousers) beside the standing one, the robot's own arms and the
    # checkered floor in view: only glove pixels pass the HSV threshold.
    seated = SimulatedPerson(world, distance=1.1, bearing=0.5, posture="seated")
    camera = HeadCamera(world, width=320, height=240)
    gloves = (person.glove_body_id, seated.glove_body_id)
    for pan, tilt in [(0.0, 0.0), (0.5, 0.3), (0.2, 0.9)]:
        hold_robot(world, pan, tilt)
        frame = camera.render()
        mask = glove_mask(frame.rgb)
        glove = np.isin(frame.segmentation, gloves)
        assert not np.any(mask & ~glove)
        assert np.count_nonzero(mask & glove) == np.count_nonzero(glove)
    assert np.unique(camera.render().segmentation).size > 5  # there was plenty else to reject


# (c) the fast fitness ------------------------------------------------------------------------


def random_stars(rng: np.random.Generator, n: int, width: int, height: int) -> FloatArray:
    """Stars of every size, centres inside and beyond the image (their corners clipped)."""
    radii = rng.uniform(0.5, 0.4 * height, (n, 8))
    centres = rng.uniform((-10.0, -10.0), (width + 10.0, height + 10.0), (n, 2))
    stars: FloatArray = np.hstack([radii, centres])
    return stars


def test_fast_fitness_counts_exactly_the_pixels_inside_the_star() -> None:
    rng = np.random.default_rng(2004)
    height, width = 60, 80
    for _ in range(40):
        mask = rng.random((height, width)) < rng.uniform(0.05, 0.95)
        stars = random_stars(rng, 16, width, height)
        target, total = star_pixel_counts(stars, mask_integral(mask))
        for star, t, n in zip(stars, target, total, strict=True):
            inside = star_mask(star, (height, width))
            assert (t, n) == (np.count_nonzero(inside & mask), np.count_nonzero(inside))


def test_fast_fitness_agrees_with_fillpoly_to_the_boundary() -> None:
    rng = np.random.default_rng(7)
    height, width = 120, 160
    for _ in range(60):
        mask = rng.random((height, width)) < 0.5
        star = random_stars(rng, 1, width, height)[0]
        target, total = star_pixel_counts(star[None], mask_integral(mask))
        vertices = star_vertices(star)
        poly = np.zeros((height, width), np.uint8)
        cv2.fillPoly(poly, [np.round(vertices * 256).astype(np.int32)], 1, shift=8)
        perimeter = float(np.linalg.norm(vertices - np.roll(vertices, -1, axis=0), axis=1).sum())
        # fillPoly takes in every pixel the outline touches; the pixel-centre rule about half
        # of those: they differ by at most the pixels along the outline.
        assert abs(int(np.count_nonzero(poly)) - int(total[0])) <= perimeter
        assert abs(int(np.count_nonzero(poly.astype(bool) & mask)) - int(target[0])) <= perimeter


def test_a_star_outside_the_image_covers_nothing() -> None:
    mask = np.ones((120, 160), bool)
    star = np.array([5.0] * 8 + [-50.0, 60.0])
    target, total = star_pixel_counts(star[None], mask_integral(mask))
    assert target[0] == total[0] == 0


# (d) no hand, bad input ----------------------------------------------------------------------


def test_an_empty_mask_finds_nothing_and_starts_fresh_next_time() -> None:
    detector = HandDetector(SSGA1Params(), np.random.default_rng(0))
    for _ in range(2):
        detection = detector.detect(np.zeros((120, 160), bool))
        assert not detection.found and detection.target_pixels == 0
        assert not detector.tracking
    blob = np.zeros((120, 160), np.uint8)
    cv2.circle(blob, (100, 40), 9, 1, -1)
    detection = detector.detect(blob)  # integer masks: nonzero is glove
    assert detection.found and np.hypot(detection.centre[0] - 100, detection.centre[1] - 40) < 1


def test_bad_images_and_parameters_are_refused_with_the_reason() -> None:
    detector = HandDetector(SSGA1Params(), np.random.default_rng(0))
    with pytest.raises(ValueError, match="dtype float64"):
        detect_hand(np.zeros((120, 160, 3)), detector)
    with pytest.raises(ValueError, match=r"shape \(120, 160\)"):
        detect_hand(np.zeros((120, 160), np.uint8), detector)
    with pytest.raises(ValueError, match=r"shape \(120, 160, 4\)"):
        glove_mask(np.zeros((120, 160, 4), np.uint8))
    with pytest.raises(ValueError, match="mask has shape"):
        detector.detect(np.zeros((120, 160, 3), bool))
    with pytest.raises(ValueError, match="mask has dtype float32"):
        detector.detect(np.zeros((120, 160), np.float32))
    with pytest.raises(ValueError, match="children_per_step"):
        SSGA1Params(children_per_step=120)
    with pytest.raises(ValueError, match="crossover_rate"):
        SSGA1Params(crossover_rate=1.5)
    with pytest.raises(ValueError, match="lower"):
        GloveParams(lower=(200, 0, 0))
    with pytest.raises(ValueError, match=r"lower .* > upper"):
        GloveParams(lower=(120, 100, 50), upper=(110, 255, 255))
    with pytest.raises(ValueError, match="same shape"):
        differential_mask(
            np.zeros((4, 4), np.uint8), np.zeros((4, 5), np.uint8), np.zeros((4, 4), np.uint8)
        )
    with pytest.raises(ValueError, match="frame f1 has dtype"):
        differential_mask(np.zeros((4, 4), np.uint8), np.zeros((4, 4)), np.zeros((4, 4), np.uint8))


# (e) differential extraction -----------------------------------------------------------------


@pytest.mark.parametrize(("width", "height"), SIZES)
def test_differential_extraction_finds_the_moving_hand(
    world: HubotWorld,
    clock: ManualClock,
    person: SimulatedPerson,
    width: int,
    height: int,
) -> None:
    # The person lowers the offered hand 17 cm in 0.6 s; three frames 0.1 s apart around the
    # middle of the move. Everything else stands still, the forearm hangs below the glove and
    # slides mostly along itself, so the glove is the bulk of the moving region.
    camera = HeadCamera(world, width=width, height=height)
    hold_robot(world)
    advance(world, clock, 0.5)  # let the robot settle on its wheels
    for left in (-0.1, -0.05, 0.0):
        top = in_front_of_camera(camera, (0.45, left, 0.085))
        bottom = in_front_of_camera(camera, (0.45, left, -0.085))
        person.offer_hand(top, duration=0.0)
        advance(world, clock, 0.05)
        person.offer_hand(bottom, duration=0.6)
        advance(world, clock, 0.2)
        frames = []
        for i in range(3):
            frames.append(camera.render().rgb)
            if i == 1:
                expected = truth(camera, person)
            advance(world, clock, 0.1)
        region = extract_motion(frames[0], frames[1], frames[2])
        assert region is not None
        assert np.hypot(*(np.array(region.centroid) - expected)) <= 5.0, (region, expected)
        x, y, w, h = region.bbox
        assert x <= expected[0] <= x + w and y <= expected[1] <= y + h
        # Nothing moves in three copies of one image.
        assert extract_motion(frames[1], frames[1], frames[1]) is None
        assert not differential_mask(frames[0], frames[0], frames[0]).any()


def test_moving_region_is_the_largest_component() -> None:
    mask = np.zeros((120, 160), bool)
    mask[10:20, 10:20] = True  # 100 px
    mask[50:60, 80:95] = True  # 150 px: the largest
    mask[100, 150] = True
    region = moving_region(mask, min_pixels=20)
    assert region is not None
    assert region.pixels == 150 and region.bbox == (80, 50, 15, 10)
    assert region.centroid == pytest.approx((87.0, 54.5))
    assert moving_region(mask, min_pixels=151) is None
    assert moving_region(np.zeros((120, 160), bool)) is None
    # Grey frames work too, and the parameters scale with the image: 20 px at 160×120.
    assert MotionParams().scaled((480, 640)) == (320, 0)
    grey = [np.zeros((120, 160), np.uint8) for _ in range(3)]
    grey[1][50:60, 50:60] = 200
    moved = extract_motion(grey[0], grey[1], grey[2])
    assert moved is not None and moved.centroid == pytest.approx((54.5, 54.5))


# (f) determinism -----------------------------------------------------------------------------


def test_the_ga_is_deterministic_for_a_seed() -> None:
    masks = []
    for x in (60, 66, 72):
        mask = np.zeros((120, 160), bool)
        cv2.circle(mask.view(np.uint8), (x, 50), 10, 1, -1)
        masks.append(mask)

    def run(seed: int) -> tuple[list[tuple[float, float]], FloatArray]:
        detector = HandDetector(SSGA1Params(), np.random.default_rng(seed))
        centres = [detector.detect(m).centre for m in masks]
        return centres, detector.population.copy()

    first, again, other = run(11), run(11), run(12)
    assert first[0] == again[0]
    assert np.array_equal(first[1], again[1])
    assert not np.array_equal(first[1], other[1])
