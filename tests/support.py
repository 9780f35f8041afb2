"""What many test files share: free loopback ports, ``hubotd`` processes (the daemon, the
twin as its own process), a configuration that drives that twin, Zenoh clients and queries, and a
NOTIFY_SOCKET like systemd's. Imported as ``support`` (pytest puts ``tests/`` on the path).

Zenoh sessions here are built by hubotd.api.session.loopback_config: multicast and gossip
scouting off, 127.0.0.1 endpoints only (the network rule).
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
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
