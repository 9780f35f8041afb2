"""The store's content as JSON-ready data: the summary (:meth:`Exchange.stats`), the whole
export (:meth:`Exchange.export_json`) and its import (:meth:`Exchange.import_json`: every field
checked, then one transaction), as ``hubotd knowledge show|export|import`` use them."""

from __future__ import annotations

import json
import math
import sqlite3
from collections.abc import Mapping, Sequence
from typing import Any

from hubotd.knowledge.raters import UNKNOWN, Rating, check_rater
from hubotd.knowledge.store.base import StoreBase
from hubotd.knowledge.store.errors import ImportRefusedError, SchemaVersionError
from hubotd.knowledge.store.records import TRIAL_STATUSES
from hubotd.knowledge.store.values import (
    _check_error,
    _check_grid,
    _check_index,
    _decode,
    _encode,
    _float_array,
    _square,
    _vector,
    check_score,
)

#: The ``format`` field of an export, so a stray JSON file is told from a backup.
EXPORT_FORMAT = "hubotd-knowledge"

#: Tables the export holds, in an order that satisfies the foreign keys on import.
_DATA_TABLES = (
    "meta",
    "som",
    "som_units",
    "trials",
    "evaluations",
    "ratings",
    "fsvf",
    "best_trajectories",
    "rater_som",
    "rater_fsvf",
    "rater_best_trajectories",
    "gesture_snn",
    "gesture_som",
    "gestures",
    "gesture_trajectories",
)

#: The AUTOINCREMENT counters an export carries.
_COUNTERS = ("trials", "evaluations", "ratings", "gestures")

#: The export versions :meth:`Exchange.import_json` reads: this schema's, and version 2's (from
#: before raters), whose scores become ratings of the rater "unknown" as the migration makes them.
IMPORTABLE_VERSIONS = (2, 3)


