"""Imitative learning's memory (seed 2004 Fig. 6): learn, recognise, survive a restart and a
``kill -9``; the imitation error's definition."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from hubotd.behaviours.imitation import GestureMemory, dtw_distance, imitation_error
from hubotd.knowledge.store import KnowledgeStore
from hubotd.sim_backend.people import GESTURES, gesture_offsets


def image_path(kind: str, rng: np.random.Generator, t: int = 30) -> np.ndarray:
    """A gesture as the robot's 160 × 120 camera would see it (the person faces the robot:
    their left is the image's left, up is up), with a little detection noise."""
    off = gesture_offsets(kind, np.linspace(0.0, 1.0, t), float(rng.uniform(0.2, 0.3)))
    u = 80.0 - 260.0 * off[:, 0] + rng.normal(0.0, 1.0, t)
    v = 60.0 - 260.0 * off[:, 1] + rng.normal(0.0, 1.0, t)
    return np.column_stack([u, v])


def test_learned_gestures_are_recognised_and_survive_a_restart(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    db = tmp_path / "k.db"
    with KnowledgeStore(db) as store:
        memory = GestureMemory(store, seed=1)
        assert not memory.knows_gestures
        for i in range(24):
            kind = GESTURES[i % 4]
            learned = memory.learn(image_path(kind, rng), np.zeros(4), label=kind)
            assert learned.gesture_id == i + 1
            # The imitation reaches the mapped hand path (SSGA-2, 4 configurations).
            assert np.mean(np.linalg.norm(learned.hand_path - learned.targets, axis=1)) < 0.03
        showings = {k: [image_path(k, rng) for _ in range(3)] for k in GESTURES}
        before = {k: [memory.recognise(p) for p in ps] for k, ps in showings.items()}
        weights = memory.snn.weights.copy()
        reference = memory.map.reference.copy()
    assert all(r.known and r.trajectory is not None for rs in before.values() for r in rs)
    # The strokes are told apart from each other and from the circle.
    units = {k: {r.unit for r in rs} for k, rs in before.items()}
    assert units["right-to-left"].isdisjoint(units["top-to-bottom"])
    assert units["circle"].isdisjoint(units["right-to-left"] | units["top-to-bottom"])

    with KnowledgeStore(db) as store:  # a restart: everything comes back from the file
        again = GestureMemory(store, seed=99)
        np.testing.assert_array_equal(again.snn.weights, weights)
        np.testing.assert_array_equal(again.map.reference, reference)
        assert again.knows_gestures and store.gesture_count() == 24
        after = {k: [again.recognise(p) for p in ps] for k, ps in showings.items()}
    assert {k: [r.unit for r in rs] for k, rs in after.items()} == {
        k: [r.unit for r in rs] for k, rs in before.items()
    }


def test_recognising_changes_nothing(tmp_path: Path) -> None:
    rng = np.random.default_rng(5)
    with KnowledgeStore(tmp_path / "k.db") as store:
        memory = GestureMemory(store, seed=2)
        memory.learn(image_path("circle", rng), np.zeros(4), label="circle")
        weights, reference = memory.snn.weights.copy(), memory.map.reference.copy()
        for kind in GESTURES:
            memory.recognise(image_path(kind, rng))
        np.testing.assert_array_equal(memory.snn.weights, weights)
        np.testing.assert_array_equal(memory.map.reference, reference)
        assert store.gesture_count() == 1


def test_a_path_without_enough_detections_is_refused_and_nothing_is_stored(
    tmp_path: Path,
) -> None:
    with KnowledgeStore(tmp_path / "k.db") as store:
        memory = GestureMemory(store)
        path = np.full((30, 2), np.nan)
        path[4] = (80.0, 60.0)
        with pytest.raises(ValueError, match=">= 2 detections"):
            memory.learn(path, np.zeros(4))
        with pytest.raises(ValueError, match=r"shape \(30,\)"):
            memory.learn(np.zeros(30), np.zeros(4))
        assert store.gesture_count() == 0 and store.load_gesture_memory() is None


def test_imitation_error_ignores_place_size_and_pace_but_not_shape() -> None:
    s = np.linspace(0.0, 1.0, 50)
    stroke = np.column_stack([np.zeros(50), s, np.zeros(50)])
    # The same stroke elsewhere, 3 times larger, at another pace and with fewer samples.
    copy = np.column_stack([np.full(9, 0.3), 2.0 + 3.0 * np.linspace(0, 1, 9) ** 2, np.ones(9)])
    assert imitation_error(stroke, copy) < 0.05
    across = np.column_stack([np.zeros(50), np.zeros(50), s])
    assert imitation_error(stroke, across) > 1.0
    reverse = stroke[::-1]
    assert imitation_error(stroke, reverse) > 1.0  # the direction counts
    with pytest.raises(ValueError, match="need >= 2"):
        imitation_error(stroke[:1], copy)


def test_dtw_is_zero_on_itself_and_symmetric() -> None:
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(12, 3)), rng.normal(size=(7, 3))
    assert dtw_distance(a, a) == 0.0
    assert dtw_distance(a, b) == pytest.approx(dtw_distance(b, a))


WRITER = textwrap.dedent(
    """
    import sys
    import numpy as np
    from hubotd.behaviours.imitation import GestureMemory
    from hubotd.knowledge.store import KnowledgeStore
    from hubotd.sim_backend.people import GESTURES, gesture_offsets

    rng = np.random.default_rng(int(sys.argv[2]))
    store = KnowledgeStore(sys.argv[1])
    memory = GestureMemory(store, seed=int(sys.argv[2]))
    print("ready", flush=True)
    i = 0
    while True:
        kind = GESTURES[i % 4]
        off = gesture_offsets(kind, np.linspace(0, 1, 30), 0.25)
        path = np.column_stack([80 - 260 * off[:, 0], 60 - 260 * off[:, 1]])
        path += rng.normal(0, 1.0, path.shape)
        learned = memory.learn(path, np.zeros(4), label=kind)
        print(learned.gesture_id, flush=True)  # acknowledged: committed
        i += 1
    """
)


def test_gesture_memory_survives_kill_9_at_any_moment(tmp_path: Path) -> None:
    db = tmp_path / "k.db"
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    rng = np.random.default_rng(11)
    acknowledged: list[int] = []
    for round_ in range(3):
        proc = subprocess.Popen(
            [sys.executable, "-c", WRITER, str(db), str(round_)],
            stdout=subprocess.PIPE, text=True, env=env,
        )  # fmt: skip
        try:
            assert proc.stdout is not None
            assert proc.stdout.readline().strip() == "ready"
            deadline = time.monotonic() + float(rng.uniform(0.5, 1.5))
            while time.monotonic() < deadline:
                line = proc.stdout.readline()
                if line.strip().isdigit():
                    acknowledged.append(int(line))
            proc.send_signal(signal.SIGKILL)
            proc.wait(timeout=10)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        with KnowledgeStore(db, readonly=True) as store:
            assert store.integrity_check() == "ok"
            ids = {g.id for g in store.gestures()}
            assert set(acknowledged) <= ids  # every acknowledged gesture is there
            last = max(store.gestures(), key=lambda g: g.id)
            memory = store.load_gesture_memory()
            assert memory is not None
        # The restarted memory continues from the last committed gesture.
        with KnowledgeStore(db) as store:
            again = GestureMemory(store)
            np.testing.assert_array_equal(again.map.reference, memory.som_reference)
            np.testing.assert_array_equal(again.snn.weights, memory.snn_weights)
            assert last.unit in again.trajectories
    assert len(acknowledged) >= 3
