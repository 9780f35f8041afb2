"""A CAN link without threads, for the lockstep twin in one process: python-can interface
``hubotd-lockstep``.

On python-can's ``virtual`` interface every receiver is a thread (a ``can.Notifier``) that takes
frames from a queue when the scheduler lets it. In lockstep that made the twin depend on thread
timing: the emulated ODrives answered, and the driver saw their estimates, some time after the
frame was sent, so on a loaded machine a run's wheel motion (and what the head camera saw after a
base turn) differed from run to run (issue 16). Here a frame is delivered *during* ``send()``:

- :class:`LockstepCanLink` is the wire: :func:`LockstepCanLink.open` registers it under a channel
  name, and ``can.Bus(interface="hubotd-lockstep", channel=NAME)`` opens an end of it
  (:class:`LockstepCanBus`; the entry point is in pyproject.toml, so the driver opens its bus
  exactly as on a robot, from ``can_kwargs``).
- A frame sent on one end reaches every other end of the link before ``send()`` returns, like a
  broadcast bus (and like ``virtual``, not the sender itself).
- An end that has a receiver callback (:meth:`LockstepCanBus.serve_inline`) gets the frame by a
  call of it, in the sender's thread; an end without one queues it for ``recv()``, so a
  ``can.Notifier`` or a plain ``recv()`` loop still works on it.

The emulated ODrives reply from inside the driver's ``send()``, and send their cyclic messages
when the twin's lockstep clock advances (:meth:`EmulatedODriveAxis.tick
<hubotd.sim_backend.odrive.EmulatedODriveAxis.tick>`), so both sides see the same frames at the
same simulated times whatever the machine's load. Frames are not copied: no receiver changes
one (python-can's ``virtual`` deep-copies each, about 8 % of a lockstep cycle).

In-process only, by construction: a channel name means nothing outside the process that opened
it, and nothing is sent on any network.
"""

from __future__ import annotations

import threading
import uuid
from collections import deque
from collections.abc import Callable
from typing import Any, ClassVar

import can

__all__ = ["INTERFACE", "LockstepCanBus", "LockstepCanLink"]

#: The python-can interface name (entry point ``can.interface`` in pyproject.toml).
INTERFACE = "hubotd-lockstep"

Receiver = Callable[[can.Message], None]


class LockstepCanLink:
    """One in-process CAN wire; its ends are :class:`LockstepCanBus` instances."""

    _links: ClassVar[dict[str, LockstepCanLink]] = {}
    _links_lock: ClassVar[threading.Lock] = threading.Lock()

    def __init__(self, channel: str) -> None:
        self.channel = channel
        self._ends: list[LockstepCanBus] = []
        self._lock = threading.Lock()  # guards the list of ends, never held while delivering
        self.frames = 0  # frames sent on the link, by any end

    @classmethod
    def open(cls, channel: str | None = None) -> LockstepCanLink:
        """A new link under ``channel`` (a fresh name if None); refused if the name is taken."""
        name = channel or f"hubotd-lockstep-{uuid.uuid4().hex[:12]}"
        with cls._links_lock:
            if name in cls._links:
                raise ValueError(f"lockstep CAN channel {name!r} is already open")
            link = cls._links[name] = cls(name)
        return link

    @classmethod
    def find(cls, channel: str) -> LockstepCanLink | None:
        with cls._links_lock:
            return cls._links.get(channel)

    @property
    def can_kwargs(self) -> dict[str, Any]:
        """What a driver passes to ``can.Bus`` to open an end of this link."""
        return {"interface": INTERFACE, "channel": self.channel}

    def end(self) -> LockstepCanBus:
        """A new end of the link (as ``can.Bus(**self.can_kwargs)`` gives one)."""
        return LockstepCanBus(self.channel)

    def close(self) -> None:
        """Unregister the channel and shut every end down. Idempotent."""
        with self._links_lock:
            if self._links.get(self.channel) is self:
                del self._links[self.channel]
        with self._lock:
            ends = list(self._ends)
        for end in ends:
            end.shutdown()

    # ------------------------------------------------------------------ for the ends
    # (what a LockstepCanBus calls on its link as it opens, sends and shuts down)

    def attach(self, end: LockstepCanBus) -> None:
        """Add an end: from now on it gets every frame another end sends."""
        with self._lock:
            self._ends.append(end)

    def detach(self, end: LockstepCanBus) -> None:
        """Remove an end (it shut down); idempotent."""
        with self._lock:
            if end in self._ends:
                self._ends.remove(end)

    def deliver(self, sender: LockstepCanBus, msg: can.Message) -> None:
        """Hand a frame that ``sender`` sent to every other end, before returning."""
        with self._lock:
            others = [e for e in self._ends if e is not sender]
            self.frames += 1
        for end in others:  # outside the lock: a receiver may send in turn (a reply)
            end.accept(msg)


class LockstepCanBus(can.BusABC):
    """One end of a :class:`LockstepCanLink` (python-can interface ``hubotd-lockstep``)."""

    def __init__(self, channel: str, **kwargs: Any) -> None:
        link = LockstepCanLink.find(str(channel))
        if link is None:
            raise can.CanInitializationError(
                f"no lockstep CAN link {channel!r} in this process: the in-process twin opens "
                "it (a channel name means nothing to another process)"
            )
        self._link = link
        self._queue: deque[can.Message] = deque()
        self._ready = threading.Condition(threading.Lock())
        self._receiver: Receiver | None = None
        self.channel_info = f"hubotd lockstep CAN link {channel}"
        super().__init__(channel=channel, **kwargs)
        link.attach(self)

    def serve_inline(self, receiver: Receiver | None) -> None:
        """Deliver every frame for this end by calling ``receiver`` (None: queue for recv()).

        Frames queued before are handed to ``receiver`` first, in order.
        """
        with self._ready:
            self._receiver = receiver
            backlog = list(self._queue) if receiver is not None else []
            if receiver is not None:
                self._queue.clear()
        for msg in backlog:
            receiver(msg)  # type: ignore[misc]  # not None when there is a backlog

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        del timeout  # delivery is a function call: it never waits for the wire
        if self._is_shutdown:
            raise can.CanOperationError(f"{self.channel_info} is shut down")
        self._link.deliver(self, msg)

    def accept(self, msg: can.Message) -> None:
        """A frame from the link for this end: a call of its receiver (:meth:`serve_inline`),
        in the sender's thread, or queued for ``recv()``."""
        with self._ready:
            receiver = self._receiver
            if receiver is None:
                self._queue.append(msg)
                self._ready.notify()
                return
        receiver(msg)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        with self._ready:
            if not self._queue and timeout != 0:
                self._ready.wait_for(lambda: bool(self._queue) or self._is_shutdown, timeout)
            if self._queue:
                return self._queue.popleft(), False
        return None, False

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        self._link.detach(self)
        super().shutdown()
        with self._ready:
            self._receiver = None
            self._ready.notify_all()
