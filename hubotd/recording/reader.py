"""Reading a recording back: every message of an MCAP file, also of one cut short.

A file the recorder finished has a summary, and is read through it. A file cut short (the daemon
killed with ``kill -9``, a power cut) has no summary and ends inside a chunk: it is read from the
start, record by record, up to its last whole chunk, and :class:`Recording` says it was
``truncated``. That is what the MCAP library's own ``mcap recover`` would keep.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

#: The eight bytes every MCAP file starts with (the MCAP specification).
MCAP_MAGIC = b"\x89MCAP0\r\n"


@dataclass(frozen=True, slots=True)
class Message:
    """One recorded message: its channel's topic, the log time (ns) and the decoded JSON."""

    topic: str
    log_time_ns: int
    data: bytes

    def json(self) -> Any:
        return json.loads(self.data)


@dataclass(slots=True)
class Recording:
    """What :func:`read_recording` found in one file."""

    path: Path
    messages: list[Message] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    schemas: dict[str, str] = field(default_factory=dict)  # topic -> schema name
    truncated: bool = False
    #: Where a truncated file stopped being readable (the MCAP library's error), or "".
    cut: str = ""

    def topics(self) -> dict[str, int]:
        """Message count per topic."""
        out: dict[str, int] = {}
        for m in self.messages:
            out[m.topic] = out.get(m.topic, 0) + 1
        return out

    def of(self, topic: str) -> list[Message]:
        return [m for m in self.messages if m.topic == topic]


def _read_whole(path: Path) -> Recording | None:
    from mcap.reader import make_reader

    rec = Recording(path)
    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            if summary is None:
                return None
            for schema, channel, message in reader.iter_messages(log_time_order=False):
                rec.messages.append(Message(channel.topic, message.log_time, message.data))
                if schema is not None:
                    rec.schemas[channel.topic] = schema.name
            for meta in reader.iter_metadata():
                rec.metadata[meta.name] = dict(meta.metadata)
    except Exception:  # no footer, a bad summary: read it the long way
        return None
    return rec


def _read_stream(path: Path) -> Recording:
    from mcap.records import Channel, Chunk, Metadata, Schema
    from mcap.records import Message as McapMessage
    from mcap.stream_reader import StreamReader, breakup_chunk

    with open(path, "rb") as f:
        head = f.read(len(MCAP_MAGIC))
    if head != MCAP_MAGIC:  # not a recording cut short: not a recording at all
        raise ValueError(f"{path}: not an MCAP file (it does not start with the MCAP magic)")
    rec = Recording(path, truncated=True)
    channels: dict[int, Channel] = {}
    schemas: dict[int, Schema] = {}

    def take(record: Any) -> None:
        if isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            channels[record.id] = record
            if record.schema_id in schemas:
                rec.schemas[record.topic] = schemas[record.schema_id].name
        elif isinstance(record, McapMessage):
            channel = channels.get(record.channel_id)
            if channel is not None:
                rec.messages.append(Message(channel.topic, record.log_time, record.data))
        elif isinstance(record, Metadata):
            rec.metadata[record.name] = dict(record.metadata)

    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, skip_magic=False, emit_chunks=True).records:
                if isinstance(record, Chunk):
                    for inner in breakup_chunk(record, validate_crc=True):
                        take(inner)
                else:
                    take(record)
        except Exception as exc:  # the cut: a record or chunk that ends early, or fails its CRC
            rec.cut = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
    return rec


def read_recording(path: str | os.PathLike[str]) -> Recording:
    """Every message of one MCAP file, in file order (which is log-time order per channel)."""
    p = Path(path)
    return _read_whole(p) or _read_stream(p)


def iter_files(directory: str | os.PathLike[str]) -> Iterator[Path]:
    """The MCAP files of a recording directory, oldest first."""
    yield from sorted(Path(directory).glob("*.mcap"))
