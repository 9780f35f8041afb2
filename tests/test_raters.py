"""Raters: their names, their ratings in the store, schema v2 files and exports becoming ratings
by "unknown", the agreement figures (hubotd.knowledge.agreement) and ``hubotd knowledge raters``
and ``hubotd knowledge export-scores``."""

from __future__ import annotations

import csv
import io
import json
import sqlite3
import subprocess
from collections import defaultdict
from pathlib import Path
from typing import Any

import krippendorff
import numpy as np
import pytest
from support import HUBOTD, write_old_evaluation

from hubotd.knowledge.agreement import (
    SCORE_COLUMNS,
    krippendorff_alpha,
    learning_curve,
    rater_summary,
    score_rows,
)
from hubotd.knowledge.fsvf import StateValueFunction
from hubotd.knowledge.migrations import MIGRATIONS, SCHEMA_VERSION
from hubotd.knowledge.params import FSVFParams
from hubotd.knowledge.raters import UNKNOWN, Rating, check_rater
from hubotd.knowledge.store import (
    EvaluationRecord,
    KnowledgeStore,
    RatingRecord,
    TrialRecord,
)

TARGET = np.array([0.35, -0.2, 0.95])
PANEL = ("alice", "bob", "carol")


@pytest.fixture
def db_path(tmp_path: Path) -> Path:
    return tmp_path / "knowledge.db"


def snapshot(path: Path) -> list[str]:
    """Every row, as another process would read the committed file."""
    conn = sqlite3.connect(path)
    try:
        return list(conn.iterdump())
    finally:
        conn.close()


def user_version(path: Path) -> int:
    conn = sqlite3.connect(path)
    try:
        return int(conn.execute("PRAGMA user_version").fetchone()[0])
    finally:
        conn.close()


def hubotd(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [HUBOTD, "knowledge", *args], capture_output=True, text=True, timeout=120, check=False
    )


def panel_db(path: Path, seed: int = 7) -> None:
    """Four finished trials of five candidates scored by a panel of three who disagree a little
    (each their own bias and noise), carol now and then absent; one candidate scored by alice
    alone; dave answering pairwise only; and a candidate whose panel had not finished when the
    trial ended (ratings, no evaluation)."""
    rng = np.random.default_rng(seed)
    bias = {"alice": 0, "bob": 1, "carol": -1}
    with KnowledgeStore(path, robot_id="hubot-panel") as store:
        for trial_no in range(4):
            t = store.start_trial(TARGET + rng.normal(0, 0.02, 3), 4)
            scores = []
            for h in range(1, 6):
                quality = int(rng.integers(1, 9))
                panel = [r for r in PANEL if r != "carol" or rng.random() > 0.25]
                if trial_no == 1 and h == 3:
                    panel = ["alice"]
                given = [
                    Rating(r, score=int(np.clip(quality + bias[r] + rng.integers(-1, 2), 0, 9)))
                    for r in panel
                ]
                if h > 1 and trial_no != 1:
                    choice = str(rng.choice(["a", "same", "b"]))
                    seconds = float(rng.uniform(0.5, 4))
                    given.insert(0, Rating("dave", choice=choice, versus=h - 1, seconds=seconds))
                for rating in given[:-1]:
                    store.record_rating(t, h, rating)
                mean = float(np.mean([r.score for r in given if r.score is not None]))
                store.record_evaluation(
                    t, h, round(mean), rng.normal(size=(6, 4)), value=mean, ratings=(given[-1],)
                )
                scores.append(round(mean))
            if trial_no == 3:
                store.record_rating(t, 6, Rating("alice", score=2, seconds=1.5))
            store.finish_trial(t, min(scores), rng.normal(size=(6, 4)), None)


# ---------------------------------------------------------------------- names


