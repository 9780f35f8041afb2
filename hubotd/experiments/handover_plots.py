"""PNG figures of the hand-to-hand experiment, after the seed paper's §3 (Kubota 2005, Figs 7–15).

``hubotd experiment handover`` runs the paper's experiment (SOM + one fuzzy state-value function
per unit + IGA, against a scoring person) and calls these functions to draw its figures:

* :func:`plot_som` — Figs 7–8: the SOM's reference vectors before and after training, in three
  views, with the grid's face-adjacent units joined and the trained-on targets behind them.
* :func:`plot_unit_history` — Fig. 10: the unit selected at each trial.
* :func:`plot_unit_scores` — Fig. 12: the human scores of the most used unit's evaluations.
* :func:`plot_fsvf_boxes` — Fig. 13: one unit's FSVF as boxes sized by goodness, with the best
  trajectory's hand path, in 3-D and three projections.
* :func:`plot_blocks` — Figs 14–15: average score and evaluations-until-best per block of
  trials, one line per run (multiple FSVFs against a single FSVF).

Every function writes one PNG to the ``path`` it is given (creating its parent directory) and
closes its figure, so a long run can draw many without memory growing. Units are numbered from 0
in the code and shown from 1, as the paper counts them. Robot frame: x forward, y left, z up,
in metres. Scores are the human's 0 (excellent) … 9.

The Agg backend is selected at import: the figures are files, never windows.
"""

from __future__ import annotations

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


