"""``hippo demo``, the main job: stand-in child process + service, summary with ground truth."""

from __future__ import annotations

import json
import sys
import time

import pytest

from companion.runtime.config import CompanionConfig
from companion.runtime.step_log import read_jsonl
from companion.tools import run_command
from companion.tools.cli import main
from companion.tools.run_command import simulator_counts

pytestmark = pytest.mark.integration


def test_demo_catches_the_ring_and_the_simulator_confirms_it(tmp_path, capsys):
    # a real-time run on a shared 2-core machine misses now and then (1 of 18 local runs on
    # 2026-12-17): one that ends aborted (exit 3, the vehicle left safe) runs once more, as
    # in test_two_terminals and test_wheel_install; any other failure fails at once
    for attempt in ("first", "second"):
        run_dir = tmp_path / attempt
        code = main(["demo", "--run-dir", str(run_dir), "--json"])
        output = capsys.readouterr().out
        if code != 3:
            break
    assert code == 0, output[-2000:]
    summary = json.loads(output)  # stdout is exactly one JSON document
    assert summary["phase"] == "CAUGHT"
    assert summary["simulator"]["catches"] >= 1 and summary["simulator"]["contacts"] == 0
    assert (run_dir / "companion" / "steps.jsonl").stat().st_size > 0
    assert "hippo sitl: stopped" in (run_dir / "sitl.log").read_text()


def test_simulator_counts_come_from_the_last_status_line():
    text = (
        "t= 1.00s ... caught=0/0 hits=0 rx=1\nhippo sitl: stopped; t= 5.5s caught=1/2 hits=3 rx=9\n"
    )
    assert simulator_counts(text) == {"catches": 1, "ring_passes": 2, "contacts": 3}
    assert simulator_counts("no status") is None


def test_a_used_run_directory_is_refused_before_anything_starts(tmp_path, capsys):
    (tmp_path / "sitl.log").write_text("an earlier run\n")
    assert main(["demo", "--run-dir", str(tmp_path)]) == 2
    assert "already holds a run" in capsys.readouterr().err
    assert (tmp_path / "sitl.log").read_text() == "an earlier run\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sitl.log"]


def test_a_dying_stand_in_is_reported_with_its_own_error(tmp_path, capsys, monkeypatch):
    # the child fails the way a broken install does; the demo must say so (not "no autopilot")
    failing = (
        "import sys; print('hippo: error: parameter file not found: /x/hippocampus.params', "
        "file=sys.stderr); sys.exit(2)"
    )
    monkeypatch.setattr(
        run_command, "stand_in_command", lambda *args, **kwargs: [sys.executable, "-c", failing]
    )
    config = tmp_path / "slow-link.toml"
    config.write_text("[link]\nconnect_timeout = 120.0\n")  # the service alone would wait 2 min
    started = time.monotonic()
    code = main(["demo", "-q", "--config", str(config), "--run-dir", str(tmp_path / "run")])
    assert code == 1
    assert time.monotonic() - started < 60.0  # watched, not waited out
    err = capsys.readouterr().err
    assert "stand-in (hippo sitl) exited with status 2" in err
    assert "parameter file not found: /x/hippocampus.params" in err
    events = [e["event"] for e in read_jsonl(tmp_path / "run" / "companion" / "events.jsonl")]
    assert events[-1] == "finished"  # the service still closed its log


def test_the_human_summary_has_units_and_the_next_step():
    figures = {
        "phase": "CAUGHT",
        "reason": "nose passed through the ring",
        "steps": 200,
        "catch_time": 4.2,
        "overruns": 1,
        "run_directory": "runs/x/companion",
        "plan_time_median_ms": 6.5,
        "plan_time_max_ms": 12.0,
        "detections": {"accepted": 60, "stamp_too_old": 0},
        "estimator": {"accepted": 58},
    }
    text = run_command.format_summary(
        figures, CompanionConfig(), {"catches": 1, "ring_passes": 1, "contacts": 0}
    )
    assert "4.20 s" in text and "200 at 50 Hz" in text and "control period 20 ms" in text
    assert "median 6.5 ms" in text and "overruns" in text and "started late" in text
    assert "stamp_too_old" not in text  # zero counters are left out
    assert text.splitlines()[-1] == "plot: hippo analyse run --log runs/x/companion"


def test_status_line_of_a_running_mission(tmp_path):
    steps = tmp_path / "steps.jsonl"
    assert "no control step yet" in run_command.status_line(run_command._last_record(steps), 1.0)
    steps.write_text(
        json.dumps(
            {
                "step": 7,
                "position": [1, 2, 0.5],
                "track": "CONFIRMED",
                "source": "plan",
                "plan": {"calculation_duration": 0.0071},
            }
        )
        + "\n"
        + '{"step": 8, "posi'  # a line being written
    )
    line = run_command.status_line(run_command._last_record(steps), 3.0)
    assert "step     7" in line and "CONFIRMED" in line and "(1.00, 2.00, 0.50) m" in line
    assert "plan  7.1 ms" in line
