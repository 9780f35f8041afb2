"""``hubotd experiment imitation``: the imitation paper's experiment (seed 2004 §3) on the twin.

The twin (PyBullet behind the emulated servos, lockstep with the daemon's cycles) holds a simulated
person wearing the blue glove. For each of N gestures the person stands somewhere in front of the
robot (a new bearing each time, so it has to be found) and the robot runs the behaviour coordination
of :mod:`hubotd.behaviours.coordinator`: human search (head sweep, differential extraction, visual
tracking, base turns) → imitative learning (the person performs the gesture; SSGA-1 over T
head-camera frames, SNN, gesture SOM, SSGA-2, the imitation displayed on the arm) → interaction (the
person performs the same kind again; the robot recognises it and replays what it stored). Gesture
kinds cycle through right-to-left and top-to-bottom (the paper's cases 1 and 2), circle and wave,
each with its own size, speed and noise.

Outputs in ``--out DIR``: ``summary.json`` (``detection_error_px`` median/p95 against the
glove's projected ground truth, ``gesture_ari`` and ``gesture_purity`` of the learned gestures'
clustering by the final gesture SOM, ``imitation_error`` median/p95 — docs/imitation.md defines
it — the recognition accuracy of the interaction phase, and ``snn_ablation``: the run's hand
paths replayed through the spiking network and the gesture SOM alone, with and without Hebbian
learning and with the paper's plain pulse sum, :func:`snn_ablation`), ``gestures.csv`` (one row
per gesture), ``gestures/NNN.csv`` (per gesture: each frame's detection and ground truth, and the
robot's measured hand path), ``timing.json`` (the wall time: the one output that depends on the
machine, kept apart so that the same arguments and seed give every other file byte for byte),
and PNGs: the person's motion and the robot's imitation as
snapshot strips for the first right-to-left and top-to-bottom gestures (the paper's Figs 10-11),
the behaviour modes over time (Fig. 12, ``fig12_modes.png``; the spans in ``summary.json``'s
``timeline``),
and the hand paths against the robot hand paths.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import logging
import math
import statistics
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hubotd.behaviours.modes import Mode, ModeMachine, TransitionTable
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
from hubotd.knowledge.gesture_som import GestureSOMParams, adjusted_rand_index, purity
from hubotd.knowledge.snn import SNNParams, pulse_change
from hubotd.knowledge.store import KnowledgeStore, KnowledgeStoreError, WriterLock

if TYPE_CHECKING:
    from hubotd.perception.sources import Frame
    from hubotd.sim_backend.camera import HeadCamera
    from hubotd.sim_backend.people import SimulatedPerson

log = logging.getLogger("hubotd.experiment")

#: The experiment's protocol as selection probabilities: each gesture is learned, then answered.
PROTOCOL = {
    "search": {"imitation": 1.0, "interaction": 0.0},
    "imitation": {"interaction": 1.0, "search": 0.0},
    "interaction": {"search": 1.0, "imitation": 0.0},
}

KINDS = ("right-to-left", "top-to-bottom", "circle", "wave")

#: The robot starts watching this long (s) before the stroke begins: a person starts a gesture
#: once they see the robot attending, not at the robot's first frame.
LEAD_S = 0.2


class _RecordingSource:
    """The head camera, recording each frame's ground truth: where the glove projects."""

    def __init__(self, camera: HeadCamera, person: list[SimulatedPerson]) -> None:
        from hubotd.perception.sources import TwinCameraSource

        self.inner = TwinCameraSource(camera)
        self.camera = camera
        self.person = person  # the current person (replaced between gestures)
        self.truth: list[tuple[float, float, float]] = []  # (t, u, v)

    def read(self, timeout: float | None = None) -> Frame | None:
        frame = self.inner.read(timeout)
        if frame is not None and self.person:
            uv = self.camera.project(self.person[0].hand_position()[None])[0]
            self.truth.append((frame.timestamp, float(uv[0]), float(uv[1])))
        return frame

    def close(self) -> None:
        self.inner.close()


