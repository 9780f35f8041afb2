"""The replay of a recording on a lockstep twin: its commands re-driven cycle by cycle, its
joints compared with the replayed ones (``hubotd replay F.mcap``, docs/recording.md).

:func:`run_replay` builds the twin the session ran on (:func:`config_for` finds its
configuration), applies each recorded command (:func:`command_of`) at the start of its cycle
while the loop's clock reads the recorded time of that cycle (:class:`RecordedClock`), and
returns the per-joint largest and RMS differences as a JSON-ready report;
:func:`format_table` puts them in a table. :func:`open_recording` reads the file (or says why
not) and :func:`cut_note` what of a file cut short is replayed. It sits beside the experiments,
above :mod:`hubotd.app`, which assembles the twin and the daemon it runs on.
"""

from __future__ import annotations

import bisect
import math
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from hubotd.app import App, AppConfig, TwinOptions, offer_point, posture
from hubotd.config import HubotConfig, load_config, sim_config_path
from hubotd.recording.reader import Message, Recording, read_recording
from hubotd.service.daemon import (
    Brake,
    Command,
    Estop,
    MoveJoints,
    Park,
    Recover,
    Reset,
    SetTwist,
)

# --------------------------------------------------------------------------- the recording


def open_recording(path: Path) -> Recording:
    """The recording in ``path``; ValueError naming it when there is no such file or it is not
    a readable MCAP file."""
    if not path.is_file():
        raise ValueError(f"{path}: no such file: expected an MCAP file")
    try:
        return read_recording(path)
    except Exception as exc:  # not an MCAP file at all
        raise ValueError(f"{path}: not a readable MCAP file ({exc})") from exc


def cut_note(rec: Recording) -> str:
    """What is replayed of a recording cut short (with where its file stops), to follow its
    name; "" for a whole one."""
    if not rec.truncated:
        return ""
    if rec.cut:
        return f" (cut short: replayed up to its last whole chunk; the file stops with {rec.cut})"
    return " (cut short: replayed up to its last whole chunk)"


def command_of(obj: Mapping[str, Any]) -> Command | Park:
    """A ``daemon/commands`` message as the command the loop applied; ValueError if unknown."""
    kind = obj.get("command")
    if kind == "Estop":
        return Estop()
    if kind == "Reset":
        return Reset()
    if kind == "Brake":
        return Brake()
    if kind == "MoveJoints":
        points = obj.get("waypoints")
        if not isinstance(points, list) or not all(isinstance(p, dict) for p in points):
            raise ValueError(f"MoveJoints: waypoints {points!r}: expected a list of objects")
        return MoveJoints(tuple({str(k): float(v) for k, v in p.items()} for p in points))
    if kind == "SetTwist":
        return SetTwist(float(obj["v"]), float(obj["w"]))
    if kind == "Recover":
        return Recover(str(obj["joint"]))
    if kind == "Park":
        return Park()
    raise ValueError(
        f"command {kind!r}: expected Estop, Reset, Brake, MoveJoints, SetTwist, Recover, Park"
    )


class RecordedClock:
    """The loop's time at each cycle, from the (cycle, t) pairs a recording has: exact where the
    file has that cycle, linear in between, one period a cycle beyond the ends."""

    def __init__(self, pairs: Sequence[tuple[int, float]], period: float) -> None:
        merged: dict[int, float] = {}
        for cycle, t in pairs:
            merged.setdefault(cycle, t)
        self.cycles = sorted(merged)
        self.times = [merged[c] for c in self.cycles]
        self.period = period

    def at(self, cycle: int) -> float:
        cs, ts = self.cycles, self.times
        if not cs:
            return cycle * self.period
        i = bisect.bisect_left(cs, cycle)
        if i < len(cs) and cs[i] == cycle:
            return ts[i]
        if i == 0:
            return ts[0] - (cs[0] - cycle) * self.period
        if i == len(cs):
            return ts[-1] + (cycle - cs[-1]) * self.period
        c0, c1, t0, t1 = cs[i - 1], cs[i], ts[i - 1], ts[i]
        return t0 + (t1 - t0) * (cycle - c0) / (c1 - c0)


def _joint_samples(messages: Sequence[Message]) -> dict[int, dict[str, float]]:
    """cycle -> {joint: recorded position} of the samples that carry their cycle."""
    out: dict[int, dict[str, float]] = {}
    for m in messages:
        obj = m.json()
        cycle = obj.get("cycle")
        joints = obj.get("joints")
        if not isinstance(cycle, int) or not isinstance(joints, dict):
            continue
        out[cycle] = {
            name: float(s["position"])
            for name, s in joints.items()
            if isinstance(s, dict) and isinstance(s.get("position"), int | float)
        }
    return out


