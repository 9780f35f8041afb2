"""Pairwise choices against scores 0-9: how many of a synthetic person's choices the paper's
learner needs to reach what it reaches with 100 scores.

Per seed, the real ``hubotd experiment handover`` runs three times on the same person and
targets: ``multi`` asked for scores (the paper); ``multi`` asked for pairwise choices
(``--evaluation pairwise``: the person says which of the last two displays it would score
better, from its own noisy scores); and ``frozen`` asked for scores (the FSVFs never learn:
the control). Every run is measured the same way, by the person's own scores of what it was
shown (trials.csv), never by what the learner was given. The person is asked one thing per
candidate in score mode and one per pair in pairwise mode (H − 1 per trial), so the x axis is
the person's answers.

- ``level_at_100``: the score mode's mean best score (the lowest score of a trial) over the
  trials whose answers end between the 76th and the 100th, per seed; the frozen control's the
  same way.
- ``choices_to_level``: the first answer count c (in steps of 5) at which the pairwise run's
  mean best over the trials ending in answers c − 24 … c is at or below the score mode's level
  of the same seed; null when the run never gets there.
- ``pairwise_at_100``: the pairwise run's mean best at 100 choices, like ``level_at_100``.

Nothing passes or fails. The last line is one JSON object with those figures per seed, their
means with 95 % t intervals, the person, the seeds and the trials per run.
"""

# ruff: noqa: E402 - the sys.path fix below has to run before the project imports
from __future__ import annotations

import sys
from pathlib import Path

_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

import argparse
import csv
import json
import statistics
import subprocess
import tempfile
from concurrent.futures import ThreadPoolExecutor
from typing import Any

from hubotd.experiments.handover_study import t_interval

REPO = _HERE.parent
WINDOW = 25  # answers per point of the curve, as the study's curves
STEP = 5


def _run(out: Path, arm: str, evaluation: str, seed: int, trials: int, person: str) -> Path:
    cmd = [sys.executable, "-m", "hubotd.cli.hubotd", "experiment", "handover", "--arm", arm,
           "--evaluation", evaluation, "--trials", str(trials), "--seed", str(seed),
           "--person", person, "--out", str(out), "--no-plots", "--quiet"]  # fmt: skip
    subprocess.run(cmd, check=True, cwd=REPO, capture_output=True)
    return out / "trials.csv"


def _trials(path: Path, pairwise: bool) -> list[tuple[int, int]]:
    """(answers so far at the trial's end, the trial's best person score), in trial order."""
    scores: dict[int, list[int]] = {}
    with path.open(newline="") as f:
        for row in csv.DictReader(f):
            scores.setdefault(int(row["trial"]), []).append(int(row["score"]))
    out, answers = [], 0
    for trial in sorted(scores):
        answers += len(scores[trial]) - (1 if pairwise else 0)
        out.append((answers, min(scores[trial])))
    return out


def _level(trials: list[tuple[int, int]], end: int) -> float | None:
    bests = [b for a, b in trials if end - WINDOW < a <= end]
    return statistics.fmean(bests) if bests else None


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", default="11,12,13", help="seeds, e.g. 11,12,13 (no choice was "
                   "tuned on them)")  # fmt: skip
    p.add_argument("--trials", type=int, default=120, help="trials per run (default 120)")
    p.add_argument("--person", default="config/people/comfort-field.toml")
    p.add_argument("--jobs", type=int, default=2)
    args = p.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    kinds = (("multi", "score"), ("multi", "pairwise"), ("frozen", "score"))
    runs = [(arm, ev, seed) for seed in seeds for arm, ev in kinds]
    with tempfile.TemporaryDirectory() as tmp, ThreadPoolExecutor(args.jobs) as pool:

        def run(r: tuple[str, str, int]) -> Path:
            arm, evaluation, seed = r
            out = Path(tmp) / f"{arm}-{evaluation}-{seed}"
            return _run(out, arm, evaluation, seed, args.trials, args.person)

        paths = dict(zip(runs, pool.map(run, runs), strict=True))
        curves = {r: _trials(path, r[1] == "pairwise") for r, path in paths.items()}
    per_seed: dict[int, dict[str, Any]] = {}
    for seed in seeds:
        score = curves[("multi", "score", seed)]
        pair = curves[("multi", "pairwise", seed)]
        level = _level(score, 100)
        reached = None
        if level is not None:
            for c in range(WINDOW, pair[-1][0] + 1, STEP):
                now = _level(pair, c)
                if now is not None and now <= level:
                    reached = c
                    break
        per_seed[seed] = {
            "level_at_100": level,
            "frozen_at_100": _level(curves[("frozen", "score", seed)], 100),
            "pairwise_at_100": _level(pair, 100),
            "choices_to_level": reached,
            "answers_in_run": {"score": score[-1][0], "pairwise": pair[-1][0]},
        }

    def summary(key: str) -> dict[str, Any] | None:
        values = [float(v[key]) for v in per_seed.values() if v[key] is not None]
        return t_interval(values) if values else None

    result = {
        "person": args.person,
        "seeds": seeds,
        "trials": args.trials,
        "per_seed": per_seed,
        "level_at_100": summary("level_at_100"),
        "frozen_at_100": summary("frozen_at_100"),
        "pairwise_at_100": summary("pairwise_at_100"),
        "choices_to_level": summary("choices_to_level"),
        "never_reached": sum(v["choices_to_level"] is None for v in per_seed.values()),
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
