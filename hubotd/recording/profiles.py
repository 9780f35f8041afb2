"""What a recording's messages become in its MCAP file: the profiles (``[record] profile``).

The writer thread hands :class:`~hubotd.recording.recorder.McapOutput` each message as its
topic, its JSON bytes and its JSON schema (:mod:`hubotd.recording.channels`). The file's
:class:`Translator` turns that into zero or more messages of the file, each with the schema it
is written with, and says what every new file begins with:

- ``json`` (the default, :class:`JsonProfile`): every message as it came, on its own channel
  with its JSON schema (schema encoding ``jsonschema``, message encoding ``json``), and what a
  viewer needs to draw the robot: ``/robot_description`` (the URDF) at the start of each file,
  and ``/tf`` (``foxglove.FrameTransforms``) from ``state/joints``, at most 50 times a second,
  computed by the live view's code (:mod:`hubotd.recording.transforms`);
- ``ros2`` (:class:`hubotd.recording.ros2_profile.Ros2Profile`): the ROS 2 topics as CDR with
  ``ros2msg`` schemas, so that ROS 2 tools and viewers read the file (``docs/recording.md``).

:func:`hubotd.recording.recorder.make_profile` makes the translator of a profile's name.

A translation that fails (a payload that is not what its channel promises) is counted in
:attr:`Translator.untranslated` and skipped, and the first failure and every thousandth are
logged: the writer thread, and so the file, never stops for one message.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from typing import Any

from hubotd import resources
from hubotd.planning.frames import UrdfTransforms
from hubotd.recording.channels import (
    JOINTS_TOPIC,
    ROBOT_DESCRIPTION,
    TF_TOPIC,
    schema_bytes,
    schema_for,
)
from hubotd.recording.transforms import JointFrames, frame_transforms_json

log = logging.getLogger(__name__)

#: The values of ``[record] profile`` (``--record-profile``, ``hubot record --profile``).
PROFILES = ("json", "ros2")
#: What to install for the ``ros2`` profile (rosbags: CDR and the message definitions).
ROS2_INSTALL_HINT = "pip install 'hubotd[ros2]'"


@dataclass(frozen=True, slots=True)
class Schema:
    """A channel's schema as the MCAP file records it, and its messages' encoding."""

    name: str
    #: The MCAP schema encoding: ``jsonschema`` or ``ros2msg``.
    encoding: str
    data: bytes
    #: The MCAP message encoding of the channel: ``json`` or ``cdr``.
    message_encoding: str


#: One message of the file: its topic, its bytes and its channel's schema.
Outgoing = tuple[str, bytes, Schema]


class Translator:
    """A profile: the file's messages for each recorded one, and a file's first messages.

    Subclasses set :attr:`mcap_profile` (the MCAP header's profile field) and implement
    :meth:`translate`; :meth:`begin_file` gives nothing unless overridden.
    """

    #: The profile field of every file's MCAP header ("" for none, "ros2" for ROS 2's).
    mcap_profile = ""

    def __init__(self) -> None:
        #: Messages (or the parts of one) that could not be translated, skipped.
        self.untranslated = 0

    def begin_file(self, t_ns: int) -> list[Outgoing]:
        """What a new file carries first, stamped ``t_ns`` (the log time of its first message)."""
        return []

    def translate(
        self, topic: str, t_ns: int, data: bytes, schema: tuple[str, dict[str, Any]]
    ) -> list[Outgoing]:
        """The file's messages for one recorded message (``schema`` is its JSON schema)."""
        raise NotImplementedError

    def channel_metadata(self, topic: str) -> dict[str, str]:
        """The metadata of the file's channel ``topic`` (none unless overridden)."""
        return {}

    def skipped(self, topic: str, exc: BaseException) -> None:
        """Count a message that could not be translated; log the first and every 1000th (a
        stream of bad payloads must not flood the daemon's log)."""
        self.untranslated += 1
        if self.untranslated == 1 or self.untranslated % 1000 == 0:
            log.warning(
                "recording: a %s message could not be translated (%s: %s); skipped, %d so far",
                topic,
                type(exc).__name__,
                exc,
                self.untranslated,
            )


class JsonProfile(Translator):
    """Every message as it came, on its own channel with its JSON schema; the URDF at the start
    of each file and the robot's frames from ``state/joints``.

    ``frames`` and ``urdf_text`` default to Hubot's URDF (``hubotd.resources.urdf()``).
    """

    def __init__(self, frames: UrdfTransforms | None = None, urdf_text: str | None = None) -> None:
        super().__init__()
        # One Schema per name, made once: the JSON text of a schema is not rebuilt per message.
        self._schemas: dict[str, Schema] = {}
        self.frames = JointFrames(frames)
        self.urdf_text = (
            urdf_text if urdf_text is not None else resources.urdf().read_text(encoding="utf-8")
        )
        # Encoded once: the same bytes open every file.
        self._description = json.dumps({"data": self.urdf_text}).encode()

    def schema(self, schema: tuple[str, dict[str, Any]]) -> Schema:
        """The MCAP schema of a (name, JSON schema) pair from :mod:`~hubotd.recording.channels`."""
        name, body = schema
        made = self._schemas.get(name)
        if made is None:
            made = Schema(name, "jsonschema", schema_bytes(body), "json")
            self._schemas[name] = made
        return made

    def begin_file(self, t_ns: int) -> list[Outgoing]:
        """The URDF, so that each file draws the robot on its own; and the rate of ``/tf``
        begun anew, so that the file's first ``state/joints`` message has its frames too."""
        self.frames.restart()
        return [(ROBOT_DESCRIPTION, self._description, self.schema(schema_for(ROBOT_DESCRIPTION)))]

    def translate(
        self, topic: str, t_ns: int, data: bytes, schema: tuple[str, dict[str, Any]]
    ) -> list[Outgoing]:
        """The message itself; after a ``state/joints`` message whose transforms are due, the
        ``/tf`` computed from it (a message they cannot be computed from is counted)."""
        out = [(topic, data, self.schema(schema))]
        if topic == JOINTS_TOPIC and self.frames.due(t_ns):
            try:
                tf = frame_transforms_json(t_ns, self.frames.from_message(data))
            except (ValueError, TypeError) as exc:  # not JSON, not an object, not finite
                self.skipped(topic, exc)
            else:
                out.append((TF_TOPIC, tf, self.schema(schema_for(TF_TOPIC))))
        return out


def profile_problem(name: str) -> str | None:
    """Why profile ``name`` cannot record here (unknown, or the ``ros2`` profile without
    rosbags), in words naming what to do; None when it can."""
    if name not in PROFILES:
        return f"profile {name!r}: expected one of {', '.join(PROFILES)}"
    if name == "ros2":
        try:
            import rosbags.typesys  # noqa: F401 - only whether the ros2 extra is installed
        except ImportError:
            return f"the ros2 profile needs rosbags, which is not installed: {ROS2_INSTALL_HINT}"
    return None
