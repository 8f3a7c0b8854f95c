"""``hippo sitl``: the assembled stand-in, its command line, signals and speed factor."""

from __future__ import annotations

import itertools
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from companion.estimation.detection_format import decode
from companion.params import ConfigError
from sitl.sensors.camera import CameraParams
from sitl.simulation.runner import SitlConfig, create_stand_in, format_status
from tests.sitl.px4.mavlink.peer import RawClient
from tests.sitl.waits import until_estimate_ready

pytestmark = pytest.mark.integration
ROOT = Path(__file__).resolve().parents[3]


def _bound_socket() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.1)
    return sock


def _receive_all(sock: socket.socket, duration: float) -> list[bytes]:
    out = []
    deadline = time.monotonic() + duration
    while time.monotonic() < deadline:
        try:
            out.append(sock.recv(65535))
        except TimeoutError:
            pass
    return out


def _hippo(*args: str, **kwargs) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen(
        [sys.executable, "-m", "companion", *args],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kwargs,
    )


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_hippo_sitl_streams_mavlink_and_detections_and_stops_on_signal(sig):
    mavlink, detections = _bound_socket(), _bound_socket()
    proc = None
    try:
        proc = _hippo(
            "sitl",
            "--scenario",
            "static",
            "--mavlink",
            f"udpout://127.0.0.1:{mavlink.getsockname()[1]}",
            "--detections",
            f"udp://127.0.0.1:{detections.getsockname()[1]}",
        )
        parser = mavlink2.MAVLink(None)
        heartbeats = []
        deadline = time.monotonic() + 8.0  # interpreter start-up included
        while len(heartbeats) < 2 and time.monotonic() < deadline:
            try:
                data = mavlink.recv(65535)
            except TimeoutError:
                continue
            heartbeats += [
                m for m in parser.parse_buffer(data) or [] if m.get_type() == "HEARTBEAT"
            ]
        assert len(heartbeats) == 2, "no heartbeats from hippo sitl"
        assert heartbeats[0].type == mavlink2.MAV_TYPE_SUBMARINE
        assert _receive_all(detections, 0.01), "no detections while waiting for heartbeats"
        detections.setblocking(False)
        while True:  # drain what queued up while we waited for the heartbeats
            try:
                detections.recv(65535)
            except BlockingIOError:
                break
        detections.settimeout(0.1)
        received = _receive_all(detections, 0.5)
        assert 4 <= len(received) <= 11  # 15 Hz
        det = decode(received[-1])
        assert abs(det.stamp - time.time()) < 0.5  # stamped on the wall clock
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=5.0)
        assert proc.returncode == 0, err
        lines = out.splitlines()
        assert lines[0].startswith("hippo sitl: scenario 'static'")
        assert lines[-1].startswith("hippo sitl: stopped; t=")  # with the final counts
        assert "caught=0/0 hits=0" in lines[-1]
        status = [line for line in lines if line.startswith("t=")]
        assert len(status) >= 2 and "AUTO.LOITER" in status[-1] and "det=" in status[-1]
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait()
        mavlink.close()
        detections.close()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--speed", "0"], "--speed"),
        (["--mavlink", "udp://127.0.0.1:14540"], "deprecated"),
        (["--scenario", "no_such_scenario"], "unknown scenario"),
        (["--detections", "tcp://x:1"], "detection URL"),
    ],
)
def test_bad_arguments_are_clear_errors(args, message):
    proc = _hippo("sitl", "--quiet", "--duration", "1", *args)
    _, err = proc.communicate(timeout=20.0)
    assert proc.returncode == 2
    assert message in err and "Traceback" not in err


def test_importing_companion_does_not_import_sitl():
    code = (
        "import sys, companion, companion.tools.cli;"
        "companion.tools.cli.build_parser();"
        "bad = [m for m in sys.modules if m == 'sitl' or m.startswith('sitl.')];"
        "assert not bad, bad"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    result = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True
    )
    assert result.returncode == 0, result.stderr


