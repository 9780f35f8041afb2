"""RSS growth, lost scores, unanswered queries and e-stops of a ``hubotd run --sim`` daemon soaked.

For ``--minutes``, hand-to-hand trials are scored over ``eval`` while another client floods the
API with queries that must change nothing.

A daemon that runs for months must not grow, lose an acknowledged score, leave a query
unanswered or stop itself. This script runs one for ``--minutes`` (60 by default; ``--quick`` is
2) and measures those four things.

How:

- a real daemon, ``python -m hubotd.cli run --sim`` as a subprocess, with its own database in a
  temporary directory, a copy of ``config/sim.toml``, a free 127.0.0.1 port and its stdout and
  stderr in ``daemon.log`` beside the database (the directory is kept, and its path printed,
  when something went wrong). The daemon is put in the ``handover`` mode: the robot's own mode
  for hand-to-hand trials, in which ``cmd/joints`` is refused (so no flood goal can pre-empt a
  trial's display) and the behaviour thread looks for a hand with the head camera (there is
  none: no simulated person);
- a scorer client (its own Zenoh session; every query numbered in its source info as ``hubot``
  does, through ``hubotd.client.connection.get_as_self``) keeps hand-to-hand trials going
  (``cmd/handover`` towards reachable targets, at most two waiting or running) and scores each
  candidate that ``trial/events`` shows (or, should an event be lost, that ``knowledge/stats``'
  ``awaiting`` names) with a seeded random score over ``eval``. Every score the daemon
  acknowledged (an ok reply: committed, docs/api.md) is kept with its (trial, h, score);
- a flooder client (another session, in a spawned process so that its GIL is not the scorer's)
  sends, on a fixed schedule at ``--flood-rate`` queries/s, bounded in count (``--flood-max``)
  and in queries in flight (``--flood-inflight``), a mix of queries that must change nothing:
  wildcard gets (``hubot/**`` with no payload and with ``{}``, ``**``, ``hubot/<id>/**``), junk
  ``eval`` payloads (never one that could score a real candidate), ``cmd/joints`` goals (refused
  in the ``handover`` mode), ``cmd/reset`` (rate-limited per client by the daemon; a reset of a
  running robot changes nothing) and malformed JSON to several keys. Never an e-stop. It counts
  the queries sent and every reply by kind: ok, the daemon's error text (numbers replaced by
  ``N``, cut after its first clause), or none (no reply from the daemon within its timeout);
- every 10 s: the daemon's RSS (``VmRSS`` in ``/proc/<pid>/status``), its CPU time, threads and
  open file descriptors, the loop's figures from ``state/health``, and one ``knowledge/stats``
  answer;
- ``state/mode`` is watched throughout: the lifecycle state must stay ``running`` (the flood
  sends no e-stop, so every transition to ``estopped`` is a finding; ``e-stop`` lines in the
  daemon's log are counted too: one of the flood's resets could end an e-stop before a
  ``state/mode`` sample shows it);
- at the end the clients stop, the daemon gets SIGTERM and is waited for, and its database is
  opened read-only (``file:…?mode=ro``): every acknowledged score must be a row of
  ``evaluations`` with the same trial id, h and score. ``scores_lost`` = acknowledged − found;
- the RSS slope (MB/h) is a least-squares fit over the samples taken while the clients ran,
  after a warm-up: the first 10 % of the run or its first 2 minutes, whichever is shorter
  (the daemon's start and its first trials grow it there). ``rss_end_mb`` is the
  last of those samples; one more is taken after the clients stopped (``*_after_clients``), since
  a client's session closing is an event of its own for the daemon.

Nothing passes or fails: the goals (RSS slope <= 2 MB/h, no score lost, no query unanswered,
no e-stop) are printed beside the figures as ``goal_*`` keys. The machine's load average at the
start is recorded: a short run's slope is mostly noise, and other work on the cores slows the
daemon's replies.

The last line is a JSON object with at least ``minutes``, ``rss_slope_mb_per_h``,
``rss_start_mb``, ``rss_end_mb``, ``rss_max_mb``, ``scores_acknowledged``, ``scores_lost``,
``unanswered_scorer``, ``unanswered_flooder``, ``flood_sent``, ``flood_rate_achieved``,
``refused_by_kind``, ``estops_seen``, ``trials_finished`` and ``loadavg_at_start``.
"""

# ruff: noqa: E402 - the sys.path fix below has to run before the project imports
from __future__ import annotations

import sys
from pathlib import Path

# Run as a script, this file's folder is first on sys.path, and benchmarks/protocol.py would
# shadow the ``protocol`` package; the repository's root (last) makes ``benchmarks.api_flood``
# importable here and in the flooder's spawned process.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]
if str(_HERE.parent) not in sys.path:
    sys.path.append(str(_HERE.parent))

import argparse
import contextlib
import itertools
import json
import math
import multiprocessing as mp
import os
import queue
import random
import re
import shutil
import signal
import sqlite3
import subprocess
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import zenoh

from benchmarks.api_flood import (
    Watch,
    attach,
    cpu_seconds,
    error_text,
    free_port,
    rnd,
    stop_daemon,
    write_config,
)
from hubotd.api.session import loopback_config
from hubotd.client.connection import get_as_self

# Zenoh sessions here are built by hubotd.api.session.loopback_config: multicast and gossip
# scouting off, 127.0.0.1 endpoints only (the network rule).

REPO = _HERE.parent
ROBOT = "soak"
SAMPLE_EVERY_S = 10.0
# Reachable hand-over points (m, base frame): README's --offer point, docs/api.md's example and
# the experiments' standing and seated people. A few of them, so the SOM sees more than one.
TARGETS = (
    (0.36, -0.25, 1.0),
    (0.35, -0.25, 1.0),
    (0.45, -0.20, 1.05),
    (0.40, -0.15, 0.75),
)
# One trial runs while the next waits, so the robot is never idle between trials.
TRIALS_AHEAD = 2
# The daemon waits at most 5 s for a score's commit (docs/api.md, eval): a reply later than
# this is none at all.
EVAL_TIMEOUT_S = 10.0
QUERY_TIMEOUT_S = 5.0
GOAL_RSS_SLOPE_MB_PER_H = 2.0
WARMUP_SHARE, WARMUP_MAX_S = 0.1, 120.0


