"""The Zenoh API of a running ``hubotd run --sim``, used as a client would, on loopback."""

from __future__ import annotations

import itertools
import json
import random
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from support import REPO, Daemon, start_daemon, stop

from hubotd.api.session import loopback_config

# Zenoh sessions here are built by hubotd.api.session.loopback_config: multicast and gossip
# scouting off, 127.0.0.1 endpoints only (the network rule).


def start_robot(
    tmp: Path, robot_id: str, zenoh_keys: str = "query_rate = 100000\nreset_rate = 100000\n"
) -> Daemon:
    """``hubotd run --sim`` as ``robot_id``, up: its liveliness token answers."""
    # The shipped sim config with the per-key rate limits out of the way (by default): these
    # tests send tens of thousands of queries in a row, and each must reach the payload checks.
    config = tmp / f"{robot_id}.toml"
    text = (REPO / "config" / "sim.toml").read_text()
    config.write_text(text.replace("[zenoh]\n", f"[zenoh]\n{zenoh_keys}", 1))
    return start_daemon(tmp, robot_id=robot_id, config=config, timeout=40)


def query(
    session: zenoh.Session, key: str, payload: dict[str, Any] | bytes | None = None
) -> tuple[bool, dict[str, Any]]:
    data = payload if isinstance(payload, bytes) else json.dumps(payload or {}).encode()
    for reply in session.get(key, payload=data, timeout=3.0):
        if reply.ok is not None:
            return True, json.loads(reply.ok.payload.to_bytes())
        return False, json.loads(reply.err.payload.to_bytes())
    raise AssertionError(f"no reply on {key}")


@pytest.fixture(scope="module")
def robot(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Daemon]:
    r = start_robot(tmp_path_factory.mktemp("api"), "r1")
    yield r
    stop(r.proc, timeout=15)


@pytest.fixture(scope="module")
def client(robot: Daemon) -> Iterator[zenoh.Session]:
    with robot.session() as session:
        robot.wait_alive(40, session=session)
        yield session


def test_state_joints_are_published(client: zenoh.Session) -> None:
    got = threading.Event()
    samples: list[dict[str, Any]] = []

    def on(sample: zenoh.Sample) -> None:
        samples.append(json.loads(sample.payload.to_bytes()))
        if len(samples) >= 10:
            got.set()

    sub = client.declare_subscriber("hubot/r1/state/joints", on)
    try:
        assert got.wait(5.0)
    finally:
        sub.undeclare()
    s = samples[-1]
    assert s["schema"] == 1 and len(s["joints"]) == 14
    assert set(s["joints"]["r_elbow"]) >= {"position", "velocity", "effort", "temperature", "fault"}
    # the goal the loop commanded: at rest, the arm holds where it started
    elbow = s["joints"]["r_elbow"]
    assert elbow["goal"] == pytest.approx(elbow["position"], abs=0.05)
    # Decimated to 50 Hz from the 100 Hz loop: one sample every second cycle (a dropped one
    # leaves a gap of 4, 6, ...). The rate in Hz is a figure of benchmarks/zenoh_state.py
    # (samples_per_s), not a test: a loaded machine would make it a coin toss.
    gaps = [b["cycle"] - a["cycle"] for a, b in itertools.pairwise(samples)]
    assert gaps and all(g > 0 and g % 2 == 0 for g in gaps), gaps


