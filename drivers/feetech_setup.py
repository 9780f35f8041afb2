"""Setting up Feetech STS servos (the STS3215): the family's port and numbers.

For servos straight from the box (id 1 at 1 Mbit/s, every one of them) or servos whose id and
rate are unknown: :class:`FeetechServoPort` pings every id at every STS rate and lists who
answers (id, model number, firmware, rate), and changes one servo's ID (5) or Baud_Rate (6),
EEPROM items, confirmed by reading them back where the servo went. The scan, the checks and
order of a change, the words and the walk of a new robot's servos are :mod:`.servo_setup`'s,
shared with Dynamixel; this module is the Feetech wire under them (:data:`FEETECH`), through
the driver's own :class:`~hubotd.drivers.feetech.FeetechTransport`.

What differs from a Dynamixel, and is handled here:

- **The EEPROM lock.** With Lock (55) at 1, as every servo powers up, an EEPROM write takes
  effect at once and is lost at the next power-off (Feetech's STS memory table, address 55;
  the emulated servo does the same, :meth:`~hubotd.sim_backend.feetech.EmulatedStsServo.
  power_cycle`). A change is written unlocked (Lock := 0, read back), and the servo is locked
  again (Lock := 1, read back) at its new id or rate once the change is confirmed.
- **A Ping answers no model number.** The model (3-4) and the firmware (0-1) are read from each
  servo that answers; one that answers a model number hubotd has no table for is listed as
  "unknown" and never written to.
- **The status byte has no refusal.** Its bits are conditions (voltage, overload, ...), so an
  error bit in an answer does not mean the request was refused: whether a write took is
  decided by reading it back, and the condition is said beside it.
"""

from __future__ import annotations

from hubotd.drivers.errors import DriverError, SetupError
from hubotd.drivers.feetech import STATUS_OVERHEAD, FeetechBusConfig, FeetechTransport
from hubotd.drivers.servo_setup import (
    STOP_THE_MASTER,
    Answer,
    Found,
    ServoFamily,
    ServoPort,
    setup_settings,
)
from hubotd.protocol import feetech as fe
from hubotd.protocol.control_table import ControlTable, Register
from hubotd.protocol.feetech_table import (
    BAUD_RATES,
    FEETECH_MODELS,
    LOCK_REGISTER,
    LOCKED,
    STS3215,
    UNLOCKED,
)

#: The STS rates in bit/s, index = Baud_Rate (6) value: 1 Mbit/s (the factory rate) first.
RATES: tuple[int, ...] = tuple(BAUD_RATES[i] for i in sorted(BAUD_RATES))
#: Bytes of a Ping and of its answer (a status packet without parameters).
PING_BYTES = 6
PING_REPLY_BYTES = STATUS_OVERHEAD
#: Firmware_Major_Version (0) to Model_Number (3-4): who a servo is, in one read.
IDENTITY_ADDRESS, IDENTITY_LENGTH = STS3215.span("Firmware_Major_Version", "Model_Number")

FEETECH = ServoFamily(
    name="Feetech",
    rates=RATES,
    rates_named="a Feetech STS rate",
    rate_examples="1M, 500k, 115.2k",
    models=FEETECH_MODELS,
    max_id=fe.MAX_ID,
    broadcast_id=fe.BROADCAST_ID,
    ping_bytes=PING_BYTES,
    ping_reply_bytes=PING_REPLY_BYTES,
    # Return_Delay_Time (7) at its maximum, 255 × 2 µs (no narrower range is documented).
    max_return_delay=STS3215["Return_Delay_Time"].si_max,
    power="7.4 V for the STS3215, 12 V for its 12 V version, through the bus adapter",
    torque_on="something drives it (a daemon, or another program that turned torque on), and "
    "a servo with a master must not change its id or rate under it. " + STOP_THE_MASTER,
    protocol_option=" --protocol feetech",
)


