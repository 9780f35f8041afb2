"""How rough the twin's wires are: realism profiles (``--realism NAME|FILE``, ``[twin] realism``).

The twin is ideal by default: replies at once, no byte lost, heartbeats on the dot. A real robot
out of the box is not, and a daemon that was only ever run against an ideal twin meets its
first USB-serial latency timer on the robot. A profile sets the link-level imperfections the
twin's emulators already know how to produce (``hubotd.sim_backend.robot``'s fault grammar),
from figures a datasheet or a measurement gives:

- ``[serial]`` on every serial servo bus: ``latency_timer_ms`` (a USB-serial adapter holds the
  bytes it received until its latency timer expires or its buffer fills: FTDI's default is
  16 ms, FTDI AN232B-04, "Data Throughput, Latency and Handshaking"; Linux exposes it in
  ``/sys/bus/usb-serial/devices/*/latency_timer``, and ``systemd/99-hubot-u2d2.rules`` sets it to
  1), ``crc_error_rate`` (the share of replies with a flipped byte: a CRC error at the master),
  ``lost_reply_rate`` (replies never sent), ``garbage_rate`` (replies preceded by stray bytes);
- ``[can]`` on every ODrive bus: ``heartbeat_jitter_ms`` (each cyclic message late by up to
  this, uniformly: a busy drive's firmware loop and a shared bus's arbitration), and
  ``error_frame_rate`` (the share of cyclic messages followed by an error frame on the bus, as
  a noisy cable or a missing terminator gives);
- ``[camera]`` on the head camera (:class:`hubotd.sim_backend.camera.HeadCamera` and the frames'
  delay line, :class:`hubotd.sim_backend.camera.FrameDelay`): ``noise_sigma`` (Gaussian sensor
  noise, 8-bit levels), ``exposure_swing`` and ``exposure_period_s`` (auto-exposure hunting: the
  gain swings by that share over that period), ``blur_px`` (motion and focus blur, a Gaussian's
  sigma), ``drop_rate`` (frames lost), ``latency_ms`` (a frame shows the world that long ago),
  ``depth_noise_mm_at_1m`` (the depth image's noise at 1 m, growing with the distance squared).

Three profiles ship (``config/realism/``): ``ideal`` (every knob zero: the tests' twin),
``bench`` (a well set-up robot: latency timer 1 ms, a clean cable) and ``rough`` (out of the
box: 16 ms latency timer, 0.5 % CRC errors, 0.2 % lost replies, a few ms of heartbeat jitter,
an error frame now and then). Each file gives every figure's source. A profile is a TOML file
of these tables; ``seed`` makes a run reproducible. What a profile does not reach yet (the
hand's drift and tremor, servo overload under sustained effort) is not in the format: a knob
here always acts.

Bad input: an unknown table or key, a negative figure, a rate above 1 — one line naming the
key and what was expected (``RealismError``, a ``ValueError``).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from hubotd import resources

#: The shipped profiles' names (``config/realism/<name>.toml``).
NAMES = ("ideal", "bench", "rough")


class RealismError(ValueError):
    """A realism profile that cannot be used: the message names the key and the expectation."""


@dataclass(frozen=True, slots=True)
class SerialRealism:
    """``[serial]``: every serial servo bus of the twin."""

    latency_timer_ms: float = 0.0
    crc_error_rate: float = 0.0
    lost_reply_rate: float = 0.0
    garbage_rate: float = 0.0


@dataclass(frozen=True, slots=True)
class CanRealism:
    """``[can]``: every ODrive bus of the twin."""

    heartbeat_jitter_ms: float = 0.0
    error_frame_rate: float = 0.0


@dataclass(frozen=True, slots=True)
class CameraRealism:
    """``[camera]``: the twin's head camera (its colour image and its depth image)."""

    noise_sigma: float = 0.0
    exposure_swing: float = 0.0
    exposure_period_s: float = 8.0
    blur_px: float = 0.0
    drop_rate: float = 0.0
    latency_ms: float = 0.0
    depth_noise_mm_at_1m: float = 0.0

    @property
    def ideal(self) -> bool:
        """No effect on the frames (the exposure period alone changes nothing)."""
        return replace(self, exposure_period_s=CameraRealism().exposure_period_s) == CameraRealism()


