"""Behaviour coordination (seed 2004 §2.4, Fig. 8): what the robot does in each mode.

- **human search**: look with the head camera; the differential extraction over three frames
  (Fig. 9) finds what moves, and the glove; turn the head (pan/tilt) towards it — visual
  tracking — and, once the whole head sweep has found nothing, turn the base; a person is found
  when the glove is seen near the image centre.
- **imitative learning**: stop in front of the person, detect the hand over T frames (SSGA-1),
  learn the gesture (SNN, gesture SOM, SSGA-2;
  :class:`hubotd.behaviours.imitation.GestureMemory`) and display the imitation on the arm.
- **interaction with the human**: detect the hand over T frames, recognise the gesture, and
  replay the behaviour stored for it.
- **hand-to-hand** (seed 2005, the mode ``handover``): wait for a hand held out, locate it in
  3-D with the head camera (:class:`hubotd.behaviours.hand_target.HandLocator`), hand it to the
  daemon's trial loop as the target of a hand-to-hand trial (scored by a person through
  ``eval``), wait for the trial to end, and look for the next hand.

:class:`ModeMachine` picks the next mode when one ends. Everything moves through the daemon's
command queue, and time passes through a :class:`hubotd.behaviours.handover.Waiter`: the wall clock
when the daemon runs its own loop, the daemon's cycles in lockstep experiments — the same code both
ways. ``on_phase`` lets an experiment script its simulated person at each phase's start.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from hubotd.behaviours.hand_target import HandLocator, LocatedHand
from hubotd.behaviours.handover import HandoverLoop, Waiter
from hubotd.behaviours.imitation import ARM_JOINTS, GestureMemory, LearnedGesture, Recognition
from hubotd.behaviours.modes import Mode, ModeMachine
from hubotd.perception.glove import GloveParams, glove_mask
from hubotd.perception.locate import HandTargetParams
from hubotd.perception.motion import MotionParams, extract_motion
from hubotd.perception.sources import CameraSource
from hubotd.perception.ssga1 import HandDetector
from hubotd.planning.kinematics import arm
from hubotd.service.daemon import Brake, Daemon, DaemonState, MoveJoints, SetTwist

log = logging.getLogger(__name__)

#: s without any camera frame before a behaviour gives up on the camera, and s between tries.
_NO_FRAME_S = 1.0
_RETRY_FRAME_S = 0.02

HEAD_JOINTS = ("head_pan", "head_tilt")
#: How many activities' outcomes the coordinator keeps (for a caller that looks back at them).
OUTCOMES_KEPT = 16


@dataclass(frozen=True, slots=True)
class BehaviourParams:
    """The coordination's own parameters (the paper leaves them out; reasons inline)."""

    # T: frames of one gesture. 40 at 15 frames/s = 2.7 s: the twin's strokes take 1 s and its
    # circles and waves 2 s at speed 1 (2.2 s at 0.9), with a margin; the SNN was tuned at 15 fps.
    frames: int = 40
    frame_period_s: float = 1.0 / 15.0
    # A gesture needs the hand in this many of its frames, else it is not learned (a person who
    # turned away, a glove out of view).
    min_detections: int = 12
    # Head sweep: steps of 0.4 rad (~23°, about a third of the 160 × 120 camera's 75° horizontal
    # field of view, so consecutive looks overlap) out to ±1.2 rad (the pan limit in config).
    pan_step: float = 0.4
    pan_limit: float = 1.2
    # When a whole sweep found nothing: turn the base by this much (rad) and sweep again.
    base_turn: float = 1.0
    base_turn_rate: float = 0.6  # rad/s, within the wheels' limits
    # Visual tracking: turn the head by this fraction of the angle to the target per look (a
    # full correction overshoots while the person moves); done within this many pixels.
    track_gain: float = 0.8
    centre_tolerance_px: float = 12.0
    min_glove_pixels: int = 6
    search_timeout_s: float = 40.0

    def __post_init__(self) -> None:
        if self.frames < 2 or not 0 < self.min_detections <= self.frames:
            raise ValueError(
                f"behaviour frames {self.frames}, min_detections {self.min_detections}: "
                "expected 2 <= frames and 0 < min_detections <= frames"
            )
        for name in ("frame_period_s", "pan_step", "pan_limit", "base_turn_rate",
                     "search_timeout_s", "centre_tolerance_px"):  # fmt: skip
            if not getattr(self, name) > 0.0:
                raise ValueError(f"behaviour {name} {getattr(self, name)}: expected > 0")
        if not 0.0 < self.track_gain <= 1.0:
            raise ValueError(f"behaviour track_gain {self.track_gain}: expected 0 < gain <= 1")


