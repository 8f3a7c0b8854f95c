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

from companion.runtime.step_log import JsonLinesWriter, RunDirectoryError, RunLog, read_jsonl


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
    events = read_jsonl(tmp_path / "run" / "events.jsonl")
    assert [e["event"] for e in events] == ["header", "armed"]
    assert events[1]["ok"] is True


def test_header_names_version_commit_host_and_config(tmp_path):
    import hashlib
    import json
    import socket

    from companion import __version__

    toml = "[vehicle]\nmass = 2.31\n"
    run = RunLog(tmp_path / "run", config_toml=toml)
    run.update_header(px4_boot_time=1234.5)
    run.close()
    header = json.loads((tmp_path / "run" / "header.json").read_text())
    assert header["version"] == __version__ and header["host"] == socket.gethostname()
    assert header["config_sha256"] == hashlib.sha256(toml.encode()).hexdigest()
    assert header["git_commit"] and len(header["git_commit"].split("-")[0]) == 40  # a checkout
    assert header["px4_boot_time"] == 1234.5
    events = read_jsonl(tmp_path / "run" / "events.jsonl")
    assert events[0]["event"] == "header" and events[0]["config_sha256"] == header["config_sha256"]
    assert events[1] == {
        "time": events[1]["time"],
        "event": "header_update",
        "px4_boot_time": 1234.5,
    }


def test_a_used_run_directory_is_refused_and_left_alone(tmp_path):
    run = RunLog(tmp_path / "run")
    run.step({"step": 1})
    run.close()
    before = {p.name: p.read_bytes() for p in (tmp_path / "run").iterdir()}
    with pytest.raises(RunDirectoryError, match="already holds a run"):
        RunLog(tmp_path / "run")
    assert {p.name: p.read_bytes() for p in (tmp_path / "run").iterdir()} == before
    (tmp_path / "file").write_text("x")
    with pytest.raises(RunDirectoryError, match="not a directory"):
        RunLog(tmp_path / "file")
    (tmp_path / "empty").mkdir()
    RunLog(tmp_path / "empty").close()  # an empty one is fine (e.g. pytest's tmp_path)


def test_records_from_several_threads_all_arrive_in_order_per_thread(tmp_path):
    import threading

    run = RunLog(tmp_path / "run")

    def writer(k: int) -> None:
        for i in range(500):
            run.event("e", writer=k, i=i)

    threads = [threading.Thread(target=writer, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    run.close()
    with pytest.raises(ValueError, match="closed"):
        run.step({})
    events = read_jsonl(tmp_path / "run" / "events.jsonl")[1:]
    for k in range(4):
        assert [e["i"] for e in events if e["writer"] == k] == list(range(500))


def test_an_unserialisable_record_is_logged_as_such_not_lost(tmp_path):
    run = RunLog(tmp_path / "run")
    run.step({"step": 1})
    run.step({"bad": object()})
    run.step({"step": 3})
    run.close()
    steps = read_jsonl(tmp_path / "run" / "steps.jsonl")
    assert steps[0] == {"step": 1} and steps[2] == {"step": 3}
    assert "unloggable_record" in steps[1]


def test_the_run_log_loses_at_most_the_last_second_on_sigkill(tmp_path):
    """The writer thread: records reach the OS as they come, so SIGKILL loses only the queue."""
    directory = tmp_path / "run"
    code = (
        "import sys, time\n"
        "from companion.runtime.step_log import RunLog\n"
        f"log = RunLog({str(directory)!r})\n"
        "i = 0\n"
        "while True:\n"
        "    log.step({'step': i, 'time': time.time()}); i += 1\n"
        "    if i == 100: print('ready', flush=True)\n"
        "    time.sleep(0.002)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:  # wait until a few hundred records are on file
            text = (directory / "steps.jsonl").read_text()
            if text.count("\n") >= 300:
                break
            time.sleep(0.01)  # polling interval of the wait, not a synchronisation
        killed_at = time.time()
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
        if proc.stdout is not None:
            proc.stdout.close()
    steps = read_jsonl(directory / "steps.jsonl")
    assert [r["step"] for r in steps] == list(range(len(steps)))  # no gap, no torn line
    assert len(steps) >= 300
    assert killed_at - steps[-1]["time"] < 1.0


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
