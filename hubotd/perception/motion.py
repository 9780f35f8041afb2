"""Differential extraction over three frames: what moved (seed 2004 §2.4, Fig. 9).

Human search (the behaviour-coordination mode that looks for a person to interact with) finds
moving things by differencing three consecutive images: a pixel of the middle image ``f1``
belongs to something moving when it differs from the image before (``f0``) **and** from the
image after (``f2``). Either difference alone also marks where the object was (in ``f0``) or
will be (in ``f2``); their AND keeps what is different at the middle instant only, which is
where the object is in ``f1`` — minus the part it overlaps in both neighbours, so a uniform
object that moves less than its own size between frames shows only as the rims on either side
of its path. :func:`moving_region` then takes the largest connected component of the mask
(after an optional closing) as the moving object: for human search (turn toward what moves)
that is enough; where the centroid must be accurate, the frames must be far enough apart for
the object to clear its own outline.

Fig. 9 differences a colour-reduced image (B). Here the difference is taken per channel and
thresholded, which ignores changes smaller than ``threshold`` just as a reduction to levels of
that size would, without the reduction's edge effect (a change of one grey level across a
level boundary counting as a whole level). On RGB images a pixel differs when any channel
does, so a change of colour at equal brightness (a blue glove over a grey as bright) counts.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import cv2
import numpy as np
import numpy.typing as npt

Image = npt.NDArray[np.uint8]
Mask = npt.NDArray[np.bool_]


@dataclass(frozen=True, slots=True)
class MotionParams:
    """Parameters of the differential extraction (the paper gives none)."""

    # Per-channel difference (of 255) that counts as a change. The twin's renders are noise-free;
    # a real camera's sensor noise is a few levels (σ ~2–3 at indoor light, more after JPEG), so
    # 30 is ~10σ, while the glove against the shirt or skin differs by 60–200 in blue and the
    # skin against the shirt by ~50 in green.
    threshold: int = 30
    # Smallest moving region (pixels at 160×120, scaled with the image area): 20 px is a glove
    # ~1.6 m away moving by its own radius; smaller specks are noise, not a person.
    min_pixels: int = 20
    # Square closing (px at 160×120, scaled with the image height) before labelling, 0 = none.
    # Off by default: the twin's people are uniform, so a slowly moving part shows as two rims
    # (module docstring) a whole part's width apart, which no small closing joins, and closing
    # only glues the forearm's specks onto the glove (measured: the centroid of a moving glove
    # 0.4–4.5 px from its truth at 320×240 with 0, 1.1–4.8 px with 3). A textured real person
    # breaks into specks that a closing of a few pixels does join.
    close_px: int = 0

    def __post_init__(self) -> None:
        if not 0 <= self.threshold < 255:
            raise ValueError(f"motion threshold {self.threshold}: expected 0 … 254")
        if self.min_pixels < 1:
            raise ValueError(f"motion min_pixels {self.min_pixels}: expected >= 1")
        if self.close_px < 0:
            raise ValueError(f"motion close_px {self.close_px}: expected >= 0")

    def scaled(self, shape: tuple[int, int]) -> tuple[int, int]:
        """(min_pixels, close_px) for an image of ``shape`` (H, W): the values above are for the
        paper's 160×120."""
        height, width = shape
        area = height * width / (160.0 * 120.0)
        return max(1, round(self.min_pixels * area)), round(self.close_px * height / 120.0)


class MovingRegion(NamedTuple):
    """The largest moving region of a differential mask."""

    centroid: tuple[float, float]  # (x, y) px: column, row
    bbox: tuple[int, int, int, int]  # (x, y, width, height) px
    pixels: int


def _check_frames(frames: tuple[npt.ArrayLike, ...]) -> list[Image]:
    images = [np.asarray(f) for f in frames]
    for i, image in enumerate(images):
        if image.dtype != np.uint8:
            raise ValueError(f"frame f{i} has dtype {image.dtype}: expected uint8")
        if not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 3)):
            raise ValueError(
                f"frame f{i} has shape {image.shape}: expected (H, W) grey or (H, W, 3) RGB"
            )
        if 0 in image.shape[:2]:
            raise ValueError(f"frame f{i} has shape {image.shape}: expected a non-empty image")
    shapes = {image.shape for image in images}
    if len(shapes) != 1:
        raise ValueError(
            f"frames have shapes {[image.shape for image in images]}: expected the same shape"
        )
    return images


def _changed(a: Image, b: Image, threshold: int) -> Mask:
    difference = cv2.absdiff(a, b)
    if difference.ndim == 3:  # any channel
        difference = difference.max(axis=2)
    changed: Mask = difference > threshold
    return changed


def differential_mask(
    f0: npt.ArrayLike, f1: npt.ArrayLike, f2: npt.ArrayLike, threshold: int = 30
) -> Mask:
    """``(|f1 − f0| > threshold) AND (|f2 − f1| > threshold)``, per pixel: what moved, where it is
    in ``f1``. Frames are ``uint8`` grey ``(H, W)`` or RGB ``(H, W, 3)``, all of one shape; on
    RGB a pixel differs when any channel does."""
    a, b, c = _check_frames((f0, f1, f2))
    if not 0 <= threshold < 255:
        raise ValueError(f"motion threshold {threshold}: expected 0 … 254")
    mask: Mask = _changed(b, a, threshold) & _changed(c, b, threshold)
    return mask


def moving_region(
    mask: npt.ArrayLike, min_pixels: int = 20, close_px: int = 0
) -> MovingRegion | None:
    """The largest 8-connected region of a motion mask, after a ``close_px`` square closing;
    ``None`` if it has fewer than ``min_pixels`` (of the mask itself, not of the closing)."""
    m = np.asarray(mask)
    if m.ndim != 2 or 0 in m.shape:
        raise ValueError(f"motion mask has shape {m.shape}: expected a non-empty (H, W) array")
    binary = (m != 0).astype(np.uint8)
    if not binary.any():
        return None
    joined = binary
    if close_px > 0:
        kernel = np.ones((close_px, close_px), np.uint8)
        joined = cv2.morphologyEx(binary, cv2.MORPH_CLOSE, kernel)
    count, labels, stats, _centroids = cv2.connectedComponentsWithStats(joined, connectivity=8)
    if count <= 1:
        return None
    # Size and centroid from the mask's own pixels in each region: the closing only groups them.
    own = np.bincount(labels[binary > 0], minlength=count)
    own[0] = 0
    best = int(np.argmax(own))
    if own[best] < min_pixels:
        return None
    vs, us = np.nonzero((labels == best) & (binary > 0))
    x, y, w, h = (int(v) for v in stats[best, :4])
    return MovingRegion((float(us.mean()), float(vs.mean())), (x, y, w, h), int(own[best]))


def extract_motion(
    f0: npt.ArrayLike, f1: npt.ArrayLike, f2: npt.ArrayLike, params: MotionParams | None = None
) -> MovingRegion | None:
    """:func:`differential_mask` then :func:`moving_region` with ``params`` scaled to the image
    size: the moving object of the middle frame, or ``None``."""
    p = params if params is not None else MotionParams()
    mask = differential_mask(f0, f1, f2, p.threshold)
    min_pixels, close_px = p.scaled((int(mask.shape[0]), int(mask.shape[1])))
    return moving_region(mask, min_pixels, close_px)
