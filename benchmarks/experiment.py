"""Wall time per trial of the real handover experiment: ``hubotd experiment handover`` on the twin.

The goal for a faster-than-real-time twin is 300 trials of the paper's experiment in two
minutes or less. This script runs the real command, in its own process, exactly as a user does:

    python -m hubotd.cli.hubotd experiment handover --trials N --seed S --out DIR --no-plots \\
        --physics P

(cwd and ``PYTHONPATH`` = this tree, a fresh ``DIR`` and knowledge database each time), times the
whole process from start to exit, and reads ``DIR/summary.json`` (its ``run`` section:
``simulated_s``, ``evaluations``; ``parameters.rate_hz``), ``DIR/timing.json`` (``wall_s``) and
``DIR/trials.csv`` (one row per evaluation, column ``trial``).

The baseline, in the same run: the same command with ``--trials 0``, i.e. the process's start-up
alone (imports, configuration, the twin and the daemon started and shut down, no trial). So that
the figure excludes start-up, for each of ``--repeats`` rounds (one 0-trial run, then one N-trial
run)::

    handover_trial_wall_s = (wall of N trials - wall of 0 trials) / N

which is the mean over the N trials of one run; the reported value is the median over the rounds
(one by default). ``trials_per_minute`` is 60 / that, and ``projected_300_trials_s`` = 300 ×
``handover_trial_wall_s`` + the start-up: what ``--trials 300`` would take.

Per-trial wall times are not in the experiment's outputs, so they are taken from its progress
bar: the command writes one progress line right after each trial when its stderr is a terminal,
and this script gives it a pty as stderr (that is the one difference from a ``--quiet`` run) and
timestamps each line as it arrives. The intervals between consecutive lines are the trials' wall
times: trials 2 … N of each run (trial 1 has no line before it), pooled over the rounds, give
``trial_wall_s_median`` and ``trial_wall_s_p90``.

Simulated seconds per trial come from the summaries' ``simulated_s`` (N-trial run minus 0-trial
run, over N) and daemon cycles per trial from them and the run's control rate: in lockstep,
simulated time advances one control period per daemon cycle.

Nothing passes or fails: the goals (``trials_per_minute`` >= 150, i.e. 300 trials in
<= 120 s) are printed beside the figures. The machine's load average at the start is recorded,
since other work on the cores changes every figure.

With ``--twin arm`` (the experiment's default with ``--physics none``) the same N trials also run
once on the whole robot's twin (``--twin robot``), as the baseline in the same run:
``robot_trial_wall_s``, ``arm_speedup`` (its ratio to ``handover_trial_wall_s``) and
``arm_same_trials_csv`` (whether both wrote the same trials.csv, byte for byte).

The last line is a JSON object with at least ``handover_trial_wall_s``, ``trials_per_minute``,
``projected_300_trials_s``, ``startup_wall_s``, ``trial_wall_s_median``, ``trial_wall_s_p90``,
``cycles_per_trial``, ``simulated_s_per_trial`` and ``loadavg_at_start``.
"""

# ruff: noqa: E402 - the sys.path fix below has to run before the project imports
from __future__ import annotations

import sys
from pathlib import Path

_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

import argparse
import contextlib
import csv
import json
import os
import re
import statistics
import subprocess
import tempfile
import threading
import time
import tty
from dataclasses import dataclass, field
from typing import Any

REPO = _HERE.parent
#: The goals set for this benchmark, printed beside the figures (not asserted).
GOAL_TRIALS_PER_MINUTE = 150.0
GOAL_300_TRIALS_S = 120.0
#: One progress-bar line of ``hubotd.experiments.common.Progress``: ``[###   ] 3/20 ...``.
_PROGRESS = re.compile(r"\] (\d+)/(\d+) ")


@dataclass
class Run:
    """One ``hubotd experiment handover`` process."""

    trials: int
    wall_s: float  # the process, start to exit
    summary: dict[str, Any]
    csv_trials: int  # distinct values of the "trial" column
    csv_rows: int  # evaluations
    #: perf_counter() at each progress line, by trials done (1 … N).
    progress_at: dict[int, float] = field(default_factory=dict)
    csv_text: str = ""  # trials.csv as written

    @property
    def run_section(self) -> dict[str, Any]:
        run: dict[str, Any] = self.summary["run"]
        return run

    def trial_walls(self) -> list[float]:
        """Wall seconds of trials 2 … N (intervals between consecutive progress lines)."""
        at = self.progress_at
        return [at[k] - at[k - 1] for k in range(2, self.trials + 1) if k in at and k - 1 in at]


