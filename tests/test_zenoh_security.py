"""The secure remote-use profile (config/zenoh-remote.json5, docs/remote.md) against the daemon.

A real ``hubotd run --sim`` runs config/hubot-remote.toml, with only its file paths and endpoints
changed: tcp and tls on 127.0.0.1, certificates from a throwaway CA made with ``openssl`` here.
Real client sessions then check authentication (no credentials, a wrong password, a certificate
of another CA: no connection) and the access-control roles (an evaluator reads state but its
commands have no effect, an operator's e-stop stops the robot, a user of no role gets nothing).
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import zenoh
from support import free_endpoint, free_port, start_daemon, stop

from hubotd.api.session import loopback_config
from hubotd.client.connection import get_as_self
from hubotd.config import CONFIG_DIR, ConfigFileError, load_config

# Zenoh sessions here are built by hubotd.api.session.loopback_config: multicast and gossip
# scouting off, 127.0.0.1 endpoints only (the network rule).

REMOTE_TOML = CONFIG_DIR / "hubot-remote.toml"
PROFILE = CONFIG_DIR / "zenoh-remote.json5"
ROBOT = "sec1"
PREFIX = f"hubot/{ROBOT}"
PASSWORDS = {"evaluator": "eval-pw-4711", "operator": "op-pw-0815", "guest": "guest-pw-42"}


# ---------------------------------------------------------------------------- the shipped files


def test_the_remote_config_carries_the_shipped_profile() -> None:
    config = load_config(REMOTE_TOML)
    assert config.zenoh.config_json5 is not None
    assert config.zenoh.config_json5.strip() == PROFILE.read_text(encoding="utf-8").strip()
    profile = zenoh.Config.from_json5(config.zenoh.config_json5)
    acl = json.loads(profile.get_json("access_control"))
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    assert all(rule["permission"] == "allow" for rule in acl["rules"])  # deny beats allow
    assert all(not s.get("interfaces") for s in acl["subjects"])  # no `lo` back door
    assert json.loads(profile.get_json("transport/link/tls/enable_mtls")) is True
    assert any(e.startswith("tls/") for e in config.zenoh.listen)


def test_the_remote_listen_is_refused_without_the_profile(tmp_path: Path) -> None:
    text = REMOTE_TOML.read_text(encoding="utf-8")
    stripped, n = re.subn(r"(?ms)^config_json5 = '''.*?'''$", "", text)
    assert n == 1
    (tmp_path / "bare.toml").write_text(stripped, encoding="utf-8")
    with pytest.raises(ConfigFileError, match="authentication"):
        load_config(tmp_path / "bare.toml")


# ---------------------------------------------------------------------------- certificates


def _openssl(*args: str, cwd: Path) -> None:
    done = subprocess.run(["openssl", *args], cwd=cwd, capture_output=True, text=True)
    assert done.returncode == 0, f"openssl {' '.join(args)}:\n{done.stderr}"


def _ca(d: Path, name: str) -> None:
    _openssl(
        "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "2",
        "-keyout", f"{name}.key", "-out", f"{name}.pem", "-subj", f"/CN=hubot-test-{name}",
        "-addext", "basicConstraints=critical,CA:TRUE",
        "-addext", "keyUsage=critical,keyCertSign,cRLSign",
        cwd=d,
    )  # fmt: skip


def _leaf(d: Path, name: str, cn: str, ca: str, san: str | None = None) -> None:
    _openssl(
        "req", "-newkey", "rsa:2048", "-nodes", "-keyout", f"{name}.key", "-out", f"{name}.csr",
        "-subj", f"/CN={cn}",
        cwd=d,
    )  # fmt: skip
    ext = [
        "basicConstraints=critical,CA:FALSE",
        "keyUsage=critical,digitalSignature,keyEncipherment",
        "extendedKeyUsage=serverAuth,clientAuth",
    ]
    if san:
        ext.append(f"subjectAltName={san}")
    (d / f"{name}.ext").write_text("\n".join(ext) + "\n")
    _openssl(
        "x509", "-req", "-in", f"{name}.csr", "-CA", f"{ca}.pem", "-CAkey", f"{ca}.key",
        "-CAcreateserial", "-days", "2", "-out", f"{name}.pem", "-extfile", f"{name}.ext",
        cwd=d,
    )  # fmt: skip


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """ca.pem, server.pem (IP SAN 127.0.0.1), evaluator/operator.pem; evil.pem (CN operator)
    signed by another CA, evilca.pem."""
    if shutil.which("openssl") is None:
        pytest.skip("openssl is not on PATH: these tests make their CA and certificates with it")
    d = tmp_path_factory.mktemp("certs")
    _ca(d, "ca")
    _ca(d, "evilca")
    _leaf(d, "server", "hubot-sec1", "ca", san="IP:127.0.0.1")
    _leaf(d, "evaluator", "evaluator", "ca")
    _leaf(d, "operator", "operator", "ca")
    _leaf(d, "evil", "operator", "evilca")
    return d


# ---------------------------------------------------------------------------- the daemon


@dataclass
class Robot:
    """Where the secured daemon listens, and the certificates its clients may show."""

    tcp: str
    tls: str
    certs: Path


def _usrpwd(user: str) -> str:
    """The JSON5 block of a client that logs in as ``user`` with its password."""
    return json.dumps(
        {"transport": {"auth": {"usrpwd": {"user": user, "password": PASSWORDS[user]}}}}
    )


def client(
    robot: Robot,
    *,
    tls: bool = False,
    user: str | None = None,
    password: str | None = None,
    cert: str | None = None,
    trust: str = "ca",
) -> zenoh.Session:
    """A client session to the daemon, as a remote user would configure it."""
    extra: dict[str, Any] = {}
    if user is not None:
        pw = PASSWORDS[user] if password is None else password
        extra["transport"] = {"auth": {"usrpwd": {"user": user, "password": pw}}}
    if tls:
        link: dict[str, Any] = {"root_ca_certificate": str(robot.certs / f"{trust}.pem")}
        if cert is not None:
            link["connect_certificate"] = str(robot.certs / f"{cert}.pem")
            link["connect_private_key"] = str(robot.certs / f"{cert}.key")
            link["enable_mtls"] = True
        extra.setdefault("transport", {})["link"] = {"tls": link}
    endpoint = robot.tls if tls else robot.tcp
    config = loopback_config(
        "client", connect=[endpoint], extra_json5=json.dumps(extra) if extra else None
    )
    return zenoh.open(config)


def _remote_config(d: Path, certs: Path, tcp: str, tls: str) -> Path:
    """config/hubot-remote.toml with this test's files and endpoints, nothing else changed."""
    creds = d / "zenoh-credentials.txt"
    creds.write_text("".join(f"{u}:{p}\n" for u, p in PASSWORDS.items()))
    text = REMOTE_TOML.read_text(encoding="utf-8")
    for old, new in {
        '"/etc/hubotd/certs/': f'"{certs}/',
        '"/etc/hubotd/zenoh-credentials.txt"': json.dumps(str(creds)),
    }.items():
        assert old in text, f"{REMOTE_TOML} no longer names {old}"
        text = text.replace(old, new)
    text, n = re.subn(r"(?m)^listen = \[.*\]$", f"listen = {json.dumps([tcp, tls])}", text)
    assert n == 1, f"{REMOTE_TOML}: expected one `listen = [...]` line"
    path = d / "remote.toml"
    path.write_text(text, encoding="utf-8")
    return path


