"""Session recording: what it costs the control loop, what it writes, what it drops.

Three measurements, each against a baseline in the same run:

- **CPU per cycle** (``cpu_ratio``, the goal is <= 1.2, printed beside it): the whole robot on
  the in-process lockstep twin (``physics="none"``, in-memory links, the real Dynamixel and
  ODrive drivers, as ``hubotd run --sim`` builds it from ``config/sim.toml``), a real
  :class:`~hubotd.api.server.ZenohApi` on a loopback peer session publishing every cycle, and
  the loop cycled by this thread at 100 Hz (``FixedRateTimer``) for ``--cycles`` cycles while
  the arms go back and forth and the base turns. Recording on, the recorder is attached exactly
  as ``hubotd run --record`` does (``_start_recorder``: a tap on every bus, ``on_command``, the
  API's ``recorder``, raw traffic and candump on). The figure is ``time.thread_time()`` of the
  cycling thread per cycle, the median over ``--rounds`` rounds that alternate off / on; the
  baseline is the same rounds with recording off. The writer thread's own CPU (from its
  pthread CPU clock, the queue drained) is reported apart as ``writer_cpu_per_cycle_us``: it can
  run on the other core, but it holds the GIL while it encodes, so ``writer_share_of_period``
  (its CPU ÷ the 10 ms period) is the share of each period the loop's thread could be kept
  waiting. The in-process twin's emulators run on threads of their own, outside both figures.
- **Size** (``mb_per_minute``): the bytes of a recording-on round's files (the MCAP files and
  the candump logs, 10^6 bytes) ÷ the simulated minutes of its cycles (``--cycles`` / 100 Hz),
  the median over the rounds; ``mcap_mb_per_minute`` is the MCAP files alone, and the table
  shows each channel's messages and JSON bytes before compression. ``state/health`` and
  ``state/mode`` are timed by the wall clock, which here is the simulated one (the loop is
  paced at 100 Hz), so the mix is a real session's.
- **Drops under a query flood** (``flood_dropped``): a real ``hubotd run --sim --record DIR``
  process on a free loopback port (``config/sim.toml``, its own database), flooded with
  ``cmd/joints`` and ``eval`` at ``--flood-rate`` queries/s by ``--procs`` processes, the flood
  of ``benchmarks/api_flood.py`` (its functions, reused). After the flood the daemon is stopped
  with SIGINT (it parks, closes its recorder), and the files are read back: the per-channel
  counts, and the recorder's ``stats`` from the last ``state/health`` message in the file (1 Hz,
  so it covers all but the last second of the session). The baseline is the same daemon's
  quiet period before the flood (``flood_dropped_before``, from the ``state/health`` samples
  this process received). Queries refused by the rate limit are not recorded (the daemon's
  ``refused`` counts them); ``flood_recorded`` against ``flood_answered`` checks that every
  other one is. The same daemon and flood without ``--record``, first in the same run, gives
  the loop's rate under the flood not recording (``*_not_recording``): in ``--sim`` the twin's
  emulators share the daemon's GIL, so the loop misses deadlines under a flood anyway
  (docs/design.md, "The control loop shares its process").

Nothing passes or fails. Every figure depends on what else runs on the cores: read
``loadavg_at_start`` first.

The last line is a JSON object with at least ``cpu_ratio``, ``cpu_per_cycle_us_off``,
``cpu_per_cycle_us_on``, ``writer_cpu_per_cycle_us``, ``mb_per_minute``, ``flood_dropped``,
``flood_channels`` and ``loadavg_at_start``.
"""

# ruff: noqa: E402 - the sys.path fix below has to run before the project imports
from __future__ import annotations

import sys
from pathlib import Path

# Run as a script, this file's folder is first on sys.path, and benchmarks/protocol.py would
# shadow the ``protocol`` package; the repository's root (last) makes ``benchmarks.api_flood``
# importable here and in the flood's spawned processes.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]
if str(_HERE.parent) not in sys.path:
    sys.path.append(str(_HERE.parent))

import argparse
import json
import math
import multiprocessing as mp
import os
import queue
import signal
import socket
import statistics
import subprocess
import tempfile
import threading
import time
from collections import Counter
from typing import Any

from benchmarks import api_flood
from hubotd.app import App, AppConfig, TwinOptions
from hubotd.config import load_config, sim_config_path
from hubotd.recording.reader import iter_files, read_recording
from hubotd.service.control_loop import FixedRateTimer
from hubotd.service.daemon import MoveJoints, SetTwist

