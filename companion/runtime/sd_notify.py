"""systemd's service notification protocol (``sd_notify(3)``): READY, WATCHDOG, STATUS, STOPPING.

The protocol is one AF_UNIX datagram of newline-separated ``KEY=VALUE`` lines sent to the
socket named by ``$NOTIFY_SOCKET`` (a filesystem path, or ``@name`` for the abstract
namespace). It is implemented here in a few lines instead of pulling in a library: the
``systemd`` Python binding needs libsystemd's headers and a compiler to install, and the
pure-Python packages on PyPI add a dependency (and a supply-chain risk on the vehicle) for
what is one ``sendto``.

``$WATCHDOG_USEC`` (honoured only when ``$WATCHDOG_PID`` is unset or names this process)
is the unit's ``WatchdogSec``; :meth:`SystemdNotifier.watchdog` pings at most once per half
of it, so that callers can call it every control step. Without ``$NOTIFY_SOCKET`` (not run
by systemd, or ``Type=`` not ``notify``) every call is a no-op. Sending never raises: a
failure is logged once and the service goes on (the vehicle must not stop because the
service manager went away).
"""

from __future__ import annotations

import logging
import os
import socket
import time
from collections.abc import Callable, Mapping

log = logging.getLogger(__name__)


class SystemdNotifier:
    """Sends notifications to ``address`` (None: disabled). Not thread-safe; use one thread."""

    def __init__(
        self,
        address: str | None,
        watchdog_usec: int | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.address = address or None
        self.watchdog_interval = (
            watchdog_usec / 1e6 if watchdog_usec is not None and watchdog_usec > 0 else None
        )
        """systemd's watchdog timeout [s], or None when the unit has no WatchdogSec."""
        self._clock = clock
        self._last_ping = -float("inf")
        self._status: str | None = None
        self._failed = False
        self._stopping = False
        self._sock: socket.socket | None = None
        if self.address is not None:
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._sock.setblocking(False)

    @classmethod
    def from_environment(cls, env: Mapping[str, str] | None = None) -> SystemdNotifier:
        """The notifier systemd asked for through the environment (disabled if none)."""
        env = os.environ if env is None else env
        usec: int | None = None
        pid = env.get("WATCHDOG_PID")
        if env.get("WATCHDOG_USEC", "").isdigit() and (pid is None or pid == str(os.getpid())):
            usec = int(env["WATCHDOG_USEC"])
        return cls(env.get("NOTIFY_SOCKET"), usec)

    @property
    def enabled(self) -> bool:
        """Whether notifications go anywhere."""
        return self._sock is not None

    def send(self, *lines: str) -> bool:
        """Send one notification of ``KEY=VALUE`` lines; False if it could not be sent."""
        if self._sock is None or self.address is None:
            return False
        target = "\0" + self.address[1:] if self.address.startswith("@") else self.address
        try:
            self._sock.sendto("\n".join(lines).encode("utf-8"), target)
        except OSError as exc:
            if not self._failed:
                self._failed = True
                log.warning("sd_notify to %s failed: %s (further failures not logged)", target, exc)
            return False
        return True

    def ready(self, status: str | None = None) -> None:
        """READY=1: start-up is complete (with an optional STATUS)."""
        lines = ["READY=1"]
        if status is not None:
            lines.append(f"STATUS={status}")
            self._status = status
        self.send(*lines)

    def status(self, text: str) -> None:
        """STATUS=text (shown by ``systemctl status``); repeated texts are sent only once."""
        text = " ".join(text.split())  # one line
        if text != self._status:
            self._status = text
            self.send(f"STATUS={text}")

    def watchdog(self) -> None:
        """WATCHDOG=1, at most once per half of the watchdog timeout (no-op without one, and
        after STOPPING=1: the stop is then bounded by the unit's TimeoutStopSec)."""
        if self.watchdog_interval is None or self._sock is None or self._stopping:
            return
        now = self._clock()
        if now - self._last_ping >= 0.5 * self.watchdog_interval:
            self._last_ping = now
            self.send("WATCHDOG=1")

    def stopping(self, status: str | None = None) -> None:
        """STOPPING=1: the service is shutting down."""
        self._stopping = True
        lines = ["STOPPING=1"]
        if status is not None:
            lines.append(f"STATUS={status}")
        self.send(*lines)

    def close(self) -> None:
        """Close the socket (idempotent)."""
        if self._sock is not None:
            self._sock.close()
            self._sock = None