def _secured(d: Path, certs: Path, more_toml: str = "") -> Iterator[Robot]:
    """The secured daemon of config/hubot-remote.toml (and ``more_toml`` after it), up."""
    tcp, tls = free_endpoint(), f"tls/127.0.0.1:{free_port()}"
    config = _remote_config(d, certs, tcp, tls)
    config.write_text(config.read_text(encoding="utf-8") + more_toml, encoding="utf-8")
    # The config's own endpoints; up once an operator session sees the liveliness token.
    daemon = start_daemon(
        d,
        robot_id=ROBOT,
        config=config,
        listen=(),
        endpoint=tcp,
        zenoh_json5=_usrpwd("operator"),
        timeout=30,
    )
    try:
        yield Robot(tcp, tls, certs)
    finally:
        stop(daemon.proc, timeout=10)


@pytest.fixture(scope="module")
def robot(tmp_path_factory: pytest.TempPathFactory, certs: Path) -> Iterator[Robot]:
    yield from _secured(tmp_path_factory.mktemp("remote"), certs)


# ---------------------------------------------------------------------------- observing it


class Watch:
    """The samples of ``state/health`` and ``state/mode`` one session receives, timestamped."""

    def __init__(self, session: zenoh.Session) -> None:
        self.samples: list[tuple[float, str, dict[str, Any]]] = []
        self.cond = threading.Condition()
        self.subs = [
            session.declare_subscriber(f"{PREFIX}/state/{name}", self._on(name))
            for name in ("health", "mode")
        ]

    def _on(self, name: str) -> Callable[[zenoh.Sample], None]:
        def on(sample: zenoh.Sample) -> None:
            with self.cond:
                obj = json.loads(sample.payload.to_bytes())
                self.samples.append((time.monotonic(), name, obj))
                self.cond.notify_all()

        return on

    def health_after(self, t: float, timeout: float = 3.0) -> dict[str, Any] | None:
        """The first health sample received after ``t`` (monotonic), or None."""
        with self.cond:
            self.cond.wait_for(
                lambda: any(ts > t and n == "health" for ts, n, _ in self.samples), timeout
            )
            return next((o for ts, n, o in self.samples if ts > t and n == "health"), None)

    def states(self) -> list[str]:
        with self.cond:
            return [o["state"] for _, _, o in self.samples]

    def close(self) -> None:
        for sub in self.subs:
            sub.undeclare()


