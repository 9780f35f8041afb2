"""SSGA-2 of seed 2004 §2.3 on Hubot's right arm (the URDF's FK): the image→workspace mapping,
arc-length resampling, and trajectories that follow a person's hand path."""

from __future__ import annotations

import numpy as np
import pytest

from hubotd.planning.kinematics import arm
from hubotd.planning.ssga2 import (
    ImageToWorkspace,
    ImitationGA,
    SSGA2Params,
    imitation_targets,
    resample_path,
)
from hubotd.sim_backend.people import gesture_offsets

ARM = arm("r")
LIMITS = np.column_stack([ARM.lower, ARM.upper])
REST = np.zeros(4)  # arm hanging: inside the joint limits
PX_PER_M = 250.0  # the person's gesture plane in the 160 × 120 image (~1 m from the camera)


def gesture_pixels(
    kind: str, size: float = 0.3, frames: int = 20, noise: float = 0.0, seed: int = 0
) -> np.ndarray:
    """G(t) (frames, 2) of a person's gesture as the camera sees it: their left is the image's
    right (u grows), up is up (v falls)."""
    left, up = gesture_offsets(kind, np.linspace(0.0, 1.0, frames), size).T
    g = np.column_stack([80.0 + PX_PER_M * left, 60.0 - PX_PER_M * up])
    out: np.ndarray = g + np.random.default_rng(seed).normal(0.0, noise, g.shape)
    return out


def planner(seed: int = 0, params: SSGA2Params | None = None) -> ImitationGA:
    return ImitationGA(params or SSGA2Params(), ARM.positions, LIMITS, np.random.default_rng(seed))


def mean_error(ga: ImitationGA, trajectory: np.ndarray, targets: np.ndarray) -> float:
    return float(np.linalg.norm(ga.hand_path(trajectory) - targets, axis=1).mean())


# ---------------------------------------------------------------------- mapping


def test_the_mapping_is_mirror_like() -> None:
    mapping = ImageToWorkspace()
    centre = mapping.map(np.array([[80.0, 60.0]]))[0]
    assert centre.tolist() == pytest.approx([0.30, -0.19, 0.95])
    # A person's right-to-left is left to right in the image; the robot's hand then moves
    # toward its own right (−y): the same way in the world as the person's, as in a mirror.
    path = mapping.map(gesture_pixels("right-to-left"))
    assert path[0, 1] > path[-1, 1]
    assert path[-1, 1] - path[0, 1] == pytest.approx(-0.3 * PX_PER_M * mapping.scale)
    np.testing.assert_allclose(path[:, [0, 2]], np.tile([0.30, 0.95], (len(path), 1)))
    # Top to bottom stays top to bottom: image rows grow downwards, z upwards.
    down = mapping.map(gesture_pixels("top-to-bottom"))
    assert down[0, 2] > down[-1, 2]
    np.testing.assert_allclose(down[:, 1], -0.19)
    # One scale for both axes (a circle stays round), width metres across the image.
    corners = mapping.map(np.array([[0.0, 0.0], [160.0, 120.0]]))
    assert corners[0].tolist() == pytest.approx([0.30, -0.04, 0.95 + 0.1125])
    assert corners[1].tolist() == pytest.approx([0.30, -0.34, 0.95 - 0.1125])
    # The anatomical copy moves toward the robot's left instead; frames without a hand stay NaN.
    anatomical = ImageToWorkspace(mirror=False).map(gesture_pixels("right-to-left"))
    assert anatomical[0, 1] < anatomical[-1, 1]
    assert np.isnan(mapping.map(np.array([[np.nan, np.nan]]))).all()
    with pytest.raises(ValueError):
        mapping.map(np.zeros((4, 3)))
    with pytest.raises(ValueError):
        ImageToWorkspace(width=0.0)


def test_every_mapped_point_is_reachable() -> None:
    """The corners and the centre of the image, each held still, are reached (measured
    4–13 mm after the default 2,000 evaluations)."""
    mapping = ImageToWorkspace()
    pixels = np.array([[0.0, 0.0], [160.0, 0.0], [0.0, 120.0], [160.0, 120.0], [80.0, 60.0]])
    ga = planner(seed=1)
    for corner in mapping.map(pixels):
        targets = np.tile(corner, (4, 1))
        trajectory, _ = ga.plan(REST, targets)
        assert mean_error(ga, trajectory, targets) < 0.02


