"""One 12-servo read+write cycle over a pty: hubotd's driver versus the official dynamixel-sdk.

The emulated bus (12 XM430-W350, return delay 0) runs in a child process on a pty, so this
process's CPU time is the master's alone. Both masters do the same cycle against the same
emulator in the same run:

- hubotd: ``DynamixelBus.read()`` (Fast Sync Read of current/velocity/position, converted to
  SI joint states, plus its periodic housekeeping read) then ``write()`` of 12 goals
  (one Sync Write);
- SDK: ``GroupSyncWrite`` of 12 goal positions, then ``GroupSyncRead`` of the same 10 bytes,
  with ``fastSyncRead()`` (the same instruction hubotd uses) and, as a second figure, the plain
  ``txRxPacket()`` Sync Read; ``getData`` for every servo's three values. The SDK busy-waits
  for a reply; hubotd blocks in ``select``. A third SDK figure (``sdk_same_reads_*``,
  ``speedup_same_reads``) adds hubotd's housekeeping read to the SDK's fast cycle (Indirect
  Data 1-5, which point at Torque_Enable, Bus_Watchdog, the input voltage and the temperature,
  every ``slow_every``-th cycle): the same work as hubotd's cycle, where the plain ``speedup``
  gives the SDK one round trip a cycle against hubotd's 1 + 1/``slow_every``.

The pty floor, in the same run: the kernel's round trip for the same bytes on the same kind of
pty, with nothing to emulate. A child process (started like the emulator's) holds the device end
of a :class:`~hubotd.sim_backend.serial_links.PtyLink` and answers like the bus, without parsing:
it reads the cycle's Fast Sync Read request (26 bytes), writes a Fast Sync Read reply of the
same size the emulated bus sends (8 + 12 × (10 + 4) = 176 bytes), then reads the Sync Write
(74 bytes, no reply). This process opens ``PtyLink.path`` with pyserial as the driver does
(``serial.Serial``, same timeout) and, in the driver's blocking style (``read`` of the whole
expected reply, which waits in ``select``; no busy-wait), writes the request, reads the reply,
writes the Sync Write. The same cycle with plain ``os.write``/``select``/``os.read`` on the fd
gives ``pty_floor_raw_os_us_per_cycle`` (what pyserial itself costs is the difference). The
floor has no housekeeping read: hubotd's cycle adds one every ``slow_every``-th cycle (30), so
1 + 1/30 round trips a cycle on average is the least ``pty_floor_ratio`` its cycle could reach.

Rounds alternate between the masters and the median round is reported; ``speedup_paired_*``
are the median, least and greatest of each round's SDK wall time over hubotd's of the same
round (this VM's speed drifts between rounds), and ``*_p50_us_per_cycle`` the median single
cycle over all rounds (hubotd's housekeeping cycles apart: ``hubotd_housekeeping_p50_*``).
The last line is a JSON object with at least ``hubotd_cycles_per_s``, ``sdk_cycles_per_s``,
``speedup``,
``hubotd_cpu_us_per_cycle`` and ``sdk_cpu_us_per_cycle`` (the SDK figures are its fast mode),
``cpu_ratio`` (hubotd's CPU per cycle ÷ the SDK's, fast mode; also under its older name
``cpu_ratio_hubotd_over_sdk``), ``hubotd_missed_cycles`` and ``sdk_missed_cycles`` (cycles
whose read got no whole reply, counted over every round: a master that loses a status packet
under load goes on, as on a rough link, and its rate includes the miss),
``pty_floor_us_per_cycle`` (the floor's wall time per cycle)
and ``pty_floor_ratio`` (hubotd's wall time per cycle ÷ the floor's: how many kernel round trips
one hubotd cycle costs, emulator included). ``in_process_*`` keys repeat the masters' figures
with the emulator on a thread of this process; the floor is measured once, against a child.
"""

# ruff: noqa: E402 - the sys.path fix below has to run before the project imports
from __future__ import annotations

import sys
from pathlib import Path

_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

import argparse
import json
import multiprocessing as mp
import os
import select
import statistics
import struct
import threading
import time
from collections.abc import Callable
from multiprocessing.connection import Connection
from typing import Any, Literal

