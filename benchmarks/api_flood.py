"""E-stop, control loop and state rate of a ``hubotd run --sim`` daemon under a query flood.

The hardening goal: an evaluator or a teleoperation client that floods the API must not
delay or refuse an e-stop, nor make the control loop miss its deadlines. This script measures
what happens today.

How:

- a real daemon, ``python -m hubotd.cli run --sim`` as a subprocess (cwd and ``PYTHONPATH`` =
  ``--source``, so that tree is what runs), on a free loopback port, with its own database and
  a copy of the tree's ``config/sim.toml`` with ``control.rate_hz`` = ``--rate-hz``;
- ``--procs`` flood processes (``multiprocessing`` spawn: a client's GIL must not cap the flood)
  send ``cmd/joints`` (a new ``head_pan`` goal each time, manual mode) and ``eval`` (a score with
  no trial running: an error reply, which is the path an evaluator floods) queries, alternately,
  at ``--rate`` queries/s in all, on a fixed schedule (no per-query drift), with many queries in
  flight (reply callbacks, never a serial wait); each counts what it sent and what came back
  (ok, error by text, no reply);
- this process sends ``cmd/estop`` every ``--estop-every`` s, then ``cmd/reset`` once it sees the
  e-stop, first in a quiet baseline (no flood) and then during the flood. For each e-stop: was
  it refused (an error reply, or no reply within ``--estop-timeout``), and its latency, from
  sending the query to receiving the ``state/mode`` sample that says ``"state": "estopped"``
  (published on change, in the period that applies the e-stop);
- it also counts ``state/joints`` samples (the rate a client sees) and takes the loop's
  ``cycles`` and ``overruns`` from ``state/health`` (1 Hz): rates and the deadline-hit fraction
  come from the counters' differences between the first and the last health sample inside each
  window (baseline, flood). ``max_cycle_ms`` is the daemon's maximum since its start.

Nothing passes or fails: the goals (no refused e-stop, e-stop p99 within two control
periods, deadline-hit fraction >= 0.99 at 100 Hz) are printed beside the figures. The machine's
load average at the start is recorded, since other work on the cores changes every figure.

The last line is a JSON object with at least ``deadline_hit_fraction``, ``estop_refused``,
``estop_sent``, ``estop_latency_ms_p50``/``_p99``/``_max``, ``state_rate_hz_before``/``_during``,
``loop_hz_before``/``_during``, ``max_cycle_ms_during``, ``flood_rate_achieved``,
``target_rate_hz`` (the flood's target query rate) and ``loadavg_at_start``.
"""

# ruff: noqa: E402 - the sys.path fix below has to run before the project imports
from __future__ import annotations

import sys
from pathlib import Path

_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

import argparse
import contextlib
import json
import math
import multiprocessing as mp
import os
import queue
import re
import signal
import socket
import subprocess
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import zenoh

from hubotd.api.session import loopback_config

# Zenoh sessions here are built by hubotd.api.session.loopback_config: multicast and gossip
# scouting off, 127.0.0.1 endpoints only (the network rule).

REPO = _HERE.parent
ROBOT = "flood"
KINDS = ("cmd/joints", "eval")
EVAL_PAYLOAD = b'{"schema":1,"trial":1,"h":1,"score":3}'
# A new goal every query, so each one plans a trajectory that pre-empts the last.
JOINT_PAYLOADS = [
    json.dumps({"schema": 1, "goals": {"head_pan": round(0.2 * math.sin(i / 3.0), 4)}}).encode()
    for i in range(19)
]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def percentile(sorted_values: Sequence[float], q: float) -> float | None:
    """Nearest rank, as in the other benchmarks; None for no values."""
    if not sorted_values:
        return None
    return sorted_values[int(q * (len(sorted_values) - 1))]


def rnd(x: float | None, digits: int = 3) -> float | None:
    return None if x is None or not math.isfinite(x) else round(x, digits)


def error_text(raw: bytes) -> str | None:
    """The daemon's error text of an error reply; None for Zenoh's own (``Timeout``, not
    JSON), which means no answer from the daemon."""
    try:
        obj = json.loads(raw)
    except ValueError:
        return None
    return str(obj.get("error", obj)) if isinstance(obj, dict) else str(obj)


def reply_text(reply: Any) -> tuple[str, str]:
    """("ok", "") or ("error", the daemon's error text) or ("none", Zenoh's own text)."""
    if reply.ok is not None:
        return "ok", ""
    raw = bytes(reply.err.payload.to_bytes())
    text = error_text(raw)
    return ("none", raw.decode("utf-8", "replace")) if text is None else ("error", text)


