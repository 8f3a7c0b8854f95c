"""``hippo bench detect`` reports its figures (speed is measured there, not asserted here)."""

from __future__ import annotations

import json

import pytest

from companion.tools.cli import main

pytest.importorskip("cv2")  # the vision extra (CI installs it)


def test_bench_detect_runs_hippo_detects_loop_on_rendered_frames(capsys):
    assert main(["bench", "detect", "--frames", "8", "--json"]) == 0
    figures = json.loads(capsys.readouterr().out)
    assert figures["benchmark"] == "detect" and figures["frames"] == 8
    assert figures["frame_size"] == "640x480" and figures["with_pose"] == figures["sent"] >= 6
    assert figures["frames_per_second"] > 0 and figures["latency_median_ms"] > 0
    assert figures["cpu"]


def test_bench_detect_rejects_no_frames(capsys):
    assert main(["bench", "detect", "--frames", "0"]) == 2
    assert "--frames must be >= 1" in capsys.readouterr().err
