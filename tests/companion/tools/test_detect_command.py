"""``hippo detect`` on a recorded video: datagrams with the capture stamps, the summary,
clear errors; the stamp rules; the calibration helper on rendered checkerboard views."""

from __future__ import annotations

import json
import math
import socket

import numpy as np
import pytest

pytest.importorskip("cv2")  # the vision extra (CI installs it)

from companion.estimation.detection_format import FRAME_CAMERA, decode
from companion.tools.cli import main
from companion.tools.detect_command import FrameStamper
from companion.vision.camera_model import (
    CameraIntrinsics,
    load_camera_info,
    simulated_camera_file,
)
from sitl.analysis.detection import LOOKING_EAST, simulated_setup
from sitl.sensors.rendered_camera import write_y4m

CAMERA = np.array([1.0, 0.5, 0.75])


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """A 15 Hz video of the ring approaching from 2 m to 1 m, and the calibration file."""
    renderer, _ = simulated_setup()
    rng = np.random.default_rng(8)
    frames = [
        renderer.render(
            CAMERA, LOOKING_EAST, CAMERA + np.array([0.0, d, 0.0]), np.array([0.0, 1.0, 0.0]), rng
        )
        for d in np.linspace(2.0, 1.0, 12)
    ]
    directory = tmp_path_factory.mktemp("video")
    write_y4m(directory / "approach.y4m", frames, 15.0)
    calibration = directory / "camera.yaml"
    calibration.write_text(simulated_camera_file().read_text())
    return directory / "approach.y4m", calibration


def test_a_recording_gives_one_camera_frame_datagram_per_frame_at_its_capture_stamp(
    recording, capsys
):
    video, calibration = recording
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as receiver:
        receiver.bind(("127.0.0.1", 0))
        port = receiver.getsockname()[1]
        code = main(
            [
                "detect", "-q", "--json", "--source", str(video), "--intrinsics", str(calibration),
                "--send", f"udp://127.0.0.1:{port}", "--stamp", "file", "--start", "1000",
            ]
        )  # fmt: skip
        assert code == 0
        receiver.settimeout(2.0)
        detections = [decode(receiver.recv(4096)) for _ in range(12)]
    summary = json.loads(capsys.readouterr().out)
    assert summary["frames"] == 12 and summary["sent"] == 12 and summary["outcomes"] == {"ok": 12}
    assert summary["latency_median_ms"] > 0
    assert all(d.frame == FRAME_CAMERA for d in detections)
    np.testing.assert_allclose([d.stamp for d in detections], 1000 + np.arange(12) / 15.0)
    assert [d.seq for d in detections] == list(range(12))
    ranges = [d.position[0] for d in detections]
    np.testing.assert_allclose(ranges, np.linspace(2.0, 1.0, 12), atol=0.02)


def test_stamps_by_rule():
    clock = {"wall": 1000.0, "mono": 50.0}
    stamper = FrameStamper(
        "device", 0.02, wall=lambda: clock["wall"], monotonic=lambda: clock["mono"]
    )
    # a V4L2 buffer stamped 49.9 s on CLOCK_MONOTONIC: 0.1 s before now, less the latency
    assert stamper(1000.0, 49_900.0) == pytest.approx(1000.0 - 0.1 - 0.02)
    assert FrameStamper("arrival", 0.03)(500.0, 0.0) == pytest.approx(499.97)
    assert FrameStamper("file", 0.0, start=10.0)(500.0, 250.0) == pytest.approx(10.25)


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--source", "/nonexistent.mp4"], "no such device or file"),
        (["--source", "VIDEO", "--send", "tcp://127.0.0.1:1"], "--send must be udp://HOST:PORT"),
        (["--source", "VIDEO", "--intrinsics", "/nonexistent.yaml"], "not found"),
        (["--source", "VIDEO", "--markers", "/nonexistent.toml"], "not found"),
        (["--source", "VIDEO", "--max-frames", "0"], "--max-frames must be > 0"),
        (["--calibrate", "VIDEO", "--board", "9by6"], "--board must be COLSxROWS"),
    ],
)
def test_bad_arguments_are_one_line_and_exit_2(recording, capsys, extra, message):
    video, calibration = recording
    argv = ["detect", "--intrinsics", str(calibration)]
    argv += [str(video) if a == "VIDEO" else a for a in extra]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("hippo: error:") and message in err


def checkerboard_views(intrinsics: CameraIntrinsics, rng: np.random.Generator):
    """Frames of a 9x6 board (25 mm squares) seen from many poses (pinhole homographies)."""
    import cv2

    squares, square = (10, 7), 0.025
    px = 20  # texture pixels per square
    board = np.kron(
        (np.indices(squares[::-1]).sum(axis=0) % 2).astype(np.uint8), np.ones((px, px), np.uint8)
    )
    texture = np.pad(board * 200 + 30, px, constant_values=230).astype(np.uint8)
    K = intrinsics.camera_matrix
    scale = square / px  # texture pixel -> metres on the board (any origin: it is extrinsic)
    T = np.array([[scale, 0.0, -square], [0.0, scale, -square], [0.0, 0.0, 1.0]])
    for _ in range(30):
        tilt = rng.normal(0.0, 0.35, 3)
        R = cv2.Rodrigues(tilt)[0]
        centre = np.array(
            [rng.uniform(-0.08, 0.08), rng.uniform(-0.06, 0.06), rng.uniform(0.35, 0.6)]
        )
        t = centre - R @ np.array([0.1125, 0.075, 0.0])
        H = K @ np.column_stack([R[:, 0], R[:, 1], t]) @ T
        frame = cv2.warpPerspective(
            texture, H, (intrinsics.width, intrinsics.height), borderValue=90
        )
        yield cv2.GaussianBlur(frame, (0, 0), 0.8)


def test_calibration_from_a_checkerboard_video_recovers_the_intrinsics(tmp_path, capsys):
    truth = CameraIntrinsics.from_fov(640, 480, math.radians(70.0))
    video = tmp_path / "board.y4m"
    assert write_y4m(video, checkerboard_views(truth, np.random.default_rng(2)), 10.0) == 30
    out = tmp_path / "camera.yaml"
    assert main(["detect", "--calibrate", str(video), "--square", "0.025", "--out", str(out)]) == 0
    assert "RMS reprojection error" in capsys.readouterr().err
    found = load_camera_info(out)
    np.testing.assert_allclose(found.camera_matrix[0, 0], truth.camera_matrix[0, 0], rtol=0.01)
    np.testing.assert_allclose(found.camera_matrix[:2, 2], truth.camera_matrix[:2, 2], atol=3.0)
    assert load_camera_info(simulated_camera_file()).width == 640


def test_the_vision_demo_runs_the_stand_in_with_video_and_hippo_detect_on_it():
    from companion.tools.cli import build_parser
    from companion.tools.run_command import detector_command, stand_in_command

    sitl = stand_in_command("default", 14600, 5100, 90.0, video_port=5600)
    assert sitl[sitl.index("--detections") + 1] == "off"
    assert sitl[sitl.index("--video") + 1] == "tcp://127.0.0.1:5600"
    detect = detector_command(5600, 5100, simulated_camera_file())
    assert detect[detect.index("--source") + 1] == "tcp://127.0.0.1:5600"
    assert detect[detect.index("--send") + 1] == "udp://127.0.0.1:5100"
    parser = build_parser()  # both command lines are ones the CLI accepts
    assert parser.parse_args(sitl[3:]).video == "tcp://127.0.0.1:5600"
    assert parser.parse_args(detect[3:]).latency == 0.05
    assert parser.parse_args(["demo", "--vision"]).vision