def test_resample_path_by_arc_length() -> None:
    # An L: 3 along x, then 1 along y (length 4): 5 points every 1.
    path = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 1.0]])
    np.testing.assert_allclose(
        resample_path(path, 5), [[0, 0], [1, 0], [2, 0], [3, 0], [3, 1]], atol=1e-12
    )
    # Sampling density does not matter, only the length along the path.
    dense = np.column_stack([np.linspace(0.0, 3.0, 100) ** 2 / 3.0, np.zeros(100)])
    np.testing.assert_allclose(resample_path(dense, 4)[:, 0], [0.0, 1.0, 2.0, 3.0], atol=1e-9)
    # NaN rows (no hand) are skipped, repeated points too; a still hand gives its point.
    gappy = np.array([[0.0, 0.0], [np.nan, np.nan], [1.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    np.testing.assert_allclose(resample_path(gappy, 3), [[0, 0], [1, 0], [2, 0]])
    np.testing.assert_allclose(resample_path(np.ones((6, 3)), 4), np.ones((4, 3)))
    with pytest.raises(ValueError):
        resample_path(path, 1)
    with pytest.raises(ValueError):
        resample_path(np.full((3, 2), np.nan), 4)
    with pytest.raises(ValueError):
        resample_path(np.zeros(5), 4)


# ---------------------------------------------------------------------- the GA


@pytest.mark.parametrize("kind", ["top-to-bottom", "right-to-left"])
def test_the_planned_hand_path_follows_the_persons(kind: str) -> None:
    mapping = ImageToWorkspace()
    targets = imitation_targets(gesture_pixels(kind, noise=1.0), mapping, 4)
    ga = planner()
    trajectory, fitness = ga.plan(REST, targets)
    assert trajectory.shape == (4, 4)
    assert ga.evaluations == SSGA2Params().evaluations
    assert mean_error(ga, trajectory, targets) < 0.02  # measured ~6 mm
    terms = ga.evaluate(trajectory[None])
    assert fitness == pytest.approx(terms.fitness[0])
    assert terms.fitness[0] == pytest.approx(terms.reach[0] + 0.01 * terms.motion[0])
    hands = ga.hand_path(trajectory)
    if kind == "right-to-left":  # mirror-like: toward the robot's right
        assert np.all(np.diff(hands[:, 1]) < 0.0)
    else:
        assert np.all(np.diff(hands[:, 2]) < 0.0)


def test_the_best_never_gets_worse() -> None:
    targets = imitation_targets(gesture_pixels("circle", frames=40), ImageToWorkspace(), 4)
    ga = planner(seed=2)
    ga.start(REST, targets)
    bests = [ga.best()[1]]
    for _ in range(4):
        bests.append(ga.evolve(300)[1])
    assert bests == sorted(bests, reverse=True) and bests[-1] < bests[0]
    assert np.all(np.diff(ga.history) <= 0.0)  # after every steady-state step
    assert len(ga.history) == 1 + 1200 // ga.params.children_per_step
    # Across trials: each plan seeded with the stored best (eq. 10, the seed kept) is no worse.
    trajectory, fitness = ga.best()
    for seed in range(3):
        again = planner(seed=10 + seed)
        trajectory, better = again.plan(REST, targets, trajectory, evaluations=200)
        assert better <= fitness
        fitness = better


def test_a_stored_trajectory_starts_better_than_scratch() -> None:
    mapping = ImageToWorkspace()
    # The gesture was learned from one showing; now the person shows it again, a little
    # bigger and noisier.
    stored, _ = planner(seed=3).plan(
        REST, imitation_targets(gesture_pixels("right-to-left", size=0.3), mapping, 4)
    )
    targets = imitation_targets(gesture_pixels("right-to-left", 0.34, noise=2.0), mapping, 4)
    seeded, scratch = planner(seed=4), planner(seed=4)
    seeded.start(REST, targets, stored)
    scratch.start(REST, targets)
    assert seeded.history[0] < scratch.history[0]
    assert np.median(seeded.fitness) < np.median(scratch.fitness)  # the whole population


def test_genes_stay_within_the_joint_limits() -> None:
    targets = imitation_targets(gesture_pixels("wave", frames=30), ImageToWorkspace(), 4)
    ga = planner(seed=5)
    # A seed far outside the limits is clipped into them, and so is every child.
    outside = np.tile(ARM.upper + 1.0, (4, 1))
    ga.start(REST, targets, outside)
    ga.evolve(500)
    assert np.all(ga.population >= ARM.lower) and np.all(ga.population <= ARM.upper)
    ga.start(REST, targets)
    ga.evolve(500)
    assert np.all(ga.population >= ARM.lower) and np.all(ga.population <= ARM.upper)


def test_same_seed_same_trajectory() -> None:
    targets = imitation_targets(gesture_pixels("top-to-bottom"), ImageToWorkspace(), 4)
    a, fa = planner(seed=6).plan(REST, targets, evaluations=300)
    b, fb = planner(seed=6).plan(REST, targets, evaluations=300)
    np.testing.assert_array_equal(a, b)
    assert fa == fb


def test_bad_inputs_raise() -> None:
    ga = planner()
    with pytest.raises(RuntimeError):
        ga.best()
    targets = np.tile([0.3, -0.19, 0.95], (4, 1))
    with pytest.raises(ValueError, match="initial configuration"):
        ga.start(np.zeros(3), targets)
    with pytest.raises(ValueError, match="targets"):
        ga.start(REST, np.zeros((3, 3)))
    with pytest.raises(ValueError, match="targets"):
        ga.start(REST, np.full((4, 3), np.nan))
    with pytest.raises(ValueError, match="seed trajectory"):
        ga.start(REST, targets, np.zeros((6, 4)))
    ga.start(REST, targets)
    with pytest.raises(ValueError):
        ga.evolve(-1)
    with pytest.raises(ValueError):
        ga.hand_path(np.zeros((4, 3)))
    with pytest.raises(ValueError, match="joint limits"):
        ImitationGA(SSGA2Params(), ARM.positions, LIMITS[:3], np.random.default_rng(0))
    for bad in (
        {"children_per_step": 200},
        {"crossover_rate": 1.5},
        {"init_noise": (0.1, 0.1)},
        {"motion_weight": -1.0},
        {"configurations": 1},
    ):
        with pytest.raises(ValueError):
            SSGA2Params(**bad)
