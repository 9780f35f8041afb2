"""The experiment's figures (seed 2005 Figs 7–16) are written as decodable, non-blank PNGs."""

from __future__ import annotations

import argparse
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import cv2
import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.figure import Figure

from hubotd.experiments import handover_plots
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

STANDING = np.array([0.45, -0.20, 1.05])
SEATED = np.array([0.40, -0.15, 0.75])


def assert_png(path: Path) -> None:
    assert path.is_file()
    assert path.read_bytes()[:8] == PNG_SIGNATURE
    image = cv2.imread(str(path))
    assert image is not None, f"{path} does not decode"
    height, width = image.shape[:2]
    assert height > 100 and width > 100
    assert np.ptp(image) > 0, f"{path} is a single flat colour"
    assert plt.get_fignums() == [], "the figure was left open"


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
    out = tmp_path / "figs" / "som.png"  # the parent directory is created
    plot_som(out, before, som.reference, params.grid_shape, targets, labels)
    assert_png(out)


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
    plot_unit_history(out, units, 36)
    assert_png(out)


def test_plot_unit_scores(tmp_path: Path) -> None:
    trials = [t for t in range(1, 31) for _ in range(1 + t % 3)]
    rng = np.random.default_rng(2)
    scores = np.clip(np.linspace(7, 1, len(trials)) + rng.normal(0, 1, len(trials)), 0, 9)
    out = tmp_path / "scores.png"
    plot_unit_scores(out, 8, trials, scores.round().astype(int).tolist())
    assert_png(out)


def test_plot_unit_scores_with_evaluation_counts_and_empty(tmp_path: Path) -> None:
    out = tmp_path / "scores_counts.png"
    plot_unit_scores(out, 0, list(range(1, 21)), [9 - i % 10 for i in range(20)])
    assert_png(out)
    empty = tmp_path / "scores_empty.png"
    plot_unit_scores(empty, 0, [], [])
    assert_png(empty)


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
    plot_fsvf_boxes(out, fsvf.centres, fsvf.weights, hand_path, start, STANDING, 8)
    assert_png(out)


def test_plot_fsvf_boxes_without_a_hand_path(tmp_path: Path) -> None:
    fsvf = trained_fsvf()
    out = tmp_path / "fsvf_no_path.png"
    plot_fsvf_boxes(out, fsvf.centres, fsvf.weights, None, np.zeros(3), SEATED, 0)
    assert_png(out)


def test_plot_fsvf_boxes_untrained_shows_every_rule(tmp_path: Path) -> None:
    fsvf = StateValueFunction(FSVFParams())  # every weight 0.45: all ties at goodness 0.5
    out = tmp_path / "fsvf_untrained.png"
    plot_fsvf_boxes(out, fsvf.centres, fsvf.weights, None, np.zeros(3), SEATED, 3)
    assert_png(out)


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
    plot_blocks(out, {"multiple FSVFs": blocks(3)})
    assert_png(out)


def test_plot_blocks_two_runs_of_different_lengths(tmp_path: Path) -> None:
    out = tmp_path / "blocks2.png"
    runs = {"multiple FSVFs": blocks(3), "single FSVF": blocks(2, last=150)}
    plot_blocks(out, runs)
    assert_png(out)


# ---------------------------------------------------------------------- issue 15: the figures
# checked against what they show (the figure is caught as it is saved) and the PNG's size.


class SavedFigures:
    """Every figure the plotting module saves, by file name (they are closed, still readable)."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.figures: dict[str, Figure] = {}
        savefig = Figure.savefig

        # Caught where every figure is written to its file: matplotlib's own savefig.
        def keep(fig: Figure, fname: Any, *args: Any, **kwargs: Any) -> None:
            savefig(fig, fname, *args, **kwargs)
            self.figures[Path(fname).name] = fig

        monkeypatch.setattr(Figure, "savefig", keep)

    def texts(self, name: str) -> list[str]:
        fig = self.figures[name]
        found = [t.get_text() for t in fig.texts] + [fig.get_suptitle()]
        for ax in fig.axes:
            found += [t.get_text() for t in ax.texts]
            found += [ax.get_title()]
        return found


@pytest.fixture
def saved(monkeypatch: pytest.MonkeyPatch) -> SavedFigures:
    return SavedFigures(monkeypatch)


def assert_png_size(path: Path, figsize: tuple[float, float]) -> None:
    """A decodable, non-blank PNG of ``figsize`` inches at the module's DPI."""
    assert_png(path)
    image = cv2.imread(str(path))
    assert image.shape[:2] == (round(figsize[1] * DPI), round(figsize[0] * DPI))