# --------------------------------------------------------------------------- flood processes


class _Query:
    """One flood query in flight; its callbacks run on Zenoh's receive thread."""

    __slots__ = ("done", "kind", "outcome", "t_reply", "t_sent")

    def __init__(self, kind: int, t_sent: float, done: list[_Query]) -> None:
        self.kind = kind
        self.t_sent = t_sent
        self.t_reply = 0.0
        self.outcome: Any = None  # True (ok), bytes (an error payload), None (nothing yet)
        self.done = done

    def on_reply(self, reply: Any) -> None:
        self.t_reply = time.monotonic()
        self.outcome = True if reply.ok is not None else bytes(reply.err.payload.to_bytes())

    def on_drop(self) -> None:
        self.done.append(self)  # list.append is atomic under the GIL


def flood_worker(
    index: int,
    endpoint: str,
    robot: str,
    rate: float,
    offset: float,
    duration: float,
    timeout: float,
    start_at: Any,
    go: Any,
    stop: Any,
    results: Any,
) -> None:
    """One flood process: ``rate`` queries/s from ``start_at + offset`` for ``duration`` s."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the main process stops us through ``stop``
    out: dict[str, Any] = {"index": index}
    session: Any = None
    queriers: list[Any] = []
    try:
        session = zenoh.open(loopback_config("client", connect=[endpoint]))
        queriers = [session.declare_querier(f"hubot/{robot}/{k}", timeout=timeout) for k in KINDS]
        results.put(("ready", index))
        while not go.wait(0.1):
            if stop.is_set():
                return
        t0 = float(start_at.value) + offset
        end = float(start_at.value) + duration
        period = 1.0 / rate
        done: list[_Query] = []
        sent: list[_Query] = []
        skipped = 0
        k = 0
        while time.monotonic() < t0 - 0.002:
            time.sleep(max(0.0, t0 - time.monotonic() - 0.001))
        cpu0, wall0 = time.process_time(), time.monotonic()
        next_check = wall0
        while True:
            now = time.monotonic()
            if now >= end:
                break
            if now >= next_check:
                next_check = now + 0.05
                if stop.is_set():
                    break
            due = t0 + k * period
            if due > now:
                time.sleep(max(due - now, 0.001))
                continue
            if now - due > 0.25:  # starved of CPU: skip what is too late, and count it
                behind = int((now - due) / period)
                skipped += behind
                k += behind
            while True:
                due = t0 + k * period
                if due > now or due >= end:
                    break
                kind = k % 2
                q = _Query(kind, time.monotonic(), done)
                payload = JOINT_PAYLOADS[(k // 2) % len(JOINT_PAYLOADS)] if kind == 0 else None
                queriers[kind].get(
                    zenoh.handlers.Callback(q.on_reply, q.on_drop, indirect=False),
                    payload=payload if payload is not None else EVAL_PAYLOAD,
                )
                sent.append(q)
                k += 1
        wall1, cpu1 = time.monotonic(), time.process_time()
        # Let the queries in flight finish (each ends by its reply or its timeout).
        deadline = time.monotonic() + timeout + 2.0
        while len(done) < len(sent) and time.monotonic() < deadline and not stop.is_set():
            time.sleep(0.05)
        per_kind: dict[str, Any] = {}
        for kind, name in enumerate(KINDS):
            mine = [q for q in sent if q.kind == kind]
            errors: Counter[str] = Counter()
            ok = none = 0
            rtt: list[float] = []
            for q in mine:
                if q.outcome is True:
                    ok += 1
                elif isinstance(q.outcome, bytes) and (text := error_text(q.outcome)):
                    errors[text] += 1
                else:  # no reply, or Zenoh's own "Timeout"
                    none += 1
                    continue
                rtt.append(1e3 * (q.t_reply - q.t_sent))
            rtt.sort()
            per_kind[name] = {
                "sent": len(mine),
                "ok": ok,
                "error": sum(errors.values()),
                "no_reply": none,
                "errors": errors.most_common(6),
                "rtt_ms": rtt,
            }
        out.update(
            sent=len(sent),
            skipped=skipped,
            wall_s=wall1 - wall0,
            cpu_s=cpu1 - cpu0,
            unfinished=len(sent) - len(done),
            kinds=per_kind,
        )
    except Exception as exc:  # reported by the main process, which then stops
        out["failed"] = f"{type(exc).__name__}: {exc}"
        if session is None:
            results.put(("ready", index))
    finally:
        for querier in queriers:
            with contextlib.suppress(zenoh.ZError):
                querier.undeclare()
        if session is not None:
            session.close()
        results.put(("result", out))


# --------------------------------------------------------------------------- this process


@dataclass
class Watch:
    """What this process's subscribers saw, each with its arrival time (monotonic)."""

    cond: threading.Condition = field(default_factory=threading.Condition)
    modes: list[tuple[float, str]] = field(default_factory=list)
    joints: list[float] = field(default_factory=list)
    health: list[tuple[float, dict[str, Any]]] = field(default_factory=list)

    def on_mode(self, sample: Any) -> None:
        t = time.monotonic()
        state = str(json.loads(sample.payload.to_bytes())["state"])
        with self.cond:
            self.modes.append((t, state))
            self.cond.notify_all()

    def on_joints(self, _sample: Any) -> None:
        self.joints.append(time.monotonic())

    def on_health(self, sample: Any) -> None:
        t = time.monotonic()
        obj = json.loads(sample.payload.to_bytes())
        with self.cond:
            self.health.append((t, obj))
            self.cond.notify_all()

    def wait_state(self, state: str, after: float, timeout: float) -> float | None:
        """Arrival time of the first ``state/mode`` sample at or after ``after`` with
        ``state``; None if none came within ``timeout``."""
        end = time.monotonic() + timeout
        with self.cond:
            while True:
                for t, s in self.modes:  # a few samples a second: a scan is cheap
                    if t >= after and s == state:
                        return t
                left = end - time.monotonic()
                if left <= 0:
                    return None
                self.cond.wait(left)

    def wait_health(self, timeout: float) -> dict[str, Any] | None:
        end = time.monotonic() + timeout
        with self.cond:
            while not self.health:
                left = end - time.monotonic()
                if left <= 0:
                    return None
                self.cond.wait(left)
            return self.health[-1][1]


