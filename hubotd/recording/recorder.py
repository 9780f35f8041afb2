"""The session recorder: a bounded queue that never blocks its producers, drained by one writer
thread into MCAP files (and candump logs, and any other :class:`Output` such as the live view).

Producers are the control loop (state publications, the applied commands, every byte of the
Dynamixel bus, every CAN frame sent), the CAN reader thread (frames received), the Zenoh
callbacks (each query received) and the trial thread (trial events). Each ``record*`` call
stamps the message and appends one tuple to a deque: no lock, no encoding, no I/O on the
producer's thread. A full queue drops the message and counts it (``stats()["dropped"]``, which
the daemon publishes in ``state/health``); nothing is dropped silently.

The writer thread turns each item into a JSON message and hands it to every output. The MCAP
output (:class:`McapOutput`) writes one file per session, rotated by size and by age, with
zstd chunks finished at least every ``flush_s`` (1 s): a ``kill -9`` loses at most that much,
and :func:`hubotd.recording.reader.read_messages` opens the file up to its last whole chunk.
What the file holds for each message is its profile's (``[record] profile``,
:mod:`hubotd.recording.profiles`): the JSON message itself, or its ROS 2 topics in CDR.

Timestamps (``log_time`` and ``publish_time``, ns) are the wall clock at the recorder's start
plus the monotonic clock since, so they never go backwards within a session; the writer also
keeps each channel's times non-decreasing when two producer threads race.
"""

from __future__ import annotations

import collections
import io
import json
import logging
import os
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import IO, Any, Protocol

import can

from hubotd import __version__
from hubotd.protocol import cansimple as cs
from hubotd.protocol import dynamixel as dx
from hubotd.recording.channels import schema_for
from hubotd.recording.profiles import PROFILES, JsonProfile, Schema, Translator, profile_problem

log = logging.getLogger(__name__)

#: Item kinds in the queue: JSON bytes ready to write; a Python object to encode; a Dynamixel
#: chunk; a CAN frame.
_JSON, _OBJECT, _DXL, _CAN = range(4)


@dataclass(frozen=True, slots=True)
class RecordSettings:
    """Where and how a session is recorded (``[record]``, ``docs/config.md``)."""

    #: The directory the files go to (created if missing); None: no files (a live view alone).
    directory: Path | None
    #: A file is closed and the next one begun when it reaches this many bytes: 512 MiB keeps a
    #: file small enough to copy off a robot and open on a laptop.
    max_file_bytes: int = 512 * 1024 * 1024
    #: ... or this age: one file per hour makes "the recording of 14:00" easy to find.
    max_file_s: float = 3600.0
    #: Messages waiting for the writer before new ones are dropped (and counted): 20,000 is
    #: about 20 s of a 100 Hz session's traffic, so a slow disk's stall is absorbed.
    queue_size: int = 20_000
    #: The longest a message waits in memory before its chunk is on disk (what kill -9 loses).
    flush_s: float = 1.0
    #: Each bus's raw traffic (raw/<bus>): every Dynamixel packet, every CAN frame.
    raw: bool = True
    #: Each CAN bus's frames also as a candump .log beside the MCAP (python-can's writer).
    candump: bool = True
    #: The live view for Foxglove (hubotd.recording.live, the ``live`` extra): off unless
    #: asked for, since it is a server; loopback only unless the host is changed on purpose.
    live: bool = False
    live_host: str = "127.0.0.1"
    live_port: int = 8765
    #: Frames per second of wall time of the twin's head camera (``camera/head``, JPEG), on a
    #: daemon whose twin has a world; 0: none. 5 keeps a person's hand readable in a dataset at
    #: about 60 kB/s; the render runs on a thread of its own, never in the control loop.
    camera_fps: float = 0.0
    #: What the MCAP files hold (:mod:`hubotd.recording.profiles`): "json", every message as
    #: the API publishes it, with its JSON schema; "ros2", the ROS 2 topics as CDR that ROS 2
    #: tools read (hubotd.recording.ros2_profile). The live view is JSON either way.
    profile: str = "json"

    def __post_init__(self) -> None:
        if self.profile not in PROFILES:
            raise ValueError(
                f"record profile {self.profile!r}: expected one of {', '.join(PROFILES)}"
            )


