"""A client's recording of a robot's key space into an MCAP file, from any machine.

A client session subscribes to ``hubot/<id>/**`` and writes each JSON message it receives to the
file, on the channel named by its key under ``hubot/<id>/`` (``state/joints``, ``state/health``,
``trial/events`` ...), with the same schemas as the daemon's own recording
(``hubotd run --record``). It only listens: nothing is sent to the robot, so it cannot disturb
it, and the robot's access control decides what it may see. What a client cannot see is not in
the file: the queries other clients send, the daemon's applied commands and the raw bus
traffic are in the daemon's own recording only. Binary payloads (the twin's camera frames) are
counted and left out. ``profile="ros2"`` writes the file in the ROS 2 profile
(:mod:`hubotd.recording.ros2_profile`: ``/joint_states``, ``/tf``, ``/odom``, ``/diagnostics``
... as CDR) instead of the JSON one.

:func:`check_output` refuses a file or a duration that cannot be recorded before a session
opens, and :func:`stopped_by_signals` lets Ctrl-C and SIGTERM end a recording cleanly.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from datetime import datetime
from pathlib import Path
from typing import Any

import zenoh

from hubotd import __version__
from hubotd.client.connection import Target, UsageError, open_session
from hubotd.recording.profiles import profile_problem
from hubotd.recording.recorder import Recorder, RecordSettings, wait_until

# Zenoh sessions here are built by hubotd.api.session.loopback_config (connection.py):
# multicast and gossip scouting off, 127.0.0.1 endpoints unless the target says otherwise.

#: Who made the file, in its metadata: a client, so what the daemon alone sees is not in it.
RECORDED_BY = "hubot record (a client: no queries, no bus traffic)"


def check_output(out: Path, duration: float | None, profile: str = "json") -> None:
    """:class:`UsageError`, naming the option, for a duration that is not > 0, a file that is
    not an ``.mcap`` in an existing directory, or a profile that cannot record here (unknown,
    or ``ros2`` without rosbags)."""
    problem = profile_problem(profile)
    if problem is not None:
        raise UsageError(f"--profile {profile}: {problem}")
    if duration is not None and not duration > 0:
        raise UsageError(f"--duration {duration}: expected seconds > 0")
    if out.suffix != ".mcap":
        raise UsageError(f"--out {out}: expected a file name ending in .mcap")
    if not out.parent.is_dir():
        raise UsageError(f"--out {out}: the directory {out.parent} does not exist")


@contextmanager
def stopped_by_signals(stop: threading.Event) -> Iterator[None]:
    """While the block runs, SIGTERM and SIGINT (Ctrl-C) set ``stop``, so a recording ends
    cleanly, with its file whole; the previous handlers are back afterwards. Signals reach the
    main thread only: in another thread nothing is installed (stop it with a duration)."""

    def on_signal(_signum: int, _frame: Any) -> None:
        stop.set()

    main = threading.current_thread() is threading.main_thread()
    stops = (signal.SIGTERM, signal.SIGINT) if main else ()
    previous = {s: signal.signal(s, on_signal) for s in stops}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def record(
    target: Target,
    out: Path,
    duration: float | None = None,
    stop: threading.Event | None = None,
    on_started: Callable[[str], None] | None = None,
    profile: str = "json",
) -> dict[str, Any]:
    """Record ``target``'s key space into ``out`` (an ``.mcap`` file in an existing directory)
    for ``duration`` s, or until ``stop`` is set; ``on_started`` is given the key expression
    once it is subscribed; ``profile`` is the file's (``json`` or ``ros2``). The summary: the
    file(s), the profile, the messages per channel, the binary payloads left out per channel,
    the messages the recorder dropped and those the profile could not translate."""
    prefix = f"hubot/{target.robot_id}/"
    metadata = {
        "hubot": __version__,
        "robot_id": target.robot_id,
        "recorded_by": RECORDED_BY,
        "connect": ",".join(target.endpoints),
        "started": datetime.now().astimezone().isoformat(timespec="seconds"),
    }
    settings = RecordSettings(directory=out.parent, raw=False, candump=False, profile=profile)
    recorder = Recorder(settings, path=out, metadata=metadata, prefix="hubot")
    skipped: dict[str, int] = {}
    counts: dict[str, int] = {}
    stop = stop if stop is not None else threading.Event()
    lock = threading.Lock()  # Zenoh may call back from more than one thread

    def on_sample(sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        topic = key[len(prefix) :] if key.startswith(prefix) else key
        data = sample.payload.to_bytes()
        binary = not data.startswith(b"{")  # a camera frame, say: not a JSON message
        with lock:
            tally = skipped if binary else counts
            tally[topic] = tally.get(topic, 0) + 1
        if not binary:
            recorder.record(topic, data)

    recorder.start()
    try:
        with open_session(target) as session:
            subscriber: Any = session.declare_subscriber(f"{prefix}**", on_sample)
            if on_started is not None:
                on_started(f"{prefix}**")
            wait_until(stop, duration)
            subscriber.undeclare()
    finally:
        recorder.close()
    stats = recorder.stats()
    return {
        "file": str(out),
        "files": stats["files"],
        "profile": profile,
        "messages": dict(sorted(counts.items())),
        "skipped_binary": dict(sorted(skipped.items())),
        "dropped": stats["dropped"],
        "untranslated": stats["untranslated"],
    }
