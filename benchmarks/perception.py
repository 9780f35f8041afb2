"""Hand detection on the twin's head camera: SSGA-1's time per image and pixel error.

Frames are rendered first (TinyRenderer, 160×120 — the paper's size — and 640×480): a standing
person 0.8 m in front of Hubot makes the four gestures of ``sim_backend/people.py`` (speed 1,
1 cm of noise) with the head held on the gesture centre, one frame every 50 ms of simulated
time. Then, timing only the detection:

1. ``ssga1_ms_*``: one image of SSGA-1 in tracking mode (:meth:`HandDetector.detect` on the
   glove mask: the integral image, the re-seed and re-score of the population of 120, then the
   300 evaluations of Table 1, then the centroid of the best star); the first image of each
   gesture, a fresh start, is timed separately (``ssga1_fresh_ms_*``). ``ssga1_with_mask_ms_*``
   adds the HSV threshold (:func:`glove_mask`), the same work as the baseline.
2. Baseline, ``opencv_*``: the usual OpenCV recipe on the same frames — the same HSV threshold
   (``cv2.cvtColor`` + ``cv2.inRange``), ``cv2.findContours``, the largest contour by area and
   the centroid of its ``cv2.moments``.

Error: the distance (px) from the reported centre to the glove's centre projected with the
camera's matrices (``camera.project(person.hand_position())``), over every frame of both sizes
(``*_error_px`` median, ``*_error_p90_px``, and per size).

Prints a table, then one JSON object as the last line. Nothing is asserted on time.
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
import json
import math
import statistics
import time
from dataclasses import dataclass, field

import cv2
import numpy as np
import numpy.typing as npt

from hubotd.perception.glove import GloveParams, glove_mask
from hubotd.perception.ssga1 import HandDetector, SSGA1Params
from hubotd.sim_backend.camera import HeadCamera
from hubotd.sim_backend.people import GESTURES, SimulatedPerson
from hubotd.sim_backend.physics import ActuatorCommand, DriveMode, ManualClock
from hubotd.sim_backend.robot import HUBOT_SERVOS, HUBOT_WHEELS
from hubotd.sim_backend.world import HubotWorld

SIZES = ((160, 120), (640, 480))
FRAME_PERIOD = 0.05  # s of simulated time between frames (a 20 fps camera)
SEED = 2004
Rgb = npt.NDArray[np.uint8]


@dataclass
class Sequence:
    """One gesture's frames at one size, with the ground-truth pixel of the glove in each."""

    size: tuple[int, int]
    kind: str
    frames: list[Rgb] = field(default_factory=list)
    truth: list[tuple[float, float]] = field(default_factory=list)


def hold_robot(world: HubotWorld, pan: float, tilt: float) -> None:
    """Every servo held (the head at pan/tilt), the wheels at zero: a camera that stays put."""
    for name in HUBOT_SERVOS:
        position = {"head_pan": pan, "head_tilt": tilt}.get(name, 0.0)
        actuator = world.actuator(name)
        actuator.set_position(position)
        actuator.command(ActuatorCommand(enabled=True, position=position))
    for name in HUBOT_WHEELS:
        world.actuator(name).command(
            ActuatorCommand(enabled=True, mode=DriveMode.VELOCITY, velocity=0.0)
        )
    world.sync()


def render_sequences(quick: bool) -> list[Sequence]:
    """Every gesture, rendered at every size at the same instants."""
    clock = ManualClock()
    world = HubotWorld(clock)
    try:
        person = SimulatedPerson(world, distance=0.8, seed=SEED)
        cameras = {size: HeadCamera(world, width=size[0], height=size[1]) for size in SIZES}
        eye, _ = next(iter(cameras.values())).pose()
        dx, dy, dz = person.gesture_centre() - eye
        hold_robot(world, math.atan2(dy, dx), -math.atan2(dz, math.hypot(dx, dy)))
        sequences: list[Sequence] = []
        for kind in GESTURES[:1] if quick else GESTURES:
            person.offer_hand(person.gesture_centre(), duration=0.0)
            motion = person.gesture(kind, noise=0.01)  # type: ignore[arg-type]
            seqs = {size: Sequence(size, kind) for size in SIZES}
            while world.sim_time < motion.end + 0.1:
                clock.advance(FRAME_PERIOD)
                world.sync()
                for size, camera in cameras.items():
                    seqs[size].frames.append(camera.render().rgb)
                    u, v = camera.project(person.hand_position()[None, :])[0]
                    seqs[size].truth.append((float(u), float(v)))
            sequences.extend(seqs.values())
        return sequences
    finally:
        world.close()


