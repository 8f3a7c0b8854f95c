"""Simulated ring camera: ring pose detections from the simulated world, sent over UDP.

The camera looks along the body x axis from ``mount_position`` (body FRD). At ``rate`` Hz of
vehicle time it captures a frame; the ring is *visible* when its centre is inside the field of
view (``fov_horizontal`` × ``fov_vertical`` around the optical axis), within
``[min_range, max_range]``, and not seen too edge-on (angle between the line of sight and the
ring axis at most ``max_view_angle``). A visible ring is still missed with probability
``dropout_probability``; a detection is an outlier (position off by ``outlier_std`` per axis)
with probability ``outlier_probability``. Position noise grows with range:
``σ = position_noise_std + range_noise_slope · range`` per axis, reported as the covariance
``σ² I``; the normal is tilted by ``normal_noise_std`` (radians, per tangent axis) and its
sign chosen pointing away from the camera (the side the vehicle approaches from).

The datagram (``companion.estimation.detection_format``, version 1) is sent ``latency`` seconds
of vehicle time after the capture, stamped with the capture time on the shared clock
``clock_origin + t`` (at speed 1 this is the wall clock ``time.time()``).

:func:`observe` is the pure numpy core (no I/O, deterministic given the RNG);
:class:`SimulatedCamera` schedules captures, delays and sends them.
"""

from __future__ import annotations

import enum
import math
import socket
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.estimation.detection_format import RingDetection, encode
from companion.model.rotations import orthonormal_basis, to_rotation_matrix
from companion.params import ConfigError, require_nonnegative, require_positive, require_range

FloatArray = NDArray[np.float64]
Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class CameraParams:
    """The simulated camera (TOML section ``sitl.camera``); SI units, radians, body FRD."""

    rate: float = 15.0
    """Frames per second [Hz, vehicle time]."""
    latency: float = 0.05
    """Capture-to-send delay [s]."""
    fov_horizontal: float = math.radians(80.0)
    """Full horizontal field of view [rad]."""
    fov_vertical: float = math.radians(60.0)
    """Full vertical field of view [rad]."""
    min_range: float = 0.1
    """Closest detectable ring centre [m]."""
    max_range: float = 3.0
    """Farthest detectable ring centre [m]."""
    max_view_angle: float = math.radians(80.0)
    """Largest angle between the line of sight and the ring axis that is still detected [rad]."""
    position_noise_std: float = 0.01
    """Position noise per axis at zero range [m]."""
    range_noise_slope: float = 0.01
    """Growth of the position noise per metre of range [m/m]."""
    normal_noise_std: float = 0.03
    """Tilt noise of the normal per tangent axis [rad]."""
    dropout_probability: float = 0.05
    """Probability that a visible ring is not detected in a frame."""
    outlier_probability: float = 0.01
    """Probability that a detection is an outlier."""
    outlier_std: float = 0.5
    """Per-axis position error of an outlier [m]."""
    mount_position: Vec3 = (0.2, 0.0, 0.0)
    """Camera position in body FRD [m] (at the nose), looking along +x_B."""
    seed: int = 0
    """Seed of the camera's random generator (runs are reproducible)."""

    def __post_init__(self) -> None:
        require_positive("sitl.camera.rate", self.rate)
        require_nonnegative("sitl.camera.latency", self.latency)
        require_range("sitl.camera.fov_horizontal", self.fov_horizontal, 1e-3, math.pi - 1e-3)
        require_range("sitl.camera.fov_vertical", self.fov_vertical, 1e-3, math.pi - 1e-3)
        require_nonnegative("sitl.camera.min_range", self.min_range)
        require_positive("sitl.camera.max_range", self.max_range)
        if self.min_range >= self.max_range:
            raise ConfigError("sitl.camera.min_range must be below sitl.camera.max_range")
        require_range("sitl.camera.max_view_angle", self.max_view_angle, 0.0, math.pi / 2)
        require_nonnegative("sitl.camera.position_noise_std", self.position_noise_std)
        require_nonnegative("sitl.camera.range_noise_slope", self.range_noise_slope)
        require_range("sitl.camera.normal_noise_std", self.normal_noise_std, 0.0, 1.0)
        require_range("sitl.camera.dropout_probability", self.dropout_probability, 0.0, 1.0)
        require_range("sitl.camera.outlier_probability", self.outlier_probability, 0.0, 1.0)
        require_nonnegative("sitl.camera.outlier_std", self.outlier_std)


class Visibility(enum.Enum):
    """Why a frame did or did not produce a detection."""

    DETECTED = "detected"
    OUTLIER = "outlier"
    OUT_OF_FOV = "out_of_fov"
    OUT_OF_RANGE = "out_of_range"
    EDGE_ON = "edge_on"
    DROPPED = "dropped"
    NO_RING = "no_ring"


