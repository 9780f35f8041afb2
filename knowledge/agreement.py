"""How the people who score a robot agree, and how its scores improve: figures over stored records.

When several people score one robot (docs/learning.md, "Raters"), whether they mean the same by a
"3" decides whether their scores can be pooled at all. :func:`rater_summary` shows how each rater
uses the 0–9 scale, :func:`krippendorff_alpha` how far the raters agree on the candidates they all
saw, :func:`learning_curve` whether the scores fall (0 = excellent) as the robot learns, and
:func:`score_rows` is every answer as a flat row for a spreadsheet or a statistics package.

Everything here is computed from the records :class:`hubotd.knowledge.store.KnowledgeStore`
returns (``trials()``, ``evaluations()``, ``ratings()``); nothing reads or writes a file, so the
same figures come from a live store, a read-only one or records built by hand in a test.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import krippendorff
import numpy as np

from hubotd.knowledge.params import FloatArray
from hubotd.knowledge.raters import ALL_RATERS, UNKNOWN
from hubotd.knowledge.store.records import EvaluationRecord, RatingRecord, TrialRecord

#: The points of the score scale: 0 (excellent) … 9 (worst).
SCALE = range(10)

#: The columns of :func:`score_rows`, in the order a CSV export writes them.
SCORE_COLUMNS = (
    "time",
    "trial",
    "candidate",
    "rater",
    "score",
    "choice",
    "versus",
    "seconds",
    "value",
)


# ---------------------------------------------------------------------- each rater


def rater_summary(ratings: Iterable[RatingRecord]) -> dict[str, dict[str, Any]]:
    """Per rater (sorted by name): how many scores (``count``) and pairwise answers
    (``choices``) they gave, and how they used the scale: ``mean``, ``min`` and ``max`` of their
    scores (None without scores), ``range_used`` (max − min + 1 as a share of the 10 points,
    0 without scores) and ``histogram`` (how many of each score 0 … 9).

    A rater who only ever answers 3 to 6 uses 40% of the scale: their 3 is not another rater's 3,
    which is what the range and the histogram show before anyone pools the scores.
    """
    scores: dict[str, list[int]] = defaultdict(list)
    choices: dict[str, int] = defaultdict(int)
    for r in ratings:
        if r.score is not None:
            scores[r.rater].append(r.score)
        else:
            choices[r.rater] += 1
    summary: dict[str, dict[str, Any]] = {}
    for rater in sorted(scores.keys() | choices.keys()):
        given = scores.get(rater, [])
        histogram = [0] * len(SCALE)
        for s in given:
            histogram[s] += 1
        low, high = (min(given), max(given)) if given else (None, None)
        summary[rater] = {
            "count": len(given),
            "choices": choices.get(rater, 0),
            "mean": sum(given) / len(given) if given else None,
            "min": low,
            "max": high,
            "range_used": 0.0 if low is None or high is None else (high - low + 1) / len(SCALE),
            "histogram": histogram,
        }
    return summary


# ---------------------------------------------------------------------- agreement


@dataclass(frozen=True, slots=True)
class ReliabilityData:
    """The scores :func:`krippendorff_alpha` uses: ``matrix`` (raters × units) holds the score
    rater ``raters[i]`` gave candidate ``units[j]`` (trial id, h), NaN where they gave none."""

    raters: tuple[str, ...]
    units: tuple[tuple[int, int], ...]
    matrix: FloatArray


def reliability_data(ratings: Iterable[RatingRecord]) -> ReliabilityData:
    """The named raters' scores of every candidate that two or more of them scored.

    The rater "unknown" is left out: it stands for whoever scored before raters were recorded,
    or for any client that named nobody, so it may be several people, and treating them as one
    rater would count their disagreement as one person's inconsistency. Pairwise choices are
    left out too: they are not points on the scale.
    """
    by_unit: dict[tuple[int, int], dict[str, int]] = defaultdict(dict)
    for r in ratings:
        if r.score is not None and r.rater != UNKNOWN:
            by_unit[(r.trial_id, r.h)][r.rater] = r.score
    # A candidate one rater scored says nothing about agreement (and the package refuses data
    # made only of such units).
    units = tuple(sorted(u for u, given in by_unit.items() if len(given) >= 2))
    raters = tuple(sorted({rater for u in units for rater in by_unit[u]}))
    matrix = np.full((len(raters), len(units)), np.nan)
    row = {rater: i for i, rater in enumerate(raters)}
    for j, unit in enumerate(units):
        for rater, score in by_unit[unit].items():
            matrix[row[rater], j] = score
    return ReliabilityData(raters, units, matrix)


def krippendorff_alpha(ratings: Iterable[RatingRecord] | ReliabilityData) -> float | None:
    """Krippendorff's α, ordinal, over the candidates scored by two or more named raters.

    1 is perfect agreement, 0 what raters scoring at random would reach; Krippendorff relies on
    data from α ≥ 0.8 and draws only tentative conclusions down to 0.667. Ordinal, because a 0–9
    score ranks candidates but the steps between its points need not be equal. The rater
    "unknown" does not count (it may be several people, :func:`reliability_data`), nor do
    pairwise choices.

    None when no candidate has two such scores, or when α is undefined: every score the same
    value, so there is no disagreement to compare with chance.
    """
    data = ratings if isinstance(ratings, ReliabilityData) else reliability_data(ratings)
    if not data.units:
        return None
    try:
        # With one distinct value the expected disagreement is 0 and α is 0/0: the package
        # returns NaN with a warning, which must not reach the caller's console.
        with np.errstate(divide="ignore", invalid="ignore"):
            alpha = krippendorff.alpha(
                reliability_data=data.matrix,
                level_of_measurement="ordinal",
                value_domain=SCALE,
            )
    except ValueError:
        return None
    alpha = float(alpha)
    return alpha if np.isfinite(alpha) else None


# ---------------------------------------------------------------------- learning


def learning_curve(
    trials: Sequence[TrialRecord], ratings: Iterable[RatingRecord], block: int = 10
) -> list[dict[str, Any]]:
    """The mean best score per block of ``block`` finished trials, per rater and overall.

    The finished trials, in the order they were started, are cut into blocks of ``block``
    (block 0: the first ten, …), the same blocks for every rater so that their curves can be laid
    over each other. A rater's best score in a trial is the lowest they gave its candidates; a
    block's point for a rater is the mean of their bests over the trials of the block they scored
    (``trials`` of them; blocks they scored nothing in are absent). The rater ``"*"`` is the
    robot's own curve: the trials' stored best scores, whoever gave them.

    Returns ``{"rater", "block", "trials", "mean_best"}`` dicts sorted by rater, then block.
    Aborted and running trials are left out: a trial cut short has not reached its best.
    """
    if isinstance(block, bool) or not isinstance(block, int) or block < 1:
        raise ValueError(f"block {block!r}: expected a whole number of trials >= 1")
    finished = [t for t in trials if t.status == "finished"]
    block_of = {t.id: i // block for i, t in enumerate(finished)}
    best: dict[tuple[str, int], int] = {}  # (rater, trial id) -> their lowest score in it
    for r in ratings:
        if r.score is None or r.trial_id not in block_of:
            continue
        key = (r.rater, r.trial_id)
        best[key] = min(best.get(key, r.score), r.score)
    for t in finished:
        if t.best_score is not None:
            best[(ALL_RATERS, t.id)] = t.best_score
    points: dict[tuple[str, int], list[int]] = defaultdict(list)
    for (rater, trial_id), score in best.items():
        points[(rater, block_of[trial_id])].append(score)
    return [
        {"rater": rater, "block": b, "trials": len(scores), "mean_best": sum(scores) / len(scores)}
        for (rater, b), scores in sorted(points.items())
    ]


def report(trials: Sequence[TrialRecord], ratings: Sequence[RatingRecord]) -> dict[str, Any]:
    """How each rater used the scale (:func:`rater_summary`), Krippendorff's α over the
    candidates two or more named raters scored and how many those are (``alpha_units``), and the
    learning curve per rater (:func:`learning_curve`), as one JSON-ready object."""
    data = reliability_data(ratings)
    return {
        "raters": rater_summary(ratings),
        "alpha": krippendorff_alpha(data),
        "alpha_units": len(data.units),
        "curve": learning_curve(trials, ratings),
    }


# ---------------------------------------------------------------------- rows


def score_rows(
    trials: Iterable[TrialRecord],
    evaluations: Iterable[EvaluationRecord],
    ratings: Iterable[RatingRecord],
) -> list[dict[str, Any]]:
    """One row per rating, in the order they were recorded, keyed by :data:`SCORE_COLUMNS`:
    ``time``, ``trial``, ``candidate`` (h), ``rater``, ``score`` or ``choice`` with ``versus``
    (candidate A of a pairwise choice), ``seconds`` (from the end of the display to the answer)
    and ``value``, what the learner was given for the candidate (a panel's mean, say), None while
    the candidate has no evaluation yet (a panel still answering, a trial aborted meanwhile).

    ``trials`` must hold every trial the ratings name: records of two different databases
    mixed up are a ValueError rather than rows that look right.
    """
    known = {t.id for t in trials}
    values = {(e.trial_id, e.h): e.value for e in evaluations}
    rows = []
    for r in ratings:
        if r.trial_id not in known:
            raise ValueError(
                f"rating {r.id} is of trial {r.trial_id}, which is not among the trials given: "
                "expected the trials, evaluations and ratings of one database"
            )
        rows.append(
            {
                "time": r.time,
                "trial": r.trial_id,
                "candidate": r.h,
                "rater": r.rater,
                "score": r.score,
                "choice": r.choice,
                "versus": r.versus,
                "seconds": r.seconds,
                "value": values.get((r.trial_id, r.h)),
            }
        )
    return rows