def _render_view(world: Any, eye: Sequence[float], target: Sequence[float]) -> np.ndarray:
    """An RGB image (240 × 320) of the twin from a third-person viewpoint."""
    import pybullet as pb

    with world.lock:
        world.sync()
        view = pb.computeViewMatrix(list(eye), list(target), [0.0, 0.0, 1.0])
        proj = pb.computeProjectionMatrixFOV(38.0, 320 / 240, 0.05, 10.0)
        _w, _h, rgba, _d, _s = pb.getCameraImage(
            320, 240, view, proj, renderer=pb.ER_TINY_RENDERER, physicsClientId=world.client
        )
    return np.asarray(rgba, dtype=np.uint8).reshape(240, 320, 4)[..., :3].copy()


def run_imitation(args: argparse.Namespace) -> int:
    logging.basicConfig(
        level=logging.WARNING, stream=sys.stderr, format="%(levelname)s %(name)s: %(message)s"
    )
    if args.gestures < 1:
        print(f"hubotd experiment imitation: --gestures {args.gestures}: expected >= 1",
              file=sys.stderr)  # fmt: skip
        return EXIT_USAGE
    rate_hz = args.rate_hz or DEFAULT_RATE_HZ
    if not 10.0 <= rate_hz <= 1000.0:
        print(f"hubotd experiment imitation: --rate-hz {rate_hz}: expected 10 … 1000",
              file=sys.stderr)  # fmt: skip
        return EXIT_USAGE
    try:
        config = load_config(args.config or sim_config_path())
    except ConfigError as exc:
        print(f"hubotd experiment imitation: {exc}", file=sys.stderr)
        return EXIT_USAGE
    out: Path = args.out
    db_path: Path = args.db or out / "knowledge.db"
    lock = WriterLock(db_path)
    try:
        (out / "gestures").mkdir(parents=True, exist_ok=True)
        db_path.parent.mkdir(parents=True, exist_ok=True)
        lock.acquire()  # one writer per database, as hubotd run
        store = KnowledgeStore(db_path, robot_id=config.robot_id)
    except (OSError, KnowledgeStoreError) as exc:
        lock.release()
        print(f"hubotd experiment imitation: {db_path}: {exc}", file=sys.stderr)
        return EXIT_FAILED
    try:
        return _run(args, config, store, rate_hz)
    finally:
        store.close()
        lock.release()