#: Each knob's bounds: (lowest, highest). Rates are shares; a latency timer goes to 255 ms
#: (FTDI's register), jitter to a heartbeat period (100 ms: beyond, heartbeats reorder).
_BOUNDS: dict[str, tuple[float, float]] = {
    "latency_timer_ms": (0.0, 255.0),
    "crc_error_rate": (0.0, 1.0),
    "lost_reply_rate": (0.0, 1.0),
    "garbage_rate": (0.0, 1.0),
    "heartbeat_jitter_ms": (0.0, 100.0),
    "error_frame_rate": (0.0, 1.0),
    # 8-bit grey levels; a share of the gain; a period long enough not to flicker; Gaussian
    # sigma in pixels; a share of frames; ms (a camera later than 0.5 s is broken, not rough);
    # mm of depth noise at 1 m, growing with the square of the distance (a stereo camera's law).
    "noise_sigma": (0.0, 64.0),
    "exposure_swing": (0.0, 0.9),
    "exposure_period_s": (0.5, 600.0),
    "blur_px": (0.0, 10.0),
    "drop_rate": (0.0, 1.0),
    "latency_ms": (0.0, 500.0),
    "depth_noise_mm_at_1m": (0.0, 100.0),
}


@dataclass(frozen=True, slots=True)
class Realism:
    """One profile: its name (the file's stem), its seed and its tables."""

    name: str = "ideal"
    seed: int = 0
    serial: SerialRealism = field(default_factory=SerialRealism)
    can: CanRealism = field(default_factory=CanRealism)
    camera: CameraRealism = field(default_factory=CameraRealism)

    @property
    def ideal(self) -> bool:
        """True when no knob is set: the twin as it always was."""
        return self.serial == SerialRealism() and self.can == CanRealism() and self.camera.ideal

    def as_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "seed": self.seed,
            **{
                key: {f.name: getattr(getattr(self, key), f.name) for f in fields(cls)}
                for key, cls in _TABLES.items()
            },
        }


_UNITS = {
    "noise_sigma": "grey levels",
    "exposure_swing": "a share of the gain",
    "exposure_period_s": "s",
    "blur_px": "pixels",
    "depth_noise_mm_at_1m": "mm",
}

_TABLES: dict[str, type[Any]] = {
    "serial": SerialRealism,
    "can": CanRealism,
    "camera": CameraRealism,
}


def _table(where: str, cls: type[Any], data: Any) -> Any:
    if not isinstance(data, dict):
        raise RealismError(f"{where}: expected a table of {', '.join(_names(cls))}")
    values: dict[str, float] = {}
    for key, value in data.items():
        dotted = f"{where}.{key}"
        if key not in _names(cls):
            raise RealismError(f"{dotted}: unknown key; expected one of {', '.join(_names(cls))}")
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise RealismError(f"{dotted} = {value!r}: expected a number")
        lo, hi = _BOUNDS[key]
        if not math.isfinite(value) or not lo <= value <= hi:
            unit = _UNITS.get(key, "a share" if key.endswith("_rate") else "ms")
            raise RealismError(f"{dotted} = {value!r}: expected {lo:g} .. {hi:g} ({unit})")
        values[key] = float(value)
    return cls(**values)


def _names(cls: type[Any]) -> list[str]:
    return [f.name for f in fields(cls)]


def parse(data: dict[str, Any], name: str, where: str = "realism") -> Realism:
    """A profile from its TOML tables; :class:`RealismError` naming the first bad key."""
    unknown = sorted(set(data) - {"seed", *_TABLES})
    if unknown:
        raise RealismError(
            f"{where}: unknown key {unknown[0]!r}; expected seed, {', '.join(_TABLES)}"
        )
    seed = data.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise RealismError(f"{where}.seed = {seed!r}: expected an integer >= 0")
    tables = {key: _table(f"{where}.{key}", cls, data.get(key, {})) for key, cls in _TABLES.items()}
    return Realism(name=name, seed=seed, **tables)


def shipped(name: str) -> Path:
    """The file of a shipped profile (``ideal``, ``bench``, ``rough``)."""
    return resources.path(f"config/realism/{name}.toml")


def load(spec: str | Path) -> Realism:
    """``ideal``, ``bench``, ``rough``, or the path of a TOML file; :class:`RealismError`."""
    text = str(spec)
    path = shipped(text) if text in NAMES else Path(text).expanduser()
    if text not in NAMES and not path.is_file():
        raise RealismError(
            f"realism {text!r}: expected one of {', '.join(NAMES)} or a TOML file (not found)"
        )
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise RealismError(f"{path}: not valid TOML: {exc}") from None
    except OSError as exc:
        raise RealismError(f"{path}: cannot be read ({exc.strerror})") from None
    return parse(data, path.stem, where=str(path))
