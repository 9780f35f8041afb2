"""``hubotd experiment handover-study``: the hand-to-hand experiment over persons, arms and
seeds, with intervals (the learning study, docs/learning.md).

One ``hubotd experiment handover`` per person, arm and seed, each in its own process
(``--jobs`` at a time), each writing its usual outputs under ``DIR/PERSON/ARM/seed-S/``. The
arms are the paper (``multi``), its comparison (``single``), two controls (``frozen``: the FSVFs
never updated, what they add; ``oracle``: the GA plans with the person's own noiseless cost, the
bound, simulation only) and the baselines a researcher would try instead (``memory``,
``random``, ``cmaes``, ``bo``: :mod:`hubotd.planning.baselines`), all at the same number of
human scores. A run whose ``summary.json`` shows it complete is reused, so an interrupted
study (Ctrl-C keeps the runs that finished) continues where it stopped when run again; an
unfinished run of the study starts over (its database must not be continued), and a directory
the study did not make (no ``.handover-study-run`` file) is refused, never deleted.

``--cluster ADDRESS`` spreads the runs over an existing Dask cluster (``distributed``, the
``study`` extra) instead of ``--jobs`` processes here: every worker must see the same
filesystem and have hubotd installed. Runs are independent, so a lost worker costs one rerun
(Dask retries it twice), never the study.

``DIR/study.json``::

    {"trials": 300, "seeds": [1, 2, 3, 4, 5], "block_size": 100, "curve_size": 25,
     "person_draw": false,
     "persons": {NAME: {"file": "NAME.toml",
                        "arms": {ARM: {"blocks": [{"first": 1, "last": 100,
                                                   "avg_score": {"mean": m, "ci95": [lo, hi],
                                                                 "per_seed": [...]},
                                                   "avg_best_score": {...},
                                                   "avg_evals_to_best": {...}}, ...],
                                       "curve": [{"scores": [1, 25], "score": {...}}, ...],
                                       "gap_closed": {...},
                                       "scores_to_half_gap": {"reached": k, "of": n, ...}}},
                        "gap": {"frozen_avg_best": f, "oracle_avg_best": o, ...}}}}

per block of ``--block-size`` trials, each figure of the paper's Figs 14-15 (the same
:func:`~hubotd.experiments.handover.block_summary` as one run's summary) as the mean over seeds
and a two-sided 95 % Student-t interval over seeds (``ci95``; equal to the mean with one seed);
the learning curve, the mean of every :data:`CURVE_SIZE` human scores; and, when the study has
both controls, each arm's share of the frozen → oracle gap that its last block closes
(``gap_closed``, per seed against the controls' means) and the human scores it took until its
curve first reached half of that gap (``scores_to_half_gap``: how many seeds did, and the
interval over those). ``DIR/study.png`` draws the persons × arms. Wall time goes to
``DIR/timing.json``, so a study's other outputs depend only on its arguments.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import importlib
import json
import logging
import math
import os
import shutil
import statistics
import subprocess
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from hubotd import resources
from hubotd.experiments.common import (
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_USAGE,
    write_json_atomic,
)
from hubotd.experiments.handover import (
    ARMS,
    ORACLE_NOTE,
    block_summary,
    scores_by_trial,
)
from hubotd.knowledge.store import KnowledgeStore, TrialRecord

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


#: The study's arms unless --arms says otherwise: the paper, its two controls and the baselines.
DEFAULT_ARMS = ("multi", "frozen", "oracle", "memory", "random", "cmaes", "bo")
#: The study's persons unless --persons says otherwise (config/people/): a positional field
#: (the FSVF's premise), two that are not, and an inconsistent person over the first.
DEFAULT_PERSONS = ("comfort-field", "velocity-profile", "clearance", "inconsistent")

#: Candidates per point of a learning curve: 5 trials of H = 5 at most, so a point is a few
#: trials' scores (fine enough to see where a curve flattens, coarse enough to average noise).
CURVE_SIZE = 25


#: The file a study puts in each run directory it makes: a directory without it is not the
#: study's to restart (a study never deletes what it did not write).
RUN_MARK = ".handover-study-run"


class ClusterError(RuntimeError):
    """The cluster named by ``--cluster`` cannot be reached or used."""


def run_one(command: list[str], run_dir: str) -> tuple[int, str]:
    """One run of a study, where it is executed (this process's pool, or a cluster worker):
    an unfinished run directory of this study starts over (a lost worker or an interrupted
    study leaves a database that must not be continued), then the experiment runs as its own
    process. Returns its exit code and stderr."""
    path = Path(run_dir)
    if path.exists() and (path / RUN_MARK).exists():
        shutil.rmtree(path)
    path.mkdir(parents=True, exist_ok=True)
    (path / RUN_MARK).write_text("a run directory of hubotd experiment handover-study\n")
    done = subprocess.run(command, capture_output=True, text=True, check=False)
    return done.returncode, done.stderr


def _execute(
    tasks: list[tuple[str, list[str], str]], jobs: int, cluster: str | None
) -> Iterator[tuple[str, int, str]]:
    """Run ``tasks`` (what, command, run directory), ``jobs`` at a time in processes of this
    machine, or on the Dask cluster at ``cluster`` (each task retried twice if its worker is
    lost: the run starts over, the study goes on). Yields (what, exit code, stderr) as runs
    end."""
    if cluster is None:
        pool = concurrent.futures.ThreadPoolExecutor(max_workers=jobs)
        try:
            futures = {pool.submit(run_one, cmd, d): what for what, cmd, d in tasks}
            for future in concurrent.futures.as_completed(futures):
                rc, stderr = future.result()
                yield futures[future], rc, stderr
        finally:  # interrupted: the runs not started never start, the running ones end
            pool.shutdown(wait=True, cancel_futures=True)
        return
    try:  # typed as Any: Dask's API is not annotated
        distributed: Any = importlib.import_module("distributed")
    except ImportError:
        raise ClusterError(
            "--cluster needs Dask's distributed scheduler: pip install 'hubotd[study]'"
        ) from None
    try:
        client = distributed.Client(cluster, timeout=30)
    except (OSError, TimeoutError, ValueError) as exc:
        raise ClusterError(f"--cluster {cluster}: cannot connect ({exc})") from None
    try:
        submitted: dict[Any, str] = {
            client.submit(run_one, cmd, d, key=f"hubotd-run-{d}", pure=False, retries=2): what
            for what, cmd, d in tasks
        }  # fmt: skip
        for done in distributed.as_completed(submitted):
            try:
                rc, stderr = done.result()
            except Exception as exc:  # the task failed on its worker (after its retries)
                rc, stderr = 1, f"{type(exc).__name__}: {exc}"
            yield submitted[done], rc, stderr
    finally:
        client.close()


def _other_run(out: Path, arm: str, trials: int) -> bool:
    """Whether ``out`` holds a complete run of other arguments than ``arm`` and ``trials``."""
    try:
        summary = json.loads((out / "summary.json").read_text())
    except (OSError, ValueError):
        return False
    return not summary.get("run", {}).get("interrupted", True) and not _complete(out, arm, trials)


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


def _command(args: argparse.Namespace, person: Path, arm: str, seed: int, out: Path) -> list[str]:
    cmd = [
        sys.executable, "-m", "hubotd.cli.hubotd", "experiment", "handover",
        "--arm", arm, "--seed", str(seed), "--trials", str(args.trials), "--out", str(out),
        "--person", str(person), "--no-plots", "--quiet",
    ]  # fmt: skip
    if args.person_draw:
        cmd.append("--person-draw")
    if args.config is not None:
        cmd += ["--config", str(args.config)]
    return cmd


def _scores(out: Path) -> tuple[list[TrialRecord], dict[int, list[int]]]:
    """A run's trials and each trial's scores, from its knowledge database."""
    store = KnowledgeStore(out / "knowledge.db")
    try:
        return store.trials(), scores_by_trial(store.evaluations())
    finally:
        store.close()


def learning_curve(
    trials: Sequence[TrialRecord], by_trial: Mapping[int, Sequence[int]], size: int = CURVE_SIZE
) -> list[float]:
    """The mean score of each ``size`` consecutive human scores, in the order they were given
    (finished trials only, as the blocks; a last, shorter window is left out)."""
    scores = [s for t in trials if t.status == "finished" for s in by_trial.get(t.id, [])]
    return [statistics.fmean(scores[i : i + size]) for i in range(0, len(scores) - size + 1, size)]


def scores_to_reach(curve: Sequence[float], level: float, size: int = CURVE_SIZE) -> int | None:
    """How many human scores an arm took until a window of its curve first averaged at most
    ``level`` (the end of that window), or None if it never did."""
    for i, value in enumerate(curve):
        if value <= level:
            return (i + 1) * size
    return None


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
    if args.cluster is not None and args.jobs is not None:
        problems.append("--jobs and --cluster: a cluster decides how many runs go at once")
    if jobs < 1:
        problems.append(f"--jobs {args.jobs}: expected >= 1")
    persons = _persons(args, problems)
    out: Path = args.out
    runs = [
        (person, arm, seed, out / person.stem / arm / f"seed-{seed}")
        for person in persons
        for arm in arms
        for seed in seeds
    ]
    for _person, arm, _seed, run_dir in runs:
        foreign = not (run_dir / RUN_MARK).exists()
        if run_dir.exists() and any(run_dir.iterdir()) and foreign:
            problems.append(
                f"{run_dir}: not a run of a study (no {RUN_MARK}); a study writes only its own "
                "run directories: remove it or give another --out"
            )
        elif run_dir.exists() and not foreign and _other_run(run_dir, arm, args.trials):
            problems.append(
                f"{run_dir}: a complete run of another study (not --arm {arm} with "
                f"{args.trials} trials); give another --out"
            )
    if problems:
        print("\n".join(f"{name}: {p}" for p in problems), file=sys.stderr)
        return EXIT_USAGE

    wall = time.monotonic()
    todo = [r for r in runs if not _complete(r[3], r[1], args.trials)]
    if len(todo) < len(runs) and not args.quiet:
        print(f"{name}: {len(runs) - len(todo)} of {len(runs)} runs already done", file=sys.stderr)
    failed: list[str] = []

    tasks = [(f"{p.stem} {arm} seed {seed}", _command(args, p, arm, seed, d), str(d))
             for p, arm, seed, d in todo]  # fmt: skip
    try:
        for k, (what, rc, stderr) in enumerate(_execute(tasks, jobs, args.cluster), 1):
            if rc != 0:
                failed.append(f"{what} exited {rc}: {stderr.strip()[-500:]}")
            if not args.quiet:
                print(f"{name}: {k}/{len(todo)} {what} {'done' if rc == 0 else 'FAILED'}",
                      file=sys.stderr)  # fmt: skip
    except KeyboardInterrupt:
        finished = sum(_complete(d, arm, args.trials) for _p, arm, _s, d in runs)
        print(
            f"\n{name}: interrupted with {finished} of {len(runs)} runs complete; they are kept. "
            "Run the same command again to resume: the unfinished runs start over.",
            file=sys.stderr,
        )
        return EXIT_INTERRUPTED
    except ClusterError as exc:
        print(f"{name}: {exc}", file=sys.stderr)
        return EXIT_FAILED
    if failed:
        print("\n".join(f"{name}: {f}" for f in failed), file=sys.stderr)
        return EXIT_FAILED

    study = _aggregate(args, persons, arms, seeds, out)
    out.mkdir(parents=True, exist_ok=True)
    if not args.no_plots:
        from hubotd.experiments.handover_plots import study_plot

        study_plot(out / "study.png", study)
        study["plots"] = ["study.png"]
    write_json_atomic(out / "study.json", study)
    write_json_atomic(out / "timing.json", {"wall_s": round(time.monotonic() - wall, 2),
                                            "jobs": jobs, "runs": len(todo)})  # fmt: skip
    if not args.quiet:
        _print_table(study)
    return EXIT_OK


def _persons(args: argparse.Namespace, problems: list[str]) -> list[Path]:
    """The study's person files (``--persons``, else ``--person``, else the default), each
    loaded once here so that a bad file is refused before any run starts."""
    from hubotd.sim_backend.persons import PersonFileError, load_person_file

    if args.persons and args.person is not None:
        problems.append("--person and --persons: give one of them")
    if args.persons:
        files = [Path(p) for p in args.persons]
    elif args.person is not None:
        files = [Path(args.person)]
    else:
        files = [resources.person_file(n) for n in DEFAULT_PERSONS]
    stems = [f.stem for f in files]
    if len(set(stems)) < len(stems):
        problems.append(f"--persons {' '.join(map(str, files))}: two files share a name; each "
                        "person's runs go to DIR/NAME/")  # fmt: skip
    for f in files:
        try:
            spec = load_person_file(f)
        except PersonFileError as exc:
            problems.append(f"--persons: {exc}")
            continue
        if "oracle" in args.arms and not spec.build(0).has_cost:
            problems.append(f"--arms oracle: {f} has no cost(trial), which the oracle plans with")
    return files


def _aggregate(
    args: argparse.Namespace, persons: list[Path], arms: list[str], seeds: list[int], out: Path
) -> dict[str, Any]:
    study: dict[str, Any] = {
        "trials": args.trials,
        "seeds": seeds,
        "block_size": args.block_size,
        "curve_size": CURVE_SIZE,
        "person_draw": bool(args.person_draw),
        "persons": {},
    }
    for person in persons:
        study["persons"][person.stem] = _aggregate_person(args, person, arms, seeds, out)
    return study


def _aggregate_person(
    args: argparse.Namespace, person: Path, arms: list[str], seeds: list[int], out: Path
) -> dict[str, Any]:
    """One person's arms: blocks, learning curves, and against the frozen → oracle gap."""
    result: dict[str, Any] = {"file": person.name, "arms": {}}
    curves: dict[str, list[list[float]]] = {}
    for arm in arms:
        runs = [_scores(out / person.stem / arm / f"seed-{s}") for s in seeds]
        per_seed = [block_summary(t, by, args.block_size) for t, by in runs]
        n_blocks = min(len(b) for b in per_seed)
        blocks = []
        for i in range(n_blocks):
            row: dict[str, Any] = {"first": per_seed[0][i]["first"], "last": per_seed[0][i]["last"]}
            for fig in FIGURES:
                row[fig] = t_interval([float(b[i][fig]) for b in per_seed])
            blocks.append(row)
        curves[arm] = [learning_curve(t, by) for t, by in runs]
        n_points = min(len(c) for c in curves[arm])
        curve = [
            {"scores": [k * CURVE_SIZE + 1, (k + 1) * CURVE_SIZE],
             "score": t_interval([c[k] for c in curves[arm]])}
            for k in range(n_points)
        ]  # fmt: skip
        result["arms"][arm] = {"blocks": blocks, "curve": curve}
        if arm == "oracle":
            result["arms"][arm]["bound"] = ORACLE_NOTE
    if "frozen" in arms and "oracle" in arms:
        _against_the_gap(result, curves)
    return result


def _against_the_gap(result: dict[str, Any], curves: Mapping[str, list[list[float]]]) -> None:
    """Each arm against the frozen → oracle gap of its person: the share of the gap its last
    block's avg best score closes (per seed, against the two controls' means), and how many
    human scores it took until its curve first reached half of the gap (a window's mean score
    at most half-way between the controls' last-block mean scores)."""
    arms = result["arms"]
    if not arms["frozen"]["blocks"] or not arms["oracle"]["blocks"]:
        return
    frozen, oracle = arms["frozen"]["blocks"][-1], arms["oracle"]["blocks"][-1]
    gap = frozen["avg_best_score"]["mean"] - oracle["avg_best_score"]["mean"]
    half = (frozen["avg_score"]["mean"] + oracle["avg_score"]["mean"]) / 2
    result["gap"] = {
        "frozen_avg_best": frozen["avg_best_score"]["mean"],
        "oracle_avg_best": oracle["avg_best_score"]["mean"],
        "half_level_avg_score": round(half, 4),
    }
    for arm, data in arms.items():
        if not data["blocks"]:
            continue
        last = data["blocks"][-1]["avg_best_score"]["per_seed"]
        if gap > 0:
            closed = [(frozen["avg_best_score"]["mean"] - v) / gap for v in last]
            data["gap_closed"] = t_interval(closed)
        else:
            data["gap_closed"] = None  # the bound is no better than no learning: nothing to close
        reached = [scores_to_reach(c, half) for c in curves[arm]]
        hits = [float(r) for r in reached if r is not None]
        data["scores_to_half_gap"] = {
            "reached": len(hits),
            "of": len(reached),
            "per_seed": reached,
            **({k: v for k, v in t_interval(hits).items() if k != "per_seed"} if hits else {}),
        }


def _print_table(study: dict[str, Any]) -> None:
    print(
        f"{len(study['seeds'])} seeds × {study['trials']} trials; avg best score per block, "
        "mean [95 % interval], and the share of the frozen → oracle gap the last block closes:",
        file=sys.stderr,
    )
    for person, result in study["persons"].items():
        print(f" {person}:", file=sys.stderr)
        for arm, data in result["arms"].items():
            cells = [
                f"{b['first']}-{b['last']}: {b['avg_best_score']['mean']:.2f} "
                f"[{b['avg_best_score']['ci95'][0]:.2f}, {b['avg_best_score']['ci95'][1]:.2f}]"
                for b in data["blocks"]
            ]
            closed = data.get("gap_closed")
            gap = f"; gap closed {closed['mean']:.0%}" if closed else ""
            print(f"  {arm:<7} " + "; ".join(cells) + gap, file=sys.stderr)
