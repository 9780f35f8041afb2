"""The SOM of seed 2005 §2.3 clusters hand targets on its 3-D grid (eq. 3–5)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from hubotd.knowledge.params import FloatArray, SOMParams, WorkspaceBox
from hubotd.knowledge.som import SelfOrganizingMap

# Two postures of the person (standing: chest height; seated: lower), as in the paper's Fig. 9.
STANDING = np.array([0.45, -0.20, 1.05])
SEATED = np.array([0.40, -0.15, 0.75])
SPREAD = np.array([0.04, 0.05, 0.04])


def offered_hands(rng: np.random.Generator, n: int) -> FloatArray:
    centre = np.where(rng.random(n)[:, None] < 0.5, STANDING, SEATED)
    hands: FloatArray = centre + rng.normal(0.0, SPREAD, (n, 3))
    return hands


def test_training_on_two_postures_lowers_quantization_and_topographic_error() -> None:
    rng = np.random.default_rng(0)
    som = SelfOrganizingMap.random(SOMParams(), rng)
    held_out = offered_hands(rng, 400)
    qe0 = som.quantization_error(held_out)
    te0 = som.topographic_error(held_out)
    te0_26 = som.topographic_error(held_out, connectivity=26)

    som.train(offered_hands(rng, 300))  # one update per trial, the paper's 300 trials

    qe1 = som.quantization_error(held_out)
    te1 = som.topographic_error(held_out)
    te1_26 = som.topographic_error(held_out, connectivity=26)
    assert qe1 < 0.7 * qe0
    assert te1 < te0 - 0.3
    assert te1_26 < te0_26
    assert som.updates == 300


def test_a_cluster_centre_selects_a_unit_lying_near_it() -> None:
    rng = np.random.default_rng(1)
    som = SelfOrganizingMap.random(SOMParams(), rng)
    som.train(offered_hands(rng, 300))
    for centre in (STANDING, SEATED):
        k = som.winner(centre)
        # Within the cluster's own spread (σ 4-5 cm): the map covers each cluster with several
        # units rather than piling one on its centre (seeds 1-5: 1.0-3.1 cm).
        assert np.linalg.norm(som.reference[k] - centre) < 0.04
    # The two postures are told apart: different units.
    assert som.winner(STANDING) != som.winner(SEATED)


def test_learning_rate_decays_from_0_3_to_0_02_then_stays() -> None:
    params = SOMParams()
    som = SelfOrganizingMap.random(params, np.random.default_rng(2))
    rates = [som.learning_rate(t) for t in range(params.decay_updates + 50)]
    assert rates[0] == pytest.approx(0.3, abs=1e-15)
    assert rates[params.decay_updates] == pytest.approx(0.02, abs=1e-15)
    assert all(a > b for a, b in itertools.pairwise(rates[: params.decay_updates + 1]))
    assert rates[-1] == pytest.approx(0.02, abs=1e-15)
    widths = [som.neighbourhood_width(t) for t in (0, params.decay_updates, 10_000)]
    # σ 1.0 → 0.3 (issue 15: 1.5 contracted the map).
    assert widths == pytest.approx([1.0, 0.3, 0.3])
    # The map uses the rate of its own update counter.
    som.train(offered_hands(np.random.default_rng(3), 10))
    assert som.learning_rate() == pytest.approx(rates[10])


def test_update_is_eq_5_on_the_vector_difference_for_two_units() -> None:
    params = SOMParams(grid_shape=(2, 1, 1))
    som = SelfOrganizingMap(params, np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]))
    q = np.array([0.2, 0.1, -0.1])

    k = som.update(q)

    assert k == 0  # nearer to (0, 0, 0): d = 0.245 against 0.812
    xi = 0.3  # first update
    h_neighbour = math.exp(-1.0 / (2.0 * 1.0**2))  # grid distance 1, σ = 1.0 at the start
    expected_0 = [0.0 + xi * 1.0 * 0.2, 0.0 + xi * 1.0 * 0.1, 0.0 + xi * 1.0 * -0.1]
    expected_1 = [
        1.0 + xi * h_neighbour * (0.2 - 1.0),
        0.0 + xi * h_neighbour * 0.1,
        0.0 + xi * h_neighbour * -0.1,
    ]
    np.testing.assert_allclose(som.reference, [expected_0, expected_1], rtol=0, atol=1e-15)
    assert som.updates == 1


def test_topographic_error_is_zero_for_a_map_laid_out_like_its_grid() -> None:
    params = SOMParams()
    som = SelfOrganizingMap(params, np.zeros((params.units, 3)))
    som.reference = 0.1 * som.grid.astype(np.float64)  # units 10 cm apart, in grid order
    rng = np.random.default_rng(4)
    near_units = som.reference + rng.uniform(-0.02, 0.02, som.reference.shape)
    assert som.topographic_error(near_units) == 0.0
    # Swap two distant units: points at either now find a non-neighbour second.
    som.reference[[0, 35]] = som.reference[[35, 0]]
    assert som.topographic_error(near_units) > 0.0


def test_state_round_trips_through_plain_arrays() -> None:
    rng = np.random.default_rng(5)
    som = SelfOrganizingMap.random(SOMParams(), rng)
    som.train(offered_hands(rng, 20))
    arrays = som.to_arrays()
    again = SelfOrganizingMap.from_arrays(SOMParams(), arrays)
    np.testing.assert_array_equal(again.reference, som.reference)
    assert again.updates == 20
    assert again.learning_rate() == som.learning_rate()
    arrays["reference"][0, 0] = 99.0  # a copy: the map is not aliased to what it handed out
    assert som.reference[0, 0] != 99.0


def test_random_initial_reference_vectors_lie_in_the_init_box() -> None:
    box = WorkspaceBox(lower=(0.1, -0.2, 0.5), upper=(0.3, 0.0, 0.9))
    som = SelfOrganizingMap.random(SOMParams(init_box=box), np.random.default_rng(6))
    assert np.all(som.reference >= box.lower_array)
    assert np.all(som.reference <= box.upper_array)
    assert np.ptp(som.reference, axis=0) == pytest.approx([0.2, 0.2, 0.4], rel=0.25)


def test_bad_shapes_and_parameters_are_refused_with_their_name() -> None:
    with pytest.raises(ValueError, match="reference vectors"):
        SelfOrganizingMap(SOMParams(), np.zeros((35, 3)))
    with pytest.raises(ValueError, match="learning rate"):
        SOMParams(learning_rate_start=0.01, learning_rate_end=0.02)
    with pytest.raises(ValueError, match="connectivity"):
        SelfOrganizingMap(SOMParams(), np.zeros((36, 3))).topographic_error(np.zeros((1, 3)), 8)


@pytest.mark.parametrize("bad", [(math.nan, 0.0, 1.0), (0.3, math.inf, 1.0)])
def test_a_non_finite_target_is_refused_and_leaves_the_map_as_it_was(
    bad: tuple[float, ...],
) -> None:
    """Defence below the API (issue 13 item 5): the map refuses what is not a point. (A finite
    target far outside, like 1e300, is the trial loop's to refuse: see test_hardening_api.)"""
    som = SelfOrganizingMap.random(SOMParams(), np.random.default_rng(3))
    before = som.reference.copy()
    with pytest.raises(ValueError, match="finite"):
        som.update(np.array(bad))
    np.testing.assert_array_equal(som.reference, before)
    assert som.updates == 0