@dataclass
class Estop:
    """One e-stop: its reply and, when it was seen, its latency."""

    outcome: str  # "ok", "error", "none"
    text: str
    reply_ms: float | None
    latency_ms: float | None
    reset_ok: bool

    @property
    def refused(self) -> bool:
        return self.outcome != "ok"


def query(session: Any, key: str, payload: bytes, timeout: float) -> tuple[str, str, float]:
    """One query and its first reply: (outcome, text, ms)."""
    t0 = time.monotonic()
    for reply in session.get(key, payload=payload, timeout=timeout):
        outcome, text = reply_text(reply)
        return outcome, text, 1e3 * (time.monotonic() - t0)
    return "none", "no reply (no queryable)", 1e3 * (time.monotonic() - t0)


def estop_once(session: Any, watch: Watch, robot: str, timeout: float) -> Estop:
    """``cmd/estop``, wait for ``estopped`` on ``state/mode``, then ``cmd/reset`` until
    ``running`` shows again."""
    prefix = f"hubot/{robot}"
    t0 = time.monotonic()
    outcome, text, reply_ms = query(session, f"{prefix}/cmd/estop", b"{}", timeout)
    # A refused e-stop may still have been queued (a late reply): wait for it all the same.
    seen = watch.wait_state("estopped", t0, 2.0 if outcome == "ok" else 1.0)
    latency = None if seen is None else 1e3 * (seen - t0)
    reset_ok = True
    if seen is not None:
        reset_ok = False
        for _ in range(10):
            t1 = time.monotonic()
            r_outcome, _text, _ms = query(session, f"{prefix}/cmd/reset", b"{}", timeout)
            if r_outcome == "ok" and watch.wait_state("running", t1, 2.0) is not None:
                reset_ok = True
                break
            time.sleep(0.05)
    return Estop(outcome, text, rnd(reply_ms), rnd(latency), reset_ok)


def estops(
    session: Any, watch: Watch, robot: str, start: float, length: float, every: float,
    timeout: float,
) -> list[Estop]:  # fmt: skip
    """An e-stop at ``start + (i + 0.5) * every`` for each whole ``every`` in ``length``."""
    out: list[Estop] = []
    for i in range(max(1, int(length / every))):
        due = start + (i + 0.5) * every
        now = time.monotonic()
        if now > due + every / 2:  # the previous one overran its slot: skip this one
            continue
        if due > now:
            time.sleep(due - now)
        out.append(estop_once(session, watch, robot, timeout))
    return out


