"""The ``hippo`` command line: benchmark output format and error handling."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from companion.tools.cli import main


def test_bench_primitive_json_prints_one_object(capsys):
    assert main(["bench", "primitive", "--n", "300", "--repeats", "2", "--json"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1
    figures = json.loads(out[0])
    assert figures["benchmark"] == "primitive"
    assert figures["batch"] == 300
    for key in ("generate_ns", "generate_free_accel_ns", "generate_mixed_ns"):
        assert figures[key] > 0.0
    assert figures["candidates_per_second"] == pytest.approx(1e9 / figures["generate_ns"])
    assert figures["numpy"]


def test_bench_primitive_text(capsys):
    assert main(["bench", "primitive", "--n", "50", "--repeats", "1"]) == 0
    assert "generate_ns" in capsys.readouterr().out


def test_bad_argument_is_a_clear_error(capsys):
    assert main(["bench", "primitive", "--n", "0"]) == 2
    assert "--n must be >= 1" in capsys.readouterr().err


def test_companion_import_does_not_pull_in_the_simulator():
    code = (
        "import sys, companion.tools.cli, companion.planning.primitive, companion.model.vehicle,"
        " companion.runtime.config;"
        "companion.tools.cli.build_parser();"
        "bad = [m for m in sys.modules if m == 'sitl' or m.startswith('sitl.')];"
        "assert not bad, bad"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_config_show_round_trips_and_check_reports_typos(tmp_path, capsys):
    from companion.runtime.config import CompanionConfig

    assert main(["config", "show"]) == 0
    shown = capsys.readouterr().out
    path = tmp_path / "effective.toml"
    path.write_text(shown)
    assert CompanionConfig.from_toml(path) == CompanionConfig()
    assert main(["config", "check", str(path)]) == 0
    assert "OK" in capsys.readouterr().out

    path.write_text("[environment.tank]\nupper = [2.0, 4.0]\n")
    assert main(["config", "check", str(path)]) == 2
    assert "environment.tank.upper must have 3 elements" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_info:  # argparse: FILE is required
        main(["config", "check"])
    assert exit_info.value.code == 2
    assert "required: FILE" in capsys.readouterr().err


def test_bench_estimator_json(capsys):
    argv = ["bench", "estimator", "--detections", "40", "--flood", "200", "--repeats", "1"]
    assert main([*argv, "--json"]) == 0
    figures = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert figures["benchmark"] == "estimator"
    assert all(v > 0 for k, v in figures.items() if k.endswith("_us"))


def test_a_companion_beside_the_simulator_leaves_it_a_cpu(monkeypatch):
    """hippo demo and bench flood run the stand-in on the same computer: the planner's threads
    leave it one CPU (a 2-core laptop plans on one), and never go below one."""
    import dataclasses

    from companion.planning import planner as planner_module
    from companion.runtime.config import CompanionConfig
    from companion.tools.run_command import beside_simulator

    config = CompanionConfig()
    four = dataclasses.replace(config.planner, threads=4)
    for cpus, threads in ((1, 1), (2, 1), (3, 2), (8, 2)):
        monkeypatch.setattr(planner_module, "usable_cpus", lambda cpus=cpus: cpus)
        assert beside_simulator(config).planner.threads == threads
    monkeypatch.setattr(planner_module, "usable_cpus", lambda: 3)
    assert beside_simulator(dataclasses.replace(config, planner=four)).planner.threads == 2
    assert beside_simulator(config).mission == config.mission  # nothing else changes