def make_profile(name: str) -> Translator:
    """The translator of profile ``name``: ``ValueError`` for an unknown one, ``RuntimeError``
    naming the extra to install when the ``ros2`` profile's rosbags is missing (raised when the
    recorder is built, before any file opens, never on the writer thread)."""
    problem = profile_problem(name)
    if problem is not None:
        raise (RuntimeError if name in PROFILES else ValueError)(problem)
    if name == "ros2":
        from hubotd.recording.ros2_profile import Ros2Profile

        return Ros2Profile()
    return JsonProfile()


class Output(Protocol):
    """What the writer thread hands every message to (the MCAP file, the live view)."""

    def write(self, topic: str, log_time_ns: int, data: bytes, schema: tuple[str, Any]) -> None:
        """One JSON message on ``topic``; ``schema`` is (name, JSON schema) from channels.py."""

    def tick(self, now_ns: int) -> None:
        """Called about every 20 ms when idle, and after each batch: time-based work."""

    def close(self) -> None:
        """Finish: the recorder is closing."""


def _stamp(moment: datetime) -> str:
    return moment.astimezone(UTC).strftime("%Y%m%dT%H%M%SZ")


class CandumpWriter(can.CanutilsLogWriter):
    """python-can's candump ``-L`` writer, with each RTR frame's DLC written as candump does.

    python-can 4.6.1 writes a remote frame as ``029#R``, its DLC left out; candump (can-utils'
    ``lib.c``) writes ``029#R8``: the DLC as one digit after the R, when it is not 0, and reads
    it back the same way. A bare R is a remote frame asking for 0 bytes, so ``cantools decode``
    reported "Wrong data size: 0 instead of 8" on every query line. python-can's ``LogReader``
    reads the digit (``dlc``, ``is_remote_frame``). The line stays python-can's own (timestamp,
    channel, id, direction), with only the digit put in.
    """

    def on_message_received(self, msg: can.Message) -> None:
        """Write ``msg`` as one candump line."""
        if not msg.is_remote_frame or msg.is_error_frame or not 0 < msg.dlc <= cs.CAN_DLC_MAX:
            super().on_message_received(msg)
            return
        out, line = self.file, io.StringIO()
        self.file = line  # python-can's writer formats the line into this buffer
        try:
            super().on_message_received(msg)
        finally:
            self.file = out
        text = line.getvalue()
        head, rtr, tail = text.rpartition("#R")
        if rtr and not tail[:1].isdigit():  # a python-can that writes the DLC itself is trusted
            text = f"{head}#R{msg.dlc}{tail}"
        out.write(text)