def _run(args: argparse.Namespace, config: Any, store: KnowledgeStore, rate_hz: float) -> int:
    from hubotd.app import CAMERA_SIZE, App, AppConfig, TwinOptions
    from hubotd.behaviours.coordinator import BehaviourCoordinator
    from hubotd.behaviours.handover import LockstepWaiter
    from hubotd.behaviours.imitation import GestureMemory, imitation_error
    from hubotd.perception.ssga1 import HandDetector
    from hubotd.sim_backend.camera import HeadCamera
    from hubotd.sim_backend.people import SimulatedPerson

    out: Path = args.out
    rng = np.random.default_rng(derived_seed(args.seed, store.gesture_count(), 3))
    # The service's assembly, so the e-stop and stop policies are the configuration's too.
    app = App(AppConfig(config, twin=TwinOptions(), rate_hz=rate_hz, paced=False)).open()
    assert app.robot is not None
    world = app.robot.world
    assert world is not None
    camera = HeadCamera(world, *CAMERA_SIZE)  # §3: the paper's image size
    people: list[SimulatedPerson] = []
    source = _RecordingSource(camera, people)
    daemon = app.daemon_
    rows: list[dict[str, Any]] = []
    captures: list[Capture] = []  # what the memory learned and recognised, for snn_ablation
    timeline: list[dict[str, Any]] = []  # each mode's activity: simulated start, end, event
    all_errors: list[float] = []
    strips: dict[str, dict[str, Any]] = {}
    interrupted = False
    wall = time.monotonic()
    try:
        app.start_buses()
        waiter = LockstepWaiter(daemon)
        im = config.imitation
        memory = GestureMemory(
            store, snn=im.snn, som=im.gesture_som, ssga2=im.ssga2, mapping=im.mapping,
            seed=derived_seed(args.seed, 4),
        )  # fmt: skip
        machine = ModeMachine(
            TransitionTable.from_mapping(PROTOCOL), np.random.default_rng(args.seed)
        )
        current: dict[str, Any] = {}

        def on_phase(phase: str) -> None:
            person = people[0]
            if phase == "search":
                # The person waves to get the robot's attention (what moves is what it finds).
                person.gesture("wave", speed=0.5, size=0.2)
                return
            # The person gets ready and starts the gesture as the robot starts to watch: the
            # hand moves to the gesture's start (not part of the gesture), then the stroke.
            v = current["variation"]
            motion = person.gesture(
                current["kind"], speed=v["speed"], noise=v["noise"], size=v["size"]
            )
            current[phase + "_motion"] = motion
            lead = motion.start - world.sim_time - LEAD_S  # the person runs on the twin's clock
            if lead > 0:
                waiter.wait_until(lambda: False, lead)

        coordinator = BehaviourCoordinator(
            daemon, source, memory, waiter, params=im.behaviour, glove=im.glove,
            motion=im.motion, machine=machine, on_phase=on_phase,
            detector=HandDetector(im.ssga1, np.random.default_rng(derived_seed(args.seed, 5))),
        )  # fmt: skip
        kinds = [KINDS[i % 4] for i in range(args.gestures)]
        order = rng.permutation(args.gestures) if args.gestures > 4 else np.arange(args.gestures)
        kinds = [kinds[i] for i in order]
        progress = Progress(args.gestures, sys.stderr, not args.quiet)
        for i, kind in enumerate(kinds):
            for person in people:
                person.remove()
            people[:] = [
                SimulatedPerson(
                    world, distance=float(rng.uniform(0.75, 0.9)),
                    bearing=float(rng.uniform(-0.6, 0.6)), seed=derived_seed(args.seed, i, 6),
                )
            ]  # fmt: skip
            current.clear()
            current["kind"] = kind
            current["variation"] = {
                "speed": float(rng.uniform(0.9, 1.2)),
                "noise": float(rng.uniform(0.0, 0.01)),
                "size": float(rng.uniform(0.22, 0.3)),
            }
            coordinator.label = kind
            machine.force(Mode.SEARCH)
            record = _episode(coordinator, source, kind, current, imitation_error)
            record["gesture"] = i + 1
            rows.append(record)
            all_errors.extend(record.pop("_errors"))
            for span in record.pop("_timeline"):
                timeline.append({**span, "gesture": i + 1, "kind": kind})
            _write_gesture_csv(out / "gestures" / f"{i + 1:03d}.csv", record.pop("_frames"))
            if kind not in strips and record.get("_learned") is not None and kind in KINDS[:2]:
                strips[kind] = {"capture": record["_capture"], "learned": record["_learned"]}
            record.pop("_capture", None)
            record.pop("_learned", None)
            captures.append(
                Capture(kind, record.pop("_imitation_path", None),
                        record.pop("_interaction_path", None))
            )  # fmt: skip
            progress.update(i + 1, f"{kind}: unit {record['unit']}")
        # Strips of the paper's cases 1 and 2: the robot shows its imitation once more, filmed
        # from where the person stood (who steps away so as not to hide the robot).
        for person in people:
            person.remove()
        people.clear()
        for strip in strips.values():
            strip["robot"] = _film_display(coordinator, world, strip["learned"].trajectory)
    except KeyboardInterrupt:
        interrupted = True
    except (ConfigError, RuntimeError, OSError) as exc:
        print(f"hubotd experiment imitation: {exc}", file=sys.stderr)
        return EXIT_FAILED
    finally:
        sim_s = daemon.now()
        app.close()

    summary = _summary(args, config, store, rows, all_errors, rate_hz, captures)
    write_timing(out, time.monotonic() - wall, sim_s)
    summary["timeline"] = timeline
    summary["run"] = {
        "simulated_s": round(sim_s, 2),
        "interrupted": interrupted,
    }
    _write_rows(out / "gestures.csv", rows)
    if not args.no_plots and rows:
        from hubotd.experiments import imitation_plots

        summary["plots"] = imitation_plots.write_all(out, strips, rows, timeline)
    write_json_atomic(out / "summary.json", summary)
    if not args.quiet:
        print(_sentence(summary, out), file=sys.stderr)
    return EXIT_INTERRUPTED if interrupted else EXIT_OK


