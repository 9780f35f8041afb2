"""Where a detected hand is in 3-D: a pixel, a depth, the camera's intrinsics and the head's pose.

The hand-to-hand trial of seed 2005 starts from the hand the robot sees. SSGA-1 gives the glove's
pixel (``hubotd.perception.ssga1``); this module turns it into a point in the robot's frame:

1. **depth** of the glove's centre along the optical axis, one of two ways:

   - ``image``: from a depth image (the twin's, or a depth camera's): the median depth of the
     glove pixels, plus ``R/√2``. The visible half of a sphere of radius ``R`` seen head-on lies
     between ``z_c − R`` (its nearest point) and ``z_c`` (its rim); its pixels are spread evenly
     over the disc, so the median pixel sits at projected radius ``R/√2``, whose surface depth is
     ``z_c − R/√2``.
   - ``glove-size``: from the glove's apparent size alone (a plain camera on hardware): a sphere of
     radius ``R`` at distance ``d`` subtends a disc of angular radius ``asin(R/d)``, so its pixel
     area ``A`` gives ``r = √(A/π)`` px and ``d = R / sin(atan(r/f))``, with ``R`` the glove's
     calibrated apparent radius. Coarser: one pixel of radius is ~10 % of the depth at 0.5 m for
     a 9 cm glove on a 160 × 120 image.

2. **back-projection** through the pinhole intrinsics into the camera link's frame. The URDF's
   ``camera_link`` looks along its +x with +z up (``sim_backend/camera.py``), so an image point
   (u right, v down) at axial depth ``z`` is ``(z, −(u − cx)·z/f, −(v − cy)·z/f)`` in the link.

3. **the head's pose** (``hubotd.planning.kinematics.camera_to_base``): the link's frame in
   ``base_link`` from the head's joint angles through the URDF, the same kinematics the arm's
   planner uses, so the target lands in the frame the trial plans in.

Pure numpy: no camera, no robot. :class:`HandTargetParams` holds the choices the paper leaves open,
each with its reason; it is ``[imitation.hand_target]`` in the config.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
DEPTH_MODES: tuple[str, ...] = ("auto", "image", "glove-size")


@dataclass(frozen=True, slots=True)
class CameraIntrinsics:
    """Pinhole intrinsics in pixels: focal length ``f`` (square pixels) and principal point."""

    f: float
    cx: float
    cy: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.f) and self.f > 0):
            raise ValueError(f"camera focal length {self.f!r} px: expected > 0")
        if not (math.isfinite(self.cx) and math.isfinite(self.cy)):
            raise ValueError(f"camera principal point ({self.cx!r}, {self.cy!r}): expected finite")

    @classmethod
    def from_fov(cls, width: int, height: int, fov_deg: float) -> CameraIntrinsics:
        """An uncalibrated camera: vertical field of view, the principal point at the centre."""
        if not 0.0 < fov_deg < 180.0:
            raise ValueError(f"camera fov_deg {fov_deg!r}: expected 0 < fov < 180 degrees")
        f = 0.5 * height / math.tan(math.radians(fov_deg) / 2.0)
        return cls(f, 0.5 * (width - 1), 0.5 * (height - 1))


@dataclass(frozen=True, slots=True)
class HandTargetParams:
    """How the robot finds and locates an offered hand (seed 2005 leaves all of it open).

    ``look_at`` is where the head looks first (m, base frame): the middle of where people offer
    a hand, in front of the right arm between a seated and a standing person's chest (the
    synthetic person's two boxes, ``sim_backend/synthetic_person.py``, centre at
    (0.36, −0.25, 1.035) and (0.36, −0.25, 0.81)).
    """

    look_at: tuple[float, float, float] = (0.36, -0.25, 0.92)
    # Depth source: "auto" takes the frame's depth image when the camera gives one (the twin, a
    # depth camera) and the glove's apparent size otherwise; "image" and "glove-size" force one.
    depth: str = "auto"
    # The glove's radius (m): the twin's glove is a 9 cm sphere (sim_backend/people.py); measure
    # a real one across the knuckles and halve it.
    glove_radius_m: float = 0.045
    # The radius the glove *appears* to have, for the glove-size depth: calibrated, as a user
    # would on the robot, by holding the glove at a measured distance d and setting
    # r = d·sin(atan(√(A/π)/f)) from its pixel area A. The twin draws its 4.5 cm sphere as a mesh
    # that covers 6 % fewer pixels than the true disc (448/476, 216/233 and 113/120 px at
    # 0.38, 0.55 and 0.76 m), so √0.94 × 4.5 cm; uncalibrated, every hand reads 3 % too far.
    apparent_radius_m: float = 0.0437
    # The vertical field of view (degrees) of a camera that gives no intrinsics of its own (a
    # plain USB camera); 60° is the twin's. Calibrate a real one and set its value here.
    fov_deg: float = 60.0
    # A hand is "held out" when its detections over this many consecutive frames stay within
    # still_px of their median: 6 frames at 15 fps is 0.4 s, longer than the jitter of SSGA-1
    # on a still glove (< 1 px) and shorter than a person holds a hand out waiting.
    frames: int = 6
    still_px: float = 2.0
    # Turn the head until the glove is this close to the image centre before locating it: the
    # whole glove is in view (a glove cut by the image edge reads too small and too far).
    centre_tolerance_px: float = 10.0
    track_gain: float = 0.8
    # After the head moves, frames this new (s) are not looked at: a camera's frames lag the
    # world (30-100 ms glass to glass on USB cameras), so the first ones after a move still show
    # the old view, and tracking on them overshoots for ever (measured on the twin with any
    # camera latency: standing offers, which need the head to track, were never found).
    settle_s: float = 0.15
    # Give up after this long without a held-out hand (then the activity ends as human_lost).
    timeout_s: float = 20.0
    # Where nothing is found at the first look: these head offsets (pan, tilt in rad) around it,
    # a 3 × 3 pattern 0.35 rad apart (about half the 75° × 60° field of view, so looks overlap).
    search_step_rad: float = 0.35
    # A located hand nearer or farther than this (m, along the optical axis) is a misreading:
    # the glove cannot be inside the head, and a hand 2 m away is not offered to this robot.
    min_depth_m: float = 0.15
    max_depth_m: float = 2.0
    # Between two hand-to-hand trials in the handover mode (s): time for the person to withdraw
    # the hand, or to hold it out again.
    between_trials_s: float = 2.0

    def __post_init__(self) -> None:
        if len(self.look_at) != 3 or not all(math.isfinite(v) for v in self.look_at):
            raise ValueError(f"hand_target look_at {self.look_at!r}: expected [x, y, z] in metres")
        if self.depth not in DEPTH_MODES:
            raise ValueError(
                f"hand_target depth {self.depth!r}: expected one of {', '.join(DEPTH_MODES)}"
            )
        if self.frames < 1:
            raise ValueError(f"hand_target frames {self.frames}: expected >= 1")
        for name in ("glove_radius_m", "apparent_radius_m", "still_px", "centre_tolerance_px",
                     "timeout_s", "search_step_rad", "min_depth_m"):  # fmt: skip
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"hand_target {name} {value!r}: expected > 0")
        if not 0.0 < self.fov_deg < 180.0:
            raise ValueError(f"hand_target fov_deg {self.fov_deg!r}: expected 0 < fov < 180")
        if not (math.isfinite(self.settle_s) and 0.0 <= self.settle_s <= 2.0):
            raise ValueError(f"hand_target settle_s {self.settle_s!r}: expected 0 .. 2 s")
        if not 0.0 < self.track_gain <= 1.0:
            raise ValueError(f"hand_target track_gain {self.track_gain!r}: expected 0 < gain <= 1")
        if not self.max_depth_m > self.min_depth_m:
            raise ValueError(
                f"hand_target max_depth_m {self.max_depth_m!r}: expected > min_depth_m "
                f"{self.min_depth_m!r}"
            )
        if not (math.isfinite(self.between_trials_s) and self.between_trials_s >= 0):
            raise ValueError(
                f"hand_target between_trials_s {self.between_trials_s!r}: expected >= 0"
            )


def glove_blob(mask: npt.ArrayLike, star: npt.ArrayLike) -> npt.NDArray[np.bool_]:
    """The whole glove: the 8-connected region of ``mask`` that shares the most pixels with the
    detected ``star`` (both (H, W) booleans). SSGA-1's best star need not cover the whole blob,
    and the apparent size must count every glove pixel (a part of it reads as a farther hand)."""
    m = np.ascontiguousarray(np.asarray(mask, dtype=np.uint8))
    count, labels = cv2.connectedComponents(m, connectivity=8)
    if count <= 1:
        return np.zeros(m.shape, dtype=bool)
    inside = labels[np.asarray(star, dtype=bool) & (m > 0)]
    if inside.size == 0:
        return np.zeros(m.shape, dtype=bool)
    best = int(np.bincount(inside, minlength=count)[1:].argmax()) + 1
    blob: npt.NDArray[np.bool_] = labels == best
    return blob


def depth_from_image(
    depth: npt.ArrayLike, glove: npt.ArrayLike, glove_radius_m: float
) -> float | None:
    """Axial depth (m) of the glove's centre from a depth image and the glove's pixels (both
    (H, W)); None when no glove pixel has a finite depth."""
    d = np.asarray(depth, dtype=np.float64)
    m = np.asarray(glove, dtype=bool)
    if d.shape != m.shape:
        raise ValueError(f"depth image {d.shape} and glove mask {m.shape}: expected one shape")
    values = d[m]
    values = values[np.isfinite(values) & (values > 0)]
    if values.size == 0:
        return None
    return float(np.median(values)) + glove_radius_m / math.sqrt(2.0)


def depth_from_size(
    pixels: int, u: float, v: float, camera: CameraIntrinsics, glove_radius_m: float
) -> float | None:
    """Axial depth (m) of the glove's centre from its pixel count and where it is in the image;
    None for an empty glove."""
    if pixels <= 0:
        return None
    r_px = math.sqrt(pixels / math.pi)
    distance = glove_radius_m / math.sin(math.atan(r_px / camera.f))  # to the centre, along the ray
    # The ray's angle off the optical axis: the axial depth is the distance times its cosine.
    off = math.hypot(u - camera.cx, v - camera.cy) / camera.f
    return distance / math.sqrt(1.0 + off * off)


def back_project(u: float, v: float, depth: float, camera: CameraIntrinsics) -> FloatArray:
    """The point (3,) in ``camera_link``'s frame (x forward, y left, z up) seen at pixel (u, v)
    with axial depth ``depth``."""
    return np.array(
        [depth, -(u - camera.cx) * depth / camera.f, -(v - camera.cy) * depth / camera.f]
    )


__all__ = [
    "DEPTH_MODES",
    "CameraIntrinsics",
    "HandTargetParams",
    "back_project",
    "depth_from_image",
    "depth_from_size",
    "glove_blob",
]
