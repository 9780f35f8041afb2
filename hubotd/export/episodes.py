"""Hand-to-hand candidates (or trials) as episodes, read off a recording: what an export writes.

A recording (``hubotd run --record DIR``, or ``hubotd experiment handover --record``) keeps the
trial events, every ``state/joints`` sample (each joint's measured position and the goal the loop
commanded it, with the control cycle) and every command the loop applied. An episode is:

- per candidate (the default): from the cycle that applied the candidate's display (the last
  ``MoveJoints`` before its ``candidate`` event, which comes once the display is over) to that
  event, scored by its ``scored`` event;
- per trial: from the trial's ``started`` event to its ``finished`` event, scored by the trial's
  best score.

Each carries the trial's target and posture (its ``started`` event), the score, the rater (the
``scored`` event's ``rater``; else the authenticated user of the ``eval`` query that gave the
score, which the remote profile's mutual TLS names; else the ``started`` event's, an
experiment's person; ``unknown`` where the recording does not say), and the samples of the chosen
joints: time from the episode's first sample, the measured positions and the commanded goals (a
joint the loop sent nothing takes its measured position as the goal). A candidate skipped or
never scored makes no episode; in an aborted trial, the candidates scored before the abort stay
episodes (the knowledge database keeps their scores too), and per trial it makes none.
:func:`resample` puts an episode on a regular clock (a dataset's fps). Pure computation over
:class:`~hubotd.recording.reader.Message` lists; :func:`read_source` reads the files.
"""

from __future__ import annotations

import bisect
import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Final

import numpy as np

from hubotd.recording.reader import Message, iter_files, read_recording

__all__ = [
    "ARM_JOINTS",
    "PER",
    "Episode",
    "SourceError",
    "episodes_from_messages",
    "read_source",
    "recording_files",
    "resample",
]

#: The hand-to-hand arm (the ``right_arm`` part of the shipped configurations): the joints an
#: export carries unless told otherwise.
ARM_JOINTS: Final = ("r_shoulder_pitch", "r_shoulder_roll", "r_shoulder_yaw", "r_elbow")
#: What one episode is.
PER: Final = ("candidate", "trial")


class SourceError(ValueError):
    """A source that cannot be exported, in one line naming it and what was expected."""


@dataclass(frozen=True, slots=True)
class Episode:
    """One scored display (or trial) of the hand-to-hand learning, with its samples."""

    trial: int
    candidate: int  # h, 1-based; 0 for a whole trial
    target: tuple[float, float, float]  # m, base frame
    posture: str  # "standing", "seated" or "unknown"
    score: int  # 0 (excellent) .. 9
    rater: str
    t: np.ndarray  # (m,) s from the first sample
    state: np.ndarray  # (m, joints) rad, measured
    action: np.ndarray  # (m, joints) rad, commanded
    #: The head camera's frames, (s from the first sample, the JPEG as base64), the last one
    #: before the episode first: empty when the recording has no camera. After
    #: :func:`resample`, one per frame of the clock.
    images: tuple[tuple[float, str], ...] = ()

    @property
    def duration(self) -> float:
        return float(self.t[-1]) if len(self.t) else 0.0


@dataclass(slots=True)
class _Sample:
    at: int  # log time, ns
    t: float
    cycle: int
    state: list[float]
    action: list[float]


@dataclass(slots=True)
class _Trial:
    at: int
    target: tuple[float, float, float]
    posture: str
    rater: str
    scores: dict[int, tuple[int, str]]  # h -> (score, rater)
    shown: dict[int, int]  # h -> log time of its candidate event


def recording_files(source: Path) -> list[Path]:
    """The MCAP files of ``source``: one ``.mcap`` file, a directory of them (a recording), or
    an experiment's output directory (its ``recording/``); SourceError when there is none."""
    if source.is_file():
        return [source]
    if not source.is_dir():
        raise SourceError(f"{source}: no such file or directory: expected a recording")
    for folder in (source, source / "recording"):
        files = list(iter_files(folder)) if folder.is_dir() else []
        if files:
            return files
    raise SourceError(
        f"{source}: no MCAP file in it (nor in {source / 'recording'}): expected a recording "
        "directory (hubotd run --record DIR) or an experiment's output (its --record)"
    )


