"""The gesture SOM of seed 2004 §2.2 over the spiking network's pulses: the twin's four gesture
kinds are told apart, and a gesture the map never learned is told from the ones it did."""

from __future__ import annotations

import numpy as np
import pytest

from hubotd.knowledge.gesture_som import (
    GestureMap,
    GestureSOMParams,
    adjusted_rand_index,
    pulse_summary,
    purity,
)
from hubotd.knowledge.snn import SNNParams, SpikingNetwork
from hubotd.sim_backend.people import GESTURE_DURATION, GESTURES, gesture_offsets

#: Pixels per metre of the person's gesture plane in the 160 × 120 image: a person ~1 m from
#: the camera; a 0.3 m gesture spans ~75 px.
PX_PER_M = 250.0
FPS = 15.0  # camera frames per second: the spiking network steps once per frame


def gesture_pixels(kind: str, rng: np.random.Generator) -> np.ndarray:
    """One noisy showing of ``kind`` as the robot's camera sees it: G(t) (T, 2) pixels.

    The person faces the robot, so their left is the image's right (u grows) and up is up
    (v falls). Size 0.25–0.4 m, speed ×0.7–1.3 (so 9–50 frames), the centre up to 8 px off,
    1–3 px detection noise per frame.
    """
    size = rng.uniform(0.25, 0.4)
    speed = rng.uniform(0.7, 1.3)
    frames = round(GESTURE_DURATION[kind] * FPS / speed)
    left, up = gesture_offsets(kind, np.linspace(0.0, 1.0, frames), size).T
    centre = np.array([80.0, 60.0]) + rng.uniform(-8.0, 8.0, 2)
    g = np.column_stack([centre[0] + PX_PER_M * left, centre[1] - PX_PER_M * up])
    noisy: np.ndarray = g + rng.normal(0.0, rng.uniform(1.0, 3.0), g.shape)
    return noisy