def window(watch: Watch, t0: float, t1: float) -> dict[str, Any]:
    """Loop and state figures between ``t0`` and ``t1`` (arrival times)."""
    h = [(t, obj) for t, obj in watch.health if t0 <= t <= t1]
    joints = sum(1 for t in watch.joints if t0 <= t <= t1)
    out: dict[str, Any] = {
        "state_rate_hz": joints / (t1 - t0) if t1 > t0 else None,
        "health_samples": len(h),
        "loop_hz": None,
        "deadline_hit_fraction": None,
        "cycles": None,
        "overruns": None,
        "max_cycle_ms_first": None,
        "max_cycle_ms_last": None,
    }
    if len(h) >= 2:
        (ta, a), (tb, b) = h[0], h[-1]
        cycles = b["loop"]["cycles"] - a["loop"]["cycles"]
        overruns = b["loop"]["overruns"] - a["loop"]["overruns"]
        out.update(
            loop_hz=cycles / (tb - ta),
            cycles=cycles,
            overruns=overruns,
            deadline_hit_fraction=1.0 - overruns / cycles if cycles else None,
            max_cycle_ms_first=a["loop"]["max_cycle_ms"],
            max_cycle_ms_last=b["loop"]["max_cycle_ms"],
        )
    return out


def cpu_seconds(pid: int) -> float:
    """User + system CPU of a process so far (s), from /proc."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return math.nan
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def estop_summary(items: list[Estop]) -> dict[str, Any]:
    lat = sorted(e.latency_ms for e in items if e.latency_ms is not None)
    return {
        "sent": len(items),
        "refused": sum(e.refused for e in items),
        "not_seen": sum(e.latency_ms is None for e in items),
        "reset_failed": sum(not e.reset_ok for e in items),
        "refusals": Counter(f"{e.outcome}: {e.text}" for e in items if e.refused).most_common(),
        "p50": rnd(percentile(lat, 0.5)),
        "p99": rnd(percentile(lat, 0.99)),
        "max": rnd(lat[-1] if lat else None),
        "latencies_ms": lat,
        "reply_ms_max": rnd(max((e.reply_ms or 0.0 for e in items), default=None)),
    }


def source_info(source: Path, env: dict[str, str]) -> tuple[str, str, bool]:
    """The hubotd the daemon imports (same cwd and env), the tree's commit and whether the
    tree's code differs from it."""
    imported = subprocess.run(
        [sys.executable, "-c", "import hubotd; print(hubotd.__file__)"],
        cwd=source, env=env, capture_output=True, text=True, check=True, timeout=60,
    ).stdout.strip()  # fmt: skip
    try:
        commit = subprocess.run(
            ["git", "-C", str(source), "rev-parse", "--short", "HEAD"],
            capture_output=True, text=True, check=True, timeout=30,
        ).stdout.strip()  # fmt: skip
        dirty = bool(
            subprocess.run(
                ["git", "-C", str(source), "status", "--porcelain", "--", "hubotd", "protocol",
                 "drivers", "knowledge", "sim_backend", "config"],
                capture_output=True, text=True, check=True, timeout=30,
            ).stdout.strip()
        )  # fmt: skip
    except (OSError, subprocess.CalledProcessError):
        commit, dirty = "unknown", True
    return imported, commit, dirty


def write_config(
    source: Path,
    tmp: Path,
    rate_hz: float,
    endpoints: Path | None = None,
    rt_priority: int = 0,
    name: str = "sim.toml",
) -> Path:
    """config/sim.toml (or the shipped configuration ``name``) at ``rate_hz``; with
    ``endpoints``, its buses on a ``hubotd twin``; with ``rt_priority``, the control loop's
    thread at that SCHED_FIFO priority."""
    text = (source / "config" / name).read_text()
    text, n = re.subn(r"(?m)^rate_hz\s*=.*$", f"rate_hz = {rate_hz:g}", text, count=1)
    if rt_priority:  # a tree from before the key has no line for it: one is added
        line = f"realtime_priority = {rt_priority}"
        text, k = re.subn(r"(?m)^realtime_priority\s*=.*$", line, text, count=1)
        if k == 0:
            text = re.sub(r"(?m)^rate_hz\s*=.*$", f"\\g<0>\n{line}", text, count=1)
    if n != 1:
        raise SystemExit(f"{source}/config/{name}: no control.rate_hz line to set")
    if endpoints is not None:
        text = text.replace('port = "twin"', f'endpoints_file = "{endpoints}"')
        text = text.replace('interface = "twin"', f'endpoints_file = "{endpoints}"')
    path = tmp / name
    path.write_text(text)
    return path


def twin_realtime(pid: int, priority: int) -> None:
    """Every thread of the twin process at SCHED_FIFO ``priority``: hardware answers whatever the
    host's load, and a twin that waits for the CPU behind the flood would measure itself, not
    the daemon. Needs root (or RLIMIT_RTPRIO)."""
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            os.sched_setscheduler(int(task.name), os.SCHED_FIFO, os.sched_param(priority))
        except OSError as exc:
            raise SystemExit(f"--twin-realtime {priority}: {exc}") from None


