"""Closed loop: the companion service (real MAVSDK, real filterpy) against the SITL stand-in.

The stand-in runs in this process (its own thread) on free loopback ports: the 6-DOF
simulation, the PX4-like MAVLink endpoint and the simulated camera. Ground truth (did the nose
really pass through the ring?) comes from the simulation itself, not from the companion.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import logging
import os
import signal
import socket
import subprocess
import sys

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from companion.runtime.config import CompanionConfig
from companion.runtime.service import run_service
from companion.runtime.step_log import read_jsonl
from sitl.simulation.runner import create_stand_in
from tests.ports import free_udp_port
from tests.sitl.px4.mavlink.peer import RawClient
from tests.sitl.waits import until, until_async

pytestmark = pytest.mark.integration


@pytest.fixture
def stand_in_and_config():
    mav_port, det_port = free_udp_port(), free_udp_port()
    stand_in = create_stand_in(
        "default",
        f"udpout://127.0.0.1:{mav_port}",
        detections_url=f"udp://127.0.0.1:{det_port}",
    )
    base = CompanionConfig()
    config = dataclasses.replace(
        base,
        link=dataclasses.replace(base.link, url=f"udpin://127.0.0.1:{mav_port}"),
        detections=dataclasses.replace(base.detections, port=det_port),
        mission=dataclasses.replace(base.mission, timeout=20.0),
    )
    stand_in.start()
    try:
        yield stand_in, config
    finally:
        stand_in.stop()


def events(run_dir):
    return [e["event"] for e in read_jsonl(run_dir / "events.jsonl")]


def _lines(path) -> int:
    try:
        return path.read_bytes().count(b"\n")
    except FileNotFoundError:
        return 0


async def when_steps_logged(run_dir, count: int, action) -> None:
    """Call ``action()`` once the run in ``run_dir`` logged ``count`` control steps."""
    await until_async(lambda: _lines(run_dir / "steps.jsonl") >= count, f"{count} steps logged")
    action()


def _tracked(run_dir) -> bool:
    """Whether a logged control step saw the ring CONFIRMED (the mission is TRACKING then)."""
    try:
        text = (run_dir / "steps.jsonl").read_text(encoding="utf-8")
    except FileNotFoundError:
        return False
    return '"track":"CONFIRMED"' in text


def waiting_for_operator(run_dir) -> bool:
    return (run_dir / "events.jsonl").exists() and "waiting_for_arming" in events(run_dir)


def vehicle_left_safe(stand_in) -> bool:
    status = stand_in.vehicle.status()
    return not status.armed and status.mode != "OFFBOARD"


@pytest.mark.asyncio
async def test_the_vehicle_catches_the_ring_and_ends_safe(stand_in_and_config, tmp_path, caplog):
    stand_in, config = stand_in_and_config
    caplog.set_level(logging.INFO, logger="companion.runtime.service")
    summary = await asyncio.wait_for(run_service(config, run_directory=tmp_path), 60)
    # the service's own events reach the journal at INFO, not only MAVSDK's lines
    logged = [r.getMessage() for r in caplog.records if r.name == "companion.runtime.service"]
    for expected in ("connected to the autopilot", "armed", "offboard started", "mission CAUGHT"):
        assert any(m.startswith(expected) for m in logged), (expected, logged)
    assert summary.phase == "CAUGHT", summary.as_dict()
    # ground truth from the simulator: the nose really went through the ring
    assert stand_in.simulation.catches >= 1
    assert (
        stand_in.simulation.wall_collisions == 0
        if hasattr(stand_in.simulation, "wall_collisions")
        else True
    )
    # safe end state: offboard left, disarmed (the stand-in applies the commands in its thread)
    await until_async(lambda: vehicle_left_safe(stand_in), "disarmed, out of offboard")
    names = events(tmp_path)
    for expected in (
        "connected",
        "armed",
        "offboard_started",
        "caught",
        "offboard_stopped",
        "disarmed",
        "finished",
    ):
        assert expected in names
    steps = read_jsonl(tmp_path / "steps.jsonl")
    assert len(steps) == summary.steps
    assert [s["step"] for s in steps] == list(range(1, len(steps) + 1))


@pytest.mark.asyncio
async def test_stop_signal_ends_in_a_safe_state_with_every_step_logged(
    stand_in_and_config, tmp_path
):
    stand_in, config = stand_in_and_config
    stop = asyncio.Event()
    stopper = asyncio.ensure_future(when_steps_logged(tmp_path, 20, stop.set))
    summary = await asyncio.wait_for(run_service(config, stop=stop, run_directory=tmp_path), 30)
    await stopper
    assert summary.reason == "stopped (signal)"
    await until_async(lambda: vehicle_left_safe(stand_in), "disarmed, out of offboard")
    steps = read_jsonl(tmp_path / "steps.jsonl")
    assert len(steps) == summary.steps > 10
    assert "stopped" in events(tmp_path) and "offboard_stopped" in events(tmp_path)


@pytest.mark.asyncio
async def test_lost_link_is_detected_and_logged(stand_in_and_config, tmp_path):
    stand_in, config = stand_in_and_config
    # the vehicle goes silent mid-mission
    silence = asyncio.ensure_future(when_steps_logged(tmp_path, 25, stand_in.stop))
    summary = await asyncio.wait_for(run_service(config, run_directory=tmp_path), 30)
    await silence
    assert summary.reason.startswith("link:"), summary.reason
    assert "link_error" in events(tmp_path) and "finished" in events(tmp_path)
    assert len(read_jsonl(tmp_path / "steps.jsonl")) == summary.steps > 20


@pytest.mark.asyncio
async def test_no_autopilot_is_a_clear_link_error(tmp_path):
    base = CompanionConfig()
    config = dataclasses.replace(
        base,
        link=dataclasses.replace(
            base.link, url=f"udpin://127.0.0.1:{free_udp_port()}", connect_timeout=1.0
        ),
        detections=dataclasses.replace(base.detections, port=0),
    )
    summary = await asyncio.wait_for(run_service(config, run_directory=tmp_path), 20)
    assert summary.reason.startswith("link: no autopilot")
    assert summary.steps == 0 and "finished" in events(tmp_path)


def test_sigterm_to_hippo_run_makes_the_vehicle_safe_and_keeps_the_log(
    stand_in_and_config, tmp_path
):
    """The systemd path: ``hippo run`` as a process, stopped with SIGTERM mid-mission.

    As under ``Type=notify``: $NOTIFY_SOCKET names a socket of the test's own and
    $WATCHDOG_USEC asks for pings (WatchdogSec=1s).
    """
    stand_in, config = stand_in_and_config
    config_file = tmp_path / "companion.toml"
    config_file.write_text(config.to_toml())
    run_dir = tmp_path / "run"
    notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    notify.bind(str(tmp_path / "notify"))
    notify.setblocking(False)
    env = dict(os.environ, NOTIFY_SOCKET=str(tmp_path / "notify"), WATCHDOG_USEC="1000000")
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "companion",
            "run",
            "--config",
            str(config_file),
            "--run-dir",
            str(run_dir),
            "--json",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        until(lambda: stand_in.vehicle.status().mode == "OFFBOARD", "offboard")
        # stopped while tracking (the ring confirmed at least once): the phase it reports
        until(lambda: _tracked(run_dir), "the ring confirmed (mission TRACKING)")
        until(lambda: _lines(run_dir / "steps.jsonl") >= 20, "20 control steps logged")
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    messages = []
    with contextlib.suppress(BlockingIOError):
        while True:
            messages.append(notify.recv(4096).decode())
    notify.close()
    assert proc.returncode == 3, err
    assert messages[0].startswith("STATUS=starting")
    assert "READY=1\nSTATUS=linked to PX4" in messages
    assert messages.count("WATCHDOG=1") >= 2  # a mission second at half of WatchdogSec
    assert messages[-1].startswith("STOPPING=1\nSTATUS=stopping: stopped (signal)")
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["reason"] == "stopped (signal)"
    assert summary["phase"] == "TRACKING"  # where it was when stopped (not WAITING)
    until(lambda: vehicle_left_safe(stand_in), "disarmed, out of offboard")
    steps = read_jsonl(run_dir / "steps.jsonl")
    assert len(steps) == summary["steps"] >= 20
    assert [e for e in events(run_dir) if e in ("stopped", "offboard_stopped", "disarmed")] == [
        "stopped",
        "offboard_stopped",
        "disarmed",
    ]


@pytest.mark.asyncio
async def test_without_arming_the_service_waits_for_the_operator(stand_in_and_config, tmp_path):
    stand_in, config = stand_in_and_config
    config = dataclasses.replace(config, service=dataclasses.replace(config.service, arm=False))
    operator = RawClient(stand_in.vehicle.local_address)  # a ground station on its own socket

    def arm() -> None:
        operator.send(mavlink2.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))

    async def arm_when_waiting() -> None:
        await until_async(
            lambda: (
                (tmp_path / "events.jsonl").exists() and "waiting_for_arming" in events(tmp_path)
            ),
            "the service waits for the operator",
        )
        arm()

    stop = asyncio.Event()
    helpers = asyncio.gather(arm_when_waiting(), when_steps_logged(tmp_path, 20, stop.set))
    try:
        summary = await asyncio.wait_for(run_service(config, stop=stop, run_directory=tmp_path), 30)
        await helpers
    finally:
        operator.close()
    names = events(tmp_path)
    assert "armed" not in names  # the service never armed it
    assert names.index("waiting_for_arming") < names.index("armed_by_operator")
    assert names.index("armed_by_operator") < names.index("offboard_started")
    assert summary.steps > 10 and summary.reason == "stopped (signal)"
    # the operator armed it, so the service does not disarm it: it only leaves offboard
    await until_async(lambda: stand_in.vehicle.status().mode != "OFFBOARD", "out of offboard")
    assert stand_in.vehicle.status().armed


@pytest.mark.asyncio
async def test_stop_while_waiting_for_the_operator(stand_in_and_config, tmp_path):
    stand_in, config = stand_in_and_config
    config = dataclasses.replace(config, service=dataclasses.replace(config.service, arm=False))
    stop = asyncio.Event()

    async def stop_when_waiting() -> None:
        await until_async(
            lambda: (
                (tmp_path / "events.jsonl").exists() and "waiting_for_arming" in events(tmp_path)
            ),
            "the service waits for the operator",
        )
        stop.set()

    stopper = asyncio.ensure_future(stop_when_waiting())
    summary = await asyncio.wait_for(run_service(config, stop=stop, run_directory=tmp_path), 30)
    await stopper
    assert summary.steps == 0 and "before the vehicle was armed" in summary.reason
    assert not stand_in.vehicle.status().armed
    assert "offboard_started" not in events(tmp_path) and "finished" in events(tmp_path)
