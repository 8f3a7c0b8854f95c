"""The stand-in benchmark runs and reports every figure (no speed assertions: tests don't time)."""

from __future__ import annotations

import json

import pytest

from companion.tools.cli import main

pytestmark = pytest.mark.integration


def test_benchmark_prints_all_figures_as_json(capsys):
    assert main(["bench", "stand-in", "--json", "--seconds", "0.3"]) == 0
    figures = json.loads(capsys.readouterr().out)
    figures.pop("benchmark")
    for key in ("numpy", "python", "machine", "processor", "cpu_model"):
        assert figures.pop(key)
    assert set(figures) == {
        "sim_step_us",
        "physics_max_speed",
        "loop_max_speed",
        "ack_rtt_median_ms",
        "ack_rtt_p95_ms",
        "param_rtt_median_ms",
        "cpu_percent_speed1",
    }
    assert all(value > 0 for value in figures.values())
