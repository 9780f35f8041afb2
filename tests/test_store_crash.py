"""A real ``kill -9`` of a process writing the knowledge database, at random moments, repeated.

The child runs the trial loop's storage steps as fast as it can (start a trial, five scored
evaluations each with its FSVF, finish the trial with its best trajectory and the trained SOM)
and prints ``ack …`` only after a step's method has returned, as the daemon acknowledges a score
to the evaluator only then. After every kill the file must pass ``PRAGMA integrity_check``, hold
every acknowledged evaluation, be consistent step by step (no half-written step), and a reopened
store must continue the trial counter, the SOM and the FSVFs where the killed one stopped.
"""

from __future__ import annotations

import os
import queue
import random
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import IO

import numpy as np

from hubotd.knowledge.params import FSVFParams, SOMParams
from hubotd.knowledge.store import KnowledgeStore

REPO = Path(__file__).resolve().parent.parent
ROUNDS = 5

CHILD = r"""
import sys
import numpy as np
from hubotd.knowledge.fsvf import StateValueFunction
from hubotd.knowledge.params import FSVFParams, SOMParams
from hubotd.knowledge.som import SelfOrganizingMap
from hubotd.knowledge.store import KnowledgeStore

path, seed = sys.argv[1], int(sys.argv[2])
rng = np.random.default_rng(seed)
som_params, fsvf_params = SOMParams(), FSVFParams()
store = KnowledgeStore(path, robot_id="crash-test")
som = store.load_som(som_params) or SelfOrganizingMap.random(som_params, rng)
lo, hi = som_params.init_box.lower_array, som_params.init_box.upper_array
while True:
    target = rng.uniform(lo, hi)
    unit = som.winner(target)
    fsvf = store.load_fsvf(unit, fsvf_params) or StateValueFunction(fsvf_params)
    trial = store.start_trial(target, unit)
    print(f"trial {trial}", flush=True)
    best = (10, None)
    for h in range(1, 6):
        trajectory = rng.normal(size=(6, 4))
        score = int(rng.integers(0, 10))
        hand = rng.uniform(lo, hi, size=(6, 3))
        fsvf.update(hand, score)
        store.record_evaluation(trial, h, score, trajectory, fsvf=fsvf, hand_path=hand)
        print(f"ack {trial} {h} {score}", flush=True)
        best = min(best, (score, trajectory), key=lambda b: b[0])
    som.update(target)
    store.finish_trial(trial, best[0], best[1], som)
    print(f"finished {trial}", flush=True)
"""


def _reader(stream: IO[str], lines: queue.Queue[str]) -> None:
    # Drain the pipe on a thread: a full pipe would block the child's print, not its writes.
    for line in stream:
        lines.put(line.strip())


def run_and_kill(path: Path, seed: int, rng: random.Random) -> list[str]:
    """Start the writer, let it work for a random few hundred ms, SIGKILL it; its output."""
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]),
    }
    log = path.with_name(f"child-{seed}.log")
    with log.open("w") as stderr:
        child = subprocess.Popen(
            [sys.executable, "-c", CHILD, str(path), str(seed)],
            cwd=REPO,
            env=env,
            stdout=subprocess.PIPE,
            stderr=stderr,
            text=True,
        )
    assert child.stdout is not None
    lines: queue.Queue[str] = queue.Queue()
    reader = threading.Thread(target=_reader, args=(child.stdout, lines), daemon=True)
    reader.start()
    try:
        # Wait for the first trial, so that the kill falls inside the loop, not in the imports.
        try:
            first = lines.get(timeout=20)
        except queue.Empty:
            raise AssertionError(f"the writer never started a trial: {log.read_text()}") from None
        time.sleep(rng.uniform(0.05, 0.4))
        os.kill(child.pid, signal.SIGKILL)
        assert child.wait(timeout=10) == -signal.SIGKILL, log.read_text()
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    reader.join(timeout=5)
    child.stdout.close()
    out = [first]
    while not lines.empty():
        out.append(lines.get())
    return out


def test_kill_9_at_random_moments_loses_no_acknowledged_step(tmp_path: Path) -> None:
    path = tmp_path / "knowledge.db"
    rng = random.Random(20050101)
    acked: set[tuple[int, int, int]] = set()
    finished: set[int] = set()
    last_committed = 0
    for round_ in range(ROUNDS):
        out = run_and_kill(path, seed=round_, rng=rng)
        assert out[0].startswith("trial "), out[0]
        # The restarted writer continues the trial counter: a step in flight at the kill was
        # rolled back whole (its id with it), so the next id follows the last committed one.
        assert int(out[0].split()[1]) == last_committed + 1
        for line in out:
            word, *rest = line.split()
            if word == "ack":
                trial, h, score = map(int, rest)
                acked.add((trial, h, score))
            elif word == "finished":
                finished.add(int(rest[0]))

        with KnowledgeStore(path, readonly=True) as viewer:
            assert viewer.integrity_check() == "ok"
            stored = {(e.trial_id, e.h, e.score) for e in viewer.evaluations()}
            assert acked <= stored, f"round {round_}: acknowledged scores lost"
            assert viewer.evaluation_count() >= len(acked)
            stats = viewer.stats()
            last_committed = stats["last_trial"]
            # Each step is whole: every trial's evaluation counter matches its rows, and the
            # SOM was trained exactly once per finished trial (finish + SOM in one transaction).
            for t in range(1, last_committed + 1):
                trial = viewer.trial(t)
                assert trial is not None, f"trial {t} missing"
                assert trial.evaluations == len(viewer.evaluations(t))
                if t in finished:
                    assert trial.status == "finished"
            n_finished = stats["trials_by_status"]["finished"]
            assert n_finished >= len(finished)
            som = viewer.load_som(SOMParams())
            assert (som.updates if som else 0) == n_finished

    with KnowledgeStore(path) as reopened:
        assert reopened.integrity_check() == "ok"
        assert reopened.stats()["trials_by_status"]["running"] == 0  # the killed ones: aborted
        assert reopened.start_trial(np.array([0.3, -0.2, 0.9]), 0) == last_committed + 1
        for unit in {e.fsvf_unit for e in reopened.evaluations()}:
            assert unit is not None and reopened.load_fsvf(unit, FSVFParams()) is not None
    assert len(acked) >= ROUNDS, "the kills should land after real work"
