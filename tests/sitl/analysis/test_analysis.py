"""The thesis analyses run end to end and their tables say what the experiments are about."""

from __future__ import annotations

import csv
import json

import pytest

from companion.tools.cli import main


def table(directory):
    with (directory / "table.csv").open() as fh:
        return list(csv.DictReader(fh))


def check_outputs(directory):
    for name in ("table.md", "table.csv", "summary.json", "figure.png"):
        assert (directory / name).stat().st_size > 0, name
    assert (directory / "figure.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    return json.loads((directory / "summary.json").read_text())


def test_body_rates(tmp_path, capsys):
    assert main(["analyse", "body-rates", "--quick", "--out", str(tmp_path)]) == 0
    summary = check_outputs(tmp_path)
    rows = table(tmp_path)
    assert len(rows) == summary["cases"] == 6
    for row in rows:
        assert 0.0 < float(row["time_constant_s"]) < 2.0
        assert float(row["peak_rate_rad_s"]) > 0.0
    assert "| axis |" in capsys.readouterr().out


def test_open_loop_tracking_suffers_from_model_mismatch(tmp_path):
    assert main(["analyse", "open-loop", "--quick", "--out", str(tmp_path)]) == 0
    summary = check_outputs(tmp_path)
    rows = {r["simulated vehicle"]: r for r in table(tmp_path)}
    nominal = float(rows["nominal"]["rms_error_m"])
    assert summary["nominal_caught"] and nominal < 0.05
    for mismatch in ("damping x1.3", "damping x0.7"):
        assert float(rows[mismatch]["rms_error_m"]) > 2 * nominal


def test_closed_loop_catches_despite_the_mismatch(tmp_path, capsys):
    argv = ["analyse", "closed-loop", "--quick", "--scenarios", "default", "--out", str(tmp_path)]
    assert main(argv) == 0
    progress = capsys.readouterr().err.splitlines()  # one line per case, on stderr
    assert progress[0].startswith("closed-loop: case 1/2 (default, nominal, seed 0): caught")
    assert progress[1].startswith("closed-loop: case 2/2 (default, damping x1.3, seed 0)")
    summary = check_outputs(tmp_path)
    rows = table(tmp_path)
    assert {r["simulated vehicle"] for r in rows} == {"nominal", "damping x1.3"}
    assert summary["success_rate"] == 1.0 and summary["contacts"] == 0


def test_timing_reports_every_stage(tmp_path):
    assert (
        main(["analyse", "timing", "--quick", "--scenario", "obstacles", "--out", str(tmp_path)])
        == 0
    )
    summary = check_outputs(tmp_path)
    stages = [r["stage"] for r in table(tmp_path)]
    assert stages == [
        "sample",
        "generate",
        "walls",
        "inputs",
        "obstacles",
        "generate (fused)",
        "all checks (fused)",
        "planner (numpy)",
        "planner (fused)",
    ]
    assert summary["candidates"] > 1000 and summary["planning_steps"] > 5
    assert all(float(r["median_ms"]) > 0 for r in table(tmp_path))


def test_unknown_option_is_an_error():
    with pytest.raises(SystemExit):
        main(["analyse", "timing", "--bogus"])


def test_a_recorded_run_is_summarised_from_its_log_alone(tmp_path):
    from companion.runtime.step_log import RunLog
    from sitl.simulation.lockstep import run_closed_loop

    result = run_closed_loop("static", seed=2)
    log = RunLog(tmp_path / "run")
    for record in result.records:
        log.step(record)
    log.event("finished", catch_time=result.catch_time, overruns=0)
    log.close()
    out = tmp_path / "report"
    assert main(["analyse", "run", "--log", str(tmp_path / "run"), "--out", str(out)]) == 0
    summary = check_outputs(out)
    assert summary["steps"] == len(result.records) and summary["final_phase"] == "CAUGHT"
    assert summary["planning_steps"] > 10 and summary["plan_median_ms"] > 0
    assert summary["setpoints_from_plan"] > 0


def test_a_directory_without_a_log_is_a_clear_error(tmp_path, capsys):
    assert main(["analyse", "run", "--log", str(tmp_path)]) == 2
    assert "holds no steps.jsonl" in capsys.readouterr().err


def test_detection_reports_accuracy_decode_share_and_nees(tmp_path):
    pytest.importorskip("cv2")  # the vision extra (CI installs it)
    out = tmp_path / "detection"
    assert main(["analyse", "detection", "--quick", "--frames", "2", "--out", str(out)]) == 0
    summary = check_outputs(out)
    rows = table(out)
    assert len(rows) == 8  # 4 distances x 2 angles
    one_metre = [r for r in rows if float(r["distance_m"]) == 1.0]
    assert all(float(r["decoded_share"]) == 1.0 for r in one_metre)
    assert all(float(r["position_error_max_mm"]) < 10.0 for r in one_metre)
    low, high = summary["envelope_nees_band_95"]
    assert 0 < low < 3 < high
