"""The simulated camera with pixels: rendered frames for ``hippo detect``'s estimator.

:class:`RenderedCamera` (a vehicle :class:`~sitl.px4.mavlink.vehicle.Sensor`) captures the view
at ``rate`` Hz of vehicle time — the camera's pose (at ``mount_position`` on the nose, looking
along the body's x axis) and the ring's true pose — and hands each :class:`Capture` on:

* to a :class:`FrameDetector` in the lock step: the frame is rendered
  (:class:`~sitl.sensors.rendering.RingRenderer`) and given to the same estimator ``hippo
  detect`` runs; its camera-frame detection (stamped with the capture time) is delivered
  ``latency`` seconds of vehicle time later;
* to a :class:`VideoStream` in ``hippo sitl --video tcp://HOST:PORT``: the frame is rendered
  at once in a thread of its own and sent ``latency`` seconds after the capture as a
  YUV4MPEG2 grey frame over TCP — the stream ``hippo detect --source tcp://HOST:PORT``
  reads with OpenCV's ``VideoCapture``, as it reads GStreamer's ``y4menc ! tcpserversink``.
  A client connecting gets the stream header and every frame from then on; frames rendered
  while no client is connected, or that a client is too slow to take, are dropped (counted),
  and so are frames the renderer could not finish within the latency (``late``): the stream
  keeps the camera's latency, as a real camera's driver does, and a detector stamping frames
  by their arrival stamps them right.
"""

from __future__ import annotations

import math
import queue
import select
import socket
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.estimation.detection_format import RingDetection
from companion.vision.ring_pose import RingPoseEstimator
from sitl.sensors.camera import CameraParams, FrameClock, RingPoseFn, camera_pose, world_ring_pose
from sitl.sensors.rendering import RingRenderer

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Capture:
    """What the camera saw at one instant (world NED)."""

    time: float
    """Vehicle time of the exposure [s]."""
    camera_position: FloatArray
    """(3,) [m]."""
    camera_rotation: FloatArray
    """(3, 3) camera FRD → NED."""
    ring_center: FloatArray | None
    """(3,) [m], None without a ring."""
    ring_normal: FloatArray | None
    """(3,) the ring's passage direction."""

    def render(self, renderer: RingRenderer, rng: np.random.Generator) -> NDArray[np.uint8]:
        """The frame of this view."""
        return renderer.render(
            self.camera_position, self.camera_rotation, self.ring_center, self.ring_normal, rng
        )


class RenderedCamera:
    """Captures the view at the camera's rate and hands it to ``on_capture``."""

    def __init__(
        self,
        params: CameraParams,
        on_capture: Callable[[Capture], object],
        ring_pose: RingPoseFn = world_ring_pose,
    ) -> None:
        self.params = params
        self._on_capture = on_capture
        self._ring_pose = ring_pose
        self._clock = FrameClock(params.rate)
        self.frames = 0

    def update(self, time: float, state: Any, world: Any) -> None:
        """Capture if a frame is due at vehicle time ``time`` [s]."""
        if not self._clock.due(time):
            return
        position, rotation = camera_pose(state, self.params.mount_position)
        pose = self._ring_pose(world, time)
        centre, normal = (None, None) if pose is None else pose
        self.frames += 1
        self._on_capture(Capture(time, position, rotation, centre, normal))

    def close(self) -> None:
        """Nothing to release (the consumer owns its resources)."""


class FrameDetector:
    """The lock step's camera process: render, estimate, deliver after the latency.

    ``deliver`` gets each camera-frame detection (stamped ``clock_origin`` + capture time) at
    the first :meth:`update` at least ``latency`` [s, vehicle time] after the capture.
    ``outcomes`` counts the frames by the estimator's outcome.
    """

    def __init__(
        self,
        renderer: RingRenderer,
        estimator: RingPoseEstimator,
        latency: float,
        deliver: Callable[[RingDetection], object],
        seed: int = 0,
        clock_origin: float = 0.0,
    ) -> None:
        self._renderer = renderer
        self._estimator = estimator
        self._latency = latency
        self._deliver = deliver
        self._rng = np.random.default_rng(seed)
        self._clock_origin = clock_origin
        self._queue: deque[tuple[float, RingDetection]] = deque()
        self._seq = 0
        self.outcomes: Counter[str] = Counter()

    def __call__(self, capture: Capture) -> None:
        result = self._estimator.process(capture.render(self._renderer, self._rng))
        self.outcomes[result.outcome] += 1
        if result.pose is None:
            return
        detection = result.pose.detection(self._clock_origin + capture.time, self._seq)
        self._seq += 1
        self._queue.append((capture.time + self._latency, detection))

    def update(self, time: float) -> None:
        """Deliver every detection due at vehicle time ``time`` [s]."""
        while self._queue and self._queue[0][0] <= time + 1e-9:
            self._deliver(self._queue.popleft()[1])


def parse_video_url(url: str) -> tuple[str, int]:
    """``tcp://HOST:PORT`` -> (HOST, PORT); ValueError naming the URL (PORT 0: any free one)."""
    scheme, sep, rest = url.partition("://")
    host, colon, port_text = rest.rpartition(":")
    if scheme != "tcp" or not sep or not colon or not host or not port_text.isdigit():
        raise ValueError(f"video URL {url!r} must be tcp://HOST:PORT")
    port = int(port_text)
    if not 0 <= port < 65536:
        raise ValueError(f"video URL {url!r}: port must be 0..65535")
    return host.strip("[]"), port


