"""The synthetic evaluator: postures offer hands where they overlap, and their preferences
conflict there, graded along the whole path."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hubotd.sim_backend.synthetic_person import REST_HAND, PersonModel, SyntheticPerson


def path_through(corners: np.ndarray, m: int = 6) -> np.ndarray:
    """m points evenly along a polyline (the last one on its end)."""
    seg = np.linalg.norm(np.diff(corners, axis=0), axis=1)
    s = np.linspace(0, seg.sum(), m + 1)[1:]
    out = []
    for d in s:
        k = min(int(np.searchsorted(np.cumsum(seg), d)), len(seg) - 1)
        before = np.cumsum(seg)[k] - seg[k]
        out.append(corners[k] + (d - before) / seg[k] * (corners[k + 1] - corners[k]))
    return np.array(out)


def test_each_posture_likes_its_own_path_and_dislikes_the_other() -> None:
    person = SyntheticPerson(PersonModel(noise=0.0))
    target = np.array([0.36, -0.25, 0.95])  # where the two postures' boxes meet
    standing = path_through(person.preferred_path("standing", REST_HAND, target))
    seated = path_through(person.preferred_path("seated", REST_HAND, target))
    assert person.score("standing", standing, target) <= 1
    assert person.score("seated", seated, target) <= 1
    assert person.score("standing", seated, target) >= 4  # the same path, the other person
    assert person.score("seated", standing, target) >= 4


def test_scores_are_graded_and_a_miss_is_bad() -> None:
    person = SyntheticPerson(PersonModel(noise=0.0))
    target = np.array([0.36, -0.25, 1.05])
    good = path_through(person.preferred_path("standing", REST_HAND, target))
    scores = []
    for off in (0.0, 0.02, 0.05, 0.1, 0.2):
        scores.append(person.score("standing", good + np.array([0.0, 0.0, off]), target))
    assert scores == sorted(scores) and scores[0] < scores[-1]
    short = good.copy()
    short[-1] = target - np.array([0.15, 0.0, 0.0])
    assert person.score("standing", short, target) > person.score("standing", good, target)


def test_offers_come_from_the_posture_boxes_and_are_reproducible() -> None:
    a, b = SyntheticPerson(seed=3), SyntheticPerson(seed=3)
    offers = [a.offer() for _ in range(50)]
    assert [(p, t.tolist()) for p, t in offers] == [
        (p, t.tolist()) for p, t in (b.offer() for _ in range(50))
    ]
    postures = {p for p, _ in offers}
    assert postures == {"standing", "seated"}
    for p, t in offers:
        lo, hi = a.model.standing_box if p == "standing" else a.model.seated_box
        assert np.all(t >= lo) and np.all(t <= hi)
    standing_z = [t[2] for p, t in offers if p == "standing"]
    seated_z = [t[2] for p, t in offers if p == "seated"]
    assert np.mean(standing_z) > np.mean(seated_z) + 0.15


def test_noise_spreads_scores_within_0_to_9() -> None:
    person = SyntheticPerson(PersonModel(noise=1.0), seed=1)
    target = np.array([0.36, -0.25, 1.0])
    path = path_through(person.preferred_path("seated", REST_HAND, target))
    scores = {person.score("standing", path, target) for _ in range(200)}
    assert len(scores) >= 3 and min(scores) >= 0 and max(scores) <= 9
    with pytest.raises(ValueError, match="hand path"):
        person.score("standing", np.zeros((3,)), target)


def test_bunching_points_at_the_ends_does_not_fool_the_person() -> None:
    # The r-th point is compared with the point r/m of the way: a path that waits at the start
    # and jumps to the target lies on the preferred polyline's ends and still scores badly.
    person = SyntheticPerson(PersonModel(noise=0.0))
    target = np.array([0.36, -0.25, 1.05])
    good = path_through(person.preferred_path("standing", REST_HAND, target))
    bunched = np.array([REST_HAND, REST_HAND, REST_HAND, target, target, target])
    assert person.score("standing", good, target) <= 1
    assert person.score("standing", bunched, target) >= 4


def test_every_preferred_corner_is_within_the_arms_reach() -> None:
    person = SyntheticPerson(seed=2)
    shoulder = np.array([0.0, -0.19, 1.0])
    for _ in range(200):
        posture, target = person.offer()
        corner = person.preferred_path(posture, REST_HAND, target)[1]
        assert 0.24 - 1e-9 <= np.linalg.norm(corner - shoulder) <= 0.46 + 1e-9


def test_the_shipped_person_file_is_the_default_person_and_bad_files_are_refused(
    tmp_path: Path,
) -> None:
    from hubotd.config.schema import CONFIG_DIR
    from hubotd.sim_backend.synthetic_person import PersonModel, load_person

    assert load_person(CONFIG_DIR / "people" / "path-follower.toml") == PersonModel()
    noisy = tmp_path / "noisy.toml"
    noisy.write_text('kind = "path-follower"\nnoise = 1.5\n')
    assert load_person(noisy) == PersonModel(noise=1.5)  # the other keys keep their defaults
    bad = tmp_path / "bad.toml"
    bad.write_text(
        'kind = "mind-reader"\nnoize = 1\nseated_box = [[0.3, 0.0, 0.9], [0.2, 0.1, 1.0]]\n'
        "half_score_cost = 0\n"
    )
    with pytest.raises(ValueError) as info:
        load_person(bad)
    text = str(info.value)
    assert str(bad) in text
    assert "kind 'mind-reader': expected one of path-follower" in text
    assert "unknown key noize; the keys are kind, standing_box" in text
    assert "seated_box" in text and "low < high" in text
    assert "half_score_cost 0: expected > 0" in text


def test_the_comfort_field_person_grades_where_the_hand_passes() -> None:
    from hubotd.config.schema import CONFIG_DIR
    from hubotd.sim_backend.synthetic_person import load_person, sample_polyline

    model = load_person(CONFIG_DIR / "people" / "comfort-field.toml")
    assert model.kind == "comfort-field"
    person = SyntheticPerson(model, seed=5)
    for posture in ("standing", "seated"):
        target = np.array([0.36, -0.25, 1.0 if posture == "standing" else 0.8])
        corners = person.preferred_path(posture, REST_HAND, target)
        along = sample_polyline(corners, 40)  # on the corridor, to the hand
        assert person.cost(posture, along, target) == pytest.approx(0.0, abs=1e-9)
        # The same positions more densely sampled: the same cost (where, not when).
        dense = sample_polyline(corners, 160)
        assert person.cost(posture, dense, target) == pytest.approx(0.0, abs=1e-9)
        # 5 cm to the side all the way, so 5 cm from the hand: the reach costs 3 × 0.05, the
        # field up to 0.05 (less where the corridor itself runs sideways).
        beside = along + np.array([0.0, 0.05, 0.0])
        cost = person.cost(posture, beside, target)
        assert 0.15 + 0.03 < cost <= 0.2 + 1e-12
        paths = np.stack([along, beside])
        assert person.noiseless_scores(posture, paths, target) == pytest.approx(
            [0.0, 9.0 * cost / model.worst_cost]
        )
    # The postures conflict: the standing corridor is far from the seated one's.
    target = np.array([0.36, -0.25, 0.9])
    standing = sample_polyline(person.preferred_path("standing", REST_HAND, target), 40)
    assert person.cost("seated", standing, target) > 0.05
