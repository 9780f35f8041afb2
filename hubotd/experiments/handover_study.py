"""``hubotd experiment handover-study``: the hand-to-hand experiment over seeds and arms, with
intervals (the learning study, docs/learning.md).

One ``hubotd experiment handover`` per arm and seed, each in its own process (``--jobs`` at a
time), each writing its usual outputs under ``DIR/ARM/seed-S/``. The arms are the paper
(``multi``), its comparison (``single``) and two controls: ``frozen`` (the FSVFs never updated:
what they add) and ``oracle`` (the GA plans with the synthetic person's noiseless score: the
bound, simulation only). A run whose ``summary.json`` shows it complete is reused, so an
interrupted study continues where it stopped; a run directory without one is refused (its
database would be continued, not restarted).

``DIR/study.json``::

    {"trials": 300, "seeds": [1, 2, 3, 4, 5], "person": NAME, "block_size": 100,
     "arms": {ARM: {"blocks": [{"first": 1, "last": 100,
                                "avg_score": {"mean": m, "ci95": [lo, hi], "per_seed": [...]},
                                "avg_best_score": {...}, "avg_evals_to_best": {...}}, ...]}}}

per block of ``--block-size`` trials, each figure of the paper's Figs 14-15 (the same
:func:`~hubotd.experiments.handover.block_summary` as one run's summary) as the mean over seeds
and a two-sided 95 % Student-t interval over seeds (``ci95``; equal to the mean with one seed).
``DIR/study.png`` draws the arms side by side per block with those intervals. Wall time goes to
``DIR/timing.json``, so a study's other outputs depend only on its arguments.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import logging
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from hubotd.experiments.common import EXIT_FAILED, EXIT_OK, EXIT_USAGE, write_json_atomic
from hubotd.experiments.handover import (
    ARMS,
    DEFAULT_PERSON,
    ORACLE_NOTE,
    block_summary,
    scores_by_trial,
)
from hubotd.knowledge.store import KnowledgeStore

log = logging.getLogger("hubotd.experiment")

#: The Figs 14-15 figures of a block, in the order they are drawn.
FIGURES = ("avg_score", "avg_best_score", "avg_evals_to_best")

#: Two-sided 95 % Student-t quantiles t(0.975, df) for df = 1 … 30 (standard tables); beyond 30
#: the normal quantile 1.96 is within 2 % of t. Written out: the stdlib has no t distribution.
_T975 = (
    12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228,
    2.201, 2.179, 2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086,
    2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042,
)  # fmt: skip


def t_interval(values: list[float]) -> dict[str, Any]:
    """Mean and two-sided 95 % t interval of ``values`` (over seeds), rounded to 4 places."""
    mean = statistics.fmean(values)
    if len(values) < 2:
        lo = hi = mean
    else:
        df = len(values) - 1
        t = _T975[df - 1] if df <= len(_T975) else 1.96
        half = t * statistics.stdev(values) / math.sqrt(len(values))
        lo, hi = mean - half, mean + half
    return {
        "mean": round(mean, 4),
        "ci95": [round(lo, 4), round(hi, 4)],
        "per_seed": [round(v, 4) for v in values],
    }


def parse_seeds(text: str) -> list[int]:
    """``1-5`` or ``1,2,7`` (or both: ``1-3,9``) as a sorted list without repeats."""
    seeds: set[int] = set()
    for part in text.split(","):
        low, dash, high = part.strip().partition("-")
        try:
            lo = int(low)
            hi = int(high) if dash else lo
        except ValueError:
            lo, hi = 0, -1
        if lo < 0 or hi < lo:
            raise ValueError(
                f"--seeds {text!r}: expected seeds >= 0 like 1-5 or 1,2,7 (a range low-high)"
            )
        seeds.update(range(lo, hi + 1))
    return sorted(seeds)


def parse_arms(text: str) -> list[str]:
    arms = [a.strip() for a in text.split(",") if a.strip()]
    unknown = [a for a in arms if a not in ARMS]
    if not arms or unknown:
        raise ValueError(
            f"--arms {text!r}: {'unknown ' + ', '.join(unknown) if unknown else 'none given'}; "
            f"expected a comma-separated list of {', '.join(ARMS)}"
        )
    return list(dict.fromkeys(arms))


def _complete(out: Path, arm: str, trials: int) -> bool:
    """Whether ``out`` holds a finished run of ``arm`` with ``trials`` trials."""
    try:
        summary = json.loads((out / "summary.json").read_text())
    except (OSError, ValueError):
        return False
    run = summary.get("run", {})
    return (
        summary.get("parameters", {}).get("arm") == arm
        and run.get("trials") == trials
        and not run.get("interrupted", True)
    )


def _command(args: argparse.Namespace, arm: str, seed: int, out: Path) -> list[str]:
    cmd = [
        sys.executable, "-m", "hubotd.cli.hubotd", "experiment", "handover",
        "--arm", arm, "--seed", str(seed), "--trials", str(args.trials), "--out", str(out),
        "--no-plots", "--quiet",
    ]  # fmt: skip
    if args.person is not None:
        cmd += ["--person", str(args.person)]
    if args.config is not None:
        cmd += ["--config", str(args.config)]
    return cmd


def _blocks(out: Path, block_size: int) -> list[dict[str, Any]]:
    store = KnowledgeStore(out / "knowledge.db")
    try:
        return block_summary(store.trials(), scores_by_trial(store.evaluations()), block_size)
    finally:
        store.close()


def run_study(args: argparse.Namespace) -> int:
    logging.basicConfig(
        level=logging.WARNING, stream=sys.stderr, format="%(levelname)s %(name)s: %(message)s"
    )
    name = "hubotd experiment handover-study"
    try:
        seeds = parse_seeds(args.seeds)
        arms = parse_arms(args.arms)
    except ValueError as exc:
        print(f"{name}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    problems = []
    if args.trials < 1:
        problems.append(f"--trials {args.trials}: expected >= 1")
    if args.block_size < 1:
        problems.append(f"--block-size {args.block_size}: expected >= 1")
    jobs = args.jobs or os.cpu_count() or 1
    if jobs < 1:
        problems.append(f"--jobs {args.jobs}: expected >= 1")
    if args.person is not None and not Path(args.person).is_file():
        problems.append(f"--person {args.person}: no such file")
    out: Path = args.out
    runs = [(arm, seed, out / arm / f"seed-{seed}") for arm in arms for seed in seeds]
    for arm, _seed, run_dir in runs:
        if run_dir.exists() and any(run_dir.iterdir()) and not _complete(run_dir, arm, args.trials):
            problems.append(
                f"{run_dir}: an unfinished or different run (no complete summary.json of "
                f"--arm {arm} with {args.trials} trials); remove it to run it again"
            )
    if problems:
        print("\n".join(f"{name}: {p}" for p in problems), file=sys.stderr)
        return EXIT_USAGE

    wall = time.monotonic()
    todo = [(arm, seed, d) for arm, seed, d in runs if not _complete(d, arm, args.trials)]
    if len(todo) < len(runs) and not args.quiet:
        print(f"{name}: {len(runs) - len(todo)} of {len(runs)} runs already done", file=sys.stderr)
    failed: list[str] = []

    def one(arm: str, seed: int, run_dir: Path) -> tuple[str, int, int, str]:
        run_dir.mkdir(parents=True, exist_ok=True)
        done = subprocess.run(
            _command(args, arm, seed, run_dir), capture_output=True, text=True, check=False
        )
        return arm, seed, done.returncode, done.stderr

    with concurrent.futures.ThreadPoolExecutor(max_workers=jobs) as pool:
        futures = [pool.submit(one, *r) for r in todo]
        for k, future in enumerate(concurrent.futures.as_completed(futures), 1):
            arm, seed, rc, stderr = future.result()
            if rc != 0:
                failed.append(f"--arm {arm} --seed {seed} exited {rc}: {stderr.strip()[-500:]}")
            if not args.quiet:
                print(f"{name}: {k}/{len(todo)} {arm} seed {seed} "
                      f"{'done' if rc == 0 else 'FAILED'}", file=sys.stderr)  # fmt: skip
    if failed:
        print("\n".join(f"{name}: {f}" for f in failed), file=sys.stderr)
        return EXIT_FAILED

    study = _aggregate(args, arms, seeds, out)
    out.mkdir(parents=True, exist_ok=True)
    if not args.no_plots:
        from hubotd.experiments.handover_plots import study_plot

        study["plots"] = [study_plot(out / "study.png", study)]
    write_json_atomic(out / "study.json", study)
    write_json_atomic(out / "timing.json", {"wall_s": round(time.monotonic() - wall, 2),
                                            "jobs": jobs, "runs": len(todo)})  # fmt: skip
    if not args.quiet:
        _print_table(study)
    return EXIT_OK


def _aggregate(
    args: argparse.Namespace, arms: list[str], seeds: list[int], out: Path
) -> dict[str, Any]:
    person = Path(args.person or DEFAULT_PERSON).stem
    study: dict[str, Any] = {
        "trials": args.trials,
        "seeds": seeds,
        "person": person,
        "block_size": args.block_size,
        "arms": {},
    }
    for arm in arms:
        per_seed = [_blocks(out / arm / f"seed-{s}", args.block_size) for s in seeds]
        n_blocks = min(len(b) for b in per_seed)
        blocks = []
        for i in range(n_blocks):
            row: dict[str, Any] = {"first": per_seed[0][i]["first"], "last": per_seed[0][i]["last"]}
            for fig in FIGURES:
                row[fig] = t_interval([float(b[i][fig]) for b in per_seed])
            blocks.append(row)
        study["arms"][arm] = {"blocks": blocks}
        if arm == "oracle":
            study["arms"][arm]["bound"] = ORACLE_NOTE
    return study


def _print_table(study: dict[str, Any]) -> None:
    print(
        f"{len(study['seeds'])} seeds × {study['trials']} trials, person {study['person']}; "
        "avg best score per block, mean [95 % interval]:",
        file=sys.stderr,
    )
    for arm, data in study["arms"].items():
        cells = [
            f"{b['first']}-{b['last']}: {b['avg_best_score']['mean']:.2f} "
            f"[{b['avg_best_score']['ci95'][0]:.2f}, {b['avg_best_score']['ci95'][1]:.2f}]"
            for b in data["blocks"]
        ]
        print(f"  {arm:<7} " + "; ".join(cells), file=sys.stderr)
