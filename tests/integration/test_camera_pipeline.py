"""The camera side end to end: rendered frames → ``hippo detect`` → camera-frame datagrams →
``hippo run``, which places them in the world with PX4's pose at the capture stamp.

Real parts: the stand-in (its rendered video over TCP, its MAVLink endpoint), OpenCV's
``VideoCapture`` reading that stream, real MAVSDK in the link, all over loopback on free
ports; every process started is stopped again.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from companion.estimation.camera_frame import PLACEMENT_REASONS
from companion.runtime.link import LinkParams, MavsdkLink
from sitl.simulation.runner import create_stand_in
from tests.ports import free_udp_port
from tests.sitl.waits import until_async

pytestmark = pytest.mark.integration
pytest.importorskip("cv2")  # the vision extra (CI installs it)

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.asyncio
async def test_the_link_keeps_px4s_poses_and_maps_px4s_clock_to_the_wall_clock():
    port = free_udp_port()
    stand_in = create_stand_in("default", f"udpout://127.0.0.1:{port}")
    stand_in.start()
    try:
        async with MavsdkLink(LinkParams(url=f"udpin://127.0.0.1:{port}")) as link:
            await link.wait_for_estimate()
            truth: list[tuple[float, np.ndarray]] = []
            offsets: list[float] = []

            def sample() -> bool:  # the stand-in's own (time, position), as it goes on
                status = stand_in.vehicle.status()
                truth.append((status.time, np.array(status.position)))
                offsets.append(time.time() - status.time)
                return len(link.pose_history) >= 50

            await until_async(sample, "a second of odometry")
            offset = link.clock_offset.offset
            assert offset is not None
            # wall clock − vehicle time as the test saw it (the stand-in slips behind the wall
            # clock when this process keeps it from the CPU): the link's offset is among them
            assert min(offsets) - 0.02 <= offset <= max(offsets) + 0.02
            span = link.pose_history.span
            assert span is not None and 0.8 <= span[1] - span[0] <= 1.5
            inside = [(t, p) for t, p in truth if span[0] < t < span[1]]
            assert len(inside) >= 10
            for t, position in inside:  # the disarmed hull rises slowly (it floats)
                pose = link.pose_history.at(t, 0.05, 0.1)
                np.testing.assert_allclose(pose.position, position, atol=1e-3)
    finally:
        stand_in.stop()


def _stop(process: subprocess.Popen[str]) -> tuple[str, str]:
    if process.poll() is None:
        process.terminate()
    try:
        return process.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        process.kill()
        return process.communicate()


def test_rendered_frames_through_hippo_detect_let_hippo_run_catch_the_ring(tmp_path):
    mavlink, detections, video = free_udp_port(), free_udp_port(), free_udp_port()
    hippo = [sys.executable, "-m", "companion"]
    env = {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONUNBUFFERED": "1"}
    calibration = ROOT / "companion" / "deploy" / "camera_sim_640x480.yaml"
    latency = 0.05  # the stand-in camera's capture-to-send delay (its [camera] latency)
    config = tmp_path / "companion.toml"
    config.write_text("[link]\nconnect_timeout = 60.0\n")  # the stand-in starts slower
    stand_in = subprocess.Popen(
        [
            *hippo,
            "sitl",
            "-q",
            "--mavlink",
            f"udpout://127.0.0.1:{mavlink}",
            "--detections",
            "off",
            "--video",
            f"tcp://127.0.0.1:{video}",
        ],
        cwd=tmp_path,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    detector = subprocess.Popen(
        [
            *hippo,
            "detect",
            "-q",
            "--json",
            "--source",
            f"tcp://127.0.0.1:{video}",
            "--intrinsics",
            str(calibration),
            "--send",
            f"udp://127.0.0.1:{detections}",
            "--latency",
            str(latency),
            "--open-timeout",
            "30",
        ],
        cwd=tmp_path,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        service = subprocess.run(
            [
                *hippo,
                "run",
                "-q",
                "--json",
                "--config",
                str(config),
                "--connect",
                f"udpin://127.0.0.1:{mavlink}",
                "--detections",
                f"127.0.0.1:{detections}",
                "--run-dir",
                str(tmp_path / "run"),
            ],
            cwd=tmp_path,
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
        )
    finally:
        detector_out, detector_err = _stop(detector)
        _, stand_in_err = _stop(stand_in)
    assert service.returncode == 0, service.stdout[-3000:] + service.stderr[-2000:]
    summary = json.loads(service.stdout)
    assert summary["phase"] == "CAUGHT"
    counts = summary["detections"]
    assert counts["accepted"] >= 10, counts
    # camera-frame detections outside PX4's pose history: a few (before the link was up, or
    # a frame whose odometry was late on a loaded machine), never most
    refused = sum(counts[r] for r in PLACEMENT_REASONS if r != "no_pose")
    assert refused <= 0.25 * counts["accepted"], counts
    assert detector.returncode == 0, detector_err[-2000:]
    frames = json.loads(detector_out)
    assert frames["sent"] >= counts["accepted"] and frames["outcomes"].get("ok", 0) >= 10
    assert math.isfinite(frames["latency_median_ms"])
    assert stand_in.returncode == 0, stand_in_err[-2000:]