import dynamixel_sdk as sdk
import serial

from hubotd.drivers.base import JointConfig, JointLimits
from hubotd.drivers.dynamixel import DynamixelBus, DynamixelBusConfig
from hubotd.protocol import dynamixel as dx
from hubotd.protocol.control_table import XM430_W350

IDS = list(range(1, 13))
T = XM430_W350
READ_ADDR, READ_LEN = T.span("Present_Current", "Present_Position")


class _EmulatedBus:
    """The 12 emulated servos on a pty, served by a thread of the process that makes it."""

    def __init__(self) -> None:
        from hubotd.sim_backend.dynamixel import DynamixelBusEmulator, EmulatedServo
        from hubotd.sim_backend.physics import MonotonicClock
        from hubotd.sim_backend.serial_links import PtyLink

        clock = MonotonicClock()
        self.link = PtyLink()
        servos = [EmulatedServo(i, T, clock=clock) for i in IDS]
        self.bus = DynamixelBusEmulator(self.link.device, servos).start()

    def close(self) -> None:
        self.bus.stop()
        self.link.close()


def _emulator(conn: Connection) -> None:
    """Child process: the emulated bus on a pty until told to stop."""
    emulated = _EmulatedBus()
    conn.send(emulated.link.path)
    conn.recv()  # any message: stop
    emulated.close()


Round = tuple[float, float, list[float]]  # wall s per cycle, CPU s per cycle, each cycle's wall


def _measure(cycle: Callable[[int], None], cycles: int) -> Round:
    """(wall seconds, CPU seconds of the master's thread) per cycle, and each cycle's wall."""
    cycle(0)  # warm-up
    walls = []
    clock = time.perf_counter
    # thread_time: only the master's own CPU, not that of an emulator thread beside it.
    w0, c0 = clock(), time.thread_time()
    for k in range(cycles):
        t = clock()
        cycle(k)
        walls.append(clock() - t)
    return (clock() - w0) / cycles, (time.thread_time() - c0) / cycles, walls


#: Cycles a master missed (a reply lost or cut short on a loaded machine), by master: counted
#: and reported beside the rates rather than ending the run, as a master on a rough link must.
Missed = dict[str, int]


def hubotd_cycle(path: str, missed: Missed) -> tuple[Callable[[int], None], DynamixelBus]:
    joints = [JointConfig(f"j{i}", i, limits=JointLimits(-1.0, 1.0, velocity_max=4.0)) for i in IDS]
    bus = DynamixelBus("dxl", joints, DynamixelBusConfig(port=path))
    if not (bus.configure() and bus.activate()):
        raise SystemExit(f"hubotd driver could not start: {bus.last_error}")

    def cycle(k: int) -> None:
        states = bus.read()
        if not all(s.ok for s in states.values()):
            missed["hubotd"] = missed.get("hubotd", 0) + 1
        bus.write({f"j{i}": 0.001 * ((k + i) % 200) for i in IDS})

    return cycle, bus


#: hubotd's housekeeping read (DynamixelBus._read_housekeeping): Indirect Data 1-5, pointed at
#: Torque_Enable, Bus_Watchdog, Present_Input_Voltage (2 bytes) and Present_Temperature.
HOUSEKEEPING_TARGETS = (
    T["Torque_Enable"].address,
    T["Bus_Watchdog"].address,
    T["Present_Input_Voltage"].address,
    T["Present_Input_Voltage"].address + 1,
    T["Present_Temperature"].address,
)
SLOW_EVERY = DynamixelBusConfig(port="-").slow_every


