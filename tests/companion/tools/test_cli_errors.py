"""Every failure a user can cause is one line on stderr with the documented exit status."""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

import pytest

from companion.tools.cli import main

ROOT = Path(__file__).resolve().parents[3]


def _one_error_line(err: str) -> str:
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("hippo: error: ") and "Traceback" not in err
    return lines[0]


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ('[link]\nurl = "bogus://x"\n', "link.url: unknown scheme 'bogus://'"),
        ("[link\nurl = 1\n", "invalid TOML"),
        ("[[environment.spheres]]\nradius = -0.1\n", "environment.spheres[0].radius must be"),
        (
            "[[environment.spheres]]\ncenter = [1.0, 1.0, 0.5]\nradius = 0.1\n"
            "[[environment.spheres]]\nradius = 0.0\n",
            "environment.spheres[1].radius must be",
        ),
        ("[environment.tank]\nlower = [0.0, 0.0, 2.0]\n", "environment.tank.lower"),
    ],
)
def test_bad_configuration_files(tmp_path, capsys, text, expected):
    path = tmp_path / "c.toml"
    path.write_text(text, encoding="utf-8")
    assert main(["config", "check", str(path)]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert expected in line
    assert line.count(str(path)) == 1  # the file is named, once


def test_non_utf8_file_is_named(tmp_path, capsys):
    path = tmp_path / "latin1.toml"
    path.write_bytes('[service]\nrun_directory = "läufe"\n'.encode("latin-1"))
    assert main(["config", "check", str(path)]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert str(path) in line and "not UTF-8" in line


def test_config_path_that_is_a_directory(tmp_path, capsys):
    assert main(["config", "check", str(tmp_path)]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert str(tmp_path) in line and "is a directory" in line


def test_missing_config_and_scenario_files_say_which(tmp_path, capsys):
    assert main(["config", "check", str(tmp_path / "nope.toml")]) == 2
    assert "config file not found" in _one_error_line(capsys.readouterr().err)
    from sitl.simulation.scenario import load_scenario

    with pytest.raises(ValueError, match=r"scenario file not found: .*nope\.toml"):
        load_scenario(tmp_path / "nope.toml")


def test_run_directory_that_cannot_be_created(tmp_path, capsys):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    code = main(["run", "-q", "--run-dir", str(blocker / "run"), "--detections", "127.0.0.1:0"])
    assert code == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "cannot create the run directory" in line and str(blocker) in line


def test_detection_port_in_use(tmp_path, capsys):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        argv = ["run", "-q", "--run-dir", str(tmp_path), "--detections", f"127.0.0.1:{port}"]
        assert main(argv) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert f"127.0.0.1:{port}" in line and "in use" in line


def test_missing_scenario_in_demo_is_one_line(tmp_path, capsys):
    code = main(
        ["demo", "-q", "--scenario", str(tmp_path / "nope.toml"), "--run-dir", str(tmp_path)]
    )
    assert code == 2
    assert "scenario file not found" in _one_error_line(capsys.readouterr().err)


COMMANDS = [
    ["run"],
    ["demo"],
    ["sitl"],
    ["config"],
    ["config", "check"],
    ["config", "show"],
    ["params"],
    ["params", "apply"],
    ["params", "check"],
    ["deploy"],
    ["bench"],
    ["analyse"],
]


@pytest.mark.parametrize("command", COMMANDS, ids=" ".join)
def test_every_help_has_a_description_exit_codes_and_the_verbosity_flags(command, capsys):
    with pytest.raises(SystemExit) as info:
        main([*command, "--help"])
    assert info.value.code == 0
    text = capsys.readouterr().out
    description = text.split("\n\n")[1]  # the paragraph after the usage
    assert not description.startswith(("positional arguments", "options")), "no description"
    assert "exit status:" in text and "  0  " in text
    assert "-v, --verbose" in text and "-q, --quiet" in text
    assert "--log-level" not in text


@pytest.mark.parametrize(
    ("command", "default"),
    [
        (["sitl"], "udp://127.0.0.1:5005"),
        (["sitl"], "udpout://127.0.0.1:14540"),
        (["params", "check"], "udpin://127.0.0.1:14540"),
        (["demo"], "(default: default)"),
    ],
)
def test_defaults_are_shown(command, default, capsys):
    with pytest.raises(SystemExit):
        main([*command, "--help"])
    assert default in " ".join(capsys.readouterr().out.split())


def test_benchmark_and_analysis_help_show_the_flags_too(capsys):
    for argv in (["bench", "primitive", "--help"], ["analyse", "run", "--help"]):
        with pytest.raises(SystemExit) as info:
            main(argv)
        assert info.value.code == 0
        text = capsys.readouterr().out
        assert "-q, --quiet" in text and "exit status:" in text


def test_deploy_prints_the_shipped_files(capsys):
    assert main(["deploy", "unit"]) == 0
    assert "ExecStart=" in capsys.readouterr().out
    assert main(["deploy", "config"]) == 0
    shipped = (ROOT / "companion" / "deploy" / "companion.toml").read_text(encoding="utf-8")
    assert capsys.readouterr().out == shipped


def test_a_laptop_command_without_its_extra_names_the_extra():
    code = (
        "import sys; sys.modules['pymavlink'] = None\n"
        "from companion.tools.cli import main\n"
        "sys.exit(main(['sitl', '-q', '--duration', '1']))\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 2
    assert "pip install 'hippo-agile[sitl]'" in _one_error_line(done.stderr)
