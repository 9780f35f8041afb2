"""Protocol-layer cost of one 12-servo control cycle, both ends of the wire, no I/O.

One cycle is what the daemon and the servos exchange every control period:

1. the master encodes a Sync Write of 12 goal positions and a Fast Sync Read of
   Present_Current..Present_Position (10 bytes per servo);
2. the servo side parses both instructions and encodes the single fast reply;
3. the master parses the reply from the byte stream, checks every running CRC and converts
   current, velocity and position to SI units.

The baseline, measured in the same run, is the same cycle with a plain Sync Read (12 status
packets, one per servo), which is what a bus without fast-read support costs.

Prints a human-readable table, then one JSON line with at least ``cycle_us`` and
``packets_per_s`` (packets = instruction and status packets on the wire per second).
"""

# ruff: noqa: E402 - the sys.path fix below has to run before the project imports
from __future__ import annotations

import sys
from pathlib import Path

# Run as a script, this file's folder is first on sys.path, where a benchmark's name could
# shadow a package of the same name (this one once shadowed the top-level ``protocol``).
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

import argparse
import json
import math
import statistics
import time
from collections.abc import Callable

from hubotd.protocol import dynamixel as dx
from hubotd.protocol.control_table import XM430_W350

IDS = tuple(range(1, 13))
CURRENT = XM430_W350["Present_Current"]
VELOCITY = XM430_W350["Present_Velocity"]
POSITION = XM430_W350["Present_Position"]
GOAL = XM430_W350["Goal_Position"]
READ_ADDR, READ_LEN = XM430_W350.span("Present_Current", "Present_Position")


def _servo_memory() -> dict[int, bytes]:
    """What each emulated servo would return for the read block (varied values)."""
    out = {}
    for i in IDS:
        out[i] = CURRENT.encode(-37 * i) + VELOCITY.encode(11 * i - 60) + POSITION.encode(1900 + i)
    return out


def _decode_block(data: bytes) -> tuple[float, float, float]:
    return (
        CURRENT.to_si(CURRENT.decode(data[0:2])),
        VELOCITY.to_si(VELOCITY.decode(data[2:6])),
        POSITION.to_si(POSITION.decode(data[6:10])),
    )


def make_cycle(fast: bool) -> tuple[Callable[[int], dict[int, tuple[float, float, float]]], int]:
    """One cycle as a function of a goal offset, and the packets it puts on the wire."""
    memory = _servo_memory()
    servo_parser = dx.PacketParser()
    master_parser = dx.PacketParser()
    lengths = [READ_LEN] * len(IDS)

    def cycle(k: int) -> dict[int, tuple[float, float, float]]:
        # master → bus
        goals = {i: GOAL.encode(GOAL.from_si(0.01 * ((k + i) % 100))) for i in IDS}
        tx = dx.SyncWrite.of(GOAL.address, GOAL.size, goals).encode()
        tx += dx.SyncRead(READ_ADDR, READ_LEN, IDS, fast=fast).encode()
        # bus → servos: parse, apply, answer
        reply = bytearray()
        for packet in servo_parser.feed(tx):
            assert isinstance(packet, dx.InstructionPacket)
            request = dx.parse_request(packet)
            if isinstance(request, dx.SyncRead):
                if request.fast:
                    reply += dx.encode_fast_status(
                        [dx.FastStatusEntry(i, 0, memory[i]) for i in request.ids]
                    )
                else:
                    for i in request.ids:
                        reply += dx.encode_status(i, 0, memory[i])
        # servos → master
        states: dict[int, tuple[float, float, float]] = {}
        for packet in master_parser.feed(reply):
            assert isinstance(packet, dx.StatusPacket)
            if packet.is_fast_reply:
                for entry in dx.decode_fast_status(packet, lengths):
                    states[entry.id] = _decode_block(entry.data)
            else:
                states[packet.id] = _decode_block(packet.params)
        return states

    packets = 2 + (1 if fast else len(IDS))
    return cycle, packets


def measure(cycle: Callable[[int], object], cycles: int, repeats: int) -> float:
    """Median over ``repeats`` runs of the mean seconds per cycle."""
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for k in range(cycles):
            cycle(k)
        runs.append((time.perf_counter() - t0) / cycles)
    return statistics.median(runs)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=2000, help="cycles per repeat")
    parser.add_argument("--repeats", type=int, default=7, help="repeats (median is reported)")
    args = parser.parse_args()

    fast_cycle, fast_packets = make_cycle(fast=True)
    sync_cycle, sync_packets = make_cycle(fast=False)
    states = fast_cycle(0)
    assert sorted(states) == list(IDS)  # the cycle really round-trips every servo
    assert math.isclose(states[1][2], POSITION.to_si(1901))
    assert sync_cycle(0) == states

    # Fast Sync Read's real gain is on the wire (one reply, one return delay), not in CPU: count
    # the bytes each variant puts on the bus per cycle, and their time at 1 Mbit/s (10 bits/byte).
    memory = _servo_memory()
    goals = {i: GOAL.encode(2048) for i in IDS}
    tx = len(dx.SyncWrite.of(GOAL.address, GOAL.size, goals).encode())
    fast_wire = tx + len(dx.SyncRead(READ_ADDR, READ_LEN, IDS, fast=True).encode())
    fast_wire += len(dx.encode_fast_status([dx.FastStatusEntry(i, 0, memory[i]) for i in IDS]))
    sync_wire = tx + len(dx.SyncRead(READ_ADDR, READ_LEN, IDS).encode())
    sync_wire += sum(len(dx.encode_status(i, 0, memory[i])) for i in IDS)

    fast_s = measure(fast_cycle, args.cycles, args.repeats)
    sync_s = measure(sync_cycle, args.cycles, args.repeats)
    result = {
        "servos": len(IDS),
        "cycle_us": round(fast_s * 1e6, 2),
        "packets_per_s": round(fast_packets / fast_s),
        "cycles_per_s": round(1.0 / fast_s),
        "baseline_sync_read_cycle_us": round(sync_s * 1e6, 2),
        "baseline_sync_read_packets_per_s": round(sync_packets / sync_s),
        "fast_vs_sync_read_speedup": round(sync_s / fast_s, 2),
        "wire_bytes_per_cycle": fast_wire,
        "baseline_sync_read_wire_bytes_per_cycle": sync_wire,
        "wire_ms_per_cycle_at_1mbps": round(fast_wire * 10 / 1e3, 3),
        "baseline_sync_read_wire_ms_per_cycle_at_1mbps": round(sync_wire * 10 / 1e3, 3),
        "crc_check_ok": dx.crc16(b"123456789") == 0xFEE8,
    }
    print(f"{'cycle (fast sync read)':<32}{result['cycle_us']:>10} µs")
    print(
        f"{'cycle (plain sync read, baseline)':<32}{result['baseline_sync_read_cycle_us']:>10} µs"
    )
    print(f"{'packets per second (fast)':<32}{result['packets_per_s']:>10}")
    print(f"{'CPU speed-up of fast over plain':<32}{result['fast_vs_sync_read_speedup']:>10}x")
    print(f"{'wire bytes per cycle fast/plain':<32}{fast_wire:>10} / {sync_wire}")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
