"""The sd_notify protocol, received on a notify socket of the test's own."""

from __future__ import annotations

import os
import socket

import pytest

from companion.runtime.sd_notify import SystemdNotifier


@pytest.fixture
def notify_socket(tmp_path):
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(tmp_path / "notify"))
    sock.settimeout(2.0)
    yield sock, str(tmp_path / "notify")
    sock.close()


def received(sock: socket.socket) -> list[str]:
    out = []
    sock.settimeout(0.0)
    try:
        while True:
            out.append(sock.recv(4096).decode())
    except BlockingIOError:
        return out
    finally:
        sock.settimeout(2.0)


def test_ready_status_stopping_reach_the_socket(notify_socket):
    sock, path = notify_socket
    n = SystemdNotifier(path)
    assert n.enabled
    n.ready("linked")
    assert sock.recv(4096).decode() == "READY=1\nSTATUS=linked"
    n.status("waiting  for\nthe ring")
    n.status("waiting for the ring")  # the same text again: not re-sent
    n.status("tracking")
    n.stopping("stopping: caught")
    n.close()
    assert received(sock) == [
        "STATUS=waiting for the ring",
        "STATUS=tracking",
        "STOPPING=1\nSTATUS=stopping: caught",
    ]


def test_watchdog_pings_at_half_the_interval_from_the_callers_clock(notify_socket):
    sock, path = notify_socket
    now = [100.0]
    n = SystemdNotifier(path, watchdog_usec=2_000_000, clock=lambda: now[0])
    assert n.watchdog_interval == 2.0
    for t in (100.0, 100.5, 100.99, 101.0, 101.2, 102.0):  # every control step calls it
        now[0] = t
        n.watchdog()
    assert received(sock) == ["WATCHDOG=1"] * 3  # at 100.0, 101.0, 102.0
    n.stopping()
    now[0] = 110.0
    n.watchdog()  # shutting down: no more pings after STOPPING=1
    assert received(sock) == ["STOPPING=1"]


def test_environment_decides_socket_and_watchdog(tmp_path, notify_socket):
    _, path = notify_socket
    me = str(os.getpid())
    assert not SystemdNotifier.from_environment({}).enabled
    n = SystemdNotifier.from_environment({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "500000"})
    assert n.enabled and n.watchdog_interval == 0.5
    n = SystemdNotifier.from_environment(
        {"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "500000", "WATCHDOG_PID": me}
    )
    assert n.watchdog_interval == 0.5
    other = SystemdNotifier.from_environment(
        {"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "500000", "WATCHDOG_PID": "1"}
    )
    assert other.watchdog_interval is None  # meant for another process
    assert SystemdNotifier.from_environment({"NOTIFY_SOCKET": path}).watchdog_interval is None


def test_abstract_socket_names():
    name = f"hippo-test-{os.getpid()}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind("\0" + name)
    sock.settimeout(2.0)
    try:
        SystemdNotifier("@" + name).ready()
        assert sock.recv(4096) == b"READY=1"
    finally:
        sock.close()


def test_without_a_socket_nothing_happens_and_a_gone_socket_never_raises(tmp_path, caplog):
    quiet = SystemdNotifier(None, watchdog_usec=1000)
    quiet.ready()
    quiet.watchdog()
    assert not quiet.enabled and quiet.send("READY=1") is False
    gone = SystemdNotifier(str(tmp_path / "nobody-listens"))
    assert gone.send("READY=1") is False
    gone.status("x")
    gone.stopping()
    assert len([r for r in caplog.records if "sd_notify" in r.getMessage()]) == 1