class McapOutput:
    """MCAP files in one directory: ``<prefix>-<UTC start>-<seq>.mcap``, rotated by size and
    age; each CAN bus's frames also in ``<same stem>-<bus>.log`` (candump format, written by
    python-can's own :class:`can.CanutilsLogWriter` through :class:`CandumpWriter`), rotated
    with it. The settings' profile decides what each message becomes in the file
    (:attr:`profile`); a message it cannot translate is counted there and skipped."""

    def __init__(
        self,
        settings: RecordSettings,
        *,
        prefix: str = "hubotd",
        metadata: Mapping[str, str] | None = None,
        path: Path | None = None,
    ) -> None:
        self.settings = settings
        self.prefix = prefix
        #: The first file's exact path (``hubot record --out F.mcap``); the files a rotation
        #: begins are F-002.mcap, F-003.mcap ...
        self.path = path
        self.metadata = dict(metadata or {})
        #: The file's profile: what each message becomes in it, and what a file begins with.
        self.profile = make_profile(settings.profile)
        assert settings.directory is not None
        self.directory = Path(settings.directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.files: list[Path] = []
        self.candump_files: list[Path] = []
        self.bytes_written = 0  # of the closed files
        self._session = _stamp(datetime.now(UTC))
        self._seq = 0
        self._stream: IO[bytes] | None = None
        self._writer: Any = None
        self._opened_ns = 0
        self._last_flush_ns = 0
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._sequence: dict[int, int] = {}
        # Each topic's last log time, across files: a channel fed from two recorded topics (the
        # ROS 2 /tf, from state/joints and state/base) whose Zenoh callbacks race stays in order.
        self._last_ns: dict[str, int] = {}
        self._candump: dict[str, CandumpWriter] = {}

    # -- files

    def _open(self, now_ns: int) -> None:
        from mcap.writer import CompressionType, Writer

        self._seq += 1
        if self.path is not None:
            stem = self.path.stem if self._seq == 1 else f"{self.path.stem}-{self._seq:03d}"
            path = self.path.with_name(f"{stem}.mcap")
        else:
            path = self.directory / f"{self.prefix}-{self._session}-{self._seq:03d}.mcap"
        self._stream = open(path, "wb")  # noqa: SIM115 - closed by _close_file
        # Chunks no bigger than an eighth of a file: a chunk reaches the file only when it is
        # finished, so a file rotates within about that much of its limit.
        chunk = max(4096, min(1 << 20, self.settings.max_file_bytes // 8))
        self._writer = Writer(self._stream, chunk_size=chunk, compression=CompressionType.ZSTD)
        self._writer.start(profile=self.profile.mcap_profile, library=f"hubotd {__version__}")
        if self.metadata:
            self._writer.add_metadata("hubotd", {**self.metadata, "file_seq": str(self._seq)})
        self._schemas.clear()
        self._channels.clear()
        self._sequence.clear()
        self._opened_ns = self._last_flush_ns = now_ns
        self.files.append(path)
        log.info("recording to %s", path)
        try:
            first = self.profile.begin_file(now_ns)
        except Exception as exc:  # the file goes on without them
            self.profile.skipped("the start of a file", exc)
            first = []
        for topic, data, schema in first:
            self._add(topic, now_ns, data, schema)

    def _close_file(self) -> None:
        if self._writer is None:
            return
        assert self._stream is not None
        stream, writer = self._stream, self._writer
        # Forgotten first: stats() on another thread must never tell() a closed file.
        self._writer = self._stream = None
        writer.finish()
        self.bytes_written += stream.tell()
        stream.close()
        for writer in self._candump.values():
            writer.stop()
        self._candump.clear()

    def _channel(self, topic: str, schema: Schema) -> int:
        channel = self._channels.get(topic)
        if channel is None:
            schema_id = self._schemas.get(schema.name)
            if schema_id is None:
                schema_id = self._writer.register_schema(
                    name=schema.name, encoding=schema.encoding, data=schema.data
                )
                self._schemas[schema.name] = schema_id
            channel = self._writer.register_channel(
                topic=topic,
                message_encoding=schema.message_encoding,
                schema_id=schema_id,
                metadata=self.profile.channel_metadata(topic),
            )
            self._channels[topic] = channel
            self._sequence[channel] = 0
        return channel

    def _add(self, topic: str, log_time_ns: int, data: bytes, schema: Schema) -> None:
        log_time_ns = max(log_time_ns, self._last_ns.get(topic, 0))
        self._last_ns[topic] = log_time_ns
        channel = self._channel(topic, schema)
        seq = self._sequence[channel] = self._sequence[channel] + 1
        self._writer.add_message(
            channel_id=channel,
            log_time=log_time_ns,
            data=data,
            publish_time=log_time_ns,
            sequence=seq,
        )

    @property
    def current_bytes(self) -> int:
        stream = self._stream
        try:
            return stream.tell() if stream is not None else 0
        except ValueError:  # closed by the writer between the read and the call
            return 0

    # -- Output

    def write(self, topic: str, log_time_ns: int, data: bytes, schema: tuple[str, Any]) -> None:
        """One message: what the profile makes of it goes into the file, at its log time. A
        translation that raises is counted and skipped; only the file's own failure (a full
        disk) raises, which takes the file out (:class:`Recorder`)."""
        if self._writer is None:
            self._open(log_time_ns)
        try:
            messages = self.profile.translate(topic, log_time_ns, data, schema)
        except Exception as exc:  # a translator's own slip: never the end of the file
            self.profile.skipped(topic, exc)
            return
        for out_topic, payload, out_schema in messages:
            self._add(out_topic, log_time_ns, payload, out_schema)

    def write_can(self, bus: str, msg: can.Message, now_ns: int) -> None:
        """One frame into the bus's candump log (opened with the current MCAP file)."""
        if self._writer is None:
            self._open(now_ns)
        writer = self._candump.get(bus)
        if writer is None:
            stem = self.files[-1].stem
            path = self.directory / f"{stem}-{bus}.log"
            writer = CandumpWriter(path, channel=bus)
            self._candump[bus] = writer
            self.candump_files.append(path)
        writer.on_message_received(msg)

    def tick(self, now_ns: int) -> None:
        if self._writer is None:
            return
        s = self.settings
        too_big = self._stream is not None and self._stream.tell() >= s.max_file_bytes
        if too_big or now_ns - self._opened_ns >= s.max_file_s * 1e9:
            self._close_file()  # the next message opens the next file
            return
        if now_ns - self._last_flush_ns >= s.flush_s * 1e9:
            self._last_flush_ns = now_ns
            self._writer.flush()  # the chunk so far is on disk: kill -9 loses no more
            for writer in self._candump.values():
                writer.file.flush()

    def close(self) -> None:
        self._close_file()


class Recorder:
    """The bounded queue, the writer thread and its outputs. :meth:`start`, ``record*``,
    :meth:`stats`, :meth:`close`."""

    def __init__(
        self,
        settings: RecordSettings,
        *,
        outputs: Iterable[Output] = (),
        prefix: str = "hubotd",
        metadata: Mapping[str, str] | None = None,
        files: bool = True,
        path: Path | None = None,
    ) -> None:
        self.settings = settings
        files = files and settings.directory is not None
        self.mcap = (
            McapOutput(settings, prefix=prefix, metadata=metadata, path=path) if files else None
        )
        self.outputs: list[Output] = ([self.mcap] if self.mcap is not None else []) + list(outputs)
        self._queue: collections.deque[tuple[Any, ...]] = collections.deque()
        self._max = settings.queue_size
        self._epoch_ns = time.time_ns() - time.monotonic_ns()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._closed = False
        self.dropped = 0
        self._drop_lock = threading.Lock()  # only taken on the drop path: exact counts
        self.written = 0
        self.bad = 0  # messages that could not be encoded (counted, logged, skipped)
        self.failed: str | None = None  # why an output failed, if one did
        self._last: dict[str, int] = {}
        self._carry: dict[str, bytes] = {}  # per bus and direction: a packet's first part
        self._kinds: dict[str, str] = {}

    # ------------------------------------------------------------------ producers, any thread

    def now_ns(self) -> int:
        """The recording's clock: wall time at the start plus the monotonic time since."""
        return self._epoch_ns + time.monotonic_ns()

    def _put(self, item: tuple[Any, ...]) -> None:
        # A deque's append is atomic under the GIL; the length test may let a racing producer
        # past the bound by one, which is harmless. Never a lock, never a wait.
        if len(self._queue) >= self._max:
            with self._drop_lock:  # two producers may drop at once; += alone could lose one
                self.dropped += 1
            return
        self._queue.append(item)

    def record(self, topic: str, data: bytes) -> None:
        """A JSON message, already encoded (the API's publications)."""
        self._put((_JSON, topic, self._epoch_ns + time.monotonic_ns(), data))

    def record_object(self, topic: str, obj: Any) -> None:
        """A JSON-able object (dicts, lists, dataclasses), encoded on the writer thread."""
        self._put((_OBJECT, topic, self._epoch_ns + time.monotonic_ns(), obj))

    def tap(self, wire: str, bus: str) -> Callable[[str, Any], None] | None:
        """The tap for a bus whose raw traffic has the format ``wire`` (``MotorBus.wire``),
        or None for a format this recorder does not write."""
        if wire == "dynamixel":
            return self.dynamixel_tap(bus)
        if wire == "can":
            return self.can_tap(bus)
        return None

    def dynamixel_tap(self, bus: str) -> Callable[[str, bytes], None]:
        """The callable a Dynamixel driver calls with ("tx"|"rx", bytes) for every write and
        every read of its port (``DynamixelBus.wire_tap``)."""
        topic = f"raw/{bus}"
        self._kinds[topic] = "dxl"
        put = self._put
        epoch = self._epoch_ns
        mono = time.monotonic_ns

        def tap(direction: str, data: bytes) -> None:
            put((_DXL, topic, epoch + mono(), (direction, bytes(data))))

        return tap

    def can_tap(self, bus: str) -> Callable[[str, can.Message], None]:
        """The callable an ODrive driver calls with ("tx"|"rx", frame) for every frame it sends
        and receives (``ODriveBus.wire_tap``)."""
        topic = f"raw/{bus}"
        self._kinds[topic] = "can"
        put = self._put
        epoch = self._epoch_ns
        mono = time.monotonic_ns

        def tap(direction: str, msg: can.Message) -> None:
            put((_CAN, topic, epoch + mono(), (direction, msg)))

        return tap

    def stats(self) -> dict[str, Any]:
        """What ``state/health`` reports under ``recording``."""
        m = self.mcap
        return {
            "queued": len(self._queue),
            "written": self.written,
            "dropped": self.dropped,
            "bad": self.bad,
            "untranslated": m.profile.untranslated if m is not None else 0,
            "files": len(m.files) if m is not None else 0,
            "file": str(m.files[-1]) if m is not None and m.files else None,
            "bytes": (m.bytes_written + m.current_bytes) if m is not None else 0,
            "failed": self.failed,
        }

    # ------------------------------------------------------------------ the writer thread

    def start(self) -> Recorder:
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()
        return self

    def close(self, timeout: float = 10.0) -> None:
        """Write what is queued, finish the files. Safe to call twice."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None
        elif not self._closed:  # never started: what was queued is still written
            self._run()
        self._closed = True

    def _run(self) -> None:
        queue = self._queue
        try:
            while True:
                n = 0
                while queue and n < 5000 and not self._file_failed:
                    self._write(queue.popleft())
                    n += 1
                    if n % 64 == 0:
                        # Hand the GIL back: a long batch would otherwise hold the control
                        # loop's thread for up to the interpreter's switch interval (5 ms).
                        time.sleep(0)
                if self._file_failed:
                    self._drain_as_dropped()
                now = self.now_ns()
                for out in list(self.outputs):
                    self._call(out, out.tick, now)
                self._publish_failure()
                if not queue:
                    if self._stop.is_set():
                        break
                    self._stop.wait(0.02)
        finally:
            for out in self.outputs:
                try:
                    out.close()
                except Exception as exc:
                    log.error("recording: closing %s: %s", type(out).__name__, exc)

    #: The MCAP output failed (a full disk): the queue is then only counted as dropped.
    _file_failed = False

    def _drain_as_dropped(self) -> None:
        """Count everything queued as dropped (the file is gone), one item at a time so that
        nothing a producer appends meanwhile escapes the count, and so that ``stats()`` between
        two items is short by one message at most (the one being moved)."""
        while True:
            try:
                self._queue.popleft()
            except IndexError:
                break
            with self._drop_lock:
                self.dropped += 1

    #: Why an output failed, told in ``failed`` once the message in flight is counted.
    _new_failure: str | None = None

    def _publish_failure(self) -> None:
        if self._new_failure is not None:
            self.failed, self._new_failure = self._new_failure, None

    def _call(self, out: Output, method: Callable[..., None], *args: Any) -> bool:
        """Call an output; one that raises is taken out (the others go on) and said so. The
        MCAP file failing (a full disk), or the last output, stops the recording: from then on
        every message is counted as dropped, never silently lost, and the robot goes on. The
        caller publishes the failure (``_publish_failure``) after counting its message, so that
        ``stats()`` never tells a failure whose message is in no count."""
        try:
            method(*args)
            return True
        except Exception as exc:
            name = "the MCAP file" if out is self.mcap else type(out).__name__
            self._new_failure = f"{name}: {type(exc).__name__}: {exc}"
            log.error("recording: %s failed, taken out: %s", name, exc)
            self.outputs.remove(out)
            if out is self.mcap or not self.outputs:  # nowhere left to write to
                self._file_failed = True
                self._max = 0
            try:
                out.close()
            except Exception as close_exc:
                log.debug("recording: closing a failed %s: %s", name, close_exc)
            return False

    def _write(self, item: tuple[Any, ...]) -> None:
        kind, topic, t_ns, payload = item
        # One producer per channel keeps order; two racing threads (Zenoh callbacks) may not.
        last = self._last.get(topic, 0)
        if t_ns < last:
            t_ns = last
        self._last[topic] = t_ns
        try:
            if kind == _JSON:
                data = payload
            elif kind == _OBJECT:
                data = json.dumps(payload, default=_plain, allow_nan=False).encode()
            elif kind == _DXL:
                data = self._dynamixel(topic, t_ns, *payload)
            else:
                data = self._can(topic, t_ns, *payload)
        except (TypeError, ValueError) as exc:  # a NaN, an object JSON cannot hold
            self.bad += 1
            if self.bad == 1 or self.bad % 1000 == 0:
                log.warning("recording: a %s message could not be encoded (%s)", topic, exc)
            return
        schema = schema_for(topic, self._kinds.get(topic))
        written = False
        for out in list(self.outputs):
            if self._call(out, out.write, topic, t_ns, data, schema) and out is self.mcap:
                written = True
        if written or (self.mcap is None and self.outputs):
            self.written += 1
        else:  # the file failed on this very message: it is counted, as every later one
            with self._drop_lock:
                self.dropped += 1
        self._publish_failure()

    def _dynamixel(self, topic: str, t_ns: int, direction: str, data: bytes) -> bytes:
        # The packets are told apart here, off the control loop, by their framing alone
        # (header, id, LEN, instruction): the driver has checked their CRCs, and the bytes are
        # in the message whatever they are. A packet split over two reads is named when its
        # end arrives; bytes that are no packet are skipped to the next header.
        key = f"{topic}/{direction}"
        buf = self._carry.pop(key, b"") + data
        packets = []
        pos = 0
        header = dx.HEADER
        while True:
            start = buf.find(header, pos)
            if start < 0:
                # Keep a possible header's beginning for the next read.
                tail = next((k for k in (3, 2, 1) if buf.endswith(header[:k])), 0)
                rest = buf[len(buf) - tail :] if tail else b""
                break
            if len(buf) < start + 8:
                rest = buf[start:]
                break
            end = start + 7 + (buf[start + 5] | buf[start + 6] << 8)
            if end > len(buf):
                rest = buf[start:]
                break
            ident, instruction = buf[start + 4], buf[start + 7]
            if instruction == dx.Instruction.STATUS:
                error = buf[start + 8] if end > start + 8 else 0
                packets.append(f'{{"id":{ident},"status":true,"error":{error}}}')
            else:
                packets.append(f'{{"id":{ident},"instruction":{instruction}}}')
            pos = end
        if rest and len(rest) < 4096:  # a runaway length field cannot hold memory
            self._carry[key] = rest
        # Written out by hand: every field is a number, a fixed word or hex (json.dumps costs
        # twice as much, and the writer thread shares the control loop's GIL).
        return (
            f'{{"t":{t_ns / 1e9!r},"dir":"{direction}","data":"{data.hex()}",'
            f'"packets":[{",".join(packets)}]}}'
        ).encode()

    def _can(self, topic: str, t_ns: int, direction: str, msg: can.Message) -> bytes:
        node = cmd_name = "null"
        extended, error_frame, remote = msg.is_extended_id, msg.is_error_frame, msg.is_remote_frame
        if not extended and not error_frame and msg.arbitration_id < 0x800:
            node_id, cmd = cs.split_arbitration_id(msg.arbitration_id)
            node = str(node_id)
            name = _COMMAND_NAMES.get(cmd)
            cmd_name = f'"{name}"' if name is not None else str(cmd)  # not CANSimple: the number
        if self.mcap is not None and self.settings.candump:
            frame = can.Message(
                timestamp=t_ns / 1e9,
                arbitration_id=msg.arbitration_id,
                is_extended_id=extended,
                is_remote_frame=remote,
                is_error_frame=error_frame,
                is_rx=direction == "rx",
                dlc=msg.dlc,
                data=msg.data,
                channel=topic[4:],
            )
            self.mcap.write_can(topic[4:], frame, t_ns)
        flags = f'"rtr":{_BOOL[bool(remote)]},"extended":{_BOOL[bool(extended)]}'
        return (
            f'{{"t":{t_ns / 1e9!r},"dir":"{direction}","id":{msg.arbitration_id},'
            f'"node":{node},"cmd":{cmd_name},{flags},'
            f'"error_frame":{_BOOL[bool(error_frame)]},"data":"{bytes(msg.data).hex()}"}}'
        ).encode()


_BOOL = ("false", "true")


#: CANSimple command id -> name (the enum's lookup is dearer than a dict's).
_COMMAND_NAMES = {int(c): c.name for c in cs.Command}


def wait_until(stop: threading.Event, duration: float | None) -> None:
    """Return when ``stop`` is set or, with a ``duration`` (s), when that much time has passed:
    how a recording session waits (``hubot record``, ``hubotd record can``), waking at least every
    0.2 s so that a signal handler's flag is seen."""
    deadline = None if duration is None else time.monotonic() + duration
    while not stop.is_set():
        left = None if deadline is None else deadline - time.monotonic()
        if left is not None and left <= 0:
            return
        stop.wait(0.2 if left is None else min(0.2, left))


def _plain(obj: Any) -> Any:
    """JSON for what ``json`` does not know: dataclasses, mappings, tuples, enums, paths."""
    import dataclasses
    import enum

    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}
    if isinstance(obj, Mapping):
        return dict(obj)
    if isinstance(obj, enum.Enum):
        return obj.value
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    if isinstance(obj, set | frozenset):
        return sorted(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON-serialisable")