def _sentence(summary: dict[str, Any], out: Path) -> str:
    """The run in one sentence (the figures themselves are in summary.json)."""

    def num(value: Any, digits: int = 2) -> str:
        return "n/a" if value is None else f"{value:.{digits}f}"

    detection = (summary["detection_error_px"] or {}).get("median")
    imitation = (summary["imitation_error"] or {}).get("median")
    recognised = summary["interaction_recognised"]
    return (
        f"{summary['found']} of {summary['gestures']} persons found and {summary['learned']} "
        f"gestures learned: hand detection error {num(detection, 1)} px (median), gesture "
        f"clustering ARI {num(summary['gesture_ari'])}, imitation error {num(imitation)} "
        f"(median; 0 = the same shape, above 1 a different one), "
        f"{'n/a' if recognised is None else f'{100 * recognised:.0f} %'} of the interaction "
        f"showings recognised; the figures are in {out / 'summary.json'}"
    )


def _episode(
    coordinator: Any, source: _RecordingSource, kind: str, current: dict[str, Any], error_fn: Any
) -> dict[str, Any]:
    """Search → imitation → interaction for one gesture; the record of what happened."""
    record: dict[str, Any] = {"kind": kind, "found": False, "unit": None, "recognised": None,
                              "known": False, "imitation_error": None, "detections": 0}  # fmt: skip
    frames: list[dict[str, Any]] = []
    errors: list[float] = []
    timeline: list[dict[str, Any]] = []
    for _ in range(3):  # search, imitation, interaction (the protocol's cycle)
        mode = coordinator.mode
        start = len(source.truth)
        began = coordinator.daemon.now()
        outcome = coordinator.step()
        ended = coordinator.daemon.now()
        timeline.append(
            {"mode": mode.value, "t0": round(began, 3), "t1": round(ended, 3),
             "event": outcome.event, "label": _what_happened(outcome)}
        )  # fmt: skip
        truth = source.truth[start:]
        if outcome.capture is not None:
            # Each captured frame's detection against the last ground truth taken with it.
            t_of = {round(t, 6): (u, v) for t, u, v in truth}
            for t, uv in zip(outcome.capture.times, outcome.capture.path_px, strict=True):
                gt = t_of.get(round(t, 6))
                row = {"phase": mode.value, "t": round(t, 4), "u": uv[0], "v": uv[1],
                       "u_true": gt[0] if gt else math.nan,
                       "v_true": gt[1] if gt else math.nan}  # fmt: skip
                if gt is not None and not math.isnan(uv[0]) and not math.isnan(gt[0]):
                    err = math.hypot(uv[0] - gt[0], uv[1] - gt[1])
                    row["error_px"] = err
                    errors.append(err)
                frames.append(row)
        if mode is Mode.SEARCH:
            record["found"] = outcome.event == "human_found"
            record["search_looks"] = outcome.looks
            if not record["found"]:
                break
        elif mode is Mode.IMITATION and outcome.learned is not None:
            learned = outcome.learned
            record["unit"] = learned.unit
            record["detections"] = outcome.capture.detections
            record["_capture"] = outcome.capture
            record["_learned"] = learned
            record["_imitation_path"] = np.array(outcome.capture.path_px, dtype=np.float64)
            human = coordinator.memory.mapping.map(outcome.capture.path_px)
            # The imitation proper starts at its first configuration: the arm's way there from
            # its rest pose is not part of the gesture (as the person's approach is not).
            shown = np.asarray(outcome.robot_hand_path)
            gap = np.linalg.norm(shown - learned.hand_path[0], axis=1)
            near = np.nonzero(gap < 0.02)[0]  # the first pass near it (a circle ends there too)
            first = int(near[0]) if near.size else int(np.argmin(gap))
            robot = shown[first:] if len(shown) - first >= 2 else shown
            record["imitation_error"] = error_fn(human, robot)
            record["human_path"] = human[~np.isnan(human).any(axis=1)].round(4).tolist()
            record["robot_path"] = np.asarray(robot).round(4).tolist()
            for p in robot:
                frames.append({"phase": "display", "x": p[0], "y": p[1], "z": p[2]})
        elif mode is Mode.INTERACTION and outcome.recognition is not None:
            record["recognised"] = outcome.recognition.unit
            record["known"] = outcome.recognition.known
            record["_interaction_path"] = np.array(outcome.capture.path_px, dtype=np.float64)
        elif mode is not Mode.SEARCH:
            break  # the hand was not seen: the episode ends
    record["_errors"] = errors
    record["_frames"] = frames
    record["_timeline"] = timeline
    return record


