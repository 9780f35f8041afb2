"""The experiments' figures: the handover's (seed 2005 Figs 7–16) and the imitation's (seed
2004 Figs 10–12). Each is a decodable, non-blank PNG, and the figure the plotting function
returns (closed, still readable) is checked against the data it was given: its axes, titles,
labels and limits, the number of lines, collections and patches, their data, and the legends."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import cv2
import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection, PatchCollection, PathCollection
from matplotlib.colors import to_rgba
from matplotlib.figure import Figure
from matplotlib.legend import Legend
from matplotlib.lines import Line2D
from matplotlib.patches import Rectangle
from numpy.typing import NDArray

from hubotd.experiments import handover_plots, imitation_plots
from hubotd.experiments.handover import RunSnapshots, _plots, block_summary, scores_by_trial
from hubotd.experiments.handover_plots import (
    DPI,
    fig11_unit,
    goodness,
    grid_edges,
    grid_neighbours,
    plot_blocks,
    plot_fsvf_boxes,
    plot_fsvf_over_time,
    plot_single_fsvf,
    plot_som,
    plot_unit_distance,
    plot_unit_history,
    plot_unit_scores,
    running_mean,
    snapshot_indices,
    spread_cm,
)
from hubotd.knowledge.fsvf import StateValueFunction
from hubotd.knowledge.params import FloatArray, FSVFParams, SOMParams
from hubotd.knowledge.som import SelfOrganizingMap
from hubotd.knowledge.store import KnowledgeStore

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"

BoolArray = NDArray[np.bool_]

STANDING = np.array([0.45, -0.20, 1.05])
SEATED = np.array([0.40, -0.15, 0.75])

#: The views as (horizontal, vertical) axis indices, their titles and the axis hidden by each.
TOP, SIDE, FRONT = (0, 1), (0, 2), (1, 2)
VIEW_TITLES = {TOP: "top (x–y)", SIDE: "side (x–z)", FRONT: "front (y–z)"}
AXIS_LABELS = {0: "x (m)", 1: "y (m)", 2: "z (m)"}


def assert_png(path: Path) -> None:
    assert path.is_file()
    assert path.read_bytes()[:8] == PNG_SIGNATURE
    image = cv2.imread(str(path))
    assert image is not None, f"{path} does not decode"
    height, width = image.shape[:2]
    assert height > 100 and width > 100
    assert np.ptp(image) > 0, f"{path} is a single flat colour"
    assert plt.get_fignums() == [], "the figure was left open"


# ---------------------------------------------------------------------- reading a figure


def figure_texts(fig: Figure) -> list[str]:
    """Every text of ``fig``: its own, its suptitle, and each axes' texts and title."""
    found = [t.get_text() for t in fig.texts] + [fig.get_suptitle()]
    for ax in fig.axes:
        found += [t.get_text() for t in ax.texts]
        found += [ax.get_title()]
    return found


def legend_texts(legend: Legend | None) -> list[str]:
    assert legend is not None, "no legend"
    return [t.get_text() for t in legend.get_texts()]


def xdata(line: Line2D) -> FloatArray:
    return np.asarray(line.get_xdata(), dtype=np.float64)


def ydata(line: Line2D) -> FloatArray:
    return np.asarray(line.get_ydata(), dtype=np.float64)


def offsets(collection: Any) -> FloatArray:
    """A collection's points (N, 2)."""
    return np.asarray(collection.get_offsets(), dtype=np.float64).reshape(-1, 2)


def scatters(ax: Axes) -> list[PathCollection]:
    return [c for c in ax.collections if isinstance(c, PathCollection)]


def labelled(ax: Axes) -> dict[str, Line2D]:
    """The axes' lines by label (those given one)."""
    return {str(line.get_label()): line for line in ax.get_lines()
            if not str(line.get_label()).startswith("_")}  # fmt: skip


def padded(values: Sequence[FloatArray], fraction: float) -> tuple[float, float]:
    """The range of every value, widened by ``fraction`` of its span on each side."""
    lo = min(float(np.min(v)) for v in values)
    hi = max(float(np.max(v)) for v in values)
    pad = fraction * (hi - lo) if hi > lo else 0.05
    return lo - pad, hi + pad


def box_goodness(weights: FloatArray) -> FloatArray:
    """Goodness on the paper's scale, score 0 (weight 0) → 1, score 9 (weight 0.9) → 0."""
    g: FloatArray = np.clip(1.0 - np.asarray(weights) / 0.9, 0.0, 1.0)
    return g


def kept_rules(g: FloatArray, fraction: float = 0.25, floor: float = 0.1) -> BoolArray:
    """The rules above ``floor`` and within the best ``fraction`` (ties at the cut kept)."""
    cut = max(floor, float(np.quantile(g, 1.0 - fraction)))
    keep: BoolArray = (g > floor) & (g >= cut)
    return keep


def assert_boxes(ax: Axes, centres: FloatArray, g: FloatArray, keep: BoolArray,
                 view: tuple[int, int]) -> None:  # fmt: skip
    """``ax`` draws one box per cell of ``view`` with a kept rule along the hidden axis, centred
    on the cell's set centres, valued by the best goodness along that axis."""
    hidden = 3 - view[0] - view[1]
    shown = keep.any(axis=hidden)  # (k, k): view[0] × view[1]
    boxes = [c for c in ax.collections if isinstance(c, PatchCollection)]
    if not shown.any():
        assert boxes == []
        return
    (pc,) = boxes
    paths = pc.get_paths()
    assert len(paths) == int(shown.sum())
    i, j = np.nonzero(shown)
    corners = [np.asarray(p.vertices, dtype=np.float64) for p in paths]
    mid = np.array([(c.min(axis=0) + c.max(axis=0)) / 2.0 for c in corners])
    np.testing.assert_allclose(mid, np.column_stack([centres[view[0], i], centres[view[1], j]]))
    best = np.max(np.where(keep, g, 0.0), axis=hidden)[shown]
    np.testing.assert_allclose(np.asarray(pc.get_array()), best)


def assert_view_axes(ax: Axes, view: tuple[int, int]) -> None:
    assert ax.get_xlabel() == AXIS_LABELS[view[0]]
    assert ax.get_ylabel() == AXIS_LABELS[view[1]]


def assert_within(ax: Axes, points: FloatArray, view: tuple[int, int]) -> None:
    """Every point (N, 3) inside ``ax``'s limits on ``view``."""
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    assert np.all((points[:, view[0]] >= x0) & (points[:, view[0]] <= x1))
    assert np.all((points[:, view[1]] >= y0) & (points[:, view[1]] <= y1))


def offered_hands(rng: np.random.Generator, n: int) -> tuple[FloatArray, list[str]]:
    standing = rng.random(n) < 0.5
    centre = np.where(standing[:, None], STANDING, SEATED)
    hands: FloatArray = centre + rng.normal(0.0, 0.04, (n, 3))
    return hands, ["standing" if s else "seated" for s in standing]


def trained_fsvf() -> StateValueFunction:
    fsvf = StateValueFunction(FSVFParams())
    low = np.linspace([0.0, -0.3, 0.6], [0.4, -0.2, 1.1], 6)  # along the body, then out
    wide = np.linspace([0.5, 0.1, 0.5], [0.1, -0.5, 1.3], 6)
    for _ in range(15):
        fsvf.update(low, 0.0)
        fsvf.update(wide, 9.0)
    return fsvf


