"""The output of an analysis: a table (Markdown and CSV), a summary and a figure."""

from __future__ import annotations

import csv
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO


class Progress:
    """One line per finished case on stderr: ``NAME: case k/N (label): result, elapsed``."""

    def __init__(self, name: str, total: int, enabled: bool = True, out: TextIO | None = None):
        self.name, self.total, self.enabled = name, total, enabled
        self.out = out
        self.done = 0
        self._start = time.monotonic()

    def case(self, label: str, result: str = "done") -> None:
        """Report one finished case."""
        self.done += 1
        if self.enabled:
            elapsed = time.monotonic() - self._start
            print(
                f"{self.name}: case {self.done}/{self.total} ({label}): {result} [{elapsed:.1f} s]",
                file=self.out or sys.stderr,
                flush=True,
            )


def progress_for(name: str, total: int, args: Any) -> Progress:
    """A :class:`Progress` for an analysis run with ``args`` (``-q`` silences it)."""
    return Progress(name, total, enabled=getattr(args, "verbosity", 0) >= 0)


@dataclass
class Report:
    """Rows of one table plus scalar summary figures; ``figure`` draws onto a matplotlib figure."""

    title: str
    rows: list[dict[str, Any]]
    summary: dict[str, Any] = field(default_factory=dict)
    figure: Any = None
    """Callable ``draw(fig) -> None`` or None."""
    tables: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    """Further tables, each written as ``NAME.csv`` beside ``table.csv``."""
    figsize: tuple[float, float] = (11.0, 7.0)
    """Size of the figure [in]."""

    def markdown(self) -> str:
        """The table as GitHub Markdown."""
        if not self.rows:
            return f"# {self.title}\n\n(no rows)\n"
        keys = list(self.rows[0])
        lines = [f"# {self.title}", "", "| " + " | ".join(keys) + " |"]
        lines.append("|" + "|".join("---" for _ in keys) + "|")
        for row in self.rows:
            lines.append("| " + " | ".join(_fmt(row.get(k)) for k in keys) + " |")
        return "\n".join(lines) + "\n"

    def write(self, directory: str | Path) -> list[Path]:
        """Write table.md, table.csv, summary.json and (if any) figure.png; returns the paths."""
        out = Path(directory)
        out.mkdir(parents=True, exist_ok=True)
        paths = [out / "table.md", out / "table.csv", out / "summary.json"]
        paths[0].write_text(self.markdown(), encoding="utf-8")
        _write_csv(paths[1], self.rows)
        for name, rows in self.tables.items():
            paths.append(out / f"{name}.csv")
            _write_csv(paths[-1], rows)
        paths[2].write_text(
            json.dumps(_plain({"title": self.title, **self.summary}), indent=2, sort_keys=True),
            encoding="utf-8",
        )
        if self.figure is not None:
            import matplotlib

            matplotlib.use("Agg")
            import matplotlib.pyplot as plt

            fig = plt.figure(figsize=self.figsize, dpi=100)
            self.figure(fig)
            fig.suptitle(self.title)
            fig.tight_layout()
            path = out / "figure.png"
            fig.savefig(path)
            plt.close(fig)
            paths.append(path)
        return paths


def _write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    with path.open("w", newline="", encoding="utf-8") as fh:
        if rows:
            writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        if math.isnan(value):
            return "–"
        return f"{value:.4g}"
    return "–" if value is None else str(value)


def _plain(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value
