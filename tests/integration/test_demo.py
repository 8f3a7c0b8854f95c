"""``hippo demo``, the main job: stand-in child process + service, summary with ground truth."""

from __future__ import annotations

import json

import pytest

from companion.tools.cli import main
from companion.tools.run_command import simulator_counts

pytestmark = pytest.mark.integration


def test_demo_catches_the_ring_and_the_simulator_confirms_it(tmp_path, capsys):
    assert main(["demo", "--run-dir", str(tmp_path), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["phase"] == "CAUGHT"
    assert summary["simulator"]["catches"] >= 1 and summary["simulator"]["contacts"] == 0
    assert (tmp_path / "companion" / "steps.jsonl").stat().st_size > 0
    assert "hippo sitl: stopped" in (tmp_path / "sitl.log").read_text()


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