def sdk_cycle(
    path: str, fast: bool, missed: Missed, key: str, housekeeping: bool = False
) -> tuple[Callable[[int], None], Any]:
    """The SDK's cycle; with ``housekeeping``, also hubotd's housekeeping read every
    ``slow_every``-th cycle, after the cyclic read (the same work as hubotd's cycle). A cycle
    whose read got no whole reply is counted in ``missed[key]``."""
    port = sdk.PortHandler(path)
    if not (port.openPort() and port.setBaudRate(1_000_000)):
        raise SystemExit(f"dynamixel-sdk could not open {path}")
    packet = sdk.PacketHandler(2.0)
    goal = T["Goal_Position"]
    writer = sdk.GroupSyncWrite(port, packet, goal.address, goal.size)
    reader = sdk.GroupSyncRead(port, packet, READ_ADDR, READ_LEN)
    for i in IDS:
        reader.addParam(i)
    data_1 = T["Indirect_Data_1"].address
    slow = sdk.GroupSyncRead(port, packet, data_1, len(HOUSEKEEPING_TARGETS))
    for i in IDS:
        slow.addParam(i)
    cur, vel, pos = T["Present_Current"], T["Present_Velocity"], T["Present_Position"]
    # Torque on, as hubotd's driver has it: the emulated servos then do the same work for both.
    # First, with torque off, the housekeeping read's indirect addresses, as hubotd sets them.
    torque = T["Torque_Enable"].address
    mapping = list(struct.pack("<5H", *HOUSEKEEPING_TARGETS))
    for i in IDS:
        steps = (
            packet.write1ByteTxRx(port, i, torque, 0),
            packet.writeTxRx(port, i, T["Indirect_Address_1"].address, len(mapping), mapping),
            packet.write1ByteTxRx(port, i, torque, 1),
        )
        if any(result != sdk.COMM_SUCCESS or error for result, error in steps):
            raise SystemExit(f"dynamixel-sdk: set-up of id {i} failed")

    def cycle(k: int) -> None:
        writer.clearParam()
        for i in IDS:
            raw = 2048 + (k + i) % 200
            writer.addParam(i, list(raw.to_bytes(4, "little")))
        writer.txPacket()
        result = reader.fastSyncRead() if fast else reader.txRxPacket()
        if result != sdk.COMM_SUCCESS:  # e.g. "There is no status packet!" under load
            missed[key] = missed.get(key, 0) + 1
            port.ser.reset_input_buffer()  # a late reply must not be taken for the next one
            return
        for i in IDS:
            reader.getData(i, cur.address, cur.size)
            reader.getData(i, vel.address, vel.size)
            reader.getData(i, pos.address, pos.size)
        if housekeeping and k % SLOW_EVERY == 0:
            if slow.fastSyncRead() != sdk.COMM_SUCCESS:
                missed[key] = missed.get(key, 0) + 1
                port.ser.reset_input_buffer()
                return
            for i in IDS:
                slow.getData(i, data_1, 1)  # torque
                slow.getData(i, data_1 + 1, 1)  # watchdog
                slow.getData(i, data_1 + 2, 2)  # voltage
                slow.getData(i, data_1 + 4, 1)  # temperature

    return cycle, port


Results = dict[str, list[Round]]


def _rounds(path: str, rounds: int, cycles: int) -> tuple[Results, dict[str, int]]:
    """Alternate the masters on the pty at ``path``; one master on the bus at a time, as on a
    real bus: each opens and closes its own port outside the timed part. The counters are the
    driver's, summed, and ``missed_<master>`` for each master (see :data:`Missed`)."""
    results: Results = {
        "hubotd": [],
        "fast": [],
        "plain": [],
        "same_reads": [],
        "hubotd_housekeeping": [],
    }
    counters: dict[str, int] = {}
    missed: Missed = {}
    for _ in range(rounds):
        ours, bus = hubotd_cycle(path, missed)
        first = bus.cycle + 2  # the bus cycle of the first timed one (after the warm-up)
        measured = _measure(ours, cycles)
        results["hubotd"].append(measured)
        # The cycles that carried a housekeeping read (every slow_every-th), apart.
        every = bus.config.slow_every
        slow = [w for k, w in enumerate(measured[2]) if (first + k) % every == 0]
        results["hubotd_housekeeping"].append((0.0, 0.0, slow))
        for key, value in bus.counters().items():
            counters[key] = counters.get(key, 0) + value
        bus.shutdown()
        for key, fast, housekeeping in (
            ("fast", True, False),
            ("plain", False, False),
            ("same_reads", True, True),
        ):
            theirs, sdk_port = sdk_cycle(path, fast, missed, key, housekeeping=housekeeping)
            results[key].append(_measure(theirs, cycles))
            sdk_port.closePort()
    for master in results:
        if master != "hubotd_housekeeping":
            counters[f"missed_{master}"] = missed.get(master, 0)
    return results, counters


