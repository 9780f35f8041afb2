"""The head camera in a recording: one frame as a ``camera/head`` message, and the thread that
takes them while a daemon runs on the twin (``[record] camera_fps``).

A message is Foxglove's ``foxglove.CompressedImage`` (JPEG bytes as base64 in the JSON, so its
Image panel shows the channel) with the control loop's time ``t`` and ``cycle`` beside, which
``hubotd export lerobot`` lines up with ``state/joints`` (``docs/export.md``). An experiment in
lockstep takes its frames in the loop itself (``hubotd experiment handover --camera-fps``); a
paced daemon takes them on :class:`CameraFeed`'s thread, so the loop never waits for a render.
"""

from __future__ import annotations

import base64
import logging
import threading
from collections.abc import Callable
from typing import Any

import numpy as np

from hubotd.perception.sources import encode_frame

log = logging.getLogger(__name__)

#: The channel of the head camera's frames.
TOPIC = "camera/head"
#: (width, height) of a recorded frame: the twin camera's own size, where a gloved hand at
#: arm's length is some 40 pixels across.
FRAME_SIZE = (320, 240)


def camera_message(rgb: np.ndarray, t: float, cycle: int) -> dict[str, Any]:
    """One ``camera/head`` message: ``rgb`` (H, W, 3) as JPEG, taken at loop time ``t`` (s) in
    control cycle ``cycle``."""
    sec = int(t)
    return {
        "t": t,
        "cycle": cycle,
        "timestamp": {"sec": sec, "nsec": int((t - sec) * 1e9)},
        "frame_id": "camera_link",
        "format": "jpeg",
        "data": base64.b64encode(encode_frame(rgb, "jpeg")).decode("ascii"),
    }


class CameraFeed:
    """A thread that renders the twin's head camera ``fps`` times a second of wall time and
    records each frame with the daemon's time and cycle then (``clock``: () -> (t, cycle)).
    :meth:`start`, :meth:`stop`; a render that fails is logged once and ends the feed."""

    def __init__(
        self,
        camera: Any,
        record: Callable[[str, dict[str, Any]], None],
        clock: Callable[[], tuple[float, int]],
        fps: float,
    ) -> None:
        if not 0 < fps <= 30:
            raise ValueError(f"camera_fps {fps!r}: expected 0 < fps <= 30")
        self.camera, self.record, self.clock, self.period = camera, record, clock, 1.0 / fps
        self.frames = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="camera-feed", daemon=True)

    def start(self) -> CameraFeed:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(5.0)

    def _run(self) -> None:
        while not self._stop.wait(self.period):
            try:
                t, cycle = self.clock()
                frame = self.camera.render()
                self.record(TOPIC, camera_message(frame.rgb, t, cycle))
                self.frames += 1
            except Exception as exc:  # the robot goes on without its pictures
                log.error("camera feed stopped: %s", exc)
                return
