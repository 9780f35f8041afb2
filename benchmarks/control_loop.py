"""The daemon's control loop at 100 and 200 Hz with all 14 joints on the twin.

The twin runs as its own process (``hubotd twin --link pty``, PyBullet in real time), so this
process is what a daemon on the robot is: the servo driver on a serial port (the pty), the
ODrive driver on slcan (a pty too), and the loop. ``--config hubot-sts.toml`` measures the same
robot with its twelve servos on a Feetech STS3215 bus instead of the Dynamixel one (the twin is
then ``hubotd twin --config`` of that file). For each rate the loop runs for a few seconds
while a trajectory moves the arms and the base turns its wheels; it reports the achieved rate,
the fraction of cycles that overran their period, and the CPU time per cycle of the loop's
thread (driver + protocol + loop bookkeeping; the twin's CPU is in the other process).

The baseline, in the same run, is the loop with no bus at all (a cycle that only keeps time):
the rate the timer alone holds on this machine.

The last line is a JSON object with at least ``config``, ``rate_hz_at_100``,
``deadlines_met_at_100`` (the fraction of cycles that kept their period), ``rate_hz_at_200``,
``overrun_fraction_at_200`` and ``cpu_ms_per_cycle``.
"""

# ruff: noqa: E402 - the sys.path fix below has to run before the project imports
from __future__ import annotations

import sys
from pathlib import Path

_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]
sys.path.append(str(_HERE.parent))  # benchmarks.api_flood writes the configuration

import argparse
import json
import math
import signal
import subprocess
import tempfile
import time

from benchmarks import api_flood
from hubotd.app import App, AppConfig
from hubotd.config import load_config
from hubotd.service.control_loop import FixedRateTimer
from hubotd.service.daemon import MoveJoints, SetTwist

REPO = _HERE.parent


def start_twin(
    tmp: Path, config: str = "sim.toml"
) -> tuple[subprocess.Popen[bytes], dict[str, dict[str, object]]]:
    endpoints = tmp / "endpoints.json"
    hubotd = str(Path(sys.executable).parent / "hubotd")
    with (tmp / "twin.log").open("w") as log:
        proc = subprocess.Popen(
            [hubotd, "twin", "--link", "pty", "--endpoints", str(endpoints), "--camera-fps", "0",
             "--person", "none", "--config", str(REPO / "config" / config)],
            stdout=log,
            stderr=subprocess.STDOUT,
        )  # fmt: skip
    deadline = time.monotonic() + 30
    while not endpoints.exists():
        if proc.poll() is not None or time.monotonic() > deadline:
            raise SystemExit("hubotd twin did not start: " + (tmp / "twin.log").read_text())
        time.sleep(0.05)
    return proc, json.loads(endpoints.read_text())


def measure(config_path: Path, rate: float, seconds: float) -> dict[str, float]:
    """The loop at ``rate`` for ``seconds``, the daemon built as ``hubotd run --config`` does
    from ``config_path`` with its buses on the separate twin (its endpoints file)."""
    with App(AppConfig(load_config(config_path), source=config_path, rate_hz=rate)) as app:
        daemon = app.daemon_
        app.start_buses()
        daemon.submit(
            MoveJoints(({"r_elbow": 1.2, "l_elbow": 1.2}, {"r_elbow": 0.2, "l_elbow": 0.2}))
        )
        daemon.submit(SetTwist(0.0, 0.5))
        timer = FixedRateTimer(rate)
        daemon.timer = timer
        cpu = 0.0
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            c0 = time.thread_time()
            daemon.cycle()
            cpu += time.thread_time() - c0
            timer.wait()
        stats = timer.stats
        return {
            "rate_hz": stats.rate_hz(time.monotonic()),
            "overrun_fraction": stats.overrun_fraction(),
            "cpu_ms_per_cycle": 1e3 * cpu / max(stats.cycles, 1),
            "max_cycle_ms": 1e3 * stats.max_cycle_s,
        }


def baseline(rate: float, seconds: float) -> float:
    timer = FixedRateTimer(rate)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        timer.begin()
        timer.wait()
    return timer.stats.rate_hz(time.monotonic())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0, help="run length per rate")
    parser.add_argument(
        "--config",
        default="sim.toml",
        metavar="NAME",
        help="the shipped configuration to measure (config/NAME): sim.toml (Dynamixel, the "
        "default) or hubot-sts.toml (Feetech STS3215)",
    )
    args = parser.parse_args()
    if not (REPO / "config" / args.config).is_file():
        parser.error(f"--config {args.config}: no such file in {REPO / 'config'}")
    with tempfile.TemporaryDirectory() as tmp:
        proc, _ = start_twin(Path(tmp), args.config)
        config = api_flood.write_config(
            REPO, Path(tmp), 100.0, Path(tmp) / "endpoints.json", name=args.config
        )
        try:
            at100 = measure(config, 100.0, args.seconds)
            at200 = measure(config, 200.0, args.seconds)
        finally:
            proc.send_signal(signal.SIGTERM)
            proc.wait(15)
    base200 = baseline(200.0, min(args.seconds, 2.0))
    out = {
        "config": args.config,
        "rate_hz_at_100": round(at100["rate_hz"], 2),
        "deadlines_met_at_100": round(1.0 - at100["overrun_fraction"], 5),
        "overrun_fraction_at_100": round(at100["overrun_fraction"], 5),
        "rate_hz_at_200": round(at200["rate_hz"], 2),
        "overrun_fraction_at_200": round(at200["overrun_fraction"], 5),
        "cpu_ms_per_cycle": round(at200["cpu_ms_per_cycle"], 3),
        "cpu_ms_per_cycle_at_100": round(at100["cpu_ms_per_cycle"], 3),
        "max_cycle_ms_at_200": round(at200["max_cycle_ms"], 2),
        "baseline_timer_only_rate_hz_at_200": round(base200, 2),
        "rate_ratio_vs_baseline_at_200": round(at200["rate_hz"] / base200, 4)
        if math.isfinite(base200) and base200 > 0
        else None,
    }
    print(f"100 Hz: {out['rate_hz_at_100']} Hz, overruns {out['overrun_fraction_at_100']:.3%}")
    print(f"200 Hz: {out['rate_hz_at_200']} Hz, overruns {out['overrun_fraction_at_200']:.3%}")
    print(f"CPU per cycle (driver + protocol + loop): {out['cpu_ms_per_cycle']} ms")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