def ask(session: zenoh.Session, key: str) -> list[zenoh.Reply]:
    return list(session.get(f"{PREFIX}/{key}", payload=b"{}", timeout=2.0))


def running_state(robot: Robot) -> str:
    """The lifecycle state in the next health sample an operator receives."""
    with client(robot, user="operator") as s:
        watch = Watch(s)
        try:
            health = watch.health_after(time.monotonic())
        finally:
            watch.close()
    assert health is not None, "no state/health within 3 s"
    return str(health["state"])


# ---------------------------------------------------------------------------- authentication


def test_without_credentials_nobody_connects(robot: Robot) -> None:
    with pytest.raises(zenoh.ZError):
        client(robot)  # tcp, no user
    with pytest.raises(zenoh.ZError):
        client(robot, tls=True)  # trusts the CA, shows no certificate, no user
    with pytest.raises(zenoh.ZError):
        client(robot, tls=True, cert="operator")  # a good certificate but no password
    with client(robot, user="operator"):  # the daemon is there: the right credentials work
        pass


def test_a_wrong_password_or_user_cannot_connect(robot: Robot) -> None:
    with pytest.raises(zenoh.ZError):
        client(robot, user="operator", password="op-pw-0816")
    with pytest.raises(zenoh.ZError):
        client(robot, user="evaluator", password=PASSWORDS["operator"])
    with pytest.raises(zenoh.ZError):
        client(robot, user="root", password="op-pw-0815")
    with pytest.raises(zenoh.ZError):
        client(robot, tls=True, user="operator", password="op-pw-0816", cert="operator")


def test_a_certificate_of_another_ca_cannot_connect(robot: Robot) -> None:
    with pytest.raises(zenoh.ZError):  # CN=operator, but signed by the evil CA
        client(robot, tls=True, user="operator", cert="evil")
    with pytest.raises(zenoh.ZError):  # mutual TLS: a certificate is required
        client(robot, tls=True, user="operator")
    with pytest.raises(zenoh.ZError):  # and the client checks the daemon's certificate too
        client(robot, tls=True, user="operator", cert="operator", trust="evilca")
    with client(robot, tls=True, user="operator", cert="operator"):
        pass


# ---------------------------------------------------------------------------- access control


def test_a_user_of_no_role_gets_nothing_even_on_loopback(robot: Robot) -> None:
    # guest has a valid password and arrives on `lo` like every test client: no rule lets it in.
    with client(robot, user="guest") as s:
        watch = Watch(s)
        try:
            assert list(s.liveliness().get(f"{PREFIX}/alive", timeout=0.5)) == []
            assert ask(s, "cmd/estop") == []
            time.sleep(1.5)  # more than a health period
            assert watch.samples == []
        finally:
            watch.close()
    assert running_state(robot) == "running"


