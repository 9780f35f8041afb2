"""The blue glove's colour mask: the HSV threshold the imitation paper runs before SSGA-1.

Seed 2004 §2.1: the person wears a blue glove; the camera image is converted to HSV and the
glove's colour is extracted by thresholds. :func:`glove_mask` does exactly that with OpenCV
(``cv2.cvtColor`` then ``cv2.inRange``) and hands SSGA-1 (:mod:`hubotd.perception.ssga1`) a
boolean mask. Bounds are in OpenCV's scale: H 0–179 (degrees / 2), S and V 0–255.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

Rgb = npt.NDArray[np.uint8]
Mask = npt.NDArray[np.bool_]

HSV_MAX = (179, 255, 255)


@dataclass(frozen=True, slots=True)
class GloveParams:
    """Inclusive HSV bounds of the glove's colour (OpenCV scale).

    The twin's glove is ``GLOVE_RGBA = (0.1, 0.2, 0.9)``: hue 232.5° (OpenCV 116), saturation
    0.89 (227). Measured on TinyRenderer frames at 320×240 over seven head poses with a standing
    and a seated person in view (the lighting only scales V and slightly desaturates the
    highlight), every glove pixel reads H 116, S 227–229, V 137–227. Everything else in the
    scene, same frames:

    - floor (pybullet's checker plane): its blue squares reach H 108 but never S > 71;
    - people.py colours: shirt H 6, skin H 11–12, chair H 15 (S up to 173), trousers grey;
    - the robot: orange H 15, white/grey/black parts S small wherever their hue is blue-ish.

    So S is what separates the glove from the floor (S >= 100: ~30 above the floor's most
    saturated pixel, ~130 below the glove's least, room for JPEG colour bleeding at the
    glove's rim and a real camera's white balance), and H is what separates it from the warm
    colours (116 ± 14: 28° of hue either way, far from the skin/shirt/chair hues at 6–15).
    V >= 50 keeps a glove in shadow (the darkest rendered glove pixel is V 137) while
    dropping near-black pixels, whose hue is noise.
    """

    lower: tuple[int, int, int] = (102, 100, 50)
    upper: tuple[int, int, int] = (130, 255, 255)

    def __post_init__(self) -> None:
        for name in ("lower", "upper"):
            bound = getattr(self, name)
            if len(bound) != 3 or any(
                not isinstance(v, int | np.integer) or not 0 <= v <= m
                for v, m in zip(bound, HSV_MAX, strict=False)
            ):
                raise ValueError(
                    f"glove HSV {name} {bound!r}: expected three integers H 0-179, S 0-255, "
                    "V 0-255 (OpenCV's scale)"
                )
        if any(lo > hi for lo, hi in zip(self.lower, self.upper, strict=True)):
            raise ValueError(
                f"glove HSV bounds lower {self.lower} > upper {self.upper} in some channel"
            )


def check_rgb(rgb: npt.ArrayLike, what: str = "image") -> Rgb:
    """``rgb`` as an ``(H, W, 3)`` uint8 array; ValueError naming what is wrong otherwise."""
    image = np.asarray(rgb)
    if image.dtype != np.uint8:
        raise ValueError(f"{what} has dtype {image.dtype}: expected uint8 RGB (H, W, 3)")
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"{what} has shape {image.shape}: expected (H, W, 3) uint8 RGB")
    if image.shape[0] == 0 or image.shape[1] == 0:
        raise ValueError(f"{what} has shape {image.shape}: expected a non-empty image")
    return image


def glove_mask(rgb: npt.ArrayLike, params: GloveParams | None = None) -> Mask:
    """Boolean ``(H, W)`` mask of the pixels of an RGB ``uint8`` image within the glove's HSV
    bounds."""
    image = check_rgb(rgb)
    p = params if params is not None else GloveParams()
    # Frames are RGB everywhere in hubotd (sources.py), so RGB2HSV, not OpenCV's BGR default.
    hsv = cv2.cvtColor(image, cv2.COLOR_RGB2HSV)
    inside = cv2.inRange(hsv, np.array(p.lower, np.uint8), np.array(p.upper, np.uint8))
    # inRange writes 0/255 bytes; a bool *view* of 255 is not a canonical True, so compare.
    mask: Mask = np.asarray(inside) > 0
    return mask
