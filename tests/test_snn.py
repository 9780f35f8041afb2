"""The spiking network of seed 2004 §2.2 (eq. 3–8): dynamics, Hebbian learning, robustness."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hubotd.knowledge.snn import SNNParams, SpikingNetwork


def sweep(v: float, frames: int = 30) -> np.ndarray:
    """A hand moving left to right across the image along pixel row ``v``."""
    return np.column_stack([np.linspace(0.0, 160.0, frames), np.full(frames, v)])


def test_neurons_tile_the_image_row_by_row() -> None:
    c = SNNParams().centres()
    assert c.shape == (25, 2)
    assert c[0].tolist() == [16.0, 12.0]  # top left cell's centre
    assert c[4].tolist() == [144.0, 12.0]  # neuron 4: still the top row, right end
    assert c[24].tolist() == [144.0, 108.0]
    assert SNNParams(grid=(4, 2), image_size=(80.0, 40.0)).centres()[5].tolist() == [30.0, 30.0]


def test_two_runs_give_identical_pulses_and_weights() -> None:
    rng = np.random.default_rng(3)
    path = np.cumsum(rng.normal(0.0, 6.0, (80, 2)), axis=0) + np.array([80.0, 60.0])
    a, b = SpikingNetwork(SNNParams()), SpikingNetwork(SNNParams())
    pa, pb = a.run(path, learn=True), b.run(path, learn=True)
    assert pa.sum() > 0
    np.testing.assert_array_equal(pa, pb)
    np.testing.assert_array_equal(a.weights, b.weights)


def test_eq_3_to_8_by_hand_over_two_frames() -> None:
    """Hand on neuron j = 12 (the image centre), then on its right neighbour i = 13."""
    params = SNNParams(initial_weight=0.1)
    net = SpikingNetwork(params)
    c = params.centres()
    j, i = 12, 13
    g_syn, g_ref, r = params.gamma_syn, params.gamma_ref, params.refractory_drop
    g_wgt, xi, theta = params.gamma_wgt, params.xi_wgt, params.threshold

    def ext(g: np.ndarray) -> np.ndarray:
        h: np.ndarray = np.exp(-np.sum((c - g) ** 2, axis=1) / params.sigma**2)  # eq. 7 (σ²)
        return h

    # Frame 1: nothing fired before, so h_syn = h_ref = 0 and h = tanh(h_ext).
    p1 = net.step(c[j], learn=True)
    h1 = np.tanh(ext(c[j]))
    np.testing.assert_allclose(net.potential, h1)
    np.testing.assert_array_equal(p1, (h1 >= theta).astype(float))
    assert np.flatnonzero(p1).tolist() == [j]
    # Eq. 8 with p(0) = 0: every weight only decays.
    w1 = math.tanh(g_wgt * 0.1)
    assert net.weights[j, i] == pytest.approx(w1)
    assert net.weights[i, j] == pytest.approx(w1)

    # Frame 2: i gets w_ji·p_j(1) through eq. 4; j is refractory (eq. 5) and loses R.
    p2 = net.step(c[i], learn=True)
    h_syn_i = g_syn * 0.0 + w1 * 1.0  # only j fired on frame 1
    assert net.h_syn[i] == pytest.approx(h_syn_i)
    assert net.h_ref[j] == pytest.approx(g_ref * 0.0 - r)
    assert net.h_ref[i] == 0.0
    assert net.potential[i] == pytest.approx(math.tanh(h_syn_i + ext(c[i])[i] + 0.0))
    assert net.potential[j] == pytest.approx(math.tanh(w1 * 0.0 + ext(c[i])[j] - r))
    assert p2[i] == 1.0 and p2[j] == 0.0
    # Eq. 8: j fired at t − 1 and i at t, so w_ji is reinforced; i did not fire at t − 1, so
    # w_ij only decays.
    assert net.weights[j, i] == pytest.approx(math.tanh(g_wgt * w1 + xi * 1.0 * 1.0))
    assert net.weights[i, j] == pytest.approx(math.tanh(g_wgt * w1))
    # A pair that never fired decays twice, and the diagonal stays zero.
    assert net.weights[0, 24] == pytest.approx(math.tanh(g_wgt * w1))
    assert np.all(np.diag(net.weights) == 0.0)


def test_a_neuron_that_fired_is_refractory_under_constant_input() -> None:
    params = SNNParams()
    net = SpikingNetwork(params)
    k = 7
    centre = params.centres()[k]
    pulses = net.run(np.repeat(centre[None], 12, axis=0))
    assert pulses[0, k] == 1.0
    net.reset()
    net.step(centre)
    net.step(centre)
    assert net.h_ref[k] == pytest.approx(-params.refractory_drop)  # eq. 5: R subtracted
    assert net.pulses[k] == 0.0  # the input has not changed, yet it cannot fire at once
    # Held there, it fires again once the refractoriness has decayed: every third frame.
    assert np.flatnonzero(pulses[:, k]).tolist() == [0, 3, 6, 9]
    # Only the neuron under the hand fires.
    assert pulses[:, np.arange(25) != k].sum() == 0.0


def test_a_hand_moving_left_to_right_fires_the_neurons_under_it_in_that_order() -> None:
    net = SpikingNetwork(SNNParams())
    for frames in (15, 30, 60):  # fast, medium, slow hand
        net.reset()
        pulses = net.run(sweep(60.0, frames))
        row = np.arange(10, 15)  # the middle row, under the path
        first = [int(np.flatnonzero(pulses[:, i])[0]) for i in row]
        assert first == sorted(first) and len(set(first)) == 5, (frames, first)
        others = np.setdiff1d(np.arange(25), np.arange(5, 20))
        assert pulses[:, others].sum() == 0.0  # rows 0 and 4 are 48 px from the path
    # Between two rows (v = 48, halfway from row 1 to row 2) both rows still fire in order.
    net.reset()
    pulses = net.run(sweep(48.0, 30))
    for row in (np.arange(5, 10), np.arange(10, 15)):
        first = [int(np.flatnonzero(pulses[:, i])[0]) for i in row]
        assert first == sorted(first)


def horizontal_weights(w: np.ndarray) -> tuple[float, float]:
    """Summed weights between horizontal neighbours: rightward (j → j + 1) and leftward."""
    right = sum(w[r * 5 + c, r * 5 + c + 1] for r in range(5) for c in range(4))
    left = sum(w[r * 5 + c + 1, r * 5 + c] for r in range(5) for c in range(4))
    return float(right), float(left)


@pytest.mark.parametrize("direction", [1, -1])
def test_learning_strengthens_the_synapses_along_the_path_in_its_direction(direction: int) -> None:
    rng = np.random.default_rng(0)
    net = SpikingNetwork(SNNParams())
    for _ in range(10):  # noisy sweeps at different rows and speeds
        frames = int(rng.integers(15, 40))
        path = sweep(float(rng.uniform(30.0, 90.0)), frames) + rng.normal(0.0, 2.0, (frames, 2))
        net.reset()
        net.run(path[::direction], learn=True)
    right, left = horizontal_weights(net.weights)
    along, against = (right, left) if direction == 1 else (left, right)
    assert along > 0.05
    assert along > 2.0 * against  # the weights remember which way the hand went
    assert net.weights[0, 24] == 0.0  # never fired together


def test_weights_stay_bounded_by_tanh() -> None:
    # A huge learning rate would blow up a linear Hebbian rule; eq. 8's tanh keeps |w| < 1.
    net = SpikingNetwork(SNNParams(xi_wgt=50.0, gamma_wgt=0.99))
    largest = 0.0
    for g in np.concatenate([sweep(60.0, 20), sweep(60.0, 20)[::-1]] * 10):
        net.step(g, learn=True)
        assert np.all(np.abs(net.weights) <= 1.0)
        largest = max(largest, float(net.weights.max()))
    assert largest > 0.99
    assert np.all(np.diag(net.weights) == 0.0)
    # The defaults stay far below what one pulse needs to fire a neuron alone (atanh θ ≈ 0.5).
    net = SpikingNetwork(SNNParams())
    for _ in range(50):
        net.reset()
        net.run(sweep(60.0, 20), learn=True)
    assert 0.0 < net.weights.max() < math.atanh(net.params.threshold)


def test_no_hand_lets_the_state_decay_without_pulses() -> None:
    net = SpikingNetwork(SNNParams())
    for _ in range(5):
        net.reset()
        net.run(sweep(60.0, 20), learn=True)
    net.reset()
    net.run(sweep(60.0, 20)[:12])  # stopped in the middle of a stroke
    syn, ref = np.abs(net.h_syn).max(), np.abs(net.h_ref).max()
    after = np.array([net.step(None) for _ in range(15)])
    assert after[3:].sum() == 0.0  # no hand, no pulses (once the last synaptic input has gone)
    assert np.abs(net.h_syn).max() < 0.01 * syn
    assert np.abs(net.h_ref).max() < 0.01 * ref
    assert np.all(net.h_ext == 0.0)
    # NaN rows in a path are frames without a hand, the same as None.
    path = sweep(60.0, 20)
    path[5:9] = np.nan
    net.reset()
    with_gaps = net.run(path)
    net.reset()
    by_hand = np.array([net.step(None if np.isnan(g).any() else g) for g in path])
    np.testing.assert_array_equal(with_gaps, by_hand)


def test_reset_clears_the_state_and_keeps_the_weights() -> None:
    net = SpikingNetwork(SNNParams())
    net.run(sweep(60.0, 30), learn=True)
    weights = net.weights.copy()
    net.reset()
    for state in (net.h_syn, net.h_ref, net.h_ext, net.potential, net.pulses):
        assert not state.any()
    np.testing.assert_array_equal(net.weights, weights)


def test_weights_round_trip_through_arrays() -> None:
    params = SNNParams()
    net = SpikingNetwork(params)
    net.run(sweep(60.0, 30), learn=True)
    again = SpikingNetwork.from_arrays(params, net.to_arrays())
    np.testing.assert_array_equal(again.weights, net.weights)
    path = sweep(40.0, 25)
    net.reset()
    np.testing.assert_array_equal(again.run(path), net.run(path))


def test_bad_shapes_and_values_raise() -> None:
    net = SpikingNetwork(SNNParams())
    with pytest.raises(ValueError, match="expected \\(2,\\)"):
        net.step(np.zeros(3))
    with pytest.raises(ValueError, match="finite"):
        net.step(np.array([np.inf, 1.0]))
    with pytest.raises(ValueError, match="\\(T, 2\\)"):
        net.run(np.zeros((5, 3)))
    with pytest.raises(ValueError, match="\\(T, 2\\)"):
        net.run(np.zeros(10))
    with pytest.raises(ValueError, match="infinite"):
        net.run(np.array([[np.inf, 0.0]]))
    with pytest.raises(ValueError, match="\\(25, 25\\)"):
        SpikingNetwork(SNNParams(), np.zeros((3, 3)))
    with pytest.raises(ValueError, match="tanh range"):
        SpikingNetwork(SNNParams(), np.full((25, 25), 1.5))
    for bad in (
        {"threshold": 1.5},
        {"sigma": 0.0},
        {"gamma_syn": 1.0},
        {"grid": (0, 5)},
        {"refractory_drop": -1.0},
        {"initial_weight": 1.0},
    ):
        with pytest.raises(ValueError):
            SNNParams(**bad)
