"""The twin's head camera: what Hubot sees, rendered from the camera link of the PyBullet world.

:class:`HeadCamera` renders RGB, depth (metres) and segmentation (body unique ids) with PyBullet's
software TinyRenderer (no GPU, no display), from the current pose of ``camera_link``: the eye at
the link origin, looking along the link's +x axis with its +z up (the URDF mounts the link on
the head), so moving ``head_pan`` / ``head_tilt`` changes the view exactly as it would on the
robot. :meth:`HeadCamera.project` maps world points to pixels with the very matrices of the
last render: the ground truth that tests and experiments compare perception against. The daemon
never sees any of this except the RGB image, through a camera source
(``hubotd.perception.sources``).

Pixel convention (OpenCV's): ``u`` to the right, ``v`` down, integer coordinates at pixel
centres, so pixel ``(u, v)`` is ``image[v, u]``. Depth is the distance along the optical axis
(the z of a depth camera), not the range along the pixel's ray.

The projection reproduces where TinyRenderer actually draws, which is half a pixel off the
textbook pinhole: it samples each pixel at a corner of the ideal pixel grid, so the optical axis
lands on pixel ``(W/2, H/2 - 1)`` (e.g. (160, 119) at 320×240), not on the image centre
``((W-1)/2, (H-1)/2)``. A sphere on the axis shows this exactly; see ``tests/test_camera.py``.
"""

from __future__ import annotations

import math
import random
from collections import deque
from dataclasses import dataclass, field, replace

import cv2
import numpy as np
import numpy.typing as npt
import pybullet as p

from hubotd.sim_backend.realism import CameraRealism
from hubotd.sim_backend.world import HubotWorld

#: Where TinyRenderer puts the image of NDC (x, y), in pixels, relative to the ideal pixel-centre
#: convention ((ndc_x + 1) W/2 - 1/2, (1 - ndc_y) H/2 - 1/2): measured, half a pixel each way.
_RENDERER_OFFSET_U = 0.5
_RENDERER_OFFSET_V = -0.5

#: Bits of a PyBullet segmentation value that hold the body unique id (the rest, when
#: ``ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX`` is asked for, holds the link index + 1).
_OBJECT_ID_MASK = (1 << 24) - 1