def test_plot_som_before_and_after_training(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    params = SOMParams()
    som = SelfOrganizingMap.random(params, rng)
    before = som.reference.copy()
    targets, labels = offered_hands(rng, 60)
    som.train(targets)
    after = som.reference
    out = tmp_path / "figs" / "som.png"  # the parent directory is created
    fig = plot_som(out, before, after, params.grid_shape, targets, labels)
    assert_png(out)
    assert len(fig.axes) == 6  # two rows (before, after) of three views; the legend is the figure's
    rows = np.array(fig.axes).reshape(2, 3)
    order = list(dict.fromkeys(labels))  # the targets' labels, as they first come
    assert sorted(order) == ["seated", "standing"]
    lab = np.array(labels)
    edges = grid_edges(params.grid_shape)
    for col, view in enumerate((TOP, SIDE, FRONT)):
        h, v = view
        xlim = padded([before[:, h], after[:, h], targets[:, h]], 0.08)
        ylim = padded([before[:, v], after[:, v], targets[:, v]], 0.08)
        for row, (name, ref) in enumerate((("before training", before), ("after training", after))):
            ax = rows[row][col]
            assert ax.get_title() == f"{name}: {VIEW_TITLES[view]}"
            assert_view_axes(ax, view)
            np.testing.assert_allclose(ax.get_xlim(), xlim)  # one scale for both rows
            np.testing.assert_allclose(ax.get_ylim(), ylim)
            # One scatter per target label, the grid's edges, then the reference vectors.
            *by_label, lines, dots = ax.collections
            assert len(by_label) == len(order)
            for k, name_k in enumerate(order):
                np.testing.assert_allclose(offsets(by_label[k]), targets[lab == name_k][:, view])
            assert isinstance(lines, LineCollection)
            segments = lines.get_segments()
            assert len(segments) == len(edges) == 75
            for (a, b), seg in zip(edges, segments, strict=True):
                np.testing.assert_allclose(seg, ref[[a, b]][:, [h, v]])
            np.testing.assert_allclose(offsets(dots), ref[:, [h, v]])
            numbers = [t for t in ax.texts if t.get_text().isdigit()]
            if row == 1:  # each trained unit's index written at its reference vector
                assert [int(t.get_text()) for t in numbers] == list(range(36))
                for u, t in enumerate(numbers):
                    np.testing.assert_allclose(t.xy, ref[u, [h, v]])
            else:
                assert numbers == []
    (legend,) = fig.legends
    assert legend_texts(legend) == [
        *(f"targets: {name}" for name in order),
        "reference vectors (after: index from 0, C order over the grid)",
    ]
    assert fig.get_suptitle() == "SOM reference vectors (3×4×3 units, 60 targets)"


def test_plot_som_rejects_a_reference_count_that_does_not_fit_the_grid(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    som = SelfOrganizingMap.random(SOMParams(), rng)
    with pytest.raises(ValueError, match="reference vectors"):
        plot_som(tmp_path / "x.png", som.reference, som.reference, (2, 2, 2), STANDING, ["a"])
    assert not (tmp_path / "x.png").exists()


def test_grid_edges_join_face_neighbours_only() -> None:
    edges = grid_edges((3, 4, 3))
    # Edges along each axis: (n_a − 1) · (product of the other two sides).
    assert len(edges) == 2 * 4 * 3 + 3 * 3 * 3 + 3 * 4 * 2
    coords = np.stack(np.unravel_index(np.arange(36), (3, 4, 3)), axis=1)
    assert all(int(np.abs(coords[a] - coords[b]).sum()) == 1 for a, b in edges)


def test_plot_unit_history(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    units = rng.integers(0, 36, 120).tolist()
    out = tmp_path / "units.png"
    fig = plot_unit_history(out, units, 36)
    assert_png(out)
    (ax,) = fig.axes
    assert ax.get_title() == "Output unit selected by the SOM at each trial (36 units)"
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("trial", "selected unit (counted from 1)")
    assert ax.get_xlim() == (0.0, 121.0)
    assert ax.get_ylim() == (0.5, 36.5)
    assert ax.get_lines() == []
    (dots,) = ax.collections  # one point per trial: (trial from 1, unit from 1)
    np.testing.assert_array_equal(offsets(dots), np.column_stack([range(1, 121), np.add(units, 1)]))


def test_plot_unit_scores(tmp_path: Path) -> None:
    trials = [t for t in range(1, 31) for _ in range(1 + t % 3)]
    rng = np.random.default_rng(2)
    scores = np.clip(np.linspace(7, 1, len(trials)) + rng.normal(0, 1, len(trials)), 0, 9)
    given = scores.round().astype(int).tolist()
    out = tmp_path / "scores.png"
    fig = plot_unit_scores(out, 8, trials, given)
    assert_png(out)
    (ax,) = fig.axes
    n = len(given)
    assert (
        ax.get_title() == f"Human scores with the FSVF of unit 9 ({n} evaluations over 30 trials)"
    )
    assert ax.get_xlabel() == "evaluation of unit 9"
    assert ax.get_ylabel() == "human score (0 = excellent)"
    assert ax.get_xlim() == (0.0, n + 1.0)
    assert ax.get_ylim() == (-0.5, 9.5)
    assert legend_texts(ax.get_legend()) == ["score", "running mean (10)"]
    lines = labelled(ax)
    assert set(lines) == {"score", "running mean (10)"}
    np.testing.assert_array_equal(xdata(lines["score"]), range(1, n + 1))
    np.testing.assert_array_equal(ydata(lines["score"]), given)
    trailing = [np.mean(given[max(0, i - 9) : i + 1]) for i in range(n)]  # the last 10 (or fewer)
    np.testing.assert_allclose(ydata(lines["running mean (10)"]), trailing)
    np.testing.assert_array_equal(xdata(lines["running mean (10)"]), range(1, n + 1))
    # A faint vertical line between two trials' evaluations: 29 between 30 trials.
    separators = [line for line in ax.get_lines() if line not in lines.values()]
    between = [i + 0.5 for i in range(1, n) if trials[i] != trials[i - 1]]
    assert len(separators) == len(between) == 29
    np.testing.assert_allclose([xdata(line)[0] for line in separators], between)


def test_plot_unit_scores_with_evaluation_counts_and_empty(tmp_path: Path) -> None:
    given = [9 - i % 10 for i in range(20)]
    out = tmp_path / "scores_counts.png"
    fig = plot_unit_scores(out, 0, list(range(1, 21)), given, window=4)
    assert_png(out)
    (ax,) = fig.axes
    assert ax.get_title() == "Human scores with the FSVF of unit 1 (20 evaluations)"
    lines = ax.get_lines()  # one trial per evaluation: no separator, just the two series
    assert [line.get_label() for line in lines] == ["score", "running mean (4)"]
    np.testing.assert_array_equal(ydata(lines[0]), given)
    trailing = [np.mean(given[max(0, i - 3) : i + 1]) for i in range(20)]
    np.testing.assert_allclose(ydata(lines[1]), trailing)
    empty = tmp_path / "scores_empty.png"
    fig = plot_unit_scores(empty, 0, [], [])
    assert_png(empty)
    (ax,) = fig.axes
    assert ax.get_lines() == [] and ax.get_legend() is None
    assert [t.get_text() for t in ax.texts] == ["no evaluations"]
    assert ax.get_title() == "Human scores with the FSVF of unit 1 (0 evaluations)"


def test_running_mean_is_trailing_and_expanding_at_the_start() -> None:
    np.testing.assert_allclose(running_mean([2, 4, 6, 8], window=2), [2, 3, 5, 7])
    assert running_mean([], window=10).size == 0


def test_goodness_maps_scores_to_zero_one() -> None:
    np.testing.assert_allclose(goodness(np.array([0.0, 0.45, 0.9, 1.2, -0.1])), [1, 0.5, 0, 0, 1])


def test_plot_fsvf_boxes_with_a_hand_path(tmp_path: Path) -> None:
    fsvf = trained_fsvf()
    assert np.ptp(fsvf.weights) > 0.01
    start = np.array([0.0, -0.3, 0.6])
    hand_path = np.linspace([0.05, -0.3, 0.8], [0.45, -0.2, 1.05], 6)
    out = tmp_path / "fsvf.png"
    fig = plot_fsvf_boxes(out, fsvf.centres, fsvf.weights, hand_path, start, STANDING, 8)
    assert_png(out)
    route = np.vstack([start, hand_path])
    assert_fsvf_boxes(fig, fsvf, route, STANDING, with_path=True)
    assert fig.get_suptitle().startswith("FSVF of unit 9: ")


def test_plot_fsvf_boxes_without_a_hand_path(tmp_path: Path) -> None:
    fsvf = trained_fsvf()
    out = tmp_path / "fsvf_no_path.png"
    fig = plot_fsvf_boxes(out, fsvf.centres, fsvf.weights, None, np.zeros(3), SEATED, 0)
    assert_png(out)
    assert_fsvf_boxes(fig, fsvf, np.zeros((1, 3)), SEATED, with_path=False)
    assert fig.get_suptitle().startswith("FSVF of unit 1: ")


def test_plot_fsvf_boxes_untrained_shows_every_rule(tmp_path: Path) -> None:
    fsvf = StateValueFunction(FSVFParams())  # every weight 0.45: all ties at goodness 0.5
    out = tmp_path / "fsvf_untrained.png"
    fig = plot_fsvf_boxes(out, fsvf.centres, fsvf.weights, None, np.zeros(3), SEATED, 3)
    assert_png(out)
    assert_fsvf_boxes(fig, fsvf, np.zeros((1, 3)), SEATED, with_path=False)
    ax3, *views, _ = fig.axes
    assert len(offsets(ax3.collections[0])) == 343  # every rule of 7 × 7 × 7
    for ax in views:
        (boxes,) = [c for c in ax.collections if isinstance(c, PatchCollection)]
        assert len(boxes.get_paths()) == 49  # every cell of the 7 × 7 projection
    assert "343 of 343 rules with goodness ≥ 0.50" in fig.get_suptitle()


def assert_fsvf_boxes(
    fig: Figure, fsvf: StateValueFunction, route: FloatArray, target: FloatArray, *,
    with_path: bool,
) -> None:  # fmt: skip
    """Fig. 13 shows ``fsvf``'s kept rules in 3-D and in three projections, and the route
    (start, then the hand path) to ``target``."""
    c = np.asarray(fsvf.centres)
    g = box_goodness(fsvf.weights)
    keep = kept_rules(g)
    assert keep.any()
    assert len(fig.axes) == 5  # a 3-D, b–d the projections, the colour bar
    ax_b, ax_c, ax_d, colourbar = fig.axes[1:]
    ax3: Any = fig.axes[0]  # mpl_toolkits' 3-D axes, untyped
    assert ax3.name == "3d"
    assert ax3.get_title() == "a  3-D"
    assert (ax3.get_xlabel(), ax3.get_ylabel(), ax3.get_zlabel()) == ("x (m)", "y (m)", "z (m)")
    rules, start_dot, goal_dot = ax3.collections  # the kept rules, the start, the target
    assert len(offsets(rules)) == int(keep.sum())
    np.testing.assert_allclose(np.sort(rules.get_sizes()), np.sort(10.0 + 140.0 * g[keep]))
    assert len(offsets(start_dot)) == len(offsets(goal_dot)) == 1
    everything = np.vstack([c.T, route, target.reshape(1, 3)])
    for a, limits in enumerate((ax3.get_xlim(), ax3.get_ylim(), ax3.get_zlim())):
        np.testing.assert_allclose(limits, padded([everything[:, a]], 0.05))
    lines3 = ax3.get_lines()
    if with_path:
        (path3,) = lines3
        np.testing.assert_allclose(np.array(path3.get_data_3d()).T, route)
    else:
        assert lines3 == []
    for ax, (letter, view) in zip((ax_b, ax_c, ax_d), (("b", SIDE), ("c", FRONT), ("d", TOP)),
                                  strict=True):  # fmt: skip
        h, v = view
        assert ax.get_title() == f"{letter}  {VIEW_TITLES[view]}"
        assert_view_axes(ax, view)
        assert_boxes(ax, c, g, keep, view)
        start_2d, goal_2d = scatters(ax)
        np.testing.assert_allclose(offsets(start_2d), route[:1, [h, v]])
        np.testing.assert_allclose(offsets(goal_2d), target[[h, v]].reshape(1, 2))
        if with_path:
            (path2,) = ax.get_lines()
            np.testing.assert_allclose(xdata(path2), route[:, h])
            np.testing.assert_allclose(ydata(path2), route[:, v])
        else:
            assert ax.get_lines() == []
        assert_within(ax, np.vstack([route, target.reshape(1, 3)]), view)
    (legend,) = fig.legends
    names = ["best trajectory (hand)"] if with_path else []
    assert legend_texts(legend) == [*names, "start", "target"]
    assert colourbar.get_ylabel() == "goodness 1 − w/0.9 (box side ∝ goodness)"
    assert f"{int(keep.sum())} of 343 rules" in fig.get_suptitle()


def blocks(n: int, size: int = 100, last: int | None = None) -> list[dict[str, float]]:
    out: list[dict[str, float]] = []
    for i in range(n):
        first = i * size + 1
        out.append(
            {
                "first": first,
                "last": first + size - 1 if last is None or i < n - 1 else last,
                "avg_score": 5.0 - i,
                "avg_best_score": 3.5 - i,
                "avg_evals_to_best": 3.0 - 0.4 * i,
            }
        )
    return out


def test_plot_blocks_one_run(tmp_path: Path) -> None:
    out = tmp_path / "blocks1.png"
    given = blocks(3)
    fig = plot_blocks(out, {"multiple FSVFs": given})
    assert_png(out)
    scores_ax, evals_ax = fig.axes
    assert scores_ax.get_title() == "Average score per block"
    assert evals_ax.get_title() == "Average evaluations until the best per block"
    assert scores_ax.get_ylabel() == "average human score (0 = excellent)"
    assert evals_ax.get_ylabel() == "average evaluations until best"
    for ax in (scores_ax, evals_ax):
        assert ax.get_xlabel() == "trials"
        assert ax.get_xlim() == (-0.5, 2.5)
        assert [t.get_text() for t in ax.get_xticklabels()] == ["1–100", "101–200", "201–300"]
    score, best = scores_ax.get_lines()
    np.testing.assert_array_equal(xdata(score), [0, 1, 2])
    np.testing.assert_allclose(ydata(score), [b["avg_score"] for b in given])
    np.testing.assert_allclose(ydata(best), [b["avg_best_score"] for b in given])
    (evals,) = evals_ax.get_lines()
    np.testing.assert_allclose(ydata(evals), [b["avg_evals_to_best"] for b in given])
    assert legend_texts(scores_ax.get_legend()) == [
        "multiple FSVFs",
        "multiple FSVFs: best of trial",
    ]
    assert legend_texts(evals_ax.get_legend()) == ["multiple FSVFs"]


def test_plot_blocks_two_runs_of_different_lengths(tmp_path: Path) -> None:
    out = tmp_path / "blocks2.png"
    runs = {"multiple FSVFs": blocks(3), "single FSVF": blocks(2, last=150)}
    fig = plot_blocks(out, runs)
    assert_png(out)
    scores_ax, evals_ax = fig.axes
    # One sorted axis of every block either run has: 1–100, 101–150, 101–200, 201–300.
    ticks = ["1–100", "101–150", "101–200", "201–300"]
    x = {"multiple FSVFs": [0, 2, 3], "single FSVF": [0, 1]}
    for ax in (scores_ax, evals_ax):
        assert [t.get_text() for t in ax.get_xticklabels()] == ticks
        assert ax.get_xlim() == (-0.5, 3.5)
    lines = labelled(scores_ax)
    assert list(lines) == ["multiple FSVFs", "multiple FSVFs: best of trial", "single FSVF",
                           "single FSVF: best of trial"]  # fmt: skip
    assert legend_texts(scores_ax.get_legend()) == list(lines)
    evals = labelled(evals_ax)
    assert list(evals) == legend_texts(evals_ax.get_legend()) == list(runs)
    for r, (label, given) in enumerate(runs.items()):
        colour = plt.get_cmap("tab10")(r)
        for line, key in ((lines[label], "avg_score"), (lines[f"{label}: best of trial"],
                          "avg_best_score"), (evals[label], "avg_evals_to_best")):  # fmt: skip
            np.testing.assert_array_equal(xdata(line), x[label])
            np.testing.assert_allclose(ydata(line), [b[key] for b in given])
            assert to_rgba(line.get_color()) == colour  # one colour per run on both panels


def test_plot_blocks_without_blocks_says_so(tmp_path: Path) -> None:
    out = tmp_path / "blocks0.png"
    fig = plot_blocks(out, {"multiple FSVFs": []})
    assert_png(out)
    for ax in fig.axes:
        assert ax.get_lines() == [] and ax.get_legend() is None
        assert [t.get_text() for t in ax.texts] == ["no blocks"]


# ---------------------------------------------------------------------- the figures' texts,
# spreads, series and sizes, against the data given


class SavedFigures:
    """Every figure saved while a test runs, by file name (closed, still readable): the figures
    of :func:`_plots`, which returns only the names of the files it wrote."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.figures: dict[str, Figure] = {}
        savefig = Figure.savefig

        # Caught where every figure is written to its file: matplotlib's own savefig.
        def keep(fig: Figure, fname: Any, *args: Any, **kwargs: Any) -> None:
            savefig(fig, fname, *args, **kwargs)
            self.figures[Path(fname).name] = fig

        monkeypatch.setattr(Figure, "savefig", keep)


@pytest.fixture
def saved(monkeypatch: pytest.MonkeyPatch) -> SavedFigures:
    return SavedFigures(monkeypatch)


def assert_png_size(path: Path, figsize: tuple[float, float]) -> None:
    """A decodable, non-blank PNG of ``figsize`` inches at the module's DPI."""
    assert_png(path)
    image = cv2.imread(str(path))
    assert image is not None and image.shape[:2] == (
        round(figsize[1] * DPI),
        round(figsize[0] * DPI),
    )


def test_spread_cm_is_the_per_axis_standard_deviation_in_cm() -> None:
    points = np.array([[0.0, 1.0, 0.5], [0.2, 1.0, 0.5], [0.4, 1.0, 0.5]])
    np.testing.assert_allclose(spread_cm(points), [100 * np.std([0.0, 0.2, 0.4]), 0.0, 0.0])
    np.testing.assert_allclose(spread_cm(STANDING), [0.0, 0.0, 0.0])


def test_plot_som_numbers_the_trained_units_from_0_and_states_the_spread(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    params = SOMParams()
    targets, labels = offered_hands(rng, 80)
    before = SelfOrganizingMap.random(params, rng).reference.copy()
    # A map contracted onto the targets' mean: a quarter of their spread on every axis.
    after = targets.mean(axis=0) + 0.25 * (rng.standard_normal((36, 3)) * targets.std(axis=0))
    out = tmp_path / "fig07_08_som.png"
    fig = plot_som(out, before, after, params.grid_shape, targets, labels)
    assert_png_size(out, (13.5, 9.4))
    rows = np.array(fig.axes[:6]).reshape(2, 3)
    for ax in rows[1]:  # every unit's index, from 0, next to it in the "after" row
        numbers = sorted(int(t.get_text()) for t in ax.texts if t.get_text().isdigit())
        assert numbers == list(range(36))
    for ax in rows[0]:  # not in the "before" row
        assert not [t for t in ax.texts if t.get_text().isdigit()]
    caption = next(t for t in figure_texts(fig) if t.startswith("Spread σ"))
    tgt, aft = spread_cm(targets), spread_cm(after)
    assert f"targets {tgt[0]:.1f} / {tgt[1]:.1f} / {tgt[2]:.1f}" in caption
    assert f"after {aft[0]:.1f} / {aft[1]:.1f} / {aft[2]:.1f}" in caption
    ratios = caption.split("after ÷ targets ")[1].split(")")[0].split(" / ")
    assert len(ratios) == 3 and all(float(r) < 0.5 for r in ratios)  # the contraction shows
    assert "from 0" in caption
    # Each panel gives its two axes' spreads, the reference vectors' against the targets'.
    top_after = next(t.get_text() for t in rows[1][0].texts if t.get_text().startswith("σ"))
    assert f"x: {aft[0]:.1f} / {tgt[0]:.1f}" in top_after
    assert f"y: {aft[1]:.1f} / {tgt[1]:.1f}" in top_after


def test_grid_neighbours_are_the_face_adjacent_units() -> None:
    # On the paper's 3×4×3 grid, index 8 (its unit 9, counted from 1) has four neighbours,
    # counted from 1 6, 8, 12 and 21: the paper names 6, 8, 11 and 21.
    assert grid_neighbours((3, 4, 3), 8) == [5, 7, 11, 20]
    assert grid_neighbours((3, 4, 3), 9) == [6, 10, 21]
    assert grid_neighbours((1, 1, 1), 0) == []
    with pytest.raises(ValueError, match="units 0"):
        grid_neighbours((2, 2, 2), 8)


def test_fig11_unit_is_the_papers_unit_9_or_else_the_most_selected() -> None:
    assert fig11_unit((3, 4, 3), [0, 0, 0]) == (8, "the paper's unit 9")
    unit, why = fig11_unit((2, 2, 2), [3, 5, 3, 1]) or (None, "")
    assert unit == 3 and "no unit 9" in why and "2 trials" in why
    assert fig11_unit((2, 2, 2), [])[0] == 0  # type: ignore[index]
    assert fig11_unit((1, 1, 1), [0, 0]) is None  # one unit: no neighbour to measure


def reference_history(n: int, params: SOMParams, seed: int = 4) -> tuple[list[int], FloatArray]:
    rng = np.random.default_rng(seed)
    som = SelfOrganizingMap.random(params, rng)
    refs = [som.reference.copy()]
    for target in offered_hands(rng, n)[0]:
        som.update(target)
        refs.append(som.reference.copy())
    return list(range(n + 1)), np.array(refs)


def test_plot_unit_distance_draws_each_neighbour_and_their_mean(tmp_path: Path) -> None:
    params = SOMParams()
    trials, refs = reference_history(40, params)
    assert np.ptp(refs[:, 8]) > 0.0  # the map moved
    out = tmp_path / "fig11_unit_distance.png"
    fig = plot_unit_distance(out, trials, refs, params.grid_shape, 8, why="the paper's unit 9")
    assert_png_size(out, (9.0, 4.8))
    (ax,) = fig.axes
    names = ["index 5 (unit 6)", "index 7 (unit 8)", "index 11 (unit 12)", "index 20 (unit 21)",
             "mean"]  # fmt: skip
    assert [line.get_label() for line in ax.get_lines()] == names
    assert legend_texts(ax.get_legend()) == names
    lines = labelled(ax)
    d = np.linalg.norm(refs[:, [5, 7, 11, 20]] - refs[:, [8]], axis=2)
    for k, name in enumerate(names[:4]):
        np.testing.assert_allclose(ydata(lines[name]), d[:, k])
        np.testing.assert_array_equal(xdata(lines[name]), trials)
    np.testing.assert_allclose(ydata(lines["mean"]), d.mean(axis=1))
    np.testing.assert_array_equal(xdata(lines["mean"]), trials)
    assert lines["mean"].get_linewidth() > lines[names[0]].get_linewidth()  # the mean in bold
    assert ax.get_title() == (
        "Distance from unit 9 (counted from 1; index 8 from 0) to its 4 grid neighbours\n"
        "the paper's unit 9"
    )
    assert ax.get_xlabel() == "trial"
    assert ax.get_ylabel() == "distance of the reference vectors (m)"
    assert ax.get_xlim() == (0.0, 40.0)
    assert ax.get_ylim()[0] == 0.0 and ax.get_ylim()[1] >= d.max()


def test_plot_unit_distance_refuses_a_unit_without_neighbours_and_bad_shapes(
    tmp_path: Path,
) -> None:
    with pytest.raises(ValueError, match="no neighbour"):
        plot_unit_distance(tmp_path / "a.png", [0, 1], np.zeros((2, 1, 3)), (1, 1, 1), 0)
    with pytest.raises(ValueError, match="expected"):
        plot_unit_distance(tmp_path / "b.png", [0, 1], np.zeros((2, 8, 3)), (3, 4, 3), 8)
    with pytest.raises(ValueError, match="3 snapshots but 2 trials"):
        plot_unit_distance(tmp_path / "c.png", [0, 1], np.zeros((3, 8, 3)), (2, 2, 2), 0)
    assert not list(tmp_path.iterdir())


def test_snapshot_indices_after_10_40_70_and_100_percent() -> None:
    assert snapshot_indices(300) == [29, 119, 209, 299]
    assert snapshot_indices(10) == [0, 3, 6, 9]
    assert snapshot_indices(2) == [0, 1]
    assert snapshot_indices(1) == [0]
    assert snapshot_indices(0) == []


def fsvf_history(n: int) -> tuple[StateValueFunction, list[FloatArray]]:
    """An FSVF learning n trials of a good path and a bad one, its weights after each (the
    paper's S/10 target from the worst score, so that rules become good one by one)."""
    fsvf = StateValueFunction(FSVFParams(target="score", initial_value=0.9))
    good = np.linspace([0.0, -0.3, 0.6], [0.4, -0.2, 1.1], 6)
    bad = np.linspace([0.5, 0.1, 0.5], [0.1, -0.5, 1.3], 6)
    history = []
    for _ in range(n):
        fsvf.update(good, 0.0)
        fsvf.update(bad, 9.0)
        history.append(fsvf.weights.copy())
    return fsvf, history


def test_plot_fsvf_over_time_four_snapshots_on_one_scale(tmp_path: Path) -> None:
    fsvf, history = fsvf_history(20)
    trials = list(range(101, 121))
    out = tmp_path / "fig13d_fsvf_over_time.png"
    fig = plot_fsvf_over_time(out, fsvf.centres, trials, history, 8)
    assert_png_size(out, (3.6 * 4 + 1.6, 7.6))
    assert len(fig.axes) == 2 * 4 + 1  # two views per snapshot, one colour bar for all
    panels, (colourbar,) = np.array(fig.axes[:8]).reshape(2, 4), fig.axes[8:]
    assert colourbar.get_ylabel() == "goodness 1 − w/0.9 (box side ∝ goodness)"
    titles = [ax.get_title() for ax in panels[0]]  # the top row: after 2, 8, 14, 20 trials
    snapshots = ((102, 2), (108, 8), (114, 14), (120, 20))
    for col, (title, (trial, k)) in enumerate(zip(titles, snapshots, strict=True)):
        g = box_goodness(history[k - 1])
        keep = g > 0.1  # every rule above the floor, not only the best quarter
        assert title == (
            f"after trial {trial} ({k} of 20)\n{int(keep.sum())} rules > 0.1, mean goodness "
            f"{g.mean():.2f}\ntop (x–y)"
        )
        assert panels[1][col].get_title() == "side (x–z)"
        for row, view in enumerate((TOP, SIDE)):
            ax = panels[row][col]
            assert_view_axes(ax, view)
            assert_boxes(ax, np.asarray(fsvf.centres), g, keep, view)
            for pc in ax.collections:  # one colour scale 0…1 for every column
                assert pc.get_clim() == (0.0, 1.0)
    # The good path's rules are learned trial by trial: more of them are drawn later.
    counts = [int(t.split("\n")[1].split(" rules")[0]) for t in titles]
    assert counts == sorted(counts) and counts[-1] > counts[0]
    assert fig.get_suptitle() == (
        "FSVF of unit 9 (counted from 1) over its 20 trials: the largest goodness along the "
        "hidden axis"
    )


def test_plot_fsvf_over_time_with_two_trials_and_with_none(tmp_path: Path) -> None:
    fsvf, history = fsvf_history(2)
    out = tmp_path / "two.png"
    fig = plot_fsvf_over_time(out, fsvf.centres, [5, 9], history, 0)
    assert_png_size(out, (3.6 * 2 + 1.6, 7.6))  # two columns: no snapshot is drawn twice
    assert len(fig.axes) == 2 * 2 + 1
    assert [ax.get_title().split("\n")[0] for ax in fig.axes[:2]] == [
        "after trial 5 (1 of 2)", "after trial 9 (2 of 2)"]  # fmt: skip
    with pytest.raises(ValueError, match="no snapshot"):
        plot_fsvf_over_time(tmp_path / "none.png", fsvf.centres, [], [], 0)
    with pytest.raises(ValueError, match="2 trials but 1"):
        plot_fsvf_over_time(tmp_path / "bad.png", fsvf.centres, [1, 2], history[:1], 0)


def test_plot_single_fsvf_draws_the_last_trials_paths_and_scores(tmp_path: Path) -> None:
    rng = np.random.default_rng(6)
    fsvf = trained_fsvf()
    targets, _ = offered_hands(rng, 30)
    start = np.array([0.0, -0.3, 0.6])
    paths = [np.linspace(start + 0.05, t, 6) for t in targets]
    trials = list(range(271, 301))
    scores = [rng.integers(0, 10, int(rng.integers(1, 6))).tolist() for _ in trials]
    out = tmp_path / "fig16_single_fsvf.png"
    fig = plot_single_fsvf(out, fsvf.centres, fsvf.weights, trials, paths, targets, start, scores)
    assert_png_size(out, (12.5, 10.0))
    assert len(fig.axes) == 4 + 2  # three views, the scores, two colour bars
    *views, history, box_bar, score_bar = fig.axes
    assert box_bar.get_ylabel() == "goodness of a rule (box side ∝ it)"
    assert score_bar.get_ylabel() == "best score of the path's trial"
    g = box_goodness(fsvf.weights)
    keep = kept_rules(g)
    bests = [min(s) for s in scores]
    coolwarm = plt.get_cmap("coolwarm")
    for ax, (letter, view) in zip(views, (("a", SIDE), ("b", FRONT), ("c", TOP)), strict=True):
        h, v = view
        assert ax.get_title() == f"{letter}  {VIEW_TITLES[view]}"
        assert_view_axes(ax, view)
        assert_boxes(ax, np.asarray(fsvf.centres), g, keep, view)
        # One line per trial's best path (start, then its 6 hand positions), coloured by its
        # best score, and a star at its target.
        drawn = [line for line in ax.get_lines() if str(line.get_label()).startswith("_")]
        assert len(drawn) == 30
        for line, path, best in zip(drawn, paths, bests, strict=True):
            route = np.vstack([start, path])
            np.testing.assert_allclose(xdata(line), route[:, h])
            np.testing.assert_allclose(ydata(line), route[:, v])
            assert to_rgba(line.get_color()) == coolwarm(best / 9.0)
        *stars, start_dot = scatters(ax)[:31]
        np.testing.assert_allclose(np.vstack([offsets(s) for s in stars]), targets[:, [h, v]])
        np.testing.assert_allclose(offsets(start_dot), start[[h, v]].reshape(1, 2))
        assert_within(ax, np.vstack([start, *paths, targets]), view)
    assert legend_texts(views[0].get_legend()) == ["start", "a trial's best hand path",
                                                   "its target"]  # fmt: skip
    assert views[1].get_legend() is None and views[2].get_legend() is None
    assert history.get_title() == "d  scores of the last 30 trials (the paper's Fig. 16)"
    assert (history.get_xlabel(), history.get_ylabel()) == ("trial", "human score (0 = excellent)")
    (best,) = [line for line in history.get_lines() if line.get_label() == "best of trial"]
    np.testing.assert_array_equal(ydata(best), bests)
    np.testing.assert_array_equal(xdata(best), trials)
    *each, proxy = scatters(history)  # every evaluation of every trial, then the legend's dot
    assert len(each) == 30 and len(offsets(proxy)) == 0
    expected = np.array([(t, x) for t, s in zip(trials, scores, strict=True) for x in s])
    np.testing.assert_array_equal(np.vstack([offsets(e) for e in each]), expected)
    assert legend_texts(history.get_legend()) == ["best of trial", "each evaluation"]
    assert history.get_ylim() == (-0.5, 9.5)
    assert fig.get_suptitle() == (
        "The single FSVF (index 0; no SOM) with the best hand paths of the last 30 trials "
        f"({int(keep.sum())} of 343 rules, goodness ≥ {max(0.1, np.quantile(g, 0.75)):.2f})"
    )
    with pytest.raises(ValueError, match="expected the same number"):
        plot_single_fsvf(tmp_path / "x.png", fsvf.centres, fsvf.weights, trials, paths[:2],
                         targets, start, scores)  # fmt: skip


def test_plot_blocks_scores_on_the_fixed_0_to_9_axis(tmp_path: Path) -> None:
    runs = {"multiple FSVFs": [{"first": 1, "last": 100, "avg_score": 1.2, "avg_best_score": 0.4,
                                "avg_evals_to_best": 1.5}]}  # fmt: skip
    out = tmp_path / "fig14_15_blocks.png"
    fig = plot_blocks(out, runs)
    assert_png_size(out, (12.0, 4.8))
    scores_ax, evals_ax = fig.axes
    assert scores_ax.get_ylim() == (0.0, 9.0)  # not fitted to 0.4 … 1.2
    assert list(scores_ax.get_yticks()) == list(range(10))
    assert evals_ax.get_ylim()[0] == 0.0


# ---------------------------------------------------------------------- _plots: which figures


def synthetic_run(
    tmp_path: Path,
    units: list[int],
    *,
    single: bool,
    grid_shape: tuple[int, int, int] = (3, 4, 3),
) -> tuple[argparse.Namespace, KnowledgeStore, Any, FloatArray, RunSnapshots]:
    """A knowledge database of finished trials with ``units``, a stand-in for the loop, and the
    snapshots the trial loop would have kept."""
    tmp_path.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(7)
    params = SOMParams(grid_shape=grid_shape)
    som = SelfOrganizingMap.random(params, rng)
    som_before = som.reference.copy()
    fsvf = StateValueFunction(FSVFParams())
    store = KnowledgeStore(tmp_path / "knowledge.db")
    snapshots = RunSnapshots()
    targets, labels = offered_hands(rng, len(units))
    for unit, target, label in zip(units, targets, labels, strict=True):
        trial = store.start_trial(target, unit, label=label)
        best: tuple[int, FloatArray] | None = None
        for h in range(1, 4):
            trajectory = rng.uniform(-0.6, 0.6, (6, 4))
            score = int(rng.integers(0, 10))
            store.record_evaluation(trial, h, score, trajectory)
            fsvf.update(np.linspace([0.1, -0.3, 0.7], target, 6), float(score))
            if best is None or score < best[0]:
                best = (score, trajectory)
        assert best is not None
        store.finish_trial(trial, best[0], best[1], None)
        som.update(target)
        snapshots.trials.append(trial)
        snapshots.units.append(unit)
        snapshots.references.append(som.reference.copy())
        snapshots.weights.append(fsvf.weights.copy())
    loop = SimpleNamespace(
        som=som, som_params=params, fsvf_params=FSVFParams(), fsvf_for=lambda unit: fsvf
    )
    args = argparse.Namespace(
        out=tmp_path / "out",
        single_fsvf=single,
        compare=None,
        quiet=True,
        arm="single" if single else "multi",
    )
    return args, store, loop, som_before, snapshots


def run_plots(
    args: argparse.Namespace, store: KnowledgeStore, loop: Any, before: FloatArray,
    snapshots: RunSnapshots,
) -> tuple[list[str], dict[str, str]]:  # fmt: skip
    trials = store.trials()
    by_trial = scores_by_trial(store.evaluations())
    summary = {"blocks": block_summary(trials, by_trial)}
    with store:
        return _plots(args, store, loop, before, summary, snapshots)


MULTI_FIGURES = {"fig07_08_som.png", "fig10_units.png", "fig11_unit_distance.png",
                 "fig12_unit_scores.png", "fig13_fsvf.png", "fig13d_fsvf_over_time.png",
                 "fig14_15_blocks.png"}  # fmt: skip


def test_plots_of_the_multi_arm_include_fig11_and_not_fig16(tmp_path: Path) -> None:
    units = [8, 8, 3, 8, 20, 8, 8, 3]
    written, not_drawn = run_plots(*synthetic_run(tmp_path, units, single=False))
    assert set(written) == MULTI_FIGURES and not_drawn == {}
    for name in written:
        assert_png(tmp_path / "out" / name)
    assert not (tmp_path / "out" / "fig16_single_fsvf.png").exists()


def test_plots_of_the_single_arm_include_fig16_and_no_som_figure(tmp_path: Path) -> None:
    written, not_drawn = run_plots(*synthetic_run(tmp_path, [0] * 35, single=True))
    assert set(written) == {"fig12_unit_scores.png", "fig13_fsvf.png",
                            "fig13d_fsvf_over_time.png", "fig14_15_blocks.png",
                            "fig16_single_fsvf.png"}  # fmt: skip
    assert not_drawn == {}
    out = tmp_path / "out"
    assert_png_size(out / "fig16_single_fsvf.png", (12.5, 10.0))
    for name in ("fig07_08_som.png", "fig10_units.png", "fig11_unit_distance.png"):
        assert not (out / name).exists()


def test_plots_of_a_baseline_arm_draw_only_its_scores(tmp_path: Path) -> None:
    """A baseline (no SOM, no FSVF) gets its scores' figures; the others say why not."""
    args, *rest = synthetic_run(tmp_path, [0] * 10, single=False)
    args.arm = "memory"
    written, not_drawn = run_plots(args, *rest)
    assert set(written) == {"fig12_unit_scores.png", "fig14_15_blocks.png"}
    for name in ("fig07_08_som.png", "fig10_units.png", "fig11_unit_distance.png",
                 "fig13_fsvf.png", "fig13d_fsvf_over_time.png"):  # fmt: skip
        assert not_drawn[name] == "--arm memory is a baseline: it has no SOM and no FSVF"
        assert not (tmp_path / "out" / name).exists()


def test_plots_of_a_single_trial_skip_what_needs_two_and_say_why(tmp_path: Path) -> None:
    written, not_drawn = run_plots(*synthetic_run(tmp_path / "multi", [8], single=False))
    assert "fig11_unit_distance.png" not in written and "fig13d_fsvf_over_time.png" not in written
    assert not_drawn["fig11_unit_distance.png"] == "1 trial(s) in this run; the figure needs 2"
    assert "needs 2" in not_drawn["fig13d_fsvf_over_time.png"]
    assert {"fig07_08_som.png", "fig13_fsvf.png", "fig14_15_blocks.png"} <= set(written)
    written, not_drawn = run_plots(*synthetic_run(tmp_path / "single", [0], single=True))
    assert "fig16_single_fsvf.png" not in written
    assert "needs 2" in not_drawn["fig16_single_fsvf.png"]


def test_plots_on_a_grid_without_unit_9_use_the_busiest_unit_or_skip(
    tmp_path: Path, saved: SavedFigures
) -> None:
    run = synthetic_run(tmp_path / "small", [3, 3, 5, 3], single=False, grid_shape=(2, 2, 2))
    written, _ = run_plots(*run)
    assert "fig11_unit_distance.png" in written
    title = saved.figures["fig11_unit_distance.png"].axes[0].get_title()
    assert "unit 4 (counted from 1; index 3 from 0)" in title and "no unit 9" in title
    run = synthetic_run(tmp_path / "one", [0, 0, 0], single=False, grid_shape=(1, 1, 1))
    written, not_drawn = run_plots(*run)
    assert "fig11_unit_distance.png" not in written
    assert not_drawn["fig11_unit_distance.png"] == "no unit of the grid (1, 1, 1) has a neighbour"


def test_a_figure_that_fails_is_reported_and_the_others_are_drawn(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def broken(path: Path, *args: object, **kwargs: object) -> None:
        path.write_bytes(b"half a figure")
        raise RuntimeError("no ink")

    monkeypatch.setattr(handover_plots, "plot_blocks", broken)
    written, not_drawn = run_plots(*synthetic_run(tmp_path, [8, 8, 8], single=False))
    assert not_drawn == {"fig14_15_blocks.png": "failed: RuntimeError: no ink"}
    assert set(written) == MULTI_FIGURES - {"fig14_15_blocks.png"}
    assert not (tmp_path / "out" / "fig14_15_blocks.png").exists()  # no half-written file


def test_goodness_relative_to_the_usual_score_stretches_the_learned_contrast() -> None:
    w = np.array([0.45, 0.41, 0.47, 0.45])  # learned against the baseline: a few hundredths
    np.testing.assert_allclose(goodness(w), 1.0 - w / 0.9)  # the S/10 scale: all ~0.5
    rel = goodness(w, relative_to=0.45)
    np.testing.assert_allclose(rel, [0.5, 1.0, 0.25, 0.5])  # the best learned is 1
    # A shared stretch (the snapshots of one figure): the same weights, a wider span.
    np.testing.assert_allclose(goodness(w, relative_to=0.45, span=0.08), [0.5, 0.75, 0.375, 0.5])
    assert np.all(goodness(np.full(3, 0.45), relative_to=0.45) == 0.5)  # nothing learned yet


# ---------------------------------------------------------------------- the imitation's figures


def frames(rng: np.random.Generator, n: int, t0: float = 0.0) -> list[tuple[float, np.ndarray]]:
    """``n`` small RGB images, each with its time since the row's first (0.25 s apart)."""
    return [(t0 + 0.25 * k, rng.integers(0, 256, (30, 40, 3), dtype=np.uint8)) for k in range(n)]


def test_plot_strip_shows_each_frame_its_time_and_the_hand_path(tmp_path: Path) -> None:
    rng = np.random.default_rng(8)
    human, robot = frames(rng, 4), frames(rng, 3)  # a robot row one frame short
    path_px = np.column_stack([np.linspace(35, 5, 12), np.linspace(15, 16, 12)])
    path_px[[2, 7]] = np.nan  # frames where no hand was found: not drawn
    out = tmp_path / "strip.png"
    fig = imitation_plots.plot_strip(out, "right-to-left", human, robot, path_px)
    assert_png(out)
    assert len(fig.axes) == 2 * 4
    rows = np.array(fig.axes).reshape(2, 4)
    found = ~np.isnan(path_px).any(axis=1)
    for row, shots in enumerate((human, robot)):
        for k, ax in enumerate(rows[row]):
            assert not ax.axison  # images, no axes
            if k >= len(shots):  # nothing to show: an empty panel
                assert ax.get_images() == [] and ax.get_title() == ""
                continue
            t, image = shots[k]
            (shown,) = ax.get_images()
            np.testing.assert_array_equal(shown.get_array(), image)
            assert ax.get_title() == f"({row * 4 + k + 1}) t = {t:.2f} s"
            if row == 0:  # the person's frames: the detected hand path over them
                (line,) = ax.get_lines()
                np.testing.assert_allclose(xdata(line), path_px[found, 0])
                np.testing.assert_allclose(ydata(line), path_px[found, 1])
            else:
                assert ax.get_lines() == []
    assert fig.get_suptitle().startswith("right-to-left: the person (head camera, top)")


def gesture_row(kind: str, shift: float, error: float | None) -> dict[str, Any]:
    s = np.linspace(0.0, 1.0, 8)
    human = np.column_stack([np.full(8, 0.3), -0.2 - 0.2 * s + shift, 1.0 + 0.05 * s])
    robot = human[::2] + np.array([0.0, 0.01, -0.01])
    return {"kind": kind, "human_path": human.tolist(), "robot_path": robot.tolist(),
            "imitation_error": error}  # fmt: skip


def test_plot_paths_draws_the_first_learned_gesture_of_each_kind(tmp_path: Path) -> None:
    rows = [
        {"kind": "right-to-left", "human_path": [], "robot_path": None},  # not learned
        gesture_row("right-to-left", 0.0, 0.123),
        gesture_row("top-to-bottom", 0.1, None),  # no error measured: the kind alone
        gesture_row("right-to-left", 0.5, 0.9),  # not the first of its kind: not drawn
    ]
    out = tmp_path / "hand_paths.png"
    fig = imitation_plots.plot_paths(out, rows)
    assert_png(out)
    assert len(fig.axes) == 2
    names = ["person's hand (mapped)", "robot's hand", "start of the gesture"]
    for ax, r, title in zip(fig.axes, rows[1:3], (
        "right-to-left\nimitation error 0.12 (0 same shape, >1 other)", "top-to-bottom"),
        strict=True):  # fmt: skip
        assert ax.get_title() == title
        assert (ax.get_xlabel(), ax.get_ylabel()) == ("y (m)", "z (m)")
        h, b = np.array(r["human_path"]), np.array(r["robot_path"])
        person, hand, begin = ax.get_lines()
        assert [line.get_label() for line in (person, hand, begin)] == names
        np.testing.assert_allclose(np.column_stack(person.get_data()), h[:, 1:])
        np.testing.assert_allclose(np.column_stack(hand.get_data()), b[:, 1:])
        np.testing.assert_allclose(np.column_stack(begin.get_data()), h[:1, 1:])
        (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
        assert x0 > x1  # seen from in front of the robot: its right (−y) on the right
        assert x0 - x1 == pytest.approx(y1 - y0)  # one square window, the same scale
        both = np.vstack([h, b])
        assert np.all((both[:, 1] < x0) & (both[:, 1] > x1))
        assert np.all((both[:, 2] > y0) & (both[:, 2] < y1))
    assert legend_texts(fig.axes[0].get_legend()) == names
    assert fig.axes[1].get_legend() is None


def test_plot_timeline_draws_one_bar_per_activity_in_its_modes_lane(tmp_path: Path) -> None:
    timeline: list[dict[str, Any]] = [
        {"mode": "search", "t0": 0.0, "t1": 2.5, "kind": "right-to-left",
         "event": "person_found"},
        {"mode": "imitation", "t0": 2.5, "t1": 9.0, "kind": "right-to-left",
         "event": "learned", "label": "shown and imitated"},
        {"mode": "interaction", "t0": 9.0, "t1": 9.01, "kind": "top-to-bottom",
         "event": "recognised"},  # shorter than 0.05 s: drawn 0.05 s wide
        {"mode": "elsewhere", "t0": 9.01, "t1": 12.0, "kind": "circle",
         "event": "next_person"},  # not one of the three modes: below them
    ]  # fmt: skip
    out = tmp_path / "fig12_modes.png"
    fig = imitation_plots.plot_timeline(out, timeline)
    assert_png(out)
    (ax,) = fig.axes
    kinds = ["circle", "right-to-left", "top-to-bottom"]
    bars = [bar for bar in ax.patches if isinstance(bar, Rectangle)]
    assert (
        len(bars) == len(ax.patches) == len(timeline) + len(kinds)
    )  # the activities, then one per legend entry
    lanes = [0, 1, 2, -1]
    for bar, span, lane in zip(bars, timeline, lanes, strict=False):
        assert bar.get_x() == span["t0"]
        assert bar.get_width() == pytest.approx(max(span["t1"] - span["t0"], 0.05))
        assert bar.get_y() + bar.get_height() / 2 == pytest.approx(lane)
        colour = plt.get_cmap("tab10")(kinds.index(span["kind"]))
        assert bar.get_facecolor() == colour
    assert all(bar.get_width() == 0 for bar in bars[len(timeline) :])
    words = [(t.get_text(), t.get_position()) for t in ax.texts]
    assert words == [
        ("person found", (2.5, 0.38)), ("shown and imitated", (9.0, 1.38)),
        ("recognised", (9.01, 2.38)), ("next person", (12.0, -0.62)),
    ]  # fmt: skip
    assert [t.get_text() for t in ax.get_yticklabels()] == ["search", "imitation", "interaction"]
    assert ax.get_ylim() == (-0.6, 2.9)
    assert ax.get_xlabel() == "simulated time (s)"
    assert ax.get_title().startswith("Behaviour modes over time (seed 2004, Fig. 12)")
    assert legend_texts(ax.get_legend()) == kinds


def test_write_all_draws_the_strips_paths_and_timeline(tmp_path: Path, saved: SavedFigures) -> None:
    rng = np.random.default_rng(9)
    shots = frames(rng, 10, t0=3.0)
    path_px = np.column_stack([np.linspace(35, 5, 10), np.full(10, 15.0)])
    path_px[[0, 1]] = np.nan  # the hand is seen from the third frame on
    capture = SimpleNamespace(frames=[f for _, f in shots], times=[t for t, _ in shots],
                              path_px=path_px)  # fmt: skip
    strips = {"right-to-left": {"capture": capture, "robot": frames(rng, 4)}}
    rows = [gesture_row("right-to-left", 0.0, 0.2)]
    timeline = [{"mode": "search", "t0": 0.0, "t1": 1.0, "kind": "right-to-left",
                 "event": "person_found"}]  # fmt: skip
    written = imitation_plots.write_all(tmp_path, strips, rows, timeline)
    assert written == ["fig10_case1_right_to_left.png", "hand_paths.png", "fig12_modes.png"]
    for name in written:
        assert_png(tmp_path / name)
    # Four frames evenly over those where the hand was seen (2 … 9), timed from the first.
    strip = saved.figures["fig10_case1_right_to_left.png"]
    picks = [2, 4, 6, 9]
    for ax, i in zip(strip.axes[:4], picks, strict=True):
        np.testing.assert_array_equal(ax.get_images()[0].get_array(), capture.frames[i])
        assert ax.get_title().endswith(f"t = {capture.times[i] - capture.times[2]:.2f} s")
    (tmp_path / "none").mkdir()  # (the experiment's output directory exists)
    assert imitation_plots.write_all(tmp_path / "none", {}, rows) == ["hand_paths.png"]