EVALUATORS = {
    "tcp password": {"user": "evaluator"},
    "tls certificate": {"tls": True, "user": "evaluator", "cert": "evaluator"},
    # On tls the certificate is the role: the operator's password does not lift it.
    "tls evaluator certificate, operator password": {
        "tls": True,
        "user": "operator",
        "cert": "evaluator",
    },
}


@pytest.mark.parametrize("how", EVALUATORS)
def test_an_evaluator_reads_state_but_cannot_command(robot: Robot, how: str) -> None:
    with client(robot, **EVALUATORS[how]) as s:
        watch = Watch(s)
        try:
            before = watch.health_after(0.0)
            assert before is not None, "an evaluator must read state/health"
            assert before["state"] == "running"
            assert len(list(s.liveliness().get(f"{PREFIX}/alive", timeout=1.0))) == 1
            # Scoring reaches the daemon: its answer (here an error, the score is empty) comes
            # back, so the query went in and the reply out.
            assert len(ask(s, "eval")) == 1
            t = time.monotonic()
            for key in ("cmd/estop", "cmd/mode", "cmd/reset", "cmd/handover", "knowledge/stats"):
                assert ask(s, key) == [], key  # dropped by the daemon's ACL: no reply at all
            after = watch.health_after(t + 0.1)
            assert after is not None and after["state"] == "running"
            assert "estopped" not in watch.states()
        finally:
            watch.close()


OPERATORS = {
    "tcp password": {"user": "operator"},
    "tls certificate": {"tls": True, "user": "operator", "cert": "operator"},
}


@pytest.mark.parametrize("how", OPERATORS)
def test_an_operator_estops_the_robot(robot: Robot, how: str) -> None:
    with client(robot, **OPERATORS[how]) as s:
        watch = Watch(s)
        try:
            assert running_state(robot) == "running"
            t = time.monotonic()
            replies = ask(s, "cmd/estop")
            assert len(replies) == 1 and replies[0].ok is not None, replies
            assert json.loads(replies[0].ok.payload.to_bytes())["ok"] is True
            health = watch.health_after(t + 0.1)
            assert health is not None and health["state"] == "estopped"
            assert len(ask(s, "knowledge/stats")) == 1  # operators may read the knowledge
            replies = ask(s, "cmd/reset")
            assert len(replies) == 1 and replies[0].ok is not None, replies
            health = watch.health_after(time.monotonic() + 0.1)
            assert health is not None and health["state"] == "running"
        finally:
            watch.close()


def test_a_certified_rater_cannot_score_as_someone_else(robot: Robot) -> None:
    """On a mutual-TLS link the rater is the certificate's name: another is refused before the
    score goes anywhere; over a password link the session knows no user, and the name is free."""

    def eval_error(s: zenoh.Session, rater: str, as_self: bool = True) -> str:
        payload = json.dumps({"schema": 1, "trial": 1, "h": 1, "score": 3, "rater": rater})
        if as_self:  # as hubot sends it: with the session's id, by which the daemon finds the link
            replies = get_as_self(s, f"{PREFIX}/eval", payload.encode(), 5.0)
        else:
            replies = list(s.get(f"{PREFIX}/eval", payload=payload.encode(), timeout=5.0))
        assert len(replies) == 1 and replies[0].err is not None
        return str(json.loads(replies[0].err.payload.to_bytes())["error"])

    with client(robot, tls=True, user="evaluator", cert="evaluator") as s:
        error = eval_error(s, "mallory")
        assert "this link is authenticated as 'evaluator'" in error, error
        # Its own name passes this check and meets the next one: no candidate awaits.
        assert "stale" in eval_error(s, "evaluator")
        # Without its source info the daemon cannot tell the link: refused, whatever the name.
        assert "source info" in eval_error(s, "evaluator", as_self=False)
    with client(robot, user="evaluator") as s:
        assert "stale" in eval_error(s, "mallory")


# ---------------------------------------------------------------------------- the ROS 2 face