def goodness(weights: np.ndarray) -> FloatArray:
    """Goodness of rule singletons ≈ S/10: 1 at score 0 (excellent), 0 at score 9 or worse."""
    w = np.asarray(weights, dtype=np.float64)
    g: FloatArray = np.clip(1.0 - w / (MAX_SCORE / 10.0), 0.0, 1.0)
    return g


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
) -> None:
    """Figs 7–8: the SOM's reference vectors before (top row) and after (bottom) training.

    Columns are the top (x–y), side (x–z) and front (y–z) views. Each unit's reference vector
    is a dot and face-adjacent units on the grid are joined; the targets the map was trained on
    are faint markers behind, coloured by their label (e.g. "standing", "seated"). All six
    panels of a view share limits, with equal aspect, so the rows compare directly.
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

    fig, axes = plt.subplots(2, 3, figsize=(13.5, 8.8), squeeze=False)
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
                ax.set_xlim(*xlim)
                ax.set_ylim(*ylim)
                ax.set_aspect("equal", adjustable="box")
                ax.set_title(f"{name}: {_VIEW_TITLES[view]}", fontsize=10)
                _label_axes(ax, view)
                ax.grid(True, alpha=0.25)
        handles, names = axes[0][0].get_legend_handles_labels()
        fig.legend(
            handles, names, loc="lower center", ncol=max(1, len(names)), fontsize=9, markerscale=2
        )
        fig.suptitle(
            f"SOM reference vectors ({grid_shape[0]}×{grid_shape[1]}×{grid_shape[2]} units, "
            f"{q.shape[0]} targets)"
        )
        fig.tight_layout(rect=(0.0, 0.05, 1.0, 0.96))
        _save(fig, path)
    finally:
        plt.close(fig)


# ---------------------------------------------------------------------- Fig. 10


def plot_unit_history(path: Path, units: Sequence[int], n_units: int) -> None:
    """Fig. 10: the SOM unit selected at each trial (trial from 1, unit shown from 1)."""
    u = np.asarray(list(units), dtype=np.int64)
    if u.size and (int(u.min()) < 0 or int(u.max()) >= n_units):
        raise ValueError(f"unit history: units must lie in 0…{n_units - 1}")
    trials = np.arange(1, u.size + 1)
    fig, ax = plt.subplots(figsize=(9.0, 4.8))
    try:
        ax.scatter(trials, u + 1, s=10, color="tab:blue")
        ax.set_xlabel("trial")
        ax.set_ylabel("selected unit")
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


# ---------------------------------------------------------------------- Fig. 12


def plot_unit_scores(
    path: Path,
    unit: int,
    trials: Sequence[int],
    scores: Sequence[int],
    *,
    window: int = 10,
) -> None:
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


# ---------------------------------------------------------------------- Fig. 13


def _cell_sizes(c: FloatArray) -> FloatArray:
    """Width of each rule's cell along one axis (the local spacing of its set centres)."""
    w: FloatArray = np.abs(np.gradient(c)) if c.size > 1 else np.ones_like(c)
    return w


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
) -> None:
    """Fig. 13: one unit's FSVF at its rule centres as boxes sized by goodness, and a hand path.

    ``centres`` (3, k) are the per-axis set centres and ``weights`` (k, k, k) the rule
    singletons (≈ score / 10); goodness is ``clip(1 − w / 0.9, 0, 1)``. Only the rules above
    ``min_goodness`` and within the best ``keep_fraction`` are drawn (ties at the cut are all
    kept, so an untrained FSVF shows every rule at the same size). Panel a is 3-D (square
    markers sized and coloured by goodness); b–d are the x–z, y–z and x–y projections, each
    cell a square of side ∝ the largest goodness along the hidden axis. The path start →
    ``hand_path`` points (m, 3) is drawn over every panel with the start and the target; with
    ``hand_path`` None only the boxes and the two points.
    """
    c = np.asarray(centres, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    if c.ndim != 2 or c.shape[0] != 3:
        raise ValueError(f"FSVF centres: shape {c.shape}, expected (3, k)")
    k = c.shape[1]
    if w.shape != (k, k, k):
        raise ValueError(f"FSVF weights: shape {w.shape}, expected ({k}, {k}, {k})")
    if not 0.0 < keep_fraction <= 1.0:
        raise ValueError(f"keep_fraction {keep_fraction}: expected 0 < f <= 1")
    p0 = _points(start, "start").reshape(3)
    goal = _points(target, "target").reshape(3)
    route = p0.reshape(1, 3)
    if hand_path is not None:
        route = np.vstack([route, _points(hand_path, "hand path")])

    g = goodness(w)
    cut = max(min_goodness, float(np.quantile(g, 1.0 - keep_fraction)))
    keep = (g > min_goodness) & (g >= cut)
    ia, ib, ic = np.nonzero(keep)
    # Size is goodness itself (comparable across units); colour spans the drawn range so that
    # small differences between the kept rules still show.
    g_top = float(np.max(g[keep])) if keep.any() else cut
    norm = Normalize(cut, max(g_top, cut + 0.01))
    cmap = plt.get_cmap("viridis_r")
    sizes = [_cell_sizes(c[a]) for a in range(3)]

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
            _draw_route_2d(ax, route, goal, view, hand_path is not None)
            half = [sizes[a] / 2.0 for a in view]
            xs = [c[view[0]] - half[0], c[view[0]] + half[0], route[:, view[0]], goal[[view[0]]]]
            ys = [c[view[1]] - half[1], c[view[1]] + half[1], route[:, view[1]], goal[[view[1]]]]
            ax.set_xlim(*_limits(xs, 0.02))
            ax.set_ylim(*_limits(ys, 0.02))
            ax.set_aspect("equal", adjustable="box")
            _label_axes(ax, view)
            ax.grid(True, alpha=0.2)
            ax.set_title(f"{letter}  {_VIEW_TITLES[view]}", fontsize=10)
            if n == 2:
                handles, names = ax.get_legend_handles_labels()
                fig.legend(handles, names, loc="lower center", ncol=len(names), fontsize=9)

        sm = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
        fig.colorbar(sm, ax=fig.axes, shrink=0.6, label="goodness 1 − w/0.9 (box side ∝ goodness)")
        fig.suptitle(
            f"FSVF of unit {unit + 1}: {int(keep.sum())} of {g.size} rules with goodness "
            f"≥ {cut:.2f} (best {keep_fraction:.0%}, > {min_goodness:g})"
        )
        _save(fig, path)
    finally:
        plt.close(fig)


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


# ---------------------------------------------------------------------- Figs 14–15


def plot_blocks(path: Path, runs: Mapping[str, Sequence[Mapping[str, float]]]) -> None:
    """Figs 14–15: average score and average evaluations-until-best per block of trials.

    ``runs`` maps a run's label (e.g. "multiple FSVFs", "single FSVF") to its blocks, each a
    mapping with ``first``, ``last`` (trial numbers), ``avg_score``, ``avg_best_score`` and
    ``avg_evals_to_best``. Left: the average score (solid) and average best score of a trial
    (dashed); right: the average number of evaluations until the trial's best. x is the block
    ("1–100", …); runs of different lengths or block boundaries share one sorted axis.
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
        ax_s.set_ylim(0.0, MAX_SCORE)
        ax_s.set_ylabel("average human score (0 = excellent)")
        ax_s.set_title("Average score per block")
        ax_e.set_ylim(bottom=0.0)
        ax_e.set_ylabel("average evaluations until best")
        ax_e.set_title("Average evaluations until the best per block")
        fig.tight_layout()
        _save(fig, path)
    finally:
        plt.close(fig)


def study_plot(path: Path, study: Mapping[str, Any]) -> str:
    """A study's arms side by side per block, each figure with its 95 % interval over seeds.

    ``study`` is ``study.json``'s content (:mod:`hubotd.experiments.handover_study`). Three
    panels: average score, average best score of a trial (both on the fixed 0–9 axis, 0 =
    excellent), average evaluations until the best. Each arm is a point per block with its
    interval as an error bar, offset so that the arms do not hide each other; the oracle arm
    is labelled as the bound. Returns the file name written.
    """
    arms: Mapping[str, Any] = study["arms"]
    keys = sorted({(int(b["first"]), int(b["last"])) for a in arms.values() for b in a["blocks"]})
    position = {key: i for i, key in enumerate(keys)}
    colours = plt.get_cmap("tab10")
    panels = (
        ("avg_score", "average score", (0.0, float(MAX_SCORE))),
        ("avg_best_score", "average best score of a trial", (0.0, float(MAX_SCORE))),
        ("avg_evals_to_best", "average evaluations until the best", None),
    )
    fig, axes = plt.subplots(1, 3, figsize=(15.0, 4.8))
    try:
        width = 0.7 / max(len(arms), 1)
        for a, (arm, data) in enumerate(arms.items()):
            label = f"{arm} (bound, simulation only)" if arm == "oracle" else arm
            offset = (a - (len(arms) - 1) / 2) * width
            for ax, (figure, _title, _lim) in zip(axes, panels, strict=True):
                blocks = data["blocks"]
                x = [position[(int(b["first"]), int(b["last"]))] + offset for b in blocks]
                mean = np.array([b[figure]["mean"] for b in blocks])
                lo = np.array([b[figure]["ci95"][0] for b in blocks])
                hi = np.array([b[figure]["ci95"][1] for b in blocks])
                ax.errorbar(x, mean, yerr=[mean - lo, hi - mean], fmt="o", capsize=4,
                            color=colours(a % 10), label=label)  # fmt: skip
        for ax, (_figure, title, lim) in zip(axes, panels, strict=True):
            ax.set_xticks(range(len(keys)))
            ax.set_xticklabels([f"{a}–{b}" for a, b in keys])
            ax.set_xlim(-0.5, max(len(keys), 1) - 0.5)
            ax.set_xlabel("trials")
            ax.set_title(title)
            ax.grid(True, alpha=0.3)
            if lim is not None:
                ax.set_ylim(*lim)
                ax.set_ylabel("score (0 = excellent … 9)")
            else:
                ax.set_ylim(bottom=0.0)
                ax.set_ylabel("evaluations")
        axes[0].legend(fontsize=8, loc="best")
        fig.suptitle(
            f"{len(study['seeds'])} seeds × {study['trials']} trials, person {study['person']}: "
            "mean and 95 % interval over seeds"
        )
        fig.tight_layout()
        _save(fig, path)
    finally:
        plt.close(fig)
    return Path(path).name
