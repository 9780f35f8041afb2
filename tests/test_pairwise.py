"""Pairwise choices to scores (hubotd.knowledge.pairwise): the Bradley–Terry fit's order, its
scale, ties, and the refusals."""

from __future__ import annotations

import numpy as np
import pytest

from hubotd.knowledge.pairwise import CENTRE, choice_scores, prefer
from hubotd.knowledge.params import EvaluationParams

P = EvaluationParams()


def scores(n: int, choices: list[tuple[int, int, str]]) -> np.ndarray:
    return choice_scores(n, choices, scale=P.pairwise_scale, alpha=P.pairwise_alpha)


def test_one_decisive_choice_puts_two_candidates_two_points_apart() -> None:
    s = scores(2, [(0, 1, "b")])
    assert s[1] < CENTRE < s[0]
    assert s[0] - s[1] == pytest.approx(2.0, abs=0.01)  # the documented scale
    assert s.mean() == pytest.approx(CENTRE)


def test_same_keeps_candidates_together_and_a_chain_orders_them() -> None:
    assert scores(2, [(0, 1, "same")]) == pytest.approx([CENTRE, CENTRE])
    chain = scores(4, [(0, 1, "b"), (1, 2, "b"), (2, 3, "b")])  # each new one better
    assert list(np.argsort(chain)) == [3, 2, 1, 0]
    assert np.all((chain >= 0) & (chain <= 9))


def test_no_choice_leaves_the_centre_and_bad_choices_are_refused() -> None:
    assert scores(3, []) == pytest.approx([CENTRE] * 3)
    with pytest.raises(ValueError, match="expected two of the 2 candidates"):
        scores(2, [(0, 2, "a")])
    with pytest.raises(ValueError, match="expected one of"):
        scores(2, [(0, 1, "B")])


def test_a_person_prefers_the_lower_score() -> None:
    assert (prefer(2, 5), prefer(5, 2), prefer(3, 3)) == ("a", "b", "same")


def test_the_mode_and_its_parameters_are_checked() -> None:
    with pytest.raises(ValueError, match="expected 'score' or 'pairwise'"):
        EvaluationParams(mode="pairs")
    with pytest.raises(ValueError, match="pairwise_alpha"):
        EvaluationParams(pairwise_alpha=0.0)
    with pytest.raises(ValueError, match="one rater scores it"):
        EvaluationParams(per_rater=True, panel=2)
