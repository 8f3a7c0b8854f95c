"""The systemd units, the service user and the vehicle configuration in companion/deploy.

``systemd-analyze verify`` and ``security`` run when the tool is installed (skipped
otherwise: CI does not depend on systemd). ``verify`` checks that ExecStart is executable,
so it runs on a copy whose ExecStart points into this environment's venv; nothing else of the
unit is changed.
"""

from __future__ import annotations

import configparser
import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from companion.runtime.config import load_config
from companion.tools.cli import build_parser

DEPLOY = Path(__file__).resolve().parents[2] / "companion" / "deploy"
UNIT = DEPLOY / "hippo-companion@.service"
SERIAL = DEPLOY / "hippo-companion-serial.conf"
INSTALLED_HIPPO = "/opt/hippo/.venv/bin/hippo"


def parse(path: Path) -> configparser.ConfigParser:
    parser = configparser.ConfigParser(interpolation=None, strict=False)
    parser.optionxform = str  # systemd keys are case sensitive
    parser.read(path)
    return parser


def test_unit_runs_the_service_with_arguments_the_cli_accepts():
    service = parse(UNIT)["Service"]
    argv = shlex.split(service["ExecStart"])
    assert argv[0] == INSTALLED_HIPPO and argv[1] == "run"
    args = build_parser().parse_args(argv[1:])  # would exit on an unknown option
    assert args.config == "/etc/hippo/%i.toml"
    assert service["KillSignal"] == "SIGTERM" and int(service["TimeoutStopSec"][:-1]) >= 10
    assert service["Restart"] == "no"


def test_no_arming_at_boot_notify_and_watchdog():
    unit = parse(UNIT)
    assert "Install" not in unit  # cannot be enabled: the operator starts each mission
    service = unit["Service"]
    assert service["Type"] == "notify" and service["NotifyAccess"] == "main"
    assert service["WatchdogSec"] == "2s"
    assert service["RuntimeDirectory"] == "hippo" and service["RuntimeDirectoryPreserve"] == "yes"
    assert service["User"] == "hippo" and service["CPUAffinity"] == "3"
    text = UNIT.read_text()
    for key in (
        "NoNewPrivileges=yes",
        "ProtectSystem=strict",
        "ProtectHome=yes",
        "PrivateTmp=yes",
        "RestrictAddressFamilies=AF_UNIX AF_INET AF_INET6",
        "SystemCallFilter=@system-service",
        "IPAddressAllow=localhost",
        "IPAddressDeny=any",
        "OPENBLAS_NUM_THREADS=1",
    ):
        assert key in text, key
    serial = parse(SERIAL)["Service"]
    assert serial["DeviceAllow"] == "/dev/ttyAMA0 rw" and serial["PrivateDevices"] == "no"


def test_shipped_vehicle_config_is_valid():
    config = load_config(DEPLOY / "companion.toml")
    assert config.link.url.startswith("udpin://")
    assert config.detections.host == "127.0.0.1"
    assert config.service.arm and config.service.arm_when == "ring_confirmed"
    assert config.service.lock_directory == "/run/hippo"
    assert config.preflight.enabled and config.preflight.param_file.startswith("/etc/hippo/")


def _unit_dir(tmp_path: Path, serial: bool) -> Path:
    """A unit directory for systemd-analyze: the unit (ExecStart into this venv), drop-in."""
    here = Path(sys.prefix) / "bin" / "hippo"
    assert here.is_file(), here
    directory = tmp_path / "units"
    directory.mkdir()
    (directory / UNIT.name).write_text(UNIT.read_text().replace(INSTALLED_HIPPO, str(here)))
    if serial:
        dropins = directory / f"{UNIT.name}.d"
        dropins.mkdir()
        shutil.copy(SERIAL, dropins / "serial.conf")
    return directory


def _analyze(directory: Path, *args: str) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, SYSTEMD_UNIT_PATH=f"{directory}:", SYSTEMD_LOG_COLOR="0")
    return subprocess.run(
        ["systemd-analyze", *args], capture_output=True, text=True, env=env, timeout=60
    )


needs_systemd_analyze = pytest.mark.skipif(
    shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed"
)


@needs_systemd_analyze
@pytest.mark.parametrize("serial", [False, True], ids=["udp", "serial"])
def test_systemd_analyze_verify_is_clean(tmp_path, serial):
    done = _analyze(_unit_dir(tmp_path, serial), "verify", "hippo-companion@tank.service")
    assert done.returncode == 0 and not done.stderr.strip() and not done.stdout.strip(), (
        done.stdout + done.stderr
    )


@needs_systemd_analyze
@pytest.mark.parametrize("serial", [False, True], ids=["udp", "serial"])
def test_systemd_analyze_security_exposure_is_at_most_3(tmp_path, serial):
    done = _analyze(
        _unit_dir(tmp_path, serial),
        "security",
        "--offline=yes",
        "--threshold=30",  # exits non-zero above 3.0
        "hippo-companion@tank.service",
    )
    found = re.search(r"Overall exposure level for \S+: (\d+\.\d)", done.stdout + done.stderr)
    assert found, done.stdout + done.stderr
    print(f"\nsystemd-analyze security ({'serial' if serial else 'udp'}): {found.group(1)}")
    assert float(found.group(1)) <= 3.0 and done.returncode == 0


@pytest.mark.skipif(shutil.which("systemd-sysusers") is None, reason="no systemd-sysusers")
def test_sysusers_creates_the_service_user(tmp_path):
    (tmp_path / "etc").mkdir()
    done = subprocess.run(
        ["systemd-sysusers", f"--root={tmp_path}", str(DEPLOY / "hippo.sysusers")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    if done.returncode != 0 and "ermission" in done.stderr:
        pytest.skip("systemd-sysusers needs to write the root's passwd files")
    assert done.returncode == 0, done.stderr
    users = {
        line.split(":")[0]: line for line in (tmp_path / "etc" / "passwd").read_text().splitlines()
    }
    assert "hippo" in users and users["hippo"].split(":")[5] == "/var/lib/hippo"