def test_check_rater_trims_and_refuses_unusable_names_saying_why() -> None:
    assert check_rater("  alice \t") == "alice"
    assert check_rater("P" * 64) == "P" * 64
    assert check_rater(" " + "P" * 64 + " ") == "P" * 64  # the limit is on the trimmed name
    with pytest.raises(ValueError, match="rater name is empty"):
        check_rater("")
    with pytest.raises(ValueError, match="rater name is empty"):
        check_rater("   ")
    with pytest.raises(ValueError, match="rater name of 65 characters: expected at most 64"):
        check_rater("P" * 65)
    with pytest.raises(ValueError, match=r"control character U\+0007: expected printable"):
        check_rater("a\x07b")
    with pytest.raises(ValueError, match=r"control character U\+000A"):
        check_rater("a\nb")
    with pytest.raises(ValueError, match="expected a name"):
        check_rater(7)


# ---------------------------------------------------------------------- the store


def test_a_rating_round_trips_through_the_store(db_path: Path) -> None:
    with KnowledgeStore(db_path) as store:
        t = store.start_trial(TARGET, 4)
        first = store.record_rating(t, 1, Rating("alice", score=3, seconds=2.25))
        second = store.record_rating(t, 2, Rating("bob", choice="b", versus=1))
        got = store.ratings()
        assert store.ratings(trial_id=t) == got and store.ratings(trial_id=t + 1) == []
    assert [r.id for r in got] == [first, second]
    alice, bob = got
    assert (alice.trial_id, alice.h, alice.rater, alice.score, alice.seconds) == (
        t, 1, "alice", 3, 2.25,
    )  # fmt: skip
    assert (alice.choice, alice.versus) == (None, None)
    assert (bob.h, bob.rater, bob.score, bob.choice, bob.versus, bob.seconds) == (
        2, "bob", None, "b", 1, None,
    )  # fmt: skip
    assert alice.time <= bob.time


def test_a_rater_answers_a_candidate_once_and_a_refusal_writes_nothing(db_path: Path) -> None:
    with KnowledgeStore(db_path) as store:
        t = store.start_trial(TARGET, 4)
        store.record_rating(t, 1, Rating("alice", score=3))
        before = snapshot(db_path)
        with pytest.raises(ValueError, match="rater 'alice' already answered trial 1 candidate 1"):
            store.record_rating(t, 1, Rating("alice", score=5))
        with pytest.raises(ValueError, match="rater 'alice' already answered"):
            panel = (Rating("bob", score=5), Rating("alice", score=4))
            store.record_evaluation(t, 1, 4, np.zeros((6, 4)), ratings=panel)
        assert snapshot(db_path) == before
        assert [r.rater for r in store.ratings()] == ["alice"] and store.evaluations() == []
        trial = store.trial(t)
        assert trial is not None and (trial.evaluations, trial.best_score) == (0, None)
        store.record_rating(t, 2, Rating("alice", score=5))  # another candidate is free


def test_a_panel_gives_three_ratings_and_the_learner_their_mean(db_path: Path) -> None:
    with KnowledgeStore(db_path) as store:
        t = store.start_trial(TARGET, 4)
        store.record_rating(t, 1, Rating("alice", score=2))
        store.record_rating(t, 1, Rating("bob", score=4))
        mean = (2 + 4 + 5) / 3
        store.record_evaluation(
            t,
            1,
            round(mean),
            np.zeros((6, 4)),
            fsvf=StateValueFunction(FSVFParams()),
            value=mean,
            ratings=(Rating("carol", score=5),),
        )
        ratings = store.ratings(t)
        (evaluation,) = store.evaluations(t)
        assert store.recent_scores(4, 5) == [mean]
    assert [(r.rater, r.score) for r in ratings] == [("alice", 2), ("bob", 4), ("carol", 5)]
    assert (evaluation.score, evaluation.value) == (4, mean)


def test_a_score_outside_0_to_9_in_a_rating_is_refused(db_path: Path) -> None:
    with KnowledgeStore(db_path) as store:
        t = store.start_trial(TARGET, 4)
        before = snapshot(db_path)
        with pytest.raises(ValueError, match=r"score 10: expected an integer 0 \(excellent\) … 9"):
            store.record_rating(t, 1, Rating("alice", score=10))
        with pytest.raises(ValueError, match="score -1: expected an integer 0"):
            store.record_evaluation(t, 1, 3, np.zeros((6, 4)), ratings=(Rating("bob", score=-1),))
        assert snapshot(db_path) == before
        assert store.ratings() == [] and store.evaluations() == []


