"""Every joint's problem in words, from the daemon's ``state/health`` sample: the daemon's own
faults and what the devices report (hardware error bits, torque lost, an ODrive axis error or
disarm reason, a supply out of range), as text and as a JSON object.
"""

from __future__ import annotations

from typing import Any

from hubotd.api.payloads import SCHEMA


def device_problems(health: dict[str, Any]) -> dict[str, list[str]]:
    """Per joint, what is wrong with it in words, from ``state/health``: the daemon's fault and
    what the device itself reports (hardware error bits, torque off while the robot runs, an
    ODrive axis error or disarm reason, a supply out of range)."""
    out: dict[str, list[str]] = {}
    running = health.get("state") == "running"
    for name, fault in (health.get("faults") or {}).items():
        out.setdefault(str(name), []).append(str(fault))
    for name, j in (health.get("joints") or {}).items():
        if not isinstance(j, dict):
            continue
        seen = out.setdefault(str(name), [])
        words = []
        said = " ".join(seen)
        bits = [str(b) for b in j.get("hardware_error") or [] if str(b) not in said]
        if bits:  # bits the daemon's fault does not name yet
            words.append("hardware error bits: " + ", ".join(bits))
        if running and j.get("torque_enabled") is False:
            words.append("torque is off")
        if j.get("axis_error"):
            words.append("axis error: " + ", ".join(map(str, j["axis_error"])))
        if j.get("disarm_reason"):
            words.append("disarmed by: " + ", ".join(map(str, j["disarm_reason"])))
        volts = j.get("voltage")
        if isinstance(volts, int | float) and not 9.5 <= volts <= 16.0 and "axis_state" not in j:
            words.append(f"supply {volts:g} V (an XM430 wants 9.5-16 V)")
        seen += [w for w in words if not any(w in s for s in seen)]
    return {n: w for n, w in out.items() if w}


def faults_json(robot_id: str, health: dict[str, Any]) -> dict[str, Any]:
    """The joints with a problem as one JSON object: per joint its problems in words and the
    device's own fields of the health sample."""
    problems = device_problems(health)
    detail = (health.get("joints") or {}) if isinstance(health, dict) else {}
    return {"schema": SCHEMA, "robot_id": robot_id, "faults": {
        n: {"problems": w, **(detail.get(n) or {})} for n, w in problems.items()
    }}  # fmt: skip


def faults_text(robot_id: str, health: dict[str, Any]) -> list[str]:
    """The joints with a problem as lines of text: a heading, one line per joint, and the
    stopped parts when there are any."""
    problems = device_problems(health)
    if not problems:
        return [f"hubot {robot_id}: no faults ({health.get('state', '?')})"]
    lines = [f"hubot {robot_id}: {len(problems)} joint(s) with a fault:"]
    lines += [f"  {name}: {'; '.join(words)}" for name, words in problems.items()]
    stopped = health.get("stopped_parts") or []
    if stopped:
        lines.append(
            f"stopped parts: {', '.join(stopped)} (hubot reset reboots the faulted servos)"
        )
    return lines