def read_source(
    source: Path, *, allow_truncated: bool = False
) -> tuple[list[Message], dict[str, str]]:
    """Every message of the source's files, in log-time order, and the first file's ``hubotd``
    metadata. A file cut short is refused (SourceError naming it) unless ``allow_truncated``:
    then what it holds up to its last whole chunk is used."""
    messages: list[Message] = []
    metadata: dict[str, str] = {}
    for path in recording_files(source):
        try:
            rec = read_recording(path)
        except (OSError, ValueError) as exc:
            raise SourceError(f"{path}: unreadable: {exc}") from None
        if rec.truncated and not allow_truncated:
            raise SourceError(
                f"{path}: the file is cut short ({rec.cut or 'no summary'}): export refused; "
                "--allow-truncated exports what it holds up to its last whole chunk"
            )
        metadata = metadata or rec.metadata.get("hubotd", {})
        messages += rec.messages
    messages.sort(key=lambda m: m.log_time_ns)  # stable: each channel keeps its own order
    return messages, metadata


def _json(message: Message) -> dict[str, Any] | None:
    try:
        data = json.loads(message.data)
    except (ValueError, UnicodeDecodeError):
        return None
    return data if isinstance(data, dict) else None


def _sample(at: int, data: dict[str, Any], joints: Sequence[str]) -> _Sample | None:
    """A state/joints sample of every joint of ``joints``, or None when one is missing."""
    readings = data.get("joints")
    if not isinstance(readings, dict):
        return None
    state, action = [], []
    for name in joints:
        r = readings.get(name)
        if not isinstance(r, dict) or not isinstance(r.get("position"), int | float):
            return None
        position = float(r["position"])
        goal = r.get("goal")
        state.append(position)
        action.append(float(goal) if isinstance(goal, int | float) else position)
    t, cycle = data.get("t"), data.get("cycle")
    if not isinstance(t, int | float) or not isinstance(cycle, int):
        return None
    return _Sample(at, float(t), cycle, state, action)


def _score(data: dict[str, Any]) -> int | None:
    score = data.get("score")
    if isinstance(score, bool) or not isinstance(score, int) or not 0 <= score <= 9:
        return None
    return score


def _eval_users(messages: Sequence[Message]) -> dict[tuple[int, int], str]:
    """(trial, h) -> the authenticated user of the ``eval`` query that scored it (the API
    records each query with the sender's certificate name, or null without mutual TLS). Read
    first: a query is recorded once answered, which may come after its ``scored`` event."""
    users: dict[tuple[int, int], str] = {}
    for m in messages:
        if m.topic != "eval":
            continue
        data = _json(m)
        request = data.get("request") if data is not None else None
        if data is None or not data.get("ok") or not isinstance(request, dict):
            continue
        user, trial, h = data.get("user"), request.get("trial"), request.get("h")
        if isinstance(user, str) and user and isinstance(trial, int) and isinstance(h, int):
            users[(trial, h)] = user
    return users