def showings(seed: int, per_kind: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """Summaries (4·per_kind, 100) and true kinds of showings seen in a shuffled order by one
    spiking network that learns all along (as the robot's does)."""
    rng = np.random.default_rng(seed)
    labels = np.repeat(np.arange(len(GESTURES)), per_kind)
    net = SpikingNetwork(SNNParams())
    x = np.zeros((labels.size, GestureSOMParams().inputs))
    for i in rng.permutation(labels.size):
        net.reset()
        x[i] = pulse_summary(
            net.run(gesture_pixels(GESTURES[labels[i]], rng), learn=True),
            GestureSOMParams().time_bins,
        )
    return x, labels


def trained_map(x: np.ndarray, seed: int, epochs: int = 5) -> GestureMap:
    rng = np.random.default_rng(seed)
    som = GestureMap.random(GestureSOMParams(), rng)
    for _ in range(epochs):
        som.train(x[rng.permutation(len(x))])
    return som


# ---------------------------------------------------------------------- scores


def test_adjusted_rand_index_against_hand_computed_examples() -> None:
    # [0,0,1,1] vs [0,0,1,2]: Σ C(n_ij,2) = 1, rows 1 + 1 = 2, columns 1, C(4,2) = 6:
    # expected 2·1/6 = 1/3, max (2 + 1)/2 = 3/2, ARI = (1 − 1/3) / (3/2 − 1/3) = 4/7.
    assert adjusted_rand_index([0, 0, 1, 1], [0, 0, 1, 2]) == pytest.approx(4.0 / 7.0)
    # [0,0,0,1,1,1] vs [0,0,1,1,2,2]: index 2, rows 6, columns 3, C(6,2) = 15:
    # expected 6·3/15 = 1.2, max 4.5, ARI = 0.8 / 3.3.
    assert adjusted_rand_index([0, 0, 0, 1, 1, 1], [0, 0, 1, 1, 2, 2]) == pytest.approx(0.8 / 3.3)
    # Perfectly crossed: index 0, rows 2, columns 2, expected 2/3, max 2: ARI = −0.5.
    assert adjusted_rand_index([0, 0, 1, 1], [0, 1, 0, 1]) == pytest.approx(-0.5)
    # The same partition under other names, and the degenerate single clusters.
    assert adjusted_rand_index(["a", "a", "b", "c"], [7, 7, 3, 5]) == 1.0
    assert adjusted_rand_index([1, 1, 1], [2, 2, 2]) == 1.0
    with pytest.raises(ValueError):
        adjusted_rand_index([0, 1], [0, 1, 2])


def test_purity_by_hand() -> None:
    # Cluster 0 holds a, a, b (majority 2), cluster 1 holds b, b (2): 4 of 5.
    assert purity(["a", "a", "b", "b", "b"], [0, 0, 0, 1, 1]) == pytest.approx(0.8)
    assert purity([0, 1, 2], [5, 5, 5]) == pytest.approx(1.0 / 3.0)


# ---------------------------------------------------------------------- the input


def test_pulse_summary_sums_each_time_bin_and_has_unit_length() -> None:
    pulses = np.zeros((9, 25))
    pulses[0:3, 10] = 1.0  # beginning: neuron 10 three times
    pulses[3:6, 12] = [1.0, 0.0, 1.0]  # middle: neuron 12 twice
    pulses[6:9, 14] = 1.0  # end: neuron 14 three times
    s = pulse_summary(pulses, 3)
    assert s.shape == (75,)
    expected = np.zeros(75)
    expected[[10, 25 + 12, 50 + 14]] = [3.0, 2.0, 3.0]
    np.testing.assert_allclose(s, expected / np.linalg.norm(expected))
    # One bin is the paper's plain sum, which cannot tell the gesture from its reverse.
    np.testing.assert_allclose(pulse_summary(pulses, 1), pulse_summary(pulses[::-1], 1))
    assert np.linalg.norm(pulse_summary(pulses, 3) - pulse_summary(pulses[::-1], 3)) > 1.0
    # Uneven lengths: frame t of T goes to bin ⌊3t/T⌋; no pulses give zeros.
    assert pulse_summary(np.ones((4, 25)), 3).reshape(3, 25)[:, 0].tolist() == pytest.approx(
        np.array([2.0, 1.0, 1.0]) / np.sqrt(6.0 * 25.0)
    )
    assert not pulse_summary(np.zeros((5, 25))).any()
    with pytest.raises(ValueError):
        pulse_summary(np.zeros((0, 25)))
    with pytest.raises(ValueError):
        pulse_summary(np.zeros(25))


def test_the_summary_does_not_depend_on_the_gestures_duration() -> None:
    """The same stroke at half the speed gives twice the pulses and (nearly) the same input."""
    net = SpikingNetwork(SNNParams())
    left, up = gesture_offsets("top-to-bottom", np.linspace(0.0, 1.0, 60), 0.35).T
    slow = np.column_stack([80.0 + PX_PER_M * left, 60.0 - PX_PER_M * up])
    p_slow = net.run(slow)
    net.reset()
    p_fast = net.run(slow[::2])
    assert p_slow.sum() > 1.5 * p_fast.sum()
    assert np.linalg.norm(pulse_summary(p_slow) - pulse_summary(p_fast)) < 0.4


# ---------------------------------------------------------------------- recognition


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_map_separates_the_four_gesture_kinds(seed: int) -> None:
    x, labels = showings(seed)
    som = trained_map(x, seed)
    units = som.winners(x)
    assert adjusted_rand_index(labels, units) >= 0.8
    assert purity(labels, units) >= 0.9
    # Every training showing is a gesture the map knows.
    assert all(som.is_known(row) for row in x)
    # New showings of the same kinds go to the units of their kind (a unit that won nothing
    # in training counts as a miss).
    fresh, fresh_labels = showings(seed + 100, per_kind=5)
    kind_of = {int(u): int(np.bincount(labels[units == u]).argmax()) for u in np.unique(units)}
    fresh_units = som.winners(fresh).tolist()
    hits = [kind_of.get(u, -1) == k for u, k in zip(fresh_units, fresh_labels, strict=True)]
    assert np.mean(hits) >= 0.9
    assert np.mean([som.is_known(row) for row in fresh]) >= 0.9


def test_a_gesture_the_map_never_learned_is_new() -> None:
    x, labels = showings(5)
    circle = GESTURES.index("circle")
    som = trained_map(x[labels != circle], seed=5)  # the map has never seen a circle
    assert all(som.is_known(row) for row in x[labels != circle])
    assert not any(som.is_known(row) for row in x[labels == circle])
    # A hand held still in a corner of the image: a single neuron fires.
    net = SpikingNetwork(SNNParams())
    bins = som.params.time_bins
    still = pulse_summary(net.run(np.tile([16.0, 108.0], (15, 1))), bins)
    assert np.count_nonzero(still) == bins  # one neuron, in every time bin
    assert not som.is_known(still)
    # No pulse at all (no hand seen) is never a known gesture.
    assert not som.is_known(np.zeros(som.params.inputs))


def test_schedules_decay_to_their_end_values_and_stay() -> None:
    som = GestureMap.random(GestureSOMParams(), np.random.default_rng(0))
    p = som.params
    assert som.learning_rate(0) == pytest.approx(p.learning_rate_start)
    assert som.neighbourhood_width(p.decay_updates) == pytest.approx(p.neighbourhood_end)
    assert som.learning_rate(10 * p.decay_updates) == pytest.approx(p.learning_rate_end)
    h = som.neighbourhood(4, width=1.0)  # the centre of the 3 × 3 grid
    assert h[4] == 1.0
    assert h[1] == pytest.approx(np.exp(-0.5)) and h[0] == pytest.approx(np.exp(-1.0))


def test_map_round_trips_through_arrays_and_rejects_bad_inputs() -> None:
    x, _ = showings(0, per_kind=2)
    som = trained_map(x, 0, epochs=1)
    again = GestureMap.from_arrays(som.params, som.to_arrays())
    assert again.updates == som.updates == len(x)
    np.testing.assert_array_equal(again.reference, som.reference)
    np.testing.assert_array_equal(again.winners(x), som.winners(x))
    with pytest.raises(ValueError, match="\\(100,\\)"):
        som.winner(np.zeros(25))
    with pytest.raises(ValueError):
        som.winners(np.zeros((3, 25)))
    with pytest.raises(ValueError):
        GestureMap(GestureSOMParams(), np.zeros((4, 75)))
    with pytest.raises(ValueError):
        GestureSOMParams(neighbourhood_start=0.1, neighbourhood_end=0.5)
    with pytest.raises(ValueError):
        GestureSOMParams(novelty_threshold=0.0)