def test_spread_cm_is_the_per_axis_standard_deviation_in_cm() -> None:
    points = np.array([[0.0, 1.0, 0.5], [0.2, 1.0, 0.5], [0.4, 1.0, 0.5]])
    np.testing.assert_allclose(spread_cm(points), [100 * np.std([0.0, 0.2, 0.4]), 0.0, 0.0])
    np.testing.assert_allclose(spread_cm(STANDING), [0.0, 0.0, 0.0])


def test_plot_som_numbers_the_trained_units_from_0_and_states_the_spread(
    tmp_path: Path, saved: SavedFigures
) -> None:
    rng = np.random.default_rng(3)
    params = SOMParams()
    targets, labels = offered_hands(rng, 80)
    before = SelfOrganizingMap.random(params, rng).reference.copy()
    # A map contracted onto the targets' mean: a quarter of their spread on every axis.
    after = targets.mean(axis=0) + 0.25 * (rng.standard_normal((36, 3)) * targets.std(axis=0))
    out = tmp_path / "fig07_08_som.png"
    plot_som(out, before, after, params.grid_shape, targets, labels)
    assert_png_size(out, (13.5, 9.4))
    fig = saved.figures["fig07_08_som.png"]
    rows = np.array(fig.axes[:6]).reshape(2, 3)
    for ax in rows[1]:  # every unit's index, from 0, next to it in the "after" row
        numbers = sorted(int(t.get_text()) for t in ax.texts if t.get_text().isdigit())
        assert numbers == list(range(36))
    for ax in rows[0]:  # not in the "before" row
        assert not [t for t in ax.texts if t.get_text().isdigit()]
    caption = next(t for t in saved.texts("fig07_08_som.png") if t.startswith("Spread σ"))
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


def test_plot_unit_distance_draws_each_neighbour_and_their_mean(
    tmp_path: Path, saved: SavedFigures
) -> None:
    params = SOMParams()
    trials, refs = reference_history(40, params)
    assert np.ptp(refs[:, 8]) > 0.0  # the map moved
    out = tmp_path / "fig11_unit_distance.png"
    plot_unit_distance(out, trials, refs, params.grid_shape, 8, why="the paper's unit 9")
    assert_png_size(out, (9.0, 4.8))
    (ax,) = saved.figures["fig11_unit_distance.png"].axes
    lines = {line.get_label(): line for line in ax.get_lines()}
    assert set(lines) == {"index 5 (unit 6)", "index 7 (unit 8)", "index 11 (unit 12)",
                          "index 20 (unit 21)", "mean"}  # fmt: skip
    d = np.linalg.norm(refs[:, [5, 7, 11, 20]] - refs[:, [8]], axis=2)
    np.testing.assert_allclose(lines["index 20 (unit 21)"].get_ydata(), d[:, 3])
    np.testing.assert_allclose(lines["mean"].get_ydata(), d.mean(axis=1))
    np.testing.assert_array_equal(lines["mean"].get_xdata(), trials)
    assert "unit 9 (counted from 1; index 8 from 0)" in ax.get_title()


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