def y4m_header(width: int, height: int, rate: float) -> bytes:
    """The YUV4MPEG2 stream header of grey (mono) frames at ``rate`` [Hz]."""
    numerator, denominator = round(rate * 1000), 1000
    divisor = math.gcd(numerator, denominator)
    return (
        f"YUV4MPEG2 W{width} H{height} F{numerator // divisor}:{denominator // divisor} "
        "Ip A1:1 Cmono\n"
    ).encode("ascii")


def write_y4m(path: str | Path, frames: Iterable[NDArray[np.uint8]], rate: float) -> int:
    """Write grey (H, W) frames as a YUV4MPEG2 file (what ``hippo detect --source`` reads);
    returns how many."""
    count = 0
    with Path(path).open("wb") as out:
        for frame in frames:
            if count == 0:
                out.write(y4m_header(frame.shape[1], frame.shape[0], rate))
            out.write(b"FRAME\n" + np.ascontiguousarray(frame, dtype=np.uint8).tobytes())
            count += 1
    return count


@dataclass
class StreamCounters:
    """What the video stream did."""

    rendered: int = 0
    sent: int = 0
    dropped: int = 0
    """Rendered while no client was connected, or behind a slow one."""
    late: int = 0
    """Not rendered by the time they were due (the renderer behind): dropped."""
    clients: int = 0


class VideoStream:
    """Rendered frames as a YUV4MPEG2 stream over TCP (one client at a time).

    Call :meth:`start`, pass captures (from the vehicle thread; they are queued), then
    :meth:`close`. ``speed`` is the stand-in's vehicle seconds per wall second: the latency
    [s, vehicle time] is waited ``latency / speed`` wall seconds after the capture.
    """

    MAX_QUEUE = 4
    LATE = 0.005
    """A frame rendered more than this [s] after it was due is dropped."""

    def __init__(
        self,
        renderer: RingRenderer,
        address: tuple[str, int],
        rate: float,
        latency: float,
        speed: float = 1.0,
        seed: int = 0,
    ) -> None:
        self._renderer = renderer
        self._address = address
        self._rate = rate
        self._delay = latency / speed
        self._rng = np.random.default_rng(seed)
        self._queue: queue.Queue[tuple[float, Capture] | None] = queue.Queue()
        self._listener: socket.socket | None = None
        self._client: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self.counters = StreamCounters()

    @property
    def address(self) -> tuple[str, int]:
        """The bound (host, port) (after :meth:`start`)."""
        if self._listener is None:
            raise RuntimeError("VideoStream not started")
        name = self._listener.getsockname()
        return str(name[0]), int(name[1])

    def start(self) -> tuple[str, int]:
        """Listen and start the render thread; returns the bound address."""
        family = socket.AF_INET6 if ":" in self._address[0] else socket.AF_INET
        listener = socket.socket(family, socket.SOCK_STREAM | socket.SOCK_CLOEXEC)
        try:
            listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            listener.bind(self._address)
            listener.listen(1)
            listener.setblocking(False)
        except BaseException:
            listener.close()
            raise
        self._listener = listener
        self._thread = threading.Thread(target=self._run, name="video", daemon=True)
        self._thread.start()
        return self.address

    vehicle_clock: Callable[[float], float] | None = None
    """Vehicle time → ``time.monotonic()`` of the vehicle loop's pacing: a frame is then due
    ``latency`` after the instant its capture stands for, also when the loop runs late (as its
    odometry stamps are); None: ``latency`` after the call."""

    def __call__(self, capture: Capture) -> None:
        if self._queue.qsize() >= self.MAX_QUEUE:  # the renderer is behind: skip this frame
            self.counters.dropped += 1
            return
        clock = self.vehicle_clock
        taken = clock(capture.time) if clock is not None else time.monotonic()
        self._queue.put((taken + self._delay, capture))

    def close(self) -> None:
        """Stop the thread and close the sockets (idempotent)."""
        if self._thread is not None:
            self._queue.put(None)
            self._thread.join(timeout=5.0)
            self._thread = None
        for sock in (self._client, self._listener):
            if sock is not None:
                sock.close()
        self._client = self._listener = None

    # ---- the render thread ----
    def _accept(self) -> None:
        assert self._listener is not None
        try:
            readable, _, _ = select.select([self._listener], [], [], 0)
            if not readable:
                return
            client, _ = self._listener.accept()
        except OSError:
            return
        if self._client is not None:
            self._client.close()  # one client at a time: the newest
        client.setblocking(True)
        client.settimeout(1.0)
        try:
            intrinsics = self._renderer.intrinsics
            client.sendall(y4m_header(intrinsics.width, intrinsics.height, self._rate))
        except OSError:
            client.close()
            return
        self._client = client
        self.counters.clients += 1

    def _run(self) -> None:
        while True:
            self._accept()
            try:
                item = self._queue.get(timeout=0.05)
            except queue.Empty:
                continue
            if item is None:
                return
            due, capture = item
            keep_latency = self._delay > 0  # latency 0: each frame as soon as it is drawn
            if keep_latency and time.monotonic() > due:  # behind: it cannot keep the latency
                self.counters.late += 1
                continue
            frame = capture.render(self._renderer, self._rng)
            self.counters.rendered += 1
            wait = due - time.monotonic()
            if keep_latency and wait < -self.LATE:
                self.counters.late += 1
                continue
            if wait > 0:
                time.sleep(wait)
            self._accept()
            if self._client is None:
                self.counters.dropped += 1
                continue
            try:
                self._client.sendall(b"FRAME\n" + frame.tobytes())
                self.counters.sent += 1
            except OSError:  # gone, or too slow for a second: drop it
                self._client.close()
                self._client = None
                self.counters.dropped += 1