def test_speed_factor_runs_vehicle_time_faster_than_the_wall_clock():
    stand_in = create_stand_in("static", "udpin://127.0.0.1:0", speed=3.0)
    with stand_in:
        wall0, sim0 = time.monotonic(), stand_in.vehicle.status().time
        time.sleep(1.2)
        status = stand_in.vehicle.status()
        factor = (status.time - sim0) / (time.monotonic() - wall0)
    # never ahead of 3x the wall clock; clearly faster than real time (the lower bound is loose:
    # on a loaded 2-core machine the physics may not get the CPU for the full 3x, and the
    # stand-in then lets its clock slip instead of bunching steps)
    assert 1.5 < factor < 3.2
    assert not stand_in.vehicle.running


def test_camera_inside_the_stand_in_uses_vehicle_time_and_wall_clock_stamps():
    receiver = _bound_socket()
    try:
        params = CameraParams(rate=20.0, latency=0.05, dropout_probability=0.0)
        stand_in = create_stand_in(
            "static",
            "udpin://127.0.0.1:0",
            detections_url=f"udp://127.0.0.1:{receiver.getsockname()[1]}",
            camera_params=params,
        )
        with stand_in:
            received = _receive_all(receiver, 1.0)
            now = time.time()
        detections = [decode(d) for d in received]
        assert 16 <= len(detections) <= 21
        assert all(now - 1.2 < d.stamp < now for d in detections)
        stamps = [d.stamp for d in detections]
        assert all(b - a > 0.04 for a, b in itertools.pairwise(stamps))
    finally:
        receiver.close()


def test_sitl_config_file_sets_mavlink_and_camera_tables(tmp_path):
    path = tmp_path / "sitl.toml"
    path.write_text("[mavlink]\ntelemetry_rate = 20.0\nspeed = 2.0\n\n[camera]\nrate = 5.0\n")
    config = SitlConfig.from_toml(path)
    assert config.mavlink.telemetry_rate == 20.0 and config.camera.rate == 5.0
    stand_in = create_stand_in("static", "udpin://127.0.0.1:0", config=config.mavlink)
    try:
        assert stand_in.vehicle.config.speed == 2.0
    finally:
        stand_in.stop()
    explicit = create_stand_in("static", "udpin://127.0.0.1:0", config=config.mavlink, speed=1.5)
    try:
        assert explicit.vehicle.config.speed == 1.5
    finally:
        explicit.stop()
    path.write_text("[camera]\nrat = 5.0\n")
    with pytest.raises(ConfigError, match=r"sitl\.camera\.rat.*did you mean 'rate'"):
        SitlConfig.from_toml(path)
    path.write_text("[mavlink]\nspeed = -1.0\n")
    with pytest.raises(ConfigError, match=r"sitl\.mavlink\.speed"):
        SitlConfig.from_toml(path)


def test_offboard_straight_ahead_catches_the_static_ring_then_hits_the_wall():
    """End to end over MAVLink: arm, offboard, hold heading with thrust 0.5 towards the ring."""
    stand_in = create_stand_in("static", "udpin://127.0.0.1:0", speed=3.0)
    with stand_in:
        client = RawClient(stand_in.vehicle.local_address)
        try:
            client.send(client.mav.heartbeat_encode(6, 8, 0, 0, 0))
            until_estimate_ready(stand_in)
            assert client.command(400, 1).result == mavlink2.MAV_RESULT_ACCEPTED
            q = list(stand_in.vehicle.status().quaternion)  # nose towards the ring (+y)

            def setpoint() -> None:
                client.send(client.mav.set_attitude_target_encode(0, 1, 1, 7, q, 0, 0, 0, 0.5))

            setpoint()
            assert client.command(176, 1, 6, 0).result == mavlink2.MAV_RESULT_ACCEPTED
            deadline = time.monotonic() + 6.0
            while stand_in.events.wall_collisions == 0 and time.monotonic() < deadline:
                setpoint()  # 50 Hz wall = 17 Hz vehicle time: well inside COM_OF_LOSS_T
                client.drain()
                time.sleep(0.02)
            line = format_status(stand_in)
        finally:
            client.close()
    assert stand_in.events.catches == 1 and stand_in.events.ring_passes == 1
    assert stand_in.events.wall_collisions >= 1
    assert "caught=1/1" in line and "OFFBOARD" in line
