"""``hubotd experiment handover``: the paper's hand-to-hand experiment (seed 2005 §3) on the twin.

The daemon's own trial loop (:class:`hubotd.behaviours.handover.HandoverLoop`, the code
``hubotd run`` uses) runs against the in-process twin in lockstep: every candidate is displayed by
the twin's arm through the real drivers, and the control loop is cycled only by the waits of the
trial loop, so a run takes as long as its computation and never waits on the wall clock. A synthetic
person (:mod:`hubotd.sim_backend.synthetic_person`) offers the hands and scores the displayed hand
paths by a preference the learner never sees.

Outputs in ``--out DIR``:

- ``trials.csv``: one row per human evaluation (trial, h, unit, posture, the target the trial
  planned towards, score, the trial's best so far, how far the twin's hand ended from the
  planned one, the arm, the person's true hand and the target's error in mm);
- ``summary.json``: the run's parameters and, per block of 100 trials of the database's life,
  the paper's Figs 14-15 quantities (``blocks``); with ``--target-from vision`` also
  ``target_error_mm`` (the located targets against the true hands: median, p95, max, how many
  were located, the camera distances);
- ``timing.json``: the wall time (``wall_s``, ``simulated_s``, ``simulated_s_per_wall_s``),
  apart, because it is the one output that depends on the machine: the same arguments and seed
  give the other files byte for byte;
- PNGs of the paper's figures (see :mod:`hubotd.experiments.handover_plots`).

``--target-from vision`` (:mod:`hubotd.experiments.handover_vision`) puts each offered hand into
the PyBullet world as a simulated person holding the glove out, and the trial plans towards the
point the robot's head camera located; the person still scores against the true hand.

The person scores the hand path the twin displayed, as the encoders measured it once per
control cycle (``HandoverLoop.last_display``), never the planned one: a candidate the arm cannot
follow is judged by what it did.

``--db`` names the knowledge database (default ``DIR/knowledge.db``); an existing one is
continued, so a run of 300 trials after one of 300 is the life-time learning's trials 301-600.

Exit codes: 0 done; 1 a file could not be opened or the robot failed; 2 a bad argument or a
database learned in the other mode; 130 interrupted (what was done is written).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import logging
import math
import statistics
import sys
import time
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hubotd import resources
from hubotd.api.payloads import joints_payload
from hubotd.app import App, AppConfig, TwinOptions
from hubotd.behaviours.handover import (
    ARM_JOINTS,
    HandoverLoop,
    LockstepWaiter,
    TrialResult,
    fsvf_target_problem,
)
from hubotd.config import load_config, sim_config_path
from hubotd.drivers.errors import ConfigError
from hubotd.experiments.common import (
    DEFAULT_RATE_HZ,
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_USAGE,
    Progress,
    derived_seed,
    write_json_atomic,
    write_timing,
)
from hubotd.knowledge.pairwise import prefer
from hubotd.knowledge.store import (
    EvaluationRecord,
    KnowledgeStore,
    KnowledgeStoreError,
    TrialRecord,
    WriterLock,
)
from hubotd.planning.baselines import BASELINES, BaselineParams, make_proposer
from hubotd.planning.iga import ValueModel
from hubotd.planning.kinematics import arm
from hubotd.planning.preference import PathPreference
from hubotd.recording.recorder import RecordSettings
from hubotd.service.daemon import Daemon
from hubotd.sim_backend.persons import Person, PersonFileError, PersonSpec, load_person_file

log = logging.getLogger("hubotd.experiment")

#: Trials per block of the summary (the paper's Figs 14-15 average over 100 trials).
BLOCK = 100

CSV_FIELDS = (
    "trial", "h", "unit", "posture", "target_x", "target_y", "target_z",
    "score", "best_so_far", "display_error_mm", "arm",
    "true_x", "true_y", "true_z", "target_error_mm",
)  # fmt: skip
#: Where a trial's target comes from: the offered point itself, or the head camera's view of a
#: simulated person's hand held out there (hubotd.experiments.handover_vision).
TARGET_SOURCES = ("truth", "vision")

#: The synthetic person unless ``--person`` names another file (config/people/).
DEFAULT_PERSON = resources.person_file("comfort-field")

#: The arms of a study (``--arm``): the paper, its comparison, two controls, and the baselines
#: a researcher would try instead (hubotd.planning.baselines), at the same human budget.
ARMS = ("multi", "single", "frozen", "oracle", "gp", *BASELINES)

#: The arms that can learn from pairwise choices: the paper's learner and its controls (the
#: baselines and gp learn from scores 0-9).
PAIRWISE_ARMS = ("multi", "single", "frozen", "oracle")
#: A run stops when more than this share of its person's scores were refused (a plug-in that
#: raises or says NaN), once it has asked for at least MIN_ASKED: a broken person is not a study.
MAX_FAILED_SHARE = 0.10
MIN_ASKED = 20
#: The nominal duration (s) of a planned path when an oracle asks a plug-in person's cost of it
#: (a display of 6 configurations takes 1.5-2.5 s on the twin; the plan has no clock).
ORACLE_PATH_S = 2.0
#: How the oracle arm is marked in its outputs: it is a bound, not a learner.
ORACLE_NOTE = (
    "oracle: the GA planned with the synthetic person's own noiseless score, the bound of a "
    "study (simulation only; no learner can see it)"
)


class PersonOracle:
    """The oracle arm's value model: the synthetic person's noiseless score of each planned
    path, per hand position (the same for the m positions of a path, on the FSVF's scale of
    score / 10 per position). Simulation only: the bound a learner's FSVF could reach at best.

    A plug-in person is asked ``cost(trial)`` of each planned path with its m hand positions at
    nominal times (:data:`ORACLE_PATH_S` over the path) and no joints: the plan has no clock.
    """

    def __init__(self, person: Person, posture: str, target: np.ndarray) -> None:
        self.person, self.posture, self.target = person, posture, np.asarray(target, dtype=float)

    def value(self, points: np.ndarray) -> np.ndarray:
        hands = np.asarray(points, dtype=float)
        batch = self.person.noiseless_batch(self.posture, hands, self.target)
        if batch is None:
            t = np.linspace(0.0, ORACLE_PATH_S, hands.shape[1])
            batch = np.array([
                self.person.cost({"posture": self.posture, "target": self.target, "t": t,
                                  "hand": path, "index": self.person.asked})
                for path in hands
            ])  # fmt: skip
        out: np.ndarray = np.repeat((batch / 10.0)[:, None], hands.shape[1], axis=1)
        return out


@dataclasses.dataclass
class RunSnapshots:
    """What the figures need of every trial of this run, kept in memory as it runs.

    Per trial (in run order): its id in the store and unit, the SOM's reference vectors after
    it (Fig. 11) and the weights of its unit's FSVF after it (Fig. 13d). 300 trials of a
    36-unit map and 7³ rules are about 1 MB.
    """

    trials: list[int] = dataclasses.field(default_factory=list)
    units: list[int] = dataclasses.field(default_factory=list)
    references: list[np.ndarray] = dataclasses.field(default_factory=list)
    weights: list[np.ndarray] = dataclasses.field(default_factory=list)

    def record(self, result: TrialResult, loop: HandoverLoop) -> None:
        self.trials.append(result.trial)
        self.units.append(result.unit)
        self.references.append(loop.som.reference.copy())
        self.weights.append(loop.fsvf_for(result.unit).weights.copy())


# ---------------------------------------------------------------------- pure summaries


def block_summary(
    trials: Sequence[TrialRecord],
    scores_by_trial: Mapping[int, Sequence[float]],
    size: int = BLOCK,
) -> list[dict[str, Any]]:
    """Figs 14-15 per block of ``size`` finished trials, in trial order.

    ``avg_score``: the mean human score over the block's evaluations; ``avg_best_score``: the
    mean of each trial's best score; ``avg_evals_to_best``: the mean 1-based index of the first
    evaluation that reached the trial's best (1 … H). Aborted trials are left out. The last
    block may hold fewer than ``size`` trials; ``trials`` says how many.
    """
    finished = [t for t in trials if t.status == "finished" and scores_by_trial.get(t.id)]
    blocks = []
    for i in range(0, len(finished), size):
        chunk = finished[i : i + size]
        all_scores = [s for t in chunk for s in scores_by_trial[t.id]]
        bests = [min(scores_by_trial[t.id]) for t in chunk]
        to_best = [
            list(scores_by_trial[t.id]).index(b) + 1 for t, b in zip(chunk, bests, strict=True)
        ]
        blocks.append(
            {
                "first": chunk[0].id,
                "last": chunk[-1].id,
                "trials": len(chunk),
                "evaluations": len(all_scores),
                "avg_score": round(statistics.fmean(all_scores), 4),
                "avg_best_score": round(statistics.fmean(bests), 4),
                "avg_evals_to_best": round(statistics.fmean(to_best), 4),
            }
        )
    return blocks


def scores_by_trial(evaluations: Iterable[EvaluationRecord]) -> dict[int, list[int]]:
    """Each trial's scores in the order h = 1, 2, …"""
    out: dict[int, list[tuple[int, int]]] = {}
    for e in evaluations:
        out.setdefault(e.trial_id, []).append((e.h, e.score))
    return {t: [s for _, s in sorted(hs)] for t, hs in out.items()}


