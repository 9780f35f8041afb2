"""The exception tree of hubotd, so callers catch what they can handle.

::

    HubotError
    ├── ConfigError            a configuration value is wrong (names the key and the expectation)
    ├── DriverError            something on a bus went wrong
    │   ├── BusUnavailableError    the port / CAN adapter cannot be opened, or died (bus-off)
    │   ├── BusTimeoutError        a device did not answer within its timeout
    │   ├── DriverProtocolError    a reply was malformed or not the one expected
    │   ├── DeviceMismatchError    the start-up scan found missing ids or wrong models
    │   ├── LifecycleError         a call that the bus's lifecycle state does not allow
    │   └── SetupError             a setup tool could not do, or confirm, what was asked
    └── SafetyError            a goal was refused, or a safety fault stopped a part

Wire-format errors of ``protocol/`` are :class:`hubotd.protocol.errors.ProtocolError`; the drivers
count them and, where a caller must see one, wrap it in :class:`DriverProtocolError`.
"""

from __future__ import annotations


class HubotError(Exception):
    """Base of every error hubotd raises on purpose."""


class ConfigError(HubotError, ValueError):
    """A configuration key or value is wrong; the message names it and what was expected."""


class DriverError(HubotError):
    """A bus or device problem."""


class BusUnavailableError(DriverError):
    """The bus cannot be opened or has died (unplugged adapter, bus-off, closed port)."""


class BusTimeoutError(DriverError):
    """No answer within the timeout."""


class DriverProtocolError(DriverError):
    """A malformed or unexpected reply."""


class DeviceMismatchError(DriverError):
    """The start-up scan found problems; ``problems`` lists every one, not just the first."""

    def __init__(self, bus: str, problems: list[str]) -> None:
        self.bus = bus
        self.problems = list(problems)
        super().__init__(f"bus {bus!r}: " + "; ".join(self.problems))


class LifecycleError(DriverError):
    """An operation the current lifecycle state does not allow (e.g. a goal while inactive)."""


class SetupError(DriverError):
    """A setup step (a scan, an id or rate change, a calibration, an ODrive's node id) could
    not be done or confirmed; the message says what, and what to do."""


class SafetyError(HubotError):
    """A goal was refused by a limit, or a safety fault stopped a part of the robot."""
