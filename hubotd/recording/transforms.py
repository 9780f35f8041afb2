"""The robot's frames from its ``state/joints`` messages, for a viewer: one piece of code for the
live view's ``/tf`` (:mod:`hubotd.recording.live`) and the recording's
(:mod:`hubotd.recording.profiles`).

:class:`JointFrames` keeps the last position of every movable URDF joint, gives every joint's
parent → child transform from them (:class:`hubotd.planning.frames.UrdfTransforms`), and
decides when the next transforms are due, at most 50 times a second of log time.
:func:`frame_transforms_json` writes them as Foxglove's ``foxglove.FrameTransforms`` in JSON
(the schema is in :mod:`hubotd.recording.channels`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from typing import Any

from hubotd.planning.frames import JointTransform, UrdfTransforms

#: 50 Hz: what a viewer draws smoothly, and a fraction of the writer's time.
DEFAULT_PERIOD_NS = 20_000_000


class JointFrames:
    """The joints' latest positions and their transforms, and the rate the transforms go at.

    :meth:`due` is the rate rule: transforms are due ``period_ns`` after the previous ones were
    due, and never sooner than half a period after the last ones (so a stream's first two, or
    the first two after a pause, may be 10 ms apart: at most one more than 50 in any second).
    A plain "skip anything closer than 20 ms" would halve a 50 Hz ``state/joints`` stream,
    whose stamps come about 20 ms apart with a little jitter either way; this keeps every
    message of such a stream and still caps a faster one at 50 Hz. The rule runs on the
    messages' log times, not on the clock of the thread that reads them.
    """

    def __init__(
        self, kinematics: UrdfTransforms | None = None, *, period_ns: int = DEFAULT_PERIOD_NS
    ) -> None:
        if not period_ns > 0:
            raise ValueError(f"period_ns {period_ns!r}: expected > 0")
        self.kinematics = kinematics if kinematics is not None else UrdfTransforms()
        self.period_ns = period_ns
        self._positions: dict[str, float] = {}
        self._due_ns: int | None = None
        self._last_ns: int | None = None

    def restart(self) -> None:
        """Forget when the last transforms went: the next message's are due (a new stream)."""
        self._due_ns = self._last_ns = None

    def due(self, t_ns: int) -> bool:
        """Whether a message logged at ``t_ns`` gets transforms; if so, counted as sent."""
        due, last, period = self._due_ns, self._last_ns, self.period_ns
        if due is not None and last is not None:
            if t_ns < due or t_ns - last < period // 2:
                return False
            # Next due one period after this one was due; after a gap, from now (no burst).
            self._due_ns = due + period if t_ns - due < period else t_ns + period // 2
        else:
            self._due_ns = t_ns + period // 2
        self._last_ns = t_ns
        return True

    def update(self, joints: Any) -> None:
        """Take the positions of a ``state/joints`` message's ``joints`` object. A joint not
        reported (its bus not configured) or whose position is not a finite number keeps its
        last position: the model holds still rather than snapping to zero."""
        if not isinstance(joints, dict):
            return
        for name in self.kinematics.movable:
            state = joints.get(name)
            position = state.get("position") if isinstance(state, dict) else None
            if isinstance(position, int | float) and math.isfinite(position):
                self._positions[name] = float(position)

    def transforms(self) -> list[JointTransform]:
        """Every URDF joint's transform at the positions taken so far (0 before any)."""
        return self.kinematics.transforms(self._positions)

    def from_message(self, data: bytes) -> list[JointTransform]:
        """:meth:`update` with one ``state/joints`` message's JSON, then :meth:`transforms`;
        ``ValueError`` when the message is not a JSON object."""
        obj = json.loads(data)
        if not isinstance(obj, dict):
            raise ValueError(f"state/joints: expected a JSON object, got {type(obj).__name__}")
        self.update(obj.get("joints") or {})
        return self.transforms()


def frame_transforms_json(t_ns: int, transforms: Sequence[JointTransform]) -> bytes:
    """``foxglove.FrameTransforms`` as JSON: each transform stamped ``t_ns`` (ns since the Unix
    epoch, the message's log time) as ``{"sec", "nsec"}``; ``ValueError`` for a number that is
    not finite (JSON has none)."""
    stamp = {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}
    out = []
    for t in transforms:
        (x, y, z), (qx, qy, qz, qw) = t.translation, t.rotation
        out.append(
            {
                "timestamp": stamp,
                "parent_frame_id": t.parent,
                "child_frame_id": t.child,
                "translation": {"x": x, "y": y, "z": z},
                "rotation": {"x": qx, "y": qy, "z": qz, "w": qw},
            }
        )
    return json.dumps({"transforms": out}, allow_nan=False, separators=(",", ":")).encode()