# ---------------------------------------------------------------------- schema version 2


def test_a_v2_file_migrates_its_scores_to_ratings_by_unknown(db_path: Path) -> None:
    rng = np.random.default_rng(3)
    fsvf = StateValueFunction(FSVFParams())
    scores = (6, 2, 5)
    with KnowledgeStore(db_path, migrations=MIGRATIONS[:2]) as old:
        assert old.schema_version == 2
        trial = old.start_trial(TARGET, 4)
        for h, score in enumerate(scores, start=1):
            write_old_evaluation(old, trial, h, score, rng.normal(size=(6, 4)), fsvf, 4)
    before = snapshot(db_path)

    with KnowledgeStore(db_path, readonly=True) as viewer:  # a migrated copy in memory
        assert (viewer.file_version, viewer.schema_version) == (2, SCHEMA_VERSION)
        assert [(r.rater, r.score) for r in viewer.ratings()] == [(UNKNOWN, s) for s in scores]
    assert snapshot(db_path) == before and user_version(db_path) == 2

    with KnowledgeStore(db_path) as store:
        ratings = store.ratings()
        evaluations = store.evaluations()
    assert [(r.trial_id, r.h, r.rater, r.score) for r in ratings] == [
        (trial, h, UNKNOWN, score) for h, score in enumerate(scores, start=1)
    ]
    assert all(r.choice is None and r.versus is None and r.seconds is None for r in ratings)
    assert [r.time for r in ratings] == [e.time for e in evaluations]
    assert [(e.score, e.value) for e in evaluations] == [(s, float(s)) for s in scores]
    assert user_version(db_path) == SCHEMA_VERSION
    conn = sqlite3.connect(db_path)
    try:
        assert conn.execute("SELECT name FROM schema_migrations WHERE version = 3").fetchone() == (
            "raters",
        )
        nulls = conn.execute("SELECT count(*) FROM evaluations WHERE value IS NULL").fetchone()
        assert nulls == (len(scores),)  # the value column is new: the old scores are the values
    finally:
        conn.close()


def v2_export(tmp_path: Path) -> tuple[dict[str, Any], list[int]]:
    """What a v2 hubotd exported: today's document without ratings or values. Its scores were
    given by alice, so ratings by "unknown" after the import can only come from the scores."""
    scores = [7, 3, 4]
    with KnowledgeStore(tmp_path / "source.db") as source:
        t = source.start_trial(TARGET, 2)
        for h, score in enumerate(scores, start=1):
            alice = (Rating("alice", score=score),)
            source.record_evaluation(
                t, h, score, np.zeros((6, 4)), value=score + 0.25, ratings=alice
            )
        source.finish_trial(t, 3, np.zeros((6, 4)), None)
        data = source.export_json()
    del data["ratings"]
    del data["counters"]["ratings"]
    for e in data["evaluations"]:
        del e["value"]
    data["schema_version"] = 2
    return data, scores


def test_a_v2_export_imports_its_scores_as_ratings_by_unknown(tmp_path: Path) -> None:
    data, scores = v2_export(tmp_path)
    with KnowledgeStore(tmp_path / "fresh.db") as fresh:
        fresh.import_json(data)
        ratings = fresh.ratings()
        evaluations = fresh.evaluations()
        assert fresh.stats()["raters"] == 1
    assert [(r.h, r.rater, r.score) for r in ratings] == [
        (h, UNKNOWN, s) for h, s in enumerate(scores, start=1)
    ]
    assert [(e.score, e.value) for e in evaluations] == [(s, float(s)) for s in scores]


