"""The hand-to-hand target from vision: find the hand a person holds out, and where it is in 3-D.

Seed 2005's robot reaches for the hand it sees. :class:`HandLocator` does that with the 2004
paper's perception and the robot's own kinematics, through the daemon like every behaviour:

1. look where people offer hands (``[imitation.hand_target] look_at``), and around it on a 3 × 3
   pattern of head poses while no glove is seen;
2. detect the glove in each frame (HSV threshold, then SSGA-1 seeded by the previous frame) and
   turn the head until it is near the image centre (visual tracking, as in the human search);
3. once the detections of the last ``frames`` frames stay within ``still_px`` of their median —
   the hand is held out, not moving towards the offer — locate each of those frames in 3-D
   (depth from the depth image or the glove's apparent size, back-projection, the head's joint
   angles through the URDF: ``hubotd.perception.locate``) and take the median point.

The result is in ``base_link``, the frame the trial plans in. The locator never reads the twin's
ground truth: it sees the RGB image, the depth image when the camera gives one, and the
daemon's joint positions, as on the robot.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from hubotd.behaviours.handover import Waiter
from hubotd.perception.glove import GloveParams, glove_mask
from hubotd.perception.locate import (
    CameraIntrinsics,
    HandTargetParams,
    back_project,
    depth_from_image,
    depth_from_size,
    glove_blob,
)
from hubotd.perception.sources import CameraSource, Frame
from hubotd.perception.ssga1 import Detection, HandDetector, star_mask
from hubotd.planning.kinematics import HEAD_JOINTS, camera_to_base, look_angles
from hubotd.service.daemon import Daemon, DaemonState, MoveJoints

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class LocatedHand:
    """An offered hand, located: the median over the frames in which it was held still."""

    target: tuple[float, float, float]  # m, base_link
    pixel: tuple[float, float]  # median (u, v) of the glove's centre
    depth_m: float  # median axial depth of the glove's centre
    depth_source: str  # "image" or "glove-size"
    head: tuple[float, float]  # (pan, tilt) of the last frame, rad
    frames: int  # frames looked at, from the first to the located one
    time: float  # the camera's timestamp of the last frame


class HandLocator:
    """Finds a held-out gloved hand in the head camera and locates it in the base frame."""

    def __init__(
        self,
        daemon: Daemon,
        camera: CameraSource,
        waiter: Waiter,
        detector: HandDetector,
        *,
        params: HandTargetParams | None = None,
        glove: GloveParams | None = None,
        frame_period_s: float = 1.0 / 15.0,
    ) -> None:
        self.daemon = daemon
        self.camera = camera
        self.waiter = waiter
        self.detector = detector
        self.params = params or HandTargetParams()
        self.glove = glove or GloveParams()
        self.frame_period_s = frame_period_s
        #: Asked between frames: True ends the search at once (a person changed the mode).
        self.interrupted: Callable[[], bool] = lambda: False
        #: When the head last arrived where it was sent (the daemon's clock).
        self._settled_at = -math.inf

    # ------------------------------------------------------------------ the activity

    def locate(self) -> LocatedHand | None:
        """The offered hand, or None when none was held out within ``timeout_s``."""
        p = self.params
        deadline = self.daemon.now() + p.timeout_s
        pan0, tilt0 = look_angles(p.look_at)
        offsets = [(0.0, 0.0)] + [
            (a * p.search_step_rad, b * p.search_step_rad)
            for b in (0, -1, 1) for a in (-1, 1, 0) if (a, b) != (0, 0)
        ]  # fmt: skip
        self._look_towards(pan0, tilt0)
        self.detector.reset()
        next_pose = 1
        frames = 0
        held: list[tuple[float, float, float, Frame, np.ndarray]] = []  # u, v, pixels, frame, mask
        while self.daemon.now() < deadline and self._running() and not self.interrupted():
            self.waiter.wait_until(lambda: False, self.frame_period_s)
            frame = self.camera.read(timeout=1.0)
            if frame is None:  # a frame lost on the way (a real camera drops some): the next
                continue  # one is waited for, within the same deadline
            if self.daemon.now() < self._settled_at + p.settle_s:
                continue  # still the view from before the head's last move (camera latency)
            frames += 1
            pan, tilt = (self.daemon.positions.get(n, 0.0) for n in HEAD_JOINTS)
            mask = glove_mask(frame.rgb, self.glove)
            detection = self.detector.detect(mask)
            if not detection.found:
                held.clear()
                if frames % 3 == 0:  # a few frames at each pose before the next one
                    dp, dt = offsets[next_pose % len(offsets)]
                    next_pose += 1
                    self._look_towards(pan0 + dp, tilt0 + dt)
                    self.detector.reset()
                continue
            u, v = detection.centre
            intr = self._intrinsics(frame)
            du, dv = u - intr.cx, v - intr.cy
            if max(abs(du), abs(dv)) > p.centre_tolerance_px:
                held.clear()
                self._track(du, dv, intr, pan, tilt)
                continue
            glove = glove_blob(mask, star_mask(_genes(detection), mask.shape))
            held.append((u, v, float(glove.sum()), frame, glove))
            held = held[-p.frames :]
            if len(held) < p.frames:
                continue
            uv = np.array([(hu, hv) for hu, hv, *_ in held])
            spread = float(np.max(np.linalg.norm(uv - np.median(uv, axis=0), axis=1)))
            if spread > p.still_px:
                continue
            located = self._locate(held, pan, tilt, frames)
            if located is not None:
                return located
            held.clear()
        return None

    # ------------------------------------------------------------------ pieces

    def _locate(
        self,
        held: list[tuple[float, float, float, Frame, np.ndarray]],
        pan: float,
        tilt: float,
        frames: int,
    ) -> LocatedHand | None:
        p = self.params
        points, depths, source = [], [], ""
        for u, v, pixels, frame, glove in held:
            intr = self._intrinsics(frame)
            use_image = frame.depth is not None and p.depth in ("auto", "image")
            if p.depth == "image" and frame.depth is None:
                raise RuntimeError(
                    "[imitation.hand_target] depth = 'image', but the camera gives no depth "
                    "image: use 'glove-size' or 'auto'"
                )
            if use_image:
                assert frame.depth is not None
                depth = depth_from_image(frame.depth, glove, p.glove_radius_m)
                source = "image"
            else:
                depth = depth_from_size(int(pixels), u, v, intr, p.apparent_radius_m)
                source = "glove-size"
            if depth is None or not p.min_depth_m <= depth <= p.max_depth_m:
                log.info("hand target: depth %s m out of %g … %g m; looking again",
                         depth, p.min_depth_m, p.max_depth_m)  # fmt: skip
                return None
            depths.append(depth)
            points.append(camera_to_base(back_project(u, v, depth, intr), pan, tilt))
        target = np.median(np.array(points), axis=0)
        uv = np.median(np.array([(u, v) for u, v, *_ in held]), axis=0)
        return LocatedHand(
            target=(float(target[0]), float(target[1]), float(target[2])),
            pixel=(float(uv[0]), float(uv[1])),
            depth_m=float(np.median(depths)),
            depth_source=source,
            head=(pan, tilt),
            frames=frames,
            time=held[-1][3].timestamp,
        )

    def _intrinsics(self, frame: Frame) -> CameraIntrinsics:
        if frame.intrinsics is not None:
            return frame.intrinsics
        return CameraIntrinsics.from_fov(frame.width, frame.height, self.params.fov_deg)

    def _track(self, du: float, dv: float, intr: CameraIntrinsics, pan: float, tilt: float) -> None:
        # The image's right is the robot's right: a glove right of centre needs a smaller pan;
        # below centre a larger tilt (looking down).
        g = self.params.track_gain
        self._look_towards(pan - g * math.atan2(du, intr.f), tilt + g * math.atan2(dv, intr.f))

    def _look_towards(self, pan: float, tilt: float) -> None:
        """Move the head (within its configured limits) and wait until it is there."""
        limits = self.daemon.joints
        goal = {}
        for name, value in zip(HEAD_JOINTS, (pan, tilt), strict=True):
            if name in limits:
                lim = limits[name].limits
                goal[name] = min(max(value, lim.position_min), lim.position_max)
        if not goal:
            raise RuntimeError(f"the daemon drives no head joint ({', '.join(HEAD_JOINTS)})")
        self.daemon.submit(MoveJoints((goal,)))

        def there() -> bool:
            return all(abs(self.daemon.positions.get(n, 0.0) - v) < 0.01 for n, v in goal.items())

        self.waiter.wait_until(there, 3.0)
        self._settled_at = self.daemon.now()

    def _running(self) -> bool:
        return self.daemon.state is DaemonState.RUNNING


def _genes(detection: Detection) -> np.ndarray:
    """The best star's genes (8 radii, then the template centre) from its detection."""
    return np.concatenate([detection.radii, np.asarray(detection.template_centre)])
