"""The ``hubot`` console script against a running ``hubotd run --sim``, as a user runs it."""

from __future__ import annotations

import json
import math
import os
import pty
import re
import select
import subprocess
import sys
import termios
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from support import Daemon, free_endpoint, start_daemon, stop

from hubotd.api import payloads as api
from hubotd.cli.hubot import build_parser
from hubotd.client import connection, evaluate
from hubotd.client.keyboard import Keys
from hubotd.client.status import Snapshot, render

# Zenoh sessions here are built by hubotd.api.session.loopback_config (through support.Daemon):
# multicast and gossip scouting off, 127.0.0.1 endpoints only (the network rule).

HUBOT = str(Path(sys.executable).parent / "hubot")

#: What ``hubot eval`` says first when no rater is named (HUBOT_RATER is unset for the tests).
NO_RATER = "no rater named (--rater NAME or HUBOT_RATER)"


def argv_at(robot: Daemon, *argv: str) -> list[str]:
    """The command line of ``hubot ARGV`` at ``robot``."""
    return [HUBOT, "--connect", robot.endpoint, "--robot-id", robot.robot_id, *argv]


def hubot_at(
    robot: Daemon, *argv: str, timeout: float = 20.0, input: str | None = None
) -> subprocess.CompletedProcess[str]:
    """``hubot ARGV`` at ``robot``, run to its end."""
    return hubot(*argv_at(robot, *argv)[1:], timeout=timeout, input=input)


def hubot(
    *argv: str, timeout: float = 20.0, input: str | None = None
) -> subprocess.CompletedProcess[str]:
    # The user's own rater name would change what eval prints and sends: these run without one.
    env = {k: v for k, v in os.environ.items() if k != "HUBOT_RATER"}
    return subprocess.run(
        [HUBOT, *argv], capture_output=True, text=True, timeout=timeout, check=False, input=input,
        env=env,
    )  # fmt: skip


@pytest.fixture(scope="module")
def robot(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Daemon]:
    r = start_daemon(tmp_path_factory.mktemp("client"), robot_id="cli1", timeout=40)
    try:
        yield r
    finally:
        stop(r.proc, timeout=15)


def status(robot: Daemon) -> dict[str, Any]:
    done = hubot_at(robot, "status", "--json")
    assert done.returncode == 0, done.stderr
    obj: dict[str, Any] = json.loads(done.stdout)
    return obj


def poll_status(robot: Daemon, ok: Any, timeout: float = 6.0) -> dict[str, Any]:
    """``status --json`` until ``ok(status)`` holds; the last status either way."""
    deadline = time.monotonic() + timeout
    while True:
        s = status(robot)
        if ok(s) or time.monotonic() > deadline:
            return s


# --------------------------------------------------------------------------- status, watch


def test_status_shows_the_robot(robot: Daemon) -> None:
    done = hubot_at(robot, "status")
    assert done.returncode == 0, done.stderr
    out = done.stdout
    first = out.splitlines()[0]
    assert first.startswith("hubot cli1: running, mode ") and "alive" in first
    assert "(14 joints)" in out and "r_elbow" in out and "wheel_right" in out
    assert "faults: none" in out and "dxl active" in out and "can active" in out
    assert "Hz (target 100)" in out


def test_status_json_has_the_expected_keys(robot: Daemon) -> None:
    s = status(robot)
    assert s["schema"] == 1 and s["robot_id"] == "cli1" and s["alive"] is True
    assert s["endpoints"] == [robot.endpoint]
    assert s["state"] == "running" and s["mode"] in api.MODES
    assert set(s) >= {"loop", "faults", "stopped_parts", "buses", "joints", "joints_t"}
    assert set(s["loop"]) >= {"rate_hz", "target_hz", "overruns", "cycles", "max_cycle_ms"}
    assert len(s["joints"]) == 14
    assert set(s["joints"]["r_elbow"]) >= {"position", "velocity", "effort", "temperature"}
    assert set(s["buses"]) == {"dxl", "can"}


