"""The camera with pixels: captures at the camera's rate, the lock step's detector, the video
stream that ``hippo detect`` reads over TCP."""

from __future__ import annotations

import threading
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("cv2")  # the vision extra (CI installs it)

from companion.estimation.detection_format import FRAME_CAMERA
from sitl.analysis.detection import LOOKING_EAST, simulated_setup
from sitl.sensors.camera import CameraParams
from sitl.sensors.rendered_camera import (
    Capture,
    FrameDetector,
    RenderedCamera,
    VideoStream,
    parse_video_url,
    y4m_header,
)

EAST_QUATERNION = np.array([np.sqrt(0.5), 0.0, 0.0, np.sqrt(0.5)])  # nose towards +y


def ring_ahead(world, t):
    return np.array([1.0, 1.7, 0.75]), np.array([0.0, 1.0, 0.0])


def test_captures_follow_the_rate_and_detections_arrive_after_the_latency():
    renderer, estimator = simulated_setup()
    delivered = []
    detector = FrameDetector(
        renderer, estimator, 0.05, delivered.append, seed=1, clock_origin=100.0
    )
    camera = RenderedCamera(CameraParams(rate=10.0), detector, ring_pose=ring_ahead)
    state = SimpleNamespace(position=np.array([1.0, 0.5, 0.75]), quaternion=EAST_QUATERNION)
    for k in range(26):  # 0.5 s at 50 Hz
        t = k * 0.02
        camera.update(t, state, None)
        detector.update(t)
    assert camera.frames == 6  # at 0, 0.1, ..., 0.5 s
    assert detector.outcomes["ok"] == 6
    assert [round(d.stamp, 6) for d in delivered] == [100.0, 100.1, 100.2, 100.3, 100.4]
    assert all(d.frame == FRAME_CAMERA for d in delivered)
    # 1 m from the nose camera (0.2 m ahead of the CoG at y = 0.5) to the ring at y = 1.7
    np.testing.assert_allclose(delivered[0].position, [1.0, 0.0, 0.0], atol=3e-3)


def test_video_urls_and_the_stream_header():
    assert parse_video_url("tcp://127.0.0.1:5600") == ("127.0.0.1", 5600)
    for bad in ("udp://127.0.0.1:1", "tcp://127.0.0.1", "tcp://:5", "tcp://h:70000"):
        with pytest.raises(ValueError, match="video URL"):
            parse_video_url(bad)
    assert y4m_header(640, 480, 15.0) == b"YUV4MPEG2 W640 H480 F15:1 Ip A1:1 Cmono\n"


def test_opencv_reads_the_stream_and_the_markers_are_found_in_it():
    import cv2

    renderer, estimator = simulated_setup()
    stream = VideoStream(renderer, ("127.0.0.1", 0), rate=15.0, latency=0.0)
    host, port = stream.start()
    got = threading.Event()
    frames = []

    def read() -> None:
        capture = cv2.VideoCapture(f"tcp://{host}:{port}", cv2.CAP_FFMPEG)
        ok, frame = capture.read()
        capture.release()
        if ok:
            frames.append(frame)
        got.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    view = Capture(0.0, np.array([1.0, 0.5, 0.75]), LOOKING_EAST, *ring_ahead(None, 0.0))
    try:
        for _ in range(400):  # feed frames until the reader has one (at most ~20 s)
            stream(view)
            if got.wait(0.05):
                break
        reader.join(timeout=10.0)
    finally:
        stream.close()
    assert frames, "no frame arrived over TCP"
    assert frames[0].shape[:2] == (480, 640)
    assert estimator.process(frames[0]).outcome == "ok"
    assert stream.counters.clients == 1 and stream.counters.sent >= 1