class _PtyReader:
    """Read a child's stderr from a pty, timestamping the experiment's progress lines."""

    def __init__(self) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)  # no line discipline: bytes arrive as written
        self.text = ""
        self.progress_at: dict[int, float] = {}
        self._thread = threading.Thread(target=self._read, name="stderr-pty", daemon=True)

    def start(self) -> None:
        os.close(self.slave)  # the child has its copy; EOF (EIO) once it exits
        self._thread.start()

    def _read(self) -> None:
        scanned = 0
        while True:
            try:
                chunk = os.read(self.master, 4096)
            except OSError:  # EIO: every slave fd is closed, the child has exited
                return
            if not chunk:
                return
            now = time.perf_counter()
            self.text += chunk.decode("utf-8", "replace")
            for m in _PROGRESS.finditer(self.text, scanned):
                self.progress_at.setdefault(int(m.group(1)), now)
                scanned = m.end()

    def join(self) -> None:
        self._thread.join(10)
        with contextlib.suppress(OSError):
            os.close(self.master)


def run_experiment(trials: int, seed: int, physics: str, out: Path, twin: str) -> Run:
    """Run the command once with a fresh output directory; raise SystemExit if it fails."""
    cmd = [
        sys.executable, "-m", "hubotd.cli.hubotd", "experiment", "handover",
        "--trials", str(trials), "--seed", str(seed), "--out", str(out), "--no-plots",
        "--physics", physics, "--twin", twin,
    ]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(REPO), "XDG_STATE_HOME": str(out.parent)}
    stderr = _PtyReader()
    with (out.parent / f"{out.name}.stdout").open("w+") as log:
        t0 = time.perf_counter()
        proc = subprocess.Popen(
            cmd, cwd=REPO, env=env, stdin=subprocess.DEVNULL, stdout=log, stderr=stderr.slave
        )
        stderr.start()
        rc = proc.wait()
        wall = time.perf_counter() - t0
        stderr.join()
        log.seek(0)
        stdout = log.read()
    if rc != 0:
        raise SystemExit(
            f"hubotd experiment handover --trials {trials} exited {rc}:\n{stdout}{stderr.text}"
        )
    summary = json.loads((out / "summary.json").read_text())
    summary["run"]["wall_s"] = json.loads((out / "timing.json").read_text())["wall_s"]
    csv_text = (out / "trials.csv").read_text()
    rows = list(csv.DictReader(csv_text.splitlines()))
    return Run(
        trials=trials,
        wall_s=wall,
        summary=summary,
        csv_trials=len({r["trial"] for r in rows}),
        csv_rows=len(rows),
        progress_at=stderr.progress_at,
        csv_text=csv_text,
    )


def _percentile(values: list[float], q: float) -> float | None:
    """Linear-interpolated percentile ``q`` (0 … 100) of ``values``; None when empty."""
    if not values:
        return None
    s = sorted(values)
    pos = (len(s) - 1) * q / 100.0
    lo = int(pos)
    hi = min(lo + 1, len(s) - 1)
    return s[lo] + (s[hi] - s[lo]) * (pos - lo)


def _rnd(x: float | None, digits: int = 3) -> float | None:
    return None if x is None else round(x, digits)


