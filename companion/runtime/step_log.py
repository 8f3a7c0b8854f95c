"""The run log: one JSON object per line per control step, never lost on a crash or SIGTERM.

Every record is written and flushed to the operating system before the next control step, so a
killed process loses nothing that was logged (the OS keeps the data); ``fsync`` runs on close
and every ``fsync_interval`` seconds against power loss. Records are plain JSON: numpy arrays
become lists, non-finite floats become ``null`` (strict JSON, readable by any tool).

A run directory holds ``steps.jsonl`` (the control steps), ``events.jsonl`` (state changes,
errors, counters) and ``config.toml`` (the effective configuration of the run).
"""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path
from types import TracebackType
from typing import IO, Any

import numpy as np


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


class JsonLinesWriter:
    """Append-only JSON Lines file, flushed after every record."""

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
        self._fh.write(json.dumps(_plain(record), separators=(",", ":"), allow_nan=False))
        self._fh.write("\n")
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


class RunLog:
    """The logs of one run in ``directory``: control steps, events and the configuration."""

    def __init__(self, directory: str | Path, config_toml: str | None = None) -> None:
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        if config_toml is not None:
            (self.directory / "config.toml").write_text(config_toml, encoding="utf-8")
        self.steps = JsonLinesWriter(self.directory / "steps.jsonl")
        self.events = JsonLinesWriter(self.directory / "events.jsonl")

    def step(self, record: dict[str, Any]) -> None:
        """Log one control step."""
        self.steps.write(record)

    def event(self, kind: str, **fields: Any) -> None:
        """Log one event (``kind`` plus free fields) with the wall-clock time."""
        self.events.write({"time": time.time(), "event": kind, **fields})

    def close(self) -> None:
        """Close both files (idempotent)."""
        self.steps.close()
        self.events.close()


def read_jsonl(path: str | Path) -> list[dict[str, Any]]:
    """All records of a JSON Lines file (for analysis tools and tests)."""
    with Path(path).open(encoding="utf-8") as fh:
        return [json.loads(line) for line in fh if line.strip()]