def opencv_centre(rgb: Rgb, glove: GloveParams) -> tuple[float, float] | None:
    """The baseline: HSV threshold, largest external contour, centroid of its moments."""
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    mask = cv2.inRange(hsv, np.array(glove.lower, np.uint8), np.array(glove.upper, np.uint8))
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    if not contours:
        return None
    moments = cv2.moments(max(contours, key=cv2.contourArea))
    if moments["m00"] <= 0.0:
        return None
    return moments["m10"] / moments["m00"], moments["m01"] / moments["m00"]


def distance(a: tuple[float, float] | None, b: tuple[float, float]) -> float:
    return math.inf if a is None else math.hypot(a[0] - b[0], a[1] - b[1])


@dataclass
class Results:
    track_ms: list[float] = field(default_factory=list)
    fresh_ms: list[float] = field(default_factory=list)
    with_mask_ms: list[float] = field(default_factory=list)
    errors: list[float] = field(default_factory=list)
    opencv_ms: list[float] = field(default_factory=list)
    opencv_errors: list[float] = field(default_factory=list)


def run(sequences: list[Sequence], repeats: int) -> dict[tuple[int, int], Results]:
    params, glove = SSGA1Params(), GloveParams()
    results = {size: Results() for size in SIZES}
    masks = {id(s): [glove_mask(rgb, glove) for rgb in s.frames] for s in sequences}
    for repeat in range(repeats):
        for seq in sequences:
            r = results[seq.size]
            # SSGA-1 on the masks: the first image a fresh start, then tracking.
            detector = HandDetector(params, np.random.default_rng(SEED + repeat))
            for i, (mask, truth) in enumerate(zip(masks[id(seq)], seq.truth, strict=True)):
                t0 = time.perf_counter()
                detection = detector.detect(mask)
                elapsed = (time.perf_counter() - t0) * 1e3
                (r.fresh_ms if i == 0 else r.track_ms).append(elapsed)
                r.errors.append(distance(detection.centre, truth))
            # The whole chain from RGB, the same work as the baseline.
            detector = HandDetector(params, np.random.default_rng(SEED + repeat))
            for rgb in seq.frames:
                t0 = time.perf_counter()
                detector.detect(glove_mask(rgb, glove))
                r.with_mask_ms.append((time.perf_counter() - t0) * 1e3)
            for rgb, truth in zip(seq.frames, seq.truth, strict=True):
                t0 = time.perf_counter()
                centre = opencv_centre(rgb, glove)
                r.opencv_ms.append((time.perf_counter() - t0) * 1e3)
                if repeat == 0:  # deterministic: its error once
                    r.opencv_errors.append(distance(centre, truth))
    return results


def p90(samples: list[float]) -> float:
    return float(np.percentile(samples, 90))


def num(value: float) -> float | None:
    """Rounded for the table and the JSON line; None for a missed detection's infinity (JSON has
    no infinity)."""
    return round(value, 3) if math.isfinite(value) else None