def refusal_kind(text: str) -> str:
    """An error text as a kind: numbers as ``N``, cut after the first clause behind the key
    (``cmd/reset: rate limit N queries/s per client``), so a run's refusals add up by cause."""
    text = re.sub(r"\d+(?:\.\d+)?", "N", text)
    key, sep, rest = text.partition(": ")
    if not sep:
        return text[:100]
    cut = min((i for i in (rest.find(": "), rest.find("; "), rest.find(" (")) if i >= 0),
              default=len(rest))  # fmt: skip
    return f"{key}: {rest[:cut]}"[:100]


def percentile(values: Sequence[float], q: float) -> float | None:
    if not values:
        return None
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


# --------------------------------------------------------------------------- the flooder


@dataclass(frozen=True)
class FloodKind:
    """One kind of flood query: its key expressions and payloads, taken in turn (``None``: a
    query with no payload at all)."""

    name: str
    keys: tuple[str, ...]
    payloads: tuple[bytes | None, ...]


def flood_kinds(robot: str) -> list[FloodKind]:
    p = f"hubot/{robot}"
    # Every junk score is refused whatever candidate awaits: a trial id no trial has, a score
    # out of range, a wrong type, a missing or unknown field, another schema, not an object,
    # too deep, too large. None of them can score the scorer's candidates.
    eval_junk: tuple[bytes | None, ...] = (
        b'{"trial": 1000000000, "h": 1, "score": 3}',
        b'{"trial": 1, "h": 1, "score": 12}',
        b'{"trial": "x", "h": 1, "score": 3}',
        b'{"trial": 1, "h": 1, "score": 3.0}',
        b'{"trial": 1, "h": 1}',
        b'{"trial": 1, "h": 1, "score": 3, "who": "flood"}',
        b'{"schema": 7, "trial": 1, "h": 1, "score": 3}',
        b"[1, 2, 3]",
        b"{}",
        b'{"trial": 1, "h": -1, "score": true}',
        b'{"a":' * 20 + b"1" + b"}" * 20,
        b'{"trial": "' + b"x" * 70_000 + b'"}',  # over the 64 KiB cap
    )
    joints: tuple[bytes | None, ...] = (
        b'{"goals": {"head_pan": 0.1}}',
        b'{"goals": {"r_elbow": 0.5, "r_shoulder_pitch": 0.3}}',
        b'{"goals": {"r_nose": 1.0}}',
    )
    # Never to cmd/estop: a real e-stop is what the soak must never see.
    malformed_keys = tuple(
        f"{p}/{k}"
        for k in ("cmd/mode", "cmd/joints", "cmd/handover", "eval", "knowledge/stats", "cmd/reset")
    )
    malformed: tuple[bytes | None, ...] = (
        b"{",
        b'{"mode": "manual"',
        b"\xff\xfe{}",
        b"not json",
        b'{"schema": 1,}',
        b"[1, 2",
        b"{'mode': 'manual'}",
        b"NaN",
    )
    return [
        FloodKind("get hubot/** (no payload)", ("hubot/**",), (None,)),
        FloodKind("get hubot/** {}", ("hubot/**",), (b"{}",)),
        FloodKind("get ** (no payload)", ("**",), (None,)),
        FloodKind(f"get {p}/** {{}}", (f"{p}/**",), (b"{}",)),
        FloodKind("eval junk", (f"{p}/eval",), eval_junk),
        FloodKind("cmd/joints (refused by the mode)", (f"{p}/cmd/joints",), joints),
        FloodKind("cmd/reset", (f"{p}/cmd/reset",), (b"{}", b'{"schema": 1}')),
        FloodKind("malformed JSON", malformed_keys, malformed),
    ]


# The mix, in tenths of the rate: the four wildcards, junk scores twice, a joint goal, a reset,
# malformed JSON twice.
MIX = (0, 1, 2, 3, 4, 4, 5, 6, 7, 7)
LATENCY_RESERVOIR = 50_000


class FloodTally:
    """What the flooder's queries got back; finished queries are folded in at once, so a run
    of any length keeps only the queries in flight."""

    def __init__(self, kinds: list[FloodKind], seed: int) -> None:
        self.lock = threading.Lock()
        self.names = [k.name for k in kinds]
        self.sent = [0] * len(kinds)
        self.answered = [0] * len(kinds)
        self.unanswered = [0] * len(kinds)
        self.partial = [0] * len(kinds)  # some daemon replies, then Zenoh's own "Timeout"
        self.ok = [0] * len(kinds)
        self.errors = [0] * len(kinds)
        self.refused: Counter[str] = Counter()
        self.in_flight = 0
        self.latencies: list[float] = []  # first reply, ms: a uniform reservoir sample
        self.seen_latencies = 0
        self.max_latency_ms = 0.0
        self.rng = random.Random(seed)

    def finish(self, q: _FloodQuery) -> None:
        ok = errors = 0
        timeout = False
        texts: list[str] = []
        for outcome in q.replies:
            if outcome is True:
                ok += 1
            elif (text := error_text(outcome)) is None:  # Zenoh's own, not the daemon's
                timeout = True
            else:
                errors += 1
                texts.append(refusal_kind(text))
        with self.lock:
            self.in_flight -= 1
            k = q.kind
            self.ok[k] += ok
            self.errors[k] += errors
            self.refused.update(texts)
            if ok + errors == 0:
                self.unanswered[k] += 1
                return
            self.answered[k] += 1
            self.partial[k] += timeout
            ms = 1e3 * (q.t_first - q.t_sent)
            self.max_latency_ms = max(self.max_latency_ms, ms)
            self.seen_latencies += 1
            if len(self.latencies) < LATENCY_RESERVOIR:
                self.latencies.append(ms)
            elif (j := self.rng.randrange(self.seen_latencies)) < LATENCY_RESERVOIR:
                self.latencies[j] = ms

    def snapshot(self) -> dict[str, Any]:
        with self.lock:
            per_kind = {
                name: {
                    "sent": self.sent[i],
                    "answered": self.answered[i],
                    "unanswered": self.unanswered[i],
                    "partial": self.partial[i],
                    "replies_ok": self.ok[i],
                    "replies_error": self.errors[i],
                }
                for i, name in enumerate(self.names)
            }
            lat = list(self.latencies)
            return {
                "sent": sum(self.sent),
                "answered": sum(self.answered),
                "unanswered": sum(self.unanswered),
                "partial": sum(self.partial),
                "in_flight": self.in_flight,
                "kinds": per_kind,
                "refused_by_kind": dict(self.refused.most_common()),
                "reply_ms_p50": rnd(percentile(lat, 0.5)),
                "reply_ms_p99": rnd(percentile(lat, 0.99)),
                "reply_ms_max": rnd(self.max_latency_ms),
            }


