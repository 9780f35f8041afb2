"""The fuzzy state-value function of seed 2005 §2.4: eq. 6–8 as a contraction, eq. 9 learning."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hubotd.knowledge.fsvf import StateValueFunction, value_rule_by_rule
from hubotd.knowledge.params import FSVFParams, WorkspaceBox

PARAMS = FSVFParams()
LO = PARAMS.workspace.lower_array
HI = PARAMS.workspace.upper_array

# A displayed trajectory's hand path: hanging beside the body, then out to a standing person.
HAND_PATH = np.linspace([0.0, -0.19, 0.5], [0.4, -0.25, 0.95], 6)


def random_fsvf(rng: np.random.Generator, *, partition: bool) -> StateValueFunction:
    """Random weights; with ``partition``, random centres and widths too (not a regular grid)."""
    weights = rng.uniform(0.0, 0.9, (7, 7, 7))
    if not partition:
        return StateValueFunction(PARAMS, weights=weights)
    centres = np.sort(rng.uniform(LO[:, None], HI[:, None], (3, 7)), axis=1)
    widths = rng.uniform(0.002, 0.05, (3, 7))
    return StateValueFunction(PARAMS, centres=centres, widths=widths, weights=weights)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 40), partition=st.booleans())
def test_contraction_equals_the_343_rule_loop(seed: int, n: int, partition: bool) -> None:
    rng = np.random.default_rng(seed)
    fsvf = random_fsvf(rng, partition=partition)
    margin = 0.1 * (HI - LO)  # inside the box and a little beyond it
    points = rng.uniform(LO - margin, HI + margin, (n, 3))
    np.testing.assert_allclose(
        fsvf.value(points), value_rule_by_rule(fsvf, points), rtol=0, atol=1e-12
    )


def test_contraction_equals_the_loop_on_a_population_sized_batch() -> None:
    rng = np.random.default_rng(7)
    fsvf = random_fsvf(rng, partition=False)
    points = rng.uniform(LO, HI, (200, 6, 3))  # 200 trajectories × 6 configurations
    v = fsvf.value(points)
    assert v.shape == (200, 6)
    np.testing.assert_allclose(v.reshape(-1), value_rule_by_rule(fsvf, points), rtol=0, atol=1e-12)
    # A weighted average of weights in [0, 0.9] stays in [0, 0.9].
    assert np.all((v >= 0.0) & (v <= 0.9))


def test_eq_9_update_at_one_point_matches_a_hand_computation() -> None:
    rng = np.random.default_rng(8)
    fsvf = random_fsvf(rng, partition=False)
    before = fsvf.weights.copy()
    x = np.array([0.31, -0.22, 0.97])
    score = 2

    # Eq. 6–8 rule by rule with scalars.
    mu = np.empty((7, 7, 7))
    for a in range(7):
        for b in range(7):
            for c in range(7):
                mu[a, b, c] = math.prod(
                    math.exp(-((x[i] - fsvf.centres[i, s]) ** 2) / fsvf.widths[i, s])
                    for i, s in enumerate((a, b, c))
                )
    total = float(mu.sum())
    v = float((before * mu).sum()) / total
    expected = before + 0.05 * (score / 10.0 - v) * mu / total

    returned = fsvf.update_point(x, score)

    assert returned == pytest.approx(v, abs=1e-14)
    np.testing.assert_allclose(fsvf.weights, expected, rtol=0, atol=1e-14)
    # The sign: a score better (lower) than the estimate lowers v there.
    assert fsvf.value(x) < v


def test_update_applies_eq_9_at_each_hand_position_in_order() -> None:
    rng = np.random.default_rng(9)
    one_by_one = random_fsvf(rng, partition=False)
    batch = StateValueFunction(PARAMS, weights=one_by_one.weights.copy())
    for p in HAND_PATH:
        one_by_one.update_point(p, 6)
    batch.update(HAND_PATH, 6)
    np.testing.assert_array_equal(batch.weights, one_by_one.weights)


def test_repeated_scores_make_v_approach_a_tenth_of_the_score_along_the_path() -> None:
    fsvf = StateValueFunction(PARAMS)
    v0 = PARAMS.initial_value
    assert fsvf.value(HAND_PATH) == pytest.approx(np.full(6, v0))
    errors = []
    for _ in range(1000):
        fsvf.update(HAND_PATH, 3)
        errors.append(float(np.max(np.abs(fsvf.value(HAND_PATH) - 0.3))))
    assert errors[-1] < 0.005
    assert errors[-1] < errors[200] < errors[10] < errors[0]
    # Far from the path the function has not learned: it still holds its initial value.
    assert fsvf.value(np.array([0.6, 0.25, 1.4])) == pytest.approx(v0, abs=1e-3)


def test_far_outside_the_box_v_is_finite_and_the_nearest_rule_weight() -> None:
    rng = np.random.default_rng(10)
    fsvf = random_fsvf(rng, partition=False)
    far = np.array([[1e3, -1e3, 1e3], [-50.0, 50.0, -50.0], [1e6, 0.0, 0.0]])
    v = fsvf.value(far)
    assert np.all(np.isfinite(v))
    # Underflow of every μ is what the guard is for: the plain eq. 8 gives 0/0 there.
    with np.errstate(invalid="ignore"):
        assert np.isnan(value_rule_by_rule(fsvf, far[:1]))[0]
    assert v[0] == pytest.approx(fsvf.weights[6, 0, 6])
    assert v[1] == pytest.approx(fsvf.weights[0, 6, 0])
    # A batch mixing near and far points still gives the near ones exactly.
    near = rng.uniform(LO, HI, (5, 3))
    mixed = fsvf.value(np.vstack([near, far]))
    np.testing.assert_allclose(mixed[:5], value_rule_by_rule(fsvf, near), rtol=0, atol=1e-12)


def test_default_partition_covers_the_workspace_with_crossing_at_one_half() -> None:
    box = WorkspaceBox(lower=(0.0, 0.0, 0.0), upper=(0.6, 0.6, 0.6))
    fsvf = StateValueFunction(FSVFParams(workspace=box))
    np.testing.assert_allclose(fsvf.centres[0], np.linspace(0.0, 0.6, 7))
    midway = np.array([0.05, 0.05, 0.05])  # halfway between the first two centres
    m, _ = fsvf.memberships(midway.reshape(1, 3))
    np.testing.assert_allclose(m[:, :2, 0], 0.5, atol=1e-12)


def test_state_round_trips_through_plain_arrays() -> None:
    rng = np.random.default_rng(11)
    fsvf = random_fsvf(rng, partition=True)
    again = StateValueFunction.from_arrays(PARAMS, fsvf.to_arrays())
    points = rng.uniform(LO, HI, (50, 3))
    np.testing.assert_array_equal(again.value(points), fsvf.value(points))


def test_scores_outside_0_to_9_and_bad_shapes_are_refused() -> None:
    fsvf = StateValueFunction(PARAMS)
    with pytest.raises(ValueError, match="score"):
        fsvf.update(HAND_PATH, 10)
    with pytest.raises(ValueError, match="points"):
        fsvf.value(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="weights"):
        StateValueFunction(PARAMS, weights=np.zeros((7, 7)))


def test_a_non_finite_hand_position_is_refused_and_leaves_the_weights() -> None:
    """A NaN hand position would spread NaN to every rule's weight through eq. 9."""
    fsvf = StateValueFunction(PARAMS)
    before = fsvf.weights.copy()
    with pytest.raises(ValueError, match="finite"):  # all or nothing: the first point neither
        fsvf.update(np.array([[0.3, -0.2, 1.0], [math.nan, 0.0, 1.0]]), 3)
    with pytest.raises(ValueError, match="finite"):
        fsvf.update_point(np.array([math.inf, 0.0, 1.0]), 3)
    np.testing.assert_array_equal(fsvf.weights, before)