def _in_child(rounds: int, cycles: int) -> tuple[Results, dict[str, int]]:
    ctx = mp.get_context("spawn")  # a clean child: no threads or fds inherited from here
    here, there = ctx.Pipe()
    child = ctx.Process(target=_emulator, args=(there,), name="dxl-emulator", daemon=True)
    child.start()
    try:
        return _rounds(here.recv(), rounds, cycles)
    finally:
        here.send("stop")
        child.join(5)


def _in_thread(rounds: int, cycles: int) -> tuple[Results, dict[str, int]]:
    emulated = _EmulatedBus()
    try:
        return _rounds(emulated.link.path, rounds, cycles)
    finally:
        emulated.close()


# --------------------------------------------------------------------------- the pty floor


def _floor_packets() -> tuple[bytes, bytes, bytes]:
    """The cycle's bytes on the wire: Fast Sync Read request, its reply, Sync Write of goals."""
    request = dx.SyncRead(READ_ADDR, READ_LEN, tuple(IDS), fast=True).encode()
    entries = [dx.FastStatusEntry(i, 0, bytes(READ_LEN)) for i in IDS]
    reply = dx.encode_fast_status(entries)
    goal = T["Goal_Position"]
    goals = dx.SyncWrite.of(goal.address, goal.size, {i: bytes(goal.size) for i in IDS}).encode()
    assert len(reply) == 8 + len(IDS) * (READ_LEN + 4)
    return request, reply, goals


def _echo_peer(conn: Connection) -> None:
    """Child process: on a pty's device end, answer each cycle's request with a reply of the
    emulated bus's size and swallow the Sync Write, until told to stop. No parsing: only counts
    of bytes, so what is left is the kernel's pty round trip."""
    from hubotd.sim_backend.serial_links import PtyLink

    request, reply, goals = _floor_packets()
    link = PtyLink()  # device reads block in select, no timeout: woken by data or close()

    def serve() -> None:
        device = link.device
        try:
            while True:
                device.read(len(request))
                device.write(reply)
                device.read(len(goals))
        except serial.SerialException:
            return  # closed: stop

    server = threading.Thread(target=serve, name="pty-echo", daemon=True)
    server.start()
    conn.send(link.path)
    conn.recv()  # any message: stop
    link.close()
    server.join(5)


def _floor_pyserial(path: str) -> tuple[Callable[[int], None], serial.Serial]:
    """The floor cycle through pyserial, the port opened as the driver opens it."""
    request, reply, goals = _floor_packets()
    config = DynamixelBusConfig(port=path)
    port = serial.serial_for_url(path, baudrate=config.baudrate, timeout=config.timeout)

    def cycle(k: int) -> None:
        port.write(request)
        got = 0
        deadline = time.monotonic() + 0.5
        while got < len(reply):  # as the driver: ask for the whole rest, one blocking read
            got += len(port.read(len(reply) - got))
            if time.monotonic() > deadline:
                raise SystemExit(f"pty floor cycle {k}: {got} of {len(reply)} bytes")
        port.write(goals)

    return cycle, port


def _floor_raw(path: str) -> tuple[Callable[[int], None], int]:
    """The floor cycle with plain os.write / select / os.read on the fd (no pyserial)."""
    request, reply, goals = _floor_packets()
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY)  # raw already: PtyLink set it, and keeps it

    def cycle(k: int) -> None:
        os.write(fd, request)
        got = 0
        while got < len(reply):
            ready, _, _ = select.select([fd], [], [], 0.5)
            if not ready:
                raise SystemExit(f"pty floor (raw) cycle {k}: {got} of {len(reply)} bytes")
            got += len(os.read(fd, len(reply) - got))
        os.write(fd, goals)

    return cycle, fd


