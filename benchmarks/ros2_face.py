"""The ROS 2 face (``[ros2] enabled``): ``joint_states`` latency, and what it costs the daemon.

Two phases of the same length in one run, the face off then on: each is the whole robot as
``hubotd run --sim`` builds it from ``config/sim.toml`` (in-process lockstep twin, in-memory
links, the real Dynamixel and ODrive drivers) with a real :class:`~hubotd.api.server.ZenohApi`
on a free loopback port, its ``publish`` the loop's ``on_cycle``, and ``Daemon.run()`` on a
thread of this process at the configuration's 100 Hz (so ``state/joints`` at its default 50 Hz).
The twin runs without physics by default (``--physics``): the figures are then the face's cost
and not PyBullet's, which would only swell the denominator of the ratio. The arms go back and
forth and the base turns (the same schedule in both phases), so the samples change.

- **Latency.** A subscriber in a spawned process of its own (a plain Zenoh client session, not
  ROS 2) subscribes ``state/joints`` and the face's ``joint_states`` key (``topic_key`` of
  ``/joint_states``, checked against ``ZenohApi.ros2.keys()``) and keeps every sample's receive
  times and raw bytes; all decoding happens after the phase, outside the measured window.
  ``joint_states``: receive ``time.time_ns()`` − the JointState header stamp (``time.time_ns()``
  when the loop handed the sample over, ``Ros2Face.offer_joints``), split at the attachment's
  source timestamp (the face's thread's put) into ``handover_to_put`` and ``put_to_receive``.
  The baseline is ``state/joints`` of the same phase: receive ``time.monotonic()`` − its ``t``
  (the daemon's ``time.monotonic()``, taken just before the JSON is built and put, so it also
  holds the encoding that the header stamp, taken after the JSON's put, leaves out); the face-off
  phase gives the same figure without the face. Both clocks are system-wide on Linux, so the two
  processes read one time base. ``ros2_after_json`` pairs each ``joint_states`` sample with the
  ``state/joints`` sample of the same positions and gives the difference of their receive times,
  both read on the subscriber's monotonic clock.
- **Missed samples.** ``state/joints`` samples of the window that no ``joint_states`` sample
  matches (the face's one-sample slot overwritten before its thread published, or a sample
  lost); gaps in the attachment's sequence numbers (lost between the put and the subscriber);
  intervals between consecutive stamps longer than 1.5 publication periods, for both streams
  (the JSON's are the loop's own jitter); samples that did not decode; the face's
  ``publish_errors``.
- **CPU.** Process CPU seconds per wall second (``resource.getrusage(RUSAGE_SELF)``: the loop,
  the twin's emulators, the API's Zenoh threads and the face's thread; the subscriber's process
  is not in it) over the window, face off and on, and ``cpu_ratio`` = on ÷ off (the goal ≤ 1.10
  printed beside it); the loop thread's and the face thread's own CPU clocks apart; the loop's
  deadline-met share, overruns and rate from the differences of ``daemon.health``'s counters
  over the window.

With the face on the daemon's session is a Zenoh router (``[ros2] zenoh_mode``'s default, what
``hubotd run --ros2`` gives), with it off a peer, so ``cpu_on`` holds that difference too. The
phases run one after the other on cores shared with other work: read ``loadavg_at_start`` first.

The last line is a JSON object with at least ``joint_states_p99_ms``, ``json_state_p99_ms``,
``cpu_off``, ``cpu_on``, ``cpu_ratio``, ``deadlines_met_off``, ``deadlines_met_on`` and
``json_samples_without_joint_states``.
"""

# ruff: noqa: E402 - the sys.path fix below has to run before the project imports
from __future__ import annotations

import sys
from pathlib import Path

# Run as a script, this file's folder is first on sys.path, and benchmarks/protocol.py would
# shadow the ``protocol`` package.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

import argparse
import itertools
import json
import math
import multiprocessing as mp
import os
import resource
import socket
import statistics
import threading
import time
from collections.abc import Sequence
from typing import Any

import zenoh