def test_watch_count_draws_that_many_screens(robot: Daemon) -> None:
    t0 = time.monotonic()
    done = hubot_at(robot, "watch", "--count", "2")
    assert done.returncode == 0, done.stderr
    assert done.stdout.count("hubot cli1: ") == 2
    assert "\x1b[" not in done.stdout  # not a terminal: no escape codes
    assert time.monotonic() - t0 < 5


# --------------------------------------------------------------------------- commands


def test_manual_joint_goal_moves_the_elbow(robot: Daemon) -> None:
    done = hubot_at(robot, "mode", "manual")
    assert (done.returncode, done.stdout.strip()) == (0, "cmd/mode: ok mode=manual"), done.stderr
    done = hubot_at(robot, "joints", "--deg", "r_elbow=0")
    assert done.returncode == 0 and 'goals={"r_elbow":0.0}' in done.stdout, done.stderr
    done = hubot_at(robot, "joints", "r_elbow=0.5")
    assert done.returncode == 0 and done.stdout.startswith("cmd/joints: ok"), done.stderr
    s = poll_status(robot, lambda s: abs(s["joints"]["r_elbow"]["position"] - 0.5) < 0.02)
    assert abs(s["joints"]["r_elbow"]["position"] - 0.5) < 0.02, s["joints"]["r_elbow"]


def test_degrees_are_converted(robot: Daemon) -> None:
    hubot_at(robot, "mode", "manual")
    done = hubot_at(robot, "joints", "--deg", "r_elbow=45")
    assert done.returncode == 0, done.stderr
    goals = json.loads(done.stdout.split("goals=", 1)[1])
    assert goals["r_elbow"] == pytest.approx(0.785398, abs=1e-6)


def test_an_unknown_joint_is_the_daemons_error(robot: Daemon) -> None:
    done = hubot_at(robot, "joints", "r_nose=1")
    assert done.returncode == 1 and done.stdout == ""
    assert 'unknown joint "r_nose"' in done.stderr


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["mode", "dance"], "invalid choice: 'dance'"),
        (["joints", "r_elbow"], "expected NAME=VALUE"),
        (["joints", "r_elbow=far"], "not a finite number"),
        (["joints", "r_elbow=0.1", "r_elbow=0.2"], "given twice"),
        (["base", "0.1"], "required: W"),
        (["base", "nan", "0"], "finite number"),
        (["handover", "0.35", "-0.25"], "required: Z"),
        (["handover", "0.35", "near", "1"], "expected a finite number"),
        (["eval", "--score", "12"], "expected a score 0 (excellent) .. 9 (worst)"),
        (["eval", "--score", "-1"], "expected a score 0 (excellent) .. 9 (worst)"),
        (["eval", "--trial", "3", "--score", "1"], "--trial and --h go together"),
        (["eval", "--count", "2"], "go with --score N"),
        (["eval", "--trial", "3", "--h", "1", "--score", "1", "--count", "2"], "--count waits"),
        (["--robot-id", "hubot/*", "estop"], "expected letters, digits"),
        (["--timeout", "0", "status"], "positive number of seconds"),
        (["watch", "--count", "0"], "whole number >= 1"),
        (["--connect", "nowhere", "status"], "Endpoints must be of the form"),
        ([], "usage: hubot"),
    ],
)
def test_usage_errors_exit_2(robot: Daemon, argv: list[str], message: str) -> None:
    done = hubot_at(robot, *argv)
    assert done.returncode == 2 and message in done.stderr, done.stderr


def test_a_bad_config_file_is_a_usage_error(robot: Daemon, tmp_path: Path) -> None:
    bad = tmp_path / "bad.json5"
    bad.write_text("{ bogus_key: 1 }")
    done = hubot_at(robot, "--config", str(bad), "status")
    assert done.returncode == 2 and "bogus_key" in done.stderr, done.stderr
    done = hubot_at(robot, "--config", str(tmp_path / "missing.json5"), "status")
    assert done.returncode == 2 and "missing.json5" in done.stderr, done.stderr


