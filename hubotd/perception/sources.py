"""Camera sources: the one interface through which perception gets its images.

Perception code reads :class:`Frame` objects from a :class:`CameraSource` and never knows what is
behind it:

- :class:`TwinCameraSource` renders the twin's head camera in the same process;
- :class:`EncodedFrameSource` decodes JPEG/PNG frames pushed into it, e.g. from a twin running
  in another process that publishes its head camera (the transport feeds :meth:`push`);
- :class:`OpenCVCameraSource` reads a real camera, a video file or a stream URL through
  OpenCV's ``VideoCapture``.

Every source hands out RGB (not OpenCV's BGR) ``uint8`` arrays of shape ``(H, W, 3)``.
:func:`encode_frame` / :func:`decode_frame` are the wire format of frames between processes.

``read()`` returns ``None`` when there is no frame: nothing new within the timeout, the end of a
video file, or a closed source. ``close()`` may be called more than once.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any, Literal, Protocol, Self, runtime_checkable

import cv2
import numpy as np
import numpy.typing as npt

from hubotd.drivers.errors import HubotError
from hubotd.perception.locate import CameraIntrinsics

if TYPE_CHECKING:  # the twin (and pybullet) is only loaded by whoever makes a twin source
    from hubotd.sim_backend.camera import HeadCamera

log = logging.getLogger(__name__)

Rgb = npt.NDArray[np.uint8]
ImageFormat = Literal["jpeg", "png"]


class CameraUnavailableError(HubotError):
    """A camera, file or stream cannot be opened; the message names it."""


@dataclass(frozen=True, slots=True, eq=False)
class Frame:
    """One image from a camera source.

    ``timestamp`` is in seconds on the source's clock: simulated time for the twin, the position
    in the file for a video file, ``time.monotonic()`` at capture for a live camera or stream,
    and whatever the sender stamped for pushed frames.
    """

    rgb: Rgb  # (H, W, 3), uint8, RGB order
    timestamp: float
    source: str
    #: (H, W) metres along the optical axis, when the source measures depth (the twin, a depth
    #: camera); NaN where nothing is seen. None for a plain camera.
    depth: npt.NDArray[np.float32] | None = None
    #: The pinhole intrinsics, when the source knows them (the twin; a calibrated camera).
    intrinsics: CameraIntrinsics | None = None

    @property
    def width(self) -> int:
        return int(self.rgb.shape[1])

    @property
    def height(self) -> int:
        return int(self.rgb.shape[0])


@runtime_checkable
class CameraSource(Protocol):
    """Where frames come from. Implementations are safe to read from one thread while another
    closes them."""

    def read(self, timeout: float | None = None) -> Frame | None:
        """The next frame, waiting at most ``timeout`` seconds (``None``: as long as it takes);
        ``None`` if there is none (timeout, end of stream, closed)."""
        ...

    def close(self) -> None:
        """Release the camera; further reads return ``None``."""
        ...


class _ClosingSource:
    """Context-manager support shared by the sources."""

    def close(self) -> None:
        raise NotImplementedError

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


# Encoding -----------------------------------------------------------------------------------


def _check_rgb(rgb: npt.ArrayLike) -> Rgb:
    image = np.asarray(rgb)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(
            f"image of shape {image.shape} and dtype {image.dtype}: expected (H, W, 3) uint8 RGB"
        )
    return image


def encode_frame(rgb: npt.ArrayLike, fmt: ImageFormat = "jpeg", quality: int = 90) -> bytes:
    """Encode an RGB image as JPEG (lossy, ``quality`` 0–100) or PNG (lossless; ``quality`` is
    ignored)."""
    image = _check_rgb(rgb)
    bgr = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    if fmt == "jpeg":
        if not 0 <= quality <= 100:
            raise ValueError(f"JPEG quality {quality!r}: expected an integer 0-100")
        ok, buffer = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    elif fmt == "png":
        # Fastest compression: these frames are for the next few milliseconds, not for archives.
        ok, buffer = cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    else:
        raise ValueError(f"image format {fmt!r}: expected 'jpeg' or 'png'")
    if not ok:
        raise ValueError(f"OpenCV could not encode a {image.shape} image as {fmt}")
    return bytes(np.asarray(buffer).tobytes())


def decode_frame(data: bytes) -> Rgb:
    """Decode JPEG or PNG bytes into an RGB ``uint8`` image ``(H, W, 3)``."""
    buffer = np.frombuffer(data, dtype=np.uint8)
    bgr = cv2.imdecode(buffer, cv2.IMREAD_COLOR) if buffer.size else None
    if bgr is None:
        raise ValueError(
            f"cannot decode a frame of {len(data)} bytes starting {bytes(data[:8])!r}: "
            "expected a JPEG or PNG image"
        )
    return _to_rgb(bgr)


def _to_rgb(bgr: npt.NDArray[np.integer[Any] | np.floating[Any]]) -> Rgb:
    code = cv2.COLOR_GRAY2RGB if bgr.ndim == 2 else cv2.COLOR_BGR2RGB
    return np.asarray(cv2.cvtColor(bgr, code), dtype=np.uint8)


# The twin, in process -----------------------------------------------------------------------


class TwinCameraSource(_ClosingSource):
    """The twin's head camera rendered on demand: each read renders the world as it is now.

    Each frame carries the render's depth image (NaN beyond the far plane) and the camera's
    intrinsics, as a depth camera would. ``timeout`` is not needed (a render takes
    milliseconds) and is ignored.
    """

    def __init__(self, camera: HeadCamera, name: str = "twin") -> None:
        self.camera = camera
        self.name = name
        self._closed = False
        cx, cy = camera.principal_point  # where TinyRenderer draws the optical axis
        self._intrinsics = CameraIntrinsics(camera.focal_length, cx, cy)

    def read(self, timeout: float | None = None) -> Frame | None:
        if self._closed:
            return None
        frame = self.camera.capture()  # through the realism's delay line: None when lost
        if frame is None:
            return None
        depth = np.where(frame.depth < self.camera.far * 0.999, frame.depth, np.nan)
        return Frame(
            rgb=frame.rgb, timestamp=frame.timestamp, source=self.name,
            depth=depth.astype(np.float32), intrinsics=self._intrinsics,
        )  # fmt: skip

    def close(self) -> None:
        self._closed = True


# Encoded frames from another process --------------------------------------------------------


class EncodedFrameSource(_ClosingSource):
    """Frames pushed in as JPEG/PNG bytes, read out decoded; only the newest is kept.

    :meth:`push` is meant for a transport callback (a Zenoh subscriber, later): it only stores
    the bytes and returns at once, so a slow reader never stalls the transport; decoding happens
    in :meth:`read`, and only for frames that are read. A frame replaced before it was read is
    counted in :attr:`dropped`; one that does not decode is counted in :attr:`decode_errors` and
    skipped.
    """

    def __init__(self, name: str = "encoded") -> None:
        self.name = name
        self._cond = threading.Condition()
        self._pending: tuple[bytes, float] | None = None
        self._closed = False
        self.received = 0
        self.dropped = 0
        self.decode_errors = 0

    def push(self, data: bytes, timestamp: float) -> None:
        """Offer one encoded frame taken at ``timestamp`` (s); replaces an unread one."""
        if not isinstance(data, bytes | bytearray | memoryview):
            raise TypeError(f"frame data of type {type(data).__name__}: expected bytes")
        if not math.isfinite(timestamp):
            raise ValueError(f"frame timestamp {timestamp!r}: expected finite seconds")
        with self._cond:
            if self._closed:
                return
            if self._pending is not None:
                self.dropped += 1
            self._pending = (bytes(data), float(timestamp))
            self.received += 1
            self._cond.notify_all()

    def read(self, timeout: float | None = None) -> Frame | None:
        deadline = None if timeout is None else time.monotonic() + max(timeout, 0.0)
        while True:
            with self._cond:
                while self._pending is None and not self._closed:
                    remaining = None if deadline is None else deadline - time.monotonic()
                    if remaining is not None and remaining <= 0:
                        return None
                    self._cond.wait(remaining)
                if self._closed:
                    return None
                assert self._pending is not None
                data, timestamp = self._pending
                self._pending = None
            try:  # outside the lock: pushes go on while a frame decodes
                rgb = decode_frame(data)
            except ValueError as exc:
                self.decode_errors += 1
                # The first bad frame is news; a stream of them would flood the log.
                level = logging.WARNING if self.decode_errors == 1 else logging.DEBUG
                log.log(level, "camera source %s: frame skipped: %s", self.name, exc)
                continue
            return Frame(rgb=rgb, timestamp=timestamp, source=self.name)

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._pending = None
            self._cond.notify_all()


# A real camera, file or stream through OpenCV ----------------------------------------------


class OpenCVCameraSource(_ClosingSource):
    """A camera by index (``0`` or ``"0"``), a video file, a device path or a stream URL, read
    through ``cv2.VideoCapture``.

    ``VideoCapture.read`` has no per-call timeout, so ``timeout`` is not enforced: a read waits
    for the next frame as the backend does (a live camera delivers one every frame period). For
    live sources the driver's queue is asked to hold a single frame, so a slow reader gets a
    recent image rather than a backlog. ``open_timeout`` bounds opening a stream (FFmpeg
    backend).
    """

    def __init__(
        self, device: int | str, name: str | None = None, *, open_timeout: float = 5.0
    ) -> None:
        if isinstance(device, str) and device.strip().isdigit():
            device = int(device)
        self.device = device
        self.name = name if name is not None else f"opencv:{device}"
        self._is_file = isinstance(device, str) and Path(device).is_file()
        self._lock = threading.Lock()
        params = [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, int(open_timeout * 1000)]
        capture = cv2.VideoCapture(device, cv2.CAP_ANY, params)
        if not capture.isOpened():
            capture.release()
            raise CameraUnavailableError(f"cannot open camera {device!r}: {self._why_not()}")
        if not self._is_file:
            capture.set(cv2.CAP_PROP_BUFFERSIZE, 1)  # ignored by backends that cannot
        self._capture: cv2.VideoCapture | None = capture
        self.failed_reads = 0

    def _why_not(self) -> str:
        device = self.device
        if isinstance(device, int):
            return (
                f"no working video device with index {device} (is /dev/video{device} present, "
                "not in use by another program, and readable by this user, e.g. in group video?)"
            )
        if "://" in device:
            return "the stream did not open (is the URL right and the server reachable?)"
        path = Path(device)
        if not path.exists():
            return f"no such file or device {str(path)!r}"
        return "OpenCV cannot read it (unsupported container or codec, or not a video)"

    def read(self, timeout: float | None = None) -> Frame | None:
        with self._lock:
            capture = self._capture
            if capture is None:
                return None
            ok, bgr = capture.read()
            if not ok or bgr is None:
                if not self._is_file:
                    self.failed_reads += 1
                return None
            if self._is_file:
                # After a read, POS_MSEC is the presentation time of the frame just decoded.
                timestamp = float(capture.get(cv2.CAP_PROP_POS_MSEC)) / 1000.0
            else:
                timestamp = time.monotonic()
        return Frame(rgb=_to_rgb(bgr), timestamp=timestamp, source=self.name)

    def close(self) -> None:
        with self._lock:
            if self._capture is not None:
                self._capture.release()
                self._capture = None