class FeetechServoPort(ServoPort[FeetechTransport]):
    """One serial port of Feetech STS servos, through the driver's transport, switched from
    rate to rate on the one open port."""

    family = FEETECH
    damage_counters = ("checksum_errors", "length_errors", "truncated_packets")

    def __init__(self, path: str) -> None:
        config = setup_settings(FeetechBusConfig, path, RATES[0])
        super().__init__(path, FeetechTransport(f"motors@{config.baudrate}", config))

    def _read(self, servo_id: int, baud: int, address: int, length: int) -> bytes:
        request = fe.Read(servo_id, address, length)
        wait = FEETECH.unicast_wait(baud, request_bytes=len(request.encode()))
        # Whatever condition bits the answer carries: they are not a refusal.
        status = self.at(baud).call(request, length, timeout=wait, retries=1, accept_errors=True)
        return status.params

    def _identify(self, servo_id: int, baud: int) -> tuple[int, str]:
        """(model number, firmware ``major.minor``) of a servo that answered a ping."""
        try:
            data = self._read(servo_id, baud, IDENTITY_ADDRESS, IDENTITY_LENGTH)
        except DriverError as exc:
            raise SetupError(
                f"id {servo_id} answers a ping at {baud} bit/s but not a read of its model "
                f"number: {exc}"
            ) from exc
        if len(data) != IDENTITY_LENGTH:
            raise SetupError(
                f"id {servo_id} answered a read of its model number with {len(data)} bytes, "
                f"expected {IDENTITY_LENGTH}"
            )
        model = STS3215["Model_Number"]
        at = model.address - IDENTITY_ADDRESS
        return model.decode(data[at : at + model.size]), f"{data[0]}.{data[1]}"

    def _found(self, replies: list[fe.StatusPacket], baud: int) -> list[Found]:
        identity = {i: self._identify(i, baud) for i in sorted({p.id for p in replies})}
        return [Found(p.id, *identity[p.id], baud, FEETECH) for p in replies]

    def _ping(self, servo_id: int, baud: int, replies: int) -> list[Found]:
        wait = FEETECH.unicast_wait(baud)
        got = self.at(baud).ping_replies(servo_id, timeout=wait, replies=replies)
        return self._found(got, baud)

    def _broadcast_ping(self, baud: int) -> list[Found]:
        return self._found(self.at(baud).broadcast_ping(FEETECH.broadcast_window(baud)), baud)

    def _write_once(self, servo_id: int, baud: int, reg: Register, value: int) -> list[Answer]:
        """Answered unless the servo's Response_Status_Level is 0 (reads and pings only)."""
        request = fe.Write(servo_id, reg.address, reg.encode(value))
        wait = FEETECH.unicast_wait(baud, request_bytes=len(request.encode()))
        got = self.at(baud).transact(request, 1, STATUS_OVERHEAD, wait)
        # The status byte has no refusal: its bits are conditions the servo reports.
        return [Answer(p.id, conditions=tuple(p.describe())) for p in got]

    def _set_lock(self, servo_id: int, baud: int, table: ControlTable, value: int) -> int:
        """Lock := ``value``, then what it reads. Confirmed by reading back, not by the write's
        answer (a servo at Response_Status_Level 0 answers none); tried twice, Lock being RAM
        that a second write cannot harm."""
        reg = table[LOCK_REGISTER]
        reads = -1
        for _ in range(2):
            self.write(servo_id, baud, reg, value, answer_ids={servo_id})
            reads = self.read(servo_id, baud, reg)
            if reads == value:
                break
        return reads

    def unlock(self, servo_id: int, baud: int, table: ControlTable) -> None:
        reads = self._set_lock(servo_id, baud, table, UNLOCKED)
        if reads != UNLOCKED:
            raise SetupError(
                f"id {servo_id} at {baud} bit/s did not unlock its EEPROM (Lock reads {reads} "
                f"after writing {UNLOCKED}): a change written now would be lost at power-off, "
                "so nothing was written"
            )

    def lock(self, servo_id: int, baud: int, table: ControlTable) -> str:
        try:
            reads = self._set_lock(servo_id, baud, table, LOCKED)
        except SetupError as exc:
            reads, why = None, str(exc)
        else:
            why = f"Lock reads {reads}"
        if reads != LOCKED:
            raise SetupError(
                f"the change is made and saved (it was written with the EEPROM unlocked), but id "
                f"{servo_id} at {baud} bit/s did not lock its EEPROM again ({why}): switch the "
                "servo off and on, which locks it"
            )
        return "EEPROM locked again (Lock reads 1): the change was saved and survives a power cycle"