def episodes_from_messages(
    messages: Iterable[Message], joints: Sequence[str] = ARM_JOINTS, per: str = "candidate"
) -> list[Episode]:
    """The episodes of a recording's messages (log-time order), in the order they ended."""
    if per not in PER:
        raise ValueError(f"per {per!r}: expected one of {', '.join(PER)}")
    messages = list(messages)
    users = _eval_users(messages)
    samples: list[_Sample] = []
    moves: list[int] = []  # the log times of the applied MoveJoints, ascending
    move_cycles: list[int] = []  # and their cycles
    trials: dict[int, _Trial] = {}
    out: list[Episode] = []

    ats: list[int] = []  # the samples' log times, ascending (the messages come in that order)
    camera: list[tuple[int, float, str]] = []  # (log time, loop time, JPEG as base64)
    camera_ats: list[int] = []

    def images(start_at: int, end_at: int, t0: float) -> tuple[tuple[float, str], ...]:
        # The frame in view when the episode starts (the last one before it), then its own.
        first = max(0, bisect.bisect_left(camera_ats, start_at) - 1)
        last = bisect.bisect_right(camera_ats, end_at)
        return tuple((t - t0, data) for _, t, data in camera[first:last])

    def frames(start_cycle: int, start_at: int, end_at: int) -> list[_Sample]:
        window = samples[bisect.bisect_left(ats, start_at) : bisect.bisect_right(ats, end_at)]
        return [s for s in window if s.cycle >= start_cycle]

    def add(
        trial: _Trial, number: int, h: int, chosen: list[_Sample], score: int, rater: str
    ) -> None:
        if len(chosen) < 2:
            return  # nothing was measured in between (a recording without state/joints)
        t0 = chosen[0].t
        out.append(
            Episode(
                number, h, trial.target, trial.posture, score, rater,
                np.array([s.t - t0 for s in chosen]),
                np.array([s.state for s in chosen]),
                np.array([s.action for s in chosen]),
                images(chosen[0].at, chosen[-1].at, t0) if camera else (),
            )
        )  # fmt: skip

    for m in messages:
        if m.topic == "state/joints":
            data = _json(m)
            sample = _sample(m.log_time_ns, data, joints) if data is not None else None
            if sample is not None and (not ats or sample.at >= ats[-1]):
                samples.append(sample)
                ats.append(sample.at)
        elif m.topic == "camera/head":
            data = _json(m)
            if (
                data is not None
                and isinstance(data.get("t"), int | float)
                and (isinstance(data.get("data"), str) and m.log_time_ns >= (camera_ats or [0])[-1])
            ):
                camera.append((m.log_time_ns, float(data["t"]), data["data"]))
                camera_ats.append(m.log_time_ns)
        elif m.topic == "daemon/commands":
            data = _json(m)
            if data is not None and data.get("command") == "MoveJoints":
                cycle = data.get("cycle")
                if isinstance(cycle, int) and (not moves or m.log_time_ns >= moves[-1]):
                    moves.append(m.log_time_ns)
                    move_cycles.append(cycle)
        elif m.topic == "trial/events":
            data = _json(m)
            if data is None or not isinstance(data.get("trial"), int):
                continue
            number, kind = int(data["trial"]), data.get("event")
            if kind == "started":
                target = data.get("target")
                if not (isinstance(target, list) and len(target) == 3):
                    continue
                trials[number] = _Trial(
                    m.log_time_ns,
                    (float(target[0]), float(target[1]), float(target[2])),
                    str(data.get("posture") or "unknown"),
                    str(data.get("rater") or "unknown"),
                    {}, {},
                )  # fmt: skip
                continue
            trial = trials.get(number)
            if trial is None:
                continue
            h = data.get("h")
            if kind == "candidate" and isinstance(h, int):
                trial.shown[h] = m.log_time_ns
            elif kind == "scored" and isinstance(h, int) and h in trial.shown:
                score = _score(data)
                if score is None:
                    continue
                rater = str(data.get("rater") or users.get((number, h)) or trial.rater)
                trial.scores[h] = (score, rater)
                if per == "candidate":
                    shown_at = trial.shown[h]
                    # The last MoveJoints applied after the trial started and before the event.
                    last = bisect.bisect_right(moves, shown_at) - 1
                    if last >= 0 and moves[last] >= trial.at:
                        start = move_cycles[last]
                        add(trial, number, h, frames(start, trial.at, shown_at), score, rater)
            elif kind == "finished" and per == "trial" and trial.scores:
                best = _score({"score": data.get("best_score")})
                best = min(s for s, _ in trial.scores.values()) if best is None else best
                raters = {r for _, r in trial.scores.values()}
                rater = raters.pop() if len(raters) == 1 else "several"
                add(trial, number, 0, frames(0, trial.at, m.log_time_ns), best, rater)
            if kind in ("finished", "aborted"):
                trials.pop(number, None)
    return out


def resample(episode: Episode, fps: float) -> Episode:
    """The episode on a regular clock: one frame every 1/fps s from its first sample to its
    last, each joint's position and goal interpolated linearly between the samples around it
    (the recording's samples come at the loop's publishing rate, not a dataset's), and with a
    camera, the last image taken by each frame's time."""
    if not 0 < fps <= 1000:
        raise ValueError(f"fps {fps!r}: expected 0 < fps <= 1000")
    count = int(np.floor(episode.duration * fps + 1e-9)) + 1
    grid = np.arange(count) / fps

    frames: tuple[tuple[float, str], ...] = ()
    if episode.images:  # at each frame, the camera's last image by then (the first before it)
        times = [t for t, _ in episode.images]
        picks = np.searchsorted(times, grid + 1e-9, side="right") - 1
        frames = tuple(
            (float(g), episode.images[max(0, int(k))][1]) for g, k in zip(grid, picks, strict=True)
        )

    def columns(values: np.ndarray) -> np.ndarray:
        return np.stack(
            [np.interp(grid, episode.t, values[:, j]) for j in range(values.shape[1])], axis=1
        )

    return replace(
        episode, t=grid, state=columns(episode.state), action=columns(episode.action), images=frames
    )