def _floor_in_child(rounds: int, cycles: int) -> Results:
    ctx = mp.get_context("spawn")
    here, there = ctx.Pipe()
    child = ctx.Process(target=_echo_peer, args=(there,), name="pty-echo", daemon=True)
    child.start()
    results: Results = {"pyserial": [], "raw": []}
    try:
        path = here.recv()
        for _ in range(rounds):
            ours, port = _floor_pyserial(path)
            results["pyserial"].append(_measure(ours, cycles))
            port.close()
            raw, fd = _floor_raw(path)
            results["raw"].append(_measure(raw, cycles))
            os.close(fd)
        return results
    finally:
        here.send("stop")
        child.join(5)


def _summary(prefix: str, results: Results, counters: dict[str, int]) -> dict[str, float]:
    def med(key: str, idx: Literal[0, 1]) -> float:
        return statistics.median(r[idx] for r in results[key])

    def p50_us(key: str) -> float:  # the median single cycle, over every round's cycles
        return round(statistics.median(w for r in results[key] for w in r[2]) * 1e6, 1)

    h_wall, h_cpu = med("hubotd", 0), med("hubotd", 1)
    f_wall, f_cpu = med("fast", 0), med("fast", 1)
    p_wall, p_cpu = med("plain", 0), med("plain", 1)
    # Each round's SDK wall over hubotd's of the same round: the machine's speed drifts between
    # rounds (a VM's host), and a pair run back to back sees the same drift.
    paired = sorted(f[0] / h[0] for f, h in zip(results["fast"], results["hubotd"], strict=True))
    return {
        f"{prefix}hubotd_cycles_per_s": round(1 / h_wall, 1),
        f"{prefix}hubotd_us_per_cycle": round(h_wall * 1e6, 1),
        f"{prefix}sdk_cycles_per_s": round(1 / f_wall, 1),
        f"{prefix}sdk_plain_sync_read_cycles_per_s": round(1 / p_wall, 1),
        f"{prefix}speedup": round(f_wall / h_wall, 2),
        f"{prefix}speedup_paired_median": round(statistics.median(paired), 3),
        # Like for like: the SDK doing hubotd's housekeeping read too (every slow_every-th).
        f"{prefix}speedup_same_reads": round(med("same_reads", 0) / h_wall, 2),
        f"{prefix}sdk_same_reads_cycles_per_s": round(1 / med("same_reads", 0), 1),
        f"{prefix}sdk_same_reads_cpu_us_per_cycle": round(med("same_reads", 1) * 1e6, 1),
        f"{prefix}cpu_ratio_same_reads": round(h_cpu / med("same_reads", 1), 3),
        f"{prefix}speedup_paired_min": round(paired[0], 3),
        f"{prefix}speedup_paired_max": round(paired[-1], 3),
        f"{prefix}hubotd_p50_us_per_cycle": p50_us("hubotd"),
        f"{prefix}hubotd_housekeeping_p50_us_per_cycle": p50_us("hubotd_housekeeping"),
        f"{prefix}sdk_p50_us_per_cycle": p50_us("fast"),
        f"{prefix}speedup_vs_sdk_plain_sync_read": round(p_wall / h_wall, 2),
        f"{prefix}hubotd_cpu_us_per_cycle": round(h_cpu * 1e6, 1),
        f"{prefix}sdk_cpu_us_per_cycle": round(f_cpu * 1e6, 1),
        f"{prefix}sdk_plain_cpu_us_per_cycle": round(p_cpu * 1e6, 1),
        f"{prefix}cpu_ratio": round(h_cpu / f_cpu, 3),
        f"{prefix}cpu_ratio_hubotd_over_sdk": round(h_cpu / f_cpu, 3),  # the older name
        f"{prefix}hubotd_timeouts": counters["timeouts"],
        # Cycles each master missed (no whole reply), over all its rounds: the rates above
        # include them, so a master that loses replies is not measured only on its good cycles.
        f"{prefix}hubotd_missed_cycles": counters["missed_hubotd"],
        f"{prefix}sdk_missed_cycles": counters["missed_fast"],
        f"{prefix}sdk_plain_missed_cycles": counters["missed_plain"],
        f"{prefix}sdk_same_reads_missed_cycles": counters["missed_same_reads"],
        f"{prefix}hubotd_fast_read_fallbacks": counters["fast_read_fallbacks"],
    }