def test_manual_joint_goal_moves_the_arm_and_estop_holds(client: zenoh.Session) -> None:
    ok, reply = query(client, "hubot/r1/cmd/mode", {"mode": "manual"})
    assert ok and reply["mode"] == "manual"
    ok, reply = query(client, "hubot/r1/cmd/joints", {"goals": {"r_elbow": 1.0}})
    assert ok, reply

    def elbow() -> float:
        # a bad payload while moving must change nothing
        assert list(client.get("hubot/r1/cmd/joints", payload=b"not json", timeout=1))
        latest: list[float] = []
        ev = threading.Event()

        def on(sample: zenoh.Sample) -> None:
            latest.append(json.loads(sample.payload.to_bytes())["joints"]["r_elbow"]["position"])
            ev.set()

        sub = client.declare_subscriber("hubot/r1/state/joints", on)
        ev.wait(2.0)
        sub.undeclare()
        return latest[-1]

    deadline = time.monotonic() + 5
    while time.monotonic() < deadline and abs(elbow() - 1.0) > 0.02:
        time.sleep(0.1)
    assert abs(elbow() - 1.0) < 0.02
    assert query(client, "hubot/r1/cmd/joints", {"goals": {"r_elbow": 0.0}})[0]
    time.sleep(0.3)
    ok, _ = query(client, "hubot/r1/cmd/estop")
    assert ok
    # The servos hold where the e-stop found them, after their own deceleration: wait until
    # the arm has settled (two samples 0.2 s apart agree), however late a loaded machine let
    # the loop apply the e-stop, then it must stay there.
    held = elbow()
    settle = time.monotonic() + 5
    while time.monotonic() < settle:
        time.sleep(0.2)
        now, held = held, elbow()
        if abs(now - held) < 0.005:
            break
    time.sleep(0.5)
    assert abs(elbow() - held) < 0.03 and held > 0.05  # it stopped on the way down
    ok, reply = query(client, "hubot/r1/cmd/joints", {"goals": {"r_elbow": 0.2}})
    assert not ok and "estopped: reset first" in reply["error"]
    assert query(client, "hubot/r1/cmd/reset")[0]
    # the reset is applied by the control loop: wait until the daemon says it runs again
    deadline = time.monotonic() + 5
    while True:
        states: list[str] = []
        ev = threading.Event()

        def on(sample: zenoh.Sample, states: list[str] = states, ev: threading.Event = ev) -> None:
            states.append(json.loads(sample.payload.to_bytes())["state"])
            ev.set()

        sub = client.declare_subscriber("hubot/r1/state/mode", on)
        ev.wait(2.0)
        sub.undeclare()
        if states and states[-1] == "running":
            break
        assert time.monotonic() < deadline, states
        time.sleep(0.1)


@pytest.mark.parametrize(
    ("key", "payload", "message"),
    [
        ("cmd/mode", {"mode": "dance"}, "expected one of"),
        ("cmd/joints", {"goals": {"r_nose": 1.0}}, "unknown joint"),
        ("cmd/joints", {"goals": {"r_elbow": 9.0}}, "outside its limits"),
        ("cmd/joints", {"goals": {"r_elbow": "far"}}, "finite number"),
        ("cmd/base", {"v": 0.1}, 'field "w" = null: expected a finite number'),
        ("cmd/base", {"v": 0.1, "w": 0.1, "schema": 7}, "schema 7"),
        ("cmd/estop", b"\xff\xfe", "UTF-8"),
        ("cmd/reset", b"[1, 2]", "payload is a JSON array: expected a JSON object"),
        # JSON's words, never Python's type names, and the place said once.
        ("cmd/reset", b"null", "payload is a JSON null: expected a JSON object"),
        ("cmd/reset", b"2.5", "payload is a JSON number"),
        ("cmd/reset", b'"text"', "payload is a JSON string"),
        ("cmd/mode", b'{"mode": "man', "Unterminated string starting at character 9"),
        ("cmd/mode", {"mode": None}, "field 'mode' = null: expected one of"),
    ],
)
def test_bad_payloads_get_an_error_naming_the_problem(
    client: zenoh.Session, key: str, payload: Any, message: str
) -> None:
    ok, reply = query(client, f"hubot/r1/{key}", payload)
    assert not ok and message in reply["error"], reply


@settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(st.sampled_from(["cmd/mode", "cmd/joints", "cmd/base"]), st.binary(max_size=200))
def test_fuzzed_payloads_always_get_a_valid_reply(
    client: zenoh.Session, key: str, data: bytes
) -> None:
    replies = list(client.get(f"hubot/r1/{key}", payload=data, timeout=3.0))
    assert len(replies) == 1
    r = replies[0]
    body = (r.ok or r.err).payload.to_bytes()  # type: ignore[union-attr]
    assert json.loads(body)["schema"] == 1


def test_health_is_published(client: zenoh.Session) -> None:
    got: list[dict[str, Any]] = []
    ev = threading.Event()

    def on(sample: zenoh.Sample) -> None:
        got.append(json.loads(sample.payload.to_bytes()))
        ev.set()

    sub = client.declare_subscriber("hubot/r1/state/health", on)
    try:
        assert ev.wait(3.0)
    finally:
        sub.undeclare()
    h = got[0]
    assert h["state"] in ("running", "estopped")
    assert h["loop"]["target_hz"] == 100 and set(h["buses"]) == {"dxl", "can"}