def test_a_v2_export_that_carries_ratings_is_refused(tmp_path: Path) -> None:
    data, _ = v2_export(tmp_path)
    data["ratings"] = []
    with KnowledgeStore(tmp_path / "fresh.db") as fresh:
        with pytest.raises(ValueError, match="ratings: a schema version 2 export has none"):
            fresh.import_json(data)
        assert fresh.is_empty() and fresh.ratings() == []


# ---------------------------------------------------------------------- agreement


def rating(
    i: int, trial: int, h: int, rater: str, score: int | None = None, **kw: Any
) -> RatingRecord:
    fields: dict[str, Any] = {"choice": None, "versus": None, "seconds": None, **kw}
    return RatingRecord(
        id=i, trial_id=trial, h=h, rater=rater, time=f"t{i:03}", score=score, **fields
    )


def trial(i: int, best: int | None, status: str = "finished") -> TrialRecord:
    return TrialRecord(
        id=i, started="", finished=None, target=np.zeros(3), unit=0, label=None,
        status=status, best_score=best, evaluations=0,
    )  # fmt: skip


def test_rater_summary_shows_how_each_rater_uses_the_scale() -> None:
    ratings = [
        rating(1, 1, 1, "bob", 3),
        rating(2, 1, 1, "alice", 0),
        rating(3, 1, 2, "alice", 9),
        rating(4, 1, 2, "bob", 6),
        rating(5, 1, 3, "bob", 3),
        rating(6, 1, 3, "dave", choice="a", versus=2),
    ]
    summary = rater_summary(ratings)
    assert list(summary) == ["alice", "bob", "dave"]
    assert summary["alice"] == {
        "count": 2, "choices": 0, "mean": 4.5, "min": 0, "max": 9, "range_used": 1.0,
        "histogram": [1, 0, 0, 0, 0, 0, 0, 0, 0, 1],
    }  # fmt: skip
    assert summary["bob"]["mean"] == 4.0 and summary["bob"]["range_used"] == pytest.approx(0.4)
    assert summary["bob"]["histogram"] == [0, 0, 0, 2, 0, 0, 1, 0, 0, 0]
    assert summary["dave"] == {
        "count": 0, "choices": 1, "mean": None, "min": None, "max": None, "range_used": 0.0,
        "histogram": [0] * 10,
    }  # fmt: skip


def test_alpha_leaves_out_unknown_choices_and_lone_scores_and_needs_variation() -> None:
    agreeing = [rating(1, 1, 1, "alice", 2), rating(2, 1, 1, "bob", 2)]
    agreeing += [rating(3, 1, 2, "alice", 7), rating(4, 1, 2, "bob", 7)]
    assert krippendorff_alpha(agreeing) == pytest.approx(1.0)
    # "unknown" disagreeing wildly, a choice and a candidate only alice scored change nothing.
    noise = [rating(5, 1, 1, UNKNOWN, 9), rating(6, 1, 2, UNKNOWN, 0)]
    noise += [rating(7, 1, 3, "alice", 0), rating(8, 1, 3, "bob", choice="b", versus=2)]
    assert krippendorff_alpha(agreeing + noise) == pytest.approx(1.0)
    assert krippendorff_alpha(noise) is None  # no candidate two named raters scored
    same = [rating(1, 1, 1, "alice", 3), rating(2, 1, 1, "bob", 3), rating(3, 1, 2, "bob", 3)]
    with np.errstate(all="raise"):  # α is 0/0 here: None, and no warning on the way
        assert krippendorff_alpha(same) is None
    assert krippendorff_alpha([]) is None