from hubotd.api.session import loopback_config
from hubotd.app import App, AppConfig, TwinOptions
from hubotd.config import load_config, sim_config_path
from hubotd.protocol import ros2_msgs as msgs
from hubotd.protocol.ros2 import Attachment, topic_key
from hubotd.service.daemon import MoveJoints, SetTwist

# Every Zenoh session here (the daemon's API, the subscriber's client) is built by
# hubotd.api.session.loopback_config: multicast and gossip scouting off, 127.0.0.1 endpoints
# only (the network rule).

ROBOT = "ros2bench"
#: The goal set for ``cpu_ratio``, printed beside the figure.
GOAL_CPU_RATIO = 1.10
#: s: the loop settles (first cycles, the subscriber's declarations reaching the daemon)
#: before the window opens.
WARMUP_S = 2.0
#: The motion of both phases: the arms between two poses (every 1.5 s), the base turning.
POSES = (
    {"r_elbow": 1.2, "l_elbow": 1.2, "r_shoulder_pitch": 0.6, "head_pan": 0.4},
    {"r_elbow": 0.2, "l_elbow": 0.2, "r_shoulder_pitch": 0.0, "head_pan": -0.4},
)
POSE_EVERY_S = 1.5
TURN_EVERY_S = 4.0

#: One received sample: receive time.time_ns(), receive time.monotonic(), payload, attachment.
Received = tuple[int, float, bytes, bytes | None]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def joint_states_key() -> str:
    """The face's ``joint_states`` data key with the default ``[ros2]`` (domain 0, ``/``)."""
    return topic_key(0, "/joint_states", msgs.JOINT_STATE, msgs.type_hash(msgs.JOINT_STATE))