def measure(args: argparse.Namespace, tmp: Path) -> dict[str, Any]:
    startups: list[Run] = []
    runs: list[Run] = []
    for k in range(args.repeats):
        # Start-up first, then the trials: each pair under the same conditions.
        startups.append(run_experiment(0, args.seed, args.physics, tmp / f"startup-{k}", args.twin))
        run = run_experiment(args.trials, args.seed, args.physics, tmp / f"trials-{k}", args.twin)
        if run.csv_trials != args.trials or run.run_section["trials"] != args.trials:
            raise SystemExit(
                f"run {k}: {run.run_section['trials']} trials in summary.json, "
                f"{run.csv_trials} in trials.csv; expected {args.trials}"
            )
        runs.append(run)

    n = args.trials
    per_trial = [(r.wall_s - s.wall_s) / n for r, s in zip(runs, startups, strict=True)]
    sim_per_trial = [
        (r.run_section["simulated_s"] - s.run_section["simulated_s"]) / n
        for r, s in zip(runs, startups, strict=True)
    ]
    rate_hz = float(runs[0].summary["parameters"]["rate_hz"])
    trial_wall = statistics.median(per_trial)
    startup = statistics.median(s.wall_s for s in startups)
    sim_s = statistics.median(sim_per_trial)
    walls = [w for r in runs for w in r.trial_walls()]
    robot: dict[str, Any] = {}
    if args.twin == "arm":
        # The baseline in the same run: the same trials on the whole robot's twin, once, after
        # the rounds (its start-up measured the same way).
        base_start = run_experiment(0, args.seed, args.physics, tmp / "robot-startup", "robot")
        base = run_experiment(args.trials, args.seed, args.physics, tmp / "robot-trials", "robot")
        robot_trial = (base.wall_s - base_start.wall_s) / n
        robot = {
            "robot_trial_wall_s": round(robot_trial, 4),
            "arm_speedup": round(robot_trial / trial_wall, 2),
            "arm_same_trials_csv": base.csv_text == runs[-1].csv_text,
        }
    return {
        "trials": n,
        "repeats": args.repeats,
        "seed": args.seed,
        "physics": args.physics,
        "twin": args.twin,
        "rate_hz": rate_hz,
        "handover_trial_wall_s": round(trial_wall, 4),
        "trials_per_minute": round(60.0 / trial_wall, 1),
        "projected_300_trials_s": round(300 * trial_wall + startup, 1),
        "startup_wall_s": round(startup, 3),
        "run_wall_s": round(statistics.median(r.wall_s for r in runs), 3),
        "summary_wall_s": statistics.median(r.run_section["wall_s"] for r in runs),
        "handover_trial_wall_s_per_repeat": [round(x, 4) for x in per_trial],
        "trial_wall_s_median": _rnd(statistics.median(walls) if walls else None),
        "trial_wall_s_p90": _rnd(_percentile(walls, 90)),
        "trial_wall_s_max": _rnd(max(walls, default=None)),
        "trial_wall_samples": len(walls),
        "simulated_s_per_trial": round(sim_s, 3),
        "cycles_per_trial": round(sim_s * rate_hz, 1),
        "wall_ms_per_cycle": round(1e3 * trial_wall / (sim_s * rate_hz), 4) if sim_s else None,
        "sim_s_per_wall_s": round(sim_s / trial_wall, 2),
        "evaluations_per_trial": round(statistics.fmean(r.csv_rows for r in runs) / n, 2),
        "avg_score": runs[-1].run_section["avg_score"],
        **robot,
        "goal_trials_per_minute": GOAL_TRIALS_PER_MINUTE,
        "goal_300_trials_s": GOAL_300_TRIALS_S,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=20, help="trials per run (default 20)")
    parser.add_argument(
        "--repeats", type=int, default=1, help="rounds of (start-up run, trials run); median"
    )
    parser.add_argument("--seed", type=int, default=1, help="the experiment's --seed (default 1)")
    parser.add_argument(
        "--physics",
        choices=("none", "pybullet"),
        default="none",
        help="the twin's physics (default none, as the experiment's own default)",
    )
    parser.add_argument(
        "--twin",
        choices=("arm", "robot"),
        help="the experiment's --twin (default: its own default, arm with --physics none); with "
        "arm the same trials also run once on the whole robot, as the baseline",
    )
    args = parser.parse_args()
    if args.trials < 1 or args.repeats < 1:
        parser.error("--trials and --repeats must be >= 1")
    if args.twin is None:
        args.twin = "arm" if args.physics == "none" else "robot"

    loadavg = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="bench-experiment-") as tmp:
        out = measure(args, Path(tmp))
    out["loadavg_at_start"] = [round(x, 2) for x in loadavg]

    tpm, proj = out["trials_per_minute"], out["projected_300_trials_s"]
    rows: list[tuple[str, Any, str]] = [
        ("wall s per trial (start-up excluded)", out["handover_trial_wall_s"], ""),
        ("trials per minute", tpm, f"goal >= {GOAL_TRIALS_PER_MINUTE:g}"),
        ("projected 300 trials, s", proj, f"goal <= {GOAL_300_TRIALS_S:g}"),
        ("start-up (--trials 0), s", out["startup_wall_s"], "baseline"),
        ("trial wall s, median", out["trial_wall_s_median"], "trials 2 … N"),
        ("trial wall s, p90", out["trial_wall_s_p90"], "trials 2 … N"),
        ("simulated s per trial", out["simulated_s_per_trial"], ""),
        ("daemon cycles per trial", out["cycles_per_trial"], f"at {out['rate_hz']:g} Hz"),
        ("simulated s per wall s", out["sim_s_per_wall_s"], ""),
    ]
    if "robot_trial_wall_s" in out:
        rows += [
            ("whole robot: wall s per trial", out["robot_trial_wall_s"], "baseline, same run"),
            ("arm twin speed-up", out["arm_speedup"], ""),
            ("same trials.csv as the whole robot", out["arm_same_trials_csv"], ""),
        ]
    print(
        f"hubotd experiment handover, {out['trials']} trials × {out['repeats']}, "
        f"physics {out['physics']}, twin {out['twin']}, load average {out['loadavg_at_start']}"
    )
    for label, value, note in rows:
        print(f"{label:<38}{value!s:>10}  {note}".rstrip())
    print(json.dumps(out))


if __name__ == "__main__":
    main()