class Exchange(StoreBase):
    """Summary, export, import."""

    def stats(self) -> dict[str, Any]:
        """Counts and a few figures, JSON-ready (``trials``, ``evaluations`` and ``gestures`` are
        counts; ``gesture_units`` is how many gesture SOM units hold a trajectory)."""
        with self._locked(), self._read() as db:
            by_status = dict.fromkeys(TRIAL_STATUSES, 0)
            for status, n in db.execute("SELECT status, count(*) FROM trials GROUP BY status"):
                by_status[status] = int(n)
            n_eval, mean = db.execute("SELECT count(*), avg(score) FROM evaluations").fetchone()
            last = db.execute("SELECT max(id) FROM trials").fetchone()[0]
            som = db.execute("SELECT grid_x, grid_y, grid_z, updates FROM som").fetchone()
            fsvf_units = db.execute("SELECT count(*) FROM fsvf").fetchone()[0]
            traj_units = db.execute("SELECT count(*) FROM best_trajectories").fetchone()[0]
            gestures = db.execute("SELECT count(*) FROM gestures").fetchone()[0]
            n_ratings, n_raters = db.execute(
                "SELECT count(*), count(DISTINCT rater) FROM ratings"
            ).fetchone()
            gesture_units = db.execute("SELECT count(*) FROM gesture_trajectories").fetchone()[0]
        return {
            "schema_version": self.schema_version,
            "trials": sum(by_status.values()),
            "trials_by_status": by_status,
            "last_trial": last,
            "evaluations": int(n_eval),
            "mean_score": None if mean is None else float(mean),
            "ratings": int(n_ratings),
            "raters": int(n_raters),
            "som": None if som is None else {"grid": list(som[:3]), "updates": int(som[3])},
            "fsvf_units": int(fsvf_units),
            "trajectory_units": int(traj_units),
            "gestures": int(gestures),
            "gesture_units": int(gesture_units),
        }

    def export_json(self) -> dict[str, Any]:
        """Everything the store holds as JSON-ready data, arrays as nested lists.

        Deterministic (no export time): two exports of one file are equal.
        """
        with self._locked(), self._read() as db:
            rows = {t: list(db.query(f"SELECT * FROM {t} ORDER BY 1")) for t in _DATA_TABLES}
            counters = {
                r["name"]: int(r["seq"])
                for r in db.query("SELECT name, seq FROM sqlite_sequence ORDER BY name")
            }
        som = None
        if rows["som"]:
            h = rows["som"][0]
            som = {
                "grid_shape": [h["grid_x"], h["grid_y"], h["grid_z"]],
                "updates": h["updates"],
                "updated": h["updated"],
                "units": [
                    {
                        "unit": u["unit"],
                        "grid": [u["gx"], u["gy"], u["gz"]],
                        "reference": _vector(u["reference"], f"SOM unit {u['unit']}").tolist(),
                    }
                    for u in rows["som_units"]
                ],
            }

        def array(row: Mapping[str, Any], name: str) -> Any:
            if row[name] is None:
                return None
            return _decode(row[name], row[f"{name}_shape"], name).tolist()

        gesture_memory = None
        if rows["gesture_snn"] or rows["gesture_som"] or rows["gesture_trajectories"]:
            snn = rows["gesture_snn"][0] if rows["gesture_snn"] else None
            gsom = rows["gesture_som"][0] if rows["gesture_som"] else None
            gesture_memory = {
                "snn": None
                if snn is None
                else {"weights": array(snn, "weights"), "updated": snn["updated"]},
                "som": None
                if gsom is None
                else {
                    "grid_shape": json.loads(gsom["grid_shape"]),
                    "updates": gsom["updates"],
                    "reference": array(gsom, "reference"),
                    "updated": gsom["updated"],
                },
                "trajectories": [
                    {
                        "unit": r["unit"],
                        "trajectory": array(r, "trajectory"),
                        "error": r["error"],
                        "gesture_id": r["gesture_id"],
                        "updated": r["updated"],
                    }
                    for r in rows["gesture_trajectories"]
                ],
            }

        return {
            "format": EXPORT_FORMAT,
            "schema_version": self.schema_version,
            "meta": {r["key"]: json.loads(r["value"]) for r in rows["meta"]},
            "counters": counters,
            "som": som,
            "fsvfs": [
                {
                    "unit": r["unit"],
                    "centres": array(r, "centres"),
                    "widths": array(r, "widths"),
                    "weights": array(r, "weights"),
                    "updated": r["updated"],
                }
                for r in rows["fsvf"]
            ],
            "best_trajectories": [
                {
                    "unit": r["unit"],
                    "trajectory": array(r, "trajectory"),
                    "score": r["score"],
                    "trial_id": r["trial_id"],
                    "updated": r["updated"],
                }
                for r in rows["best_trajectories"]
            ],
            "trials": [
                {
                    "id": r["id"],
                    "started": r["started"],
                    "finished": r["finished"],
                    "target": _vector(r["target"], f"trial {r['id']} target").tolist(),
                    "unit": r["unit"],
                    "label": r["label"],
                    "rater": r["rater"],
                    "status": r["status"],
                    "best_score": r["best_score"],
                    "evaluations": r["evaluations"],
                }
                for r in rows["trials"]
            ],
            "rater_soms": [
                {
                    "rater": r["rater"],
                    "grid_shape": json.loads(r["grid"]),
                    "updates": r["updates"],
                    "reference": _decode(
                        r["reference"], json.dumps([len(r["reference"]) // 24, 3]), "reference"
                    ).tolist(),
                    "updated": r["updated"],
                }
                for r in rows["rater_som"]
            ],
            "rater_fsvfs": [
                {
                    "rater": r["rater"],
                    "unit": r["unit"],
                    "centres": array(r, "centres"),
                    "widths": array(r, "widths"),
                    "weights": array(r, "weights"),
                    "updated": r["updated"],
                }
                for r in rows["rater_fsvf"]
            ],
            "rater_best_trajectories": [
                {
                    "rater": r["rater"],
                    "unit": r["unit"],
                    "trajectory": array(r, "trajectory"),
                    "score": r["score"],
                    "trial_id": r["trial_id"],
                    "updated": r["updated"],
                }
                for r in rows["rater_best_trajectories"]
            ],
            "evaluations": [
                {
                    "id": r["id"],
                    "trial_id": r["trial_id"],
                    "h": r["h"],
                    "time": r["time"],
                    "score": r["score"],
                    "trajectory": array(r, "trajectory"),
                    "hand_path": array(r, "hand_path"),
                    "fsvf_unit": r["fsvf_unit"],
                    "value": r["value"],
                }
                for r in rows["evaluations"]
            ],
            "ratings": [
                {
                    "id": r["id"],
                    "trial_id": r["trial_id"],
                    "h": r["h"],
                    "rater": r["rater"],
                    "time": r["time"],
                    "score": r["score"],
                    "choice": r["choice"],
                    "versus": r["versus"],
                    "seconds": r["seconds"],
                }
                for r in rows["ratings"]
            ],
            "gesture_memory": gesture_memory,
            "gestures": [
                {
                    "id": r["id"],
                    "time": r["time"],
                    "label": r["label"],
                    "unit": r["unit"],
                    "path": array(r, "path"),
                    "trajectory": array(r, "trajectory"),
                    "hand_path": array(r, "hand_path"),
                    "error": r["error"],
                }
                for r in rows["gestures"]
            ],
        }

    def is_empty(self) -> bool:
        """True when no trial, gesture, model or metadata beyond the open's own bookkeeping is
        stored."""
        with self._locked(), self._read() as db:
            return all(
                db.execute(f"SELECT count(*) FROM {t}").fetchone()[0] == 0
                for t in _DATA_TABLES
                if t != "meta"
            )

    def import_json(self, data: Mapping[str, Any], *, replace: bool = False) -> None:
        """Load an :meth:`export_json` document, in one transaction.

        Refuses a schema version other than :data:`IMPORTABLE_VERSIONS`
        (:class:`SchemaVersionError`) and, unless ``replace``,
        a database that already holds trials, gestures or models (:class:`ImportRefusedError`).
        Invalid content is a ValueError naming the place in the document; nothing is written
        then.
        """
        if not isinstance(data, Mapping) or data.get("format") != EXPORT_FORMAT:
            raise ValueError(f'not a knowledge export: no "format": "{EXPORT_FORMAT}" field')
        version = data.get("schema_version")
        if version not in IMPORTABLE_VERSIONS or version > self.schema_version:
            raise SchemaVersionError(
                f"the export is schema version {version!r}, this database is schema version "
                f"{self.schema_version}; import it with the hubotd that wrote it, then open "
                "the database with this one to migrate it"
            )
        rows = _import_rows(data, version)
        with self._locked():
            self._check_writable()
            try:
                self._write_import(rows, replace)
            except sqlite3.IntegrityError as exc:
                # E.g. an evaluation of a trial the export does not hold, or a unit's gesture
                # trajectory from a gesture of another unit; rolled back already.
                raise ValueError(f"the export's rows contradict each other: {exc}") from None

    def _write_import(self, rows: Mapping[str, Any], replace: bool) -> None:
        with self._write() as db:
            if not replace:
                for t in _DATA_TABLES[1:]:
                    if db.execute(f"SELECT count(*) FROM {t}").fetchone()[0]:
                        raise ImportRefusedError(
                            f"{self.path}: already holds knowledge ({t} is not empty); "
                            "import into a new file or replace it explicitly"
                        )
            for t in reversed(_DATA_TABLES):
                db.execute(f"DELETE FROM {t}")
            # Reset the id counters, then set them to the export's: the next trial id
            # continues where the exported robot stopped.
            db.execute("DELETE FROM sqlite_sequence")
            for t in _DATA_TABLES:
                if rows[t]:
                    db[t].insert_all(rows[t])
            for name, seq in rows["counters"]:
                db.execute("DELETE FROM sqlite_sequence WHERE name = ?", [name])
                db.execute("INSERT INTO sqlite_sequence (name, seq) VALUES (?, ?)", [name, seq])


def _field(item: Mapping[str, Any], key: str, where: str) -> Any:
    if not isinstance(item, Mapping) or key not in item:
        raise ValueError(f"{where}: missing field {key!r}")
    return item[key]


def _opt_text(value: object, where: str) -> str | None:
    if value is not None and not isinstance(value, str):
        raise ValueError(f"{where}: {value!r} is not a string or null")
    return value


def _rater_key(item: Mapping[str, Any], where: str, per_rater: bool) -> dict[str, Any]:
    """``{"rater": …}`` of a row of a rater's set (checked), ``{}`` for the shared set's."""
    if not per_rater:
        return {}
    try:
        return {"rater": check_rater(_field(item, "rater", where))}
    except ValueError as exc:
        raise ValueError(f"{where}.rater: {exc}") from None


def _fsvf_row(f: Mapping[str, Any], where: str) -> dict[str, Any]:
    weights = _float_array(_field(f, "weights", where), f"{where}.weights", (None,) * 3)
    k = weights.shape[0]
    row: dict[str, Any] = {"unit": _check_index(_field(f, "unit", where), f"{where}.unit", 0)}
    for name, shape in (("centres", (3, k)), ("widths", (3, k)), ("weights", (k, k, k))):
        blob, shape_json = _blob(_field(f, name, where), f"{where}.{name}", shape)
        row[name], row[f"{name}_shape"] = blob, shape_json
    row["updated"] = _text(_field(f, "updated", where), f"{where}.updated")
    return row


def _best_row(b: Mapping[str, Any], where: str) -> dict[str, Any]:
    blob, shape_json = _blob(_field(b, "trajectory", where), f"{where}.trajectory", (None,) * 2)
    return {
        "unit": _check_index(_field(b, "unit", where), f"{where}.unit", 0),
        "trajectory": blob,
        "trajectory_shape": shape_json,
        "score": check_score(_field(b, "score", where), f"{where}.score"),
        "trial_id": _check_index(_field(b, "trial_id", where), f"{where}.trial_id", 1),
        "updated": _text(_field(b, "updated", where), f"{where}.updated"),
    }


def _opt_value(value: object, where: str) -> float | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float) or not 0 <= value <= 9:
        raise ValueError(f"{where}: {value!r} is not a number 0 … 9 or null")
    return float(value)


def _text(value: object, where: str) -> str:
    if not isinstance(value, str):
        raise ValueError(f"{where}: {value!r} is not a string")
    return value


def _list(data: Mapping[str, Any], key: str) -> list[Any]:
    value = data.get(key, [])
    if not isinstance(value, list):
        raise ValueError(f"{key}: expected a list, got {type(value).__name__}")
    return value


def _blob(value: object, where: str, shape: Sequence[int | None]) -> tuple[bytes, str]:
    return _encode(_float_array(value, where, shape))


def _import_rows(data: Mapping[str, Any], version: int) -> dict[str, Any]:
    """The export's content as table rows, every field checked (the schema checks it again).

    A version 2 export has no raters: each of its scores becomes a rating by "unknown"."""
    rows: dict[str, Any] = {t: [] for t in _DATA_TABLES}
    meta = data.get("meta", {})
    if not isinstance(meta, Mapping):
        raise ValueError("meta: expected an object")
    rows["meta"] = [{"key": str(k), "value": json.dumps(v)} for k, v in meta.items()]

    counters = data.get("counters", {})
    if not isinstance(counters, Mapping) or not set(counters) <= set(_COUNTERS):
        raise ValueError(
            f"counters: expected an object with {'/'.join(_COUNTERS)}, got {counters!r}"
        )
    rows["counters"] = [
        (name, _check_index(seq, f"counters.{name}", 0)) for name, seq in counters.items()
    ]

    som = data.get("som")
    if som is not None:
        grid = _field(som, "grid_shape", "som")
        if not isinstance(grid, list) or len(grid) != 3:
            raise ValueError(f"som.grid_shape: {grid!r}, expected [nx, ny, nz]")
        nx, ny, nz = (_check_index(g, "som.grid_shape", 1) for g in grid)
        rows["som"] = [
            {
                "id": 1,
                "grid_x": nx,
                "grid_y": ny,
                "grid_z": nz,
                "updates": _check_index(_field(som, "updates", "som"), "som.updates", 0),
                "updated": _text(_field(som, "updated", "som"), "som.updated"),
            }
        ]
        units = _field(som, "units", "som")
        if not isinstance(units, list) or len(units) != nx * ny * nz:
            raise ValueError(f"som.units: expected {nx * ny * nz} units for grid {grid}")
        for i, u in enumerate(units):
            where = f"som.units[{i}]"
            g = _field(u, "grid", where)
            if not isinstance(g, list) or len(g) != 3:
                raise ValueError(f"{where}.grid: {g!r}, expected [gx, gy, gz]")
            ref = _float_array(_field(u, "reference", where), f"{where}.reference", (3,))
            rows["som_units"].append(
                {
                    "unit": _check_index(_field(u, "unit", where), f"{where}.unit", 0),
                    "gx": _check_index(g[0], f"{where}.grid", 0),
                    "gy": _check_index(g[1], f"{where}.grid", 0),
                    "gz": _check_index(g[2], f"{where}.grid", 0),
                    "reference": _encode(ref)[0],
                }
            )

    for key, table, per_rater in (("fsvfs", "fsvf", False), ("rater_fsvfs", "rater_fsvf", True)):
        for i, f in enumerate(_list(data, key)):
            where = f"{key}[{i}]"
            rows[table].append({**_rater_key(f, where, per_rater), **_fsvf_row(f, where)})
    for key, table, per_rater in (
        ("best_trajectories", "best_trajectories", False),
        ("rater_best_trajectories", "rater_best_trajectories", True),
    ):
        for i, b in enumerate(_list(data, key)):
            where = f"{key}[{i}]"
            rows[table].append({**_rater_key(b, where, per_rater), **_best_row(b, where)})
    for i, m in enumerate(_list(data, "rater_soms")):
        where = f"rater_soms[{i}]"
        grid = _field(m, "grid_shape", where)
        if not isinstance(grid, list) or len(grid) != 3:
            raise ValueError(f"{where}.grid_shape: {grid!r}, expected [nx, ny, nz]")
        n = math.prod(_check_index(g, f"{where}.grid_shape", 1) for g in grid)
        reference = _float_array(_field(m, "reference", where), f"{where}.reference", (n, 3))
        rows["rater_som"].append(
            {
                **_rater_key(m, where, True),
                "grid": json.dumps(grid),
                "updates": _check_index(_field(m, "updates", where), f"{where}.updates", 0),
                "reference": _encode(reference)[0],
                "updated": _text(_field(m, "updated", where), f"{where}.updated"),
            }
        )

    for i, t in enumerate(_list(data, "trials")):
        where = f"trials[{i}]"
        target = _float_array(_field(t, "target", where), f"{where}.target", (3,))
        status = _field(t, "status", where)
        if status not in TRIAL_STATUSES:
            raise ValueError(f"{where}.status: {status!r}, expected one of {TRIAL_STATUSES}")
        best = _field(t, "best_score", where)
        rater = t.get("rater")
        if rater is not None:
            try:
                rater = check_rater(rater)
            except ValueError as exc:
                raise ValueError(f"{where}.rater: {exc}") from None
        rows["trials"].append(
            {
                "id": _check_index(_field(t, "id", where), f"{where}.id", 1),
                "started": _text(_field(t, "started", where), f"{where}.started"),
                "finished": _opt_text(_field(t, "finished", where), f"{where}.finished"),
                "target": _encode(target)[0],
                "unit": _check_index(_field(t, "unit", where), f"{where}.unit", 0),
                "label": _opt_text(_field(t, "label", where), f"{where}.label"),
                "rater": rater,
                "status": status,
                "best_score": None if best is None else check_score(best, f"{where}.best_score"),
                "evaluations": _check_index(
                    _field(t, "evaluations", where), f"{where}.evaluations", 0
                ),
            }
        )

    for i, e in enumerate(_list(data, "evaluations")):
        where = f"evaluations[{i}]"
        traj = _blob(_field(e, "trajectory", where), f"{where}.trajectory", (None, None))
        hand = _field(e, "hand_path", where)
        hand_blob = None if hand is None else _blob(hand, f"{where}.hand_path", (None, 3))
        unit = _field(e, "fsvf_unit", where)
        rows["evaluations"].append(
            {
                "id": _check_index(_field(e, "id", where), f"{where}.id", 1),
                "trial_id": _check_index(_field(e, "trial_id", where), f"{where}.trial_id", 1),
                "h": _check_index(_field(e, "h", where), f"{where}.h", 1),
                "time": _text(_field(e, "time", where), f"{where}.time"),
                "score": check_score(_field(e, "score", where), f"{where}.score"),
                "trajectory": traj[0],
                "trajectory_shape": traj[1],
                "hand_path": None if hand_blob is None else hand_blob[0],
                "hand_path_shape": None if hand_blob is None else hand_blob[1],
                "fsvf_unit": None if unit is None else _check_index(unit, f"{where}.fsvf_unit", 0),
                "value": _opt_value(e.get("value"), f"{where}.value"),
            }
        )

    if version < 3:
        if "ratings" in data:
            raise ValueError("ratings: a schema version 2 export has none")
        for key in ("rater_soms", "rater_fsvfs", "rater_best_trajectories"):
            if _list(data, key):
                raise ValueError(f"{key}: a schema version 2 export has no rater's sets")
        rows["ratings"] = [
            {"trial_id": e["trial_id"], "h": e["h"], "rater": UNKNOWN, "time": e["time"],
             "score": e["score"]}
            for e in rows["evaluations"]
        ]  # fmt: skip
    for i, r in enumerate(_list(data, "ratings")):
        where = f"ratings[{i}]"
        score = _field(r, "score", where)
        choice = _field(r, "choice", where)
        versus = _field(r, "versus", where)
        seconds = _field(r, "seconds", where)
        try:
            rating = Rating(
                rater=_text(_field(r, "rater", where), f"{where}.rater"),
                score=None if score is None else check_score(score, f"{where}.score"),
                choice=choice,
                versus=None if versus is None else _check_index(versus, f"{where}.versus", 1),
                seconds=None if seconds is None else _check_error(seconds, f"{where}.seconds"),
            )
            check_rater(rating.rater)
        except ValueError as exc:
            raise ValueError(f"{where}: {exc}") from None
        rows["ratings"].append(
            {
                "id": _check_index(_field(r, "id", where), f"{where}.id", 1),
                "trial_id": _check_index(_field(r, "trial_id", where), f"{where}.trial_id", 1),
                "h": _check_index(_field(r, "h", where), f"{where}.h", 1),
                "rater": rating.rater,
                "time": _text(_field(r, "time", where), f"{where}.time"),
                "score": rating.score,
                "choice": rating.choice,
                "versus": rating.versus,
                "seconds": rating.seconds,
            }
        )

    _import_gesture_rows(data, rows)
    return rows


def _import_gesture_rows(data: Mapping[str, Any], rows: dict[str, Any]) -> None:
    """The export's ``gesture_memory`` and ``gestures`` as rows of the gesture tables."""
    memory = data.get("gesture_memory")
    gestures = _list(data, "gestures")
    if memory is None:
        if gestures:
            raise ValueError(
                f"gestures: {len(gestures)} gestures but no gesture_memory (every learned "
                "gesture stores the SNN and the gesture SOM)"
            )
    else:
        where = "gesture_memory"
        snn = _field(memory, "snn", where)
        weights = _square(_field(snn, "weights", f"{where}.snn"), f"{where}.snn.weights")
        blob, shape_json = _encode(weights)
        rows["gesture_snn"] = [
            {
                "id": 1,
                "weights": blob,
                "weights_shape": shape_json,
                "updated": _text(_field(snn, "updated", f"{where}.snn"), f"{where}.snn.updated"),
            }
        ]
        som = _field(memory, "som", where)
        ref_where = f"{where}.som.reference"
        reference = _float_array(_field(som, "reference", f"{where}.som"), ref_where, (None, None))
        grid = _check_grid(
            _field(som, "grid_shape", f"{where}.som"),
            f"{where}.som.grid_shape",
            reference.shape[0],
            ref_where,
        )
        blob, shape_json = _encode(reference)
        rows["gesture_som"] = [
            {
                "id": 1,
                "grid_shape": json.dumps(list(grid)),
                "updates": _check_index(
                    _field(som, "updates", f"{where}.som"), f"{where}.som.updates", 0
                ),
                "reference": blob,
                "reference_shape": shape_json,
                "updated": _text(_field(som, "updated", f"{where}.som"), f"{where}.som.updated"),
            }
        ]
        trajectories = _field(memory, "trajectories", where)
        if not isinstance(trajectories, list):
            raise ValueError(f"{where}.trajectories: expected a list")
        for i, t in enumerate(trajectories):
            at = f"{where}.trajectories[{i}]"
            blob, shape_json = _blob(_field(t, "trajectory", at), f"{at}.trajectory", (None, None))
            rows["gesture_trajectories"].append(
                {
                    "unit": _check_index(_field(t, "unit", at), f"{at}.unit", 0),
                    "trajectory": blob,
                    "trajectory_shape": shape_json,
                    "error": _check_error(_field(t, "error", at), f"{at}.error"),
                    "gesture_id": _check_index(_field(t, "gesture_id", at), f"{at}.gesture_id", 1),
                    "updated": _text(_field(t, "updated", at), f"{at}.updated"),
                }
            )

    for i, g in enumerate(gestures):
        where = f"gestures[{i}]"
        path = _blob(_field(g, "path", where), f"{where}.path", (None, 2))
        traj = _float_array(_field(g, "trajectory", where), f"{where}.trajectory", (None, None))
        hand = _blob(_field(g, "hand_path", where), f"{where}.hand_path", (traj.shape[0], 3))
        traj_blob = _encode(traj)
        rows["gestures"].append(
            {
                "id": _check_index(_field(g, "id", where), f"{where}.id", 1),
                "time": _text(_field(g, "time", where), f"{where}.time"),
                "label": _opt_text(_field(g, "label", where), f"{where}.label"),
                "unit": _check_index(_field(g, "unit", where), f"{where}.unit", 0),
                "path": path[0],
                "path_shape": path[1],
                "trajectory": traj_blob[0],
                "trajectory_shape": traj_blob[1],
                "hand_path": hand[0],
                "hand_path_shape": hand[1],
                "error": _check_error(_field(g, "error", where), f"{where}.error"),
            }
        )