def test_plot_fsvf_over_time_four_snapshots_on_one_scale(
    tmp_path: Path, saved: SavedFigures
) -> None:
    fsvf, history = fsvf_history(20)
    trials = list(range(101, 121))
    out = tmp_path / "fig13d_fsvf_over_time.png"
    plot_fsvf_over_time(out, fsvf.centres, trials, history, 8)
    assert_png_size(out, (3.6 * 4 + 1.6, 7.6))
    fig = saved.figures["fig13d_fsvf_over_time.png"]
    panels, colourbar = fig.axes[:8], fig.axes[8:]
    assert len(colourbar) == 1
    titles = [ax.get_title() for ax in panels[:4]]  # the top row: after 2, 8, 14, 20 trials
    for title, (trial, k) in zip(titles, ((102, 2), (108, 8), (114, 14), (120, 20)), strict=True):
        assert title.startswith(f"after trial {trial} ({k} of 20)")
    # The good path's rules are learned trial by trial: more of them are drawn later.
    counts = [int(t.split("\n")[1].split(" rules")[0]) for t in titles]
    assert counts == sorted(counts) and counts[-1] > counts[0]
    assert "unit 9 (counted from 1)" in fig.get_suptitle()


def test_plot_fsvf_over_time_with_two_trials_and_with_none(tmp_path: Path) -> None:
    fsvf, history = fsvf_history(2)
    out = tmp_path / "two.png"
    plot_fsvf_over_time(out, fsvf.centres, [5, 9], history, 0)
    assert_png_size(out, (3.6 * 2 + 1.6, 7.6))  # two columns: no snapshot is drawn twice
    with pytest.raises(ValueError, match="no snapshot"):
        plot_fsvf_over_time(tmp_path / "none.png", fsvf.centres, [], [], 0)
    with pytest.raises(ValueError, match="2 trials but 1"):
        plot_fsvf_over_time(tmp_path / "bad.png", fsvf.centres, [1, 2], history[:1], 0)


def test_plot_single_fsvf_draws_the_last_trials_paths_and_scores(
    tmp_path: Path, saved: SavedFigures
) -> None:
    rng = np.random.default_rng(6)
    fsvf = trained_fsvf()
    targets, _ = offered_hands(rng, 30)
    start = np.array([0.0, -0.3, 0.6])
    paths = [np.linspace(start + 0.05, t, 6) for t in targets]
    trials = list(range(271, 301))
    scores = [rng.integers(0, 10, int(rng.integers(1, 6))).tolist() for _ in trials]
    out = tmp_path / "fig16_single_fsvf.png"
    plot_single_fsvf(out, fsvf.centres, fsvf.weights, trials, paths, targets, start, scores)
    assert_png_size(out, (12.5, 10.0))
    fig = saved.figures["fig16_single_fsvf.png"]
    views, history = fig.axes[:3], fig.axes[3]
    for ax in views:  # one line per trial's best path (start, then its 6 hand positions)
        drawn = [line for line in ax.get_lines() if line.get_label().startswith("_")]
        assert len(drawn) == 30
        assert all(len(line.get_xdata()) == 7 for line in drawn)
    (best,) = [line for line in history.get_lines() if line.get_label() == "best of trial"]
    np.testing.assert_array_equal(best.get_ydata(), [min(s) for s in scores])
    np.testing.assert_array_equal(best.get_xdata(), trials)
    assert history.get_ylim() == (-0.5, 9.5)
    assert "single FSVF (index 0; no SOM)" in fig.get_suptitle()
    with pytest.raises(ValueError, match="expected the same number"):
        plot_single_fsvf(tmp_path / "x.png", fsvf.centres, fsvf.weights, trials, paths[:2],
                         targets, start, scores)  # fmt: skip


def test_plot_blocks_scores_on_the_fixed_0_to_9_axis(tmp_path: Path, saved: SavedFigures) -> None:
    runs = {"multiple FSVFs": [{"first": 1, "last": 100, "avg_score": 1.2, "avg_best_score": 0.4,
                                "avg_evals_to_best": 1.5}]}  # fmt: skip
    out = tmp_path / "fig14_15_blocks.png"
    plot_blocks(out, runs)
    assert_png_size(out, (12.0, 4.8))
    scores_ax, evals_ax = saved.figures["fig14_15_blocks.png"].axes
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
    args = argparse.Namespace(out=tmp_path / "out", single_fsvf=single, compare=None, quiet=True)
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
