"""The systemd unit and the vehicle configuration shipped in companion/deploy."""

from __future__ import annotations

import configparser
import shlex
from pathlib import Path

from companion.runtime.config import load_config
from companion.tools.cli import build_parser

DEPLOY = Path(__file__).resolve().parents[2] / "companion" / "deploy"


def unit():
    parser = configparser.ConfigParser(interpolation=None, strict=False)
    parser.optionxform = str  # systemd keys are case sensitive
    parser.read(DEPLOY / "hippo-companion.service")
    return parser


def test_unit_runs_the_service_with_arguments_the_cli_accepts():
    service = unit()["Service"]
    argv = shlex.split(service["ExecStart"])
    assert argv[0].endswith("/hippo") and argv[1] == "run"
    args = build_parser().parse_args(argv[1:])  # would exit on an unknown option
    assert args.config == "/etc/hippo/companion.toml"
    assert service["KillSignal"] == "SIGTERM" and int(service["TimeoutStopSec"]) >= 10
    assert service["Restart"] == "no"


def test_shipped_vehicle_config_is_valid():
    config = load_config(DEPLOY / "companion.toml")
    assert config.link.url.startswith("udpin://")
    assert config.detections.host == "127.0.0.1"
