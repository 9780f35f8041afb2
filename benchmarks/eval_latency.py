"""What a score costs now that every score is stored with its rater: the commit, and the
``eval`` round trip a person waits for.

1. The store alone (a SQLite file in a temporary directory, ``synchronous=FULL`` as the daemon
   opens it): ``record_evaluation`` of a scored candidate with its FSVF, with the rater's rating
   in the same transaction (what the daemon does now) and without it (``ratings=()``: the
   transaction as it was before raters), alternating, ``--commits`` of each; and
   ``record_rating`` alone (a panel member's score before the last). Median µs each, and
   ``ratio_with_rating`` = with / without.
2. End to end: a ``hubotd run --sim`` daemon per panel size (1, then 2), one trial after another
   from a Zenoh client on loopback; per candidate the wall time from sending ``eval`` to its
   reply (the daemon answers after the commit): panel 1's one score, panel 2's first score
   (stored on its own) and last (the evaluation). ``--candidates`` of each; medians in ms.

Nothing passes or fails. The last line is a JSON object with those figures and the load average
at the start.
"""

# ruff: noqa: E402 - the sys.path fix below has to run before the project imports
from __future__ import annotations

import sys
from pathlib import Path

_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

import argparse
import json
import os
import queue
import signal
import socket
import statistics
import subprocess
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from typing import Any

import numpy as np
import zenoh

from hubotd.api.session import loopback_config
from hubotd.knowledge.fsvf import StateValueFunction
from hubotd.knowledge.params import FSVFParams
from hubotd.knowledge.raters import Rating
from hubotd.knowledge.store import KnowledgeStore


def _store_figures(commits: int) -> dict[str, float]:
    rng = np.random.default_rng(1)
    fsvf = StateValueFunction(FSVFParams())
    times: dict[str, list[float]] = {"with_rating": [], "without_rating": [], "rating_alone": []}
    with tempfile.TemporaryDirectory() as tmp, KnowledgeStore(Path(tmp) / "k.db") as store:
        for i in range(commits):
            trial = store.start_trial(np.array([0.3, -0.2, 0.9]), 4)
            trajectory, hand = rng.normal(size=(6, 4)), rng.uniform(0, 0.5, (6, 3))
            for name, ratings in (("with_rating", None), ("without_rating", ())):
                h = 1 if name == "with_rating" else 2
                start = time.perf_counter()
                store.record_evaluation(
                    trial, h, 3, trajectory, fsvf=fsvf, hand_path=hand, ratings=ratings
                )
                times[name].append(time.perf_counter() - start)
            start = time.perf_counter()
            store.record_rating(trial, 3, Rating(f"rater{i}", score=4))
            times["rating_alone"].append(time.perf_counter() - start)
    out = {f"{k}_us": round(1e6 * statistics.median(v), 1) for k, v in times.items()}
    out["ratio_with_rating"] = round(out["with_rating_us"] / out["without_rating_us"], 3)
    return out


REPO = _HERE.parent


@contextmanager
def _daemon(tmp: Path, robot_id: str, config: Path) -> Iterator[Any]:
    """A ``hubotd run --sim`` on a free loopback port, and a client session once its loop is
    up (``knowledge/stats`` answers); the daemon is stopped (SIGTERM) on leaving."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{probe.getsockname()[1]}"
    log = (tmp / f"{robot_id}.log").open("w")
    env = {**os.environ, "XDG_STATE_HOME": str(tmp / "state")}
    proc = subprocess.Popen(
        [sys.executable, "-m", "hubotd.cli.hubotd", "run", "--sim", "--robot-id", robot_id,
         "--db", str(tmp / f"{robot_id}.db"), "--config", str(config), "--zenoh-listen",
         endpoint], stdout=log, stderr=subprocess.STDOUT, env=env,
    )  # fmt: skip
    session: Any = None
    try:
        deadline = time.monotonic() + 90
        while True:
            if proc.poll() is not None or time.monotonic() > deadline:
                raise SystemExit((tmp / f"{robot_id}.log").read_text())
            # Not up yet (no listener, or no queryable, or the loop not started): try again.
            with suppress(zenoh.ZError, RuntimeError):
                # loopback_config: multicast and gossip scouting off, 127.0.0.1 only.
                session = session or zenoh.open(loopback_config("client", connect=[endpoint]))
                _elapsed, stats = _ask(session, f"hubot/{robot_id}/knowledge/stats", {})
                if stats.get("ok"):
                    break
            time.sleep(0.5)
        yield session
    finally:
        if session is not None:
            session.close()
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
        log.close()


def _ask(session: Any, key: str, payload: dict[str, Any]) -> tuple[float, dict[str, Any]]:
    start = time.perf_counter()
    for reply in session.get(key, payload=json.dumps({"schema": 1, **payload}).encode(),
                             timeout=15.0):  # fmt: skip
        elapsed = time.perf_counter() - start
        sample = reply.ok if reply.ok is not None else reply.err
        return elapsed, json.loads(sample.payload.to_bytes())
    raise RuntimeError(f"no reply on {key}")


def _round_trips(tmp: Path, panel: int, candidates: int) -> dict[str, list[float]]:
    config = tmp / f"panel{panel}.toml"
    config.write_text(
        (REPO / "config" / "sim.toml").read_text() + f"\n[evaluation]\npanel = {panel}\n"
    )
    prefix = f"hubot/lat{panel}"
    times: dict[str, list[float]] = {"first": [], "last": []}
    with _daemon(tmp, f"lat{panel}", config) as s:
        events: queue.Queue[dict[str, Any]] = queue.Queue()
        sub = s.declare_subscriber(
            f"{prefix}/trial/events", lambda x: events.put(json.loads(x.payload.to_bytes()))
        )
        time.sleep(0.5)
        done = 0
        while done < candidates:
            _ask(s, f"{prefix}/cmd/handover", {"target": [0.35, -0.25, 1.0]})
            while done < candidates:
                event = events.get(timeout=60)
                if event["event"] == "finished":
                    break
                if event["event"] != "candidate":
                    continue
                for i in range(panel):  # 5: never 0, so a trial shows all H candidates
                    payload = {"trial": event["trial"], "h": event["h"], "score": 5,
                               "rater": f"r{i}"}  # fmt: skip
                    elapsed, reply = _ask(s, f"{prefix}/eval", payload)
                    assert reply.get("ok"), reply
                    times["last" if i == panel - 1 else "first"].append(elapsed)
                done += 1
        sub.undeclare()
    return times


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--commits", type=int, default=300)
    p.add_argument("--candidates", type=int, default=15)
    args = p.parse_args()
    load = os.getloadavg()[0]
    store = _store_figures(args.commits)
    with tempfile.TemporaryDirectory() as tmp:
        one = _round_trips(Path(tmp), 1, args.candidates)
        two = _round_trips(Path(tmp), 2, args.candidates)

    def ms(values: list[float]) -> float:
        return round(1e3 * statistics.median(values), 2)

    print(json.dumps({
        "store": store,
        "eval_ms": {"panel1": ms(one["last"]), "panel2_first": ms(two["first"]),
                    "panel2_last": ms(two["last"])},
        "candidates": args.candidates,
        "loadavg_at_start": round(load, 2),
    }))  # fmt: skip


if __name__ == "__main__":
    main()
