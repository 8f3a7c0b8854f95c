"""The README's two-terminal laptop run: ``hippo sitl`` and ``hippo run`` as two processes.

The commands are taken from the README block, so the recipe is what is tested. They run on
free loopback ports (a second copy of the defaults could collide with anything else on the
machine); that the two sides' *defaults* meet is checked separately. The second mission
needs a restarted stand-in, as the README says.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from companion.runtime.config import CompanionConfig
from companion.tools.cli import build_parser
from tests.ports import free_udp_port

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[2]


def readme_recipe() -> list[list[str]]:
    """The commands of the README's two-terminal block (comments removed)."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    block = re.search(r"<!-- two-terminal recipe.*?-->\s*```sh\n(.*?)```", text, re.S)
    assert block, "the README lost its two-terminal recipe"
    return [shlex.split(line, comments=True) for line in block.group(1).splitlines() if line]


def test_the_defaults_of_the_stand_in_meet_the_companions():
    sitl = build_parser().parse_args(["sitl"])
    config = CompanionConfig()
    assert sitl.mavlink.replace("udpout://", "udpin://") == config.link.url
    assert sitl.detections == f"udp://{config.detections.host}:{config.detections.port}"


def test_two_terminals_catch_the_ring_and_a_restarted_stand_in_gives_a_second_mission(tmp_path):
    (sitl_cmd, run_cmd) = readme_recipe()
    assert sitl_cmd == ["hippo", "sitl"] and run_cmd == ["hippo", "run"]
    hippo = [sys.executable, "-m", "companion"]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    for mission in (1, 2):
        # the default scenario is marginal: in real time its nose now and then passes a few
        # cm outside the opening or its catch is not confirmed (this test, a clean-clone CI
        # run on 2026-12-17; in lock step at the default sampling it ends "not confirmed"
        # every time). A mission that ends aborted (exit 3, the vehicle left safe) runs once
        # more; any other failure fails at once
        for attempt in ("", "-again"):
            service, stand_in, err = _one_mission(hippo, sitl_cmd, run_cmd, env, tmp_path,
                                                  f"mission-{mission}{attempt}")  # fmt: skip
            assert stand_in.returncode == 0, err
            if service.returncode != 3:
                break
        assert service.returncode == 0, service.stderr[-2000:]
        assert json.loads(service.stdout)["phase"] == "CAUGHT", f"mission {mission}"


def _one_mission(hippo, sitl_cmd, run_cmd, env, tmp_path, name):
    """``hippo sitl`` and ``hippo run`` in two processes on fresh ports, as two terminals;
    (the service's completed process, the stand-in's, the stand-in's stderr)."""
    mavlink, detections = free_udp_port(), free_udp_port()
    sitl_ports = ["--mavlink", f"udpout://127.0.0.1:{mavlink}"]
    sitl_ports += ["--detections", f"udp://127.0.0.1:{detections}"]
    run_ports = ["--connect", f"udpin://127.0.0.1:{mavlink}"]
    run_ports += ["--detections", f"127.0.0.1:{detections}"]
    log = ["--run-dir", str(tmp_path / name)]
    stand_in = subprocess.Popen(
        [*hippo, *sitl_cmd[1:], "-q", *sitl_ports],
        cwd=tmp_path,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        service = subprocess.run(
            [*hippo, *run_cmd[1:], "-q", "--json", *run_ports, *log],
            cwd=tmp_path,
            env=env,
            capture_output=True,
            text=True,
            timeout=90,
        )
    finally:
        stand_in.terminate()
        _, err = stand_in.communicate(timeout=20)
    return service, stand_in, err
