"""``hippo detect``: ring pose from a camera or a video, sent as camera-frame detections.

Frames come from OpenCV's ``VideoCapture`` (the ``vision`` extra's wheels have FFmpeg and
V4L2, not GStreamer): a V4L2 device (``/dev/video0`` or its index ``0``), a video file, or a
stream FFmpeg opens — e.g. ``tcp://127.0.0.1:5600``, which is what ``hippo sitl --video``
serves and what a GStreamer pipeline ending in ``y4menc ! tcpserversink`` serves. Each frame
goes through :class:`~companion.vision.ring_pose.RingPoseEstimator` (the calibration YAML and
the marker layout), and every pose is sent as one version-2 camera-frame datagram to the
companion's detection port, stamped with the frame's **capture** time:

* ``--stamp arrival`` (default): the wall clock when the frame was grabbed minus
  ``--latency`` (the camera's exposure-to-grab delay, measured once for a camera);
* ``--stamp device``: the V4L2 driver's buffer time (``CAP_PROP_POS_MSEC``, CLOCK_MONOTONIC)
  mapped to the wall clock, minus ``--latency``;
* ``--stamp file``: ``--start`` plus the frame's time in the file (replaying a recording).

One status line a second on stderr (``-q`` silences it), a summary at the end (frames,
frames/s, outcomes, one frame's latency from grab to datagram sent; ``--json``: one JSON
document). SIGINT/SIGTERM stop it after the current frame. ``--calibrate VIDEO`` instead
computes the camera's calibration from a checkerboard video
(:mod:`companion.vision.calibration`).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import signal
import socket
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any

import numpy as np

from companion.estimation.detection_format import encode
from companion.params import ConfigError

log = logging.getLogger("hippo.detect")

EXIT_CODES = """exit status:
  0  the source ended or the command was stopped (signal, --max-frames, --duration)
  1  the source cannot be opened or the detections cannot be sent
  2  bad arguments, calibration file or marker layout"""

STAMPS = ("arrival", "device", "file")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``hippo detect``."""
    parser.add_argument(
        "--source",
        default=None,
        help="camera device (/dev/video0 or 0), video file or stream URL (tcp://HOST:PORT)",
    )
    parser.add_argument(
        "--intrinsics", default=None, metavar="YAML", help="camera calibration (OpenCV or ROS)"
    )
    parser.add_argument(
        "--markers", default=None, metavar="TOML", help="marker layout (the shipped one)"
    )
    parser.add_argument(
        "--send",
        default="udp://127.0.0.1:5005",
        help="udp://HOST:PORT of the companion's detection input",
    )
    parser.add_argument(
        "--bind",
        default=None,
        metavar="HOST:PORT",
        help="send from this address (the companion's detections.source pins it)",
    )
    parser.add_argument("--stamp", choices=STAMPS, default="arrival", help="capture stamp source")
    parser.add_argument(
        "--latency", type=float, default=0.0, help="capture-to-grab delay subtracted [s]"
    )
    parser.add_argument(
        "--start", type=float, default=None, help="--stamp file: the stamp of the file's start"
    )
    parser.add_argument(
        "--open-timeout",
        type=float,
        default=10.0,
        help="keep trying to open a stream URL for this long [s]",
    )
    parser.add_argument("--max-frames", type=int, default=None, help="stop after N frames")
    parser.add_argument("--duration", type=float, default=None, help="stop after S seconds")
    parser.add_argument("--threads", type=int, default=1, help="OpenCV threads (1: one core)")
    parser.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    group = parser.add_argument_group("calibration (--calibrate)")
    group.add_argument(
        "--calibrate", default=None, metavar="VIDEO", help="checkerboard video to calibrate from"
    )
    group.add_argument(
        "--board", default="9x6", help="inner corners per row x per column of the checkerboard"
    )
    group.add_argument("--square", type=float, default=0.025, help="checkerboard square [m]")
    group.add_argument("--out", default=None, help="calibration YAML to write (ROS camera_info)")