def _what_happened(outcome: Any) -> str:
    """How one mode's activity ended, in words (Fig. 12's labels)."""
    if outcome.learned is not None:
        return f"imitated, unit {outcome.learned.unit + 1}"
    if outcome.recognition is not None:
        r = outcome.recognition
        return f"recognised, unit {r.unit + 1}" if r.known else "not recognised"
    return str(outcome.event).replace("_", " ")


def _film_display(
    coordinator: Any, world: Any, trajectory: np.ndarray
) -> list[tuple[float, np.ndarray]]:
    """The arm going through ``trajectory``, filmed from in front of the robot at each
    configuration (the paper's Figs 10-11 (5)-(8)): (seconds since the first, image)."""
    from hubotd.behaviours.imitation import ARM_JOINTS
    from hubotd.service.daemon import MoveJoints

    daemon = coordinator.daemon
    x, y, yaw = world.base_pose()
    # In front of the robot, a little to its right, at a person's eye height, looking at the
    # right shoulder.
    view = yaw - 0.25
    eye = [x + 1.3 * math.cos(view), y + 1.3 * math.sin(view), 1.25]
    shoulder = [x + 0.19 * math.sin(yaw), y - 0.19 * math.cos(yaw), 0.95]
    shots: list[tuple[float, np.ndarray]] = []
    began = 0.0
    # The arm first goes to the imitation's first configuration, unfilmed (like the person's
    # approach, it is not part of the gesture); then to each configuration in turn, filmed on
    # arrival with the time since the first: the strip shows the stroke, not the rise to it.
    for k, q in enumerate(trajectory):
        daemon.submit(MoveJoints((dict(zip(ARM_JOINTS, map(float, q), strict=True)),)))

        def near(q: np.ndarray = q) -> bool:
            now = np.array([daemon.positions.get(n, 0.0) for n in ARM_JOINTS])
            return bool(np.all(np.abs(now - q) < 0.02))

        coordinator.waiter.wait_until(near, 5.0)
        if k == 0:
            began = daemon.now()
        shots.append((daemon.now() - began, _render_view(world, eye, shoulder)))
    daemon.submit(MoveJoints((dict.fromkeys(ARM_JOINTS, 0.0),)))
    coordinator.waiter.wait_until(lambda: False, 3.0)
    return shots


def _write_gesture_csv(path: Path, frames: list[dict[str, Any]]) -> None:
    fields = ["phase", "t", "u", "v", "u_true", "v_true", "error_px", "x", "y", "z"]
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        for row in frames:
            writer.writerow({k: _fmt(row.get(k)) for k in fields})


def _fmt(value: Any) -> Any:
    if isinstance(value, float):
        return "" if math.isnan(value) else round(value, 4)
    return "" if value is None else value


def _write_rows(path: Path, rows: list[dict[str, Any]]) -> None:
    fields = ["gesture", "kind", "found", "search_looks", "detections", "unit", "recognised",
              "known", "imitation_error"]  # fmt: skip
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: _fmt(row.get(k)) for k in fields})