@dataclass(frozen=True, slots=True, eq=False)
class CameraFrame:
    """One rendered image with everything needed to interpret it.

    ``view`` and ``projection`` are 4×4 matrices in the usual (row-major, column-vector)
    convention: ``clip = projection @ view @ [x, y, z, 1]``.
    """

    rgb: npt.NDArray[np.uint8]  # (H, W, 3), RGB order
    depth: npt.NDArray[np.float32]  # (H, W), metres along the optical axis; ``far`` where empty
    segmentation: npt.NDArray[np.int32]  # (H, W), body unique id, -1 where empty
    timestamp: float  # simulated seconds (HubotWorld.sim_time) when it was rendered
    view: npt.NDArray[np.float64] = field(repr=False)
    projection: npt.NDArray[np.float64] = field(repr=False)

    @property
    def width(self) -> int:
        return int(self.rgb.shape[1])

    @property
    def height(self) -> int:
        return int(self.rgb.shape[0])

    def project(self, points_world: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Pixel coordinates ``(N, 2)`` of world points ``(N, 3)`` in this very image."""
        return project_points(points_world, self.view, self.projection, self.width, self.height)


def project_points(
    points_world: npt.ArrayLike,
    view: npt.NDArray[np.float64],
    projection: npt.NDArray[np.float64],
    width: int,
    height: int,
) -> npt.NDArray[np.float64]:
    """Pixel coordinates ``(N, 2)`` of world points ``(N, 3)`` through the given matrices.

    Points behind the camera come out as NaN (they have no image).
    """
    pts = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
    homogeneous = np.hstack([pts, np.ones((len(pts), 1))])
    clip = homogeneous @ (projection @ view).T
    w = clip[:, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        ndc_x = clip[:, 0] / w
        ndc_y = clip[:, 1] / w
    # NDC -1..1 spans the outer edges of the image; pixel centres sit half a pixel inside; then
    # the renderer's own half-pixel shift (module docstring).
    u = (ndc_x + 1.0) * 0.5 * width - 0.5 + _RENDERER_OFFSET_U
    v = (1.0 - ndc_y) * 0.5 * height - 0.5 + _RENDERER_OFFSET_V
    uv = np.column_stack([u, v])
    uv[w <= 0] = np.nan
    return uv


class HeadCamera:
    """RGB / depth / segmentation camera on Hubot's ``camera_link``.

    ``fov_deg`` is the vertical field of view (PyBullet's convention); the horizontal one follows
    from the aspect ratio. Each :meth:`render` first brings the world up to its clock (like every
    other sensor of the twin), so the image shows the world at :attr:`HubotWorld.sim_time`.
    """

    def __init__(
        self,
        world: HubotWorld,
        width: int = 320,
        height: int = 240,
        fov_deg: float = 60.0,
        near: float = 0.05,
        far: float = 8.0,
        *,
        link: str = "camera_link",
        realism: CameraRealism | None = None,
        seed: int = 0,
    ) -> None:
        if width <= 0 or height <= 0:
            raise ValueError(f"camera size {width}x{height}: expected positive integers")
        if not 0.0 < fov_deg < 180.0:
            raise ValueError(f"camera fov_deg={fov_deg}: expected 0 < fov < 180 degrees")
        if not 0.0 < near < far:
            raise ValueError(f"camera near={near}, far={far}: expected 0 < near < far")
        if link not in world.link_index:
            raise KeyError(f"Hubot's URDF has no link {link!r}")
        self.world = world
        self.width = int(width)
        self.height = int(height)
        self.fov_deg = float(fov_deg)
        self.near = float(near)
        self.far = float(far)
        self.link = link
        # The projection depends only on the intrinsics: computed once, reused by every render.
        with world.lock:  # pure math, but the rule is simple: no pybullet call outside the lock
            self._projection_list = p.computeProjectionMatrixFOV(
                self.fov_deg, self.width / self.height, self.near, self.far
            )
        self.projection = _matrix(self._projection_list)
        #: How rough the camera is (a realism profile's ``[camera]``): :meth:`render` degrades
        #: the images, :meth:`capture` also delays and drops frames.
        self.realism = realism or CameraRealism()
        self._rng = np.random.default_rng(seed)
        self._delay: FrameDelay | None = None
        if not self.realism.ideal:
            self._delay = FrameDelay(self.realism, seed)
        #: Focal length in pixels (square pixels) and the principal point (where the optical
        #: axis is drawn): the pinhole intrinsics of the rendered images.
        self.focal_length = 0.5 * self.height / math.tan(math.radians(self.fov_deg) / 2.0)
        self.principal_point = (
            0.5 * self.width - 0.5 + _RENDERER_OFFSET_U,
            0.5 * self.height - 0.5 + _RENDERER_OFFSET_V,
        )

    @property
    def camera_matrix(self) -> npt.NDArray[np.float64]:
        """OpenCV's 3×3 intrinsic matrix K, for points in the optical frame (x right, y down,
        z forward = the link's −y, −z, +x)."""
        f, (cx, cy) = self.focal_length, self.principal_point
        return np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])

    def pose(self) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """The eye position (3,) and the camera's rotation (3×3, columns = link x, y, z)."""
        with self.world.lock:
            position, orientation = self.world.link_pose(self.link)
            rotation = np.array(p.getMatrixFromQuaternion(orientation), dtype=np.float64)
        return np.array(position, dtype=np.float64), rotation.reshape(3, 3)

    def view_matrix(self) -> npt.NDArray[np.float64]:
        """The 4×4 view matrix of the camera's pose now (the world is synced first)."""
        with self.world.lock:
            self.world.sync()
            return _matrix(self._view_list())

    def render(self) -> CameraFrame:
        """Render the world as the camera sees it now."""
        world = self.world
        with world.lock:
            world.sync()
            view_list = self._view_list()
            _w, _h, rgba, depth_buffer, seg = p.getCameraImage(
                self.width, self.height, view_list, self._projection_list,
                renderer=p.ER_TINY_RENDERER, physicsClientId=world.client,
            )  # fmt: skip
            timestamp = world.sim_time
        shape = (self.height, self.width)
        rgb = np.ascontiguousarray(np.asarray(rgba, dtype=np.uint8).reshape(*shape, 4)[..., :3])
        depth = self._linear_depth(np.asarray(depth_buffer, dtype=np.float32).reshape(shape))
        seg_ids = np.asarray(seg, dtype=np.int32).reshape(shape)
        seg_ids = np.where(seg_ids >= 0, seg_ids & _OBJECT_ID_MASK, -1).astype(np.int32)
        frame = CameraFrame(
            rgb=rgb,
            depth=depth,
            segmentation=seg_ids,
            timestamp=timestamp,
            view=_matrix(view_list),
            projection=self.projection.copy(),
        )
        if self.realism.ideal:
            return frame
        return degrade(frame, self.realism, self._rng)

    def capture(self) -> CameraFrame | None:
        """A frame as the daemon gets it: rendered now, then through the realism's delay line
        (a frame of the world ``latency_ms`` ago, some lost); None when none is due. On an
        ideal camera, :meth:`render`'s frame."""
        frame = self.render()
        return frame if self._delay is None else self._delay.push(frame)

    def project(self, points_world: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Pixel coordinates ``(N, 2)`` (u right, v down, pixel centres) of world points ``(N, 3)``
        as seen from the camera's pose now; NaN for points behind the camera.

        Same matrices as :meth:`render` at the same instant; :meth:`CameraFrame.project` uses
        those of a given frame."""
        return project_points(
            points_world, self.view_matrix(), self.projection, self.width, self.height
        )

    # ---------------------------------------------------------------------------------

    def _view_list(self) -> tuple[float, ...]:
        eye, rotation = self.pose()
        forward, up = rotation[:, 0], rotation[:, 2]
        view: tuple[float, ...] = p.computeViewMatrix(
            eye.tolist(), (eye + forward).tolist(), up.tolist(), physicsClientId=self.world.client
        )
        return view

    def _linear_depth(self, buffer: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
        # OpenGL's depth buffer is 1/z mapped to [0, 1] between the clipping planes; invert it.
        near, far = self.near, self.far
        z = far * near / (far - (far - near) * buffer.astype(np.float64))
        return z.astype(np.float32)


def _matrix(flat: tuple[float, ...] | list[float]) -> npt.NDArray[np.float64]:
    # PyBullet hands out OpenGL's column-major 16-tuples.
    return np.array(flat, dtype=np.float64).reshape(4, 4, order="F")


# ---------------------------------------------------------------------------- a rough camera
# What a realism profile's [camera] does to the frames (hubotd.sim_backend.realism), with a
# seeded random stream, so a run with the same seed is the same run: the colour image's gain
# swings as auto exposure hunts (a sine of exposure_swing over exposure_period_s of the world's
# time), a Gaussian blur of blur_px (motion and focus), then per-pixel Gaussian noise of
# noise_sigma grey levels; the depth image's noise is depth_noise_mm_at_1m at 1 m and grows
# with the distance squared (a stereo or structured-light camera's error goes as z^2). The
# segmentation, the matrices and the timestamp are kept: the ground truth perception is
# compared against.


def degrade(frame: CameraFrame, realism: CameraRealism, rng: np.random.Generator) -> CameraFrame:
    """The frame as a rough camera would give it (the same frame when ``realism`` is ideal)."""
    if realism.ideal:
        return frame
    rgb = frame.rgb.astype(np.float32)
    if realism.exposure_swing > 0:
        phase = 2.0 * math.pi * frame.timestamp / realism.exposure_period_s
        rgb *= 1.0 + realism.exposure_swing * math.sin(phase)
    if realism.blur_px > 0:
        rgb = np.asarray(cv2.GaussianBlur(rgb, (0, 0), realism.blur_px), dtype=np.float32)
    if realism.noise_sigma > 0:
        rgb += rng.normal(0.0, realism.noise_sigma, rgb.shape).astype(np.float32)
    depth = frame.depth
    if realism.depth_noise_mm_at_1m > 0:
        sigma = realism.depth_noise_mm_at_1m / 1000.0 * depth.astype(np.float64) ** 2
        depth = (depth + rng.normal(0.0, 1.0, depth.shape) * sigma).astype(np.float32)
    out = np.clip(np.rint(rgb), 0, 255).astype(np.uint8)
    return replace(frame, rgb=out, depth=depth)


class FrameDelay:
    """The camera's pipeline between the sensor and the daemon: ``latency_ms`` late, and a share
    ``drop_rate`` of the frames lost. :meth:`push` each new frame (its timestamp the world's
    time); it returns the newest frame at least the latency old, or None (none old enough yet,
    or that one lost)."""

    def __init__(self, realism: CameraRealism, seed: int = 0) -> None:
        self.latency_s = realism.latency_ms / 1000.0
        self.drop_rate = realism.drop_rate
        self._rng = random.Random(seed)
        self._frames: deque[CameraFrame] = deque()
        #: Frames lost on purpose so far.
        self.dropped = 0

    def push(self, frame: CameraFrame) -> CameraFrame | None:
        self._frames.append(frame)
        due = frame.timestamp - self.latency_s
        out = None
        while self._frames and self._frames[0].timestamp <= due + 1e-9:
            out = self._frames.popleft()
        if out is not None and self.drop_rate > 0 and self._rng.random() < self.drop_rate:
            self.dropped += 1
            return None
        return out