def parse_udp(url: str) -> tuple[str, int]:
    """``udp://HOST:PORT`` -> (HOST, PORT); ConfigError naming the URL."""
    scheme, sep, rest = url.partition("://")
    host, colon, port = rest.rpartition(":")
    if scheme != "udp" or not sep or not colon or not host or not port.isdigit():
        raise ConfigError(f"--send must be udp://HOST:PORT, got {url!r}")
    if not 0 < int(port) < 65536:
        raise ConfigError(f"--send: port must be 1..65535, got {url!r}")
    return host.strip("[]"), int(port)


@dataclass
class DetectSummary:
    """What a run of the detector did."""

    frames: int = 0
    """Frames estimated."""
    skipped: int = 0
    """Live frames grabbed while the estimator was busy and replaced by a newer one."""
    sent: int = 0
    send_errors: int = 0
    seconds: float = 0.0
    outcomes: Counter[str] = field(default_factory=Counter)
    latencies: list[float] = field(default_factory=list)
    """Grab to datagram sent, per frame [s]."""
    detect_seconds: list[float] = field(default_factory=list)
    """The estimator's time per frame [s]."""
    released: bool = True
    """Whether the source is free to be released (no grab still running on it)."""

    def as_dict(self) -> dict[str, Any]:
        lat = np.asarray(self.latencies) if self.latencies else np.zeros(1)
        det = np.asarray(self.detect_seconds) if self.detect_seconds else np.zeros(1)
        return {
            "frames": self.frames,
            "skipped": self.skipped,
            "sent": self.sent,
            "send_errors": self.send_errors,
            "seconds": self.seconds,
            "frames_per_second": self.frames / self.seconds if self.seconds > 0 else 0.0,
            "outcomes": dict(self.outcomes),
            "latency_median_ms": float(np.median(lat) * 1e3),
            "latency_p99_ms": float(np.percentile(lat, 99) * 1e3),
            "latency_max_ms": float(lat.max() * 1e3),
            "estimator_median_ms": float(np.median(det) * 1e3),
        }


class FrameStamper:
    """The capture stamp of a grabbed frame [s, wall clock] by the ``--stamp`` rule."""

    def __init__(
        self,
        rule: str,
        latency: float,
        start: float | None = None,
        wall: Callable[[], float] = time.time,
        monotonic: Callable[[], float] = time.monotonic,
    ) -> None:
        if rule not in STAMPS:
            raise ConfigError(f"--stamp must be one of {STAMPS}, got {rule!r}")
        if not (math.isfinite(latency) and latency >= 0):
            raise ConfigError(f"--latency must be >= 0, got {latency}")
        self.rule = rule
        self.latency = latency
        self._wall = wall
        self._monotonic = monotonic
        self.start = wall() if start is None else start

    def __call__(self, grabbed: float, position_ms: float) -> float:
        """``grabbed`` [s, wall] when the frame was grabbed; ``position_ms`` OpenCV's
        ``CAP_PROP_POS_MSEC`` of it."""
        if self.rule == "file":
            return self.start + position_ms / 1000.0
        if self.rule == "device" and position_ms > 0:
            # the driver's CLOCK_MONOTONIC buffer time, on the wall clock
            return position_ms / 1000.0 + (self._wall() - self._monotonic()) - self.latency
        return grabbed - self.latency


def open_source(
    source: str,
    timeout: float = 0.0,
    stop: Callable[[], bool] = lambda: False,
    retry_every: float = 0.5,
) -> Any:
    """An opened ``cv2.VideoCapture`` of ``source``; OSError if it cannot be opened.

    A stream URL (``tcp://…``) is tried again every ``retry_every`` seconds for up to
    ``timeout`` seconds (the server may start after the detector); devices and files once.
    """
    from companion.vision import import_cv2

    cv2 = import_cv2()
    target: int | str = int(source) if source.isdigit() else source
    stream = isinstance(target, str) and "://" in target
    if isinstance(target, str) and not stream and not Path(target).exists():
        raise ConfigError(f"--source {source!r}: no such device or file")
    v4l2 = isinstance(target, int) or source.startswith("/dev/video")
    backend = cv2.CAP_V4L2 if v4l2 else cv2.CAP_FFMPEG
    deadline = time.monotonic() + (timeout if stream else 0.0)
    while True:
        capture = cv2.VideoCapture(target, backend)
        if capture.isOpened():
            return capture
        capture.release()
        if time.monotonic() + retry_every > deadline or stop():
            raise OSError(f"cannot open the video source {source!r}")
        time.sleep(retry_every)