def time_gesture_memory(repeats: int) -> dict[str, object]:
    """SNN + gesture SOM per gesture (T = 40 frames): recognition (no learning) and learning
    (eq. 8 on, one SOM update), against the SNN alone; and SSGA-2's plan for the imitation."""
    from hubotd.knowledge.gesture_som import GestureMap, GestureSOMParams, pulse_summary
    from hubotd.knowledge.snn import SNNParams, SpikingNetwork
    from hubotd.planning.kinematics import arm
    from hubotd.planning.ssga2 import ImageToWorkspace, ImitationGA, SSGA2Params, imitation_targets
    from hubotd.sim_backend.people import GESTURES, gesture_offsets

    rng = np.random.default_rng(0)
    snn = SpikingNetwork(SNNParams())
    som_params = GestureSOMParams()
    som = GestureMap.random(som_params, rng)
    paths = []
    for k in range(8 * max(1, repeats)):
        off = gesture_offsets(GESTURES[k % 4], np.linspace(0.0, 1.0, 40), 0.25)
        paths.append(np.column_stack([80 - 260 * off[:, 0], 60 - 260 * off[:, 1]]))
    learn_ms, recognise_ms, snn_ms = [], [], []
    for path in paths:
        t0 = time.perf_counter()
        snn.reset()
        som.update(pulse_summary(snn.run(path, learn=True), som_params.time_bins))
        learn_ms.append(1e3 * (time.perf_counter() - t0))
        t0 = time.perf_counter()
        snn.reset()
        som.winner(pulse_summary(snn.run(path, learn=False), som_params.time_bins))
        recognise_ms.append(1e3 * (time.perf_counter() - t0))
        t0 = time.perf_counter()
        snn.reset()
        snn.run(path, learn=False)
        snn_ms.append(1e3 * (time.perf_counter() - t0))
    chain = arm("r")
    ga = ImitationGA(SSGA2Params(), chain.positions, np.column_stack([chain.lower, chain.upper]),
                     rng)  # fmt: skip
    plan_ms = []
    for path in paths[:4]:
        targets = imitation_targets(path, ImageToWorkspace(), SSGA2Params().configurations)
        t0 = time.perf_counter()
        ga.plan(np.zeros(4), targets)
        plan_ms.append(1e3 * (time.perf_counter() - t0))
    return {
        "snn_som_learn_ms_per_gesture": round(statistics.median(learn_ms), 3),
        "snn_som_recognise_ms_per_gesture": round(statistics.median(recognise_ms), 3),
        "snn_alone_ms_per_gesture": round(statistics.median(snn_ms), 3),
        "ssga2_plan_ms": round(statistics.median(plan_ms), 2),
        "gesture_frames": 40,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="passes over the frames")
    parser.add_argument("--quick", action="store_true", help="one gesture, one pass: a smoke run")
    args = parser.parse_args()
    quick = bool(args.quick)
    repeats = 1 if quick else max(1, int(args.repeats))

    sequences = render_sequences(quick)
    results = run(sequences, repeats)

    def tag(size: tuple[int, int]) -> str:
        return f"{size[0]}x{size[1]}"

    all_errors = [e for r in results.values() for e in r.errors]
    all_cv_errors = [e for r in results.values() for e in r.opencv_errors]
    result: dict[str, object] = {}
    for size, r in results.items():
        t = tag(size)
        result[f"ssga1_ms_{t}"] = round(statistics.median(r.track_ms), 3)
        result[f"ssga1_p90_ms_{t}"] = round(p90(r.track_ms), 3)
        result[f"ssga1_fresh_ms_{t}"] = round(statistics.median(r.fresh_ms), 3)
        result[f"ssga1_with_mask_ms_{t}"] = round(statistics.median(r.with_mask_ms), 3)
        result[f"ssga1_error_px_{t}"] = num(statistics.median(r.errors))
        result[f"ssga1_error_p90_px_{t}"] = num(p90(r.errors))
        result[f"ssga1_within_3px_{t}"] = round(float(np.mean(np.array(r.errors) <= 3.0)), 4)
        result[f"opencv_ms_{t}"] = round(statistics.median(r.opencv_ms), 3)
        result[f"opencv_p90_ms_{t}"] = round(p90(r.opencv_ms), 3)
        result[f"opencv_error_px_{t}"] = num(statistics.median(r.opencv_errors))
    result.update(
        {
            "ssga1_error_px": num(statistics.median(all_errors)),
            "ssga1_error_p90_px": num(p90(all_errors)),
            "opencv_error_px": num(statistics.median(all_cv_errors)),
            "opencv_error_p90_px": num(p90(all_cv_errors)),
            "frames_per_size": len(results[SIZES[0]].opencv_errors),
            "gestures": sorted({s.kind for s in sequences}),
            "repeats": repeats,
            "population": SSGA1Params().population,
            "evaluations_per_image": SSGA1Params().evaluations_per_image,
        }
    )
    result.update(time_gesture_memory(repeats))
    ms_small, ms_large = result["ssga1_ms_160x120"], result["ssga1_ms_640x480"]
    assert isinstance(ms_small, float) and isinstance(ms_large, float)
    result["goals"] = {
        "ssga1_ms_160x120<=3": ms_small <= 3.0,
        "ssga1_ms_640x480<=10": ms_large <= 10.0,
        "ssga1_error_px<=3": float(statistics.median(all_errors)) <= 3.0,
    }

    print(f"{'':<34}{'160x120':>18}{'640x480':>18}")
    rows = [
        ("SSGA-1 tracking, ms (median/p90)", "ssga1_ms", "ssga1_p90_ms", "ms"),
        ("SSGA-1 fresh start, ms", "ssga1_fresh_ms", None, "ms"),
        ("HSV mask + SSGA-1, ms", "ssga1_with_mask_ms", None, "ms"),
        ("OpenCV contours, ms (median/p90)", "opencv_ms", "opencv_p90_ms", "ms"),
        ("SSGA-1 error, px (median/p90)", "ssga1_error_px", "ssga1_error_p90_px", "px"),
        ("SSGA-1 frames within 3 px", "ssga1_within_3px", None, ""),
        ("OpenCV error, px (median)", "opencv_error_px", None, "px"),
    ]
    for label, key, second, _unit in rows:
        cells = []
        for size in SIZES:
            cell = f"{result[f'{key}_{tag(size)}']}"
            if second is not None:
                cell += f" / {result[f'{second}_{tag(size)}']}"
            cells.append(cell)
        print(f"{label:<34}{cells[0]:>18}{cells[1]:>18}")
    print(
        f"SNN + SOM per gesture of 40 frames: learn {result['snn_som_learn_ms_per_gesture']} ms, "
        f"recognise {result['snn_som_recognise_ms_per_gesture']} ms "
        f"(SNN alone {result['snn_alone_ms_per_gesture']} ms); SSGA-2 plan "
        f"{result['ssga2_plan_ms']} ms"
    )
    print(json.dumps(result))


if __name__ == "__main__":
    main()