def _stats(values: Sequence[float]) -> dict[str, float | None]:
    if not values:
        return {"median": None, "p95": None, "n": 0}
    return {
        "median": round(float(np.median(values)), 4),
        "p95": round(float(np.percentile(values, 95)), 4),
        "n": len(values),
    }


def _summary(
    args: argparse.Namespace,
    config: Any,
    store: KnowledgeStore,
    rows: list[dict[str, Any]],
    errors: list[float],
    rate_hz: float,
    captures: Sequence[Capture],
) -> dict[str, Any]:
    from hubotd.behaviours.imitation import GestureMemory

    learned = [r for r in rows if r["unit"] is not None]
    # The clustering: every learned gesture's path through the final SNN and SOM.
    im = config.imitation
    memory = GestureMemory(store, snn=im.snn, som=im.gesture_som, ssga2=im.ssga2,
                           mapping=im.mapping)  # fmt: skip
    gestures = store.gestures()
    labels = [g.label or "" for g in gestures]
    final_units = [memory.recognise(g.path).unit for g in gestures]
    interactions = [(r["kind"], r["recognised"], r["known"]) for r in rows
                    if r["recognised"] is not None]  # fmt: skip
    scores = _scores(labels, final_units, interactions)
    imitation = [r["imitation_error"] for r in learned if r["imitation_error"] is not None]
    ablation = snn_ablation(captures, im.snn, im.gesture_som, derived_seed(args.seed, 4))
    ablation["matches_run"] = all(
        ablation["variants"]["hebbian_on"][k] == scores[k]
        for k in ("gesture_ari", "interaction_recognised")
    )
    return {
        "experiment": "imitation",
        "parameters": {
            "gestures": args.gestures,
            "seed": args.seed,
            "rate_hz": rate_hz,
            "image_size": [160, 120],
            "kinds": list(KINDS),
        },
        "gestures": len(rows),
        "found": sum(bool(r["found"]) for r in rows),
        "learned": len(learned),
        "detection_error_px": _stats(errors),
        **scores,
        "imitation_error": _stats(imitation),
        "snn_ablation": ablation,
        "database": {"gestures": store.gesture_count()},
    }


def _scores(
    labels: Sequence[str], final_units: Sequence[int], interactions: Sequence[tuple[str, int, bool]]
) -> dict[str, Any]:
    """The recognition scores of summary.json (the run's and each ablation variant's).

    ``labels``/``final_units``: each learned gesture's kind and the unit the final SNN and SOM
    give its path; ``interactions``: (kind, unit, known) of each interaction showing as it was
    recognised then. A showing counts as recognised when it was known and went to the unit its
    kind's learned gestures chose (their most common final unit).
    """
    by_kind: dict[str, list[int]] = {}
    for lab, unit in zip(labels, final_units, strict=True):
        by_kind.setdefault(lab, []).append(unit)
    majority = {k: statistics.mode(v) for k, v in by_kind.items()}
    correct = [unit == majority.get(kind) and known for kind, unit, known in interactions]
    return {
        "gesture_ari": round(adjusted_rand_index(labels, final_units), 4) if labels else None,
        "gesture_purity": round(purity(labels, final_units), 4) if labels else None,
        "units_by_kind": {k: sorted(set(v)) for k, v in by_kind.items()},
        "interaction_recognised": (round(sum(correct) / len(correct), 4) if correct else None),
    }


@dataclasses.dataclass(frozen=True, slots=True)
class Capture:
    """One gesture's hand paths (T, 2) px as the memory got them: the imitation capture it
    learned, the interaction capture it recognised (``None`` where it got none)."""

    kind: str
    imitation: np.ndarray | None
    interaction: np.ndarray | None


#: The ablation's variants: (Hebbian learning on, SOM time bins; None = the configured ones).
ABLATION_VARIANTS: dict[str, tuple[bool, int | None]] = {
    "hebbian_on": (True, None),  # what the run does
    "hebbian_off": (False, None),  # the weights stay at their initial value
    "one_time_bin": (True, 1),  # the paper's SOM input: each neuron's plain pulse sum
    "one_time_bin_hebbian_off": (False, 1),  # the plain sum of a network that learns nothing
}