@pytest.fixture(scope="module")
def ros_robot(tmp_path_factory: pytest.TempPathFactory, certs: Path) -> Iterator[Robot]:
    """The same secured robot with its ROS 2 face on (the daemon the router ROS nodes use)."""
    yield from _secured(tmp_path_factory.mktemp("remote-ros2"), certs, "\n[ros2]\nenabled = true\n")


def _ros2_health(robot: Robot) -> dict[str, Any]:
    with client(robot, user="operator") as s:
        watch = Watch(s)
        try:
            health = watch.health_after(time.monotonic())
        finally:
            watch.close()
    assert health is not None and "ros2" in health
    return dict(health["ros2"])


def test_a_ros_node_without_credentials_gets_nothing_and_drives_nothing(
    ros_robot: Robot,
) -> None:
    # rmw_zenoh's node is a peer that connects to the router: without the dictionary's user
    # and password its link is refused (a peer's session opens anyway, alone), so it reads
    # nothing, sees no graph, and its cmd_vel never reaches the daemon.
    from hubotd.protocol import ros2_msgs as msgs
    from hubotd.protocol.ros2 import Attachment, topic_key

    before = _ros2_health(ros_robot)["cmd_vel"]["accepted"]
    with zenoh.open(loopback_config("peer", connect=[ros_robot.tcp])) as s:
        assert list(s.info.routers_zid()) == [] and list(s.info.peers_zid()) == []
        got: list[zenoh.Sample] = []
        sub = s.declare_subscriber("0/joint_states/**", got.append)
        key = topic_key(0, "/cmd_vel", msgs.TWIST, msgs.type_hash(msgs.TWIST))
        for i in range(10):
            s.put(
                key, msgs.twist_bytes(0.1, 0.0), attachment=Attachment(i + 1, 0, bytes(16)).encode()
            )
            time.sleep(0.1)
        sub.undeclare()
        assert got == []
        assert list(s.liveliness().get("@ros2_lv/**", timeout=1.0)) == []
    assert _ros2_health(ros_robot)["cmd_vel"]["accepted"] == before


def test_on_ros2_an_evaluator_reads_but_cannot_drive_and_an_operator_can(
    ros_robot: Robot,
) -> None:
    from hubotd.protocol import ros2_msgs as msgs
    from hubotd.protocol.ros2 import Attachment, topic_key

    cmd_vel = topic_key(0, "/cmd_vel", msgs.TWIST, msgs.type_hash(msgs.TWIST))
    estop = topic_key(0, "/hubotd/estop", msgs.TRIGGER, msgs.type_hash(msgs.TRIGGER))
    twist = msgs.twist_bytes(0.1, 0.0)
    request = msgs.trigger_request_bytes()

    def attach(seq: int) -> bytes:
        return Attachment(seq, time.time_ns(), bytes(16)).encode()

    before = _ros2_health(ros_robot)["cmd_vel"]["accepted"]
    with client(ros_robot, user="evaluator") as s:
        got: list[zenoh.Sample] = []
        sub = s.declare_subscriber("0/joint_states/**", got.append)
        deadline = time.monotonic() + 10
        while not got and time.monotonic() < deadline:
            time.sleep(0.1)
        sub.undeclare()
        assert got, "an evaluator must read joint_states"
        for i in range(5):
            s.put(cmd_vel, twist, attachment=attach(i + 1))
        assert list(s.get(estop, payload=request, attachment=attach(9), timeout=2.0)) == []
    assert _ros2_health(ros_robot)["cmd_vel"]["accepted"] == before  # dropped by the ACL
    assert running_state(ros_robot) == "running"
    with client(ros_robot, user="operator") as s:
        for i in range(5):
            s.put(cmd_vel, twist, attachment=attach(i + 1))
            time.sleep(0.05)
        replies = list(s.get(estop, payload=request, attachment=attach(9), timeout=3.0))
        assert len(replies) == 1 and replies[0].ok is not None
    assert _ros2_health(ros_robot)["cmd_vel"]["accepted"] > before
    assert running_state(ros_robot) == "estopped"
    with client(ros_robot, user="operator") as s:
        assert ask(s, "cmd/reset")
