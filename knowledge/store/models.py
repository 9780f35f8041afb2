"""The learned hand-to-hand models: the SOM, and per SOM unit its FSVF and its best trajectory.

:func:`_fsvf_columns` and :func:`_som_rows` turn an FSVF and a SOM into the rows the trial steps
write (``trials``: a scored evaluation stores the FSVF it updated, a finished trial its unit's
best trajectory and the trained SOM); :class:`Models` loads them back and describes each unit.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from hubotd.knowledge.fsvf import StateValueFunction
from hubotd.knowledge.params import FSVFParams, SOMParams
from hubotd.knowledge.som import SelfOrganizingMap
from hubotd.knowledge.store.base import StoreBase
from hubotd.knowledge.store.errors import KnowledgeStoreError
from hubotd.knowledge.store.records import StoredTrajectory
from hubotd.knowledge.store.values import _check_index, _decode, _encode, _float_array, _vector


def _fsvf_columns(fsvf: StateValueFunction) -> dict[str, Any]:
    arrays = fsvf.to_arrays()
    k = fsvf.params.sets_per_axis
    shapes = {"centres": (3, k), "widths": (3, k), "weights": (k, k, k)}
    columns: dict[str, Any] = {}
    for name, shape in shapes.items():
        blob, shape_json = _encode(_float_array(arrays[name], f"FSVF {name}", shape))
        columns[name] = blob
        columns[f"{name}_shape"] = shape_json
    return columns


def _som_rows(som: SelfOrganizingMap) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    arrays = som.to_arrays()
    n = som.params.units
    reference = _float_array(arrays["reference"], "SOM reference vectors", (n, 3))
    updates = _check_index(int(np.asarray(arrays["updates"]).item()), "SOM updates", 0)
    nx, ny, nz = som.params.grid_shape
    header = {"id": 1, "grid_x": nx, "grid_y": ny, "grid_z": nz, "updates": updates}
    grid = np.stack(np.unravel_index(np.arange(n), som.params.grid_shape), axis=1)
    units = [
        {
            "unit": i,
            "gx": int(grid[i, 0]),
            "gy": int(grid[i, 1]),
            "gz": int(grid[i, 2]),
            "reference": _encode(reference[i])[0],
        }
        for i in range(n)
    ]
    return header, units


class Models(StoreBase):
    """Loading the SOM, the FSVFs and the best trajectories; the per-unit view."""

    def load_som(self, params: SOMParams, rater: str | None = None) -> SelfOrganizingMap | None:
        """The stored map (None before the first finished trial), the shared one or ``rater``'s
        (``[evaluation] per_rater``). A map stored on another grid than ``params.grid_shape``
        is a ValueError naming both."""
        if rater is not None:
            return self._load_rater_som(params, rater)
        with self._locked(), self._read() as db:
            header = list(db.query("SELECT * FROM som WHERE id = 1"))
            if not header:
                return None
            units = list(db.query("SELECT * FROM som_units ORDER BY unit"))
        h = header[0]
        stored = (int(h["grid_x"]), int(h["grid_y"]), int(h["grid_z"]))
        if stored != tuple(params.grid_shape):
            raise ValueError(
                f"{self.path}: the stored SOM has grid {stored}, the parameters ask for "
                f"{tuple(params.grid_shape)}"
            )
        if [u["unit"] for u in units] != list(range(params.units)):
            raise KnowledgeStoreError(
                f"{self.path}: the stored SOM has {len(units)} unit rows for grid {stored}"
            )
        reference = np.array(
            [_vector(u["reference"], f"SOM unit {u['unit']}") for u in units], dtype=np.float64
        )
        return SelfOrganizingMap.from_arrays(
            params, {"reference": reference, "updates": np.array(int(h["updates"]))}
        )

    def _load_rater_som(self, params: SOMParams, rater: str) -> SelfOrganizingMap | None:
        with self._locked(), self._read() as db:
            rows = list(db.query("SELECT * FROM rater_som WHERE rater = ?", [rater]))
        if not rows:
            return None
        r = rows[0]
        stored = tuple(json.loads(r["grid"]))
        if stored != tuple(params.grid_shape):
            raise ValueError(
                f"{self.path}: rater {rater!r}'s SOM has grid {stored}, the parameters ask for "
                f"{tuple(params.grid_shape)}"
            )
        reference = _decode(r["reference"], json.dumps([params.units, 3]), f"{rater}'s SOM")
        return SelfOrganizingMap.from_arrays(
            params, {"reference": reference, "updates": np.array(int(r["updates"]))}
        )

    def load_fsvf(
        self, unit: int, params: FSVFParams, rater: str | None = None
    ) -> StateValueFunction | None:
        """The stored FSVF of ``unit`` (None if no score was recorded for it yet), in the
        shared set or ``rater``'s."""
        k = _check_index(unit, "unit", 0)
        with self._locked(), self._read() as db:
            if rater is None:
                rows = list(db.query("SELECT * FROM fsvf WHERE unit = ?", [k]))
            else:
                rows = list(
                    db.query("SELECT * FROM rater_fsvf WHERE rater = ? AND unit = ?", [rater, k])
                )
        if not rows:
            return None
        row = rows[0]
        arrays = {
            name: _decode(row[name], row[f"{name}_shape"], f"FSVF of unit {k}: {name}")
            for name in ("centres", "widths", "weights")
        }
        try:
            return StateValueFunction.from_arrays(params, dict(arrays))
        except ValueError as exc:
            raise ValueError(
                f"{self.path}: FSVF of unit {k} does not fit the parameters: {exc}"
            ) from exc

    def best_trajectory(self, unit: int, rater: str | None = None) -> StoredTrajectory | None:
        """The best trajectory stored for ``unit``, with its score and trial (None if none), in
        the shared set or ``rater``'s."""
        k = _check_index(unit, "unit", 0)
        with self._locked(), self._read() as db:
            if rater is None:
                rows = list(db.query("SELECT * FROM best_trajectories WHERE unit = ?", [k]))
            else:
                rows = list(
                    db.query(
                        "SELECT * FROM rater_best_trajectories WHERE rater = ? AND unit = ?",
                        [rater, k],
                    )
                )
        if not rows:
            return None
        r = rows[0]
        return StoredTrajectory(
            unit=k,
            trajectory=_decode(r["trajectory"], r["trajectory_shape"], f"best trajectory {k}"),
            score=int(r["score"]),
            trial_id=int(r["trial_id"]),
            updated=r["updated"],
        )

    def knowledge_raters(self) -> list[str]:
        """The raters who have a set of their own (``[evaluation] per_rater``), sorted."""
        with self._locked(), self._read() as db:
            rows = db.execute(
                "SELECT rater FROM rater_som UNION SELECT rater FROM rater_fsvf ORDER BY 1"
            ).fetchall()
        return [str(r[0]) for r in rows]

    def trajectory_units(self) -> list[int]:
        """The units that have a stored best trajectory, ascending."""
        with self._locked(), self._read() as db:
            rows = db.execute("SELECT unit FROM best_trajectories ORDER BY unit").fetchall()
        return [int(r[0]) for r in rows]

    def units(self) -> list[dict[str, Any]]:
        """Per SOM unit, JSON-ready: grid index, reference vector, whether an FSVF is stored,
        the best trajectory (lists) with its score and trial, and how many trials used it."""
        with self._locked(), self._read() as db:
            som = {r["unit"]: r for r in db.query("SELECT * FROM som_units")}
            fsvf = {r[0] for r in db.execute("SELECT unit FROM fsvf")}
            best = {r["unit"]: r for r in db.query("SELECT * FROM best_trajectories")}
            trials = dict(db.execute("SELECT unit, count(*) FROM trials GROUP BY unit").fetchall())
        out = []
        for k in sorted(set(som) | fsvf | set(best) | set(trials)):
            u, b = som.get(k), best.get(k)
            out.append(
                {
                    "unit": k,
                    "grid": None if u is None else [u["gx"], u["gy"], u["gz"]],
                    "reference": None
                    if u is None
                    else _vector(u["reference"], f"SOM unit {u['unit']}").tolist(),
                    "fsvf": k in fsvf,
                    "trials": int(trials.get(k, 0)),
                    "best_score": None if b is None else b["score"],
                    "best_trial": None if b is None else b["trial_id"],
                    "trajectory": None
                    if b is None
                    else _decode(b["trajectory"], b["trajectory_shape"], f"unit {k}").tolist(),
                }
            )
        return out
