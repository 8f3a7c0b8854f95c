"""One service instance per MAVLink link: an ``flock`` on a lock file keyed by the link.

Two companions on one link would both arm and stream offboard setpoints to the same
autopilot. :class:`InstanceLock` takes an exclusive, non-blocking ``fcntl.flock`` on
``<runtime dir>/hippo-link-<key>.lock`` before the service touches anything else (run
directory, detection port, MAVLink). The kernel releases the lock when the process ends,
however it ends (SIGKILL included), so a stale file never blocks the next start; the file is
therefore never deleted (deleting it would let a third process lock a fresh inode while a
second one still holds the old one).

The runtime directory is ``$RUNTIME_DIRECTORY`` (systemd's ``RuntimeDirectory=``; the first
entry if it lists several), else ``$XDG_RUNTIME_DIR``, else ``/tmp``. Manual runs on the
vehicle must share the unit's directory to be excluded by it (README: "On the vehicle").

The key names what two instances cannot share: for ``udpin://HOST:PORT`` and
``tcpin://HOST:PORT`` the local port (any two addresses of one port clash, 0.0.0.0 with
127.0.0.1 included), for ``serial://DEVICE[:BAUD]`` the device, otherwise the whole URL.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import os
import re
from collections.abc import Mapping
from pathlib import Path
from types import TracebackType


class InstanceLocked(RuntimeError):
    """Another process holds the lock of this link; the message names it and the lock file."""


def runtime_directory(env: Mapping[str, str] | None = None) -> Path:
    """Where lock files go: $RUNTIME_DIRECTORY, else $XDG_RUNTIME_DIR, else /tmp."""
    env = os.environ if env is None else env
    for name in ("RUNTIME_DIRECTORY", "XDG_RUNTIME_DIR"):
        value = env.get(name, "").split(":")[0]
        if value:
            return Path(value)
    return Path("/tmp")


def link_key(url: str) -> str:
    """What identifies the link of ``url`` for mutual exclusion (see the module docstring)."""
    scheme, _, rest = url.partition("://")
    if scheme in ("udpin", "tcpin"):
        port = rest.rpartition(":")[2]
        if port.isdigit():
            return f"{scheme}-{int(port)}"
    if scheme == "serial":
        device = rest.split(":")[0]
        return f"serial-{os.path.realpath(device)}"
    return url


def lock_path(url: str, directory: str | Path | None = None) -> Path:
    """The lock file of the link of ``url`` in ``directory`` (default: the runtime directory)."""
    key = link_key(url)
    readable = re.sub(r"[^A-Za-z0-9]+", "-", key).strip("-")[:40]
    digest = hashlib.sha256(key.encode("utf-8")).hexdigest()[:12]
    base = Path(directory) if directory is not None else runtime_directory()
    return base / f"hippo-link-{readable}-{digest}.lock"


class InstanceLock:
    """The exclusive lock of one link. ``with InstanceLock(url): ...`` or acquire/release."""

    def __init__(self, url: str, directory: str | Path | None = None) -> None:
        self.url = url
        self.path = lock_path(url, directory)
        self._fd: int | None = None

    def acquire(self) -> None:
        """Take the lock or raise :class:`InstanceLocked` (nothing else is touched)."""
        if self._fd is not None:
            raise RuntimeError("InstanceLock already acquired")
        flags = os.O_RDWR | os.O_CREAT | os.O_CLOEXEC | os.O_NOFOLLOW
        try:
            fd = os.open(self.path, flags, 0o644)
        except OSError as exc:
            raise InstanceLocked(f"cannot open the instance lock {self.path}: {exc}") from exc
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode("ascii", "replace").strip() or "unknown"
            os.close(fd)
            raise InstanceLocked(
                f"another hippo instance (pid {holder}) already serves link {self.url} "
                f"(lock {self.path})"
            ) from None
        except OSError as exc:
            os.close(fd)
            raise InstanceLocked(f"cannot lock {self.path}: {exc}") from exc
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode("ascii"), 0)
        self._fd = fd

    def release(self) -> None:
        """Give the lock up (idempotent); the file stays (see the module docstring)."""
        if self._fd is not None:
            with contextlib.suppress(OSError):
                os.ftruncate(self._fd, 0)
            os.close(self._fd)  # closing the last descriptor releases the flock
            self._fd = None

    @property
    def held(self) -> bool:
        """Whether this object holds the lock."""
        return self._fd is not None

    def __enter__(self) -> InstanceLock:
        self.acquire()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.release()
