"""The twin's head camera and the camera sources perception reads frames through.

The glove is seen where the ground truth says, for several head poses. Rendered with PyBullet's
TinyRenderer (no GPU); the world runs on a ManualClock, so the head stays exactly where it is
teleported.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt
import pytest

from hubotd.perception.sources import (
    CameraSource,
    CameraUnavailableError,
    EncodedFrameSource,
    Frame,
    OpenCVCameraSource,
    TwinCameraSource,
    decode_frame,
    encode_frame,
)
from hubotd.sim_backend.camera import CameraFrame, HeadCamera
from hubotd.sim_backend.people import GLOVE_RADIUS, SimulatedPerson
from hubotd.sim_backend.physics import ManualClock
from hubotd.sim_backend.world import HubotWorld

HEAD_POSES = [(0.0, 0.0), (0.3, 0.0), (-0.3, 0.0), (0.0, 0.3), (0.3, 0.3), (-0.3, -0.2)]
#: Glove positions in the camera's frame (forward, left, up), m: on the axis and off it.
GLOVE_IN_CAMERA = [(0.5, 0.0, 0.0), (0.45, 0.12, -0.08), (0.6, -0.15, 0.1)]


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
    return SimulatedPerson(world, distance=0.8, bearing=0.0, posture="standing")


def set_head(world: HubotWorld, pan: float, tilt: float) -> None:
    world.actuator("head_pan").set_position(pan)
    world.actuator("head_tilt").set_position(tilt)
    world.sync()


def in_front_of_camera(
    camera: HeadCamera, local: tuple[float, float, float]
) -> npt.NDArray[np.float64]:
    eye, rotation = camera.pose()
    point: npt.NDArray[np.float64] = eye + rotation @ np.array(local)
    return point


def glove_centroid(frame: CameraFrame, glove: int) -> npt.NDArray[np.float64]:
    vs, us = np.nonzero(frame.segmentation == glove)
    assert len(us) > 20, f"glove hardly visible ({len(us)} px)"
    return np.array([us.mean(), vs.mean()])


@pytest.mark.parametrize(("pan", "tilt"), HEAD_POSES)
def test_glove_is_seen_at_its_ground_truth_pixel(
    world: HubotWorld, person: SimulatedPerson, pan: float, tilt: float
) -> None:
    camera = HeadCamera(world)
    set_head(world, pan, tilt)
    for local in GLOVE_IN_CAMERA:
        person.offer_hand(in_front_of_camera(camera, local), duration=0.0)
        frame = camera.render()
        truth = camera.project(person.hand_position()[None, :])[0]
        seen = glove_centroid(frame, person.glove_body_id)
        assert np.all(np.abs(seen - truth) <= 2.0), (pan, tilt, local, seen, truth)
        # The frame's own matrices give the same ground truth.
        assert np.allclose(frame.project(person.hand_position()[None, :])[0], truth)


def test_head_pan_and_tilt_move_the_view(world: HubotWorld, person: SimulatedPerson) -> None:
    camera = HeadCamera(world)
    set_head(world, 0.0, 0.0)
    person.offer_hand(in_front_of_camera(camera, (0.5, 0.0, 0.0)), duration=0.0)
    glove = person.glove_body_id
    straight = glove_centroid(camera.render(), glove)
    # On the optical axis: the principal point, to a fraction of a pixel (a sphere is symmetric).
    assert np.all(np.abs(straight - camera.principal_point) <= 0.3)
    assert camera.principal_point == (160.0, 119.0)  # TinyRenderer's half-pixel shift

    set_head(world, 0.3, 0.0)  # pan left (+z): a fixed object slides to the right of the image
    left = glove_centroid(camera.render(), glove)
    assert left[0] - straight[0] > 40 and abs(left[1] - straight[1]) < 5

    set_head(world, -0.3, 0.0)
    right = glove_centroid(camera.render(), glove)
    assert straight[0] - right[0] > 40

    set_head(world, 0.0, 0.3)  # tilt down: the object rises in the image
    down = glove_centroid(camera.render(), glove)
    assert straight[1] - down[1] > 40 and abs(down[0] - straight[0]) < 5


@pytest.mark.parametrize("local", GLOVE_IN_CAMERA)
def test_depth_at_the_glove_is_the_distance_to_its_near_surface(
    world: HubotWorld, person: SimulatedPerson, local: tuple[float, float, float]
) -> None:
    camera = HeadCamera(world)
    set_head(world, 0.2, 0.1)
    person.offer_hand(in_front_of_camera(camera, local), duration=0.0)
    frame = camera.render()
    centre = person.hand_position()
    u, v = np.rint(camera.project(centre[None, :])[0]).astype(int)
    assert frame.segmentation[v, u] == person.glove_body_id
    # Depth is along the optical axis: the near surface on the ray through the centre, projected.
    eye, rotation = camera.pose()
    ray = centre - eye
    distance = float(np.linalg.norm(ray))
    cos_off_axis = float(rotation[:, 0] @ ray) / distance
    expected = (distance - GLOVE_RADIUS) * cos_off_axis
    assert abs(float(frame.depth[v, u]) - expected) <= 0.03


@pytest.mark.parametrize(("width", "height"), [(160, 120), (320, 240)])
def test_image_sizes(
    world: HubotWorld, clock: ManualClock, person: SimulatedPerson, width: int, height: int
) -> None:
    camera = HeadCamera(world, width=width, height=height)
    clock.advance(0.05)
    person.offer_hand(in_front_of_camera(camera, (0.5, 0.05, -0.03)), duration=0.0)
    frame = camera.render()
    assert frame.rgb.shape == (height, width, 3) and frame.rgb.dtype == np.uint8
    assert frame.depth.shape == (height, width) and frame.depth.dtype == np.float32
    assert frame.segmentation.shape == (height, width) and frame.segmentation.dtype == np.int32
    assert frame.timestamp == pytest.approx(world.sim_time) and frame.timestamp > 0
    truth = camera.project(person.hand_position()[None, :])[0]
    assert np.all(np.abs(glove_centroid(frame, person.glove_body_id) - truth) <= 2.0)
    # The glove is blue where it is seen.
    r, g, b = frame.rgb[frame.segmentation == person.glove_body_id].mean(axis=0)
    assert b > 1.5 * r and b > 1.5 * g
    # Sky is empty: no body, depth at the far plane.
    empty = frame.segmentation == -1
    assert empty.any() and np.allclose(frame.depth[empty], camera.far, rtol=1e-3)


def test_project_behind_the_camera_is_nan(world: HubotWorld) -> None:
    camera = HeadCamera(world)
    behind = in_front_of_camera(camera, (-0.5, 0.0, 0.0))
    ahead = in_front_of_camera(camera, (1.0, 0.0, 0.0))
    uv = camera.project(np.stack([behind, ahead]))
    assert np.all(np.isnan(uv[0])) and np.allclose(uv[1], camera.principal_point)


def test_camera_matrix_agrees_with_project(world: HubotWorld) -> None:
    camera = HeadCamera(world, width=160, height=120, fov_deg=50.0)
    set_head(world, 0.4, -0.2)
    rng = np.random.default_rng(1)
    local = np.column_stack(
        [rng.uniform(0.3, 3.0, 20), rng.uniform(-0.3, 0.3, 20), rng.uniform(-0.3, 0.3, 20)]
    )
    eye, rotation = camera.pose()
    points = eye + local @ rotation.T
    optical = np.column_stack([-local[:, 1], -local[:, 2], local[:, 0]])  # x right, y down, z fwd
    homogeneous = optical @ camera.camera_matrix.T
    expected = homogeneous[:, :2] / homogeneous[:, 2:]
    assert np.allclose(camera.project(points), expected, atol=1e-6)


def test_bad_camera_parameters_are_refused(world: HubotWorld) -> None:
    with pytest.raises(ValueError, match="near"):
        HeadCamera(world, near=1.0, far=0.5)
    with pytest.raises(ValueError, match="fov"):
        HeadCamera(world, fov_deg=0.0)
    with pytest.raises(KeyError, match="no_such_link"):
        HeadCamera(world, link="no_such_link")


# Camera sources: the interface perception reads frames through -------------------------------


def test_twin_camera_source_renders_the_head_camera(
    world: HubotWorld, clock: ManualClock, person: SimulatedPerson
) -> None:
    camera = HeadCamera(world, width=160, height=120)
    person.offer_hand(in_front_of_camera(camera, (0.5, 0.0, 0.0)), duration=0.0)
    with TwinCameraSource(camera) as source:
        assert isinstance(source, CameraSource)
        clock.advance(0.1)
        frame = source.read(timeout=1.0)
        assert frame is not None and frame.source == "twin"
        assert frame.rgb.shape == (120, 160, 3) and frame.rgb.dtype == np.uint8
        assert frame.timestamp == pytest.approx(0.1, abs=world.time_step)
        # RGB order: the blue glove is blue in channel 2.
        u, v = np.rint(camera.principal_point).astype(int)
        r, g, b = frame.rgb[v, u].astype(int)
        assert b > 2 * r and b > 2 * g
    assert source.read() is None  # closed


def gradient_image(height: int = 48, width: int = 64) -> npt.NDArray[np.uint8]:
    """Smooth colours (JPEG-friendly) with distinct channels, to catch a BGR/RGB swap."""
    v, u = np.mgrid[0:height, 0:width]
    rgb = np.stack([200 * u / width, 100 + 0 * u, 200 * v / height], axis=-1)
    return rgb.astype(np.uint8)


def test_encode_decode_round_trip() -> None:
    rgb = gradient_image()
    png = encode_frame(rgb, "png")
    assert png.startswith(b"\x89PNG")
    assert np.array_equal(decode_frame(png), rgb)
    jpeg = encode_frame(rgb, "jpeg", quality=90)
    assert jpeg.startswith(b"\xff\xd8")
    back = decode_frame(jpeg)
    assert back.shape == rgb.shape and back.dtype == np.uint8
    assert float(np.mean(np.abs(back.astype(int) - rgb.astype(int)))) < 3.0
    assert len(encode_frame(rgb, "jpeg", quality=20)) < len(jpeg)
    with pytest.raises(ValueError, match="expected a JPEG or PNG"):
        decode_frame(b"not an image")
    with pytest.raises(ValueError, match=r"expected \(H, W, 3\) uint8"):
        encode_frame(np.zeros((4, 4), np.uint8))
    with pytest.raises(ValueError, match="format 'gif'"):
        encode_frame(rgb, "gif")  # type: ignore[arg-type]


def test_encoded_frame_source_keeps_only_the_newest() -> None:
    source = EncodedFrameSource(name="remote")
    assert source.read(timeout=0.01) is None  # nothing yet
    images = [np.full((8, 8, 3), (10 * i, 50, 200 - 10 * i), np.uint8) for i in range(3)]
    for i, image in enumerate(images):
        source.push(encode_frame(image, "png"), timestamp=float(i))
    frame = source.read(timeout=0.0)
    assert frame is not None and frame.source == "remote" and frame.timestamp == 2.0
    assert np.array_equal(frame.rgb, images[2])
    assert source.dropped == 2 and source.received == 3
    assert source.read(timeout=0.01) is None  # the newest was already read

    source.push(b"garbage", 3.0)  # a corrupt frame is skipped, not fatal
    source.push(encode_frame(images[0], "jpeg"), 4.0)
    frame = source.read(timeout=0.1)
    assert frame is not None and frame.timestamp == 4.0
    assert source.dropped == 3  # the garbage was replaced before the read


def test_encoded_frame_source_wakes_a_waiting_reader() -> None:
    source = EncodedFrameSource()
    frames: list[Frame | None] = []
    reader = threading.Thread(target=lambda: frames.append(source.read(timeout=5.0)))
    reader.start()
    time.sleep(0.05)
    source.push(encode_frame(gradient_image(), "png"), 1.5)
    reader.join(timeout=5.0)
    assert frames and frames[0] is not None and frames[0].timestamp == 1.5

    source.push(b"bad", 2.0)
    skipped: list[Frame | None] = []
    reader = threading.Thread(target=lambda: skipped.append(source.read(timeout=0.05)))
    reader.start()
    reader.join(timeout=5.0)
    assert skipped == [None] and source.decode_errors == 1

    waiting = threading.Thread(target=lambda: frames.append(source.read()))  # no timeout
    waiting.start()
    time.sleep(0.05)
    source.close()  # a blocked reader is released by close
    waiting.join(timeout=5.0)
    assert not waiting.is_alive() and frames[-1] is None
    source.close()  # twice is fine
    source.push(b"late", 3.0)  # after close: ignored
    assert source.read(timeout=0.0) is None


def test_opencv_camera_source_reads_a_video_file(tmp_path: Path) -> None:
    path = tmp_path / "glove.avi"
    fps, count = 10.0, 5
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), fps, (64, 48))
    assert writer.isOpened()
    images = []
    for i in range(count):
        rgb = gradient_image()
        rgb[:, : 10 * i + 5] = (20, 40, 220)  # a blue band that grows
        images.append(rgb)
        writer.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    writer.release()

    with OpenCVCameraSource(str(path)) as source:
        assert isinstance(source, CameraSource)
        frames = []
        while (frame := source.read(timeout=1.0)) is not None:
            frames.append(frame)
    assert len(frames) == count
    for i, (frame, rgb) in enumerate(zip(frames, images, strict=True)):
        assert frame.rgb.shape == (48, 64, 3) and frame.rgb.dtype == np.uint8
        assert frame.timestamp == pytest.approx(i / fps)
        assert frame.source == f"opencv:{path}"
        # BGR was turned back into RGB: same colours as written (MJPG is lossy).
        assert float(np.mean(np.abs(frame.rgb.astype(int) - rgb.astype(int)))) < 8.0
    assert source.read() is None  # closed


def test_opencv_camera_source_names_a_device_it_cannot_open(tmp_path: Path) -> None:
    missing = tmp_path / "no-such-camera.avi"
    with pytest.raises(CameraUnavailableError, match=r"cannot open camera .*no-such-camera\.avi"):
        OpenCVCameraSource(str(missing))
    not_video = tmp_path / "notes.txt"
    not_video.write_text("not a video")
    with pytest.raises(CameraUnavailableError, match=r"notes\.txt.*OpenCV cannot read it"):
        OpenCVCameraSource(str(not_video))
    with pytest.raises(CameraUnavailableError, match=r"cannot open camera 97: .*/dev/video97"):
        OpenCVCameraSource("97")  # a numeric string is a device index
