"""The run log keeps every step, even when the process is killed."""

from __future__ import annotations

import enum
import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from companion.runtime.step_log import JsonLinesWriter, RunLog, read_jsonl


class Mode(enum.Enum):
    OFFBOARD = 1


def test_records_are_strict_json_with_arrays_and_nan(tmp_path):
    with JsonLinesWriter(tmp_path / "a.jsonl") as log:
        log.write(
            {
                "q": np.array([1.0, 0, 0, 0]),
                "nan": float("nan"),
                "n": np.int64(3),
                "m": Mode.OFFBOARD,
            }
        )
    text = (tmp_path / "a.jsonl").read_text()
    record = json.loads(text)
    assert record == {"q": [1.0, 0.0, 0.0, 0.0], "nan": None, "n": 3, "m": "OFFBOARD"}
    assert "NaN" not in text


def test_closed_writer_refuses(tmp_path):
    log = JsonLinesWriter(tmp_path / "b.jsonl")
    log.close()
    log.close()  # idempotent
    with pytest.raises(ValueError, match="closed"):
        log.write({"x": 1})


def test_run_log_layout(tmp_path):
    run = RunLog(tmp_path / "run", config_toml="[vehicle]\nmass = 2.31\n")
    run.step({"t": 0.0})
    run.event("armed", ok=True)
    run.close()
    assert (tmp_path / "run" / "config.toml").read_text().startswith("[vehicle]")
    assert read_jsonl(tmp_path / "run" / "steps.jsonl") == [{"t": 0.0}]
    assert read_jsonl(tmp_path / "run" / "events.jsonl")[0]["event"] == "armed"


def test_every_step_survives_sigkill(tmp_path):
    path = tmp_path / "steps.jsonl"
    code = (
        "import sys, time\n"
        "from companion.runtime.step_log import JsonLinesWriter\n"
        f"log = JsonLinesWriter({str(path)!r})\n"
        "i = 0\n"
        "while True:\n"
        "    log.write({'step': i}); i += 1\n"
        "    if i == 50: print('ready', flush=True)\n"
        "    time.sleep(0.001)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
        time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
        if proc.stdout is not None:
            proc.stdout.close()
    steps = [r["step"] for r in read_jsonl(path)]
    assert len(steps) >= 50
    assert steps == list(range(len(steps)))  # no gap, no torn last line
