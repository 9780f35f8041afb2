"""The export's speed: a handover experiment's recording as a LeRobotDataset, on one core.

The goal is an export at least 10 times faster than the robot moved: the episodes' seconds of
the robot's time over the export's wall seconds on one core (``realtime_factor`` >= 10). The
script first runs the real experiment with its recording, exactly as a user does (not timed):

    python -m hubotd.cli.hubotd experiment handover --trials N --seed S --record --quiet \\
        --no-plots --out DIR

then pins this process to one CPU (the first of its affinity) and times, ``--rounds`` times
each, alternating:

- the baseline: reading the recording's messages, ``hubotd.export.episodes.read_source`` (the
  MCAP files decompressed and their messages listed in log-time order), which every export does
  first;
- the whole export, ``hubotd.export.lerobot.export_recording`` (what ``hubotd export lerobot``
  runs: the read, the episodes, the resampling at 30 fps and the parquet files), into a fresh
  directory each round.

``episodes_from_messages`` on the read messages is timed apart too (``episodes_wall_s``): the
part of the export between the read and the writing. The median round is reported:
``export_wall_s``, ``realtime_factor`` = ``robot_s`` / ``export_wall_s`` (``robot_s``: the
episodes' duration, s of the robot's time, as the export reports it), ``export_vs_read_ratio``
= ``export_wall_s`` / ``read_wall_s``, the episodes and frames written, the recording's size
and messages, each stage's CPU seconds and ``loadavg_at_start``. The last line is a JSON object
with those keys. Nothing passes or fails: the goal is printed beside the figure.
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
import shutil
import statistics
import subprocess
import tempfile
import time
from collections.abc import Callable
from functools import partial
from typing import Any, TypeVar

from hubotd.export.episodes import episodes_from_messages, read_source, recording_files
from hubotd.export.lerobot import export_recording

REPO = _HERE.parent
#: The goal of the issue, printed beside the figure (not asserted): robot s per export wall s.
GOAL_REALTIME_FACTOR = 10.0

T = TypeVar("T")


def run_experiment(trials: int, seed: int, out: Path) -> float:
    """The experiment with its recording in ``out``; its wall seconds. SystemExit if it fails."""
    cmd = [
        sys.executable, "-m", "hubotd.cli.hubotd", "experiment", "handover",
        "--trials", str(trials), "--seed", str(seed), "--record", "--quiet", "--no-plots",
        "--out", str(out),
    ]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(REPO), "XDG_STATE_HOME": str(out.parent)}
    t0 = time.perf_counter()
    done = subprocess.run(
        cmd, cwd=REPO, env=env, stdin=subprocess.DEVNULL, capture_output=True, text=True
    )
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise SystemExit(
            f"hubotd experiment handover --trials {trials} --record exited {done.returncode}:\n"
            f"{done.stdout}{done.stderr}"
        )
    return wall


def one_core() -> int | None:
    """Pin this process (and the threads it starts) to the first CPU it may run on: that CPU,
    or None where the system cannot pin."""
    if not hasattr(os, "sched_setaffinity"):
        return None
    cpu = min(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cpu})
    return cpu


def timed(fn: Callable[[], T]) -> tuple[float, float, T]:
    """``fn()``'s wall and CPU seconds (this process, every thread), and its result."""
    cpu0, t0 = time.process_time(), time.perf_counter()
    result = fn()
    return time.perf_counter() - t0, time.process_time() - cpu0, result


def measure(args: argparse.Namespace, tmp: Path) -> dict[str, Any]:
    source = tmp / "run"
    experiment_wall = run_experiment(args.trials, args.seed, source)
    cpu = one_core()
    files = recording_files(source)
    read_wall, read_cpu, episodes_wall, export_wall, export_cpu = [], [], [], [], []
    messages: list[Any] = []
    result = None
    for k in range(args.rounds):
        w, c, (messages, _) = timed(partial(read_source, source))
        read_wall.append(w)
        read_cpu.append(c)
        w, _, _ = timed(partial(episodes_from_messages, messages))
        episodes_wall.append(w)
        out = tmp / f"dataset-{k}"
        w, c, result = timed(partial(export_recording, source, out))
        export_wall.append(w)
        export_cpu.append(c)
        shutil.rmtree(out)
    assert result is not None
    samples = sum(1 for m in messages if m.topic == "state/joints")
    export_s, read_s = statistics.median(export_wall), statistics.median(read_wall)
    return {
        "trials": args.trials,
        "seed": args.seed,
        "rounds": args.rounds,
        "cpu": cpu,
        "experiment_wall_s": round(experiment_wall, 2),
        "recording_mb": round(sum(f.stat().st_size for f in files) / 1e6, 2),
        "messages": len(messages),
        "state_samples": samples,
        "episodes": result.episodes,
        "frames": result.frames,
        "robot_s": round(result.seconds, 2),
        "read_wall_s": round(read_s, 4),
        "read_cpu_s": round(statistics.median(read_cpu), 4),
        "episodes_wall_s": round(statistics.median(episodes_wall), 4),
        "export_wall_s": round(export_s, 4),
        "export_cpu_s": round(statistics.median(export_cpu), 4),
        "realtime_factor": round(result.seconds / export_s, 1),
        "export_vs_read_ratio": round(export_s / read_s, 2),
        "frames_per_s": round(result.frames / export_s),
        "export_wall_s_per_round": [round(x, 4) for x in export_wall],
        "read_wall_s_per_round": [round(x, 4) for x in read_wall],
        "goal_realtime_factor": GOAL_REALTIME_FACTOR,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=40, help="experiment trials (default 40)")
    parser.add_argument("--seed", type=int, default=1, help="the experiment's --seed (default 1)")
    parser.add_argument("--rounds", type=int, default=3, help="timed rounds, median (default 3)")
    args = parser.parse_args()
    if args.trials < 1 or args.rounds < 1:
        parser.error("--trials and --rounds must be >= 1")

    loadavg = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="bench-export-") as tmp:
        out = measure(args, Path(tmp))
    out["loadavg_at_start"] = [round(x, 2) for x in loadavg]

    rows: list[tuple[str, Any, str]] = [
        ("episodes", out["episodes"], "per candidate"),
        ("frames", out["frames"], "30 fps"),
        ("robot s of the episodes", out["robot_s"], ""),
        ("recording, MB", out["recording_mb"], f"{out['messages']} messages"),
        ("read the recording, wall s", out["read_wall_s"], "baseline"),
        ("episodes from the messages, wall s", out["episodes_wall_s"], ""),
        ("whole export, wall s", out["export_wall_s"], ""),
        ("whole export, CPU s", out["export_cpu_s"], ""),
        ("realtime factor", out["realtime_factor"], f"goal >= {GOAL_REALTIME_FACTOR:g}"),
        ("export / read", out["export_vs_read_ratio"], ""),
    ]
    print(
        f"hubotd export lerobot of {out['trials']} handover trials, {out['rounds']} rounds, "
        f"CPU {out['cpu']}, load average {out['loadavg_at_start']}"
    )
    for label, value, note in rows:
        print(f"{label:<38}{value!s:>10}  {note}".rstrip())
    print(json.dumps(out))


if __name__ == "__main__":
    main()