def test_against_a_baseline_eq_9_learns_better_or_worse_than_usual() -> None:
    params = FSVFParams(target="baseline", initial_value=0.45)
    fsvf = StateValueFunction(params)
    assert fsvf.learning_target(3, baseline=5.0) == pytest.approx(0.25)
    assert fsvf.learning_target(7, baseline=5.0) == pytest.approx(0.65)
    assert fsvf.learning_target(3) == pytest.approx(0.3)  # no baseline: the paper's S/10
    point = np.array([0.3, -0.2, 0.9])
    for _ in range(400):
        fsvf.update_point(point, 3, baseline=5.0)
    assert fsvf.value(point) == pytest.approx(0.25, abs=0.01)
    far = np.array([0.0, 0.2, 1.35])  # untried: still the initial value, not pulled below
    assert fsvf.value(far) == pytest.approx(0.45, abs=0.01)
    # A score as usual changes nothing where nothing was learned.
    fresh = StateValueFunction(params)
    fresh.update(np.array([point, far]), 5, baseline=5.0)
    np.testing.assert_allclose(fresh.weights, 0.45)


@pytest.mark.parametrize("baseline", [-0.1, 9.5, float("nan")])
def test_a_baseline_outside_the_scores_is_refused(baseline: float) -> None:
    fsvf = StateValueFunction(FSVFParams())
    before = fsvf.weights.copy()
    with pytest.raises(ValueError, match="baseline"):
        fsvf.update(np.array([[0.3, -0.2, 0.9]]), 4, baseline=baseline)
    np.testing.assert_array_equal(fsvf.weights, before)


def test_an_unknown_learning_target_is_refused() -> None:
    with pytest.raises(ValueError, match="target 'mean'"):
        FSVFParams(target="mean")
