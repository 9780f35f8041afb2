"""Replaying a candidate in the terminal: the hand path the right arm took while it displayed the
candidate, redrawn from this client's own samples of ``state/joints``, never moving the arm.

A person scoring a hand-over may want to see it again; showing it on the arm again would move
the robot while it holds the candidate for its score, so the replay is drawn instead.
:class:`JointHistory` keeps the last minute of the right arm's measured joint angles
(:class:`ArmSamples`), :func:`replay_of` takes those inside a candidate's ``display`` window (the
candidate event's [start, end], on the daemon's clock, the ``t`` of ``state/joints``) and turns
them into hand positions with the project's forward kinematics
(:func:`hubotd.planning.kinematics.arm`).

The rendering is pure and apart: :class:`View` maps metres to the cells of a character grid,
:func:`draw` lights a path's cells in one view, :func:`panels` puts the side view (x forward,
z up) and the front view (y, z, as the person facing the robot sees it) side by side, and
:func:`redraw` is the text that draws a frame over the previous one (ANSI cursor movement).
:func:`play` animates the frames at their real speed; on a pipe a front end prints
:meth:`Replay.summary` instead.
"""

from __future__ import annotations

import bisect
import itertools
import math
import time
from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from functools import cache
from typing import Any

import zenoh

from hubotd.client.connection import DaemonError, Target, decode, finite_number
from hubotd.client.evaluate import Candidate

#: The right arm's joints, in the order of its kinematic chain (what a candidate moves).
RIGHT_ARM = ("r_shoulder_pitch", "r_shoulder_roll", "r_shoulder_yaw", "r_elbow")

#: How long the samples are kept, s: a display takes seconds, and a person asks for the replay
#: while the candidate waits for a score; older samples belong to candidates already scored.
KEEP_S = 60.0

#: The samples the subscriber's ring holds between two polls: 40 s of the daemon's 50 Hz, more
#: than a score's reply (8 s at most) keeps a client from polling. A ring drops the oldest
#: rather than holding up the session (a full FIFO would stall the replies too).
RING = 2048

#: Frames per second of the animation: smooth enough to follow the hand, little to redraw.
FPS = 20.0

#: A replay's samples may start or end this much inside the display window before it says that
#: this client saw only part of it (a few sample periods are the publication's own granularity).
PARTIAL_S = 0.5

#: The grid of one view, characters: two views side by side fit an 80-column terminal.
WIDTH, HEIGHT = 30, 12

Point = tuple[float, float, float]

#: What the cells show: the path so far, where it started, the hand now, the shoulder.
TRAIL, START, HAND, SHOULDER = ".", "o", "@", "+"

HIDE_CURSOR, SHOW_CURSOR = "\x1b[?25l", "\x1b[?25h"


# --------------------------------------------------------------------------- the samples


def arm_sample(obj: Mapping[str, Any]) -> tuple[float, tuple[float, ...]] | None:
    """``(t, right-arm joint angles)`` of a ``state/joints`` payload, or ``None`` when it lacks
    the time or a finite position of one of :data:`RIGHT_ARM` (such a sample cannot place the
    hand)."""
    t, joints = obj.get("t"), obj.get("joints")
    if not finite_number(t) or not isinstance(joints, dict):
        return None
    q = []
    for name in RIGHT_ARM:
        joint = joints.get(name)
        value = joint.get("position") if isinstance(joint, dict) else None
        if not finite_number(value):
            return None
        q.append(float(value))
    return float(t), tuple(q)


@dataclass
class ArmSamples:
    """``(t, right-arm joint angles)`` of the last ``keep_s`` seconds, oldest first."""

    keep_s: float = KEEP_S
    samples: deque[tuple[float, tuple[float, ...]]] = field(default_factory=deque)

    def add(self, t: float, q: tuple[float, ...]) -> None:
        """One sample; one no later than the last is dropped (a replay reads them in order)."""
        if self.samples and t <= self.samples[-1][0]:
            return
        self.samples.append((t, q))
        while self.samples[0][0] < t - self.keep_s:
            self.samples.popleft()