def test_a_config_file_is_applied(robot: Daemon, tmp_path: Path) -> None:
    extra = tmp_path / "extra.json5"
    extra.write_text("{ queries_default_timeout: 5000 }  // a JSON5 object")
    done = hubot_at(robot, "--config", str(extra), "reset")
    assert done.returncode == 0, done.stderr


def test_estop_then_reset(robot: Daemon) -> None:
    done = hubot_at(robot, "estop")
    assert done.returncode == 0, done.stderr
    assert re.fullmatch(r"cmd/estop: ok applied=true periods=[0-2]", done.stdout.strip())
    assert poll_status(robot, lambda s: s["state"] == "estopped")["state"] == "estopped"
    screen = hubot_at(robot, "status").stdout
    assert screen.startswith("hubot cli1: estopped")
    done = hubot_at(robot, "reset")
    assert (done.returncode, done.stdout.strip()) == (0, "cmd/reset: ok"), done.stderr
    assert poll_status(robot, lambda s: s["state"] == "running")["state"] == "running"


def test_base_twist(robot: Daemon) -> None:
    done = hubot_at(robot, "base", "0.1", "0")
    assert (done.returncode, done.stdout.strip()) == (0, "cmd/base: ok v=0.1 w=0.0"), done.stderr
    done = hubot_at(robot, "base", "0", "0")
    assert done.returncode == 0, done.stderr


# --------------------------------------------------------------------------- nobody answers


@pytest.mark.parametrize(
    "argv",
    [["status"], ["watch"], ["estop"], ["mode", "manual"], ["handover", "0.3", "0", "1"],
     ["eval"], ["eval", "--score", "3"], ["eval", "--trial", "1", "--h", "1", "--score", "3"]],
)  # fmt: skip
def test_no_daemon_at_the_endpoint_exits_3_fast(argv: list[str]) -> None:
    endpoint = free_endpoint()
    t0 = time.monotonic()
    done = hubot("--connect", endpoint, "--robot-id", "cli1", *argv)
    assert time.monotonic() - t0 < 5
    assert done.returncode == 3 and done.stdout == ""
    assert done.stderr.startswith(
        f"hubot: no daemon answers for robot 'cli1' at {endpoint} "
        "(is hubotd running? --connect/--robot-id)\n"
    )


@pytest.mark.parametrize(
    "argv", [["status"], ["watch", "--count", "1"], ["estop"], ["reset"], ["eval", "--score", "1"]]
)
def test_a_wrong_robot_id_exits_3(robot: Daemon, argv: list[str]) -> None:
    t0 = time.monotonic()
    done = hubot("--connect", robot.endpoint, "--robot-id", "cli2", *argv)
    assert time.monotonic() - t0 < 5
    assert done.returncode == 3, done.stderr
    assert "no daemon answers for robot 'cli2'" in done.stderr


