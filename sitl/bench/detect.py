"""``hippo bench detect [--frames 300] [--json]``: ``hippo detect``'s speed on one core.

Rendered 640×480 frames of the stand-in's camera (the shipped calibration and marker layout)
along an approach from 2.5 m to 0.6 m, the ring's face turned up to 40° off the camera's
axis, are written to a YUV4MPEG2 file; ``hippo detect``'s own loop
(:func:`companion.tools.detect_command.run_detector`) then reads them through OpenCV's
``VideoCapture``, estimates each pose and sends each datagram to a loopback UDP socket — the
process pinned to one CPU and OpenCV to one thread. Figures: frames per second of the whole
loop (read, detect, pose, send), the estimator's time per frame (median, 99th percentile),
one frame's latency from grab to datagram sent (median, 99th percentile, max), the frames
with a pose, and the CPU (``lscpu``'s model name). Rendering is not timed.
"""

from __future__ import annotations

import argparse
import math
import os
import socket
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from companion.tools.bench.timing import cpu_model
from sitl.analysis.detection import simulated_setup, view
from sitl.sensors.rendered_camera import write_y4m


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--frames", type=int, default=300, help="frames to detect (300)")
    parser.add_argument("--cpu", type=int, default=None, help="CPU to pin to (the current one)")
    parser.add_argument("--seed", type=int, default=3, help="seed of the views and the noise")


def _pin(cpu: int | None) -> int | None:
    """Pin this process to ``cpu`` (default: one it may run on); the CPU, or None if unsupported."""
    if not hasattr(os, "sched_setaffinity"):
        return None
    allowed = sorted(os.sched_getaffinity(0))
    chosen = allowed[-1] if cpu is None else cpu
    os.sched_setaffinity(0, {chosen})
    return chosen


def run(args: argparse.Namespace) -> dict[str, Any]:
    import cv2

    from companion.tools.detect_command import FrameStamper, run_detector

    if args.frames < 1:
        raise ValueError("--frames must be >= 1")
    renderer, estimator = simulated_setup()
    rng = np.random.default_rng(args.seed)
    distances = np.linspace(2.5, 0.6, args.frames)
    angles = np.radians(40.0) * np.sqrt(rng.random(args.frames))
    frames = (
        renderer.render(*view(float(d), float(a), rng), rng) for d, a in zip(distances, angles)
    )
    previous = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    with tempfile.TemporaryDirectory() as directory:
        video = Path(directory) / "approach.y4m"
        write_y4m(video, frames, 15.0)
        cpu = _pin(args.cpu)
        cv2.setNumThreads(1)
        try:
            capture = cv2.VideoCapture(str(video), cv2.CAP_FFMPEG)
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as receiver:
                receiver.bind(("127.0.0.1", 0))
                receiver.setblocking(False)
                with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sender:
                    address = receiver.getsockname()

                    def send(data: bytes) -> None:
                        sender.sendto(data, address)

                    summary = run_detector(capture, estimator, send, FrameStamper("arrival", 0.0))
            capture.release()
        finally:
            if previous is not None:
                os.sched_setaffinity(0, previous)
    figures = summary.as_dict()
    estimator_ms = np.asarray(summary.detect_seconds) * 1e3
    return {
        "benchmark": "detect",
        "cpu": cpu_model(),
        "pinned_cpu": cpu,
        "opencv": cv2.__version__,
        "frames": summary.frames,
        "frame_size": f"{renderer.intrinsics.width}x{renderer.intrinsics.height}",
        "with_pose": figures["outcomes"].get("ok", 0),
        "frames_per_second": figures["frames_per_second"],
        "estimator_median_ms": float(np.median(estimator_ms)),
        "estimator_p99_ms": float(np.percentile(estimator_ms, 99)),
        "latency_median_ms": figures["latency_median_ms"],
        "latency_p99_ms": figures["latency_p99_ms"],
        "latency_max_ms": figures["latency_max_ms"],
        "sent": summary.sent,
        "approach_m": "2.5 -> 0.6",
        "off_axis_max_deg": math.degrees(float(angles.max())),
    }