_COVARIANCE_FLOOR = 1e-8
"""Variance [m²] reported for a noise-free camera (keeps the covariance positive definite)."""


@dataclass(frozen=True)
class Observation:
    """Outcome of one frame; ``position``/``normal``/``covariance`` set iff detected/outlier."""

    visibility: Visibility
    position: FloatArray | None = None
    """(3,) measured ring centre, NED [m]."""
    normal: FloatArray | None = None
    """(3,) measured unit ring axis, NED, pointing away from the camera."""
    covariance: FloatArray | None = None
    """(3, 3) reported position covariance [m²]."""
    normal_std: float | None = None
    """Reported normal direction std. dev. [rad]."""


def observe(
    params: CameraParams,
    camera_position: FloatArray,
    camera_rotation: FloatArray,
    ring_position: FloatArray,
    ring_normal: FloatArray,
    rng: np.random.Generator,
) -> Observation:
    """Simulate one frame of the camera at ``camera_position`` (3,) NED [m].

    ``camera_rotation`` (3, 3) maps body FRD to NED (the optical axis is its first column);
    ``ring_position`` (3,) and ``ring_normal`` (3,, either sign) are the true ring pose in NED.
    """
    line = np.asarray(ring_position, dtype=np.float64) - camera_position  # (3,)
    rng_dist = float(np.linalg.norm(line))
    if not params.min_range <= rng_dist <= params.max_range:
        return Observation(Visibility.OUT_OF_RANGE)
    in_cam = camera_rotation.T @ line  # (3,) body FRD: x forward, y right, z down
    if in_cam[0] <= 0.0:
        return Observation(Visibility.OUT_OF_FOV)
    azimuth = math.atan2(abs(in_cam[1]), in_cam[0])
    elevation = math.atan2(abs(in_cam[2]), in_cam[0])
    if azimuth > params.fov_horizontal / 2 or elevation > params.fov_vertical / 2:
        return Observation(Visibility.OUT_OF_FOV)
    normal = np.asarray(ring_normal, dtype=np.float64)
    normal = normal / np.linalg.norm(normal)
    sight = line / rng_dist
    if float(normal @ sight) < 0.0:
        normal = -normal  # the side facing away from the camera: the approach direction
    if math.acos(min(1.0, float(normal @ sight))) > params.max_view_angle:
        return Observation(Visibility.EDGE_ON)
    if rng.random() < params.dropout_probability:
        return Observation(Visibility.DROPPED)
    sigma = params.position_noise_std + params.range_noise_slope * rng_dist
    measured = ring_position + sigma * rng.standard_normal(3)
    visibility = Visibility.DETECTED
    if rng.random() < params.outlier_probability:
        measured = measured + params.outlier_std * rng.standard_normal(3)
        visibility = Visibility.OUTLIER
    t1, t2 = orthonormal_basis(normal)
    tilt = params.normal_noise_std * rng.standard_normal(2)
    measured_normal = normal + tilt[0] * t1 + tilt[1] * t2
    measured_normal /= np.linalg.norm(measured_normal)
    covariance = np.eye(3) * max(sigma * sigma, _COVARIANCE_FLOOR)
    return Observation(
        visibility=visibility,
        position=measured,
        normal=measured_normal,
        covariance=covariance,
        normal_std=params.normal_noise_std if params.normal_noise_std > 0 else None,
    )


def parse_detection_url(url: str) -> tuple[str, int]:
    """``udp://HOST:PORT`` -> (HOST, PORT); ValueError naming the URL."""
    scheme, sep, rest = url.partition("://")
    host, colon, port_text = rest.rpartition(":")
    if scheme != "udp" or not sep or not colon or not host or not port_text.isdigit():
        raise ValueError(f"detection URL {url!r} must be udp://HOST:PORT")
    port = int(port_text)
    if not 0 < port < 65536:
        raise ValueError(f"detection URL {url!r}: port must be 1..65535")
    return host, port


RingPoseFn = Callable[[Any, float], tuple[FloatArray, FloatArray] | None]
"""(world, t) -> (ring centre (3,) NED [m], ring axis (3,) NED) at vehicle time t [s], or None
when there is no ring."""


def world_ring_pose(world: Any, t: float) -> tuple[FloatArray, FloatArray] | None:
    """Ring pose from a :class:`sitl.vehicle.world.World` (``world.ring(t)``); None without ring."""
    pose = world.ring(t)
    if pose is None:
        return None
    return np.asarray(pose.center, dtype=np.float64), np.asarray(pose.normal, dtype=np.float64)


