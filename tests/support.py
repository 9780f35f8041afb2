"""What many test files share: free loopback ports, ``hubotd`` processes (the daemon, the
twin as its own process), a configuration that drives that twin, Zenoh clients and queries, and a
NOTIFY_SOCKET like systemd's. Imported as ``support`` (pytest puts ``tests/`` on the path).

``Plugger`` is the person of ``hubotd motors setup`` who plugs new servos in one at a time.

A ``hubotd run --sim`` a test talks to over Zenoh: ``start_daemon`` spawns it and waits until its
liveliness token answers, the ``Daemon`` it returns opens client sessions to it and shows its
log, and ``stop`` ends it (or any other process) with a signal.

Zenoh sessions here are built by hubotd.api.session.loopback_config: multicast and gossip
scouting off, 127.0.0.1 endpoints only (the network rule).
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

from hubotd.api.session import loopback_config

BIN = Path(sys.executable).parent
HUBOTD = str(BIN / "hubotd")
REPO = Path(__file__).resolve().parents[1]


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (the kernel's choice)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def free_endpoint() -> str:
    """A Zenoh ``tcp/127.0.0.1:PORT`` endpoint on a free port."""
    return f"tcp/127.0.0.1:{free_port()}"


class NotifySocket:
    """A NOTIFY_SOCKET like systemd's: collects the daemon's datagrams."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.settimeout(0.2)
        self.messages: list[str] = []

    def wait_for(self, text: str, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if any(text in m for m in self.messages):
                return True
            try:
                self.messages.append(self.sock.recv(4096).decode())
            except TimeoutError:
                continue
        return any(text in m for m in self.messages)

    def close(self) -> None:
        self.sock.close()


def start(args: list[str], tmp: Path, notify: NotifySocket | None = None) -> subprocess.Popen[str]:
    env = dict(os.environ)
    if notify is not None:
        env["NOTIFY_SOCKET"] = str(notify.path)
        env["WATCHDOG_USEC"] = "2000000"
        env.pop("WATCHDOG_PID", None)
    env["XDG_STATE_HOME"] = str(tmp / "state")
    with (tmp / f"{Path(args[0]).name}-{len(list(tmp.iterdir()))}.log").open("w") as log:
        return subprocess.Popen(
            [HUBOTD, *args], stdout=log, stderr=subprocess.STDOUT, text=True, env=env
        )


def twin(tmp: Path, *extra: str) -> tuple[subprocess.Popen[str], Path]:
    """A ``hubotd twin --link pty`` process (``extra``: more of its options, e.g. faults) and
    its endpoints file, once written."""
    endpoints = tmp / "endpoints.json"
    proc = start(
        ["twin", "--link", "pty", "--endpoints", str(endpoints), "--camera-fps", "0", *extra], tmp
    )
    deadline = time.monotonic() + 30
    while not endpoints.exists():
        assert proc.poll() is None and time.monotonic() < deadline, "the twin did not start"
        time.sleep(0.05)
    return proc, endpoints


def config_for_twin(tmp: Path, endpoints: Path) -> Path:
    text = (REPO / "config" / "sim.toml").read_text()
    text = text.replace('port = "twin"', f'endpoints_file = "{endpoints}"')
    text = text.replace('interface = "twin"', f'endpoints_file = "{endpoints}"')
    path = tmp / "robot.toml"
    path.write_text(text)
    return path


def client(endpoint: str, timeout: float = 30.0) -> Any:
    deadline = time.monotonic() + timeout
    while True:
        try:
            return zenoh.open(loopback_config("client", connect=[endpoint]))
        except zenoh.ZError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def get(session: Any, key: str, payload: dict[str, Any] | None = None) -> dict[str, Any]:
    for reply in session.get(key, payload=json.dumps(payload or {}).encode(), timeout=3.0):
        assert reply.ok is not None, reply.err.payload.to_bytes()
        return dict(json.loads(reply.ok.payload.to_bytes()))
    raise AssertionError(f"no reply on {key}")


#: The variables of a systemd unit that pytest itself may run under: a daemon of a test must
#: not notify that unit's manager, and journald would change its log lines (no timestamps).
SYSTEMD_ENV = ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID", "JOURNAL_STREAM")


@dataclass
class Daemon:
    """A ``hubotd run --sim`` process that start_daemon spawned, and how to reach it."""

    robot_id: str
    endpoint: str  # where its clients connect
    db: Path
    log: Path  # its stdout and stderr
    proc: subprocess.Popen[bytes]
    zenoh_json5: str | None = None  # the clients' own block (credentials) for a secured daemon

    def session(self) -> zenoh.Session:
        """A new Zenoh client session to the daemon; it fails at once while nobody listens."""
        return zenoh.open(
            loopback_config("client", connect=[self.endpoint], extra_json5=self.zenoh_json5)
        )

    def text(self) -> str:
        """Its log so far."""
        return self.log.read_text(errors="replace")

    def tail(self) -> str:
        """The end of its log, to follow an assertion's message."""
        return "\n--- daemon log ---\n" + self.text()[-4000:]

    def wait_alive(
        self,
        timeout: float = 90,
        *,
        session: zenoh.Session | None = None,
        learning: bool = False,
    ) -> None:
        """Until its liveliness token ``hubot/<id>/alive`` answers, asked in ``session`` or else
        in a new client session each try; with ``learning``, until ``knowledge/stats`` answers
        ok too. Fails with the log's end when the process exits or ``timeout`` s pass (an upper
        bound for a loaded machine, never a measured figure)."""
        deadline = time.monotonic() + timeout
        while True:
            assert self.proc.poll() is None, "the daemon exited" + self.tail()
            assert time.monotonic() < deadline, "the daemon never came alive" + self.tail()
            try:
                with contextlib.ExitStack() as own:
                    s = session if session is not None else own.enter_context(self.session())
                    if self._answers(s, learning):
                        return
            except zenoh.ZError:  # nobody listens yet
                pass
            time.sleep(0.2)

    def _answers(self, s: zenoh.Session, learning: bool) -> bool:
        prefix = f"hubot/{self.robot_id}"
        if not list(s.liveliness().get(f"{prefix}/alive", timeout=1.0)):
            return False
        if not learning:
            return True
        # The token and the queryables come up a moment before the learning loop is attached:
        # until then knowledge/stats answers an error ("runs no ... learning loop").
        stats = s.get(f"{prefix}/knowledge/stats", payload=b'{"schema": 1}', timeout=5.0)
        reply = next(iter(stats), None)
        return reply is not None and reply.ok is not None


def start_daemon(
    tmp: Path,
    *,
    robot_id: str,
    listen: Sequence[str] | None = None,
    endpoint: str | None = None,
    config: Path | None = None,
    db: Path | None = None,
    extra: Sequence[str] = (),
    env: dict[str, str] | None = None,
    zenoh_json5: str | None = None,
    wait: bool = True,
    timeout: float = 90,
) -> Daemon:
    """Spawn ``hubotd run --sim --robot-id ROBOT_ID``, its state under ``tmp`` and its log in a
    file of its own there; with ``wait``, wait until its liveliness token answers
    (Daemon.wait_alive, ``timeout`` s; a daemon that does not come up is killed).

    ``listen``: its ``--zenoh-listen`` endpoints, one free loopback endpoint by default.
    ``endpoint``: where its clients connect, the first of ``listen`` by default; give it with
    ``listen=()`` where ``config`` (``--config``) sets the endpoints. ``db``: its knowledge
    database, ``tmp/ROBOT_ID.db`` by default. ``extra``: more options of ``hubotd run``; ``env``:
    more environment; ``zenoh_json5``: the clients' block for a secured daemon (Daemon.session).
    """
    listen = [free_endpoint()] if listen is None else list(listen)
    db = db or tmp / f"{robot_id}.db"
    log, n = tmp / f"{robot_id}.log", 1
    while log.exists():  # a later daemon of the id in ``tmp`` (a restart): a log of its own
        n += 1
        log = tmp / f"{robot_id}-{n}.log"
    args = [HUBOTD, "run", "--sim", "--robot-id", robot_id, "--db", str(db)]
    if config is not None:
        args += ["--config", str(config)]
    for e in listen:
        args += ["--zenoh-listen", e]
    environment = {k: v for k, v in os.environ.items() if k not in SYSTEMD_ENV}
    environment["XDG_STATE_HOME"] = str(tmp / "state")  # never the user's own state directory
    environment.update(env or {})
    with log.open("w") as out:
        proc = subprocess.Popen(
            [*args, *extra], stdout=out, stderr=subprocess.STDOUT, env=environment
        )
    daemon = Daemon(robot_id, endpoint or listen[0], db, log, proc, zenoh_json5)
    if wait:
        try:
            daemon.wait_alive(timeout)
        except BaseException:
            stop(proc, signal.SIGKILL)  # no test would end it: it never reached the caller
            raise
    return daemon


def stop(proc: subprocess.Popen[Any], sig: int = signal.SIGTERM, timeout: float = 30) -> int:
    """Send ``sig`` to a process still running and wait for it to end: its exit code. One that
    outlives ``timeout`` s is killed (its code then -9, which a caller asserting 0 sees)."""
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)
    return int(proc.returncode)