@dataclass(slots=True)
class GestureCapture:
    """T frames of a gesture: the detected hand path and what the detector saw."""

    path_px: np.ndarray  # (T, 2) pixels, NaN where no hand was found
    frames: list[np.ndarray]  # the RGB images
    times: list[float]  # each frame's timestamp

    @property
    def detections(self) -> int:
        return int(np.sum(~np.isnan(self.path_px).any(axis=1)))


@dataclass(slots=True)
class Outcome:
    """What one mode's activity did (for the experiment's records and the events)."""

    mode: Mode
    event: str
    capture: GestureCapture | None = None
    learned: LearnedGesture | None = None
    recognition: Recognition | None = None
    robot_hand_path: np.ndarray | None = None  # (K, 3) measured during the display
    looks: int = 0
    located: LocatedHand | None = None  # the hand-to-hand target, in the handover mode
    trial: int | None = None  # the hand-to-hand trial it started


Phase = Callable[[str], None]


class BehaviourCoordinator:
    """Runs the current mode's activity against ``daemon`` with ``camera``."""

    def __init__(
        self,
        daemon: Daemon,
        camera: CameraSource,
        memory: GestureMemory,
        waiter: Waiter,
        *,
        params: BehaviourParams | None = None,
        glove: GloveParams | None = None,
        motion: MotionParams | None = None,
        machine: ModeMachine | None = None,
        detector: HandDetector | None = None,
        on_phase: Phase | None = None,
        seed: int = 0,
        handover: HandoverLoop | None = None,
        hand_target: HandTargetParams | None = None,
    ) -> None:
        from hubotd.perception.ssga1 import SSGA1Params

        self.daemon = daemon
        self.camera = camera
        self.memory = memory
        self.waiter = waiter
        self.params = params or BehaviourParams()
        self.glove = glove or GloveParams()
        self.motion = motion or MotionParams()
        self.machine = machine or ModeMachine(rng=np.random.default_rng(seed))
        self.detector = detector or HandDetector(SSGA1Params(), np.random.default_rng(seed + 1))
        self.on_phase = on_phase or (lambda _phase: None)
        #: The daemon's trial loop, which the handover mode gives its targets to.
        self.handover = handover
        self.locator = HandLocator(
            daemon, camera, waiter, self.detector, params=hand_target, glove=self.glove,
            frame_period_s=self.params.frame_period_s,
        )  # fmt: skip
        self.chain = arm("r")
        self.rest = np.zeros(len(ARM_JOINTS))
        #: The last activities' outcomes, newest last. Bounded: the daemon runs for months, and
        #: each outcome holds its capture's T camera frames (40 × 57 kB at 160 × 120).
        self.outcomes: deque[Outcome] = deque(maxlen=OUTCOMES_KEPT)
        #: The label stored with the next learned gesture (experiments set the true kind).
        self.label: str | None = None
        #: Asked between looks: True ends the activity at once (a person changed the mode).
        self.interrupted: Callable[[], bool] = lambda: False
        self._pan_plan: list[float] = []
        self._image_size: tuple[int, int] | None = None
        self._last_time = 0.0  # the last frame's timestamp (the camera's clock)

    @property
    def mode(self) -> Mode:
        return self.machine.mode

    # ------------------------------------------------------------------ one activity

    def step(self) -> Outcome:
        """The current mode's activity to its end; the mode machine then moves on."""
        mode = self.machine.mode
        if mode is Mode.SEARCH:
            outcome = self.search()
        elif mode is Mode.IMITATION:
            outcome = self.imitate()
        elif mode is Mode.INTERACTION:
            outcome = self.interact()
        elif mode is Mode.HANDOVER:  # a person's mode: its outcomes do not move the machine
            outcome = self.hand_over()
            self.outcomes.append(outcome)
            return outcome
        else:  # manual: nothing autonomous; let time pass
            self._wait(self.params.frame_period_s)
            return Outcome(mode, "manual")
        self.outcomes.append(outcome)
        self.machine.on(outcome.event, knows_gestures=self.memory.knows_gestures)
        return outcome

    # ------------------------------------------------------------------ human search

    def search(self) -> Outcome:
        p = self.params
        self.on_phase("search")
        deadline = self.daemon.now() + p.search_timeout_s
        looks = 0
        while self.daemon.now() < deadline and self._running() and not self.interrupted():
            frames = [self._look()]
            for _ in range(2):
                self._wait(p.frame_period_s)
                frames.append(self._look())
            looks += 1
            moving = extract_motion(frames[0], frames[1], frames[2], self.motion)
            glove = glove_mask(frames[-1], self.glove)
            target: tuple[float, float] | None = None
            if int(glove.sum()) >= p.min_glove_pixels:
                vs, us = np.nonzero(glove)
                target = (float(us.mean()), float(vs.mean()))
            elif moving is not None:
                target = moving.centroid
            if target is None:
                self._next_search_pose()
                continue
            w, h = self._size()
            du, dv = target[0] - 0.5 * (w - 1), target[1] - 0.5 * (h - 1)
            if (
                target is not None
                and int(glove.sum()) >= p.min_glove_pixels
                and max(abs(du), abs(dv)) <= p.centre_tolerance_px
            ):
                self._pan_plan = []
                return Outcome(Mode.SEARCH, "human_found", looks=looks)
            self._track(du, dv)
        return Outcome(Mode.SEARCH, "human_lost", looks=looks)

    def _track(self, du: float, dv: float) -> None:
        """Turn the head towards a pixel offset from the image centre (visual tracking)."""
        _w, h = self._size()
        f = 0.5 * h / math.tan(math.radians(self._fov_deg()) / 2.0)
        pan = self.daemon.positions.get("head_pan", 0.0)
        tilt = self.daemon.positions.get("head_tilt", 0.0)
        # The image's right is the robot's right: a target right of centre needs a negative pan
        # (REP-103: positive yaw turns left); below centre needs the head tilted down.
        goal = {
            "head_pan": pan - self.params.track_gain * math.atan2(du, f),
            "head_tilt": tilt + self.params.track_gain * math.atan2(dv, f),
        }
        self._move(goal)

    def _next_search_pose(self) -> None:
        p = self.params
        if not self._pan_plan:
            steps = int(p.pan_limit // p.pan_step)
            sweep = [k * p.pan_step for k in range(1, steps + 1)]
            sweep += [-k * p.pan_step for k in range(1, steps + 1)]
            self._pan_plan = [*sweep, 0.0, math.nan]  # NaN: the sweep is over, turn the base
        pan = self._pan_plan.pop(0)
        if math.isnan(pan):
            duration = p.base_turn / p.base_turn_rate
            self.daemon.submit(SetTwist(0.0, p.base_turn_rate))
            self._wait(duration)
            self.daemon.submit(Brake())
            self._wait(0.3)
            return
        self._move({"head_pan": pan, "head_tilt": 0.0})

    # ------------------------------------------------------------------ imitation, interaction

    def capture(self, phase: str) -> GestureCapture:
        """T frames with the hand detected in each (SSGA-1, seeded by the previous frame)."""
        p = self.params
        self.daemon.submit(Brake())  # stop in front of the person
        self.detector.reset()
        self.on_phase(phase)
        path = np.full((p.frames, 2), np.nan)
        frames: list[np.ndarray] = []
        times: list[float] = []
        for t in range(p.frames):
            if self.interrupted():
                break
            self._wait(p.frame_period_s)
            rgb = self._look()
            detection = self.detector.detect(glove_mask(rgb, self.glove))
            if detection.found:
                path[t] = detection.centre
            frames.append(rgb)
            times.append(self._last_time)
        return GestureCapture(path, frames, times)

    def imitate(self) -> Outcome:
        capture = self.capture("imitation")
        if capture.detections < self.params.min_detections:
            log.info("imitation: the hand was seen in %d frames only", capture.detections)
            return Outcome(Mode.IMITATION, "human_lost", capture=capture)
        learned = self.memory.learn(capture.path_px, self.rest, label=self.label)
        robot = self.display(learned.trajectory)
        return Outcome(
            Mode.IMITATION, "done", capture=capture, learned=learned, robot_hand_path=robot
        )

    def interact(self) -> Outcome:
        capture = self.capture("interaction")
        if capture.detections < self.params.min_detections:
            return Outcome(Mode.INTERACTION, "human_lost", capture=capture)
        recognition = self.memory.recognise(capture.path_px)
        robot = None
        if recognition.known and recognition.trajectory is not None:
            robot = self.display(recognition.trajectory)
        return Outcome(
            Mode.INTERACTION, "done", capture=capture, recognition=recognition,
            robot_hand_path=robot,
        )  # fmt: skip

    def display(self, trajectory: np.ndarray) -> np.ndarray:
        """Move the arm through ``trajectory`` and back; the hand path measured on the way."""
        hands: list[np.ndarray] = []
        last = np.asarray(trajectory)[-1]

        def arrived(goal: np.ndarray) -> Callable[[], bool]:
            def check() -> bool:
                q = np.array([self.daemon.positions.get(n, 0.0) for n in ARM_JOINTS])
                hands.append(self.chain.positions(q[None])[0])
                return self.daemon.state is not DaemonState.RUNNING or bool(
                    np.all(np.abs(q - goal) < 0.03)
                )

            return check

        waypoints = tuple(dict(zip(ARM_JOINTS, map(float, q), strict=True)) for q in trajectory)
        self.daemon.submit(MoveJoints(waypoints))
        self.waiter.wait_until(arrived(last), 15.0)
        shown = np.array(hands)
        self.daemon.submit(MoveJoints((dict(zip(ARM_JOINTS, map(float, self.rest), strict=True)),)))
        self.waiter.wait_until(arrived(self.rest), 15.0)
        return shown

    # ------------------------------------------------------------------ hand-to-hand

    def hand_over(self) -> Outcome:
        """One hand-to-hand trial towards the hand a person holds out (seed 2005).

        Ends ``human_lost`` when no hand was held out in time, ``refused`` when the located
        point is outside the workspace (the trial loop refuses it), ``done`` when the trial
        ended; the mode stays ``handover`` either way (a person leaves it)."""
        loop = self.handover
        if loop is None:
            self._wait(1.0)
            return Outcome(Mode.HANDOVER, "unavailable")
        self.on_phase("handover")
        self.locator.interrupted = self.interrupted
        located = self.locator.locate()
        if located is None:
            return Outcome(Mode.HANDOVER, "human_lost")
        before = loop.completed
        try:
            loop.submit_target(located.target)
        except ValueError as exc:  # outside the workspace
            log.info("handover: %s", exc)
            self._wait(self.locator.params.between_trials_s)
            return Outcome(Mode.HANDOVER, "refused", located=located)
        except queue.Full:  # typed targets are queued already: let them run first
            self._wait(self.locator.params.between_trials_s)
            return Outcome(Mode.HANDOVER, "busy", located=located)
        # Until the trial (the person scores every candidate) has ended; a mode change or the
        # daemon stopping ends the wait, never the trial, which the loop owns.
        trials = loop.trial_params
        budget = loop.iga_params.max_human_evaluations * (
            trials.score_timeout_s + 2.0 * trials.display_timeout_s
        )
        self.waiter.wait_until(
            lambda: loop.completed > before or self.interrupted() or not self._running(),
            budget + 10.0,
        )
        trial = loop.last_trial
        self._wait(self.locator.params.between_trials_s)
        return Outcome(Mode.HANDOVER, "done", located=located, trial=trial)

    # ------------------------------------------------------------------ helpers

    def _running(self) -> bool:
        return self.daemon.state is DaemonState.RUNNING

    def _wait(self, seconds: float) -> None:
        self.waiter.wait_until(lambda: False, seconds)

    def _look(self) -> np.ndarray:
        # A real camera drops a frame now and then (a shared USB bus, a rough twin's drop_rate):
        # the next one is waited for; only a second without any is the camera's failure.
        deadline = self.daemon.now() + _NO_FRAME_S
        while (frame := self.camera.read(timeout=1.0)) is None:
            if self.daemon.now() >= deadline:
                raise RuntimeError(f"the camera gave no frame for {_NO_FRAME_S:g} s")
            self._wait(_RETRY_FRAME_S)
        self._image_size = (frame.width, frame.height)
        self._last_time = frame.timestamp
        rgb: np.ndarray = frame.rgb
        return rgb

    def _size(self) -> tuple[int, int]:
        return self._image_size or (160, 120)

    def _fov_deg(self) -> float:
        fov: Any = getattr(getattr(self.camera, "camera", None), "fov_deg", 60.0)
        return float(fov)

    def _move(self, goal: dict[str, float]) -> None:
        limits = self.daemon.joints
        clamped = {
            n: min(max(v, limits[n].limits.position_min), limits[n].limits.position_max)
            for n, v in goal.items()
            if n in limits
        }
        self.daemon.submit(MoveJoints((clamped,)))

        def there() -> bool:
            return all(
                abs(self.daemon.positions.get(n, 0.0) - v) < 0.03 for n, v in clamped.items()
            )

        self.waiter.wait_until(there, 3.0)


class BehaviourThread:
    """Runs the coordinator in the daemon: one activity after another in the current mode.

    ``get_mode``/``set_mode`` connect it to the API's mode (``cmd/mode``, ``state/mode``): a
    mode a person set wins over the one the machine chose, also when it was set during an
    activity; in ``manual`` nothing autonomous happens.
    """

    def __init__(
        self,
        coordinator: BehaviourCoordinator,
        get_mode: Callable[[], str],
        set_mode: Callable[[str], None],
        events: Callable[[dict[str, Any]], None] | None = None,
        stop: threading.Event | None = None,
    ) -> None:
        self.coordinator = coordinator
        self.get_mode = get_mode
        self.set_mode = set_mode
        self.events = events or (lambda _e: None)
        # Shared with the coordinator's WallClockWaiter, so that stopping ends its waits too.
        self._stop = stop or threading.Event()
        self._thread = threading.Thread(target=self._run, name="behaviour", daemon=True)

    def start(self) -> BehaviourThread:
        self._thread.start()
        return self

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        self._thread.join(timeout)

    def _interrupted_unless(self, asked: str) -> Callable[[], bool]:
        def interrupted() -> bool:
            return self._stop.is_set() or self.get_mode() != asked

        return interrupted

    def _run(self) -> None:
        c = self.coordinator
        while not self._stop.is_set():
            asked = self.get_mode()
            if asked != c.mode.value:
                c.machine.force(asked)
            if c.mode is Mode.MANUAL or c.daemon.state is not DaemonState.RUNNING:
                self._stop.wait(0.1)
                continue
            c.interrupted = self._interrupted_unless(asked)
            try:
                outcome = c.step()
            except Exception:  # a broken activity must not end the daemon's behaviour
                log.exception("behaviour: %s failed", c.mode.value)
                self._stop.wait(1.0)
                continue
            event: dict[str, Any] = {"event": "behaviour", "mode": outcome.mode.value,
                                     "outcome": outcome.event, "next": c.mode.value}  # fmt: skip
            if outcome.located is not None:
                event["target"] = [round(v, 4) for v in outcome.located.target]
            if outcome.trial is not None:
                event["trial"] = outcome.trial
            self.events(event)
            if self.get_mode() == asked:  # nobody changed it meanwhile: follow the machine
                self.set_mode(c.mode.value)