@dataclass
class CameraCounters:
    """Frame statistics by outcome, and datagrams sent."""

    frames: int = 0
    sent: int = 0
    send_errors: int = 0
    by_visibility: dict[str, int] | None = None

    def count(self, visibility: Visibility) -> None:
        if self.by_visibility is None:
            self.by_visibility = {}
        self.by_visibility[visibility.value] = self.by_visibility.get(visibility.value, 0) + 1


class FrameClock:
    """When a camera running at ``rate`` Hz of vehicle time captures: :meth:`due` is True once
    per frame period (the first at the first call); frames missed by large steps are skipped."""

    def __init__(self, rate: float) -> None:
        self.period = 1.0 / rate
        self._next: float | None = None

    def due(self, time: float) -> bool:
        """Whether a frame is captured at vehicle time ``time`` [s] (then the next is scheduled)."""
        if self._next is None:
            self._next = time
        if time + 1e-9 < self._next:
            return False
        self._next += self.period
        if self._next <= time:  # fell behind (large steps): skip the missed frames
            self._next = time + self.period
        return True


def camera_pose(state: Any, mount_position: Vec3) -> tuple[FloatArray, FloatArray]:
    """(camera position (3,) NED [m], camera FRD → NED (3, 3)) of a camera at
    ``mount_position`` (body FRD) looking along the body's x axis."""
    rotation = to_rotation_matrix(np.asarray(state.quaternion, dtype=np.float64))
    position = np.asarray(state.position, dtype=np.float64) + rotation @ np.array(mount_position)
    return position, rotation


class SimulatedCamera:
    """Captures frames on the vehicle's clock and delivers the detections after the latency.

    A :class:`~sitl.px4.mavlink.vehicle.Sensor`: call :meth:`update` after each simulation step
    (the vehicle thread does). ``ring_pose`` reads the true ring pose from the world;
    ``clock_origin`` + vehicle time is the ``stamp`` written into each detection. Detections go
    as UDP datagrams to ``destination``, or, with ``deliver``, to that callback instead (no
    socket: the lock-step closed loop of the analysis tools feeds the estimator directly).
    """

    def __init__(
        self,
        params: CameraParams,
        destination: tuple[str, int] | None,
        clock_origin: float,
        ring_pose: RingPoseFn = world_ring_pose,
        deliver: Callable[[RingDetection], object] | None = None,
    ) -> None:
        if (destination is None) == (deliver is None):
            raise ValueError("SimulatedCamera needs exactly one of destination and deliver")
        self.params = params
        self._destination = destination
        self._ring_pose = ring_pose
        self._clock_origin = clock_origin
        self._rng = np.random.default_rng(params.seed)
        self._clock = FrameClock(params.rate)
        self._queue: deque[tuple[float, RingDetection]] = deque()
        self._seq = 0
        self.counters = CameraCounters()
        self._deliver = deliver
        self._sock: socket.socket | None = None
        if deliver is None:
            self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._sock.setblocking(False)

    def close(self) -> None:
        """Close the socket, if any (pending detections are dropped)."""
        if self._sock is not None:
            self._sock.close()
        self._queue.clear()

    def __enter__(self) -> SimulatedCamera:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def update(self, time: float, state: Any, world: Any) -> None:
        """Capture if a frame is due at vehicle time ``time`` [s]; send due datagrams."""
        if self._clock.due(time):
            self._capture(time, state, world)
        while self._queue and self._queue[0][0] <= time + 1e-9:
            _, detection = self._queue.popleft()
            self._send(detection)

    def _capture(self, time: float, state: Any, world: Any) -> None:
        camera_position, rotation = camera_pose(state, self.params.mount_position)
        pose = self._ring_pose(world, time)
        self.counters.frames += 1
        if pose is None:
            self.counters.count(Visibility.NO_RING)
            return
        ring_position, ring_normal = pose
        obs = observe(self.params, camera_position, rotation, ring_position, ring_normal, self._rng)
        self.counters.count(obs.visibility)
        if obs.position is None or obs.normal is None:
            return
        detection = RingDetection(
            stamp=self._clock_origin + time,
            position=obs.position,
            normal=obs.normal,
            covariance=obs.covariance,
            normal_std=obs.normal_std,
            seq=self._seq,
        )
        self._seq += 1
        self._queue.append((time + self.params.latency, detection))

    def _send(self, detection: RingDetection) -> None:
        if self._deliver is not None:
            self._deliver(detection)
            self.counters.sent += 1
            return
        assert self._sock is not None and self._destination is not None
        try:
            self._sock.sendto(encode(detection), self._destination)
            self.counters.sent += 1
        except OSError:
            self.counters.send_errors += 1