def test_two_robots_never_see_each_others_commands(tmp_path: Path, robot: Daemon) -> None:
    other = start_robot(tmp_path, "r2")
    try:
        # A peer-mode session reaches both daemons (a client session talks to one router).
        peers = loopback_config("peer", connect=[robot.endpoint, other.endpoint])
        with zenoh.open(peers) as s:
            other.wait_alive(40, session=s)
            robot.wait_alive(40, session=s)
            ok, _ = query(s, "hubot/r2/cmd/mode", {"mode": "imitation"})
            assert ok
            ok, reply = query(s, "hubot/r1/cmd/mode", {"mode": "manual"})
            assert ok and reply["mode"] == "manual"  # r1's mode was not r2's command
            assert list(s.get("hubot/r3/cmd/estop", timeout=0.5)) == []  # nobody is r3
    finally:
        stop(other.proc, timeout=15)


def test_liveliness_disappears_soon_after_kill_9(tmp_path: Path) -> None:
    victim = start_robot(tmp_path, "r9")
    try:
        with victim.session() as s:
            victim.wait_alive(40, session=s)
            gone, seen = threading.Event(), threading.Event()

            def on(sample: zenoh.Sample) -> None:
                if sample.kind == zenoh.SampleKind.DELETE:
                    gone.set()
                else:
                    seen.set()

            sub = s.liveliness().declare_subscriber("hubot/r9/alive", on, history=True)
            try:
                assert seen.wait(2.0)  # the subscription is in place: the token was seen
                t0 = time.monotonic()
                victim.proc.kill()
                assert gone.wait(2.0)
                assert time.monotonic() - t0 < 0.5
            finally:
                sub.undeclare()
    finally:
        stop(victim.proc, timeout=15)


QUERYABLES = [
    "cmd/estop", "cmd/reset", "cmd/mode", "cmd/joints", "cmd/base", "cmd/handover", "eval",
    "knowledge/stats",
]  # fmt: skip


def _malformed(rng: random.Random) -> bytes:
    """Garbage, truncated or bit-flipped JSON, wrong types, unknown fields, huge numbers."""
    samples = [
        b'{"mode": "manual"}', b'{"goals": {"r_elbow": 0.5}}', b'{"v": 0.1, "w": 0.0}',
        b'{"target": [0.3, -0.2, 1.0]}', b'{"trial": 1, "h": 1, "score": 3}', b"{}",
    ]  # fmt: skip
    kind = rng.randrange(6)
    base = bytearray(rng.choice(samples))
    if kind == 0:
        return rng.randbytes(rng.randrange(64))
    if kind == 1:
        return bytes(base[: rng.randrange(len(base))])
    if kind == 2:
        i = rng.randrange(len(base))
        base[i] ^= 1 << rng.randrange(8)
        return bytes(base)
    if kind == 3:
        value = rng.choice([None, True, "x", [], {}, 1e308, -1e308, 2**70, "NaN"])
        key = rng.choice(["mode", "goals", "v", "w", "target", "trial", "h", "score", "zz"])
        return json.dumps({key: value}).encode()
    if kind == 4:
        return json.dumps({"schema": rng.choice([0, 2, "1", None])}).encode()
    return json.dumps({"goals": {"r_elbow": rng.uniform(-10, 10)}, "extra": 1}).encode()


# 12,000 sequential round trips (1,500 a key: each of the generator's six shapes a few hundred
# times; a flood's volume is benchmarks/api_flood.py's): the timeout only catches a hang.
@pytest.mark.timeout(240)
def test_malformed_payloads_to_each_queryable_get_one_reply_each(client: zenoh.Session) -> None:
    """Every one gets exactly one reply that is a valid schema-1 JSON object, and the daemon
    keeps running. Runs last in this module: it leaves the robot e-stopped."""
    rng = random.Random(1234)
    for key in QUERYABLES:
        querier = client.declare_querier(f"hubot/r1/{key}", timeout=3.0)
        try:
            for _ in range(1_500):
                payload = _malformed(rng)
                replies = list(querier.get(payload=payload))
                assert len(replies) == 1, (key, payload)
                r = replies[0]
                body = (r.ok or r.err).payload.to_bytes()  # type: ignore[union-attr]
                reply = json.loads(body)
                assert reply["schema"] == 1, (key, payload, body)
                assert "rate limit" not in reply.get("error", ""), reply  # each one was read
        finally:
            querier.undeclare()
    assert list(client.liveliness().get("hubot/r1/alive", timeout=1.0))  # still alive
