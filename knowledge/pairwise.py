"""Pairwise choices ("A was better", "same", "B was better") turned into the scores the learner
needs, with a Bradley–Terry model (the ``choix`` package).

People are more consistent saying which of two motions they liked better than giving each an
absolute mark. In ``[evaluation] mode = "pairwise"`` a rater compares each candidate of a trial
with the one shown just before it; the choices of the trial (every rater's) are fitted with
Bradley–Terry's model, P(i beats j) = 1 / (1 + exp(θ_j − θ_i)), by choix's iterative Luce
spectral ranking with a small ridge ``alpha`` (without it a chain of wins has no finite
maximum). "same" counts as one win each way, which pulls the two together. The strengths θ
(centred on 0 by choix) become scores ``centre − scale·θ`` clipped to 0 … 9: lower is better, as
a person's score. The scores are relative to the trial only; the FSVF learns from the difference
of a score and its unit's recent mean (``[learning.fsvf] target = "baseline"``), which is why
pairwise mode needs that target.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hubotd.knowledge.params import FloatArray
from hubotd.knowledge.raters import check_choice

#: The middle of the 0 … 9 scale: a trial's candidates are spread around it.
CENTRE = 4.5


def choice_scores(
    n: int,
    choices: Sequence[tuple[int, int, str]],
    *,
    scale: float,
    alpha: float,
) -> FloatArray:
    """Scores 0 … 9 of candidates ``0 … n−1`` from ``choices`` ``(a, b, choice)``: ``choice`` is
    "a" (candidate a was better), "b" or "same". A candidate in no choice scores the centre."""
    if n < 1:
        raise ValueError(f"n {n}: expected at least one candidate")
    if not scale > 0 or not alpha > 0:
        raise ValueError(f"scale {scale} and alpha {alpha}: expected both > 0")
    wins: list[tuple[int, int]] = []  # (winner, loser), choix's order
    for a, b, choice in choices:
        if not (0 <= a < n and 0 <= b < n) or a == b:
            raise ValueError(f"choice between {a} and {b}: expected two of the {n} candidates")
        check_choice(choice)
        if choice == "a":
            wins.append((a, b))
        elif choice == "b":
            wins.append((b, a))
        else:
            wins += [(a, b), (b, a)]
    if n == 1 or not wins:
        return np.full(n, CENTRE)
    import choix  # only pairwise mode pays for scipy's import

    theta = np.asarray(choix.ilsr_pairwise(n, wins, alpha=alpha), dtype=float)
    scores: FloatArray = np.clip(CENTRE - scale * (theta - theta.mean()), 0.0, 9.0)
    return scores


def prefer(score_a: float, score_b: float) -> str:
    """The choice of someone whose scores of A and B are these (lower is better)."""
    if score_a < score_b:
        return "a"
    if score_b < score_a:
        return "b"
    return "same"