def stop_daemon(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is not None:
        return
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(20)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(10)


def attach(
    endpoint: str,
    prefix: str,
    proc: subprocess.Popen[bytes],
    log_path: Path,
    watch: Watch,
    subs: list[Any],
    health_wait_s: float,
) -> Any:
    """A loopback client session on a daemon just started: retried until it opens (60 s, or
    the daemon exits), ``watch`` subscribed to state/mode, joints and health (appended to
    ``subs``), the daemon seen running and put in manual mode. Exits with its log otherwise."""
    session: Any = None
    deadline = time.monotonic() + 60
    while session is None:
        try:
            session = zenoh.open(loopback_config("client", connect=[endpoint]))
        except zenoh.ZError:
            if time.monotonic() > deadline or proc.poll() is not None:
                raise SystemExit(log_path.read_text()) from None
            time.sleep(0.2)
    subs.append(session.declare_subscriber(f"{prefix}/state/mode", watch.on_mode))
    subs.append(session.declare_subscriber(f"{prefix}/state/joints", watch.on_joints))
    subs.append(session.declare_subscriber(f"{prefix}/state/health", watch.on_health))
    first = watch.wait_health(health_wait_s)
    if first is None or first.get("state") != "running":
        raise SystemExit(f"daemon not running: {first}\n{log_path.read_text()}")
    outcome, text, _ms = query(session, f"{prefix}/cmd/mode", b'{"mode":"manual"}', 3.0)
    if outcome != "ok":
        raise SystemExit(f"cmd/mode manual: {outcome} {text}")
    return session


@dataclass
class Run:
    """What one run recorded, for :func:`report`."""

    watch: Watch
    quiet: list[Estop]
    flooded: list[Estop]
    base: tuple[float, float]  # the quiet window (monotonic)
    flood: tuple[float, float]
    cpu_base: float  # the daemon's CPU seconds in each window
    cpu_flood: float
    workers: list[dict[str, Any]]
    log_text: str
    imported: str
    commit: str
    dirty: bool
    loadavg_end: tuple[float, float, float]


def run(args: argparse.Namespace, source: Path) -> Run:
    """Daemon, flood processes, e-stops; every process stopped on the way out."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    prefix = f"hubot/{ROBOT}"
    ctx = mp.get_context("spawn")  # never fork a process that has a Zenoh session
    workers: list[Any] = []
    stop, go, start_at, results = ctx.Event(), ctx.Event(), ctx.Value("d", 0.0), ctx.Queue()
    outs: list[dict[str, Any]] = []

    def collect(until: float, want: str, n: int) -> None:
        """Read ``results`` until ``n`` messages of kind ``want`` came (results kept)."""
        got = 0
        while got < n:
            try:
                kind, payload = results.get(timeout=max(0.1, until - time.monotonic()))
            except queue.Empty:
                raise SystemExit(f"the flood processes sent {got} of {n} {want!r}") from None
            if kind == "result":
                outs.append(payload)
                if "failed" in payload:
                    raise SystemExit(f"flood process failed: {payload['failed']}")
            got += kind == want

    with tempfile.TemporaryDirectory(prefix="api-flood-") as tmp_name:
        tmp = Path(tmp_name)
        env = {**os.environ, "PYTHONPATH": str(source), "XDG_STATE_HOME": str(tmp)}
        imported, commit, dirty = source_info(source, env)
        twin: subprocess.Popen[bytes] | None = None
        where = ["--sim"]
        endpoints = None
        if args.twin == "process":  # the robot's case: the twin is not in the daemon's process
            endpoints = tmp / "endpoints.json"
            with (tmp / "twin.log").open("w") as log:
                twin = subprocess.Popen(
                    [sys.executable, "-m", "hubotd.cli", "twin", "--link", "pty",
                     "--endpoints", str(endpoints), "--camera-fps", "0"],
                    stdout=log, stderr=subprocess.STDOUT, cwd=source, env=env,
                    start_new_session=True,
                )  # fmt: skip
            deadline = time.monotonic() + 60
            while not endpoints.exists():
                if time.monotonic() > deadline or twin.poll() is not None:
                    stop_daemon(twin)
                    raise SystemExit((tmp / "twin.log").read_text())
                time.sleep(0.05)
            if args.twin_realtime:
                twin_realtime(twin.pid, args.twin_realtime)
            where = []
        config = write_config(source, tmp, args.rate_hz, endpoints, args.realtime_priority)
        log_path = tmp / "daemon.log"
        with log_path.open("w") as log:
            proc = subprocess.Popen(
                [sys.executable, "-m", "hubotd.cli", "run", *where, "--config", str(config),
                 "--robot-id", ROBOT, "--zenoh-listen", endpoint, "--db", str(tmp / "k.db")],
                stdout=log, stderr=subprocess.STDOUT, cwd=source, env=env,
                start_new_session=True,  # Ctrl-C reaches us; we stop the daemon ourselves
            )  # fmt: skip
        session: Any = None
        subs: list[Any] = []
        watch = Watch()
        try:
            session = attach(endpoint, prefix, proc, log_path, watch, subs, health_wait_s=30.0)
            for i in range(args.procs):
                w = ctx.Process(
                    target=flood_worker,
                    args=(i, endpoint, ROBOT, args.rate / args.procs, i / args.rate,
                          args.duration, args.query_timeout, start_at, go, stop, results),
                    name=f"flood-{i}",
                )  # fmt: skip
                w.start()
                workers.append(w)
            collect(time.monotonic() + 60, "ready", args.procs)
            time.sleep(1.0)  # the flood processes' start-up off the CPU

            cpu0, base0 = cpu_seconds(proc.pid), time.monotonic()
            quiet = estops(
                session, watch, ROBOT, base0, args.baseline, args.estop_every, args.estop_timeout
            )
            while time.monotonic() < base0 + args.baseline:
                time.sleep(0.01)
            cpu1, base1 = cpu_seconds(proc.pid), time.monotonic()

            flood0 = base1 + 0.3
            flood1 = flood0 + args.duration
            start_at.value = flood0
            go.set()
            time.sleep(max(0.0, flood0 - time.monotonic()))
            cpu2 = cpu_seconds(proc.pid)
            flooded = estops(
                session, watch, ROBOT, flood0, args.duration, args.estop_every, args.estop_timeout
            )
            while time.monotonic() < flood1:
                time.sleep(0.01)
            cpu3 = cpu_seconds(proc.pid)
            collect(time.monotonic() + args.query_timeout + 30.0, "result", args.procs)
            loadavg_end = os.getloadavg()
        finally:
            stop.set()
            go.set()  # a flood process still waiting for the start returns
            for w in workers:
                w.join(10)
                if w.is_alive():
                    w.terminate()
                    w.join(5)
            for sub in subs:
                sub.undeclare()
            if session is not None:
                session.close()
            stop_daemon(proc)
            if twin is not None:
                stop_daemon(twin)
        log_text = log_path.read_text()
    return Run(
        watch, quiet, flooded, (base0, base1), (flood0, flood1), cpu1 - cpu0, cpu3 - cpu2, outs,
        log_text, imported, commit, dirty, loadavg_end,
    )  # fmt: skip


def report(args: argparse.Namespace, r: Run, source: Path, loadavg: Sequence[float]) -> None:
    """The table, then the JSON line."""
    before = window(r.watch, *r.base)
    during = window(r.watch, *r.flood)
    q = estop_summary(r.quiet)
    f = estop_summary(r.flooded)
    kinds: dict[str, dict[str, Any]] = {}
    for name in KINDS:
        parts = [w["kinds"][name] for w in r.workers]
        errors: Counter[str] = Counter()
        for p in parts:
            errors.update(dict(p["errors"]))
        rtt = sorted(x for p in parts for x in p["rtt_ms"])
        kinds[name] = {
            "sent": sum(p["sent"] for p in parts),
            "ok": sum(p["ok"] for p in parts),
            "error": sum(p["error"] for p in parts),
            "no_reply": sum(p["no_reply"] for p in parts),
            "errors": errors.most_common(4),
            "rtt_ms_p50": rnd(percentile(rtt, 0.5)),
            "rtt_ms_p99": rnd(percentile(rtt, 0.99)),
            "rtt_ms_max": rnd(rtt[-1] if rtt else None),
        }
    sent = sum(w["sent"] for w in r.workers)
    achieved = sent / args.duration
    flood_cpu = sum(w["cpu_s"] for w in r.workers) / args.duration
    period_ms = 1e3 / args.rate_hz
    max_first, max_last = during["max_cycle_ms_first"], during["max_cycle_ms_last"]
    rose = max_first is not None and max_last is not None and max_last > max_first
    goal_p99 = 2 * period_ms
    lines = r.log_text.splitlines()
    out: dict[str, Any] = {
        "deadline_hit_fraction": rnd(during["deadline_hit_fraction"], 5),
        "deadline_hit_fraction_before": rnd(before["deadline_hit_fraction"], 5),
        "overruns_during": during["overruns"],
        "cycles_during": during["cycles"],
        "estop_sent": f["sent"],
        "estop_refused": f["refused"],
        "estop_not_seen": f["not_seen"],
        "estop_refusals": f["refusals"],
        "estop_latency_ms_p50": f["p50"],
        "estop_latency_ms_p99": f["p99"],
        "estop_latency_ms_max": f["max"],
        "estop_latency_periods_p99": rnd(f["p99"] / period_ms if f["p99"] is not None else None),
        "estop_reply_ms_max": f["reply_ms_max"],
        "estop_reset_failed": f["reset_failed"] + q["reset_failed"],
        "estop_latencies_ms": f["latencies_ms"],
        "estop_sent_quiet": q["sent"],
        "estop_refused_quiet": q["refused"],
        "estop_latency_ms_p50_quiet": q["p50"],
        "estop_latency_ms_max_quiet": q["max"],
        "state_rate_hz_before": rnd(before["state_rate_hz"], 2),
        "state_rate_hz_during": rnd(during["state_rate_hz"], 2),
        "state_rate_ratio": rnd(during["state_rate_hz"] / before["state_rate_hz"], 4)
        if before["state_rate_hz"]
        else None,
        "loop_target_hz": args.rate_hz,
        "loop_hz_before": rnd(before["loop_hz"], 2),
        "loop_hz_during": rnd(during["loop_hz"], 2),
        "loop_hz_ratio": rnd(during["loop_hz"] / before["loop_hz"], 4)
        if before["loop_hz"] and during["loop_hz"]
        else None,
        # max_cycle_ms is the daemon's maximum since its start: the flood's own only if it rose.
        "max_cycle_ms_during": max_last if rose else max_first,
        "max_cycle_ms_during_is_upper_bound": not rose,
        "max_cycle_ms_before": before["max_cycle_ms_last"],
        "flood_rate_achieved": round(achieved, 1),
        "target_rate_hz": args.rate,
        "flood_rate_ratio": round(achieved / args.rate, 4),
        "flood_sent": sent,
        "flood_skipped_behind_schedule": sum(w["skipped"] for w in r.workers),
        "flood_unfinished": sum(w["unfinished"] for w in r.workers),
        "flood_ok": sum(k["ok"] for k in kinds.values()),
        "flood_error": sum(k["error"] for k in kinds.values()),
        "flood_no_reply": sum(k["no_reply"] for k in kinds.values()),
        "flood": kinds,
        "flood_procs": args.procs,
        "flood_cpu_cores": round(flood_cpu, 3),
        "daemon_cpu_cores_before": rnd(r.cpu_base / (r.base[1] - r.base[0])),
        "daemon_cpu_cores_during": rnd(r.cpu_flood / args.duration),
        "daemon_log_warnings": sum(line.startswith("WARNING") for line in lines),
        "daemon_log_errors": sum(line.startswith("ERROR") for line in lines),
        "daemon_log_ignored_commands": r.log_text.count("ignored: estopped"),
        "duration_s": args.duration,
        "baseline_s": args.baseline,
        "source": str(source),
        "twin": args.twin,
        "realtime_priority": args.realtime_priority,
        "twin_realtime": args.twin_realtime,
        "source_commit": r.commit,
        "source_dirty": r.dirty,
        "daemon_hubotd_file": r.imported,
        "cpus": os.cpu_count(),
        "loadavg_at_start": [round(x, 2) for x in loadavg],
        "loadavg_at_end": [round(x, 2) for x in r.loadavg_end],
        "goal_estop_refused": 0,
        "goal_estop_latency_ms_p99": goal_p99,
        "goal_deadline_hit_fraction": 0.99,
    }

    def fmt(x: Any, unit: str = "") -> str:
        return "-" if x is None else f"{x}{unit}"

    rows = [
        ("e-stops refused / sent", f"{q['refused']}/{q['sent']}", f"{f['refused']}/{f['sent']}",
         "0 refused"),
        ("e-stop latency p50", fmt(q["p50"], " ms"), fmt(f["p50"], " ms"), ""),
        ("e-stop latency p99", fmt(q["p99"], " ms"), fmt(f["p99"], " ms"),
         f"<= {goal_p99:g} ms (2 periods)"),
        ("e-stop latency max", fmt(q["max"], " ms"), fmt(f["max"], " ms"), ""),
        ("deadline-hit fraction", fmt(out["deadline_hit_fraction_before"]),
         fmt(out["deadline_hit_fraction"]), ">= 0.99"),
        ("overruns / cycles", f"{before['overruns']}/{before['cycles']}",
         f"{during['overruns']}/{during['cycles']}", ""),
        ("loop rate", fmt(out["loop_hz_before"], " Hz"), fmt(out["loop_hz_during"], " Hz"),
         f"{args.rate_hz:g} Hz"),
        ("max cycle since start", fmt(out["max_cycle_ms_before"], " ms"),
         ("<= " if not rose else "") + fmt(out["max_cycle_ms_during"], " ms"), ""),
        ("state/joints received", fmt(out["state_rate_hz_before"], " Hz"),
         fmt(out["state_rate_hz_during"], " Hz"), ""),
        ("daemon CPU", fmt(out["daemon_cpu_cores_before"], " cores"),
         fmt(out["daemon_cpu_cores_during"], " cores"), ""),
        ("flood queries/s", "0", f"{achieved:.0f} of {args.rate:g}", ""),
    ]  # fmt: skip
    print(
        f"daemon {r.commit}{' (dirty)' if r.dirty else ''} from {r.imported}, "
        f"loop {args.rate_hz:g} Hz; load average at start {out['loadavg_at_start']} "
        f"on {os.cpu_count()} CPUs"
    )
    print(f"{'':26} {'quiet':>14} {'flood':>18}  goal")
    for name, a, b, goal in rows:
        print(f"{name:26} {a:>14} {b:>18}  {goal}")
    for name, k in kinds.items():
        print(
            f"flood {name}: sent {k['sent']}, ok {k['ok']}, error {k['error']}, "
            f"no reply {k['no_reply']}; reply p50 {k['rtt_ms_p50']} ms, p99 {k['rtt_ms_p99']} ms"
        )
        for text, n in k["errors"]:
            print(f"    {n:6} x {text[:100]}")
    for text, n in f["refusals"]:
        print(f"refused e-stop {n} x {text}")
    print(f"flood processes: {args.procs}, {flood_cpu:.2f} cores in all")
    print(json.dumps(out))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rate", type=float, default=2000.0, help="flood queries/s, all kinds")
    parser.add_argument("--duration", type=float, default=20.0, help="flood length, s")
    parser.add_argument("--rate-hz", type=float, default=100.0, help="the daemon's loop rate")
    parser.add_argument("--quick", action="store_true", help="a 5 s flood, a 3 s baseline")
    parser.add_argument("--baseline", type=float, default=5.0, help="quiet baseline, s")
    parser.add_argument("--procs", type=int, default=2, help="flood processes")
    parser.add_argument("--estop-every", type=float, default=1.0, help="s between e-stops")
    parser.add_argument("--estop-timeout", type=float, default=1.0, help="e-stop reply timeout")
    parser.add_argument("--query-timeout", type=float, default=2.0, help="flood reply timeout")
    parser.add_argument(
        "--source", type=Path, default=REPO, help="the tree whose daemon runs (default: this one)"
    )
    parser.add_argument(
        "--realtime-priority",
        type=int,
        default=0,
        metavar="P",
        help="[control] realtime_priority of the daemon: its loop's thread at SCHED_FIFO P "
        "(needs CAP_SYS_NICE; default 0, the normal scheduler)",
    )
    parser.add_argument(
        "--twin-realtime",
        type=int,
        default=0,
        metavar="P",
        help="with --twin process: every thread of the twin at SCHED_FIFO P (a twin as "
        "responsive as hardware whatever the flood; needs root)",
    )
    parser.add_argument(
        "--twin",
        choices=("in-process", "process"),
        default="in-process",
        help="where the emulated robot runs: in the daemon (hubotd run --sim, default) or in a "
        "hubotd twin process of its own on ptys (the robot's case: the daemon's process holds "
        "only what it holds on hardware)",
    )
    args = parser.parse_args()
    if args.quick:
        args.duration, args.baseline = 5.0, 3.0
    if min(args.rate, args.duration, args.estop_every, args.rate_hz) <= 0 or args.procs < 1:
        parser.error("--rate, --duration, --estop-every and --rate-hz > 0, --procs >= 1")
    if args.baseline < 2:
        parser.error("--baseline >= 2 s: the loop's figures need two 1 Hz health samples")
    # SIGTERM unwinds like Ctrl-C, through the finally blocks that stop every process.
    signal.signal(signal.SIGTERM, lambda _sig, _frame: sys.exit(143))
    loadavg = os.getloadavg()
    source = args.source.resolve()
    report(args, run(args, source), source, loadavg)


if __name__ == "__main__":
    main()
