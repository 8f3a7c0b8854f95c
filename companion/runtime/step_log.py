"""The run log: one JSON object per line per control step, written off the control loop.

A run directory holds ``header.json`` (what ran where: software version, git commit, host,
hash of the configuration, and once linked ``px4_boot_time``: PX4's boot on the wall clock,
so that wall time = PX4 time + ``px4_boot_time``, which lines the log up with PX4's ULog),
``steps.jsonl`` (the control steps, each with PX4's timestamp ``px4_time``),
``events.jsonl`` (state changes, errors, counters; its first record is the header) and
``config.toml`` (the effective configuration). Every run gets a directory of its own:
:class:`RunLog` refuses an existing non-empty one (:class:`RunDirectoryError`).

Writing never blocks the caller: :meth:`RunLog.step` and :meth:`RunLog.event` put the record
on a queue (any thread may call them: the watchdog logs from its own); a writer thread
serialises it, appends whole lines with one ``write`` system call per batch as soon as the
records arrive (so a SIGKILL loses at most what was still queued — milliseconds), and
``fsync``s every ``fsync_interval`` seconds (so power loss loses at most that much; an SD card
that stalls for tens of ms in fsync stalls only the writer). :meth:`RunLog.close` drains the
queue, fsyncs and joins the writer: a SIGTERM'd service loses nothing. Records are plain
JSON: numpy arrays become lists, non-finite floats ``null``. A record handed over must not
be mutated afterwards (the writer serialises it later).
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import platform
import queue
import socket
import subprocess
import threading
import time
from pathlib import Path
from types import TracebackType
from typing import IO, Any

import numpy as np

log = logging.getLogger(__name__)


class RunDirectoryError(ValueError):
    """The run directory cannot be used (exists and is not empty, or is not a directory)."""


def _plain(value: Any) -> Any:
    """JSON-ready copy of ``value``: arrays → lists, NaN/inf → None, enums → names."""
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, np.generic):
        return _plain(value.item())
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if hasattr(value, "name") and hasattr(value, "value"):  # Enum
        return value.name
    return value


def _line(record: dict[str, Any]) -> str:
    return json.dumps(_plain(record), separators=(",", ":"), allow_nan=False) + "\n"


class JsonLinesWriter:
    """Append-only JSON Lines file written synchronously, each record flushed to the OS.

    For small tools and tests; the service's :class:`RunLog` writes from its own thread.
    """

    def __init__(self, path: str | Path, fsync_interval: float = 1.0) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh: IO[str] | None = self.path.open("a", encoding="utf-8")
        self._fsync_interval = fsync_interval
        self._last_sync = time.monotonic()
        self.records = 0

    def write(self, record: dict[str, Any]) -> None:
        """Append one record and flush it to the OS."""
        if self._fh is None:
            raise ValueError(f"{self.path} is closed")
        self._fh.write(_line(record))
        self._fh.flush()
        self.records += 1
        now = time.monotonic()
        if now - self._last_sync >= self._fsync_interval:
            os.fsync(self._fh.fileno())
            self._last_sync = now

    def close(self) -> None:
        """Flush, fsync and close (idempotent)."""
        if self._fh is not None:
            self._fh.flush()
            os.fsync(self._fh.fileno())
            self._fh.close()
            self._fh = None

    def __enter__(self) -> JsonLinesWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def git_commit(start: Path | None = None) -> str | None:
    """The git commit the code runs from (with ``-dirty``), or None outside a checkout."""
    where = start or Path(__file__).resolve().parent
    try:
        done = subprocess.run(
            [
                "git",
                "-C",
                str(where),
                "describe",
                "--always",
                "--dirty",
                "--abbrev=40",
                "--exclude=*",
            ],
            capture_output=True,
            text=True,
            timeout=5,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    commit = done.stdout.strip()
    return commit if done.returncode == 0 and commit else None


def run_header(config_toml: str | None) -> dict[str, Any]:
    """What identifies a run: versions, commit, host, process, configuration hash."""
    from companion import __version__

    try:
        from importlib.metadata import version

        mavsdk_version: str | None = version("mavsdk")
    except Exception:
        mavsdk_version = None
    return {
        "version": __version__,
        "git_commit": git_commit(),
        "host": socket.gethostname(),
        "pid": os.getpid(),
        "python": platform.python_version(),
        "mavsdk": mavsdk_version,
        "start_time": time.time(),
        "config_sha256": (
            hashlib.sha256(config_toml.encode("utf-8")).hexdigest()
            if config_toml is not None
            else None
        ),
        "px4_boot_time": None,
    }


_CLOSE = object()


class _File:
    def __init__(self, path: Path) -> None:
        self.path = path
        self.fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND | os.O_CLOEXEC, 0o644)
        self.records = 0

    def append(self, lines: list[str]) -> None:
        data = "".join(lines).encode("utf-8")
        view = memoryview(data)
        while view:  # O_APPEND: one write normally takes it all; loop for the rare short write
            written = os.write(self.fd, view)
            view = view[written:]
        self.records += len(lines)


class RunLog:
    """The logs of one run in ``directory`` (created; refused if it exists non-empty)."""

    def __init__(
        self,
        directory: str | Path,
        config_toml: str | None = None,
        fsync_interval: float = 1.0,
        header: dict[str, Any] | None = None,
    ) -> None:
        self.directory = Path(directory)
        if self.directory.exists():
            if not self.directory.is_dir():
                raise RunDirectoryError(f"run directory {self.directory} is not a directory")
            if any(self.directory.iterdir()):
                raise RunDirectoryError(
                    f"run directory {self.directory} already holds a run (not empty); "
                    "choose a new --run-dir or leave it out for a fresh one"
                )
        self.directory.mkdir(parents=True, exist_ok=True)
        if config_toml is not None:
            (self.directory / "config.toml").write_text(config_toml, encoding="utf-8")
        self.header = dict(header if header is not None else run_header(config_toml))
        self._write_header()
        self._fsync_interval = fsync_interval
        self._files = {
            "steps": _File(self.directory / "steps.jsonl"),
            "events": _File(self.directory / "events.jsonl"),
        }
        self._queue: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._closed = False
        self._error: BaseException | None = None
        self._writer = threading.Thread(target=self._run, name="run-log-writer", daemon=True)
        self._writer.start()
        self.event("header", **self.header)

    # ---- callers (any thread) ----
    def step(self, record: dict[str, Any]) -> None:
        """Log one control step (queued; returns at once)."""
        self._put("steps", record)

    def event(self, kind: str, **fields: Any) -> None:
        """Log one event (``kind`` plus free fields) with the wall-clock time (queued)."""
        self._put("events", {"time": time.time(), "event": kind, **fields})

    def update_header(self, **fields: Any) -> None:
        """Add fields to ``header.json`` (rewritten atomically) and log them as an event."""
        self.header.update(fields)
        self._write_header()
        self.event("header_update", **fields)

    def close(self) -> None:
        """Write everything queued, fsync, close the files (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._queue.put(_CLOSE)
        self._writer.join()
        for f in self._files.values():
            os.fsync(f.fd)
            os.close(f.fd)
        if self._error is not None:
            raise RuntimeError(f"run log writer failed: {self._error!r}") from self._error

    @property
    def records(self) -> dict[str, int]:
        """Records written so far per file (``steps``, ``events``)."""
        return {name: f.records for name, f in self._files.items()}

    def _put(self, name: str, record: dict[str, Any]) -> None:
        if self._closed:
            raise ValueError(f"run log {self.directory} is closed")
        self._queue.put((name, record))

    def _write_header(self) -> None:
        path = self.directory / "header.json"
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(_plain(self.header), indent=1) + "\n", encoding="utf-8")
        os.replace(tmp, path)

    # ---- the writer thread ----
    def _run(self) -> None:
        last_sync = time.monotonic()
        dirty = False
        closing = False
        while not closing:
            timeout = max(0.0, last_sync + self._fsync_interval - time.monotonic())
            try:
                items = [self._queue.get(timeout=timeout if dirty else None)]
            except queue.Empty:
                items = []
            while True:  # take whatever else is queued: one write per file per batch
                try:
                    items.append(self._queue.get_nowait())
                except queue.Empty:
                    break
            batches: dict[str, list[str]] = {}
            for item in items:
                if item is _CLOSE:
                    closing = True
                    continue
                name, record = item
                try:
                    batches.setdefault(name, []).append(_line(record))
                except (TypeError, ValueError) as exc:  # a record JSON cannot hold: say so
                    batches.setdefault(name, []).append(
                        _line({"unloggable_record": repr(exc)[:200]})
                    )
            try:
                for name, lines in batches.items():
                    self._files[name].append(lines)
                    dirty = True
                if dirty and (closing or time.monotonic() - last_sync >= self._fsync_interval):
                    for f in self._files.values():
                        os.fsync(f.fd)
                    last_sync = time.monotonic()
                    dirty = False
            except OSError as exc:  # disk full, card gone: report at close, keep draining
                if self._error is None:
                    self._error = exc
                    log.error("run log: %s", exc)


def read_jsonl(path: str | Path) -> list[dict[str, Any]]:
    """All records of a JSON Lines file (for analysis tools and tests)."""
    with Path(path).open(encoding="utf-8") as fh:
        return [json.loads(line) for line in fh if line.strip()]