def test_the_learning_curve_averages_each_raters_best_per_block() -> None:
    trials = [
        trial(1, 4),
        trial(2, 2, "aborted"),
        trial(3, 5),
        trial(4, 1),
        trial(5, None, "running"),
    ]
    ratings = [
        rating(1, 1, 1, "alice", 6), rating(2, 1, 2, "alice", 4), rating(3, 1, 1, "bob", 5),
        rating(4, 2, 1, "alice", 0),  # an aborted trial: left out
        rating(5, 3, 1, "alice", 5), rating(6, 3, 1, "bob", choice="same", versus=1),
        rating(7, 4, 1, "bob", 1), rating(8, 4, 2, "bob", 3),
        rating(9, 5, 1, "alice", 0),  # still running: left out
    ]  # fmt: skip
    curve = learning_curve(trials, ratings, block=2)  # blocks: trials (1, 3) and (4)
    assert curve == [
        {"rater": "*", "block": 0, "trials": 2, "mean_best": 4.5},
        {"rater": "*", "block": 1, "trials": 1, "mean_best": 1.0},
        {"rater": "alice", "block": 0, "trials": 2, "mean_best": 4.5},
        {"rater": "bob", "block": 0, "trials": 1, "mean_best": 5.0},
        {"rater": "bob", "block": 1, "trials": 1, "mean_best": 1.0},
    ]
    assert learning_curve(trials, ratings)[:1] == [
        {"rater": "*", "block": 0, "trials": 3, "mean_best": pytest.approx(10 / 3)}
    ]
    with pytest.raises(ValueError, match="block 0: expected a whole number of trials >= 1"):
        learning_curve(trials, ratings, block=0)


def test_score_rows_give_each_rating_the_value_the_learner_got() -> None:
    evaluation = EvaluationRecord(
        id=1, trial_id=1, h=1, time="", score=4, trajectory=np.zeros((6, 4)), hand_path=None,
        fsvf_unit=0, value=3.5,
    )  # fmt: skip
    ratings = [
        rating(1, 1, 1, "alice", 3, seconds=1.25),
        rating(2, 1, 1, "bob", 4),
        rating(3, 1, 2, "bob", choice="a", versus=1),
    ]
    rows = score_rows([trial(1, 4)], [evaluation], ratings)
    assert all(tuple(row) == SCORE_COLUMNS for row in rows)
    assert rows[0] == {
        "time": "t001", "trial": 1, "candidate": 1, "rater": "alice", "score": 3, "choice": None,
        "versus": None, "seconds": 1.25, "value": 3.5,
    }  # fmt: skip
    assert rows[1]["value"] == 3.5
    assert (rows[2]["choice"], rows[2]["versus"], rows[2]["value"]) == ("a", 1, None)
    with pytest.raises(ValueError, match="rating 1 is of trial 1, which is not among the trials"):
        score_rows([trial(2, 4)], [evaluation], ratings)


# ---------------------------------------------------------------------- hubotd knowledge


def alpha_from_csv(text: str) -> tuple[float, int]:
    """Krippendorff's α (ordinal) and its unit count, computed here from the exported rows:
    the named raters' scores of the candidates two or more of them scored."""
    by_unit: dict[tuple[str, str], dict[str, int]] = defaultdict(dict)
    for row in csv.DictReader(io.StringIO(text)):
        if row["score"] != "" and row["rater"] != UNKNOWN:
            by_unit[(row["trial"], row["candidate"])][row["rater"]] = int(row["score"])
    units = [u for u, scores in by_unit.items() if len(scores) >= 2]
    raters = sorted({r for u in units for r in by_unit[u]})
    matrix = [[by_unit[u].get(r, np.nan) for u in units] for r in raters]
    alpha = krippendorff.alpha(
        reliability_data=matrix, level_of_measurement="ordinal", value_domain=range(10)
    )
    return float(alpha), len(units)


