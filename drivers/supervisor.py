"""Rebuilding a dead bus with back-off, driven from a bus driver's read path.

A bus dies when its adapter is unplugged, its port is closed under it, or it goes bus-off; the
python-can ``Bus`` object is then useless and must be shut down and opened again. A bus driver
owns one :class:`BusSupervisor`: its listener and its send path call :meth:`mark_dead`, and its
``read()`` calls :meth:`poll` once per control cycle. ``poll`` rebuilds the bus by calling the
driver's rebuild callable, no more often than the :class:`Backoff` allows.

There is no thread here: the control loop already calls ``read()`` at a fixed rate, and a
rebuild that runs on the control thread cannot race the driver's own sends. The price is that a
rebuild blocks one control cycle, so the rebuild callable must bound its own duration (every
wait in it has a deadline); ``poll`` adds nothing that blocks.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable

from hubotd.drivers.errors import ConfigError

log = logging.getLogger(__name__)

__all__ = ["Backoff", "BusSupervisor"]


class Backoff:
    """Exponential back-off: ``initial``, ``initial·factor``, ... capped at ``maximum`` seconds."""

    def __init__(self, initial: float = 0.1, factor: float = 2.0, maximum: float = 5.0) -> None:
        for name, value in (("initial", initial), ("factor", factor), ("maximum", maximum)):
            if not math.isfinite(value) or value <= 0:
                raise ConfigError(f"back-off {name}={value!r}: expected a finite number > 0")
        if factor < 1.0:
            raise ConfigError(f"back-off factor={factor!r}: expected >= 1 (delays must not shrink)")
        if maximum < initial:
            raise ConfigError(f"back-off maximum={maximum!r} is below initial={initial!r}")
        self.initial = initial
        self.factor = factor
        self.maximum = maximum
        self._next = initial

    def next_delay(self) -> float:
        """The delay to wait before the next attempt; each call grows the following one."""
        delay = self._next
        self._next = min(self._next * self.factor, self.maximum)
        return delay

    def reset(self) -> None:
        """Back to ``initial`` (after a success)."""
        self._next = self.initial


class BusSupervisor:
    """Tracks whether a bus is alive and rebuilds it, with back-off, when :meth:`poll` is called.

    ``rebuild`` is the driver's callable that shuts the old bus down and opens a new one; it
    raises on failure and must bound its own duration. The first attempt after a death is made at
    the next :meth:`poll`; after a failed attempt the next one waits ``backoff.next_delay()``.
    :meth:`mark_dead` is thread-safe (listener threads call it); :meth:`poll` is meant to be
    called from one thread, the control loop's.
    """

    def __init__(
        self,
        name: str,
        rebuild: Callable[[], None],
        *,
        backoff: Backoff | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.name = name
        self._rebuild = rebuild
        self.backoff = backoff or Backoff()
        self._clock = clock
        self._lock = threading.Lock()
        self._dead = False
        self._reason = ""
        self._epoch = 0  # bumped by every mark_dead, so a death during a rebuild is not lost
        self._next_attempt = 0.0
        self.attempts = 0
        self.rebuilds = 0
        self.failures = 0

    @property
    def dead(self) -> bool:
        with self._lock:
            return self._dead

    @property
    def reason(self) -> str:
        """Why the bus was last marked dead ("" while it is alive)."""
        with self._lock:
            return self._reason if self._dead else ""

    def mark_dead(self, reason: str) -> None:
        """Record that the bus is unusable; the next :meth:`poll` tries to rebuild it."""
        with self._lock:
            self._epoch += 1
            if self._dead:
                return
            self._dead = True
            self._reason = reason
            self._next_attempt = self._clock()  # first attempt without waiting
        log.warning("bus %s: marked dead: %s", self.name, reason)

    def reset(self) -> None:
        """Forget any death (the driver has just opened the bus itself, e.g. in configure)."""
        with self._lock:
            self._dead = False
            self._reason = ""
            self.backoff.reset()

    def poll(self) -> bool:
        """True when the bus is alive (possibly after rebuilding it now), False while dead."""
        with self._lock:
            if not self._dead:
                return True
            now = self._clock()
            if now < self._next_attempt:
                return False
            epoch = self._epoch
            reason = self._reason
        self.attempts += 1
        log.info("bus %s: rebuild attempt %d (dead: %s)", self.name, self.attempts, reason)
        try:
            self._rebuild()
        except Exception as exc:  # any failure is retried later; the control loop must go on
            return self._failed(f"{type(exc).__name__}: {exc}")
        with self._lock:
            died_again = self._epoch != epoch
        if died_again:
            with self._lock:
                again = self._reason
            return self._failed(f"the new bus died during the rebuild ({again})")
        with self._lock:
            self._dead = False
            self._reason = ""
        self.backoff.reset()
        self.rebuilds += 1
        log.info("bus %s: rebuilt (rebuild %d)", self.name, self.rebuilds)
        return True

    def _failed(self, why: str) -> bool:
        self.failures += 1
        delay = self.backoff.next_delay()
        with self._lock:
            self._dead = True
            self._next_attempt = self._clock() + delay
        log.warning("bus %s: rebuild failed (%s); next attempt in %.2f s", self.name, why, delay)
        return False
