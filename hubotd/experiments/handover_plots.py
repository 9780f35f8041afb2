"""PNG figures of the hand-to-hand experiment, after the seed paper's §3 (Kubota 2005, Figs 7–16).

``hubotd experiment handover`` runs the paper's experiment (SOM + one fuzzy state-value function
per unit + IGA, against a scoring person) and calls these functions to draw its figures:

* :func:`plot_som` — Figs 7–8: the SOM's reference vectors before and after training, in three
  views, with the grid's face-adjacent units joined, each trained unit's index written next to
  it, the trained-on targets behind them, and the spread of both (did the map contract?).
* :func:`plot_unit_history` — Fig. 10: the unit selected by the SOM at each trial.
* :func:`plot_unit_distance` — Fig. 11: the distance of one unit's reference vector to each of
  its grid neighbours over the trials (:func:`fig11_unit` picks the unit).
* :func:`plot_unit_scores` — Fig. 12: the human scores of the most used unit's evaluations.
* :func:`plot_fsvf_boxes` — Fig. 13: one unit's FSVF as boxes sized by goodness, with the best
  trajectory's hand path, in 3-D and three projections.
* :func:`plot_fsvf_over_time` — Fig. 13d here (not the paper's 13d, its snapshots of the robot):
  snapshots of one unit's FSVF at about 10, 40, 70 and 100 % of its trials.
* :func:`plot_blocks` — Figs 14–15: average score and evaluations-until-best per block of
  trials, one line per run (multiple FSVFs against a single FSVF), scores on a fixed 0–9 axis.
* :func:`plot_single_fsvf` — Fig. 16: the single-FSVF comparison's one FSVF with the best hand
  paths of its last trials over it, and those trials' scores (the paper's Fig. 16 is only the
  scores).

Every ``plot_*`` function writes one PNG to the ``path`` it is given (creating its parent
directory) and closes its figure, so a long run can draw many without memory growing. It returns
that figure, closed: its axes and artists can still be read (the tests check what is drawn
against the data given) and the callers may ignore it. Units are numbered from 0 in the code
(C order over the grid, as :func:`grid_edges`). Figs 10, 12 and 13 show them from 1, as the
paper counts them; Fig. 8 writes the code's index (from 0) next to each unit, and Fig. 11 gives
both; every figure says which. Robot frame: x forward, y left, z up, in metres. Scores are
the human's 0 (excellent) … 9.

The Agg backend is selected at import: the figures are files, never windows.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
from numpy.typing import NDArray

matplotlib.use("Agg")

import matplotlib.pyplot as plt
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection, PatchCollection
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle
from matplotlib.ticker import MaxNLocator

FloatArray = NDArray[np.float64]

#: Resolution of every PNG.
DPI = 110

_AXIS_NAMES = ("x", "y", "z")

#: The three 2-D views of Figs 7–8 and 13, as (horizontal, vertical) axis indices.
_TOP = (0, 1)  # x–y, seen from above
_SIDE = (0, 2)  # x–z, seen from the robot's right
_FRONT = (1, 2)  # y–z, seen from in front of the robot
_VIEW_TITLES = {_TOP: "top (x–y)", _SIDE: "side (x–z)", _FRONT: "front (y–z)"}

#: Highest human score (0 is excellent); an FSVF's weights estimate score / 10.
MAX_SCORE = 9


# ---------------------------------------------------------------------- helpers


def _save(fig: Figure, path: Path) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI)


def _points(a: np.ndarray, name: str) -> FloatArray:
    """``a`` as an (N, 3) float array, or a ValueError naming ``name``."""
    p = np.asarray(a, dtype=np.float64)
    if p.ndim == 1 and p.shape[0] == 3:
        p = p.reshape(1, 3)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"{name}: shape {p.shape}, expected (N, 3) for x, y, z")
    return p


def _limits(values: Sequence[FloatArray], pad_fraction: float = 0.08) -> tuple[float, float]:
    """A padded (low, high) covering every finite value (a unit span when there are none)."""
    finite = [v[np.isfinite(v)] for v in values]
    finite = [v for v in finite if v.size]
    if not finite:
        return 0.0, 1.0
    lo = float(min(np.min(v) for v in finite))
    hi = float(max(np.max(v) for v in finite))
    span = hi - lo
    pad = pad_fraction * span if span > 0.0 else 0.05
    return lo - pad, hi + pad


def _label_axes(ax: Axes, view: tuple[int, int]) -> None:
    ax.set_xlabel(f"{_AXIS_NAMES[view[0]]} (m)")
    ax.set_ylabel(f"{_AXIS_NAMES[view[1]]} (m)")


def grid_edges(grid_shape: tuple[int, int, int]) -> list[tuple[int, int]]:
    """Pairs (i, j), i < j, of units sharing a face on the grid (grid distance 1), C order."""
    n = int(np.prod(grid_shape))
    coords = np.stack(np.unravel_index(np.arange(n), grid_shape), axis=1)
    dist = np.sum(np.abs(coords[:, None, :] - coords[None, :, :]), axis=2)
    i, j = np.nonzero(np.triu(dist == 1))
    return [(int(a), int(b)) for a, b in zip(i, j, strict=True)]


def grid_neighbours(grid_shape: tuple[int, int, int], unit: int) -> list[int]:
    """The units sharing a face with ``unit`` on the grid (code indices from 0), ascending."""
    n = int(np.prod(grid_shape))
    if not 0 <= unit < n:
        raise ValueError(f"unit {unit}: the grid {grid_shape} has units 0…{n - 1}")
    return sorted(b if a == unit else a for a, b in grid_edges(grid_shape) if unit in (a, b))


#: Fig. 11's unit as the code indexes it: the paper's "ninth output unit", counted from 1. On the
#: paper's 3×4×3 grid in C order its face neighbours counted from 1 are 6, 8, 12 and 21; the paper
#: names 6, 8, 11 and 21 (four, with 6, 8 and 21 among them), so it counts from 1 in (nearly)
#: this order. Index 9, the reading "from 0", has only three neighbours: indices 6, 10 and 21.
FIG11_UNIT = 8


def fig11_unit(grid_shape: tuple[int, int, int], units: Sequence[int]) -> tuple[int, str] | None:
    """Fig. 11's unit and why it was chosen, or None when no unit of the grid has a neighbour.

    :data:`FIG11_UNIT` (the paper's unit 9) when the grid has it; otherwise the most selected of
    ``units`` (the trials' units) that has a neighbour, the lowest index on a tie, and with no
    such trial the first unit that has one.
    """
    n = int(np.prod(grid_shape))
    if n > FIG11_UNIT and grid_neighbours(grid_shape, FIG11_UNIT):
        return FIG11_UNIT, "the paper's unit 9"
    used = np.asarray([u for u in units if 0 <= u < n], dtype=np.int64)
    counts = np.bincount(used, minlength=n)
    connected = [u for u in range(n) if grid_neighbours(grid_shape, u)]
    if not connected:
        return None
    if counts[connected].max() > 0:
        best = max(connected, key=lambda u: (int(counts[u]), -u))
        why = f"the grid has no unit 9 (counted from 1): the most selected, {counts[best]} trials"
        return best, why
    return connected[0], "the grid has no unit 9 (counted from 1) and no trial used a unit"


def spread_cm(points: np.ndarray) -> FloatArray:
    """Per-axis standard deviation (x, y, z) of ``points`` (N, 3) m, in cm (0 for one point)."""
    p = _points(points, "points")
    out: FloatArray = 100.0 * np.std(p, axis=0)
    return out


def snapshot_indices(n: int, fractions: Sequence[float] = (0.1, 0.4, 0.7, 1.0)) -> list[int]:
    """Indices (from 0, ascending, distinct) of the items after ``fractions`` of ``n`` items.

    The item after fraction f is the ⌈f·n⌉-th (at least the first): with n = 300, fractions
    0.1 … 1.0 give 29, 119, 209 and 299; with n = 2 they give 0 and 1.
    """
    if n < 1:
        return []
    picked = {min(n, max(1, math.ceil(f * n - 1e-9))) - 1 for f in fractions}
    return sorted(picked)


def goodness(
    weights: np.ndarray, relative_to: float | None = None, span: float | None = None
) -> FloatArray:
    """Goodness of rule singletons, 0 … 1.

    Without ``relative_to`` (an FSVF learned towards S/10, the paper): 1 at score 0
    (excellent), 0 at score 9 or worse, ``clip(1 − w / 0.9)``. With it (an FSVF learned against
    the unit's baseline, whose weights are ``relative_to + (S − b)/10``): 0.5 is "as usual",
    and the scale is stretched to the largest learned difference (``span``, by default that of
    ``weights``): 1 the best, 0 the worst place learned. Its contrasts are a few hundredths,
    invisible on the absolute scale.
    """
    w = np.asarray(weights, dtype=np.float64)
    if relative_to is None:
        g: FloatArray = np.clip(1.0 - w / (MAX_SCORE / 10.0), 0.0, 1.0)
        return g
    d = w - relative_to
    half = span if span is not None else float(np.max(np.abs(d), initial=0.0))
    rel: FloatArray = np.clip(0.5 - d / (2.0 * max(half, 1e-9)), 0.0, 1.0)
    return rel


def goodness_label(relative_to: float | None, span: float | None = None) -> str:
    """The colour bar's words for :func:`goodness` on that scale."""
    if relative_to is None:
        return "goodness 1 − w/0.9 (box side ∝ goodness)"
    return (
        "goodness vs the usual score: 0.5 as usual, 1 / 0 best / worst "
        f"(w {relative_to:g} ∓ {span or 0:.3f})"
    )


def running_mean(values: Sequence[float], window: int = 10) -> FloatArray:
    """Trailing mean over the last ``window`` values (fewer at the start)."""
    v = np.asarray(values, dtype=np.float64)
    if v.size == 0:
        return v
    c = np.concatenate([[0.0], np.cumsum(v)])
    idx = np.arange(1, v.size + 1)
    start = np.maximum(idx - window, 0)
    out: FloatArray = (c[idx] - c[start]) / (idx - start)
    return out


# ---------------------------------------------------------------------- Figs 7–8


def plot_som(
    path: Path,
    before: np.ndarray,
    after: np.ndarray,
    grid_shape: tuple[int, int, int],
    targets: np.ndarray,
    labels: Sequence[str],
) -> Figure:
    """Figs 7–8: the SOM's reference vectors before (top row) and after (bottom) training.

    Columns are the top (x–y), side (x–z) and front (y–z) views. Each unit's reference vector
    is a dot and face-adjacent units on the grid are joined; the targets the map was trained on
    are faint markers behind, coloured by their label (e.g. "standing", "seated"). All six
    panels of a view share limits, with equal aspect, so the rows compare directly.

    In the "after" row each unit's index is written next to it, from 0 as the code numbers the
    units (C order over the grid; the paper counts from 1). Every panel states the spread
    (standard deviation, cm) of its row's reference vectors and of the targets along its two
    axes, and the caption all three axes with their ratio after/targets: a map that contracted
    spreads clearly less than the targets it was trained on.
    """
    n_units = int(np.prod(grid_shape))
    maps = {
        "before training": _points(before, "SOM before"),
        "after training": _points(after, "SOM after"),
    }
    for name, ref in maps.items():
        if ref.shape[0] != n_units:
            raise ValueError(
                f"SOM {name}: {ref.shape[0]} reference vectors, grid {grid_shape} has {n_units}"
            )
    q = np.asarray(targets, dtype=np.float64).reshape(-1, 3)
    if len(labels) != q.shape[0]:
        raise ValueError(f"SOM targets: {q.shape[0]} targets but {len(labels)} labels")
    label_order = list(dict.fromkeys(labels))
    label_arr = np.asarray(list(labels), dtype=object)
    colours = plt.get_cmap("tab10")
    edges = grid_edges(grid_shape)
    views = (_TOP, _SIDE, _FRONT)
    spreads = {name: spread_cm(ref) for name, ref in maps.items()}
    spreads["targets"] = spread_cm(q) if q.shape[0] else np.full(3, np.nan)

    fig, axes = plt.subplots(2, 3, figsize=(13.5, 9.4), squeeze=False)
    try:
        every = [*maps.values(), q]
        for col, view in enumerate(views):
            xlim = _limits([p[:, view[0]] for p in every])
            ylim = _limits([p[:, view[1]] for p in every])
            for row, (name, ref) in enumerate(maps.items()):
                ax = axes[row][col]
                for k, lab in enumerate(label_order):
                    sel = q[label_arr == lab]
                    ax.scatter(
                        sel[:, view[0]],
                        sel[:, view[1]],
                        s=9,
                        alpha=0.3,
                        color=colours(k % 10),
                        linewidths=0,
                        label=(f"targets: {lab}" if lab else "targets")
                        if row == 0 and col == 0
                        else None,
                        zorder=1,
                    )
                segs = [ref[[a, b]][:, list(view)] for a, b in edges]
                ax.add_collection(
                    LineCollection(segs, colors="0.35", linewidths=0.8, zorder=2),
                    autolim=False,
                )
                ax.scatter(
                    ref[:, view[0]],
                    ref[:, view[1]],
                    s=22,
                    color="black",
                    zorder=3,
                    label="reference vectors" if row == 0 and col == 0 else None,
                )
                if row == 1:  # the trained map: each unit's index (from 0, as the code)
                    for u in range(n_units):
                        ax.annotate(
                            str(u),
                            (ref[u, view[0]], ref[u, view[1]]),
                            xytext=(2.5, 2.5),
                            textcoords="offset points",
                            fontsize=6,
                            color="tab:blue",
                            zorder=4,
                            annotation_clip=True,
                        )
                ax.text(
                    0.02,
                    0.98,
                    "σ (cm) ref / targets\n"
                    + "\n".join(
                        f"{_AXIS_NAMES[a]}: {spreads[name][a]:.1f} / {spreads['targets'][a]:.1f}"
                        for a in view
                    ),
                    transform=ax.transAxes,
                    ha="left",
                    va="top",
                    fontsize=7,
                    bbox={"boxstyle": "round", "facecolor": "white", "alpha": 0.8, "lw": 0.4},
                    zorder=5,
                )
                ax.set_xlim(*xlim)
                ax.set_ylim(*ylim)
                ax.set_aspect("equal", adjustable="box")
                ax.set_title(f"{name}: {_VIEW_TITLES[view]}", fontsize=10)
                _label_axes(ax, view)
                ax.grid(True, alpha=0.25)
        handles, names = axes[0][0].get_legend_handles_labels()
        names = [
            "reference vectors (after: index from 0, C order over the grid)"
            if n == "reference vectors"
            else n
            for n in names
        ]
        fig.legend(
            handles, names, loc="lower center", ncol=max(1, len(names)), fontsize=9, markerscale=2
        )
        after, tgt = spreads["after training"], spreads["targets"]
        ratio = np.divide(after, tgt, out=np.full(3, np.nan), where=tgt > 0.0)

        def xyz(v: FloatArray, fmt: str = ".1f") -> str:
            return " / ".join(format(float(a), fmt) for a in v)

        fig.text(
            0.5,
            0.045,
            f"Spread σ (cm, x / y / z): targets {xyz(tgt)}; "
            f"before {xyz(spreads['before training'])}; after {xyz(after)} "
            f"(after ÷ targets {xyz(ratio, '.2f')})\nBelow 1: the trained map is narrower "
            "than the targets it was trained on. Unit numbers from 0, as the code (the paper "
            "counts from 1).",
            ha="center",
            va="bottom",
            fontsize=8.5,
        )
        fig.suptitle(
            f"SOM reference vectors ({grid_shape[0]}×{grid_shape[1]}×{grid_shape[2]} units, "
            f"{q.shape[0]} targets)"
        )
        fig.tight_layout(rect=(0.0, 0.09, 1.0, 0.96))
        _save(fig, path)
    finally:
        plt.close(fig)
    return fig


# ---------------------------------------------------------------------- Fig. 10


def plot_unit_history(path: Path, units: Sequence[int], n_units: int) -> Figure:
    """Fig. 10: the SOM unit selected at each trial (trial from 1, unit shown from 1)."""
    u = np.asarray(list(units), dtype=np.int64)
    if u.size and (int(u.min()) < 0 or int(u.max()) >= n_units):
        raise ValueError(f"unit history: units must lie in 0…{n_units - 1}")
    trials = np.arange(1, u.size + 1)
    fig, ax = plt.subplots(figsize=(9.0, 4.8))
    try:
        ax.scatter(trials, u + 1, s=10, color="tab:blue")
        ax.set_xlabel("trial")
        ax.set_ylabel("selected unit (counted from 1)")
        ax.set_xlim(0, max(1, u.size) + 1)
        ax.set_ylim(0.5, n_units + 0.5)
        ax.yaxis.set_major_locator(MaxNLocator(nbins=12, integer=True, min_n_ticks=1))
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.grid(True, alpha=0.3)
        ax.set_title(f"Output unit selected by the SOM at each trial ({n_units} units)")
        fig.tight_layout()
        _save(fig, path)
    finally:
        plt.close(fig)
    return fig


# ---------------------------------------------------------------------- Fig. 11


def plot_unit_distance(
    path: Path,
    trials: Sequence[int],
    references: Sequence[np.ndarray] | np.ndarray,
    grid_shape: tuple[int, int, int],
    unit: int,
    *,
    why: str = "",
) -> Figure:
    """Fig. 11: the distance (m) of ``unit``'s reference vector to each of its grid neighbours.

    ``references[i]`` (n_units, 3) are the SOM's reference vectors after trial ``trials[i]``
    (e.g. the first entry the map before the run, at the trial before its first). One thin line
    per face neighbour on the grid and, bold, their mean: the paper's "average distance from
    the position of the ninth output unit to its neighbouring output units". ``unit`` is the
    code's index (from 0); the title gives it counted from 1 as well, and ``why`` (e.g. "the
    paper's unit 9") says how it was chosen. Raises ValueError for a unit without neighbours.
    """
    refs = np.asarray(references, dtype=np.float64)
    n_units = int(np.prod(grid_shape))
    if refs.ndim != 3 or refs.shape[1:] != (n_units, 3):
        raise ValueError(
            f"reference history: shape {refs.shape}, expected (trials, {n_units}, 3) for the "
            f"grid {grid_shape}"
        )
    t = np.asarray(list(trials), dtype=np.int64)
    if t.shape != (refs.shape[0],):
        raise ValueError(f"reference history: {refs.shape[0]} snapshots but {t.size} trials")
    neighbours = grid_neighbours(grid_shape, unit)
    if not neighbours:
        raise ValueError(f"unit {unit} has no neighbour on the grid {grid_shape}")
    dist = np.linalg.norm(refs[:, neighbours, :] - refs[:, [unit], :], axis=2)  # (T, k)
    colours = plt.get_cmap("tab10")
    fig, ax = plt.subplots(figsize=(9.0, 4.8))
    try:
        for k, nb in enumerate(neighbours):
            ax.plot(
                t,
                dist[:, k],
                "-",
                linewidth=0.9,
                alpha=0.75,
                color=colours(k % 10),
                label=f"index {nb} (unit {nb + 1})",
            )
        ax.plot(t, dist.mean(axis=1), "-", color="black", linewidth=2.0, label="mean")
        ax.set_xlabel("trial")
        ax.set_ylabel("distance of the reference vectors (m)")
        ax.set_ylim(bottom=0.0)
        ax.set_xlim(float(t.min()), float(max(t.max(), t.min() + 1)))
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, loc="best", ncol=2 if len(neighbours) > 4 else 1)
        ax.set_title(
            f"Distance from unit {unit + 1} (counted from 1; index {unit} from 0) to its "
            f"{len(neighbours)} grid neighbours" + (f"\n{why}" if why else ""),
            fontsize=10,
        )
        fig.tight_layout()
        _save(fig, path)
    finally:
        plt.close(fig)
    return fig


# ---------------------------------------------------------------------- Fig. 12


def plot_unit_scores(
    path: Path,
    unit: int,
    trials: Sequence[int],
    scores: Sequence[int],
    *,
    window: int = 10,
) -> Figure:
    """Fig. 12: the human score of each evaluation that used ``unit``'s FSVF, in order.

    ``trials[i]`` is the trial of evaluation i and ``scores[i]`` its score (0 excellent … 9).
    x is always the unit's evaluation count (from 1); a trailing mean over ``window``
    evaluations is drawn as a line. When ``trials`` repeats (several evaluations in one trial)
    the title counts the trials and, for up to 60 trials, faint vertical lines separate them;
    all-distinct ``trials`` (e.g. just 1…n) add nothing to the figure.
    """
    if len(trials) != len(scores):
        raise ValueError(f"unit scores: {len(trials)} trials but {len(scores)} scores")
    s = np.asarray(list(scores), dtype=np.float64)
    t = np.asarray(list(trials), dtype=np.int64)
    x = np.arange(1, s.size + 1)
    n_trials = len(set(t.tolist()))
    per_trial = n_trials < t.size  # some trial holds several evaluations: trials are ids
    fig, ax = plt.subplots(figsize=(9.0, 4.8))
    try:
        if s.size:
            boundaries = np.nonzero(np.diff(t) != 0)[0]
            if per_trial and n_trials <= 60:
                for b in boundaries:
                    ax.axvline(b + 1.5, color="0.85", linewidth=0.6, zorder=0)
            ax.plot(x, s, "o", markersize=4, color="tab:blue", label="score", zorder=2)
            ax.plot(
                x,
                running_mean(s.tolist(), window),
                "-",
                color="tab:red",
                linewidth=1.8,
                label=f"running mean ({window})",
                zorder=3,
            )
            ax.legend(loc="upper right", fontsize=9)
        else:
            ax.text(0.5, 0.5, "no evaluations", ha="center", va="center", transform=ax.transAxes)
        ax.set_xlim(0, max(1, s.size) + 1)
        ax.set_ylim(-0.5, MAX_SCORE + 0.5)
        ax.set_yticks(range(MAX_SCORE + 1))
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_xlabel(f"evaluation of unit {unit + 1}")
        ax.set_ylabel("human score (0 = excellent)")
        ax.grid(True, axis="y", alpha=0.3)
        ax.set_title(
            f"Human scores with the FSVF of unit {unit + 1} "
            f"({s.size} evaluations" + (f" over {n_trials} trials)" if per_trial else ")")
        )
        fig.tight_layout()
        _save(fig, path)
    finally:
        plt.close(fig)
    return fig


# ---------------------------------------------------------------------- Figs 13, 13d and 16


def _cell_sizes(c: FloatArray) -> FloatArray:
    """Width of each rule's cell along one axis (the local spacing of its set centres)."""
    w: FloatArray = np.abs(np.gradient(c)) if c.size > 1 else np.ones_like(c)
    return w


def _fsvf_arrays(centres: np.ndarray, weights: np.ndarray) -> tuple[FloatArray, FloatArray]:
    c = np.asarray(centres, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    if c.ndim != 2 or c.shape[0] != 3:
        raise ValueError(f"FSVF centres: shape {c.shape}, expected (3, k)")
    k = c.shape[1]
    if w.shape != (k, k, k):
        raise ValueError(f"FSVF weights: shape {w.shape}, expected ({k}, {k}, {k})")
    return c, w


def _kept_rules(
    g: FloatArray, keep_fraction: float, min_goodness: float
) -> tuple[NDArray[np.bool_], float]:
    """The rules drawn (above ``min_goodness`` and within the best ``keep_fraction``, ties at the
    cut all kept) and the cut."""
    if not 0.0 < keep_fraction <= 1.0:
        raise ValueError(f"keep_fraction {keep_fraction}: expected 0 < f <= 1")
    cut = max(min_goodness, float(np.quantile(g, 1.0 - keep_fraction)))
    keep: NDArray[np.bool_] = (g > min_goodness) & (g >= cut)
    return keep, cut


def _draw_boxes_2d(
    ax: Axes,
    c: FloatArray,
    g: FloatArray,
    keep: NDArray[np.bool_],
    view: tuple[int, int],
    norm: Normalize,
    cmap: Any,
) -> None:
    """The kept rules projected on ``view``: per cell a box of side ∝ the largest goodness along
    the hidden axis (times the cell's size), coloured by it."""
    sizes = [_cell_sizes(c[a]) for a in range(3)]
    hidden = 3 - view[0] - view[1]
    proj = np.max(np.where(keep, g, 0.0), axis=hidden)  # (k, k): view[0] × view[1]
    rects = []
    values = []
    for i, j in zip(*np.nonzero(proj > 0.0), strict=True):
        gv = float(proj[i, j])
        dw = sizes[view[0]][i] * gv
        dh = sizes[view[1]][j] * gv
        cx, cy = c[view[0], i], c[view[1], j]
        rects.append(Rectangle((cx - dw / 2.0, cy - dh / 2.0), dw, dh))
        values.append(gv)
    if rects:
        pc = PatchCollection(rects, cmap=cmap, norm=norm, alpha=0.7, edgecolors="0.3")
        pc.set_linewidth(0.4)
        pc.set_array(np.asarray(values))
        ax.add_collection(pc, autolim=False)


def _box_limits(
    ax: Axes, c: FloatArray, view: tuple[int, int], extra: Sequence[FloatArray] = ()
) -> None:
    """Limits covering every cell of ``view`` and the ``extra`` points (N, 3), equal aspect."""
    sizes = [_cell_sizes(c[a]) for a in range(3)]
    half = [sizes[a] / 2.0 for a in view]
    xs = [c[view[0]] - half[0], c[view[0]] + half[0], *(p[:, view[0]] for p in extra)]
    ys = [c[view[1]] - half[1], c[view[1]] + half[1], *(p[:, view[1]] for p in extra)]
    ax.set_xlim(*_limits(xs, 0.02))
    ax.set_ylim(*_limits(ys, 0.02))
    ax.set_aspect("equal", adjustable="box")
    _label_axes(ax, view)
    ax.grid(True, alpha=0.2)


def plot_fsvf_boxes(
    path: Path,
    centres: np.ndarray,
    weights: np.ndarray,
    hand_path: np.ndarray | None,
    start: np.ndarray,
    target: np.ndarray,
    unit: int,
    *,
    keep_fraction: float = 0.25,
    min_goodness: float = 0.1,
    relative_to: float | None = None,
) -> Figure:
    """Fig. 13: one unit's FSVF at its rule centres as boxes sized by goodness, and a hand path.

    ``centres`` (3, k) are the per-axis set centres and ``weights`` (k, k, k) the rule
    singletons (≈ score / 10); goodness is ``clip(1 − w / 0.9, 0, 1)``, or relative to the
    unit's usual score with ``relative_to`` (:func:`goodness`). Only the rules above
    ``min_goodness`` and within the best ``keep_fraction`` are drawn (ties at the cut are all
    kept, so an untrained FSVF shows every rule at the same size). Panel a is 3-D (square
    markers sized and coloured by goodness); b–d are the x–z, y–z and x–y projections, each
    cell a square of side ∝ the largest goodness along the hidden axis. The path start →
    ``hand_path`` points (m, 3) is drawn over every panel with the start and the target; with
    ``hand_path`` None only the boxes and the two points.
    """
    c, w = _fsvf_arrays(centres, weights)
    p0 = _points(start, "start").reshape(3)
    goal = _points(target, "target").reshape(3)
    route = p0.reshape(1, 3)
    if hand_path is not None:
        route = np.vstack([route, _points(hand_path, "hand path")])

    span = None if relative_to is None else float(np.max(np.abs(w - relative_to), initial=0.0))
    g = goodness(w, relative_to, span)
    keep, cut = _kept_rules(g, keep_fraction, min_goodness)
    ia, ib, ic = np.nonzero(keep)
    # Size is goodness itself (comparable across units); colour spans the drawn range so that
    # small differences between the kept rules still show.
    g_top = float(np.max(g[keep])) if keep.any() else cut
    norm = Normalize(cut, max(g_top, cut + 0.01))
    cmap = plt.get_cmap("viridis_r")

    fig = plt.figure(figsize=(11.5, 9.5))
    try:
        # mpl_toolkits ships no type information: the 3-D axes is used untyped.
        ax3: Any = fig.add_subplot(2, 2, 1, projection="3d")
        g_kept = g[keep]
        ax3.scatter(
            c[0, ia],
            c[1, ib],
            c[2, ic],
            marker="s",
            s=10.0 + 140.0 * g_kept,
            c=g_kept,
            cmap=cmap,
            norm=norm,
            alpha=0.75,
            edgecolors="none",
            depthshade=False,
        )
        _draw_route_3d(ax3, route, goal, hand_path is not None)
        ax3.set_xlabel("x (m)")
        ax3.set_ylabel("y (m)")
        ax3.set_zlabel("z (m)")
        every = np.vstack([c.T, route, goal.reshape(1, 3)])
        lims = [_limits([every[:, a]], 0.05) for a in range(3)]
        ax3.set_xlim(*lims[0])
        ax3.set_ylim(*lims[1])
        ax3.set_zlim(*lims[2])
        ax3.set_box_aspect(tuple(hi - lo for lo, hi in lims))
        ax3.view_init(elev=20.0, azim=-60.0)
        ax3.set_title("a  3-D", fontsize=10)

        panels = (("b", _SIDE), ("c", _FRONT), ("d", _TOP))
        for n, (letter, view) in enumerate(panels, start=2):
            ax = fig.add_subplot(2, 2, n)
            _draw_boxes_2d(ax, c, g, keep, view, norm, cmap)
            _draw_route_2d(ax, route, goal, view, hand_path is not None)
            _box_limits(ax, c, view, (route, goal.reshape(1, 3)))
            ax.set_title(f"{letter}  {_VIEW_TITLES[view]}", fontsize=10)
            if n == 2:
                handles, names = ax.get_legend_handles_labels()
                fig.legend(handles, names, loc="lower center", ncol=len(names), fontsize=9)

        sm = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
        fig.colorbar(sm, ax=fig.axes, shrink=0.6, label=goodness_label(relative_to, span))
        fig.suptitle(
            f"FSVF of unit {unit + 1}: {int(keep.sum())} of {g.size} rules with goodness "
            f"≥ {cut:.2f} (best {keep_fraction:.0%}, > {min_goodness:g})"
        )
        _save(fig, path)
    finally:
        plt.close(fig)
    return fig


def _draw_route_3d(ax: Any, route: FloatArray, goal: FloatArray, with_path: bool) -> None:
    if with_path:
        ax.plot(route[:, 0], route[:, 1], route[:, 2], "-o", color="tab:red", markersize=3)
    ax.scatter([route[0, 0]], [route[0, 1]], [route[0, 2]], color="tab:green", s=50, marker="o")
    ax.scatter([goal[0]], [goal[1]], [goal[2]], color="tab:red", s=90, marker="*")


def _draw_route_2d(
    ax: Axes, route: FloatArray, goal: FloatArray, view: tuple[int, int], with_path: bool
) -> None:
    h, v = view
    if with_path:
        ax.plot(
            route[:, h],
            route[:, v],
            "-o",
            color="tab:red",
            markersize=3,
            linewidth=1.2,
            label="best trajectory (hand)",
            zorder=4,
        )
    ax.scatter(route[0, h], route[0, v], color="tab:green", s=50, label="start", zorder=5)
    ax.scatter(goal[h], goal[v], color="tab:red", marker="*", s=110, label="target", zorder=5)


def plot_fsvf_over_time(
    path: Path,
    centres: np.ndarray,
    trials: Sequence[int],
    weights: Sequence[np.ndarray],
    unit: int,
    *,
    fractions: Sequence[float] = (0.1, 0.4, 0.7, 1.0),
    min_goodness: float = 0.1,
    relative_to: float | None = None,
) -> Figure:
    """Fig. 13d here: ``unit``'s FSVF after about 10, 40, 70 and 100 % of its trials.

    ``weights[i]`` (k, k, k) is the FSVF after the unit's trial ``trials[i]`` (in run order).
    The snapshots are those after ``fractions`` of its trials (:func:`snapshot_indices`; fewer
    columns when the unit ran fewer trials than there are fractions). One column per snapshot:
    the top (x–y) view above the side (x–z) view, drawn as Fig. 13's projections, but every rule
    with goodness above ``min_goodness`` is drawn, on one colour scale 0…1 for every column, so
    that a box that grows, shrinks or moves is the learning. ``unit`` is the code's index; the
    title counts it from 1, as Fig. 13. Raises ValueError with no snapshot.
    """
    if len(trials) != len(weights):
        raise ValueError(f"FSVF history: {len(trials)} trials but {len(weights)} weight arrays")
    picks = snapshot_indices(len(trials), fractions)
    if not picks:
        raise ValueError("FSVF history: no snapshot to draw")
    arrays = [_fsvf_arrays(centres, weights[i]) for i in picks]
    c = arrays[0][0]
    span = None  # relative to the usual score: one stretch for every column
    if relative_to is not None:
        span = max(float(np.max(np.abs(w - relative_to), initial=0.0)) for _, w in arrays)
    norm = Normalize(0.0, 1.0)
    cmap = plt.get_cmap("viridis_r")
    n = len(picks)
    fig, axes = plt.subplots(
        2, n, figsize=(3.6 * n + 1.6, 7.6), squeeze=False, layout="constrained"
    )
    try:
        for col, (i, (_, w)) in enumerate(zip(picks, arrays, strict=True)):
            g = goodness(w, relative_to, span)
            keep = g > min_goodness
            for row, view in enumerate((_TOP, _SIDE)):
                ax = axes[row][col]
                _draw_boxes_2d(ax, c, g, keep, view, norm, cmap)
                _box_limits(ax, c, view)
                ax.set_title(_VIEW_TITLES[view], fontsize=9)
            axes[0][col].set_title(
                f"after trial {trials[i]} ({i + 1} of {len(trials)})\n"
                f"{int(keep.sum())} rules > {min_goodness:g}, mean goodness {g.mean():.2f}\n"
                f"{_VIEW_TITLES[_TOP]}",
                fontsize=9,
            )
        sm = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
        fig.colorbar(sm, ax=fig.axes, shrink=0.7, label=goodness_label(relative_to, span))
        fig.suptitle(
            f"FSVF of unit {unit + 1} (counted from 1) over its {len(trials)} trials: the largest "
            "goodness along the hidden axis"
        )
        _save(fig, path)
    finally:
        plt.close(fig)
    return fig


def plot_single_fsvf(
    path: Path,
    centres: np.ndarray,
    weights: np.ndarray,
    trials: Sequence[int],
    hand_paths: Sequence[np.ndarray],
    targets: np.ndarray,
    start: np.ndarray,
    scores: Sequence[Sequence[int]],
    *,
    keep_fraction: float = 0.25,
    min_goodness: float = 0.1,
    relative_to: float | None = None,
) -> Figure:
    """Fig. 16: the single-FSVF comparison's one FSVF with the best hand paths of its last trials.

    ``trials[i]`` is a trial, ``hand_paths[i]`` (m, 3) the hand path of its best evaluation,
    ``targets[i]`` its target and ``scores[i]`` its human scores in the order h = 1, 2, …
    Panels a–c are Fig. 13's x–z, y–z and x–y projections of the FSVF (the same rules kept),
    with every trial's path from ``start`` coloured by its best score and its target as a star
    of that colour: with one FSVF for every target, the paths to the standing and the seated
    hands share the one value model. Panel d is the paper's Fig. 16, those trials' scores (each
    evaluation, and the trial's best joined).
    """
    c, w = _fsvf_arrays(centres, weights)
    n = len(trials)
    if not n or len(hand_paths) != n or len(scores) != n:
        raise ValueError(
            f"single FSVF: {n} trials, {len(hand_paths)} hand paths and {len(scores)} score "
            "lists: expected the same number, at least one"
        )
    goals = np.asarray(targets, dtype=np.float64).reshape(-1, 3)
    if goals.shape[0] != n:
        raise ValueError(f"single FSVF: {goals.shape[0]} targets for {n} trials")
    if any(len(s) == 0 for s in scores):
        raise ValueError("single FSVF: a trial without scores")
    p0 = _points(start, "start").reshape(1, 3)
    routes = [np.vstack([p0, _points(h, "hand path")]) for h in hand_paths]
    bests = [min(s) for s in scores]
    span = None if relative_to is None else float(np.max(np.abs(w - relative_to), initial=0.0))
    g = goodness(w, relative_to, span)
    keep, cut = _kept_rules(g, keep_fraction, min_goodness)
    g_top = float(np.max(g[keep])) if keep.any() else cut
    box_norm = Normalize(cut, max(g_top, cut + 0.01))
    box_cmap = plt.get_cmap("Greys")
    score_norm = Normalize(0.0, float(MAX_SCORE))
    score_cmap = plt.get_cmap("coolwarm")

    fig = plt.figure(figsize=(12.5, 10.0), layout="constrained")
    try:
        panels = (("a", _SIDE), ("b", _FRONT), ("c", _TOP))
        for n_ax, (letter, view) in enumerate(panels, start=1):
            ax = fig.add_subplot(2, 2, n_ax)
            _draw_boxes_2d(ax, c, g, keep, view, box_norm, box_cmap)
            h, v = view
            for route, goal, best in zip(routes, goals, bests, strict=True):
                colour = score_cmap(score_norm(best))
                ax.plot(route[:, h], route[:, v], "-", color=colour, linewidth=1.0, alpha=0.8)
                ax.scatter(goal[h], goal[v], marker="*", s=70, color=colour, edgecolors="0.2",
                           linewidths=0.4, zorder=5)  # fmt: skip
            ax.scatter(p0[0, h], p0[0, v], color="tab:green", s=50, zorder=6, label="start")
            _box_limits(ax, c, view, (*routes, goals))
            ax.set_title(f"{letter}  {_VIEW_TITLES[view]}", fontsize=10)
            if n_ax == 1:
                ax.plot([], [], "-", color="0.4", label="a trial's best hand path")
                ax.scatter([], [], marker="*", s=70, color="0.6", edgecolors="0.2",
                           label="its target")  # fmt: skip
                ax.legend(fontsize=8, loc="lower right", title="colour: the trial's best score",
                          title_fontsize=8)  # fmt: skip
        ax_d = fig.add_subplot(2, 2, 4)
        for t, s in zip(trials, scores, strict=True):
            ax_d.scatter([t] * len(s), s, s=12, color="tab:blue", alpha=0.5, linewidths=0)
        ax_d.plot(list(trials), bests, "-o", color="tab:red", markersize=4, label="best of trial")
        ax_d.scatter([], [], s=12, color="tab:blue", alpha=0.5, label="each evaluation")
        ax_d.set_ylim(-0.5, MAX_SCORE + 0.5)
        ax_d.set_yticks(range(MAX_SCORE + 1))
        ax_d.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax_d.set_xlabel("trial")
        ax_d.set_ylabel("human score (0 = excellent)")
        ax_d.grid(True, alpha=0.3)
        ax_d.legend(fontsize=8, loc="upper right")
        ax_d.set_title(f"d  scores of the last {n} trials (the paper's Fig. 16)", fontsize=10)
        box_axes = fig.axes[:3]
        fig.colorbar(plt.cm.ScalarMappable(norm=box_norm, cmap=box_cmap), ax=box_axes,
                     shrink=0.6, label="goodness of a rule (box side ∝ it)",
                     location="left")  # fmt: skip
        fig.colorbar(plt.cm.ScalarMappable(norm=score_norm, cmap=score_cmap), ax=box_axes,
                     shrink=0.6, label="best score of the path's trial")  # fmt: skip
        fig.suptitle(
            f"The single FSVF (index 0; no SOM) with the best hand paths of the last {n} trials "
            f"({int(keep.sum())} of {g.size} rules, goodness ≥ {cut:.2f})"
        )
        _save(fig, path)
    finally:
        plt.close(fig)
    return fig


# ---------------------------------------------------------------------- Figs 14–15


def plot_blocks(path: Path, runs: Mapping[str, Sequence[Mapping[str, float]]]) -> Figure:
    """Figs 14–15: average score and average evaluations-until-best per block of trials.

    ``runs`` maps a run's label (e.g. "multiple FSVFs", "single FSVF") to its blocks, each a
    mapping with ``first``, ``last`` (trial numbers), ``avg_score``, ``avg_best_score`` and
    ``avg_evals_to_best``. Left: the average score (solid) and average best score of a trial
    (dashed), on the fixed axis 0–9 so that runs compare; right: the average number of
    evaluations until the trial's best. x is the block ("1–100", …); runs of different lengths
    or block boundaries share one sorted axis.
    """
    keys = sorted({(int(b["first"]), int(b["last"])) for blocks in runs.values() for b in blocks})
    position = {key: i for i, key in enumerate(keys)}
    colours = plt.get_cmap("tab10")
    fig, (ax_s, ax_e) = plt.subplots(1, 2, figsize=(12.0, 4.8))
    try:
        for r, (label, blocks) in enumerate(runs.items()):
            if not blocks:
                continue
            colour = colours(r % 10)
            x = [position[(int(b["first"]), int(b["last"]))] for b in blocks]
            ax_s.plot(x, [b["avg_score"] for b in blocks], "-o", color=colour, label=label)
            ax_s.plot(
                x,
                [b["avg_best_score"] for b in blocks],
                "--s",
                color=colour,
                markersize=4,
                alpha=0.8,
                label=f"{label}: best of trial",
            )
            ax_e.plot(x, [b["avg_evals_to_best"] for b in blocks], "-o", color=colour, label=label)
        tick_labels = [f"{a}–{b}" for a, b in keys]
        for ax in (ax_s, ax_e):
            ax.set_xticks(range(len(keys)))
            rotated = len(keys) > 6
            ax.set_xticklabels(
                tick_labels, rotation=30 if rotated else 0, ha="right" if rotated else "center"
            )
            ax.set_xlabel("trials")
            ax.set_xlim(-0.5, max(len(keys), 1) - 0.5)
            ax.grid(True, alpha=0.3)
            if keys:
                ax.legend(fontsize=8, loc="best")
            else:
                ax.text(0.5, 0.5, "no blocks", ha="center", va="center", transform=ax.transAxes)
        # Fixed 0–9, the whole score scale, whatever the data: runs' figures compare at a glance.
        ax_s.set_ylim(0.0, MAX_SCORE)
        ax_s.set_yticks(range(MAX_SCORE + 1))
        ax_s.set_ylabel("average human score (0 = excellent)")
        ax_s.set_title("Average score per block")
        ax_e.set_ylim(bottom=0.0)
        ax_e.set_ylabel("average evaluations until best")
        ax_e.set_title("Average evaluations until the best per block")
        fig.tight_layout()
        _save(fig, path)
    finally:
        plt.close(fig)
    return fig


def study_plot(path: Path, study: Mapping[str, Any]) -> Figure:
    """A study's persons × arms: one row per person, its arms' learning curves on the left and
    each arm's blocks of avg best score on the right, each with its 95 % interval over seeds.

    ``study`` is ``study.json``'s content (:mod:`hubotd.experiments.handover_study`). The curve
    is the mean score of every ``curve_size`` human scores (0 = excellent, on the fixed 0–9
    axis) with a shaded interval; the blocks are a point per arm and block with an error bar.
    The oracle arm is labelled as the bound. Returns the figure (closed, already saved).
    """
    persons: Mapping[str, Any] = study["persons"]
    arms = list(dict.fromkeys(a for p in persons.values() for a in p["arms"]))
    colours = plt.get_cmap("tab10")
    colour = {arm: colours(i % 10) for i, arm in enumerate(arms)}
    rows = max(len(persons), 1)
    fig, axes = plt.subplots(rows, 2, figsize=(14.0, 3.6 * rows), squeeze=False)
    try:
        for (curve_ax, block_ax), (name, result) in zip(axes, persons.items(), strict=False):
            keys = sorted({(int(b["first"]), int(b["last"]))
                           for a in result["arms"].values() for b in a["blocks"]})  # fmt: skip
            position = {key: i for i, key in enumerate(keys)}
            width = 0.7 / max(len(result["arms"]), 1)
            for a, (arm, data) in enumerate(result["arms"].items()):
                label = f"{arm} (bound, simulation only)" if arm == "oracle" else arm
                points = data["curve"]
                x = [p["scores"][1] for p in points]
                mean = np.array([p["score"]["mean"] for p in points])
                lo = np.array([p["score"]["ci95"][0] for p in points])
                hi = np.array([p["score"]["ci95"][1] for p in points])
                curve_ax.plot(x, mean, color=colour[arm], label=label)
                curve_ax.fill_between(x, lo, hi, color=colour[arm], alpha=0.15)
                offset = (a - (len(result["arms"]) - 1) / 2) * width
                blocks = data["blocks"]
                bx = [position[(int(b["first"]), int(b["last"]))] + offset for b in blocks]
                bm = np.array([b["avg_best_score"]["mean"] for b in blocks])
                blo = np.array([b["avg_best_score"]["ci95"][0] for b in blocks])
                bhi = np.array([b["avg_best_score"]["ci95"][1] for b in blocks])
                block_ax.errorbar(bx, bm, yerr=[bm - blo, bhi - bm], fmt="o", capsize=3,
                                  color=colour[arm], label=label)  # fmt: skip
            curve_ax.set_title(f"{name}: mean score per {study['curve_size']} human scores")
            curve_ax.set_xlabel("human scores")
            curve_ax.set_ylabel("score (0 = excellent … 9)")
            curve_ax.set_ylim(0.0, float(MAX_SCORE))
            curve_ax.grid(True, alpha=0.3)
            block_ax.set_title(f"{name}: average best score of a trial, per block")
            block_ax.set_xticks(range(len(keys)))
            block_ax.set_xticklabels([f"{a}–{b}" for a, b in keys])
            block_ax.set_xlim(-0.5, max(len(keys), 1) - 0.5)
            block_ax.set_xlabel("trials")
            block_ax.set_ylabel("score (0 = excellent … 9)")
            block_ax.set_ylim(0.0, float(MAX_SCORE))
            block_ax.grid(True, alpha=0.3)
        axes[0][0].legend(fontsize=8, loc="upper right")
        drawn = " (parameters drawn per seed)" if study.get("person_draw") else ""
        fig.suptitle(
            f"{len(study['seeds'])} seeds × {study['trials']} trials{drawn}: mean and 95 % "
            "interval over seeds"
        )
        fig.tight_layout()
        _save(fig, path)
    finally:
        plt.close(fig)
    return fig
