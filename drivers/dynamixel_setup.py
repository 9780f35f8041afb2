"""Setting up Dynamixel servos nobody has configured yet: the family's port and numbers.

For a bus of servos straight from the box (id 1 at 57,600 bit/s), or servos whose id and rate
are unknown: :class:`DynamixelServoPort` pings every id at every standard rate of the X series
and lists who answers, and changes one servo's ID (7) or Baud Rate (8), EEPROM items, confirmed
by reading them back from the servo; the walk of a robot's joints one servo at a time is
``hubotd motors setup``. The scan, the checks and order of a change, the words and the walk are
:mod:`.servo_setup`'s, shared with Feetech (:mod:`.feetech_setup`); this module is the
Dynamixel wire under them (:data:`DYNAMIXEL`: its ids, rates, models and timing). The
calibration (homing offsets, the calibration file) is :mod:`.dynamixel_calibration`.

Nothing here needs a configuration: the port, the ids and the rates are given, and a servo's
control table comes from the model number it answers a ping with. The bytes go through the
driver's own :class:`~hubotd.drivers.dynamixel.DynamixelTransport` (a monotonic deadline on
every receive, stale input flushed before every request, the stream parser and its error
counters) and the packets of :mod:`hubotd.protocol.dynamixel`. Run it with the daemon stopped:
two masters on one bus garble each other's packets. The command line
(``hubotd.cli.hubotd.motors``) parses the arguments and prints.
"""

from __future__ import annotations

from hubotd.drivers.dynamixel import DynamixelBusConfig, DynamixelTransport, PingReply
from hubotd.drivers.servo_setup import (
    STOP_THE_MASTER,
    Answer,
    Found,
    ServoFamily,
    ServoPort,
    setup_settings,
)
from hubotd.protocol import dynamixel as dx
from hubotd.protocol.control_table import MODELS, XM430_W350, Register

#: Baud Rate (8) value -> bit/s on the X series (e-manual, "Baud Rate"): index = register value.
#: The table of ``hubotd.config.schema.DYNAMIXEL_BAUDRATES``, which this layer may not import
#: (docs/design.md §3); tests/test_motors.py checks that the two agree.
BAUD_RATES: tuple[int, ...] = (
    9600, 57_600, 115_200, 1_000_000, 2_000_000, 3_000_000, 4_000_000, 4_500_000,
)  # fmt: skip

#: Return Delay Time (9) at its maximum, 254 × 2 µs: a servo set up by someone else may use it.
MAX_RETURN_DELAY = XM430_W350["Return_Delay_Time"].si_max
#: Bytes of a Ping instruction and of its status packet (model L/H, firmware).
PING_BYTES = 10
PING_REPLY_BYTES = 14

DYNAMIXEL = ServoFamily(
    name="Dynamixel",
    rates=BAUD_RATES,
    rates_named="a Dynamixel X-series rate",
    rate_examples="1M, 4.5M, 57.6k",
    models=MODELS,
    max_id=dx.MAX_ID,
    broadcast_id=dx.BROADCAST_ID,
    ping_bytes=PING_BYTES,
    ping_reply_bytes=PING_REPLY_BYTES,
    max_return_delay=MAX_RETURN_DELAY,
    power="12 V; their LED blinks once at power-on",
    torque_on="ID and Baud_Rate are EEPROM items, which the servo accepts only with torque off. "
    + STOP_THE_MASTER,
    silent_reads=" (a Status Return Level of 0 answers pings only)",
)
#: Bytes of a Read and of a one-byte Write instruction; of a Write's status packet.
READ_BYTES, WRITE1_BYTES, WRITE_REPLY_BYTES = 14, 13, 11


class DynamixelServoPort(ServoPort[DynamixelTransport]):
    """One serial port of Dynamixel Protocol 2.0 servos, through the driver's transport.

    A configured bus (:class:`~hubotd.drivers.dynamixel.DynamixelBus`) knows its servos' ids,
    model and rate; here none is known, so the transport is used directly, and switched from
    rate to rate on the one open port.
    """

    family = DYNAMIXEL
    damage_counters = ("crc_errors", "length_errors", "truncated_packets")

    def __init__(self, path: str) -> None:
        config = setup_settings(DynamixelBusConfig, path, BAUD_RATES[3])
        super().__init__(path, DynamixelTransport(f"motors@{config.baudrate}", config))

    def _found(self, replies: list[PingReply], baud: int) -> list[Found]:
        return [Found(r.id, r.model, r.firmware, baud, DYNAMIXEL) for r in replies]

    def _ping(self, servo_id: int, baud: int, replies: int) -> list[Found]:
        wait = DYNAMIXEL.unicast_wait(baud)
        return self._found(self.at(baud).ping(servo_id, timeout=wait, replies=replies), baud)

    def _broadcast_ping(self, baud: int) -> list[Found]:
        return self._found(self.at(baud).broadcast_ping(DYNAMIXEL.broadcast_window(baud)), baud)

    def _read(self, servo_id: int, baud: int, address: int, length: int) -> bytes:
        wait = DYNAMIXEL.unicast_wait(baud, request_bytes=READ_BYTES)
        request = dx.Read(servo_id, address, length)
        return self.at(baud).call(request, length, timeout=wait, retries=1).params

    def _write_once(self, servo_id: int, baud: int, reg: Register, value: int) -> list[Answer]:
        request = dx.Write(servo_id, reg.address, reg.encode(value))
        wait = DYNAMIXEL.unicast_wait(baud, request_bytes=WRITE1_BYTES)
        got = self.at(baud).transact(request, 1, WRITE_REPLY_BYTES, wait)
        return [Answer(p.id, "" if p.status.ok else p.status.describe()) for p in got]
