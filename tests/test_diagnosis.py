"""The daemon's diagnostics (hubotd.service.diagnosis): each rule on crafted health reports,
and on a twin process with faults, the words in ``state/health`` and ``hubot status``."""

from __future__ import annotations

import json
import subprocess
import time
from pathlib import Path
from typing import Any

from support import BIN, client, config_for_twin, free_endpoint, start, stop, twin

from hubotd.service.diagnosis import DiagnosisParams, diagnose


def report(**parts: Any) -> dict[str, Any]:
    base: dict[str, Any] = {
        "state": "running",
        "loop": {"rate_hz": 100.0, "target_hz": 100.0},
        "buses": {},
        "joints": {},
    }
    return {**base, **parts}


def codes(found: list[dict[str, str]]) -> list[str]:
    return [d["code"] for d in found]


def test_a_healthy_report_has_nothing_to_say() -> None:
    bus = {"transactions": 1000, "timeouts": 0, "round_trip_ms": 0.4, "wire_ms": 0.3}
    assert (
        diagnose(report(buses={"dxl": bus}), report(buses={"dxl": {**bus, "transactions": 0}}))
        == []
    )


def test_a_loop_below_its_rate_names_the_bus_that_takes_the_time() -> None:
    slow = report(
        loop={"rate_hz": 62.0, "target_hz": 100.0},
        buses={"dxl": {"cycle_ms": 14.2}, "can": {"cycle_ms": 0.3}},
    )
    (d,) = diagnose(slow)
    assert d["code"] == "loop_overrun" and d["level"] == "warning"
    assert "62 Hz of its 100 Hz" in d["message"]
    assert "bus dxl 14.2 ms (142 %)" in d["message"] and "bus dxl takes the time" in d["message"]
    # Starting or stopping is not the loop's own rate.
    assert diagnose({**slow, "state": "starting"}) == []


def test_a_slow_link_names_the_adapter_and_the_fix() -> None:
    bus = {"port": "/dev/ttyUSB0", "round_trip_ms": 16.4, "wire_ms": 0.35}
    (d,) = diagnose(report(buses={"dxl": bus}), latency_timer=lambda port: 16)
    assert d["code"] == "slow_link"
    assert "16.4 ms for 0.35 ms" in d["message"]
    assert "16 ms latency timer: set it to 1" in d["message"]
    assert "/sys/bus/usb-serial/devices/ttyUSB0/latency_timer" in d["message"]
    # Not an adapter the daemon can read: the usual cause, in words.
    (d,) = diagnose(report(buses={"dxl": bus}), latency_timer=lambda port: None)
    assert "16 ms by default on FTDI chips" in d["message"]
    # Less than 2 ms beyond the bytes' time: a good link, however slow the baud rate.
    fast = {"round_trip_ms": 1.2, "wire_ms": 0.3}
    assert diagnose(report(buses={"dxl": fast}), latency_timer=lambda port: 16) == []
    slow_baud = {"round_trip_ms": 9.5, "wire_ms": 8.6}  # 57,600 bit/s, a 1 ms adapter
    assert diagnose(report(buses={"dxl": slow_baud}), latency_timer=lambda port: 1) == []


def test_bus_errors_are_a_share_of_the_exchanges_since_the_last_report() -> None:
    before = {"transactions": 1000, "timeouts": 3, "crc_errors": 1}
    now = {"transactions": 1200, "timeouts": 6, "crc_errors": 4}
    (d,) = diagnose(report(buses={"dxl": now}), report(buses={"dxl": before}))
    assert d["code"] == "bus_errors" and "3.0 % of 200 exchanges" in d["message"]
    assert "timeouts 3, crc_errors 3" in d["message"]
    # The same counts over more exchanges are under the threshold; too few say nothing.
    params = DiagnosisParams()
    assert params.max_error_share == 0.005
    calm = {**now, "transactions": 3000}
    assert diagnose(report(buses={"dxl": calm}), report(buses={"dxl": before})) == []
    few = {"transactions": 1010, "timeouts": 9}
    assert diagnose(report(buses={"dxl": few}), report(buses={"dxl": before})) == []
    # A rebuilt bus restarts its counters: no negative rate.
    assert diagnose(report(buses={"dxl": {"transactions": 10}}), report(buses={"dxl": now})) == []


def test_a_servo_s_overload_and_brownout_are_errors_with_its_figures() -> None:
    joints = {
        "r_elbow": {"hardware_error": ["OVERLOAD"], "voltage": 11.9},
        "head_pan": {"error": ["voltage"], "voltage": 3.5, "load": 12.0},
    }
    found = diagnose(report(joints=joints))
    assert codes(found) == ["brownout", "overload"]
    assert all(d["level"] == "error" for d in found)
    assert found[0]["message"].startswith("head_pan: its supply") and "3.5 V" in found[0]["message"]
    assert (
        found[1]["message"].startswith("r_elbow: overload") and "cmd/reboot" in found[1]["message"]
    )


HUBOT = str(BIN / "hubot")


def test_a_twin_with_a_slow_link_bad_bytes_and_an_overload_is_diagnosed(tmp_path: Path) -> None:
    # 5 ms of adapter latency (within the 10 ms reply timeout, so the exchanges complete),
    # 10 % of replies damaged, and servo 4 (r_elbow) overloaded after 6 s.
    proc, endpoints = twin(
        tmp_path, "--fault", "latency:5", "--fault", "corrupt:0.1",
        "--fault", "hw-error:4:overload@6",
    )  # fmt: skip
    endpoint = free_endpoint()
    daemon = start(
        ["run", "--config", str(config_for_twin(tmp_path, endpoints)), "--db",
         str(tmp_path / "k.db"), "--robot-id", "dg1", "--zenoh-listen", endpoint],
        tmp_path,
    )  # fmt: skip
    try:
        samples: list[dict[str, Any]] = []
        with client(endpoint) as s:
            s.declare_subscriber(
                "hubot/dg1/state/health",
                lambda sample: samples.append(json.loads(sample.payload.to_bytes())),
            )
            wanted = {"slow_link", "bus_errors", "overload"}
            deadline = time.monotonic() + 90
            seen: set[str] = set()
            while time.monotonic() < deadline and not wanted <= seen:
                for h in list(samples):
                    seen |= {d["code"] for d in h.get("diagnostics", [])}
                time.sleep(0.2)
            assert wanted <= seen, samples[-1]["diagnostics"] if samples else "no health"
            last = next(
                h for h in reversed(samples)
                if "slow_link" in {d["code"] for d in h["diagnostics"]}
            )  # fmt: skip
            slow = next(d for d in last["diagnostics"] if d["code"] == "slow_link")
            assert slow["message"].startswith("bus dxl: a round trip takes")
            assert last["buses"]["dxl"]["round_trip_ms"] > 5.0
            # hubot status says it in words too.
            done = subprocess.run(
                [HUBOT, "--connect", endpoint, "--robot-id", "dg1", "status"],
                capture_output=True, text=True, timeout=60, check=False,
            )  # fmt: skip
            assert done.returncode in (0, 1), done.stderr
            assert "diagnostics:" in done.stdout and "slow_link" in done.stdout, done.stdout
    finally:
        stop(daemon, timeout=20)
        stop(proc, timeout=20)