@dataclass
class JointHistory:
    """The right arm's measured joint angles of the last :data:`KEEP_S` seconds
    (:class:`ArmSamples`), from ``state/joints`` on ``session``; :meth:`poll` takes in what
    came."""

    target: Target
    session: zenoh.Session
    kept: ArmSamples = field(default_factory=ArmSamples)
    sub: Any = field(init=False)

    def __post_init__(self) -> None:
        self.sub = self.session.declare_subscriber(
            self.target.key("state/joints"), zenoh.handlers.RingChannel(RING)
        )

    @property
    def samples(self) -> deque[tuple[float, tuple[float, ...]]]:
        return self.kept.samples

    def poll(self) -> None:
        """Take in the samples received since the last poll; one that cannot be read is
        dropped (a replay does without it)."""
        while (sample := self.sub.try_recv()) is not None:
            try:
                obj = decode(sample.payload.to_bytes(), "state/joints")
            except DaemonError:
                continue
            got = arm_sample(obj)
            if got is not None:
                self.kept.add(*got)

    def close(self) -> None:
        with suppress(zenoh.ZError):
            self.sub.undeclare()


@contextmanager
def open_history(target: Target, session: zenoh.Session) -> Iterator[JointHistory]:
    """A :class:`JointHistory` of ``target`` on ``session``, closed however the block ends."""
    history = JointHistory(target, session)
    try:
        yield history
    finally:
        history.close()


# --------------------------------------------------------------------------- the replay


def _point(p: Sequence[float]) -> str:
    return "(" + ", ".join(f"{v:.3f}" for v in p) + ")"


@dataclass(frozen=True)
class Replay:
    """A candidate's measured hand path: ``times`` (s from the first sample) and ``hands``
    (m, base frame) of the samples inside its ``display`` window, which ``seen`` (the first
    and last sample's daemon time) may cover only in part."""

    candidate: Candidate
    display: tuple[float, float]
    seen: tuple[float, float]
    times: tuple[float, ...]
    hands: tuple[Point, ...]

    @property
    def duration(self) -> float:
        return self.times[-1]

    @property
    def partial(self) -> bool:
        """Whether this client missed more than :data:`PARTIAL_S` of the display's start or end."""
        return (
            self.seen[0] - self.display[0] > PARTIAL_S or self.display[1] - self.seen[1] > PARTIAL_S
        )

    def summary(self) -> str:
        """The replay in one line: what a front end prints where it does not animate."""
        c = self.candidate
        part = ""
        if self.partial:
            part = (
                f" (this client saw {self.duration:.2f} s of the "
                f"{self.display[1] - self.display[0]:.2f} s display)"
            )
        return (
            f"replay of trial {c.trial}, candidate {c.h}: {self.duration:.2f} s, "
            f"{len(self.times)} samples{part}, the hand from {_point(self.hands[0])} to "
            f"{_point(self.hands[-1])} m (drawn only: the arm did not move)"
        )


def replay_of(
    candidate: Candidate, samples: Sequence[tuple[float, tuple[float, ...]]]
) -> Replay | None:
    """The replay of ``candidate`` from ``samples`` (a :class:`JointHistory`'s): ``None`` when
    the candidate's display window is not known or no sample falls inside it (this client did
    not see it: it joined later, or the candidate came from ``knowledge/stats``)."""
    if candidate.display is None:
        return None
    start, end = candidate.display
    inside = [s for s in samples if start <= s[0] <= end]
    if not inside:
        return None
    import numpy as np  # only for a replay: plain ``hubot`` commands start fast

    hands = _chain().positions(np.array([q for _, q in inside], dtype=float))
    t0 = inside[0][0]
    return Replay(
        candidate,
        candidate.display,
        (t0, inside[-1][0]),
        tuple(t - t0 for t, _ in inside),
        tuple((float(x), float(y), float(z)) for x, y, z in hands),
    )


@cache
def _chain() -> Any:
    """The right arm's kinematic chain, checked to be the joints :data:`RIGHT_ARM` names."""
    from hubotd.planning.kinematics import arm  # numpy and the URDF only when replaying

    chain = arm("r")
    if tuple(chain.names) != RIGHT_ARM:
        raise ValueError(f"right arm chain joints {chain.names}: expected {RIGHT_ARM}")
    return chain


# --------------------------------------------------------------------------- rendering


@dataclass(frozen=True)
class View:
    """One view of the hand's path on a ``width`` x ``height`` grid of characters: the point
    coordinate ``across`` (0 x, 1 y, 2 z) runs left to right from ``left`` to ``right`` m, the
    coordinate ``up`` bottom to top from ``bottom`` to ``top`` m."""

    title: str
    across: int
    up: int
    left: float
    right: float
    bottom: float
    top: float
    width: int = WIDTH
    height: int = HEIGHT

    def cell(self, p: Sequence[float]) -> tuple[int, int]:
        """The (row, column) of point ``p``, row 0 at the top; a point outside the view is put
        on its edge, so that the hand never vanishes from the drawing."""
        fx = (p[self.across] - self.left) / (self.right - self.left)
        fy = (p[self.up] - self.bottom) / (self.top - self.bottom)
        col = min(self.width - 1, max(0, math.floor(fx * self.width)))
        row = self.height - 1 - min(self.height - 1, max(0, math.floor(fy * self.height)))
        return row, col