def _percentile(values: Sequence[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if values else None


# ---------------------------------------------------------------------- the run


def run_handover(args: argparse.Namespace) -> int:
    logging.basicConfig(
        level=logging.WARNING, stream=sys.stderr, format="%(levelname)s %(name)s: %(message)s"
    )
    if args.trials < 0:
        print(f"hubotd experiment handover: --trials {args.trials}: expected >= 0", file=sys.stderr)
        return EXIT_USAGE
    out: Path = args.out
    db_path: Path = args.db or out / "knowledge.db"
    if args.single_fsvf and args.arm not in (None, "single"):
        print(
            f"hubotd experiment handover: --single-fsvf is --arm single; not with --arm {args.arm}",
            file=sys.stderr,
        )
        return EXIT_USAGE
    args.arm = args.arm or ("single" if args.single_fsvf else "multi")
    args.person = args.person or DEFAULT_PERSON
    try:
        args.person_spec = load_person_file(Path(args.person))
    except PersonFileError as exc:
        print(f"hubotd experiment handover: --person: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if args.arm == "oracle" and not args.person_spec.build(0).has_cost:
        print(
            f"hubotd experiment handover: --arm oracle plans with the person's own cost, and "
            f"{args.person} has no cost(trial); give a person that has one, or another arm",
            file=sys.stderr,
        )
        return EXIT_USAGE
    args.single_fsvf = args.arm == "single"
    mode = "single" if args.single_fsvf else "baseline" if args.arm in BASELINES else "multi"
    try:
        config = load_config(args.config or sim_config_path())
    except ConfigError as exc:
        print(f"hubotd experiment handover: {exc}", file=sys.stderr)
        return EXIT_USAGE
    evaluation = getattr(args, "evaluation", None) or config.evaluation.mode
    if evaluation == "pairwise" and args.arm not in PAIRWISE_ARMS:
        print(
            f"hubotd experiment handover: --arm {args.arm} learns from scores 0-9; pairwise "
            f"choices go with {', '.join(PAIRWISE_ARMS)}",
            file=sys.stderr,
        )
        return EXIT_USAGE
    config = dataclasses.replace(
        config, evaluation=dataclasses.replace(config.evaluation, mode=evaluation)
    )
    vision = args.target_from == "vision"
    if args.physics is None:  # the head camera needs the world; the display alone does not
        args.physics = "pybullet" if vision else "none"
    if vision and args.physics != "pybullet":
        print(
            f"hubotd experiment handover: --target-from vision needs --physics pybullet (the "
            f"head camera renders the world), not --physics {args.physics}",
            file=sys.stderr,
        )
        return EXIT_USAGE
    if args.twin is None:  # the right arm alone unless the world simulates every joint
        args.twin = "arm" if args.physics == "none" else "robot"
    if args.twin == "arm":
        if args.physics != "none":
            print(
                f"hubotd experiment handover: --physics {args.physics} needs --twin robot (the "
                "world simulates every joint)",
                file=sys.stderr,
            )
            return EXIT_USAGE
        try:
            config = config.only_joints(ARM_JOINTS)
        except ConfigError as exc:
            print(f"hubotd experiment handover: --twin arm: {exc}", file=sys.stderr)
            return EXIT_USAGE
    if not config.twin_buses:
        print(
            f"hubotd experiment handover: {config.source} has no bus on the twin", file=sys.stderr
        )
        return EXIT_USAGE
    camera_fps = getattr(args, "camera_fps", 0.0) or 0.0
    if camera_fps and not (getattr(args, "record", False) and args.physics == "pybullet"):
        print(
            "hubotd experiment handover: --camera-fps needs --record and --physics pybullet "
            "(the head camera renders the world)",
            file=sys.stderr,
        )
        return EXIT_USAGE
    if camera_fps < 0 or camera_fps > 100:
        print(f"hubotd experiment handover: --camera-fps {camera_fps}: expected 0 … 100",
              file=sys.stderr)  # fmt: skip
        return EXIT_USAGE
    args.camera_fps = camera_fps
    rate_hz = args.rate_hz or DEFAULT_RATE_HZ
    if not 1.0 <= rate_hz <= 1000.0:
        print(
            f"hubotd experiment handover: --rate-hz {rate_hz}: expected 1 … 1000", file=sys.stderr
        )
        return EXIT_USAGE
    lock = WriterLock(db_path)
    try:
        out.mkdir(parents=True, exist_ok=True)
        db_path.parent.mkdir(parents=True, exist_ok=True)
        lock.acquire()  # one writer per database, as hubotd run
        store = KnowledgeStore(db_path, robot_id=config.robot_id)
    except (OSError, KnowledgeStoreError) as exc:
        lock.release()
        print(f"hubotd experiment handover: {db_path}: {exc}", file=sys.stderr)
        return EXIT_FAILED
    try:
        known = store.meta().get("learning_mode")
        if known is not None and known != mode and store.trial_count() > 0:
            print(
                f"hubotd experiment handover: {db_path} was learned with "
                f"{'--single-fsvf' if known == 'single' else 'multiple FSVFs'}; continue it in "
                "that mode, or give another --db",
                file=sys.stderr,
            )
            return EXIT_USAGE
        known_arm = store.meta().get("arm")
        if known_arm is not None and known_arm != args.arm and store.trial_count() > 0:
            print(
                f"hubotd experiment handover: {db_path} was learned as --arm {known_arm}; "
                f"continue it so, or give another --db",
                file=sys.stderr,
            )
            return EXIT_USAGE
        if args.arm in ("cmaes", "bo") and store.trial_count() > 0:
            print(
                f"hubotd experiment handover: --arm {args.arm} keeps its search in memory, so "
                f"{db_path} (with {store.trial_count()} trials) cannot be continued; give "
                "another --db",
                file=sys.stderr,
            )
            return EXIT_USAGE
        problem = fsvf_target_problem(store, config.fsvf_params())
        if problem is not None:
            print(f"hubotd experiment handover: {problem}", file=sys.stderr)
            return EXIT_USAGE
        store.set_meta("learning_mode", mode)
        store.set_meta("arm", args.arm)
        return _run(args, config, store, db_path, mode, rate_hz)
    finally:
        store.close()
        lock.release()


#: Messages the experiment's recorder may hold for its writer: a lockstep run publishes a
#: state/joints sample every cycle, 35-70 times faster than real time, so the live daemon's
#: 20,000 (20 s of a paced session) would be a second of this one; 200,000 of about 0.5 kB each
#: is 100 MB at most.
RECORD_QUEUE = 200_000


def _recording(out: Path) -> RecordSettings:
    """The run's recording in ``out/recording``: no raw bus traffic, no candump (an export
    needs the trial events, the joints and the commands, not the bytes)."""
    return RecordSettings(out / "recording", raw=False, candump=False, queue_size=RECORD_QUEUE)


def _record_cycles(daemon: Daemon, recorder: Any, camera: Any = None, every: int = 0) -> None:
    """Every cycle's state/joints (measured positions, the commanded goals) in the recording:
    the run has no Zenoh API to publish them, and a dataset wants every frame. With a
    ``camera``, every ``every``-th cycle also its frame (``camera/head``, JPEG)."""
    from hubotd.recording.camera import TOPIC, camera_message

    def record_state(d: Daemon) -> None:
        now = d.now()
        recorder.record_object("state/joints", {"schema": 1, **joints_payload(d, now)})
        if camera is not None and d.cycles % every == 0:
            recorder.record_object(TOPIC, camera_message(camera.render().rgb, now, d.cycles))

    daemon.on_cycle = record_state


def _recorded_events(recorder: Any, context: Mapping[str, str]) -> Any:
    """The trial loop's events into the recording; a trial's ``started`` event carries the
    posture the person offered in and who scores (the synthetic person's file)."""

    def on_event(event: dict[str, Any]) -> None:
        if event.get("event") == "started":
            event = {**event, "posture": context["posture"], "rater": context["rater"]}
        recorder.record_object("trial/events", event)

    return on_event


def _run(
    args: argparse.Namespace,
    config: Any,
    store: KnowledgeStore,
    db_path: Path,
    mode: str,
    rate_hz: float,
) -> int:
    out: Path = args.out
    done_before = store.trial_count()
    spec: PersonSpec = args.person_spec
    if getattr(args, "record", False):
        config = dataclasses.replace(config, record=_recording(out))
    person_seed = derived_seed(args.seed, done_before, 1)
    person = spec.build(person_seed, draw=args.person_draw)
    arm_only = args.twin == "arm"
    twin = TwinOptions(
        physics=args.physics, servos=ARM_JOINTS if arm_only else None, wheels=not arm_only
    )
    app = App(AppConfig(config, twin=twin, rate_hz=rate_hz, paced=False))
    daemon: Daemon | None = None
    loop: HandoverLoop | None = None
    som_before = np.empty((0, 3))
    interrupted = False
    wall_start = time.monotonic()
    display_errors: list[float] = []
    skipped = [0]  # candidates the person skipped or whose score was refused
    results: list[TrialResult] = []
    # The person's own scores of every display: what the learner was given in score mode, and
    # in pairwise mode the measure of the run (the learner hears only choices made from them).
    person_scores: dict[int, list[int]] = {}
    snapshots = RunSnapshots()  # for the figures
    seen_offers: list[Any] = []  # SeenOffer with --target-from vision
    refused = 0  # located targets outside the workspace (the daemon refuses them too)
    try:
        robot = app.open().robot
        assert robot is not None
        daemon = app.daemon_
        app.start_buses()
        # The trial's posture and who scored, for the recording's started events.
        context: dict[str, str] = {"posture": "unknown", "rater": f"synthetic:{spec.name}"}
        recorder = app.recorder
        if recorder is not None:
            camera_every = 0
            camera = None
            if args.camera_fps:
                from hubotd.recording.camera import FRAME_SIZE
                from hubotd.sim_backend.camera import HeadCamera

                assert robot.world is not None  # --camera-fps needs the world (checked)
                camera = HeadCamera(robot.world, *FRAME_SIZE)
                camera_every = max(1, round(rate_hz / args.camera_fps))
            _record_cycles(daemon, recorder, camera, camera_every)
        waiter = LockstepWaiter(daemon)
        offers = None
        if args.target_from == "vision":
            from hubotd.experiments.handover_vision import VisionOffers

            assert robot.world is not None
            offers = VisionOffers(
                robot.world, daemon, waiter, config, derived_seed(args.seed, done_before, 7)
            )
        loop = app.handover_loop(
            store,
            seed=derived_seed(args.seed, done_before, 2),
            waiter=waiter,
            single_fsvf=args.single_fsvf,
            # gp is frozen plus a learned preference: what the GP adds is gp − frozen.
            freeze_fsvf=args.arm in ("frozen", "gp"),
            **({"events": _recorded_events(recorder, context)} if recorder is not None else {}),
        )
        chain = arm("r")
        som_before = loop.som.reference.copy()
        proposer = None
        preference = None
        if args.arm == "gp":
            box = loop.fsvf_params.workspace
            preference = PathPreference(
                (box.lower_array, box.upper_array), chain.positions(loop.rest[None])[0],
                m=loop.iga_params.configurations,
            )  # fmt: skip
            for target_seen, path, score in _scored_paths(store):  # a continued database
                preference.observe(target_seen, path, score)
        if args.arm in BASELINES:
            box = loop.fsvf_params.workspace
            proposer = make_proposer(
                args.arm, chain.positions, loop.limits, BaselineParams(),
                np.random.default_rng(derived_seed(args.seed, done_before, 3)),
                (box.lower_array, box.upper_array), m=loop.iga_params.configurations,
                history=_memory(store) if args.arm == "memory" else (),
            )  # fmt: skip
        csv_path = out / "trials.csv"
        new_csv = not csv_path.exists() or done_before == 0
        progress = Progress(args.trials, sys.stderr, not args.quiet)
        if not new_csv:
            with csv_path.open(newline="") as old:
                header = next(csv.reader(old), [])
            if tuple(header) != CSV_FIELDS:
                raise ConfigError(
                    f"{csv_path} has the columns of an older version ({len(header)}, expected "
                    f"{len(CSV_FIELDS)}); continue this database with another --out"
                )
        box = loop.fsvf_params.workspace
        with csv_path.open("w" if new_csv else "a", newline="") as f:
            writer = csv.writer(f)
            if new_csv:
                writer.writerow(CSV_FIELDS)
            for i in range(args.trials):
                posture, hand = person.offer()
                context["posture"] = posture
                target, target_error = hand, 0.0
                if offers is not None:
                    seen = offers.offer(posture, hand, done_before + i)
                    seen_offers.append(seen)
                    if seen.located is None:
                        offers.leave()
                        progress.update(i + 1, "no hand located")
                        continue
                    target = np.asarray(seen.located.target)
                    hand, target_error = seen.truth, float(seen.error_mm or 0.0)
                    if not np.all((target >= box.lower_array) & (target <= box.upper_array)):
                        refused += 1  # as the daemon's submit_target would
                        offers.leave()
                        progress.update(i + 1, "located hand outside the workspace")
                        continue
                best = [math.inf]

                def scorer(
                    trial: int,
                    h: int,
                    trajectory: np.ndarray,
                    hand_path: np.ndarray,
                    posture: str = posture,
                    target: np.ndarray = target,
                    hand: np.ndarray = hand,
                    target_error: float = target_error,
                    best: list[float] = best,
                ) -> int | None:
                    # The person judges the motion the twin displayed, as its encoders measured
                    # it once per control cycle (not the plan): the hand's path from the first
                    # cycle after the candidate was sent to its arrival.
                    assert loop is not None
                    measured = loop.last_display
                    joints = measured[1:] if len(measured) > 2 else measured
                    seen = chain.positions(joints)
                    error_mm = 1000.0 * float(np.linalg.norm(seen[-1] - hand_path[-1]))
                    display_errors.append(error_mm)
                    # Against where the hand really is: a misread target costs what it would
                    # with a human.
                    index = person.asked
                    score = person.score(
                        {"posture": posture, "target": hand, "t": np.arange(len(seen)) / rate_hz,
                         "hand": seen, "joints": joints, "index": index}
                    )  # fmt: skip
                    _check_failures(person)
                    if score is None:
                        skipped[0] += 1
                        return None
                    if preference is not None:  # what the learner planned, and its score
                        preference.observe(target, hand_path, score)
                    person_scores.setdefault(trial, []).append(score)
                    best[0] = min(best[0], score)
                    writer.writerow(
                        [trial, h, loop.current_unit, posture, *np.round(target, 4).tolist(),
                         score, int(best[0]), round(error_mm, 2), args.arm,
                         *np.round(hand, 4).tolist(), round(target_error, 2)]
                    )  # fmt: skip
                    return score

                value: ValueModel | None = None
                if args.arm == "oracle":
                    value = PersonOracle(person, posture, hand)
                if preference is not None and preference.ready:
                    value = preference.value_model(target)
                if loop.pairwise:
                    before: list[int | None] = [None]  # the person's score of candidate h − 1

                    def chooser(
                        trial: int,
                        h: int,
                        trajectory: np.ndarray,
                        hand_path: np.ndarray,
                        scorer: Any = scorer,
                        before: list[int | None] = before,
                    ) -> str | None:
                        # The same person answers another question: which of the last two
                        # displays they would score better, from their own (noisy) scores.
                        now = scorer(trial, h, trajectory, hand_path)
                        previous, before[0] = before[0], now
                        if h == 1 or now is None or previous is None:
                            return None
                        return prefer(previous, now)

                    result = loop.run_trial(
                        target, label=posture, value_model=value, chooser=chooser
                    )
                else:
                    result = loop.run_trial(
                        target, scorer=scorer, label=posture, value_model=value,
                        proposer=proposer,
                    )  # fmt: skip
                if offers is not None:
                    offers.leave()
                results.append(result)
                if not args.no_plots:
                    snapshots.record(result, loop)
                f.flush()
                recent = [s for r in results[-20:] for s in r.scores]
                shown = (
                    f"avg score {statistics.fmean(recent):.2f} (last 20)" if recent else "no score"
                )
                progress.update(i + 1, shown)
    except KeyboardInterrupt:
        interrupted = True
        print("\nhubotd experiment handover: interrupted; writing what was done", file=sys.stderr)
    except (ConfigError, RuntimeError, OSError, PersonFileError) as exc:
        print(f"hubotd experiment handover: {exc}", file=sys.stderr)
        return EXIT_FAILED
    finally:
        sim_s = daemon.now() if daemon is not None else 0.0
        app.close()
        recorded = app.recorder.stats() if app.recorder is not None else None

    if loop is None:  # interrupted before the first trial
        return EXIT_INTERRUPTED
    summary = _summary(
        args, store, db_path, mode, rate_hz, person, person_seed, loop, results, person_scores
    )
    write_timing(out, time.monotonic() - wall_start, sim_s)
    summary["run"].update(
        {
            "simulated_s": round(sim_s, 2),
            "interrupted": interrupted,
            "skipped": skipped[0],
            "person_failures": person.failures,
            "display_error_mm": {
                "median": _percentile(display_errors, 50),
                "p95": _percentile(display_errors, 95),
                "max": max(display_errors, default=None),
            },
        }
    )
    summary["target_error_mm"] = _target_errors(seen_offers, refused) if seen_offers else None
    if recorded is not None:
        # What does not depend on the machine or the hour (the file's name has the start time).
        kept = {k: recorded.get(k) for k in ("written", "dropped", "files")}
        summary["recording"] = {"directory": str(out / "recording"), **kept}
        if recorded.get("dropped"):
            print(
                f"hubotd experiment handover: the recording dropped {recorded['dropped']} "
                "messages (the writer fell behind): an export of it misses those samples",
                file=sys.stderr,
            )
    if args.arm == "oracle":
        summary["bound"] = ORACLE_NOTE
    if not args.no_plots:
        summary["plots"], summary["plots_not_drawn"] = _plots(
            args, store, loop, som_before, summary, snapshots
        )
    write_json_atomic(out / "summary.json", summary)
    if not args.quiet:
        if args.arm == "oracle":
            print(f"hubotd experiment handover: {ORACLE_NOTE}", file=sys.stderr)
        for b in summary["blocks"]:
            print(
                f"trials {b['first']}-{b['last']}: avg score {b['avg_score']:.2f}, "
                f"avg best {b['avg_best_score']:.2f}, evaluations to best "
                f"{b['avg_evals_to_best']:.2f}",
                file=sys.stderr,
            )
    return EXIT_INTERRUPTED if interrupted else EXIT_OK


def _check_failures(person: Person) -> None:
    """Stop the run (RuntimeError) once too many of the person's scores were refused."""
    if person.asked >= MIN_ASKED and person.failures > MAX_FAILED_SHARE * person.asked:
        raise RuntimeError(
            f"person {person.spec.name}: {person.failures} of {person.asked} scores refused "
            f"(more than {MAX_FAILED_SHARE:.0%}; the log says why); the run stops"
        )


def _memory(store: KnowledgeStore) -> list[tuple[np.ndarray, np.ndarray, int]]:
    """(target, best trajectory, best score) of every finished trial: what the memory
    baseline of a continued database starts from."""
    best: dict[int, EvaluationRecord] = {}
    for e in store.evaluations():
        if e.trial_id not in best or (e.score, e.h) < (best[e.trial_id].score, best[e.trial_id].h):
            best[e.trial_id] = e
    return [
        (np.asarray(t.target), np.asarray(best[t.id].trajectory), best[t.id].score)
        for t in store.trials()
        if t.status == "finished" and t.id in best
    ]


def _scored_paths(store: KnowledgeStore) -> list[tuple[np.ndarray, np.ndarray, int]]:
    """(trial target, planned hand path, score) of every stored evaluation of a finished
    trial: what the gp arm's preference of a continued database starts from."""
    targets = {t.id: np.asarray(t.target) for t in store.trials() if t.status == "finished"}
    return [
        (targets[e.trial_id], np.asarray(e.hand_path), e.score)
        for e in store.evaluations()
        if e.trial_id in targets and e.hand_path is not None
    ]


def _target_errors(offers: Sequence[Any], refused: int) -> dict[str, Any]:
    """``target_error_mm`` of summary.json: the located targets against the true hands."""
    errors = [o.error_mm for o in offers if o.error_mm is not None]
    distances = [o.camera_distance_m for o in offers]
    sources = sorted({o.located.depth_source for o in offers if o.located is not None})

    def rounded(value: float | None, digits: int = 2) -> float | None:
        return None if value is None else round(value, digits)

    return {
        "median": rounded(_percentile(errors, 50)),
        "p95": rounded(_percentile(errors, 95)),
        "max": rounded(max(errors, default=None)),
        "offers": len(offers),
        "located": len(errors),
        "outside_workspace": refused,
        "depth_source": sources,
        "camera_distance_m": {
            "min": round(min(distances), 3),
            "median": rounded(_percentile(distances, 50), 3),
            "max": round(max(distances), 3),
        },
    }


def _summary(
    args: argparse.Namespace,
    store: KnowledgeStore,
    db_path: Path,
    mode: str,
    rate_hz: float,
    person: Person,
    person_seed: int,
    loop: HandoverLoop,
    results: Sequence[TrialResult],
    person_scores: Mapping[int, Sequence[int]],
) -> dict[str, Any]:
    trials = store.trials()
    by_trial: Mapping[int, Sequence[float]] = scores_by_trial(store.evaluations())
    this_run: list[float] = [s for r in results for s in r.scores]
    if loop.pairwise:
        # The learner's scores are its model's estimates, relative to each trial: the run is
        # measured by the person's own scores of the same displays.
        by_trial = person_scores
        this_run = [s for r in results for s in person_scores.get(r.trial, ())]
    return {
        "experiment": "handover",
        "mode": mode,
        "parameters": {
            "trials": args.trials,
            "seed": args.seed,
            "single_fsvf": args.single_fsvf,
            "arm": args.arm,
            "database": str(db_path),
            "physics": args.physics,
            "twin": args.twin,
            "target_from": args.target_from,
            "rate_hz": rate_hz,
            "iga": dataclasses.asdict(loop.iga_params),
            "som": dataclasses.asdict(loop.som_params),
            "fsvf": dataclasses.asdict(loop.fsvf_params),
            "trial_loop": dataclasses.asdict(loop.trial_params),
            "evaluation": dataclasses.asdict(loop.evaluation),
            "person": person.spec.parameters(person_seed, args.person_draw),
            "person_kind": person.spec.kind,
            "person_file": Path(args.person).name,
            "person_draw": args.person_draw,
        },
        "run": {
            "trials": len(results),
            "evaluations": len(this_run),
            # What the person was asked: a score per candidate, or a choice per pair.
            "answers": sum(
                len(r.scores) - (1 if loop.pairwise and r.scores else 0) for r in results
            ),
            "aborted": sum(r.aborted for r in results),
            "avg_score": round(statistics.fmean(this_run), 4) if this_run else None,
        },
        "database": {"trials": len(trials), "evaluations": sum(map(len, by_trial.values()))},
        "blocks": block_summary(trials, by_trial),
    }


#: Fig. 16's trials: the paper shows the single-FSVF comparison's last 30.
FIG16_TRIALS = 30


def _plots(
    args: argparse.Namespace,
    store: KnowledgeStore,
    loop: HandoverLoop,
    som_before: np.ndarray,
    summary: Mapping[str, Any],
    snapshots: RunSnapshots | None = None,
) -> tuple[list[str], dict[str, str]]:
    """Draw the figures in ``args.out``: the files written, and per figure not drawn, why.

    A figure with too little to draw (e.g. fewer than 2 trials) is skipped, and one that fails
    is reported (summary.json's ``plots_not_drawn``, and a log line) instead of raised: a figure
    never costs a run its summary. ``snapshots`` is what the trial loop kept of this run.
    """
    from hubotd.experiments import handover_plots as plots  # matplotlib loads only when plotting

    out: Path = args.out
    snaps = snapshots if snapshots is not None else RunSnapshots()
    trials = [t for t in store.trials() if t.status == "finished"]
    written: list[str] = []
    not_drawn: dict[str, str] = {}
    if not trials:
        return written, {"all": "no finished trial in the database"}
    by_trial = scores_by_trial(store.evaluations())
    grid = loop.som_params.grid_shape

    def skip(name: str, why: str) -> None:
        not_drawn[name] = why
        if not args.quiet:
            print(f"hubotd experiment handover: {name} not drawn: {why}", file=sys.stderr)

    def draw(name: str, figure: Any, *data: Any, **options: Any) -> None:
        try:
            figure(out / name, *data, **options)
        except Exception as exc:  # a figure is never worth the run's summary
            log.error("%s failed", name, exc_info=True)
            (out / name).unlink(missing_ok=True)
            skip(name, f"failed: {type(exc).__name__}: {exc}")
            return
        written.append(name)

    baseline = args.arm in BASELINES  # no SOM, no FSVF: only the scores are drawn
    if baseline:
        for name in ("fig07_08_som.png", "fig10_units.png", "fig11_unit_distance.png",
                     "fig13_fsvf.png", "fig13d_fsvf_over_time.png"):  # fmt: skip
            skip(name, f"--arm {args.arm} is a baseline: it has no SOM and no FSVF")
    if not args.single_fsvf and not baseline:
        draw(
            "fig07_08_som.png",
            plots.plot_som,
            som_before,
            loop.som.reference,
            grid,
            np.array([t.target for t in trials]),
            [t.label or "" for t in trials],
        )
        # Fig. 10 is the history of the units the SOM selected. The single-FSVF comparison has
        # no SOM: every trial uses unit 0, so the figure would be a flat line saying only what
        # summary.json's mode (and trials.csv's unit column) already say, under a title that
        # would be wrong. It is not drawn, as Figs 7-8 are not.
        draw(
            "fig10_units.png",
            plots.plot_unit_history,
            [t.unit for t in trials],
            loop.som_params.units,
        )
        name = "fig11_unit_distance.png"
        choice = plots.fig11_unit(grid, snaps.units)
        if len(snaps.trials) < 2:
            skip(name, f"{len(snaps.trials)} trial(s) in this run; the figure needs 2")
        elif choice is None:
            skip(name, f"no unit of the grid {grid} has a neighbour")
        else:
            unit11, why = choice
            before = snaps.trials[0] - 1
            draw(
                name,
                plots.plot_unit_distance,
                [before, *snaps.trials],
                [som_before, *snaps.references],
                grid,
                unit11,
                why=f"{why}; at trial {before}, the map before this run",
            )
    unit = Counter(t.unit for t in trials).most_common(1)[0][0]
    unit_evals = [(t.id, s) for t in trials if t.unit == unit for s in by_trial.get(t.id, [])]
    draw(
        "fig12_unit_scores.png",
        plots.plot_unit_scores,
        unit,
        [t for t, _ in unit_evals],
        [s for _, s in unit_evals],
    )
    stored = store.best_trajectory(unit)
    chain = arm("r")
    start = chain.positions(np.zeros((1, len(ARM_JOINTS))))[0]
    hand_path = None if stored is None else chain.positions(np.asarray(stored.trajectory))
    stored_trial = None if stored is None else store.trial(stored.trial_id)
    target = stored_trial.target if stored_trial is not None else trials[-1].target
    fsvf = loop.fsvf_for(unit)
    # An FSVF learned against the unit's usual score is drawn relative to it (its contrasts are
    # a few hundredths, invisible on the S/10 scale).
    params = loop.fsvf_params
    relative = params.initial_value if params.target == "baseline" else None
    # Fig. 13d: the same unit's FSVF over this run's trials that used it.
    own = [
        (t, w)
        for t, u, w in zip(snaps.trials, snaps.units, snaps.weights, strict=True)
        if u == unit
    ]
    if not baseline:  # a baseline has no FSVF to draw (said in plots_not_drawn above)
        draw(
            "fig13_fsvf.png",
            plots.plot_fsvf_boxes,
            fsvf.centres,
            fsvf.weights,
            hand_path,
            start,
            np.asarray(target),
            unit,
            relative_to=relative,
        )
        if len(own) < 2:
            skip(
                "fig13d_fsvf_over_time.png",
                f"unit {unit + 1} (counted from 1) ran {len(own)} trial(s) in this run; the "
                "figure needs 2",
            )
        else:
            draw(
                "fig13d_fsvf_over_time.png",
                plots.plot_fsvf_over_time,
                fsvf.centres,
                [t for t, _ in own],
                [w for _, w in own],
                unit,
                relative_to=relative,
            )
    label = "single FSVF" if args.single_fsvf else args.arm if baseline else "multiple FSVFs"
    runs: dict[str, Any] = {label: summary["blocks"]}
    if args.compare is not None:
        try:
            other = json.loads((args.compare / "summary.json").read_text())
            arm_name = other.get("parameters", {}).get("arm")
            label = {"single": "single FSVF", "baseline": arm_name}.get(
                other.get("mode"), "multiple FSVFs"
            )
            if label in runs:
                label += f" ({args.compare.name})"
            runs[label] = other["blocks"]
        except (OSError, ValueError, KeyError) as exc:
            print(f"hubotd experiment handover: --compare {args.compare}: {exc}", file=sys.stderr)
    draw("fig14_15_blocks.png", plots.plot_blocks, runs)
    if args.single_fsvf:
        last = [t for t in trials if by_trial.get(t.id)][-FIG16_TRIALS:]
        if len(last) < 2:
            skip("fig16_single_fsvf.png", f"{len(last)} finished trial(s); the figure needs 2")
        else:
            paths = []
            for t in last:  # the hand path of each trial's best evaluation (the first to reach it)
                best = min(store.evaluations(t.id), key=lambda e: (e.score, e.h))
                paths.append(chain.positions(np.asarray(best.trajectory)))
            single = loop.fsvf_for(0)
            draw(
                "fig16_single_fsvf.png",
                plots.plot_single_fsvf,
                single.centres,
                single.weights,
                [t.id for t in last],
                paths,
                np.array([t.target for t in last]),
                start,
                [by_trial[t.id] for t in last],
                relative_to=relative,
            )
    return written, not_drawn