def pct(values: Sequence[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[int(q * (len(ordered) - 1))]


def summary_ms(values: Sequence[float]) -> dict[str, float | None]:
    if not values:
        return {"p50_ms": None, "p99_ms": None, "max_ms": None}
    return {
        "p50_ms": round(statistics.median(values), 3),
        "p99_ms": round(pct(values, 0.99), 3),
        "max_ms": round(max(values), 3),
    }


# --------------------------------------------------------------------------- the subscriber


def subscriber(endpoint: str, keys: dict[str, str], ready: Any, stop: Any, conn: Any) -> None:
    """In its own process: subscribe ``keys`` (name → key) until ``stop``, keeping each
    sample's receive times and bytes, then send them all through ``conn``."""
    got: dict[str, list[Received]] = {name: [] for name in keys}
    session: Any = zenoh.open(loopback_config("client", connect=[endpoint]))

    def keeper(name: str, ros: bool) -> Any:
        kept = got[name]

        def on(sample: Any) -> None:
            # The clock the figure is taken against is read first, before anything else.
            if ros:
                ns, mono = time.time_ns(), time.monotonic()
            else:
                mono, ns = time.monotonic(), time.time_ns()
            a = sample.attachment
            kept.append((ns, mono, sample.payload.to_bytes(), None if a is None else a.to_bytes()))

        return on

    subs = [
        session.declare_subscriber(key, keeper(name, name == "joint_states"))
        for name, key in keys.items()
    ]
    ready.set()
    stop.wait()
    for sub in subs:
        sub.undeclare()
    session.close()
    conn.send(got)
    conn.close()


# --------------------------------------------------------------------------- one phase


#: Late joiners timed per face-on run: each a new session, as a ROS 2 tool started late is.
LATE_JOINERS = 5


def late_joiner(endpoint: str) -> float:
    """Seconds from a new session's advanced subscribers (with history, as rmw_zenoh's
    transient-local subscriptions are) to both ``robot_description`` and ``tf_static``."""
    import zenoh.ext as zext

    got: set[str] = set()
    done = threading.Event()

    def on(sample: zenoh.Sample) -> None:
        got.add(str(sample.key_expr).split("/")[1])
        if len(got) == 2:
            done.set()

    with zenoh.open(loopback_config("client", connect=[endpoint])) as session:
        t0 = time.monotonic()
        history = zext.HistoryConfig(detect_late_publishers=True)
        subs = [
            zext.declare_advanced_subscriber(session, key, on, history=history)
            for key in ("0/robot_description/**", "0/tf_static/**")
        ]
        ok = done.wait(10.0)
        elapsed = time.monotonic() - t0
        for sub in subs:
            sub.undeclare()  # type: ignore[no-untyped-call]
    return elapsed if ok else math.inf


def thread_cpu(thread: threading.Thread | None) -> float:
    """CPU seconds of ``thread`` so far (its pthread CPU clock); NaN without one."""
    if thread is None or thread.ident is None or not thread.is_alive():
        return math.nan
    return time.clock_gettime(time.pthread_getcpuclockid(thread.ident))


def process_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def phase(ros2: bool, seconds: float, physics: str) -> dict[str, Any]:
    """The daemon with the face ``ros2`` for ``WARMUP_S`` + ``seconds``; the window's figures
    and the subscriber's samples."""
    path = sim_config_path()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = load_config(path).override(robot_id=ROBOT, zenoh_listen=[endpoint], ros2=ros2)
    keys = {"state/joints": f"hubot/{ROBOT}/state/joints", "joint_states": joint_states_key()}
    ctx = mp.get_context("spawn")  # never fork a process that has a Zenoh session
    ready, stop = ctx.Event(), ctx.Event()
    receiver, sender = ctx.Pipe(duplex=False)
    out: dict[str, Any] = {"ros2": ros2}
    with App(AppConfig(config, source=path, twin=TwinOptions(physics=physics))) as app:
        daemon = app.daemon_
        app.start_buses()
        api = app.open_api()
        api.start()
        if api.ros2 is not None:
            out["key_matches"] = api.ros2.keys()["joint_states"] == keys["joint_states"]
        daemon.on_cycle = api.publish
        daemon.feed_watchdogs()  # the API's start can take longer than a drive's watchdog
        loop = threading.Thread(target=daemon.run, name="control-loop", daemon=True)
        loop.start()
        child = ctx.Process(
            target=subscriber, args=(endpoint, keys, ready, stop, sender), daemon=True
        )
        child.start()
        sender.close()
        try:
            if not ready.wait(60):
                raise SystemExit("the subscriber process did not start")
            start = time.monotonic()
            k_pose = k_turn = 0

            def move_until(until: float) -> None:
                nonlocal k_pose, k_turn
                while (now := time.monotonic()) < until:
                    if now >= start + k_pose * POSE_EVERY_S:
                        daemon.submit(MoveJoints((POSES[k_pose % 2],)))
                        k_pose += 1
                    if now >= start + k_turn * TURN_EVERY_S:
                        daemon.submit(SetTwist(0.0, 0.4 if k_turn % 2 == 0 else -0.4))
                        k_turn += 1
                    time.sleep(min(0.05, max(0.0, until - now)))

            move_until(start + WARMUP_S)
            face = next((t for t in threading.enumerate() if t.name == "ros2-face"), None)
            h = daemon.health
            t0, cpu0, cycles0, over0 = time.monotonic(), process_cpu(), h.cycles, h.overruns
            loop0, face0 = thread_cpu(loop), thread_cpu(face)
            move_until(t0 + seconds)
            t1, cpu1, cycles1, over1 = time.monotonic(), process_cpu(), h.cycles, h.overruns
            loop1, face1 = thread_cpu(loop), thread_cpu(face)
            wall = t1 - t0
            cycles = cycles1 - cycles0
            out.update(
                window=(t0, t1),
                wall_s=wall,
                cpu_per_s=(cpu1 - cpu0) / wall,
                loop_cpu_per_s=(loop1 - loop0) / wall,
                face_cpu_per_s=(face1 - face0) / wall if face is not None else None,
                rate_hz=cycles / wall,
                cycles=cycles,
                overruns=over1 - over0,
                deadlines_met=1.0 - (over1 - over0) / max(cycles, 1),
                max_cycle_ms_since_start=h.max_cycle_ms,
                period_s=1.0 / daemon.rate_hz,
                joints_every=api.joints_every,
                state=daemon.state.value,
            )
            # Half a second more of samples, so that the window's last state/joints samples
            # can find their joint_states (published a little later) in the recording.
            move_until(t1 + 0.5)
            if api.ros2 is not None:
                out["face_health"] = api.ros2.health()
                out["late_joiner_s"] = [late_joiner(endpoint) for _ in range(LATE_JOINERS)]
        finally:
            stop.set()
            got = receiver.recv() if receiver.poll(30) else None
            child.join(10)
            daemon.request_stop()
            loop.join(15)
    if got is None:
        raise SystemExit("the subscriber process sent no samples")
    out["received"] = got
    return out


# --------------------------------------------------------------------------- analysis


def positions_key(names: Sequence[str], positions: Sequence[float]) -> tuple[Any, ...]:
    """A sample's identity across both encodings (JSON sends a NaN as null)."""
    return tuple(
        (n, p if math.isfinite(p) else None) for n, p in zip(names, positions, strict=True)
    )


def analyse(ph: dict[str, Any]) -> dict[str, Any]:
    t0, t1 = ph["window"]
    interval = ph["period_s"] * ph["joints_every"]
    res: dict[str, Any] = {}
    # state/joints: receive monotonic − t.
    json_rows: list[tuple[float, tuple[Any, ...], float]] = []  # (receive, identity, t)
    for _ns, mono, payload, _att in ph["received"]["state/joints"]:
        obj = json.loads(payload)
        joints = obj["joints"]
        ident = tuple((n, j["position"]) for n, j in joints.items())
        json_rows.append((mono, ident, float(obj["t"])))
    in_window = [r for r in json_rows if t0 <= r[0] <= t1]
    res["json_samples"] = len(in_window)
    res["json_latency"] = summary_ms([1e3 * (r[0] - r[2]) for r in in_window])
    ts = [r[2] for r in in_window]
    res["json_gaps"] = sum(1 for a, b in itertools.pairwise(ts) if b - a > 1.5 * interval)
    if not ph["ros2"]:
        res["joint_states_samples_received"] = len(ph["received"]["joint_states"])
        return res
    # joint_states: receive time_ns − header stamp, split at the attachment's source time.
    total, to_put, to_recv = [], [], []
    stamps: list[int] = []
    sequences: list[int] = []
    undecodable = 0
    rows: list[tuple[float, tuple[Any, ...]]] = []  # every joint_states sample: (receive, id)
    for ns, mono, payload, att in ph["received"]["joint_states"]:
        try:
            msg = msgs.deserialize(payload, msgs.JOINT_STATE)
            a = Attachment.decode(att or b"")
        except ValueError:
            undecodable += 1
            continue
        stamp = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
        rows.append((mono, positions_key(list(msg.name), [float(p) for p in msg.position])))
        if not t0 <= mono <= t1:
            continue
        total.append((ns - stamp) / 1e6)
        to_put.append((a.timestamp_ns - stamp) / 1e6)
        to_recv.append((ns - a.timestamp_ns) / 1e6)
        stamps.append(stamp)
        sequences.append(a.sequence)
    res["joint_states_samples"] = len(total)
    res["joint_states_undecodable"] = undecodable
    res["joint_states_latency"] = summary_ms(total)
    res["handover_to_put"] = summary_ms(to_put)
    res["put_to_receive"] = summary_ms(to_recv)
    res["sequence_gaps"] = sum(b - a - 1 for a, b in itertools.pairwise(sequences) if b - a > 1)
    res["sequence_out_of_order"] = sum(1 for a, b in itertools.pairwise(sequences) if b <= a)
    res["joint_states_gaps"] = sum(
        1 for a, b in itertools.pairwise(stamps) if (b - a) / 1e9 > 1.5 * interval
    )
    # Pair each window state/joints sample with the nearest unused joint_states sample of the
    # same positions (within 0.25 s): the unpaired ones never came out of the face.
    by_id: dict[tuple[Any, ...], list[list[Any]]] = {}
    for mono, ident in rows:
        by_id.setdefault(ident, []).append([mono, False])
    after: list[float] = []
    unpaired = 0
    for mono, ident, _t in in_window:
        best: list[Any] | None = None
        for cand in by_id.get(ident, ()):
            near = not cand[1] and abs(cand[0] - mono) < 0.25
            if near and (best is None or abs(cand[0] - mono) < abs(best[0] - mono)):
                best = cand
        if best is None:
            unpaired += 1
            continue
        best[1] = True
        after.append(1e3 * (best[0] - mono))
    res["json_samples_without_joint_states"] = unpaired
    res["ros2_after_json"] = summary_ms(after)
    res["names_match"] = (
        bool(rows)
        and bool(in_window)
        and ([n for n, _ in rows[0][1]] == [n for n, _ in in_window[0][1]])
    )
    return res


# --------------------------------------------------------------------------- main


def r(x: float | None, digits: int = 4) -> float | None:
    return None if x is None or not math.isfinite(x) else round(x, digits)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--seconds", type=float, default=22.0, help="measured window per phase (≥ 20 s)"
    )
    parser.add_argument(
        "--physics",
        default="none",
        choices=("none", "pybullet"),
        help="the twin's physics (none: the face's cost, not PyBullet's)",
    )
    args = parser.parse_args()
    loadavg = os.getloadavg()
    off = phase(False, args.seconds, args.physics)
    on = phase(True, args.seconds, args.physics)
    a_off, a_on = analyse(off), analyse(on)
    face = on.get("face_health") or {}
    cpu_ratio = on["cpu_per_s"] / off["cpu_per_s"] if off["cpu_per_s"] > 0 else math.nan
    js, jl = a_on["joint_states_latency"], a_on["json_latency"]
    out: dict[str, Any] = {
        "benchmark": "ros2_face",
        "seconds": round(on["wall_s"], 2),
        "physics": args.physics,
        "subscriber": "another process (spawned), Zenoh client over loopback",
        "joint_states_samples": a_on["joint_states_samples"],
        "joint_states_p50_ms": js["p50_ms"],
        "joint_states_p99_ms": js["p99_ms"],
        "joint_states_max_ms": js["max_ms"],
        "handover_to_put_p50_ms": a_on["handover_to_put"]["p50_ms"],
        "handover_to_put_p99_ms": a_on["handover_to_put"]["p99_ms"],
        "put_to_receive_p50_ms": a_on["put_to_receive"]["p50_ms"],
        "put_to_receive_p99_ms": a_on["put_to_receive"]["p99_ms"],
        "json_state_samples": a_on["json_samples"],
        "json_state_p50_ms": jl["p50_ms"],
        "json_state_p99_ms": jl["p99_ms"],
        "json_state_max_ms": jl["max_ms"],
        "json_state_p50_ms_face_off": a_off["json_latency"]["p50_ms"],
        "json_state_p99_ms_face_off": a_off["json_latency"]["p99_ms"],
        "json_state_max_ms_face_off": a_off["json_latency"]["max_ms"],
        "ros2_after_json_p50_ms": a_on["ros2_after_json"]["p50_ms"],
        "ros2_after_json_p99_ms": a_on["ros2_after_json"]["p99_ms"],
        "json_samples_without_joint_states": a_on["json_samples_without_joint_states"],
        "joint_states_sequence_gaps": a_on["sequence_gaps"],
        "joint_states_out_of_order": a_on["sequence_out_of_order"],
        "joint_states_stamp_gaps": a_on["joint_states_gaps"],
        "json_state_stamp_gaps": a_on["json_gaps"],
        "json_state_stamp_gaps_face_off": a_off["json_gaps"],
        "joint_states_undecodable": a_on["joint_states_undecodable"],
        "joint_states_key_matches": on.get("key_matches"),
        "joint_names_match": a_on["names_match"],
        "joint_states_received_face_off": a_off["joint_states_samples_received"],
        "face_publish_errors": face.get("publish_errors"),
        "face_published": face.get("published"),
        "late_joiner_max_s": r(max(on.get("late_joiner_s") or [math.inf])),
        "cpu_off": r(off["cpu_per_s"]),
        "cpu_on": r(on["cpu_per_s"]),
        "cpu_ratio": r(cpu_ratio),
        "goal_cpu_ratio": GOAL_CPU_RATIO,
        "loop_thread_cpu_off": r(off["loop_cpu_per_s"]),
        "loop_thread_cpu_on": r(on["loop_cpu_per_s"]),
        "loop_thread_cpu_ratio": r(on["loop_cpu_per_s"] / off["loop_cpu_per_s"]),
        "face_thread_cpu_on": r(on["face_cpu_per_s"]),
        "rate_hz_off": r(off["rate_hz"], 2),
        "rate_hz_on": r(on["rate_hz"], 2),
        "deadlines_met_off": r(off["deadlines_met"], 5),
        "deadlines_met_on": r(on["deadlines_met"], 5),
        "overruns_off": off["overruns"],
        "overruns_on": on["overruns"],
        "cycles_off": off["cycles"],
        "cycles_on": on["cycles"],
        "max_cycle_ms_since_start_off": r(off["max_cycle_ms_since_start"], 2),
        "max_cycle_ms_since_start_on": r(on["max_cycle_ms_since_start"], 2),
        "daemon_state_off": off["state"],
        "daemon_state_on": on["state"],
        "loadavg_at_start": [round(x, 2) for x in loadavg],
    }

    def row(name: str, *cells: object) -> None:
        print(f"{name:<44}" + "".join(f"{'-' if c is None else c!s:>14}" for c in cells))

    print(f"{args.seconds:g} s window per phase, twin physics {args.physics}, load {loadavg}")
    print("latency (ms), subscriber in another process      p50           p99           max")
    row("joint_states (receive - header stamp)", js["p50_ms"], js["p99_ms"], js["max_ms"])
    ho, pr = a_on["handover_to_put"], a_on["put_to_receive"]
    row("  handover -> face's put", ho["p50_ms"], ho["p99_ms"], ho["max_ms"])
    row("  face's put -> receive", pr["p50_ms"], pr["p99_ms"], pr["max_ms"])
    row("state/joints JSON, face on (baseline)", jl["p50_ms"], jl["p99_ms"], jl["max_ms"])
    jo = a_off["json_latency"]
    row("state/joints JSON, face off", jo["p50_ms"], jo["p99_ms"], jo["max_ms"])
    ra = a_on["ros2_after_json"]
    row("joint_states after its JSON twin", ra["p50_ms"], ra["p99_ms"], ra["max_ms"])
    print()
    row("samples in the window", "joint_states", "state/joints")
    row("  received", a_on["joint_states_samples"], a_on["json_samples"])
    row("  stamp gaps > 1.5 periods", a_on["joint_states_gaps"], a_on["json_gaps"])
    row("  JSON samples with no joint_states", out["json_samples_without_joint_states"])
    row("  sequence gaps / out of order", out["joint_states_sequence_gaps"])
    row("  undecodable", out["joint_states_undecodable"])
    row("  face publish_errors", out["face_publish_errors"])
    row("late joiner: URDF and tf_static, max s", out["late_joiner_max_s"])
    print()
    row("daemon", "face off", "face on", "on/off")
    row("process CPU s per wall s", out["cpu_off"], out["cpu_on"], out["cpu_ratio"])
    row(
        "loop thread CPU s per wall s",
        out["loop_thread_cpu_off"],
        out["loop_thread_cpu_on"],
        out["loop_thread_cpu_ratio"],
    )
    row("face thread CPU s per wall s", None, out["face_thread_cpu_on"])
    row("loop rate (Hz)", out["rate_hz_off"], out["rate_hz_on"])
    row("deadlines met", out["deadlines_met_off"], out["deadlines_met_on"])
    row(
        "overruns / cycles",
        f"{off['overruns']}/{off['cycles']}",
        f"{on['overruns']}/{on['cycles']}",
    )
    print(f"cpu_ratio {out['cpu_ratio']} (goal <= {GOAL_CPU_RATIO})")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
