"""The experiment's figures (seed 2005 Figs 7–15) are written as decodable, non-blank PNGs."""

from __future__ import annotations

from pathlib import Path

import cv2
import matplotlib.pyplot as plt
import numpy as np
import pytest

from hubotd.experiments.handover_plots import (
    goodness,
    grid_edges,
    plot_blocks,
    plot_fsvf_boxes,
    plot_som,
    plot_unit_history,
    plot_unit_scores,
    running_mean,
)
from hubotd.knowledge.fsvf import StateValueFunction
from hubotd.knowledge.params import FloatArray, FSVFParams, SOMParams
from hubotd.knowledge.som import SelfOrganizingMap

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