class Plugger:
    """The person of ``hubotd motors setup`` (a ``servo_setup.Person``): at each "connect only"
    prompt, unplugs what is on the emulated ``bus`` and plugs in the next new servo,
    ``new_servo()``, beside the ``extra`` ones (a stray left plugged in); a sweep is done at
    once."""

    def __init__(self, bus: Any, new_servo: Callable[[], Any], extra: Sequence[Any] = ()) -> None:
        self.bus = bus
        self.new_servo = new_servo
        self.extra = list(extra)
        self.plugged: list[Any] = []
        self.said: list[str] = []

    def say(self, text: str) -> None:
        self.said.append(text)

    def show(self, text: str) -> None:
        self.said.append(text)

    def wait(self) -> None:
        servo = self.new_servo()
        self.plugged.append(servo)
        self.bus.servos[:] = [servo, *self.extra]

    def done(self) -> bool:
        return True


def write_old_evaluation(
    store: Any, trial: int, h: int, score: int, trajectory: Any, fsvf: Any, unit: int
) -> None:
    """What ``record_evaluation`` wrote before raters existed (schema versions 1 and 2): an
    evaluation row and the FSVF it updated, for a store opened with older migrations, whose
    file lacks the later columns and tables the current method writes."""
    from hubotd.knowledge.store.models import _fsvf_columns
    from hubotd.knowledge.store.values import _encode, _utc_now

    blob, shape = _encode(trajectory)
    now = _utc_now()
    # The store has no public writer of old rows: this reaches into its transaction on purpose.
    with store._locked(), store._write() as db:  # noqa: SLF001
        db["evaluations"].insert(
            {"trial_id": trial, "h": h, "time": now, "score": score, "trajectory": blob,
             "trajectory_shape": shape, "fsvf_unit": unit}
        )  # fmt: skip
        db["fsvf"].upsert({"unit": unit, **_fsvf_columns(fsvf), "updated": now}, pk="unit")
        db.execute(
            "UPDATE trials SET evaluations = evaluations + 1, best_score = ? WHERE id = ?",
            [score, trial],
        )
