"""Latency of ``state/joints`` from the daemon's control loop to a client, and the loop's rate.

A ``hubotd run --sim`` daemon (its own process, the twin in it) publishes ``state/joints`` at
50 Hz with ``t`` = its CLOCK_MONOTONIC time when the sample is published (the clock is
system-wide on Linux, so the client's clock reads the same time base). A client session in this
process subscribes and records ``now − t`` for every sample. The loop's rate comes from
``state/health``: the baseline is the rate before any client subscribes to the joints, in the
same run.

The last line is a JSON object with at least ``p50_ms``, ``p99_ms`` and ``loop_rate_hz``.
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
import signal
import socket
import statistics
import subprocess
import tempfile
import threading
import time
from typing import Any

import zenoh

from hubotd.api.session import loopback_config

# Zenoh sessions here are built by hubotd.api.session.loopback_config: multicast and gossip
# scouting off, 127.0.0.1 endpoints only (the network rule).


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def health_rate(session: Any, robot: str, samples: int) -> float:
    rates: list[float] = []
    done = threading.Event()

    def on(sample: Any) -> None:
        rates.append(json.loads(sample.payload.to_bytes())["loop"]["rate_hz"])
        if len(rates) >= samples:
            done.set()

    sub = session.declare_subscriber(f"hubot/{robot}/state/health", on)
    try:
        done.wait(samples + 5.0)
    finally:
        sub.undeclare()
    if not rates:
        raise SystemExit("no state/health received")
    return rates[-1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="how long to subscribe")
    args = parser.parse_args()
    robot = "bench"
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "XDG_STATE_HOME": tmp}
        hubotd = str(Path(sys.executable).parent / "hubotd")
        with open(Path(tmp) / "daemon.log", "w") as log:
            proc = subprocess.Popen(
                [hubotd, "run", "--sim", "--robot-id", robot, "--zenoh-listen", endpoint,
                 "--db", str(Path(tmp) / "k.db")],
                stdout=log, stderr=subprocess.STDOUT, env=env,
            )  # fmt: skip
        try:
            deadline = time.monotonic() + 60
            while True:
                try:
                    session: Any = zenoh.open(loopback_config("client", connect=[endpoint]))
                    break
                except zenoh.ZError:
                    if time.monotonic() > deadline or proc.poll() is not None:
                        raise SystemExit((Path(tmp) / "daemon.log").read_text()) from None
                    time.sleep(0.2)
            try:
                time.sleep(2.0)  # let the loop settle after start-up
                baseline = health_rate(session, robot, 3)
                latencies: list[float] = []

                def on(sample: Any) -> None:
                    t = json.loads(sample.payload.to_bytes())["t"]
                    latencies.append(time.monotonic() - t)

                sub: Any = session.declare_subscriber(f"hubot/{robot}/state/joints", on)
                t0 = time.monotonic()
                rate = health_rate(session, robot, max(2, int(args.seconds)))
                sub.undeclare()
                subscribed = time.monotonic() - t0
            finally:
                session.close()
        finally:
            proc.send_signal(signal.SIGTERM)
            proc.wait(20)
    if len(latencies) < 10:
        raise SystemExit(f"only {len(latencies)} state/joints samples received")
    ms = sorted(1e3 * x for x in latencies)
    out = {
        "samples": len(ms),
        "samples_per_s": round(len(ms) / subscribed, 1),
        "p50_ms": round(statistics.median(ms), 3),
        "p99_ms": round(ms[int(0.99 * (len(ms) - 1))], 3),
        "max_ms": round(ms[-1], 3),
        "loop_rate_hz": round(rate, 2),
        "baseline_loop_rate_hz_without_subscriber": round(baseline, 2),
        "loop_rate_ratio": round(rate / baseline, 4) if baseline else None,
    }
    print(f"state/joints latency p50 {out['p50_ms']} ms, p99 {out['p99_ms']} ms")
    print(f"loop rate {out['loop_rate_hz']} Hz (without subscriber {baseline:.2f} Hz)")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