# Zenoh sessions here are built by hubotd.api.session.loopback_config: multicast and gossip
# scouting off, 127.0.0.1 endpoints only (the network rule).

REPO = _HERE.parent
ROBOT = "rec"
#: The goal set for ``cpu_ratio`` in this benchmark, printed beside the figure.
GOAL_CPU_RATIO = 1.2
#: The motion the loop runs in every round: the arms between two poses, the base turning.
POSES = (
    {"r_elbow": 1.2, "l_elbow": 1.2, "r_shoulder_pitch": 0.6, "head_pan": 0.4},
    {"r_elbow": 0.2, "l_elbow": 0.2, "r_shoulder_pitch": 0.0, "head_pan": -0.4},
)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def median(values: list[float]) -> float | None:
    return statistics.median(values) if values else None


# --------------------------------------------------------------------------- in-process loop


def _writer_cpu() -> float:
    """CPU seconds of the recorder's writer thread so far (its pthread CPU clock)."""
    for t in threading.enumerate():
        if t.name == "recorder" and t.ident is not None:
            return time.clock_gettime(time.pthread_getcpuclockid(t.ident))
    return math.nan


def loop_round(recording: bool, cycles: int, directory: Path) -> dict[str, Any]:
    """``cycles`` paced cycles of the whole twin with the API publishing, recording or not."""
    path = sim_config_path()
    config = load_config(path)
    if recording:
        config = config.override(record=directory)
    rate = config.control.rate_hz
    config = config.override(zenoh_listen=[f"tcp/127.0.0.1:{free_port()}"])
    out: dict[str, Any] = {"recording": recording}
    # The daemon as ``hubotd run --sim`` builds it (without the systemd watchdog), on the twin
    # without physics: the figure is the recorder's cost, not PyBullet's.
    with App(AppConfig(config, source=path, twin=TwinOptions(physics="none"))) as app:
        daemon = app.daemon_
        recorder = app.recorder  # None when not recording
        app.start_buses()
        api = app.open_api()
        api.start()
        daemon.on_cycle = api.publish
        timer = FixedRateTimer(rate)
        daemon.timer = timer
        writer0 = _writer_cpu() if recording else 0.0
        cpu = 0.0
        for k in range(cycles):
            if k % 150 == 0:
                daemon.submit(MoveJoints((POSES[(k // 150) % 2],)))
            if k % 400 == 0:
                daemon.submit(SetTwist(0.0, 0.4 if (k // 400) % 2 == 0 else -0.4))
            c0 = time.thread_time()
            daemon.cycle()
            cpu += time.thread_time() - c0
            timer.wait()
        stats = timer.stats
        out.update(
            cpu_per_cycle_us=1e6 * cpu / cycles,
            rate_hz=stats.rate_hz(time.monotonic()),
            overrun_fraction=stats.overrun_fraction(),
            state=daemon.state.value,
        )
        if recorder is not None:
            deadline = time.monotonic() + 60
            while recorder.stats()["queued"] and time.monotonic() < deadline:
                time.sleep(0.01)
            out["writer_cpu_per_cycle_us"] = 1e6 * (_writer_cpu() - writer0) / cycles
    if recorder is not None:
        out["stats"] = recorder.stats()
        out.update(files_summary(directory))
        out["sim_minutes"] = cycles / rate / 60.0
    return out


def files_summary(directory: Path) -> dict[str, Any]:
    """Bytes of a recording directory's files, and each channel's messages and JSON bytes."""
    mcap = sum(p.stat().st_size for p in directory.glob("*.mcap"))
    logs = sum(p.stat().st_size for p in directory.glob("*.log"))
    counts: Counter[str] = Counter()
    json_bytes: Counter[str] = Counter()
    truncated = 0
    for p in iter_files(directory):
        rec = read_recording(p)
        truncated += rec.truncated
        for m in rec.messages:
            counts[m.topic] += 1
            json_bytes[m.topic] += len(m.data)
    return {
        "mcap_bytes": mcap,
        "candump_bytes": logs,
        "files": len(list(directory.glob("*.mcap"))),
        "truncated_files": truncated,
        "channels": dict(sorted(counts.items())),
        "json_bytes": dict(sorted(json_bytes.items())),
    }


# --------------------------------------------------------------------------- the flood


def last_health(directory: Path) -> dict[str, Any] | None:
    """The last ``state/health`` message of the recording's files."""
    found = None
    for p in iter_files(directory):
        for m in read_recording(p).of("state/health"):
            found = m.json()
    return found


def flood_session(args: argparse.Namespace, tmp: Path, record: bool) -> dict[str, Any]:
    """A ``hubotd run --sim`` daemon (``--record`` into ``tmp/rec`` when ``record``), a quiet
    period, the flood, SIGINT, then what the files say."""
    tmp.mkdir(parents=True, exist_ok=True)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    prefix = f"hubot/{ROBOT}"
    rec_dir = tmp / "rec"
    config = api_flood.write_config(REPO, tmp, 100.0)
    env = {**os.environ, "XDG_STATE_HOME": str(tmp)}
    ctx = mp.get_context("spawn")  # never fork a process that has a Zenoh session
    stop, go, start_at, results = ctx.Event(), ctx.Event(), ctx.Value("d", 0.0), ctx.Queue()
    workers: list[Any] = []
    outs: list[dict[str, Any]] = []

    def collect(until: float, want: str, n: int) -> None:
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

    log_path = tmp / "daemon.log"
    with log_path.open("w") as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", "hubotd.cli", "run", "--sim", "--config", str(config),
             "--robot-id", ROBOT, "--zenoh-listen", endpoint, "--db", str(tmp / "k.db"),
             *(["--record", str(rec_dir)] if record else [])],
            stdout=log, stderr=subprocess.STDOUT, cwd=REPO, env=env,
            start_new_session=True,  # Ctrl-C reaches us; we stop the daemon ourselves
        )  # fmt: skip
    session: Any = None
    subs: list[Any] = []
    watch = api_flood.Watch()
    exit_code: int | None = None
    try:
        session = api_flood.attach(endpoint, prefix, proc, log_path, watch, subs, 60.0)
        for i in range(args.procs):
            w = ctx.Process(
                target=api_flood.flood_worker,
                args=(i, endpoint, ROBOT, args.flood_rate / args.procs, i / args.flood_rate,
                      args.flood_duration, 2.0, start_at, go, stop, results),
                name=f"flood-{i}",
            )  # fmt: skip
            w.start()
            workers.append(w)
        collect(time.monotonic() + 60, "ready", args.procs)
        time.sleep(1.0)  # the flood processes' start-up off the CPU
        base0 = time.monotonic()
        time.sleep(args.flood_baseline)
        base1 = time.monotonic()
        flood0 = base1 + 0.3
        flood1 = flood0 + args.flood_duration
        start_at.value = flood0
        go.set()
        time.sleep(max(0.0, flood1 - time.monotonic()))
        collect(time.monotonic() + 40.0, "result", args.procs)
        time.sleep(1.5)  # a health sample after the flood, in the file too
    finally:
        stop.set()
        go.set()
        for w in workers:
            w.join(10)
            if w.is_alive():
                w.terminate()
                w.join(5)
        for sub in subs:
            sub.undeclare()
        if session is not None:
            session.close()
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)  # parks, stops, closes the recorder last
            try:
                exit_code = proc.wait(60)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(10)
        else:
            exit_code = proc.returncode

    before = api_flood.window(watch, base0, base1)
    during = api_flood.window(watch, flood0, flood1)
    quiet = [h for t, h in watch.health if base0 <= t <= base1 and "recording" in h]
    summary = files_summary(rec_dir) if rec_dir.exists() else {"channels": {}}
    health = last_health(rec_dir) if rec_dir.exists() else None
    stats = (health or {}).get("recording") or {}
    answered: dict[str, int] = {}
    sent: dict[str, int] = {}
    for name in api_flood.KINDS:
        parts = [w["kinds"][name] for w in outs]
        sent[name] = sum(p["sent"] for p in parts)
        # What the daemon decoded and answered (ok or its error), not what the rate limit or
        # Zenoh refused: only the six commonest error texts are kept per process.
        answered[name] = sum(
            p["ok"] + sum(n for text, n in p["errors"] if "rate limit" not in text) for p in parts
        )
    achieved = sum(w["sent"] for w in outs) / args.flood_duration
    return {
        "flood_dropped": stats.get("dropped"),
        "flood_dropped_before": quiet[-1]["recording"]["dropped"] if quiet else None,
        "flood_recorder_stats": stats,
        "flood_channels": summary["channels"],
        "flood_files": summary.get("files"),
        "flood_truncated_files": summary.get("truncated_files"),
        "flood_mcap_bytes": summary.get("mcap_bytes"),
        "flood_sent": sent,
        "flood_answered": answered,
        "flood_recorded": {k: summary["channels"].get(k, 0) for k in api_flood.KINDS},
        "flood_refused_by_rate_limit": (health or {}).get("refused"),
        "flood_rate_achieved": round(achieved, 1),
        "flood_target_rate": args.flood_rate,
        "flood_duration_s": args.flood_duration,
        "flood_loop_hz_before": api_flood.rnd(before["loop_hz"], 2),
        "flood_loop_hz_during": api_flood.rnd(during["loop_hz"], 2),
        "flood_deadline_hit_fraction_before": api_flood.rnd(before["deadline_hit_fraction"], 5),
        "flood_deadline_hit_fraction_during": api_flood.rnd(during["deadline_hit_fraction"], 5),
        "flood_daemon_exit_code": exit_code,
        "flood_daemon_log_errors": sum(
            line.startswith("ERROR") for line in log_path.read_text().splitlines()
        ),
    }


# --------------------------------------------------------------------------- report


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=3000, help="cycles per round (100 Hz)")
    parser.add_argument("--rounds", type=int, default=3, help="off/on rounds (medians)")
    parser.add_argument("--flood-rate", type=float, default=2000.0, help="flood queries/s")
    parser.add_argument("--flood-duration", type=float, default=20.0, help="flood length, s")
    parser.add_argument("--flood-baseline", type=float, default=5.0, help="quiet period, s")
    parser.add_argument("--procs", type=int, default=2, help="flood processes")
    parser.add_argument("--no-flood", action="store_true", help="skip the flood part")
    parser.add_argument(
        "--quick", action="store_true", help="1,000 cycles, 2 rounds, a 5 s flood (< 2 min)"
    )
    args = parser.parse_args()
    if args.quick:
        args.cycles, args.rounds = 1000, 2
        args.flood_duration, args.flood_baseline = 5.0, 3.0
    if args.cycles < 100 or args.rounds < 1 or args.procs < 1:
        parser.error("--cycles >= 100, --rounds >= 1, --procs >= 1")
    if args.flood_baseline < 2:
        parser.error("--flood-baseline >= 2 s: the loop's figures need two 1 Hz health samples")
    # SIGTERM unwinds like Ctrl-C, through the finally blocks that stop every process.
    signal.signal(signal.SIGTERM, lambda _sig, _frame: sys.exit(143))
    loadavg = os.getloadavg()
    rounds: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="bench-recording-") as tmp_name:
        tmp = Path(tmp_name)
        for r in range(args.rounds):
            for recording in (False, True):
                result = loop_round(recording, args.cycles, tmp / f"round-{r}")
                rounds.append(result)
                print(
                    f"round {r + 1} recording {'on ' if recording else 'off'}: "
                    f"{result['cpu_per_cycle_us']:.0f} µs CPU per cycle, "
                    f"{result['rate_hz']:.1f} Hz, overruns {result['overrun_fraction']:.2%}",
                    flush=True,
                )
        flood: dict[str, Any] = {}
        if not args.no_flood:
            # The baseline first: the same daemon and flood, not recording.
            plain = flood_session(args, tmp / "flood-plain", record=False)
            flood = flood_session(args, tmp / "flood-rec", record=True)
            for key in ("loop_hz_during", "deadline_hit_fraction_during", "rate_achieved"):
                flood[f"flood_{key}_not_recording"] = plain[f"flood_{key}"]
    off = [x for x in rounds if not x["recording"]]
    on = [x for x in rounds if x["recording"]]
    cpu_off = median([x["cpu_per_cycle_us"] for x in off])
    cpu_on = median([x["cpu_per_cycle_us"] for x in on])
    writer = median([x["writer_cpu_per_cycle_us"] for x in on])
    mb = median([(x["mcap_bytes"] + x["candump_bytes"]) / 1e6 / x["sim_minutes"] for x in on])
    mcap_mb = median([x["mcap_bytes"] / 1e6 / x["sim_minutes"] for x in on])
    last_on = on[-1]
    raw_json = sum(v for k, v in last_on["json_bytes"].items() if k.startswith("raw/"))
    all_json = sum(last_on["json_bytes"].values())
    out: dict[str, Any] = {
        "cpu_ratio": api_flood.rnd(cpu_on / cpu_off if cpu_on and cpu_off else None, 4),
        "goal_cpu_ratio": GOAL_CPU_RATIO,
        "cpu_per_cycle_us_off": api_flood.rnd(cpu_off, 1),
        "cpu_per_cycle_us_on": api_flood.rnd(cpu_on, 1),
        "cpu_per_cycle_us_off_rounds": [round(x["cpu_per_cycle_us"], 1) for x in off],
        "cpu_per_cycle_us_on_rounds": [round(x["cpu_per_cycle_us"], 1) for x in on],
        "cpu_added_per_cycle_us": api_flood.rnd(
            cpu_on - cpu_off if cpu_on is not None and cpu_off is not None else None, 1
        ),
        "writer_cpu_per_cycle_us": api_flood.rnd(writer, 1),
        # The writer holds the GIL while it encodes: this share of each period the loop's
        # thread cannot run Python, whatever core it is on.
        "writer_share_of_period": api_flood.rnd(
            writer / (1e6 / 100.0) if writer is not None else None, 4
        ),
        "rate_hz_off": api_flood.rnd(median([x["rate_hz"] for x in off]), 2),
        "rate_hz_on": api_flood.rnd(median([x["rate_hz"] for x in on]), 2),
        "overrun_fraction_off": api_flood.rnd(median([x["overrun_fraction"] for x in off]), 5),
        "overrun_fraction_on": api_flood.rnd(median([x["overrun_fraction"] for x in on]), 5),
        "mb_per_minute": api_flood.rnd(mb, 3),
        "mcap_mb_per_minute": api_flood.rnd(mcap_mb, 3),
        "mb_per_hour": api_flood.rnd(mb * 60 if mb is not None else None, 1),
        "json_mb_per_minute": round(all_json / 1e6 / last_on["sim_minutes"], 3),
        "raw_share_of_json": round(raw_json / all_json, 4) if all_json else None,
        "compression_ratio": round(all_json / last_on["mcap_bytes"], 2)
        if last_on["mcap_bytes"]
        else None,
        "channels_per_round": last_on["channels"],
        "dropped_in_rounds": [x["stats"]["dropped"] for x in on],
        "cycles": args.cycles,
        "rounds": args.rounds,
        **flood,
        "cpus": os.cpu_count(),
        "loadavg_at_start": [round(x, 2) for x in loadavg],
        "loadavg_at_end": [round(x, 2) for x in os.getloadavg()],
    }
    print()
    print(f"load average at start {out['loadavg_at_start']} on {os.cpu_count()} CPUs")
    rows = [
        ("loop CPU per cycle, median", out["cpu_per_cycle_us_off"],
         out["cpu_per_cycle_us_on"], f"ratio {out['cpu_ratio']} (goal <= {GOAL_CPU_RATIO})"),
        ("writer thread CPU per cycle", None, out["writer_cpu_per_cycle_us"], "another thread"),
        ("loop rate", out["rate_hz_off"], out["rate_hz_on"], "Hz"),
        ("overrun fraction", out["overrun_fraction_off"], out["overrun_fraction_on"], ""),
    ]  # fmt: skip
    print(f"{'':30} {'off':>10} {'on':>10}")
    for name, a, b, note in rows:
        print(f"{name:30} {'-' if a is None else a!s:>10} {'-' if b is None else b!s:>10}  {note}")
    print(
        f"size: {out['mb_per_minute']} MB per simulated minute ({out['mcap_mb_per_minute']} MB "
        f"of MCAP, the rest candump), {out['mb_per_hour']} MB per hour; "
        f"{out['json_mb_per_minute']} MB/min of JSON before compression, "
        f"{out['raw_share_of_json']} of it raw traffic"
    )
    for topic, n in last_on["channels"].items():
        kb = last_on["json_bytes"][topic] / 1e3
        print(f"    {topic:20} {n:8} messages {kb:10.1f} kB JSON")
    if flood:
        print(
            f"flood: {flood['flood_rate_achieved']} of {args.flood_rate:g} queries/s for "
            f"{args.flood_duration:g} s; dropped {flood['flood_dropped']} (before the flood "
            f"{flood['flood_dropped_before']})"
        )
        print(
            f"    loop {flood['flood_loop_hz_before']} Hz before, {flood['flood_loop_hz_during']} "
            f"Hz during (deadline hits {flood['flood_deadline_hit_fraction_during']}); not "
            f"recording: {flood['flood_loop_hz_during_not_recording']} Hz during (deadline hits "
            f"{flood['flood_deadline_hit_fraction_during_not_recording']})"
        )
        for name in api_flood.KINDS:
            sent, answered = flood["flood_sent"][name], flood["flood_answered"][name]
            recorded = flood["flood_recorded"][name]
            print(f"    {name}: sent {sent}, answered {answered}, recorded {recorded}")
        print(f"    channels: {flood['flood_channels']}")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