def test_watch_exits_3_when_the_daemon_goes(tmp_path: Path) -> None:
    victim = start_daemon(tmp_path, robot_id="cli9", timeout=40)
    try:
        watch = subprocess.Popen(
            [HUBOT, "--connect", victim.endpoint, "--robot-id", "cli9", "watch"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        try:
            deadline = time.monotonic() + 5
            assert watch.stdout is not None
            first = watch.stdout.readline()  # the first screen is up
            assert first.startswith("hubot cli9: "), first
            assert time.monotonic() < deadline
            victim.proc.kill()
            _, err = watch.communicate(timeout=5)
        finally:
            if watch.poll() is None:
                watch.kill()
        assert watch.returncode == 3
        assert "the daemon of robot 'cli9' is gone" in err
    finally:
        stop(victim.proc, timeout=15)


# --------------------------------------------------------------------------- no daemon needed


def test_client_speaks_the_daemons_schema_and_modes() -> None:
    # The client takes SCHEMA and MODES from hubotd.api.payloads; this checks that it uses them:
    # it reads the daemon's schema and no other, and writes it; ``mode`` takes the daemon's modes.
    assert connection.decode(api.encode({"ok": True}), "x") == {"schema": api.SCHEMA, "ok": True}
    with pytest.raises(connection.DaemonError, match="speaks schema"):
        connection.decode(json.dumps({"schema": api.SCHEMA + 1}).encode(), "x")
    assert Snapshot("r1", [], {}, {}).as_json()["schema"] == api.SCHEMA
    parser = build_parser()
    assert [parser.parse_args(["mode", m]).name for m in api.MODES] == list(api.MODES)


def test_render_puts_faults_in_words() -> None:
    snap = Snapshot(
        robot_id="r1",
        endpoints=["tcp/127.0.0.1:7447"],
        health={
            "schema": 1,
            "state": "running",
            "mode": "manual",
            "loop": {"rate_hz": 99.9, "target_hz": 100, "overruns": 0, "cycles": 5},
            "buses": {"dxl": {"state": "active", "timeouts": 7}},
            "faults": {"r_elbow": "no response for 5 consecutive reads"},
            "stopped_parts": ["right_arm"],
        },
        joints={
            "schema": 1,
            "t": 1.0,
            "joints": {
                "r_elbow": {"position": 0.5, "velocity": 0.0, "effort": 0.1,
                            "temperature": None, "stale": True,
                            "fault": "no response for 5 consecutive reads"},
                "head_pan": {"position": -0.1, "velocity": 0.0, "effort": 0.0,
                             "temperature": 30.0, "stale": False, "fault": ""},
            },
        },
    )  # fmt: skip
    screen = render(snap)
    assert "r_elbow: no response for 5 consecutive reads" in screen
    assert "stopped parts: right_arm" in screen and "dxl active: timeouts=7" in screen
    elbow = next(line for line in screen.splitlines() if line.startswith("r_elbow "))
    assert "28.6" in elbow and elbow.rstrip().endswith("FAULT") and " - " in elbow
    head = next(line for line in screen.splitlines() if line.startswith("head_pan "))
    assert head.rstrip().endswith("ok") and "-5.7" in head


def test_render_shows_the_base_and_the_trials() -> None:
    snap = Snapshot(
        robot_id="r1",
        endpoints=["tcp/127.0.0.1:7447"],
        health={"schema": 1, "state": "running", "mode": "manual"},
        joints={"schema": 1, "t": 1.0, "joints": {}},
        base={"schema": 1, "t": 1.0, "x": 0.25, "y": -0.5, "yaw": math.pi / 2, "v": 0.1,
              "w": -1e-9},
        knowledge={"schema": 1, "ok": True, "trials": 4, "evaluations": 11,
                   "current_trial": 4, "awaiting": [4, 2]},
    )  # fmt: skip
    screen = render(snap)
    assert "base: x 0.250 m  y -0.500 m  yaw 90.0 deg  v 0.100 m/s  w 0.000 rad/s" in screen
    assert "trials: 4 started, 11 evaluations; trial 4 running, awaiting a score for round 2" in (
        screen
    )
    assert snap.as_json()["knowledge"] == {
        "trials": 4, "evaluations": 11, "current_trial": 4, "awaiting": [4, 2]
    }  # fmt: skip
    snap.knowledge, snap.knowledge_note, snap.base = None, "knowledge/stats: no reply", None
    screen = render(snap)
    assert "trials: - (knowledge/stats: no reply)" in screen and "base: no odometry" in screen
    assert snap.as_json()["knowledge"] is None and snap.as_json()["base"] is None


def test_the_candidate_awaiting_a_score_follows_the_events() -> None:
    done: set[tuple[int, int]] = set()
    ev = {"schema": 1, "event": "candidate", "trial": 7, "h": 2, "H": 5, "unit": 3,
          "awaiting_score": True}  # fmt: skip
    pending = evaluate.follow(evaluate.Candidate(7, 2), ev, done)  # from the stats, now with H
    assert pending == evaluate.Candidate(7, 2, 5, 3)
    assert "trial 7, round 2/5 (SOM unit 3)" in pending.describe()
    assert evaluate.follow(pending, {"event": "scored", "trial": 7, "h": 2}, done) is None
    assert evaluate.follow(pending, {"event": "aborted", "trial": 7, "h": 2}, done) is None
    assert evaluate.follow(pending, {"event": "scored", "trial": 6, "h": 2}, done) == pending
    done.add((7, 2))
    assert evaluate.follow(None, ev, done) is None  # answered already: not again
    assert evaluate.candidate_of({**ev, "awaiting_score": False}) is None
    assert evaluate.candidate_of({**ev, "trial": "7"}) is None
    assert evaluate.describe_event({"event": "finished", "trial": 7, "best_score": 0}) == (
        "trial 7 finished: best score 0"
    )
    assert "(0.35, -0.25, 1.00) m, SOM unit 3" in str(
        evaluate.describe_event({"event": "started", "trial": 8, "unit": 3,
                                 "target": [0.35, -0.25, 1.0]})
    )  # fmt: skip
    assert evaluate.refusal("eval: stale: trial 9 h 1 is not awaiting a score").startswith(
        "refused (stale trial): stale: trial 9"
    )


def test_keys_from_a_pipe_wait_for_their_candidate() -> None:
    read, write = os.pipe()
    try:
        os.write(write, b"3\n\nbogus\nq\n")
        os.close(write)
        with Keys(read, tty=False) as keys:
            assert keys.next(False, 0.1) is None  # the 3 waits for a candidate
            assert keys.next(False, 0.1) is None
            assert keys.next(True, 0.1) == "3"
            assert keys.next(False, 0.1) == ""  # a blank line
            assert keys.next(False, 0.1) == "bogus"
            assert keys.next(False, 0.1) == "q"
            assert keys.next(False, 0.1) == "\x04"  # the end of the input
    finally:
        os.close(read)


# --------------------------------------------------------------------------- trials, last
#
# Kept at the end of the module on purpose: a trial moves the right arm through its candidates
# (the tests above expect nobody else to move it), and each test here leaves no trial running.


def knowledge(robot: Daemon) -> dict[str, Any]:
    k = status(robot)["knowledge"]
    assert isinstance(k, dict), "knowledge/stats did not answer"
    return k


def wait_trial_over(robot: Daemon, evaluations: int, timeout: float = 20.0) -> dict[str, Any]:
    """The knowledge once no trial runs and ``evaluations`` are in."""
    s = poll_status(
        robot,
        lambda s: (
            s["knowledge"]["current_trial"] is None and s["knowledge"]["evaluations"] >= evaluations
        ),
        timeout,
    )
    k: dict[str, Any] = s["knowledge"]
    assert k["current_trial"] is None and k["evaluations"] == evaluations, k
    return k


def handover(robot: Daemon) -> None:
    done = hubot_at(robot, "handover", "0.35", "-0.25", "1.0")
    assert (done.returncode, done.stdout) == (0, "cmd/handover: ok target=[0.35,-0.25,1.0]\n"), (
        done.stderr
    )


def test_handover_then_eval_score_finishes_the_trial(robot: Daemon) -> None:
    before = knowledge(robot)
    assert before["current_trial"] is None and before["awaiting"] is None
    handover(robot)
    done = hubot_at(robot, "eval", "--score", "0", timeout=60)
    assert done.returncode == 0, done.stderr
    first, accepted = done.stdout.splitlines()
    assert first == f"eval: {NO_RATER}"  # the first line says who scores
    assert re.fullmatch(r"eval: accepted: trial \d+ round 1 score 0 \(committed\)", accepted)
    after = wait_trial_over(robot, before["evaluations"] + 1)  # a 0 ends the trial
    assert after["trials"] == before["trials"] + 1
    screen = hubot_at(robot, "status").stdout
    assert f"trials: {after['trials']} started, {after['evaluations']} evaluations; " in screen
    assert "no trial running" in screen and "base: x " in screen


def test_a_stale_score_is_refused(robot: Daemon) -> None:
    done = hubot_at(robot, "eval", "--trial", "999", "--h", "1", "--score", "3")
    assert done.returncode == 1 and done.stdout == f"eval: {NO_RATER}\n"
    assert done.stderr.startswith("hubot: eval: refused (stale trial): stale: trial 999 h 1 ")


def test_eval_score_gives_up_without_a_candidate(robot: Daemon) -> None:
    t0 = time.monotonic()
    done = hubot_at(robot, "eval", "--score", "3", "--wait", "1")
    assert time.monotonic() - t0 < 5
    assert done.returncode == 1 and "no candidate awaited a score within --wait 1 s" in done.stderr


def test_scripted_eval_scores_one_candidate_then_quits(robot: Daemon) -> None:
    before = knowledge(robot)
    handover(robot)
    done = hubot_at(robot, "eval", input="3\nq\n", timeout=60)
    assert done.returncode == 0, done.stderr
    assert "\x1b[" not in done.stdout  # a pipe: plain lines
    assert re.search(r"^trial \d+, round 1\b.*holds out candidate 1", done.stdout, re.M)
    assert re.search(r"^  accepted: trial \d+ round 1 score 3 \(committed\)$", done.stdout, re.M)
    assert done.stdout.count("accepted") == 1
    # The trial goes on with its next candidate: answer it with a 0, which ends the trial.
    done = hubot_at(robot, "eval", "--score", "0", timeout=60)
    assert done.returncode == 0 and " round 2 score 0 " in done.stdout, done.stderr
    wait_trial_over(robot, before["evaluations"] + 2)


def test_eval_on_a_terminal_takes_one_key_without_enter(robot: Daemon) -> None:
    before = knowledge(robot)
    handover(robot)
    master, slave = pty.openpty()
    saved = termios.tcgetattr(slave)
    proc = subprocess.Popen(argv_at(robot, "eval"), stdin=slave, stdout=slave, stderr=slave)
    out = b""

    def until(text: bytes, timeout: float = 30.0) -> None:
        nonlocal out
        deadline = time.monotonic() + timeout
        while text not in out:
            assert time.monotonic() < deadline and proc.poll() is None, out.decode()
            if select.select([master], [], [], 0.1)[0]:
                out += os.read(master, 4096)

    try:
        until(b"q quit: ")  # the prompt, on a terminal without a newline
        os.write(master, b"0")  # one key, no Enter
        until(b"accepted: ")
        until(b"finished: best score 0")
        os.write(master, b"q")
        assert proc.wait(10) == 0, out.decode()
        assert termios.tcgetattr(slave) == saved  # the terminal is as it was
        assert b"\x1b[" not in out
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        os.close(master)
        os.close(slave)
    wait_trial_over(robot, before["evaluations"] + 1)


def test_mode_search_runs_the_behaviour_on_the_twin_and_manual_stops_it(robot: Daemon) -> None:
    # No person stands in front of the --sim twin: the human search sweeps the head (0.4 rad
    # steps) looking for one; manual mode ends the autonomous behaviour.
    done = hubot_at(robot, "mode", "search")
    assert done.returncode == 0, done.stderr
    swept = poll_status(
        robot, lambda s: abs(s["joints"]["head_pan"]["position"]) > 0.25, timeout=20.0
    )
    assert abs(swept["joints"]["head_pan"]["position"]) > 0.25, swept["joints"]["head_pan"]
    assert swept["mode"] == "search"
    done = hubot_at(robot, "mode", "manual")
    assert done.returncode == 0, done.stderr
    time.sleep(2.0)  # the activity in progress notices the mode at its next look
    still = [status(robot)["joints"]["head_pan"]["position"] for _ in range(2)]
    time.sleep(1.5)
    later = status(robot)["joints"]["head_pan"]["position"]
    assert abs(later - still[-1]) < 0.05 and status(robot)["mode"] == "manual"
