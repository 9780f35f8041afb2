"""sd_notify over real AF_UNIX datagram sockets: exact messages, inert outside systemd."""

from __future__ import annotations

import logging
import os
import socket
import subprocess
import sys
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from hubotd.service.sdnotify import SystemdNotifier

VARIABLES = ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID")


@pytest.fixture(autouse=True)
def clean_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    """Whatever runs these tests (even a systemd unit) must not leak its own variables in."""
    for name in VARIABLES:
        monkeypatch.delenv(name, raising=False)


def receiver(address: str) -> socket.socket:
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(address)
    sock.settimeout(2.0)
    return sock


@pytest.fixture
def path_socket(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[socket.socket]:
    path = tmp_path / "notify"
    sock = receiver(str(path))
    monkeypatch.setenv("NOTIFY_SOCKET", str(path))
    yield sock
    sock.close()


@pytest.fixture
def abstract_socket(monkeypatch: pytest.MonkeyPatch) -> Iterator[socket.socket]:
    name = f"hubotd-test-{uuid.uuid4().hex}"
    sock = receiver("\0" + name)
    monkeypatch.setenv("NOTIFY_SOCKET", "@" + name)
    yield sock
    sock.close()


def pending(sock: socket.socket) -> list[bytes]:
    """Every datagram already queued, without waiting."""
    messages = []
    sock.setblocking(False)
    try:
        while True:
            messages.append(sock.recv(4096))
    except BlockingIOError:
        pass
    finally:
        sock.settimeout(2.0)
    return messages


@pytest.mark.parametrize("kind", ["path", "abstract"])
def test_each_message_arrives_exactly(kind: str, request: pytest.FixtureRequest) -> None:
    sock: socket.socket = request.getfixturevalue(f"{kind}_socket")
    with SystemdNotifier() as notifier:
        assert notifier.enabled
        assert notifier.ready()
        assert sock.recv(4096) == b"READY=1"
        assert notifier.ready(status="active")
        assert sock.recv(4096) == b"READY=1\nSTATUS=active"
        assert notifier.status("parking\nat the safe pose")
        assert sock.recv(4096) == b"STATUS=parking at the safe pose"  # one line, one assignment
        assert notifier.watchdog()
        assert sock.recv(4096) == b"WATCHDOG=1"
        assert notifier.stopping()
        assert sock.recv(4096) == b"STOPPING=1"
        assert notifier.extend_timeout(1.5)
        assert sock.recv(4096) == b"EXTEND_TIMEOUT_USEC=1500000"
        assert notifier.reloading()
        reloading, monotonic = sock.recv(4096).split(b"\n")
        assert reloading == b"RELOADING=1"
        assert monotonic.startswith(b"MONOTONIC_USEC=") and int(monotonic.split(b"=")[1]) > 0
    assert pending(sock) == []


def test_the_variables_are_removed_so_children_do_not_inherit_them(
    path_socket: socket.socket, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("WATCHDOG_USEC", "2000000")
    monkeypatch.setenv("WATCHDOG_PID", str(os.getpid()))
    notifier = SystemdNotifier()
    assert not any(name in os.environ for name in VARIABLES)
    child = subprocess.run(
        [sys.executable, "-c", "import os; print(sorted(k for k in os.environ if 'NOTIFY' in k"
         " or k.startswith('WATCHDOG_')))"],
        capture_output=True, text=True, check=True,
    )  # fmt: skip
    assert child.stdout.strip() == "[]"
    # The notifier read them before removing them.
    assert notifier.watchdog_period() == 1.0
    assert notifier.watchdog()
    assert path_socket.recv(4096) == b"WATCHDOG=1"
    notifier.close()
    notifier.close()  # twice is fine


def test_the_environment_can_be_left_alone(
    path_socket: socket.socket, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("WATCHDOG_USEC", "500000")
    notifier = SystemdNotifier(unset_environment=False)
    assert all(name in os.environ for name in ("NOTIFY_SOCKET", "WATCHDOG_USEC"))
    assert notifier.ready()
    assert path_socket.recv(4096) == b"READY=1"


def test_outside_systemd_nothing_happens_and_nothing_raises() -> None:
    notifier = SystemdNotifier()
    assert not notifier.enabled
    assert notifier.watchdog_period() is None
    results = [
        notifier.ready(),
        notifier.ready("active"),
        notifier.status("x"),
        notifier.watchdog(),
        notifier.watchdog_tick(0.0),
        notifier.stopping(),
        notifier.reloading(),
        notifier.extend_timeout(3),
        notifier.notify("X=1"),
    ]
    assert results == [False] * len(results)
    notifier.close()
    assert "off" in repr(notifier)


@pytest.mark.parametrize("value", ["relative/path", "vsock:2:1234", "@", ""])
def test_an_unusable_socket_value_disables_notifications(
    value: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("NOTIFY_SOCKET", value)
    notifier = SystemdNotifier()
    assert not notifier.enabled
    assert notifier.ready() is False
    assert "NOTIFY_SOCKET" not in os.environ


def test_a_missing_socket_is_logged_at_debug_and_never_raises(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    monkeypatch.setenv("NOTIFY_SOCKET", str(tmp_path / "gone"))
    notifier = SystemdNotifier()
    with caplog.at_level(logging.DEBUG, logger="hubotd.service.sdnotify"):
        assert notifier.ready() is False
        assert notifier.watchdog() is False
    assert [r.levelno for r in caplog.records] == [logging.DEBUG, logging.DEBUG]
    assert "READY not sent" in caplog.records[0].getMessage()


def test_a_full_queue_never_blocks_the_sender(path_socket: socket.socket) -> None:
    notifier = SystemdNotifier()
    # Nobody reads: the kernel queue fills up and sends fail instead of stalling the loop.
    sent = [notifier.watchdog() for _ in range(5000)]
    assert sent[0] and not all(sent)
    assert not sent[-1]
    queued = pending(path_socket)
    assert len(queued) == sent.count(True) and set(queued) == {b"WATCHDOG=1"}
    assert notifier.watchdog()  # drained: it works again


@pytest.mark.parametrize(
    ("usec", "pid", "period"),
    [
        ("2000000", "self", 1.0),
        ("2000000", None, 1.0),
        ("2000000", "other", None),
        ("2000000", "garbage", None),
        ("0", None, None),
        ("-5", None, None),
        ("soon", None, None),
        (None, "self", None),
    ],
)
def test_the_watchdog_period_is_half_of_watchdog_sec_for_this_process_only(
    usec: str | None, pid: str | None, period: float | None, monkeypatch: pytest.MonkeyPatch
) -> None:
    if usec is not None:
        monkeypatch.setenv("WATCHDOG_USEC", usec)
    if pid is not None:
        pids = {"self": str(os.getpid()), "other": str(os.getpid() + 1), "garbage": "x"}
        monkeypatch.setenv("WATCHDOG_PID", pids[pid])
    notifier = SystemdNotifier()
    assert notifier.watchdog_period() == period
    assert notifier.watchdog_timeout() == (None if period is None else 2 * period)


def test_watchdog_tick_pings_once_per_period_from_the_control_loop(
    abstract_socket: socket.socket, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("WATCHDOG_USEC", "2000000")  # WatchdogSec=2s: ping every 1 s
    notifier = SystemdNotifier()
    ticks = [notifier.watchdog_tick(k * 0.01) for k in range(350)]  # 3.5 s at 100 Hz
    assert [k for k, sent in enumerate(ticks) if sent] == [0, 100, 200, 300]
    assert pending(abstract_socket) == [b"WATCHDOG=1"] * 4


def test_watchdog_tick_is_silent_without_a_watchdog(abstract_socket: socket.socket) -> None:
    notifier = SystemdNotifier()
    assert not any(notifier.watchdog_tick(k * 0.5) for k in range(10))
    assert pending(abstract_socket) == []