class _FloodQuery:
    """One flood query in flight; its callbacks run on Zenoh's threads."""

    __slots__ = ("kind", "replies", "t_first", "t_sent", "tally")

    def __init__(self, kind: int, tally: FloodTally) -> None:
        self.kind = kind
        self.tally = tally
        self.t_sent = time.monotonic()
        self.t_first = 0.0
        # True (ok) or an error payload. Appends only: a wildcard's replies may come on
        # several threads at once, and list.append is atomic where ``n += 1`` is not.
        self.replies: list[Any] = []

    def on_reply(self, reply: Any) -> None:
        if not self.replies:
            self.t_first = time.monotonic()
        self.replies.append(True if reply.ok is not None else bytes(reply.err.payload.to_bytes()))

    def on_drop(self) -> None:  # after the last reply, or the timeout
        self.tally.finish(self)


def flooder(
    endpoint: str,
    robot: str,
    rate: float,
    max_queries: int,
    inflight_max: int,
    timeout: float,
    seed: int,
    go: Any,
    stop: Any,
    results: Any,
) -> None:
    """The flooder's process: one client session; queries on a fixed schedule from ``go``
    until ``stop`` or ``max_queries``; a snapshot every 10 s, the result at the end."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the main process stops us through ``stop``
    kinds = flood_kinds(robot)
    tally = FloodTally(kinds, seed)
    session: Any = None
    queriers: dict[str, Any] = {}
    out: dict[str, Any] = {}
    try:
        session = zenoh.open(loopback_config("client", connect=[endpoint]))
        for kind in kinds:
            for key in kind.keys:
                if key not in queriers:
                    queriers[key] = session.declare_querier(key, timeout=timeout)
        results.put(("ready", None))
        while not go.wait(0.1):
            if stop.is_set():
                return
        # Numbered like hubot's queries: this session is one client of the daemon, and its
        # resets are ordered and rate-limited as one client's (docs/api.md, "Order").
        sequence = itertools.count(1)
        turns = [0] * len(kinds)
        period = 1.0 / rate
        cpu0 = time.process_time()
        t0 = time.monotonic()
        next_report = t0 + SAMPLE_EVERY_S
        skipped_behind = skipped_inflight = 0
        k = 0
        while k < max_queries and not stop.is_set():
            now = time.monotonic()
            if now >= next_report:
                next_report += SAMPLE_EVERY_S
                results.put(("progress", {**tally.snapshot(), "wall_s": now - t0}))
            due = t0 + k * period
            if due > now:
                time.sleep(min(due - now, 0.05))
                continue
            if now - due > 0.25:  # starved of CPU: skip what is too late, and count it
                behind = int((now - due) / period)
                skipped_behind += behind
                k += behind
                continue
            while k < max_queries and t0 + k * period <= now:
                k += 1
                i = MIX[k % len(MIX)]
                with tally.lock:
                    if tally.in_flight >= inflight_max:
                        skipped_inflight += 1  # bounded: a daemon that stops answering
                        continue  # must not make the flooder grow without end
                    tally.in_flight += 1
                    tally.sent[i] += 1
                kind = kinds[i]
                n = turns[i]
                turns[i] += 1
                key = kind.keys[n % len(kind.keys)]
                payload = kind.payloads[(n // len(kind.keys)) % len(kind.payloads)]
                q = _FloodQuery(i, tally)
                querier = queriers[key]
                info = zenoh.SourceInfo(querier.id, next(sequence))
                handler = zenoh.handlers.Callback(q.on_reply, q.on_drop, indirect=False)
                querier.get(handler, payload=payload, source_info=info)  # None: no payload
        wall = time.monotonic() - t0
        cpu = time.process_time() - cpu0
        # The queries in flight end by their replies or their timeout.
        deadline = time.monotonic() + timeout + 5.0
        while tally.in_flight > 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        out = {
            **tally.snapshot(),
            "wall_s": wall,
            "cpu_s": cpu,
            "skipped_behind_schedule": skipped_behind,
            "skipped_in_flight_cap": skipped_inflight,
        }
    except Exception as exc:  # reported by the main process
        out["failed"] = f"{type(exc).__name__}: {exc}"
        if session is None:
            results.put(("ready", None))
    finally:
        for querier in queriers.values():
            with contextlib.suppress(zenoh.ZError):
                querier.undeclare()
        if session is not None:
            session.close()
        results.put(("result", out))


# --------------------------------------------------------------------------- the scorer


class Scorer:
    """Keeps trials going and scores their candidates; runs on a thread of this process."""

    def __init__(self, session: Any, robot: str, seed: int) -> None:
        self.session = session
        self.prefix = f"hubot/{robot}"
        self.rng = random.Random(seed)
        self.events: queue.Queue[dict[str, Any]] = queue.Queue()
        self.stop = threading.Event()
        self.lock = threading.Lock()
        self.acknowledged: list[tuple[int, int, int]] = []
        self.eval_timeouts: list[tuple[int, int, int]] = []  # may be committed later
        self.handled: set[tuple[int, int]] = set()
        self.sent: Counter[str] = Counter()
        self.unanswered: Counter[str] = Counter()
        self.refused: Counter[str] = Counter()
        self.events_seen: Counter[str] = Counter()
        self.candidates_from_stats = 0
        self.trial_ends_missed = 0
        self.targets_acknowledged = 0
        self.outstanding = 0  # targets acknowledged whose trial has not ended yet
        self.failed: str | None = None
        self.eval_ms: list[float] = []

    def on_event(self, sample: Any) -> None:
        with contextlib.suppress(ValueError):
            self.events.put(json.loads(sample.payload.to_bytes()))

    def ask(
        self, name: str, payload: dict[str, Any], timeout: float = QUERY_TIMEOUT_S
    ) -> tuple[str, Any]:
        """("ok", the answer), ("error", the daemon's text) or ("none", why): one query, its
        first reply, counted."""
        data = json.dumps(payload).encode()
        with self.lock:
            self.sent[name] += 1
        replies = get_as_self(self.session, f"{self.prefix}/{name}", data, timeout)
        if not replies:
            outcome: tuple[str, Any] = ("none", "no reply (nobody serves the key)")
        elif replies[0].ok is not None:
            outcome = ("ok", json.loads(replies[0].ok.payload.to_bytes()))
        else:
            err: Any = replies[0].err
            raw = bytes(err.payload.to_bytes())
            text = error_text(raw)
            outcome = ("none", raw.decode("utf-8", "replace")) if text is None else ("error", text)
        with self.lock:
            if outcome[0] == "none":
                self.unanswered[name] += 1
            elif outcome[0] == "error":
                self.refused[refusal_kind(outcome[1])] += 1
        return outcome

    def run(self) -> None:
        try:
            self._run()
        except Exception as exc:  # the main loop reports it and stops
            self.failed = f"{type(exc).__name__}: {exc}"

    def _run(self) -> None:
        next_target_at = 0.0
        targets = itertools.cycle(TARGETS)
        last_event = last_poll = time.monotonic()
        idle_polls = 0
        while not self.stop.is_set():
            now = time.monotonic()
            if self.outstanding < TRIALS_AHEAD and now >= next_target_at:
                outcome, _answer = self.ask("cmd/handover", {"target": list(next(targets))})
                if outcome == "ok":
                    self.outstanding += 1
                    self.targets_acknowledged += 1
                else:  # busy, or a robot that cannot move: try again a little later
                    next_target_at = now + 2.0
                continue
            try:
                event = self.events.get(timeout=0.5)
            except queue.Empty:
                event = None
            now = time.monotonic()
            if event is not None:
                last_event = now
                idle_polls = 0
                self._on_event(event)
                continue
            # trial/events is published with congestion control DROP: a lost candidate would
            # hold the trial until its 120 s score timeout, so ask what awaits a score, as
            # ``hubot eval`` does when it starts.
            if now - last_event > 5.0 and now - last_poll > 5.0:
                last_poll = now
                outcome, stats = self.ask("knowledge/stats", {})
                if outcome != "ok":
                    continue
                awaiting = stats.get("awaiting")
                if awaiting is not None and tuple(awaiting) not in self.handled:
                    self.candidates_from_stats += 1
                    self._score(int(awaiting[0]), int(awaiting[1]))
                elif awaiting is None and stats.get("current_trial") is None:
                    idle_polls += 1
                    # Nothing runs and nothing came for a while: an end event was lost.
                    if self.outstanding and idle_polls >= 3 and now - last_event > 30.0:
                        self.trial_ends_missed += self.outstanding
                        self.outstanding = 0

    def _on_event(self, event: dict[str, Any]) -> None:
        kind = str(event.get("event"))
        self.events_seen[kind] += 1
        if kind == "candidate":
            trial, h = int(event["trial"]), int(event["h"])
            if (trial, h) not in self.handled:
                self._score(trial, h)
        elif kind in ("finished", "aborted"):
            self.outstanding = max(0, self.outstanding - 1)

    def _score(self, trial: int, h: int) -> None:
        self.handled.add((trial, h))
        # Mostly 1..9, so most trials run their H = 5 rounds; a 0 now and then ends one early.
        score = 0 if self.rng.random() < 0.1 else self.rng.randint(1, 9)
        for _attempt in range(5):
            if self.stop.is_set():
                return
            t0 = time.monotonic()
            outcome, answer = self.ask("eval", {"trial": trial, "h": h, "score": score},
                                       EVAL_TIMEOUT_S)  # fmt: skip
            if outcome == "ok":
                with self.lock:
                    self.acknowledged.append((trial, h, score))
                    self.eval_ms.append(1e3 * (time.monotonic() - t0))
                return
            if outcome == "error" and "busy" in answer:
                time.sleep(0.3)
                continue
            if outcome == "error" and "timeout" in answer:
                self.eval_timeouts.append((trial, h, score))
                return
            if outcome == "none":
                continue  # counted as unanswered; a second try gets ok, or stale if committed
            return  # stale (its round ended) or another refusal: counted by kind

    def summary(self) -> dict[str, Any]:
        with self.lock:
            ms = list(self.eval_ms)
            return {
                "queries_sent": dict(self.sent),
                "unanswered": dict(self.unanswered),
                "refused_by_kind": dict(self.refused.most_common()),
                "events": dict(self.events_seen),
                "targets_acknowledged": self.targets_acknowledged,
                "candidates_from_stats": self.candidates_from_stats,
                "trial_ends_missed": self.trial_ends_missed,
                "eval_timeouts": len(self.eval_timeouts),
                "eval_reply_ms_p50": rnd(percentile(ms, 0.5)),
                "eval_reply_ms_max": rnd(max(ms, default=math.nan)),
            }


# --------------------------------------------------------------------------- state and samples


@dataclass
class StateWatch:
    """The lifecycle state and the mode as ``state/mode`` shows them."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    state: str | None = None
    mode: str | None = None
    transitions: Counter[str] = field(default_factory=Counter)
    estops: int = 0
    mode_changes: Counter[str] = field(default_factory=Counter)
    not_running_samples: int = 0
    samples: int = 0
    counting: bool = False  # from the soak's start; off before the SIGTERM

    def on_mode(self, sample: Any) -> None:
        try:
            obj = json.loads(sample.payload.to_bytes())
        except ValueError:
            return
        state, mode = str(obj.get("state")), str(obj.get("mode"))
        with self.lock:
            if self.counting:
                self.samples += 1
                self.not_running_samples += state != "running"
                if self.state is not None and state != self.state:
                    self.transitions[f"{self.state} -> {state}"] += 1
                    self.estops += state == "estopped"
                if self.mode is not None and mode != self.mode:
                    self.mode_changes[f"{self.mode} -> {mode}"] += 1
            self.state, self.mode = state, mode


@dataclass
class Sample:
    t: float  # s since the soak's start
    rss_mb: float
    cpu_s: float
    threads: int
    fds: int
    stats: dict[str, Any] | None
    health: dict[str, Any] | None
    clients: bool = True  # taken while the scorer and the flooder ran


def proc_status(pid: int) -> tuple[float, int]:
    """(VmRSS in MB, threads) of a process, from /proc/<pid>/status."""
    rss_kb, threads = math.nan, 0
    with contextlib.suppress(OSError):
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                rss_kb = float(line.split()[1])
            elif line.startswith("Threads:"):
                threads = int(line.split()[1])
    return rss_kb / 1024.0, threads


def open_fds(pid: int) -> int:
    try:
        return len(os.listdir(f"/proc/{pid}/fd"))
    except OSError:
        return -1


def slope_per_h(points: Sequence[tuple[float, float]]) -> float | None:
    """Least-squares slope of (t s, y) in y per hour; None for fewer than two points."""
    pts = [(t, y) for t, y in points if math.isfinite(y)]
    if len(pts) < 2:
        return None
    mt = sum(t for t, _ in pts) / len(pts)
    my = sum(y for _, y in pts) / len(pts)
    den = sum((t - mt) ** 2 for t, _ in pts)
    if den == 0:
        return None
    return 3600.0 * sum((t - mt) * (y - my) for t, y in pts) / den


def check_database(
    db: Path, acknowledged: list[tuple[int, int, int]], late: list[tuple[int, int, int]]
) -> dict[str, Any]:
    """Every acknowledged score in ``evaluations`` (trial_id, h, score), read-only."""
    uri = f"{db.resolve().as_uri()}?mode=ro"
    con = sqlite3.connect(uri, uri=True, timeout=10.0)
    try:
        rows = {
            (int(t), int(h), int(s))
            for t, h, s in con.execute("SELECT trial_id, h, score FROM evaluations")
        }
        status = dict(con.execute("SELECT status, count(*) FROM trials GROUP BY status"))
        check = str(con.execute("PRAGMA quick_check").fetchone()[0])
    finally:
        con.close()
    found = sum(a in rows for a in acknowledged)
    keys = {(t, h) for t, h, _ in rows}
    return {
        "db_evaluations": len(rows),
        "scores_found": found,
        "scores_lost": len(acknowledged) - found,
        # A lost score whose (trial, h) row holds another score: stored wrong, not missing.
        "scores_with_other_value": sum(
            (t, h) in keys and (t, h, s) not in rows for t, h, s in acknowledged
        ),
        "eval_timeouts_committed_later": sum(x in rows for x in late),
        "db_trials_by_status": {str(k): int(v) for k, v in status.items()},
        "db_quick_check": check,
    }


LOG_LEVEL = re.compile(r"^(?:\S+ )?(WARNING|ERROR|CRITICAL) ", re.MULTILINE)
LOG_ESTOP = re.compile(r" WARNING \S+: e-stop$", re.MULTILINE)


# --------------------------------------------------------------------------- the run


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Daemon, scorer, flooder, samples; every process stopped on the way out."""
    seconds = 60.0 * args.minutes
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    prefix = f"hubot/{ROBOT}"
    tmp = Path(tempfile.mkdtemp(prefix="hubotd-soak-"))
    db = tmp / "knowledge.db"
    log_path = tmp / "daemon.log"
    env = {**os.environ, "PYTHONPATH": str(REPO), "XDG_STATE_HOME": str(tmp)}
    config = write_config(REPO, tmp, 100.0)
    ctx = mp.get_context("spawn")  # never fork a process that has a Zenoh session
    go, stop, results = ctx.Event(), ctx.Event(), ctx.Queue()
    # The count's bound is for a flood that would otherwise outlive the soak: by default a
    # margin over the length, so that the soak's end (not the count) stops the flood.
    max_queries = args.flood_max or int(1.1 * args.flood_rate * seconds) + 1
    worker = ctx.Process(
        target=flooder,
        args=(endpoint, ROBOT, args.flood_rate, max_queries, args.flood_inflight,
              args.flood_timeout, args.seed, go, stop, results),
        name="soak-flooder",
    )  # fmt: skip
    with log_path.open("w") as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", "hubotd.cli", "run", "--sim", "--config", str(config),
             "--robot-id", ROBOT, "--zenoh-listen", endpoint, "--db", str(db)],
            stdout=log, stderr=subprocess.STDOUT, cwd=REPO, env=env,
            start_new_session=True,  # Ctrl-C reaches us; we stop the daemon ourselves
        )  # fmt: skip
    print(f"daemon pid {proc.pid} at {endpoint}; database {db}; log {log_path}", flush=True)
    session: Any = None
    subs: list[Any] = []
    watch = Watch()
    states = StateWatch()
    scorer: Scorer | None = None
    scorer_thread: threading.Thread | None = None
    samples: list[Sample] = []
    progress: dict[str, Any] = {}
    flood: dict[str, Any] = {}
    failure: str | None = None
    out: dict[str, Any] = {"tmp": str(tmp), "log": str(log_path)}
    t_start = time.monotonic()

    def sample(clients: bool = True) -> Sample:
        rss, threads = proc_status(proc.pid)
        stats: dict[str, Any] | None = None
        if scorer is not None:  # the scorer's client asks, so its answer counts as the scorer's
            outcome, answer = scorer.ask("knowledge/stats", {})
            stats = answer if outcome == "ok" else {"error": answer}
        with watch.cond:
            health = watch.health[-1][1] if watch.health else None
            del watch.health[:-2]  # a run of hours keeps only what it reads
        s = Sample(time.monotonic() - t_start, rss, cpu_seconds(proc.pid), threads,
                   open_fds(proc.pid), stats, health, clients)  # fmt: skip
        samples.append(s)
        return s

    def drain(block_s: float = 0.0) -> bool:
        """Read the flooder's messages; True once its result came."""
        nonlocal flood, progress
        end = time.monotonic() + block_s
        while True:
            try:
                kind, payload = results.get(timeout=max(0.0, end - time.monotonic()) or 0.01)
            except queue.Empty:
                return bool(flood)
            if kind == "progress":
                progress = payload
            elif kind == "result":
                flood = payload
                return True

    try:
        try:
            session = attach(endpoint, prefix, proc, log_path, watch, subs, health_wait_s=60.0)
        except SystemExit as exc:  # attach() exits with the daemon's log when it never came up
            raise RuntimeError(f"the daemon never came up: {str(exc)[-2000:]}") from None
        subs.append(session.declare_subscriber(f"{prefix}/state/mode", states.on_mode))
        scorer = Scorer(session, ROBOT, args.seed)
        subs.append(session.declare_subscriber(f"{prefix}/trial/events", scorer.on_event))
        outcome, answer = scorer.ask("cmd/mode", {"mode": "handover"})
        if outcome != "ok":
            raise RuntimeError(f"cmd/mode handover: {outcome} {answer}")
        worker.start()
        kind, _ = results.get(timeout=60)
        if kind != "ready":
            raise RuntimeError(f"the flooder said {kind!r} first")
        time.sleep(0.5)  # the subscriptions reach the daemon
        if drain():
            raise RuntimeError(f"the flooder failed: {flood.get('failed')}")

        cpu0 = cpu_seconds(proc.pid)
        health0 = watch.health[-1][1] if watch.health else None
        with states.lock:
            states.counting = True
        t_start = time.monotonic()
        scorer_thread = threading.Thread(target=scorer.run, name="scorer", daemon=True)
        scorer_thread.start()
        go.set()
        joints_count = 0
        s = sample()
        print(f"t={s.t:6.0f} s  rss {s.rss_mb:7.1f} MB  (start)", flush=True)
        next_sample = t_start + SAMPLE_EVERY_S
        while time.monotonic() < t_start + seconds:
            if proc.poll() is not None:
                failure = f"the daemon exited with {proc.returncode} during the soak"
                break
            if scorer.failed:
                failure = f"the scorer failed: {scorer.failed}"
                break
            if drain(0.2) and flood.get("failed"):
                failure = f"the flooder failed: {flood['failed']}"
                break
            if time.monotonic() >= next_sample:
                next_sample += SAMPLE_EVERY_S
                n = len(watch.joints)
                joints_count += n
                del watch.joints[:n]
                s = sample()
                stats = s.stats or {}
                loop = (s.health or {}).get("loop", {})
                print(
                    f"t={s.t:6.0f} s  rss {s.rss_mb:7.1f} MB  cpu {s.cpu_s:7.1f} s  "
                    f"threads {s.threads}  fds {s.fds}  loop {loop.get('rate_hz')} Hz  "
                    f"trials {stats.get('trials')}  evaluations {stats.get('evaluations')}  "
                    f"acknowledged {len(scorer.acknowledged)}  flood sent "
                    f"{progress.get('sent', 0)} unanswered {progress.get('unanswered', 0)}  "
                    f"state {states.state}",
                    flush=True,
                )
        soak_s = time.monotonic() - t_start
        # Clients first, while the daemon still answers: their last queries end normally.
        stop.set()
        got_result = bool(flood) or drain(args.flood_timeout + 30.0)
        if not got_result and failure is None:
            failure = "the flooder sent no result"
        scorer.stop.set()
        scorer_thread.join(EVAL_TIMEOUT_S + 5.0)
        n = len(watch.joints)
        joints_count += n
        del watch.joints[:n]
        last = sample(clients=False)
        cpu1 = cpu_seconds(proc.pid)
        health1 = watch.health[-1][1] if watch.health else None
        with states.lock:
            states.counting = False
        out.update(
            soak_s=soak_s,
            daemon_cpu_s=cpu1 - cpu0,
            health_first=health0,
            health_last=health1,
            state_rate_hz=joints_count / last.t if last.t > 0 else None,
        )
    except Exception as exc:
        failure = f"{type(exc).__name__}: {exc}"
    finally:
        stop.set()
        go.set()  # a flooder still waiting for the start returns
        if scorer is not None:
            scorer.stop.set()
        if worker.pid is not None:
            if not flood:
                drain(5.0)
            worker.join(10)
            if worker.is_alive():
                worker.terminate()
                worker.join(5)
        if scorer_thread is not None:
            scorer_thread.join(EVAL_TIMEOUT_S + 5.0)
        for sub in subs:
            with contextlib.suppress(zenoh.ZError):
                sub.undeclare()
        if session is not None:
            session.close()
        t_term = time.monotonic()
        stop_daemon(proc)  # SIGTERM, then a wait (SIGKILL only after 20 s)
        out.update(daemon_exit_code=proc.returncode, daemon_stop_s=time.monotonic() - t_term)
    if failure is None and proc.returncode != 0:
        failure = f"the daemon exited with {proc.returncode} after SIGTERM"
    out.update(failure=failure, samples=samples, flood=flood, states=states, scorer=scorer)
    if db.exists() and scorer is not None:
        try:
            out["db"] = check_database(db, scorer.acknowledged, scorer.eval_timeouts)
        except sqlite3.Error as exc:
            out["db"] = {"error": str(exc)}
    log_text = log_path.read_text(errors="replace")
    levels = Counter(m.group(1) for m in LOG_LEVEL.finditer(log_text))
    out.update(
        log_warnings=levels["WARNING"],
        log_errors=levels["ERROR"] + levels["CRITICAL"],
        log_estops=len(LOG_ESTOP.findall(log_text)),
        log_bytes=len(log_text.encode()),
        db_bytes=sum(p.stat().st_size for p in tmp.glob("knowledge.db*")),
    )
    return out


def report(args: argparse.Namespace, r: dict[str, Any], loadavg: Sequence[float]) -> bool:
    """The figures, then the JSON line; True when anything is off (the directory is kept)."""
    samples: list[Sample] = r["samples"]
    flood: dict[str, Any] = r["flood"]
    states: StateWatch = r["states"]
    scorer: Scorer | None = r["scorer"]
    dbr: dict[str, Any] = r.get("db", {})
    soak_s = float(r.get("soak_s") or (samples[-1].t if samples else 0.0))
    warmup = min(WARMUP_SHARE * 60.0 * args.minutes, WARMUP_MAX_S)
    # The fit and the end figure are the soak's own: the sample after the clients stopped is
    # reported apart (a client's session closing is an event of its own for the daemon).
    during = [s for s in samples if s.clients]
    after = [s for s in samples if not s.clients]
    fit = [(s.t, s.rss_mb) for s in during if s.t >= warmup]
    slope = slope_per_h(fit)
    rss = [s.rss_mb for s in during if math.isfinite(s.rss_mb)]
    acked = len(scorer.acknowledged) if scorer is not None else 0
    sc = scorer.summary() if scorer is not None else {}
    unanswered_scorer = sum(sc.get("unanswered", {}).values())
    h0, h1 = r.get("health_first") or {}, r.get("health_last") or {}
    l0, l1 = h0.get("loop", {}), h1.get("loop", {})
    cycles = (l1.get("cycles", 0) - l0.get("cycles", 0)) if l0 and l1 else None
    overruns = (l1.get("overruns", 0) - l0.get("overruns", 0)) if l0 and l1 else None
    hit = rnd(1.0 - overruns / cycles, 5) if cycles and overruns is not None else None
    flood_wall = float(flood.get("wall_s") or 0.0)
    trials_db = dbr.get("db_trials_by_status", {})
    out: dict[str, Any] = {
        "minutes": args.minutes,
        "soak_s": round(soak_s, 1),
        "failure": r["failure"],
        "rss_slope_mb_per_h": rnd(slope, 2),
        "rss_slope_warmup_s": round(warmup, 1),
        "rss_slope_samples": len(fit),
        "rss_start_mb": rnd(rss[0] if rss else None, 1),
        "rss_end_mb": rnd(rss[-1] if rss else None, 1),
        "rss_max_mb": rnd(max(rss) if rss else None, 1),
        "rss_after_clients_mb": rnd(after[-1].rss_mb, 1) if after else None,
        "rss_samples_mb": [rnd(s.rss_mb, 1) for s in during],
        "threads_start": samples[0].threads if samples else None,
        "threads_end": during[-1].threads if during else None,
        "threads_after_clients": after[-1].threads if after else None,
        "fds_start": samples[0].fds if samples else None,
        "fds_end": during[-1].fds if during else None,
        "fds_after_clients": after[-1].fds if after else None,
        "daemon_cpu_cores": rnd(r.get("daemon_cpu_s", math.nan) / soak_s if soak_s else None),
        "scores_acknowledged": acked,
        "scores_lost": dbr.get("scores_lost"),
        "scores_with_other_value": dbr.get("scores_with_other_value"),
        "db_evaluations": dbr.get("db_evaluations"),
        "db_quick_check": dbr.get("db_quick_check", dbr.get("error")),
        "eval_timeouts": sc.get("eval_timeouts"),
        "eval_timeouts_committed_later": dbr.get("eval_timeouts_committed_later"),
        "eval_reply_ms_p50": sc.get("eval_reply_ms_p50"),
        "eval_reply_ms_max": sc.get("eval_reply_ms_max"),
        "unanswered_scorer": unanswered_scorer,
        "unanswered_scorer_by_key": sc.get("unanswered", {}),
        "scorer_queries": sc.get("queries_sent", {}),
        "scorer_refused_by_kind": sc.get("refused_by_kind", {}),
        "unanswered_flooder": flood.get("unanswered"),
        "flood_partial": flood.get("partial"),
        "flood_sent": flood.get("sent"),
        "flood_answered": flood.get("answered"),
        "flood_rate_achieved": round(flood.get("sent", 0) / flood_wall, 1) if flood_wall else None,
        "flood_target_rate": args.flood_rate,
        "flood_skipped_behind_schedule": flood.get("skipped_behind_schedule"),
        "flood_skipped_in_flight_cap": flood.get("skipped_in_flight_cap"),
        "flood_cpu_cores": rnd(flood.get("cpu_s", math.nan) / flood_wall if flood_wall else None),
        "flood_reply_ms_p50": flood.get("reply_ms_p50"),
        "flood_reply_ms_p99": flood.get("reply_ms_p99"),
        "flood_reply_ms_max": flood.get("reply_ms_max"),
        "flood_kinds": flood.get("kinds", {}),
        "refused_by_kind": flood.get("refused_by_kind", {}),
        "estops_seen": states.estops,
        "estops_in_log": r.get("log_estops"),
        "state_transitions": dict(states.transitions),
        "state_not_running_samples": states.not_running_samples,
        "mode_changes": dict(states.mode_changes),
        "trials_finished": trials_db.get("finished", sc.get("events", {}).get("finished", 0)),
        "trials_aborted": trials_db.get("aborted"),
        # The trial running at the SIGTERM (and one waiting) ends aborted; these came before it.
        "trials_aborted_during_soak": sc.get("events", {}).get("aborted", 0),
        "trials_finished_events": sc.get("events", {}).get("finished", 0),
        "trial_events": sc.get("events", {}),
        "targets_acknowledged": sc.get("targets_acknowledged"),
        "candidates_from_stats": sc.get("candidates_from_stats"),
        "trial_ends_missed": sc.get("trial_ends_missed"),
        "loop_hz": rnd(l1.get("rate_hz")),
        "loop_cycles": cycles,
        "loop_overruns": overruns,
        "deadline_hit_fraction": hit,
        "max_cycle_ms": l1.get("max_cycle_ms"),
        "daemon_refused": h1.get("refused"),
        "state_joints_rate_hz": rnd(r.get("state_rate_hz"), 2),
        "daemon_exit_code": r.get("daemon_exit_code"),
        "daemon_stop_s": rnd(r.get("daemon_stop_s"), 2),
        "daemon_log_warnings": r.get("log_warnings"),
        "daemon_log_errors": r.get("log_errors"),
        "daemon_log_bytes": r.get("log_bytes"),
        "db_bytes": r.get("db_bytes"),
        "seed": args.seed,
        "cpus": os.cpu_count(),
        "loadavg_at_start": [round(x, 2) for x in loadavg],
        "loadavg_at_end": [round(x, 2) for x in os.getloadavg()],
        "goal_rss_slope_mb_per_h": GOAL_RSS_SLOPE_MB_PER_H,
        "goal_scores_lost": 0,
        "goal_unanswered_scorer": 0,
        "goal_unanswered_flooder": 0,
        "goal_estops_seen": 0,
    }
    off = bool(
        r["failure"]
        or out["scores_lost"]
        or unanswered_scorer
        or out["unanswered_flooder"]
        or states.estops
        or out["estops_in_log"]
    )

    def fmt(x: Any, unit: str = "") -> str:
        return "-" if x is None else f"{x}{unit}"

    print()
    print(f"soak of {soak_s / 60:.1f} min; load average at start {out['loadavg_at_start']} on "
          f"{os.cpu_count()} CPUs")  # fmt: skip
    rows = [
        ("RSS slope", fmt(out["rss_slope_mb_per_h"], " MB/h"),
         f"<= {GOAL_RSS_SLOPE_MB_PER_H:g} MB/h"),
        ("RSS start / end / max", f"{fmt(out['rss_start_mb'])} / {fmt(out['rss_end_mb'])} / "
         f"{fmt(out['rss_max_mb'])} MB", ""),
        ("RSS after the clients stopped", fmt(out["rss_after_clients_mb"], " MB"), ""),
        ("threads, fds start -> end", f"{out['threads_start']} -> {out['threads_end']}, "
         f"{out['fds_start']} -> {out['fds_end']}", ""),
        ("  after the clients stopped", f"{fmt(out['threads_after_clients'])}, "
         f"{fmt(out['fds_after_clients'])}", ""),
        ("scores acknowledged", str(acked), ""),
        ("scores lost", fmt(out["scores_lost"]), "0"),
        ("unanswered (scorer)", str(unanswered_scorer), "0"),
        ("unanswered (flooder)", fmt(out["unanswered_flooder"]), "0"),
        ("e-stops seen (log)", f"{states.estops} ({fmt(out['estops_in_log'])})", "0"),
        ("trials finished / aborted", f"{fmt(out['trials_finished'])} / "
         f"{fmt(out['trials_aborted'])} ({out['trials_aborted_during_soak']} before SIGTERM)",
         ""),
        ("flood sent", f"{fmt(out['flood_sent'])} at {fmt(out['flood_rate_achieved'])}/s of "
         f"{args.flood_rate:g}/s", ""),
        ("flood first reply p50/p99/max", f"{fmt(out['flood_reply_ms_p50'])} / "
         f"{fmt(out['flood_reply_ms_p99'])} / {fmt(out['flood_reply_ms_max'])} ms", ""),
        ("eval reply p50 / max", f"{fmt(out['eval_reply_ms_p50'])} / "
         f"{fmt(out['eval_reply_ms_max'])} ms", ""),
        ("loop, deadline-hit", f"{fmt(out['loop_hz'])} Hz, {fmt(out['deadline_hit_fraction'])}",
         ""),
        ("daemon CPU", fmt(out["daemon_cpu_cores"], " cores"), ""),
    ]  # fmt: skip
    print(f"RSS slope fitted on the {len(fit)} samples after a warm-up of {warmup:.0f} s "
          f"(the shorter of 10 % of the run and 2 minutes)")  # fmt: skip
    for name, value, goal in rows:
        print(f"{name:30} {value:>34}  {'goal ' + goal if goal else ''}")
    for name, k in out["flood_kinds"].items():
        print(f"  flood {name:34} sent {k['sent']:7}  answered {k['answered']:7}  unanswered "
              f"{k['unanswered']:5}  partial {k['partial']:5}  ok {k['replies_ok']:7}  "
              f"error {k['replies_error']:8}")  # fmt: skip
    print("flood refusals by kind (top 15):")
    for text, n in list(out["refused_by_kind"].items())[:15]:
        print(f"  {n:8} x {text}")
    if out["scorer_refused_by_kind"]:
        print("scorer refusals by kind:")
        for text, n in out["scorer_refused_by_kind"].items():
            print(f"  {n:8} x {text}")
    if out["state_transitions"] or out["mode_changes"]:
        print(f"state transitions {out['state_transitions']}, mode changes {out['mode_changes']}")
    if r["failure"]:
        print(f"FAILED: {r['failure']}")
    if off:
        print(f"kept for a look: {r['tmp']} (daemon log {r['log']})")
    print(json.dumps(out))
    return off


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=60.0, help="soak length (default 60)")
    parser.add_argument("--quick", action="store_true", help="a 2-minute soak")
    parser.add_argument("--flood-rate", type=float, default=500.0, help="flood queries/s")
    parser.add_argument(
        "--flood-max",
        type=int,
        default=0,
        help="flood queries at most (default: 1.1 × rate × length, so the soak's end stops it)",
    )
    parser.add_argument(
        "--flood-inflight", type=int, default=1000, help="flood queries in flight at most"
    )
    parser.add_argument(
        "--flood-timeout", type=float, default=QUERY_TIMEOUT_S, help="flood reply timeout, s"
    )
    parser.add_argument("--seed", type=int, default=1, help="the scores' and the mix's seed")
    parser.add_argument(
        "--keep", action="store_true", help="keep the temporary directory (database, log)"
    )
    args = parser.parse_args()
    if args.quick:
        args.minutes = 2.0
    if args.minutes <= 0 or args.flood_rate <= 0 or args.flood_inflight < 1:
        parser.error("--minutes and --flood-rate > 0, --flood-inflight >= 1")
    # SIGTERM unwinds like Ctrl-C, through the finally blocks that stop every process.
    signal.signal(signal.SIGTERM, lambda _sig, _frame: sys.exit(143))
    loadavg = os.getloadavg()
    r = run(args)
    off = report(args, r, loadavg)
    if not off and not args.keep:
        shutil.rmtree(r["tmp"], ignore_errors=True)
    elif args.keep and not off:
        print(f"kept: {r['tmp']}", file=sys.stderr)
    if r["failure"]:
        sys.exit(1)


if __name__ == "__main__":
    main()
