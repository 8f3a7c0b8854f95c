"""``hippo bench sitl`` reports its figures (speed is measured there, not asserted here)."""

from __future__ import annotations

import json

from companion.tools.cli import main


def test_bench_sitl_prints_speed_and_step_responses(capsys):
    assert main(["bench", "sitl", "--duration", "1", "--json"]) == 0
    figures = json.loads(capsys.readouterr().out)
    assert figures["benchmark"] == "sitl" and figures["simulated_s"] == 1.0
    assert figures["real_time_factor"] > 0 and figures["physics_step_us"] > 0
    for case in ("pitch90_thrust0", "pitch90_thrust0.3", "yaw170_thrust0", "yaw170_thrust0.3"):
        assert 0 < figures[f"{case}_time_constant_s"] < 4.0  # the step is taken within 4 s
        assert figures[f"{case}_residual_deg"] < 10.0


def test_bench_sitl_rejects_a_bad_duration(capsys):
    assert main(["bench", "sitl", "--duration", "0"]) == 2
    assert "--duration must be > 0" in capsys.readouterr().err
