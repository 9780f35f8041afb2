"""Trials and their human scores (evaluations).

Starting a trial, recording a score with the FSVF it updated, finishing a trial with its unit's
best trajectory and the trained SOM, aborting one: each is one transaction, complete or absent.
And reading trials, evaluations and a unit's recent scores back.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

from hubotd.knowledge.fsvf import StateValueFunction
from hubotd.knowledge.raters import UNKNOWN, Rating, check_rater
from hubotd.knowledge.som import SelfOrganizingMap
from hubotd.knowledge.store.base import StoreBase
from hubotd.knowledge.store.models import _fsvf_columns, _som_rows
from hubotd.knowledge.store.records import EvaluationRecord, RatingRecord, TrialRecord
from hubotd.knowledge.store.values import (
    _check_index,
    _decode,
    _encode,
    _float_array,
    _utc_now,
    _vector,
    check_score,
)


class Trials(StoreBase):
    """Writing and reading trials and their evaluations."""

    # ------------------------------------------------------------------ trials

    def start_trial(
        self, target: object, unit: int, label: str | None = None, rater: str | None = None
    ) -> int:
        """Record a trial towards ``target`` (3,) m handled by SOM ``unit``; returns its id.

        ``rater``: whose learned set the trial uses and trains (``[evaluation] per_rater``):
        its FSVF updates, best trajectory and SOM go to that rater's set; None, the shared one.
        """
        t = _float_array(target, "trial target", (3,))
        k = _check_index(unit, "trial unit", 0)
        if label is not None and not isinstance(label, str):
            raise ValueError(f"trial label {label!r}: expected a string or None")
        if rater is not None:
            rater = check_rater(rater)
        with self._locked():
            self._check_writable()
            with self._write() as db:
                table = db["trials"].insert(
                    {
                        "started": _utc_now(),
                        "target": _encode(t)[0],
                        "unit": k,
                        "label": label,
                        "status": "running",
                        "evaluations": 0,
                        # Only when given: a file opened with older migrations has no column.
                        **({} if rater is None else {"rater": rater}),
                    }
                )
                return int(table.last_pk)

    def _running_trial(self, trial_id: int) -> dict[str, Any]:
        rows = list(self._db.query("SELECT * FROM trials WHERE id = ?", [trial_id]))
        if not rows:
            raise ValueError(f"trial {trial_id}: no such trial")
        if rows[0]["status"] != "running":
            raise ValueError(f"trial {trial_id}: {rows[0]['status']}, not running")
        row: dict[str, Any] = rows[0]
        return row

    def record_evaluation(
        self,
        trial_id: int,
        h: int,
        score: int,
        trajectory: object,
        fsvf_unit: int | None = None,
        fsvf: StateValueFunction | None = None,
        hand_path: object | None = None,
        *,
        value: float | None = None,
        ratings: tuple[Rating, ...] | None = None,
    ) -> int:
        """Store the ``h``-th human score of a running trial and the FSVF it updated, atomically.

        ``trajectory`` is the displayed one (configurations × joints, rad); ``hand_path`` the
        hand positions (n, 3) m eq. 9 was applied at, if given. ``fsvf`` is stored as the FSVF of
        ``fsvf_unit`` (default: the trial's unit). ``value`` is what the learner was given when
        it is not ``score`` (a panel's mean; ``score`` is then its nearest integer). ``ratings``
        are stored in the same transaction (None: one score ``score`` by the rater "unknown";
        ``()``: none, they were stored as they came with :meth:`record_rating`). Returns the
        evaluation's id. A stale trial, a repeated ``h``, a rater who already answered or a
        score outside 0–9 is a ValueError and writes nothing.
        """
        trial_id = _check_index(trial_id, "trial id", 1)
        h = _check_index(h, "evaluation index h", 1)
        s = check_score(score)
        if value is not None and not 0.0 <= float(value) <= 9.0:
            raise ValueError(f"evaluation value {value!r}: expected a number 0 … 9")
        if ratings is None:
            ratings = (Rating(UNKNOWN, score=s),)
        traj = _encode(_float_array(trajectory, "displayed trajectory", (None, None)))
        path = None
        if hand_path is not None:
            path = _encode(_float_array(hand_path, "hand path", (None, 3)))
        if fsvf is None and fsvf_unit is not None:
            raise ValueError(f"fsvf_unit {fsvf_unit!r} given without an fsvf to store")
        arrays = None
        if fsvf is not None:
            if fsvf_unit is not None:
                fsvf_unit = _check_index(fsvf_unit, "fsvf unit", 0)
            arrays = _fsvf_columns(fsvf)
        with self._locked():
            self._check_writable()
            with self._write() as db:
                trial = self._running_trial(trial_id)
                taken = db.execute(
                    "SELECT 1 FROM evaluations WHERE trial_id = ? AND h = ?", [trial_id, h]
                ).fetchone()
                if taken:
                    raise ValueError(f"trial {trial_id}: evaluation h={h} is already recorded")
                if arrays is not None and fsvf_unit is None:
                    fsvf_unit = int(trial["unit"])
                now = _utc_now()
                table = db["evaluations"].insert(
                    {
                        "trial_id": trial_id,
                        "h": h,
                        "time": now,
                        "score": s,
                        "trajectory": traj[0],
                        "trajectory_shape": traj[1],
                        "hand_path": None if path is None else path[0],
                        "hand_path_shape": None if path is None else path[1],
                        "fsvf_unit": fsvf_unit,
                        "value": None if value is None else float(value),
                    }
                )
                evaluation_id = int(table.last_pk)
                for rating in ratings:
                    self._insert_rating(db, trial_id, h, rating, now)
                best = trial["best_score"]
                db["trials"].update(
                    trial_id,
                    {
                        "evaluations": int(trial["evaluations"]) + 1,
                        "best_score": s if best is None else min(int(best), s),
                    },
                )
                if arrays is not None:
                    row = {"unit": fsvf_unit, **arrays, "updated": now}
                    if trial.get("rater") is None:
                        db["fsvf"].upsert(row, pk="unit")
                    else:  # the trial learns into its rater's own set
                        db["rater_fsvf"].upsert(
                            {"rater": trial["rater"], **row}, pk=("rater", "unit")
                        )
                return evaluation_id

    def record_rating(self, trial_id: int, h: int, rating: Rating) -> int:
        """Store one rater's answer about candidate ``h`` of a running trial, on its own (a
        panel's answers before the last one); returns its id. A rater who already answered this
        candidate is a ValueError, and nothing is written."""
        trial_id = _check_index(trial_id, "trial id", 1)
        h = _check_index(h, "evaluation index h", 1)
        if not isinstance(rating, Rating):
            raise ValueError(f"rating {rating!r}: expected a Rating")
        with self._locked():
            self._check_writable()
            with self._write() as db:
                self._running_trial(trial_id)
                return self._insert_rating(db, trial_id, h, rating, _utc_now())

    def _insert_rating(self, db: Any, trial_id: int, h: int, rating: Rating, now: str) -> int:
        taken = db.execute(
            "SELECT 1 FROM ratings WHERE trial_id = ? AND h = ? AND rater = ?",
            [trial_id, h, rating.rater],
        ).fetchone()
        if taken:
            raise ValueError(
                f"rater {rating.rater!r} already answered trial {trial_id} candidate {h}: "
                "one answer per rater and candidate"
            )
        table = db["ratings"].insert(
            {
                "trial_id": trial_id,
                "h": h,
                "rater": rating.rater,
                "time": now,
                "score": None if rating.score is None else check_score(rating.score),
                "choice": rating.choice,
                "versus": rating.versus,
                "seconds": None if rating.seconds is None else float(rating.seconds),
            }
        )
        return int(table.last_pk)

    def _rows_of(self, table: str, trial_id: int | None) -> list[dict[str, Any]]:
        """The rows of ``table`` (of one trial if given), in the order they were recorded."""
        sql = f"SELECT * FROM {table}"  # one of this module's table names, never input
        params: list[Any] = []
        if trial_id is not None:
            sql += " WHERE trial_id = ?"
            params.append(trial_id)
        with self._locked(), self._read() as db:
            return list(db.query(sql + " ORDER BY id", params))

    def ratings(self, trial_id: int | None = None) -> list[RatingRecord]:
        """Every rater's answer (of one trial if given), in the order they were recorded."""
        rows = self._rows_of("ratings", trial_id)
        return [
            RatingRecord(
                id=int(r["id"]),
                trial_id=int(r["trial_id"]),
                h=int(r["h"]),
                rater=r["rater"],
                time=r["time"],
                score=None if r["score"] is None else int(r["score"]),
                choice=r["choice"],
                versus=None if r["versus"] is None else int(r["versus"]),
                seconds=None if r["seconds"] is None else float(r["seconds"]),
            )
            for r in rows
        ]

    def finish_trial(
        self,
        trial_id: int,
        best_score: int,
        best_trajectory: object,
        som: SelfOrganizingMap | None,
        *,
        replace: str = "latest",
    ) -> bool:
        """End a running trial: its best score, the unit's stored trajectory, and the trained
        ``som`` (None: no map, e.g. the single-FSVF comparison), atomically. Returns whether
        the unit's trajectory was replaced.

        ``replace="latest"`` stores this trial's best for its unit (the paper: "the best
        trajectory is stored"); ``"better"`` only when its score is strictly lower than the
        stored one. Scores of different targets are not comparable and are noisy, so "better"
        tends to keep a trajectory that got one lucky score (docs/learning.md).
        """
        if replace not in ("latest", "better"):
            raise ValueError(f"replace {replace!r}: expected 'latest' or 'better'")
        trial_id = _check_index(trial_id, "trial id", 1)
        s = check_score(best_score, "best score")
        traj = _encode(_float_array(best_trajectory, "best trajectory", (None, None)))
        som_rows = None if som is None else _som_rows(som)
        with self._locked():
            self._check_writable()
            with self._write() as db:
                trial = self._running_trial(trial_id)
                now = _utc_now()
                db["trials"].update(
                    trial_id, {"status": "finished", "finished": now, "best_score": s}
                )
                unit, rater = int(trial["unit"]), trial.get("rater")
                if rater is None:
                    stored = db.execute(
                        "SELECT score FROM best_trajectories WHERE unit = ?", [unit]
                    ).fetchone()
                else:
                    stored = db.execute(
                        "SELECT score FROM rater_best_trajectories WHERE rater = ? AND unit = ?",
                        [rater, unit],
                    ).fetchone()
                replaced = stored is None or replace == "latest" or s < int(stored[0])
                best = {
                    "unit": unit,
                    "trajectory": traj[0],
                    "trajectory_shape": traj[1],
                    "score": s,
                    "trial_id": trial_id,
                    "updated": now,
                }
                if replaced and rater is None:
                    db["best_trajectories"].upsert(best, pk="unit")
                elif replaced:
                    db["rater_best_trajectories"].upsert(
                        {"rater": rater, **best}, pk=("rater", "unit")
                    )
                if som is not None and rater is not None:
                    reference = _float_array(som.reference, "SOM reference vectors", (None, 3))
                    db["rater_som"].upsert(
                        {
                            "rater": rater,
                            "grid": json.dumps(list(som.params.grid_shape)),
                            "updates": int(som.updates),
                            "reference": _encode(reference)[0],
                            "updated": now,
                        },
                        pk="rater",
                    )
                elif som_rows is not None:
                    header, units = som_rows
                    db["som"].upsert({**header, "updated": now}, pk="id")
                    # The whole map is rewritten: a changed grid must not leave stale units.
                    db.execute("DELETE FROM som_units")
                    db["som_units"].insert_all(units)
                return replaced

    def abort_trial(self, trial_id: int) -> None:
        """End a running trial without a result (e-stop, reset); its scores stay."""
        trial_id = _check_index(trial_id, "trial id", 1)
        with self._locked():
            self._check_writable()
            with self._write() as db:
                self._running_trial(trial_id)
                db["trials"].update(trial_id, {"status": "aborted", "finished": _utc_now()})

    def recent_scores(self, unit: int, n: int, rater: str | None = None) -> list[float]:
        """The last ``n`` values the learner was given whose FSVF update went to ``unit`` of the
        shared set, or of ``rater``'s (a score, or a panel's mean), oldest first."""
        k = _check_index(unit, "unit", 0)
        with self._locked(), self._read() as db:
            rows = db.execute(
                "SELECT coalesce(e.value, e.score) FROM evaluations e "
                "JOIN trials t ON t.id = e.trial_id "
                "WHERE e.fsvf_unit = ? AND t.rater IS ? ORDER BY e.id DESC LIMIT ?",
                [k, rater, int(n)],
            ).fetchall()
        return [float(r[0]) for r in reversed(rows)]

    def trial(self, trial_id: int) -> TrialRecord | None:
        with self._locked(), self._read() as db:
            rows = list(db.query("SELECT * FROM trials WHERE id = ?", [trial_id]))
        return _trial_record(rows[0]) if rows else None

    def trials(self) -> list[TrialRecord]:
        """Every trial, in the order they were started."""
        with self._locked(), self._read() as db:
            rows = list(db.query("SELECT * FROM trials ORDER BY id"))
        return [_trial_record(r) for r in rows]

    def evaluations(self, trial_id: int | None = None) -> list[EvaluationRecord]:
        """Every human evaluation (of one trial if given), in the order they were recorded."""
        return [_evaluation_record(r) for r in self._rows_of("evaluations", trial_id)]

    def trial_count(self, status: str | None = None) -> int:
        """How many trials there are (with ``status`` if given: running, finished, aborted)."""
        with self._locked(), self._read() as db:
            if status is None:
                return int(db.execute("SELECT count(*) FROM trials").fetchone()[0])
            sql = "SELECT count(*) FROM trials WHERE status = ?"
            return int(db.execute(sql, [status]).fetchone()[0])

    def rating_count(self) -> int:
        with self._locked(), self._read() as db:
            return int(db.execute("SELECT count(*) FROM ratings").fetchone()[0])

    def evaluation_count(self) -> int:
        with self._locked(), self._read() as db:
            return int(db.execute("SELECT count(*) FROM evaluations").fetchone()[0])


def _trial_record(r: Mapping[str, Any]) -> TrialRecord:
    return TrialRecord(
        id=int(r["id"]),
        started=r["started"],
        finished=r["finished"],
        target=_vector(r["target"], f"trial {r['id']} target"),
        unit=int(r["unit"]),
        label=r["label"],
        rater=r.get("rater"),
        status=r["status"],
        best_score=None if r["best_score"] is None else int(r["best_score"]),
        evaluations=int(r["evaluations"]),
    )


def _evaluation_record(r: Mapping[str, Any]) -> EvaluationRecord:
    hand = None
    if r["hand_path"] is not None:
        hand = _decode(r["hand_path"], r["hand_path_shape"], f"evaluation {r['id']} hand path")
    return EvaluationRecord(
        id=int(r["id"]),
        trial_id=int(r["trial_id"]),
        h=int(r["h"]),
        time=r["time"],
        score=int(r["score"]),
        trajectory=_decode(r["trajectory"], r["trajectory_shape"], f"evaluation {r['id']}"),
        hand_path=hand,
        fsvf_unit=None if r["fsvf_unit"] is None else int(r["fsvf_unit"]),
        value=float(r["score"] if r["value"] is None else r["value"]),
    )
