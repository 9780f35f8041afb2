"""The gp arm's value model: features of whole paths, a GP that learns scores from them, and
the optimistic bound the GA plans with."""

from __future__ import annotations

import numpy as np
import pytest

from hubotd.planning.preference import PathPreference, PreferenceParams

P0 = np.array([0.0, -0.19, 0.5])
BOX = (np.array([0.1, -0.6, 0.6]), np.array([0.5, 0.0, 1.4]))


def _line(target: np.ndarray, rise: float, m: int = 6) -> np.ndarray:
    """m positions from P0 to ``target`` bowed upwards by ``rise`` m at the middle."""
    r = np.arange(1, m + 1) / m
    path = P0 + r[:, None] * (target - P0)
    path[:, 2] += rise * np.sin(np.pi * r)
    return path


def test_features_say_the_shape_in_the_trials_frame_and_the_spacing() -> None:
    model = PathPreference(BOX, P0)
    near, far = np.array([0.3, -0.2, 0.9]), np.array([0.4, -0.3, 1.1])
    a = model.features(near, _line(near, 0.0)[None])[0]
    b = model.features(far, _line(far, 0.0)[None])[0]
    assert a.shape == (model.dims,) == (3 + 18 + 5,)
    # A straight line has the same shape whatever the target: along u only, evenly spaced.
    np.testing.assert_allclose(a[3:], b[3:], atol=1e-12)
    assert not np.allclose(a[:3], b[:3])  # the targets themselves differ
    bowed = model.features(near, _line(near, 0.1)[None])[0]
    assert np.abs(bowed[3:21] - a[3:21]).max() > 0.1
    with pytest.raises(ValueError, match=r"expected \(N, 6, 3\)"):
        model.features(near, np.zeros((2, 5, 3)))


def test_it_learns_which_paths_a_person_prefers_and_bounds_them_optimistically() -> None:
    """A person who likes a rise of 5 cm: after 40 scores the model ranks the paths so, and the
    GA's value is the lower bound, at least as good as the mean, on the FSVF's scale."""
    pytest.importorskip("sklearn")
    rng = np.random.default_rng(3)
    model = PathPreference(BOX, P0, params=PreferenceParams(refit_every=10))

    def score(rise: float) -> int:
        return int(np.clip(round(abs(rise - 0.05) * 60 + rng.normal(0, 0.3)), 0, 9))

    assert not model.ready
    for _ in range(40):
        target = rng.uniform([0.3, -0.3, 0.8], [0.4, -0.2, 1.1])
        rise = float(rng.uniform(-0.1, 0.2))
        model.observe(target, _line(target, rise), score(rise))
    assert model.ready and len(model) == 40
    target = np.array([0.35, -0.25, 0.95])
    rises = np.array([-0.1, 0.0, 0.05, 0.1, 0.2])
    paths = np.array([_line(target, r) for r in rises])
    mean, sd = model.predict(target, paths)
    assert int(np.argmin(mean)) in (1, 2, 3) and mean[2] < mean[0] - 2 and mean[2] < mean[4] - 2
    value = model.value_model(target).value(paths)
    assert value.shape == (5, 6)
    np.testing.assert_allclose(value[:, 0], value[:, -1])  # one value per path, at each position
    assert np.all(value[:, 0] <= np.clip(mean, 0, 9) / 10 + 1e-9)
    assert np.all(sd > 0)