def snn_ablation(
    captures: Sequence[Capture], snn: SNNParams, som: GestureSOMParams, seed: int
) -> dict[str, Any]:
    """The run's hand paths replayed through the SNN and the gesture SOM alone, per variant.

    Each variant starts a fresh :class:`~hubotd.behaviours.imitation.GestureRecogniser` from
    ``seed`` (the run's memory seed, so with an empty database at the start ``hebbian_on`` is
    the run itself, step for step) and goes through the captures in the run's order: learn the
    imitation capture, recognise the interaction capture; then every learned path (its frames
    with a hand, as the database keeps it) is clustered by the final SNN and SOM, and scored as
    :func:`_scores` scores the run. Only the network and the map: no robot, no SSGA-2, so every
    variant sees the same inputs. ``learning_effect`` measures what the Hebbian weights do to
    the pulses: the imitation captures run through the ``hebbian_on`` variant's final weights
    and through the initial ones (:func:`~hubotd.knowledge.snn.pulse_change`, and the distance
    between the two SOM inputs, in the units of ``novelty_threshold``).
    """
    from hubotd.behaviours.imitation import GestureRecogniser
    from hubotd.knowledge.gesture_som import pulse_summary

    # (kind, imitation capture, interaction capture or None) of each gesture learned.
    learned: list[tuple[str, np.ndarray, np.ndarray | None]] = [
        (c.kind, c.imitation, c.interaction) for c in captures if c.imitation is not None
    ]
    variants: dict[str, Any] = {}
    runs: dict[str, GestureRecogniser] = {}
    for name, (hebbian, bins) in ABLATION_VARIANTS.items():
        params = som if bins is None else dataclasses.replace(som, time_bins=bins)
        memory = GestureRecogniser.fresh(snn, params, np.random.default_rng(seed), hebbian=hebbian)
        units: set[int] = set()  # the units that store a trajectory (GestureMemory.trajectories)
        interactions: list[tuple[str, int, bool]] = []
        for kind, imitation, interaction in learned:
            units.add(memory.learn(imitation))
            if interaction is not None:
                unit, _distance, near = memory.recognise(interaction)
                interactions.append((kind, unit, near and unit in units))
        final = [memory.recognise(_with_hand(imitation))[0] for _, imitation, _ in learned]
        scores = _scores([kind for kind, _, _ in learned], final, interactions)
        variants[name] = {
            "hebbian": hebbian,
            "time_bins": params.time_bins,
            "gesture_ari": scores["gesture_ari"],
            "interaction_recognised": scores["interaction_recognised"],
        }
        runs[name] = memory
    # Learned against initial weights on the same paths: the on variant's final network against
    # the off variant's (which never learned).
    changed, shift = [], []
    for _, imitation, _ in learned:
        a = runs["hebbian_off"].pulses(imitation, learn=False)
        b = runs["hebbian_on"].pulses(imitation, learn=False)
        changed.append(pulse_change(a, b))
        x_a, x_b = pulse_summary(a, som.time_bins), pulse_summary(b, som.time_bins)
        shift.append(float(np.linalg.norm(x_a - x_b)))
    weights = runs["hebbian_on"].snn.weights
    effect = {
        "pulses_changed": round(float(np.mean(changed)), 4) if changed else None,
        "som_input_shift": round(float(np.mean(shift)), 4) if shift else None,
        "largest_weight": round(float(weights.max()), 4),
        "largest_input_weight": round(float(np.maximum(weights, 0.0).sum(axis=0).max()), 4),
    }
    interactions_replayed = sum(interaction is not None for _, _, interaction in learned)
    return {
        "replayed": {"gestures": len(learned), "interactions": interactions_replayed},
        "variants": variants,
        "learning_effect": effect,
    }


def _with_hand(path: np.ndarray) -> np.ndarray:
    """The frames of a capture with a hand: the path the database keeps for a gesture."""
    out: np.ndarray = path[~np.isnan(path).any(axis=1)]
    return out
