"""SSGA-1: the steady-state GA that finds the gloved hand in a colour mask (seed 2004 §2.2).

A candidate is a star template (Fig. 4): 8 radii ``g0…g7`` at angles ``jπ/4`` around a centre
``O = (g8, g9)``, so its vertices are ``P_j = (g8 + g_j cos(jπ/4), g9 + g_j sin(jπ/4))`` with
``0 < g_j < g_max`` and the centre inside the image (Table 1: 10 genes). Fitness (eq. 2,
maximised) is ``f = C_target − η·C_other``: the glove-mask pixels inside the star minus η times
the other pixels inside it. Each steady-state step deletes the least fit (never the best), makes
children by elitist crossover (a random individual takes each gene from the best with the
crossover rate) and adaptive mutation (eq. 1)::

    g_j ← g_j + (α_j·(f_max − f_i)/(f_max − f_min) + β_j)·N(0, 1)

with the parent's fitness ``f_i``: the best parent's children move by ``β`` only, the worst's
by ``α + β``. Population 120, 300 evaluations per image, crossover rate 0.2, mutation rate 1.0
(Table 1).

Over a sequence of images the detector tracks: each image starts from the previous image's
population, whose worst part is first re-seeded around the previous best (and a few at glove
pixels, in case the hand jumped); the whole population is re-scored on the new image (the
mask changed, so the old fitness values mean nothing), then the 300 evaluations run. A fresh
detector, a new image size or a lost hand (the last image's best star held too few glove pixels)
starts from centres at random glove pixels instead.

Pixel rule and speed. A pixel is inside a star when its centre is (OpenCV's convention, ``u``
right, ``v`` down, integer coordinates at pixel centres). The fitness never rasterises a star:
for a simple polygon, the pixels inside on row ``v`` are ``Σ_e s_e · C(v, x_e(v))`` over the
edges ``e`` that cross the row, where ``x_e(v)`` is the crossing, ``s_e = ±1`` the edge's
direction (up or down) and ``C(v, x)`` the count of pixels left of ``x`` on that row. With
``C`` from the mask's integral image (computed once per image), each star costs one lookup per
edge and row it crosses (about twice its height, padded to the longest edge of the batch),
vectorised over a batch of stars; the count of *all* its in-image pixels uses the same rule
with ``C(v, x) = clip(⌈x⌉, 0, W)``.
It is exact: :func:`star_mask` rasterises by the same rule and the tests check both against it
and against ``cv2.fillPoly``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np
import numpy.typing as npt

from hubotd.perception.glove import GloveParams, glove_mask

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int32]
Mask = npt.NDArray[np.bool_]

#: Genes of one individual: 8 radii, then the centre (x, y).
GENES = 10
RADII = 8
_ANGLES = np.arange(RADII) * (math.pi / 4.0)
_COS = np.cos(_ANGLES)
_SIN = np.sin(_ANGLES)
#: Area of the regular 8-gon of circumradius 1 (2√2).
_OCTAGON_AREA = 2.0 * math.sqrt(2.0)
_NEXT = np.roll(np.arange(RADII), -1)  # edge j runs from vertex j to vertex j + 1 (mod 8)


@dataclass(frozen=True, slots=True)
class SSGA1Params:
    """SSGA-1's parameters: Table 1 where the paper gives them, chosen (with why) elsewhere.

    Lengths are fractions of the image **height**: the camera's focal length in pixels is
    ``0.5·H / tan(fov/2)``, so a glove's size in pixels scales with H and the same fractions
    behave the same at 160×120 (the paper's size) and 640×480.
    """

    population: int = 120  # Table 1: pn
    # Table 1: evaluations per image. Counted as children, like T in the IGA; the re-score of
    # the kept population on each new image (120 more, the mask changed) is on top.
    evaluations_per_image: int = 300
    crossover_rate: float = 0.2  # Table 1: per gene, the chance to take the best's
    mutation_rate: float = 1.0  # Table 1: per gene, the chance to be mutated by eq. 1
    # η of eq. 2. At η = 1 a rim pixel is worth covering only if the glove fills more than half
    # of what the star gains there, so the best star sits just inside the blob's ragged rim and
    # its pixel centroid leans away from the uncovered side; 0.7 lets it take the rim (a pixel
    # pays if 41 % of the gain is glove) without swelling over the background. Measured on
    # rendered gestures at 640×480 (8 strokes, 478 frames, 2 seeds): 99.2 % of the frames within
    # 3 px at η = 0.7, 97.7 % at 1.0, 93.5 % at 1.5 (all frames at 160×120 and 320×240).
    penalty: float = 0.7
    # g_max / H: the radius of a 9 cm glove 0.19 m in front of the 60° head camera (focal
    # length 0.87·H px); nearer than that the hand is in the gripper. 24 px at 160×120.
    max_radius: float = 0.2
    # Smallest radius (px, any image size): 0 < g_j is the paper's constraint, and below half
    # a pixel a radius covers no pixel centre but the centre's own row's.
    min_radius_px: float = 0.5
    # α of eq. 1 for the radii and the centre (/ H): 1.8 px at 160×120, 7 px at 640×480 for the
    # least fit parents' children. Large jumps are the seeds' job (below); the GA refines.
    # Twice this (0.03) left 97.9 % of the 640×480 gesture frames within 3 px, worst 6.3 px.
    radius_scale: float = 0.015
    centre_scale: float = 0.015
    # β of eq. 1 (/ H): the best parent's children still move ~0.4 % of H (0.5 px at 160×120):
    # the sub-pixel refinement that a 3 px accuracy at 640×480 needs.
    radius_offset: float = 0.004
    centre_offset: float = 0.004
    # Children per steady-state step, bred and evaluated in one batch: numpy's per-call cost
    # (~30 array operations a fitness call, ~40–90 µs for a few stars) dominates, so one child
    # per step would take ~20 ms an image. 30 of 120 is still a quarter of the population per
    # step (delete least fitness, not a generation) and 300 evaluations are 10 steps; measured
    # against 20 per step: the same accuracy (all frames within 3 px at 160×120 and 320×240,
    # 99.2 vs 98.5 % at 640×480) in 1.9 instead of 2.4 ms an image at 160×120.
    children_per_step: int = 30
    # Tracking: the worst quarter of the previous image's population is replaced by stars
    # around its best before the re-score, so that the search starts where the hand was; ...
    reseed_fraction: float = 0.25
    # ... their centres spread by 0.06·H (7 px at 160×120; radii by α): a brisk gesture, 0.5 m/s
    # at 0.5 m, moves the hand ~5 px between frames 50 ms apart at 160×120; ...
    reseed_spread: float = 0.06
    # ... and 10 % start at random glove pixels as regular stars of the best's area, so a hand
    # that moved further (a dropped frame, a head turn) is found again in the same image: a
    # glove moved between two still offers was found within 3 px in the first image after the
    # move 99 / 93 / 75 % of the time at 160×120 / 320×240 / 640×480 (150 moves each), and
    # 20 / 18 / 12 % without these seeds.
    mask_seed_fraction: float = 0.1
    # Fresh start (or a lost hand): centres at random glove pixels. The mask is there anyway,
    # and a 10 px glove covers ~2 % of a 160×120 image, so centres spread uniformly would put
    # ~3 of 120 on it and spend the 300 evaluations finding it rather than fitting it. The
    # stars are regular (a blob is round far more often than spiky), of radii uniform up to
    # initial_radius·g_max. Measured on 30 still offers per size (fresh detector, one image,
    # 4 seeds each): 100 / 100 / 95 % within 3 px at 160×120 / 320×240 / 640×480; radii drawn
    # independently up to g_max/2 instead: 99 / 83 / 52 %.
    initial_radius: float = 1.0
    # "Found" when the best star holds at least this fraction of the image in glove pixels:
    # 3e-4 is 6 px at 160×120, a 9 cm glove ~3.4 m away (farther than any interaction
    # distance), and above the odd stray pixel of an otherwise empty mask.
    min_target_fraction: float = 3e-4

    def __post_init__(self) -> None:
        if self.population < 2:
            raise ValueError(f"SSGA-1 population {self.population}: expected >= 2")
        if self.evaluations_per_image < 0:
            raise ValueError(
                f"SSGA-1 evaluations_per_image {self.evaluations_per_image}: expected >= 0"
            )
        if not 1 <= self.children_per_step < self.population:
            raise ValueError(
                f"SSGA-1 children_per_step {self.children_per_step}: "
                "expected 1 … population − 1 (the best is never deleted)"
            )
        for name in ("crossover_rate", "mutation_rate", "reseed_fraction", "mask_seed_fraction"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"SSGA-1 {name} {value}: expected 0 … 1")
        if self.reseed_fraction + self.mask_seed_fraction >= 1.0:
            raise ValueError(
                "SSGA-1 reseed_fraction + mask_seed_fraction must be < 1 (the best is kept)"
            )
        if self.penalty < 0.0:
            raise ValueError(f"SSGA-1 penalty η {self.penalty}: expected >= 0")
        if not 0.0 < self.max_radius <= 1.0:
            raise ValueError(f"SSGA-1 max_radius {self.max_radius}: expected 0 < g_max/H <= 1")
        if not 0.0 < self.initial_radius <= 1.0:
            raise ValueError(f"SSGA-1 initial_radius {self.initial_radius}: expected 0 … 1")
        if self.min_radius_px <= 0.0:
            raise ValueError(f"SSGA-1 min_radius_px {self.min_radius_px}: expected > 0")
        for name in (
            "radius_scale",
            "centre_scale",
            "radius_offset",
            "centre_offset",
            "reseed_spread",
            "min_target_fraction",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"SSGA-1 {name} {value}: expected a finite value >= 0")


@dataclass(frozen=True, slots=True, eq=False)
class Detection:
    """The best star of one image.

    ``centre`` is the hand's position: the centroid of the glove pixels inside the best star
    (the star's own centre ``template_centre`` is free to sit anywhere inside the blob as long
    as the radii make up for it, so it is a poorer estimate); it is the template centre when
    the star holds no glove pixel. Pixel coordinates: ``x`` = column ``u``, ``y`` = row ``v``.
    """

    centre: tuple[float, float]
    template_centre: tuple[float, float]
    radii: FloatArray = field(repr=False)  # (8,) px, at angles jπ/4 from the +x (u) axis
    fitness: float  # eq. 2
    target_pixels: int  # C_target
    other_pixels: int  # C_other
    found: bool  # target_pixels >= the configured minimum


# Star geometry and the fast fitness -----------------------------------------------------------


def mask_integral(mask: npt.ArrayLike) -> IntArray:
    """The integral image ``(H + 1, W + 1)`` of a 2-D mask: ``[v, k]`` = mask pixels in rows
    ``< v`` and columns ``< k``. OpenCV's ``cv2.integral``: ~40 µs at 640×480, where a numpy
    row-wise ``cumsum`` takes ~1.2 ms (the whole SSGA-1 budget of an image is ~10 ms)."""
    m = check_mask(mask)
    integral = cv2.integral(np.ascontiguousarray(m).view(np.uint8), sdepth=cv2.CV_32S)
    out: IntArray = np.asarray(integral, dtype=np.int32)
    return out


def star_vertices(genes: npt.ArrayLike) -> FloatArray:
    """Vertices ``(N, 8, 2)`` (x, y) of stars ``(N, 10)`` (or one star ``(10,)`` → ``(8, 2)``)."""
    g = np.asarray(genes, dtype=np.float64)
    single = g.ndim == 1
    g2 = g.reshape(-1, GENES)
    x = g2[:, 8:9] + g2[:, :RADII] * _COS
    y = g2[:, 9:10] + g2[:, :RADII] * _SIN
    vertices = np.stack([x, y], axis=-1)
    out: FloatArray = vertices[0] if single else vertices
    return out


def star_pixel_counts(genes: npt.ArrayLike, integral: IntArray) -> tuple[IntArray, IntArray]:
    """Per star ``(N, 10)``: (mask pixels inside it, image pixels inside it), from
    :func:`mask_integral` of the mask; exact under the pixel-centre rule (module docstring)."""
    g = np.asarray(genes, dtype=np.float64).reshape(-1, GENES)
    height, stride = integral.shape[0] - 1, integral.shape[1]  # stride = W + 1
    radii = g[:, :RADII]
    x = g[:, 8:9] + radii * _COS  # (N, 8) vertex j
    y = g[:, 9:10] + radii * _SIN
    xn, yn = x[:, _NEXT], y[:, _NEXT]  # vertex j + 1: edge j is (x, y) → (xn, yn)
    dy = yn - y
    # Rows whose centres the edge crosses, half-open [min y, max y): a vertex row is counted
    # by exactly one of its two edges, and horizontal edges by none. Outside the image: none.
    # (ufuncs, not np.clip: its Python wrapper costs more than the arithmetic at this size.)
    first = np.minimum(np.maximum(np.ceil(np.minimum(y, yn)), 0.0), height).astype(np.intp)
    stop = np.minimum(np.maximum(np.ceil(np.maximum(y, yn)), 0.0), height).astype(np.intp)
    rows = stop - first
    span = int(rows.max())
    if span == 0:
        zero = np.zeros(g.shape[0], dtype=np.int32)
        return zero, zero.copy()
    # Angles grow from +x toward +y (down the image), so the star's boundary runs down (dy > 0)
    # where it is a right boundary (+C) and up where it is a left one (−C).
    sign = np.sign(dy).astype(np.intp)
    # Horizontal edges cross no row (rows = 0, weight 0); any finite slope will do for them.
    slope = (xn - x) / np.where(dy == 0.0, 1.0, dy)
    intercept = x - y * slope  # the edge's x at row 0
    t = np.arange(span, dtype=np.intp)
    v = first[..., None] + t  # (N, 8, span): the rows each edge crosses, padded to span
    weight = np.where(t < rows[..., None], sign[..., None], 0)
    xe = intercept[..., None] + v * slope[..., None]
    # Pixels u < x are u < ⌈x⌉: the count up to column ⌈x⌉, clipped to the image; row v's
    # count is the difference of the integral image's rows v + 1 and v. Padding rows past the
    # image are clamped to its last row only to stay in bounds (their weight is 0).
    k = np.minimum(np.maximum(np.ceil(xe), 0.0), stride - 1).astype(np.intp)
    np.minimum(v, height - 1, out=v)
    index = v * stride + k
    flat = integral.ravel()
    counts = flat[index + stride] - flat[index]
    target = np.einsum("nek,nek->n", counts, weight)
    total = np.einsum("nek,nek->n", k, weight)
    return target.astype(np.int32), total.astype(np.int32)


def star_mask(genes: npt.ArrayLike, shape: tuple[int, int]) -> Mask:
    """The pixels ``(H, W)`` whose centres are inside one star ``(10,)``: the even-odd rule on
    pixel centres with the same half-open row rule as :func:`star_pixel_counts` (its exact
    reference; rasterising is what the fitness avoids)."""
    height, width = shape
    vertices = star_vertices(np.asarray(genes, dtype=np.float64).reshape(GENES))
    x, y = vertices[:, 0], vertices[:, 1]
    xn, yn = x[_NEXT], y[_NEXT]
    v = np.arange(height, dtype=np.float64)[:, None, None]
    u = np.arange(width, dtype=np.float64)[None, :, None]
    crosses = (np.minimum(y, yn) <= v) & (v < np.maximum(y, yn))  # (H, 1, 8)
    dy = yn - y
    slope = np.divide(xn - x, dy, out=np.zeros_like(dy), where=dy != 0)
    xe = x + (v - y) * slope  # (H, 1, 8)
    inside: Mask = (np.count_nonzero(crosses & (u < xe), axis=2) % 2) == 1
    return inside


# The detector -------------------------------------------------------------------------------


def check_mask(mask: npt.ArrayLike) -> Mask:
    """``mask`` as a 2-D bool array (nonzero = glove); ValueError naming what is wrong."""
    m = np.asarray(mask)
    if m.ndim != 2:
        raise ValueError(f"mask has shape {m.shape}: expected a 2-D (H, W) array")
    if m.shape[0] == 0 or m.shape[1] == 0:
        raise ValueError(f"mask has shape {m.shape}: expected a non-empty image")
    if m.dtype == np.bool_:
        return m
    if not np.issubdtype(m.dtype, np.integer):
        raise ValueError(f"mask has dtype {m.dtype}: expected bool or integers (nonzero = glove)")
    out: Mask = m != 0
    return out


class HandDetector:
    """SSGA-1 over a sequence of glove masks: call :meth:`detect` once per image."""

    def __init__(self, params: SSGA1Params, rng: np.random.Generator) -> None:
        self.params = params
        self.rng = rng
        self.population: FloatArray = np.empty((0, GENES))
        self.fitness: FloatArray = np.empty(0)
        self.evaluations = 0  # children evaluated in the last detect() (re-score not counted)
        self._targets: IntArray = np.empty(0, dtype=np.int32)
        self._others: IntArray = np.empty(0, dtype=np.int32)
        self._shape: tuple[int, int] | None = None
        self._tracking = False
        self._last: Detection | None = None

    def reset(self) -> None:
        """Forget the population: the next image starts fresh."""
        self.population = np.empty((0, GENES))
        self.fitness = np.empty(0)
        self._shape = None
        self._tracking = False
        self._last = None

    @property
    def tracking(self) -> bool:
        """Whether the next image starts from this image's population (the hand was found)."""
        return self._tracking

    def detect(self, mask: npt.ArrayLike) -> Detection:
        """Find the glove in one mask ``(H, W)`` (bool, or integers with nonzero = glove)."""
        m = check_mask(mask)
        p = self.params
        shape = (int(m.shape[0]), int(m.shape[1]))
        integral = mask_integral(m)
        self._set_scales(shape)
        if self._tracking and self._shape == shape:
            self._reseed(m)
        else:
            self._initialise(m)
        self._shape = shape
        self._score_all(integral)
        todo = p.evaluations_per_image
        self.evaluations = 0
        while todo > 0:
            k = min(p.children_per_step, todo)
            self._step(k, integral)
            todo -= k
        detection = self._detection(m)
        self._tracking = detection.found
        self._last = detection
        return detection

    def best(self) -> FloatArray:
        """The fittest star's genes ``(10,)``."""
        if self.fitness.size == 0:
            raise RuntimeError("HandDetector: no image seen yet")
        genes: FloatArray = self.population[int(np.argmax(self.fitness))].copy()
        return genes

    # ------------------------------------------------------------------ internals

    def _set_scales(self, shape: tuple[int, int]) -> None:
        p = self.params
        height, width = shape
        self._height, self._width = height, width
        self._g_max = max(p.max_radius * height, 2.0 * p.min_radius_px)
        self._lower = np.array([p.min_radius_px] * RADII + [0.0, 0.0])
        self._upper = np.array([self._g_max] * RADII + [width - 1.0, height - 1.0])
        self._alpha = np.array([p.radius_scale * height] * RADII + [p.centre_scale * height] * 2)
        self._beta = np.array([p.radius_offset * height] * RADII + [p.centre_offset * height] * 2)
        self._min_target = max(1, math.ceil(p.min_target_fraction * height * width))

    def _centres_on(self, mask: Mask, n: int) -> FloatArray:
        """``n`` centres (x, y) at random glove pixels, or uniform over the image if none."""
        on = np.flatnonzero(mask)
        if on.size == 0:
            return self.rng.uniform((0.0, 0.0), (self._width - 1.0, self._height - 1.0), (n, 2))
        pick = on[self.rng.integers(on.size, size=n)]
        # Within the pixel, so that two picks of one pixel are still two candidates.
        jitter = self.rng.uniform(-0.5, 0.5, size=(n, 2))
        return np.column_stack([pick % self._width, pick // self._width]) + jitter

    def _initialise(self, mask: Mask) -> None:
        p = self.params
        n = p.population
        size = self.rng.uniform(p.min_radius_px, p.initial_radius * self._g_max, (n, 1))
        radii = np.repeat(size, RADII, axis=1)
        self.population = self._clip(np.hstack([radii, self._centres_on(mask, n)]))

    def _reseed(self, mask: Mask) -> None:
        p = self.params
        n = p.population
        last = self._last
        assert last is not None
        order = np.argsort(self.fitness, kind="stable")  # ascending: the worst first
        best = self.population[order[-1]]
        near = round(p.reseed_fraction * n)
        jump = round(p.mask_seed_fraction * n)
        if near:
            noise = self.rng.standard_normal((near, GENES))
            noise[:, :RADII] *= self._alpha[:RADII]
            noise[:, RADII:] *= p.reseed_spread * self._height
            self.population[order[:near]] = best + noise
        if jump:
            # Regular stars of the best's area: the best's own radii fit the blob only as seen
            # from the best's centre.
            radius = math.sqrt((last.target_pixels + last.other_pixels) / _OCTAGON_AREA)
            seeded = np.empty((jump, GENES))
            seeded[:, :RADII] = max(radius, p.min_radius_px)
            seeded[:, RADII:] = self._centres_on(mask, jump)
            self.population[order[near : near + jump]] = seeded
        self.population = self._clip(self.population)

    def _evaluate(
        self, genes: FloatArray, integral: IntArray
    ) -> tuple[FloatArray, IntArray, IntArray]:
        target, total = star_pixel_counts(genes, integral)
        other = total - target
        fitness = target - self.params.penalty * other
        return fitness.astype(np.float64), target, other

    def _score_all(self, integral: IntArray) -> None:
        self.fitness, self._targets, self._others = self._evaluate(self.population, integral)

    def _step(self, k: int, integral: IntArray) -> None:
        """One steady-state step: delete the k least fit, breed k children, insert them."""
        p = self.params
        order = np.argsort(self.fitness, kind="stable")  # ascending: order[-1] is the best
        worst = order[:k]  # k < population: the best survives
        survivors = order[k:]
        parents = survivors[self.rng.integers(survivors.size, size=k)]
        best = self.population[order[-1]]

        # Elitist crossover: each gene from the best with the crossover rate, else the parent's.
        take = self.rng.random((k, GENES)) < p.crossover_rate
        children = np.where(take, best, self.population[parents])

        # Adaptive mutation (eq. 1), maximising: the parent's distance below f_max sets σ.
        f_max, f_min = float(self.fitness[order[-1]]), float(self.fitness[order[0]])
        spread = f_max - f_min
        relative = (f_max - self.fitness[parents]) / spread if spread > 0.0 else np.zeros(k)
        sigma = self._alpha * relative[:, None] + self._beta
        step = sigma * self.rng.standard_normal((k, GENES))
        if p.mutation_rate < 1.0:
            step *= self.rng.random((k, GENES)) < p.mutation_rate
        children = self._clip(children + step)

        fitness, targets, others = self._evaluate(children, integral)
        self.population[worst] = children
        self.fitness[worst] = fitness
        self._targets[worst] = targets
        self._others[worst] = others
        self.evaluations += k

    def _clip(self, genes: FloatArray) -> FloatArray:
        clipped: FloatArray = np.clip(genes, self._lower, self._upper)
        return clipped

    def _detection(self, mask: Mask) -> Detection:
        i = int(np.argmax(self.fitness))
        genes = self.population[i]
        target = int(self._targets[i])
        template = (float(genes[8]), float(genes[9]))
        centre = template
        if target > 0:
            centre = _centroid_inside(genes, mask)
        return Detection(
            centre=centre,
            template_centre=template,
            radii=genes[:RADII].copy(),
            fitness=float(self.fitness[i]),
            target_pixels=target,
            other_pixels=int(self._others[i]),
            found=target >= self._min_target,
        )


def _centroid_inside(genes: FloatArray, mask: Mask) -> tuple[float, float]:
    """Centroid (x, y) of the mask pixels inside one star: rasterised in its bounding box only
    (once per image, for the best star; a few hundred pixels)."""
    height, width = mask.shape
    vertices = star_vertices(genes)
    u0 = max(math.floor(vertices[:, 0].min()), 0)
    u1 = min(math.ceil(vertices[:, 0].max()) + 1, width)
    v0 = max(math.floor(vertices[:, 1].min()), 0)
    v1 = min(math.ceil(vertices[:, 1].max()) + 1, height)
    local = genes.copy()
    local[8] -= u0
    local[9] -= v0
    inside = star_mask(local, (v1 - v0, u1 - u0)) & mask[v0:v1, u0:u1]
    vs, us = np.nonzero(inside)
    if us.size == 0:
        return float(genes[8]), float(genes[9])
    return float(us.mean() + u0), float(vs.mean() + v0)


def detect_hand(
    rgb: npt.ArrayLike, detector: HandDetector, glove_params: GloveParams | None = None
) -> Detection:
    """HSV threshold (:func:`~hubotd.perception.glove.glove_mask`) then SSGA-1 on one RGB
    ``uint8`` image ``(H, W, 3)``."""
    return detector.detect(glove_mask(rgb, glove_params))


__all__ = [
    "Detection",
    "HandDetector",
    "SSGA1Params",
    "check_mask",
    "detect_hand",
    "mask_integral",
    "star_mask",
    "star_pixel_counts",
    "star_vertices",
]