@dataclass(frozen=True)
class Grabbed:
    """One frame as it was grabbed."""

    frame: Any
    wall: float
    """Wall clock when it was grabbed [s]."""
    counter: float
    """``time.perf_counter()`` then [s] (for the latency)."""
    position_ms: float
    """OpenCV's ``CAP_PROP_POS_MSEC`` of it."""


def _grab(capture: Any, cv2: Any, wall: Callable[[], float]) -> Grabbed | None:
    if not capture.grab():
        return None
    counter, grabbed = time.perf_counter(), wall()
    ok, frame = capture.retrieve()
    if not ok:
        return None
    return Grabbed(frame, grabbed, counter, float(capture.get(cv2.CAP_PROP_POS_MSEC)))


class LiveGrabber:
    """Grabs a live source in a thread of its own, keeping only the newest frame.

    A live camera or stream delivers frames whether or not the estimator is done with the
    last one: grabbing them as they come keeps each frame's arrival stamp true (a frame
    waiting in the socket while the estimator works would be stamped late), and the estimator
    always gets the newest frame; the ones it had no time for are counted ``skipped``.
    """

    def __init__(self, capture: Any, cv2: Any, wall: Callable[[], float]) -> None:
        self._capture = capture
        self._cv2 = cv2
        self._wall = wall
        self._newest: Grabbed | None = None
        self._ended = False
        self._condition = threading.Condition()
        self._stop = threading.Event()
        self.skipped = 0
        self._thread = threading.Thread(target=self._run, name="grab", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            grabbed = _grab(self._capture, self._cv2, self._wall)  # releases the GIL inside
            with self._condition:
                if grabbed is None:
                    self._ended = True
                elif self._newest is not None:
                    self.skipped += 1
                self._newest = grabbed if grabbed is not None else self._newest
                self._condition.notify_all()
            if grabbed is None:
                return

    def next(self, stop: Callable[[], bool]) -> Grabbed | None:
        """The newest frame not handed out yet (waiting for one); None once the source ended
        or ``stop()``."""
        with self._condition:
            while self._newest is None and not self._ended:
                if stop():
                    return None
                self._condition.wait(0.1)
            grabbed, self._newest = self._newest, None
            return grabbed

    def close(self, timeout: float = 2.0) -> bool:
        """Stop grabbing; whether the thread ended within ``timeout`` [s] (it ends after its
        current grab, which a stalled stream can hold up: then the capture must not be
        released under it)."""
        self._stop.set()
        self._thread.join(timeout)
        return not self._thread.is_alive()


def run_detector(
    capture: Any,
    estimator: Any,
    send: Callable[[bytes], None],
    stamper: FrameStamper,
    *,
    live: bool = False,
    stop: Callable[[], bool] = lambda: False,
    max_frames: int | None = None,
    duration: float | None = None,
    status: Callable[[DetectSummary], None] | None = None,
    wall: Callable[[], float] = time.time,
) -> DetectSummary:
    """Grab, estimate and send until the source ends, ``stop()`` or a limit; the summary.

    ``live``: grab in a thread of its own and estimate the newest frame (a camera, a stream);
    otherwise every frame in turn (a file).
    """
    from companion.vision import import_cv2

    cv2 = import_cv2()
    summary = DetectSummary()
    started = time.perf_counter()
    next_status = started + 1.0
    seq = 0
    grabber = LiveGrabber(capture, cv2, wall) if live else None
    try:
        while not stop():
            if max_frames is not None and summary.frames >= max_frames:
                break
            if duration is not None and time.perf_counter() - started >= duration:
                break
            grabbed = grabber.next(stop) if grabber is not None else _grab(capture, cv2, wall)
            if grabbed is None:
                break
            result = estimator.process(grabbed.frame)
            summary.frames += 1
            summary.outcomes[result.outcome] += 1
            summary.detect_seconds.append(result.detect_seconds + result.pose_seconds)
            if result.pose is not None:
                stamp = stamper(grabbed.wall, grabbed.position_ms)
                datagram = encode(result.pose.detection(stamp, seq))
                seq += 1
                try:
                    send(datagram)
                    summary.sent += 1
                except OSError as exc:
                    summary.send_errors += 1
                    if summary.send_errors == 1:
                        log.warning("cannot send detections: %s (further errors only counted)", exc)
            summary.latencies.append(time.perf_counter() - grabbed.counter)
            now = time.perf_counter()
            if status is not None and now >= next_status:
                summary.seconds = now - started
                summary.skipped = grabber.skipped if grabber is not None else 0
                status(summary)
                next_status += 1.0
    finally:
        summary.released = grabber.close() if grabber is not None else True
    summary.seconds = time.perf_counter() - started
    summary.skipped = grabber.skipped if grabber is not None else 0
    return summary


def status_line(summary: DetectSummary) -> str:
    """One status line of a running detector."""
    figures = summary.as_dict()
    outcomes = ", ".join(f"{k} {v}" for k, v in sorted(summary.outcomes.items()))
    return (
        f"hippo detect: {summary.frames} frames, {figures['frames_per_second']:.1f}/s, "
        f"{summary.sent} sent ({outcomes or '-'}), latency "
        f"{figures['latency_median_ms']:.1f} ms"
    )


def _sender(destination: tuple[str, int], bind: str | None) -> tuple[socket.socket, Any]:
    family = socket.AF_INET6 if ":" in destination[0] else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
    if bind:
        host, _, port = bind.rpartition(":")
        if not port.isdigit():
            sock.close()
            raise ConfigError(f"--bind must be HOST:PORT, got {bind!r}")
        sock.bind((host.strip("[]") or "127.0.0.1", int(port)))

    def send(data: bytes) -> None:
        sock.sendto(data, destination)

    return sock, send


def run(args: argparse.Namespace) -> int:
    """Entry point of ``hippo detect``."""
    from companion.vision import import_cv2

    logging.basicConfig(
        level=logging.DEBUG if args.verbosity > 0 else logging.INFO,
        stream=sys.stderr,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    cv2 = import_cv2()
    if args.threads < 1:
        raise ConfigError(f"--threads must be >= 1, got {args.threads}")
    cv2.setNumThreads(args.threads)
    if args.calibrate is not None:
        from companion.vision.calibration import calibrate_command

        return calibrate_command(args)
    from companion.vision.camera_model import load_camera_info
    from companion.vision.markers import load_layout
    from companion.vision.ring_pose import RingPoseEstimator

    if args.source is None or args.intrinsics is None:
        raise ConfigError("hippo detect needs --source and --intrinsics (or --calibrate VIDEO)")
    for name in ("max_frames", "duration"):
        value = getattr(args, name)
        if value is not None and not value > 0:
            raise ConfigError(f"--{name.replace('_', '-')} must be > 0, got {value}")
    intrinsics = load_camera_info(args.intrinsics)
    layout = load_layout(args.markers)
    estimator = RingPoseEstimator(intrinsics, layout)
    stamper = FrameStamper(args.stamp, args.latency, args.start)
    destination = parse_udp(args.send)
    stopping = {"now": False}

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stopping["now"] = True

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        capture = open_source(args.source, args.open_timeout, stop=lambda: stopping["now"])
    except BaseException:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        raise
    sock, send = _sender(destination, args.bind)
    quiet = args.verbosity < 0
    if not quiet:
        print(
            f"hippo detect: {args.source} ({intrinsics.width}x{intrinsics.height}, "
            f"{len(layout.markers)} markers) -> {args.send}, stamps {args.stamp}",
            file=sys.stderr,
            flush=True,
        )
    summary: DetectSummary | None = None
    try:
        summary = run_detector(
            capture,
            estimator,
            send,
            stamper,
            live=args.stamp != "file" and not Path(args.source).is_file(),
            stop=lambda: stopping["now"],
            max_frames=args.max_frames,
            duration=args.duration,
            status=None if quiet else lambda s: print(status_line(s), file=sys.stderr, flush=True),
        )
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        sock.close()
        if summary is None or summary.released:
            capture.release()
    figures = summary.as_dict()
    if args.json:
        print(json.dumps(figures, sort_keys=True))
    else:
        width = max(len(k) for k in figures)
        for key, value in figures.items():
            text = f"{value:.2f}" if isinstance(value, float) else str(value)
            print(f"{key:<{width}}  {text}")
    return 0
