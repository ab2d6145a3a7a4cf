"""app.notify against a real unix datagram socket, as systemd would listen on it."""

from __future__ import annotations

import os
import socket
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from app.notify import NotifyError, SystemdNotifier


@pytest.fixture
def notify_socket(tmp_path: Path) -> Iterator[tuple[socket.socket, str]]:
    path = tmp_path / "notify.sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    sock.settimeout(5.0)
    yield sock, str(path)
    sock.close()


def _recv(sock: socket.socket) -> str:
    return sock.recv(4096).decode()


def _pending(sock: socket.socket) -> list[str]:
    sock.setblocking(False)
    out = []
    try:
        while True:
            out.append(sock.recv(4096).decode())
    except BlockingIOError:
        pass
    finally:
        sock.settimeout(5.0)
    return out


def test_messages_arrive_on_a_path_socket(notify_socket: tuple[socket.socket, str]) -> None:
    sock, path = notify_socket
    n = SystemdNotifier.from_env({"NOTIFY_SOCKET": path})
    assert n.enabled
    assert n.ready("camera, model and link up")
    assert _recv(sock) == "READY=1\nSTATUS=camera, model and link up"
    assert n.status("following\nengaged")
    assert _recv(sock) == "STATUS=following engaged"
    assert n.watchdog()
    assert _recv(sock) == "WATCHDOG=1"
    assert n.stopping("SIGTERM")
    assert _recv(sock) == "STOPPING=1\nSTATUS=SIGTERM"
    assert n.reloading(monotonic_usec=123)
    assert _recv(sock) == "RELOADING=1\nMONOTONIC_USEC=123"
    n.close()


def test_ready_is_sent_once(notify_socket: tuple[socket.socket, str]) -> None:
    sock, path = notify_socket
    n = SystemdNotifier(path)
    n.ready()
    n.ready()
    n.ready("again")
    assert _pending(sock) == ["READY=1", "STATUS=again"]


def test_abstract_socket() -> None:
    name = f"tu3-test-{uuid.uuid4().hex}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind("\0" + name)
    sock.settimeout(5.0)
    try:
        n = SystemdNotifier.from_env({"NOTIFY_SOCKET": "@" + name})
        assert n.watchdog()
        assert _recv(sock) == "WATCHDOG=1"
    finally:
        sock.close()


def test_no_socket_is_a_no_op() -> None:
    n = SystemdNotifier.from_env({})
    assert not n.enabled
    assert not n.ready()
    assert not n.watchdog()
    assert n.watchdog_interval() is None


def test_watchdog_interval_is_half_of_watchdog_usec(notify_socket: tuple[socket.socket, str]) -> None:
    _, path = notify_socket
    env = {"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "5000000"}
    assert SystemdNotifier.from_env(env).watchdog_interval() == pytest.approx(2.5)
    mine = SystemdNotifier.from_env({**env, "WATCHDOG_PID": str(os.getpid())})
    assert mine.watchdog_interval() == pytest.approx(2.5)
    other = SystemdNotifier.from_env({**env, "WATCHDOG_PID": str(os.getpid() + 1)})
    assert other.watchdog_interval() is None


@pytest.mark.parametrize(
    ("env", "names"),
    [
        ({"NOTIFY_SOCKET": "/x", "WATCHDOG_USEC": "soon"}, "WATCHDOG_USEC"),
        ({"NOTIFY_SOCKET": "/x", "WATCHDOG_USEC": "0"}, "WATCHDOG_USEC"),
        ({"NOTIFY_SOCKET": "/x", "WATCHDOG_USEC": "10", "WATCHDOG_PID": "me"}, "WATCHDOG_PID"),
        ({"NOTIFY_SOCKET": "relative.sock"}, "NOTIFY_SOCKET"),
    ],
)
def test_malformed_environment_names_the_variable(env: dict[str, str], names: str) -> None:
    with pytest.raises(NotifyError, match=names):
        SystemdNotifier.from_env(env)


def test_missing_listener_is_logged_not_raised(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    n = SystemdNotifier(str(tmp_path / "nobody.sock"))
    assert not n.watchdog()
    assert "sd_notify" in caplog.text