def test_raters_alpha_is_krippendorffs_over_the_exported_scores(
    db_path: Path, tmp_path: Path
) -> None:
    panel_db(db_path)
    scores = hubotd("export-scores", "--db", str(db_path), "--csv")
    assert scores.returncode == 0, scores.stderr
    out = tmp_path / "scores.csv"
    assert hubotd("export-scores", "--db", str(db_path), "--csv", "--out", str(out)).returncode == 0
    assert out.read_text(encoding="utf-8") == scores.stdout
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".scores.csv.")]

    rows = list(csv.DictReader(io.StringIO(scores.stdout)))
    assert tuple(rows[0]) == SCORE_COLUMNS
    with KnowledgeStore(db_path, readonly=True) as store:
        ratings = store.ratings()
        values = {(e.trial_id, e.h): e.value for e in store.evaluations()}
    assert len(rows) == len(ratings)
    for row, r in zip(rows, ratings, strict=True):
        assert (row["time"], int(row["trial"]), int(row["candidate"]), row["rater"]) == (
            r.time, r.trial_id, r.h, r.rater,
        )  # fmt: skip
        assert row["score"] == ("" if r.score is None else str(r.score))
        assert (row["choice"], row["versus"]) == (r.choice or "", str(r.versus or ""))
        assert row["seconds"] == ("" if r.seconds is None else repr(r.seconds))
        value = values.get((r.trial_id, r.h))
        assert row["value"] == ("" if value is None else repr(value))
    assert any(row["value"] == "" for row in rows)  # the candidate whose panel did not finish

    report = hubotd("raters", "--db", str(db_path), "--json")
    assert report.returncode == 0, report.stderr
    doc = json.loads(report.stdout)
    assert set(doc) == {"raters", "alpha", "alpha_units", "curve"}
    expected, units = alpha_from_csv(scores.stdout)
    assert units == 4 * 5 - 1  # every candidate but the one alice scored alone
    assert doc["alpha_units"] == units
    assert doc["alpha"] == pytest.approx(expected, rel=1e-12)
    assert 0.0 < doc["alpha"] < 1.0  # they disagree a little
    assert list(doc["raters"]) == ["alice", "bob", "carol", "dave"]
    assert doc["raters"]["alice"]["count"] == 4 * 5 + 1 and doc["raters"]["dave"]["count"] == 0
    assert doc["raters"]["dave"]["choices"] == 3 * 4
    assert {p["rater"] for p in doc["curve"]} == {"*", "alice", "bob", "carol"}
    assert [p["trials"] for p in doc["curve"] if p["rater"] == "*"] == [4]

    text = hubotd("raters", "--db", str(db_path))
    assert text.returncode == 0, text.stderr
    lines = text.stdout.splitlines()
    for name in ("alice", "bob", "carol", "dave"):
        assert any(line.startswith(name) for line in lines), text.stdout
    assert f"Krippendorff's alpha (ordinal): {doc['alpha']:.3f} over {units} candidates" in (
        text.stdout
    )


def test_raters_alpha_is_none_when_no_candidate_has_two_raters(db_path: Path) -> None:
    with KnowledgeStore(db_path) as store:
        for h, rater in enumerate(("alice", "bob", UNKNOWN), start=1):
            t = store.start_trial(TARGET, 1)
            store.record_evaluation(t, 1, h, np.zeros((6, 4)), ratings=(Rating(rater, score=h),))
            if rater == UNKNOWN:  # "unknown" beside a named rater is no second rater
                store.record_rating(t, 1, Rating("alice", score=h + 1))
    report = hubotd("raters", "--db", str(db_path), "--json")
    assert report.returncode == 0, report.stderr
    doc = json.loads(report.stdout)
    assert (doc["alpha"], doc["alpha_units"]) == (None, 0)
    assert doc["raters"][UNKNOWN]["count"] == 1 and doc["raters"]["alice"]["count"] == 2
    text = hubotd("raters", "--db", str(db_path))
    assert "Krippendorff's alpha (ordinal): none: no candidates scored by 2 or more" in text.stdout


def test_the_rater_commands_refuse_a_missing_file_and_need_csv(tmp_path: Path) -> None:
    missing = tmp_path / "missing.db"
    for args in (("raters", "--json"), ("export-scores", "--csv")):
        done = hubotd(*args, "--db", str(missing))
        assert done.returncode == 1 and done.stdout == ""
        assert done.stderr.strip() == (
            f"hubotd knowledge {args[0]}: {missing}: no such knowledge database"
        )
    assert not missing.exists()
    done = hubotd("export-scores", "--db", str(missing))
    assert done.returncode == 2 and "the following arguments are required: --csv" in done.stderr