def _floor_summary(floor: Results, masters: Results) -> dict[str, float]:
    """The pty floor's figures, and the masters' cycle time (emulator in a child) over it."""

    def med(results: Results, key: str, idx: Literal[0, 1]) -> float:
        return statistics.median(r[idx] for r in results[key])

    wall, cpu = med(floor, "pyserial", 0), med(floor, "pyserial", 1)
    raw_wall, raw_cpu = med(floor, "raw", 0), med(floor, "raw", 1)
    return {
        "pty_floor_us_per_cycle": round(wall * 1e6, 1),
        "pty_floor_cpu_us_per_cycle": round(cpu * 1e6, 1),
        "pty_floor_raw_os_us_per_cycle": round(raw_wall * 1e6, 1),
        "pty_floor_raw_os_cpu_us_per_cycle": round(raw_cpu * 1e6, 1),
        "pty_floor_ratio": round(med(masters, "hubotd", 0) / wall, 2),
        "sdk_pty_floor_ratio": round(med(masters, "fast", 0) / wall, 2),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=400, help="cycles per round")
    parser.add_argument("--rounds", type=int, default=9, help="rounds per master (median)")
    args = parser.parse_args()

    out: dict[str, object] = {
        "servos": len(IDS),
        "cycles_per_round": args.cycles,
        "rounds": args.rounds,
    }
    # The unprefixed keys: the emulator in its own process, as hardware is to the master.
    masters, counters = _in_child(args.rounds, args.cycles)
    out.update(_summary("", masters, counters))
    # in_process_*: the emulator on a thread of this process, as with `hubotd run --sim`.
    out.update(_summary("in_process_", *_in_thread(args.rounds, args.cycles)))
    # pty_floor_*: the same bytes echoed by a peer in a child process, nothing emulated.
    floor = _floor_summary(_floor_in_child(args.rounds, args.cycles), masters)
    out.update(floor)

    print(f"{'':<48}{'cycles/s':>10}{'CPU µs/cycle':>14}")
    for where, prefix in (
        ("emulator in a child process", ""),
        ("emulator in-process", "in_process_"),
    ):
        for label, rate, cpu in (
            ("hubotd DynamixelBus", "hubotd_cycles_per_s", "hubotd_cpu_us_per_cycle"),
            ("SDK fastSyncRead", "sdk_cycles_per_s", "sdk_cpu_us_per_cycle"),
            ("SDK txRxPacket", "sdk_plain_sync_read_cycles_per_s", "sdk_plain_cpu_us_per_cycle"),
            ("SDK fastSyncRead + hubotd's housekeeping", "sdk_same_reads_cycles_per_s",
             "sdk_same_reads_cpu_us_per_cycle"),
        ):  # fmt: skip
            row = f"{where}: {label}"
            print(f"{row:<48}{out[prefix + rate]:>10}{out[prefix + cpu]:>14}")
    for label, wall, cpu in (
        ("pty floor (echo peer), pyserial", "pty_floor_us_per_cycle", "pty_floor_cpu_us_per_cycle"),
        ("pty floor (echo peer), os.read/write", "pty_floor_raw_os_us_per_cycle",
         "pty_floor_raw_os_cpu_us_per_cycle"),
    ):  # fmt: skip
        print(f"{label:<48}{round(1e6 / floor[wall], 1):>10}{floor[cpu]:>14}")
    print(
        f"hubotd/SDK per round (paired): median {out['speedup_paired_median']}, "
        f"{out['speedup_paired_min']}..{out['speedup_paired_max']}; median single cycle: hubotd "
        f"{out['hubotd_p50_us_per_cycle']} µs (with its housekeeping read "
        f"{out['hubotd_housekeeping_p50_us_per_cycle']} µs), SDK {out['sdk_p50_us_per_cycle']} µs"
    )
    print(
        f"hubotd: CPU per cycle {out['cpu_ratio']}× the SDK's (fastSyncRead); a cycle costs "
        f"{out['pty_floor_ratio']} pty round trips (SDK: {out['sdk_pty_floor_ratio']}; the "
        f"floor has no housekeeping read, hubotd's cycle 1 + 1/{SLOW_EVERY} round trips)"
    )
    print(json.dumps(out))


if __name__ == "__main__":
    main()