def config_for(rec: Recording, override: Path | None, keep: list[Any]) -> tuple[HubotConfig, str]:
    """The twin's configuration for this recording and a line saying where it came from.

    ``override`` is a configuration file given by the user (``--config``). A temporary directory
    made for the recorded text is appended to ``keep``, for the caller to clean up once the replay
    is over. ConfigError if the configuration is invalid."""
    meta = rec.metadata.get("hubotd", {})
    if override is not None:
        return load_config(override), f"{override} (--config)"
    if meta.get("sim") == "true" and meta.get("config"):
        recorded = Path(meta.get("config_path", ""))
        if recorded.is_file() and recorded.read_text(encoding="utf-8") == meta["config"]:
            return load_config(recorded), f"{recorded} (as recorded)"
        # The file changed or is elsewhere: the recorded text, beside nothing it could refer to.
        tmp = tempfile.TemporaryDirectory(prefix="hubotd-replay-")
        keep.append(tmp)
        path = Path(tmp.name) / "recorded.toml"
        path.write_text(meta["config"], encoding="utf-8")
        return load_config(path), "the configuration recorded in the file"
    return load_config(sim_config_path()), f"{sim_config_path()} (a recording made on hardware)"


# --------------------------------------------------------------------------- the replay


def run_replay(
    rec: Recording,
    config: HubotConfig,
    *,
    speed: float = 0.0,
    progress: Callable[[int, int], None] | None = None,
    physics: str = "pybullet",
) -> dict[str, Any]:
    """Replay ``rec`` on a lockstep twin built from ``config``; the report as a dict.

    ``physics`` is the twin's (``hubotd run --sim`` records on pybullet; a test's lockstep
    session may be recorded on the emulated servos' own motor model, ``none``)."""
    meta = rec.metadata.get("hubotd", {})
    commands: dict[int, list[Command | Park]] = {}
    pairs: list[tuple[int, float]] = []
    for m in rec.of("daemon/commands"):
        obj = m.json()
        cycle = int(obj["cycle"])
        commands.setdefault(cycle, []).append(command_of(obj))
        pairs.append((cycle, float(obj["t"])))
    joints_msgs = rec.of("state/joints")
    recorded = _joint_samples(joints_msgs)
    for m in joints_msgs:
        obj = m.json()
        if isinstance(obj.get("cycle"), int) and isinstance(obj.get("t"), int | float):
            pairs.append((obj["cycle"], float(obj["t"])))
    if not recorded:
        raise ValueError(
            "no state/joints sample with its cycle: nothing to compare (a recording of hubotd run "
            "--record has them)"
        )
    last = max(max(recorded), max(commands, default=0))
    period = config.control.period_s
    clock = RecordedClock(pairs, period)
    person = meta.get("person", "none")
    cycle_of: list[int] = [0]
    spec = AppConfig(
        replace(config, record=None),  # what is replayed is not recorded again
        twin=TwinOptions(
            physics=physics,
            person=posture(person) if physics != "none" else None,
            offer=offer_point(meta.get("offer") or None) if physics != "none" else None,
        ),
        paced=False,
        clock=lambda: clock.at(cycle_of[0]),
    )
    with App(spec) as app:
        daemon = app.daemon_
        app.start_buses()
        diffs: dict[str, list[float]] = {}
        start_wall = time.monotonic()
        t0 = clock.at(0)
        for cycle in range(last + 1):
            cycle_of[0] = cycle
            for command in commands.get(cycle, ()):
                if isinstance(command, Park):
                    daemon.begin_park()
                else:
                    daemon.submit(command)
            if speed > 0:
                ahead = (clock.at(cycle) - t0) / speed - (time.monotonic() - start_wall)
                if ahead > 0:
                    time.sleep(ahead)
            daemon.cycle()
            want = recorded.get(cycle)
            if want is not None:
                states = {n: s for b in daemon.buses for n, s in b.states().items()}
                for name, position in want.items():
                    s = states.get(name)
                    if s is not None and not s.stale:
                        diffs.setdefault(name, []).append(s.position - position)
            if progress is not None and cycle % 500 == 0:
                progress(cycle, last)
    per_joint = {
        name: {
            "samples": len(d),
            "max_abs": max(abs(x) for x in d),
            "rms": math.sqrt(sum(x * x for x in d) / len(d)),
        }
        for name, d in sorted(diffs.items())
        if d
    }
    return {
        "file": str(rec.path),
        "truncated": rec.truncated,
        "cycles": last + 1,
        "commands": sum(len(c) for c in commands.values()),
        "samples": len(recorded),
        "rate_hz": config.control.rate_hz,
        "joints": per_joint,
        "max_abs": max((j["max_abs"] for j in per_joint.values()), default=0.0),
        "wall_s": round(time.monotonic() - start_wall, 3),
    }


def format_table(report: Mapping[str, Any]) -> str:
    """The per-joint differences as a plain-text table."""
    lines = [f"{'joint':<18} {'samples':>8} {'max |diff|':>12} {'rms':>12}"]
    for name, j in report["joints"].items():
        lines.append(f"{name:<18} {j['samples']:>8} {j['max_abs']:>12.3e} {j['rms']:>12.3e}")
    return "\n".join(lines)