def draw(
    view: View, path: Sequence[Sequence[float]], marks: Mapping[str, Sequence[float]] | None = None
) -> list[str]:
    """The rows of ``view`` with ``path`` drawn: each cell it passes :data:`TRAIL`, its first
    point :data:`START`, its last :data:`HAND`, over ``marks`` (character: point, e.g. the
    shoulder). Pure: the same points give the same rows."""
    grid = [[" "] * view.width for _ in range(view.height)]
    for char, mark in (marks or {}).items():
        row, col = view.cell(mark)
        grid[row][col] = char
    for p in path:
        row, col = view.cell(p)
        grid[row][col] = TRAIL
    if path:
        row, col = view.cell(path[0])
        grid[row][col] = START
        row, col = view.cell(path[-1])
        grid[row][col] = HAND
    return ["".join(r) for r in grid]


def panels(
    views: Sequence[View],
    path: Sequence[Sequence[float]],
    marks: Mapping[str, Sequence[float]] | None = None,
) -> list[str]:
    """The views side by side, each boxed under its title: the lines of one frame."""
    boxes = []
    for view in views:
        rule = "+" + "-" * view.width + "+"
        rows = [f"|{r}|" for r in draw(view, path, marks)]
        boxes.append([view.title[: view.width + 2].ljust(view.width + 2), rule, *rows, rule])
    return [" ".join(parts) for parts in zip(*boxes, strict=True)]


@cache
def arm_views() -> tuple[tuple[View, View], Point]:
    """The side and the front view of the right arm's reach, and its shoulder.

    Both views are centred on the shoulder and span its reach (the links' lengths, stretched,
    and 5 % more) either way, the same for every candidate, so that two replays compare; the
    front view is as the person facing the robot sees it (the robot's left, +y, on the right)."""
    import numpy as np

    chain = _chain()
    joints = chain.frames(np.zeros((1, chain.dof)))[0, :, :3, 3]  # each joint, then the hand
    reach = float(sum(np.linalg.norm(b - a) for a, b in itertools.pairwise(joints)))
    sx, sy, sz = (float(v) for v in joints[0])
    r = 1.05 * reach
    side = View("side: x forward ->, z up", 0, 2, sx - r, sx + r, sz - r, sz + r)
    front = View("front: y (robot's left) ->, z up", 1, 2, sy - r, sy + r, sz - r, sz + r)
    return (side, front), (sx, sy, sz)


def frame_lines(replay: Replay, upto: int) -> list[str]:
    """Frame ``upto`` (a sample's index) of ``replay``: a heading and the two views."""
    (side, front), shoulder = arm_views()
    c = replay.candidate
    rows = panels((side, front), replay.hands[: upto + 1], {SHOULDER: shoulder})
    heading = (
        f"trial {c.trial} candidate {c.h}: {replay.times[upto]:4.1f} of {replay.duration:.1f} s"
        f"  {START} start {HAND} hand {SHOULDER} shoulder"
    )
    # No wider than the views: a line the terminal wraps would throw the redraw's count off.
    return [heading[: len(rows[0])], *rows]


def redraw(lines: Sequence[str], previous: int) -> str:
    """The text that draws ``lines`` over the ``previous`` lines drawn (0: none yet): the
    cursor goes up to the first of them, and each line is cleared before it is written."""
    up = f"\x1b[{previous}A" if previous else ""
    return up + "".join(f"\r\x1b[2K{line}\n" for line in lines)


def play(
    replay: Replay,
    write: Callable[[str], None],
    stop: Callable[[float], bool],
    fps: float = FPS,
    clock: Callable[[], float] = time.monotonic,
) -> bool:
    """Animate ``replay`` at its real speed, redrawn in place through ``write``; between frames
    ``stop(seconds)`` waits and says whether the person wants it stopped (a key). Whether it
    played to its end; the cursor is shown again however it ends (Ctrl-C too)."""
    drawn, shown = 0, -1
    start = clock()
    write(HIDE_CURSOR)
    try:
        while True:
            upto = max(0, bisect.bisect_right(replay.times, clock() - start) - 1)
            if upto != shown:
                lines = frame_lines(replay, upto)
                write(redraw(lines, drawn))
                drawn, shown = len(lines), upto
            if upto == len(replay.times) - 1:
                return True
            if stop(1.0 / fps):
                return False
    finally:
        write(SHOW_CURSOR)
