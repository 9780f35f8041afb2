"""The twin's head camera over Zenoh: frames published by ``hubotd twin``, read by a daemon.

The twin renders its head camera at a fixed rate and puts each frame, JPEG or PNG encoded, on
``hubot/<robot_id>/sim/camera`` with an attachment ``{"t": sim time, "seq": n, "width": w,
"height": h, "format": f}`` (UTF-8 JSON). A daemon in another process subscribes with
:class:`ZenohCameraSource`, which feeds the frames to the same :class:`EncodedFrameSource` a real
transport would, so perception code reads them through the ordinary camera-source interface.
Sessions come from :func:`hubotd.api.session.loopback_config`: multicast and gossip off.
"""

from __future__ import annotations

import contextlib
import json
import logging
import threading
import time
from typing import Any

import zenoh

from hubotd.api.session import loopback_config
from hubotd.perception.sources import EncodedFrameSource, encode_frame
from hubotd.sim_backend.camera import HeadCamera

log = logging.getLogger(__name__)


def camera_key(robot_id: str) -> str:
    if not robot_id or any(c in robot_id for c in "/*$?#"):
        raise ValueError(f"robot id {robot_id!r}: expected a non-empty name without / * $ ? #")
    return f"hubot/{robot_id}/sim/camera"


class CameraPublisher:
    """Renders the twin's head camera every ``1/fps`` s (wall time) and publishes the frame."""

    def __init__(
        self,
        camera: HeadCamera,
        *,
        robot_id: str,
        listen: str,
        fps: float = 10.0,
        fmt: str = "jpeg",
        quality: int = 85,
    ) -> None:
        if not 0 < fps <= 60:
            raise ValueError(f"camera fps {fps!r}: expected 0 < fps <= 60")
        if fmt not in ("jpeg", "png"):
            raise ValueError(f"camera format {fmt!r}: expected jpeg or png")
        self.camera = camera
        self.key = camera_key(robot_id)
        self.listen = listen
        self.fps = fps
        self.fmt = fmt
        self.quality = quality
        self.frames = 0
        self._stop = threading.Event()
        self._session: Any = None  # zenoh.Session: its stubs leave close() untyped
        self._publisher: Any = None
        self._thread: threading.Thread | None = None

    def start(self) -> CameraPublisher:
        self._session = zenoh.open(loopback_config("peer", listen=[self.listen]))
        encoding = zenoh.Encoding.IMAGE_JPEG if self.fmt == "jpeg" else zenoh.Encoding.IMAGE_PNG
        # Camera frames are telemetry: drop rather than block when a subscriber is slow.
        self._publisher = self._session.declare_publisher(
            self.key, encoding=encoding, congestion_control=zenoh.CongestionControl.DROP
        )
        self._thread = threading.Thread(target=self._run, name="twin-camera", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        period = 1.0 / self.fps
        next_t = time.monotonic()
        while not self._stop.is_set():
            frame = self.camera.capture()  # a rough camera's frame may be late, or lost
            if frame is None:
                next_t += period
                self._stop.wait(max(0.0, next_t - time.monotonic()))
                continue
            data = encode_frame(frame.rgb, self.fmt, self.quality)  # type: ignore[arg-type]
            meta = {
                "t": frame.timestamp,
                "seq": self.frames,
                "width": frame.width,
                "height": frame.height,
                "format": self.fmt,
            }
            try:
                self._publisher.put(data, attachment=json.dumps(meta).encode())
            except zenoh.ZError as exc:  # the session is closing
                log.debug("camera frame not published: %s", exc)
                return
            self.frames += 1
            next_t += period
            self._stop.wait(max(0.0, next_t - time.monotonic()))

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None
        if self._publisher is not None:
            self._publisher.undeclare()
            self._publisher = None
        if self._session is not None:
            self._session.close()
            self._session = None


class ZenohCameraSource(EncodedFrameSource):
    """A camera source fed by a twin's published frames (connects to ``endpoint``)."""

    def __init__(self, *, robot_id: str, endpoint: str, name: str = "twin-camera") -> None:
        super().__init__(name)
        self._session: Any = zenoh.open(loopback_config("client", connect=[endpoint]))
        self._sub: Any = self._session.declare_subscriber(camera_key(robot_id), self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        # Keep the callback short: store the bytes; decoding happens in read().
        t = time.monotonic()
        if sample.attachment is not None:
            # A frame without a usable timestamp still counts, stamped on arrival.
            with contextlib.suppress(ValueError, KeyError, TypeError):
                t = float(json.loads(sample.attachment.to_bytes())["t"])
        self.push(sample.payload.to_bytes(), t)

    def close(self) -> None:
        sub, self._sub = self._sub, None
        if sub is not None:
            sub.undeclare()
        session, self._session = self._session, None
        if session is not None:
            session.close()
        super().close()
