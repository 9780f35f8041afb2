"""The imitation learning's gesture memory.

A learned gesture is stored in one transaction with the spiking network's weights and the
gesture SOM it trained, and, if it did better, as its unit's trajectory;
:meth:`Gestures.load_gesture_memory` gives back what the learning needs to continue,
:meth:`Gestures.gestures` every gesture.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from typing import Any

from hubotd.knowledge.store.base import StoreBase
from hubotd.knowledge.store.errors import KnowledgeStoreError
from hubotd.knowledge.store.records import GestureMemory, GestureRecord, StoredGestureTrajectory
from hubotd.knowledge.store.values import (
    _check_error,
    _check_grid,
    _check_index,
    _decode,
    _encode,
    _float_array,
    _square,
    _utc_now,
)


class Gestures(StoreBase):
    """Writing and reading the gesture memory."""

    def record_gesture(
        self,
        *,
        label: str | None,
        unit: int,
        path_px: object,
        trajectory: object,
        hand_path: object,
        error: float,
        snn_weights: object,
        som_reference: object,
        som_grid: Sequence[int],
        som_updates: int,
        replace_trajectory: bool | None = None,
    ) -> int:
        """Store one learned gesture and the memory it trained, atomically; returns its id.

        ``path_px`` is the hand path G(t) (T, 2) in image pixels, ``unit`` the gesture SOM unit
        chosen for it, ``trajectory`` (m, n) rad the trajectory displayed, ``hand_path`` (m, 3) m
        the robot's hand along it, ``error`` (finite, >= 0) the imitation error it achieved,
        ``label`` optional (e.g. the true kind in experiments). ``snn_weights`` (N, N) and the
        gesture SOM (``som_reference`` (units, D) over ``som_grid``, ``som_updates``) replace the
        stored ones. ``trajectory`` becomes the unit's stored trajectory when
        ``replace_trajectory`` is True, never when False, and when None if the unit has none yet
        or ``error`` is strictly lower than the stored one's. Bad input is a ValueError naming
        the argument and writes nothing.
        """
        if label is not None and not isinstance(label, str):
            raise ValueError(f"label {label!r}: expected a string or None")
        path = _float_array(path_px, "path_px", (None, 2))
        traj = _float_array(trajectory, "trajectory", (None, None))
        hand = _float_array(hand_path, "hand_path", (None, 3))
        if hand.shape[0] != traj.shape[0]:
            raise ValueError(
                f"hand_path: shape {hand.shape}, expected ({traj.shape[0]}, 3): one position "
                "per configuration of trajectory"
            )
        err = _check_error(error, "error")
        snn = _square(snn_weights, "snn_weights")
        reference = _float_array(som_reference, "som_reference", (None, None))
        units = reference.shape[0]
        grid = _check_grid(som_grid, "som_grid", units, "som_reference")
        updates = _check_index(som_updates, "som_updates", 0)
        k = _check_index(unit, "unit", 0)
        if k >= units:
            raise ValueError(
                f"unit {k}: expected an integer 0 … {units - 1} (the gesture SOM has {units} units)"
            )
        if replace_trajectory is not None and not isinstance(replace_trajectory, bool):
            raise ValueError(f"replace_trajectory {replace_trajectory!r}: expected True/False/None")
        path_blob, traj_blob, hand_blob = _encode(path), _encode(traj), _encode(hand)
        snn_blob, ref_blob = _encode(snn), _encode(reference)
        with self._locked():
            self._check_writable()
            with self._write() as db:
                now = _utc_now()
                table = db["gestures"].insert(
                    {
                        "time": now,
                        "label": label,
                        "unit": k,
                        "path": path_blob[0],
                        "path_shape": path_blob[1],
                        "trajectory": traj_blob[0],
                        "trajectory_shape": traj_blob[1],
                        "hand_path": hand_blob[0],
                        "hand_path_shape": hand_blob[1],
                        "error": err,
                    }
                )
                gesture_id = int(table.last_pk)
                db["gesture_snn"].upsert(
                    {"id": 1, "weights": snn_blob[0], "weights_shape": snn_blob[1], "updated": now},
                    pk="id",
                )
                db["gesture_som"].upsert(
                    {
                        "id": 1,
                        "grid_shape": json.dumps(list(grid)),
                        "updates": updates,
                        "reference": ref_blob[0],
                        "reference_shape": ref_blob[1],
                        "updated": now,
                    },
                    pk="id",
                )
                replace = replace_trajectory
                if replace is None:
                    stored = db.execute(
                        "SELECT error FROM gesture_trajectories WHERE unit = ?", [k]
                    ).fetchone()
                    replace = stored is None or err < float(stored[0])
                if replace:
                    db["gesture_trajectories"].upsert(
                        {
                            "unit": k,
                            "trajectory": traj_blob[0],
                            "trajectory_shape": traj_blob[1],
                            "error": err,
                            "gesture_id": gesture_id,
                            "updated": now,
                        },
                        pk="unit",
                    )
                return gesture_id

    def load_gesture_memory(self) -> GestureMemory | None:
        """The SNN, the gesture SOM and the stored trajectories (None before the first gesture)."""
        with self._locked(), self._read() as db:
            snn = list(db.query("SELECT * FROM gesture_snn WHERE id = 1"))
            som = list(db.query("SELECT * FROM gesture_som WHERE id = 1"))
            rows = list(db.query("SELECT * FROM gesture_trajectories ORDER BY unit"))
        if not snn and not som and not rows:
            return None
        if not snn or not som:
            missing = "SNN weights" if not snn else "gesture SOM"
            raise KnowledgeStoreError(
                f"{self.path}: the gesture memory has no {missing}; the file is damaged"
            )
        s, m = snn[0], som[0]
        reference = _decode(m["reference"], m["reference_shape"], "gesture SOM reference vectors")
        grid = tuple(int(g) for g in json.loads(m["grid_shape"]))
        if reference.ndim != 2 or math.prod(grid) != reference.shape[0]:
            raise KnowledgeStoreError(
                f"{self.path}: the gesture SOM has grid {grid} and reference vectors of shape "
                f"{reference.shape}; the row is damaged"
            )
        return GestureMemory(
            snn_weights=_decode(s["weights"], s["weights_shape"], "gesture SNN weights"),
            som_reference=reference,
            som_grid=grid,
            som_updates=int(m["updates"]),
            trajectories={
                int(r["unit"]): StoredGestureTrajectory(
                    trajectory=_decode(
                        r["trajectory"], r["trajectory_shape"], f"gesture unit {r['unit']}"
                    ),
                    error=float(r["error"]),
                    gesture_id=int(r["gesture_id"]),
                )
                for r in rows
            },
        )

    def gestures(self) -> list[GestureRecord]:
        """Every learned gesture, in the order they were recorded."""
        with self._locked(), self._read() as db:
            rows = list(db.query("SELECT * FROM gestures ORDER BY id"))
        return [_gesture_record(r) for r in rows]

    def gesture_count(self) -> int:
        with self._locked(), self._read() as db:
            return int(db.execute("SELECT count(*) FROM gestures").fetchone()[0])


def _gesture_record(r: Mapping[str, Any]) -> GestureRecord:
    what = f"gesture {r['id']}"
    return GestureRecord(
        id=int(r["id"]),
        time=r["time"],
        label=r["label"],
        unit=int(r["unit"]),
        path=_decode(r["path"], r["path_shape"], f"{what} path"),
        trajectory=_decode(r["trajectory"], r["trajectory_shape"], f"{what} trajectory"),
        hand_path=_decode(r["hand_path"], r["hand_path_shape"], f"{what} hand path"),
        error=float(r["error"]),
    )
