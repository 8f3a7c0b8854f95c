"""Camera-frame detections placed in the world with PX4's pose at the capture stamp.

A camera-frame detection (datagram version 2, ``frame = "camera"``) gives the ring relative to
the camera, in the camera's FRD frame (x along the optical axis, y right, z down in the
image). The companion places it in world NED with

* the camera mount (:class:`CameraMountParams`, the ``[camera]`` table): the camera's origin
  in body FRD and the rotation camera FRD → body FRD (identity for a camera looking along the
  nose);
* the vehicle's pose at the detection's capture stamp: PX4's odometry of the last moments
  (:class:`PoseHistory`, by PX4 time) interpolated at the stamp — position linearly, attitude
  along the great arc (slerp) — or, a stamp at most ``max_extrapolation`` past the newest
  odometry, brought forward with its velocity and body rate;
* the clock map (:class:`ClockOffset`): detections are stamped on the companion's wall clock,
  PX4's odometry on PX4's time since boot. The offset wall − PX4 is estimated from the
  odometry itself, as the smallest (receive time − PX4 stamp) of a sliding window: each
  sample is the offset plus that message's transport delay, so the window's minimum is the
  offset plus the *least* delay (a fraction of a millisecond over UDP, the serialisation time
  of one ODOMETRY, ≈ 2.6 ms, on a 921600 Bd serial link), and the window
  (``link.clock_window``, 1 s) follows the two clocks' drift and any step of PX4's clock
  within it. MAVSDK keeps its own TIMESYNC offset internal (``enable_timesync``
  exposes none), and SYSTEM_TIME's Unix time is PX4's real-time clock, which underwater has
  no GPS to set it.

    p_world = p + R(q) (m + R_m c),   n_world = R(q) R_m n_c,
    Σ_world = R Σ_c Rᵀ + σ_θ² (|r|² I − r rᵀ) + σ_p² I + σ_t² u uᵀ

with p, q the vehicle's position and attitude at the stamp, m and R_m the mount, c and n_c the
detection, R = R(q) R_m, r = p_world − p the lever arm from the CoG to the ring, σ_θ
``attitude_std`` (PX4's attitude error, which moves the ring by δθ × r), σ_p
``position_std``, and σ_t ``stamp_std`` the capture stamp's own uncertainty (exposure,
rolling shutter, the grab's jitter), which moves the placed ring by how fast the vehicle's
motion sweeps it: u = v + R(q)(ω × (m + R_m c)) (v, ω the vehicle's velocity and body
rates). A stamp that falls outside the history is refused with a reason
(:data:`PLACEMENT_REASONS`) that the detection listener counts.

Pure numpy, no I/O and no clock of its own: the link feeds the history and the clock map, the
lock-step simulation feeds them from the simulated vehicle.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.estimation.detection_format import FRAME_CAMERA, FRAME_NED, RingDetection
from companion.model.rotations import from_axis_angle, multiply, slerp, to_rotation_matrix
from companion.params import ConfigError, require_finite, require_nonnegative, require_positive

FloatArray = NDArray[np.float64]
Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

NO_POSE = "no_pose"
"""No odometry with a PX4 timestamp yet (or PX4 sends none): the clock is not known."""
BEFORE_POSE_HISTORY = "before_pose_history"
"""The capture stamp is older than the oldest pose kept."""
AFTER_POSE_HISTORY = "after_pose_history"
"""The capture stamp is newer than the newest pose by more than ``max_extrapolation``."""
POSE_GAP = "pose_gap"
"""The poses around the capture stamp are more than ``max_gap`` apart (odometry missing)."""
PLACEMENT_REASONS = (NO_POSE, BEFORE_POSE_HISTORY, AFTER_POSE_HISTORY, POSE_GAP)
"""Why a camera-frame detection could not be placed in the world."""

CLOCK_JUMP = 1.0
"""PX4 time going back by more than this [s] means PX4 restarted: history and clock restart."""


class PlacementError(ValueError):
    """A camera-frame detection that cannot be placed in the world; ``reason`` says why."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(f"{reason}: {message}")
        self.reason = reason


@dataclass(frozen=True)
class CameraMountParams:
    """The ``[camera]`` table: where the camera sits on the vehicle (body FRD, SI, radians)."""

    position: Vec3 = (0.2, 0.0, 0.0)
    """Camera origin (its optical centre) in body FRD [m]: at the nose."""
    quaternion: Quat = (1.0, 0.0, 0.0, 0.0)
    """Rotation camera FRD → body FRD (w, x, y, z): identity for a camera looking along +x_B
    with the image's right along +y_B."""
    max_extrapolation: float = 0.05
    """A capture stamp up to this far [s] past the newest odometry is placed with the
    odometry brought forward (its velocity and body rate); later ones are refused."""
    max_gap: float = 0.1
    """Poses around the stamp further apart than this [s] are not interpolated."""
    max_wait: float = 0.1
    """A detection stamped after the newest odometry waits this long [s] for the odometry of
    its capture instant (then interpolated) before it is extrapolated or refused."""
    attitude_std: float = 0.01
    """Standard deviation of PX4's attitude estimate [rad] per axis, added to the placed
    detection's covariance over the lever arm (and to its normal's std. dev.)."""
    position_std: float = 0.0
    """Standard deviation of PX4's position estimate [m] per axis, added to the covariance
    (0: the ring and the vehicle share PX4's position error, which the catch does not see)."""
    stamp_std: float = 0.01
    """Standard deviation of the capture stamp [s] (exposure, rolling shutter, the grab's
    jitter), added over the vehicle's motion at the stamp."""

    def __post_init__(self) -> None:
        require_finite("camera.position", self.position)
        require_finite("camera.quaternion", self.quaternion)
        norm = math.sqrt(sum(c * c for c in self.quaternion))
        if abs(norm - 1.0) > 1e-3:
            raise ConfigError(f"camera.quaternion must be a unit quaternion, got ‖q‖ = {norm:.6g}")
        require_nonnegative("camera.max_extrapolation", self.max_extrapolation)
        require_positive("camera.max_gap", self.max_gap)
        require_nonnegative("camera.max_wait", self.max_wait)
        require_nonnegative("camera.attitude_std", self.attitude_std)
        require_nonnegative("camera.position_std", self.position_std)
        require_nonnegative("camera.stamp_std", self.stamp_std)

    @property
    def rotation(self) -> FloatArray:
        """(3, 3) camera FRD → body FRD."""
        q = np.asarray(self.quaternion, dtype=np.float64)
        return to_rotation_matrix(q / np.linalg.norm(q))


@dataclass(frozen=True)
class PoseSample:
    """The vehicle's pose at one instant (world NED, body FRD → NED)."""

    position: FloatArray
    """(3,) [m] NED."""
    quaternion: FloatArray
    """(4,) w, x, y, z body FRD → world NED."""
    velocity: FloatArray = field(default_factory=lambda: np.zeros(3))
    """(3,) [m/s] NED."""
    angular_velocity: FloatArray = field(default_factory=lambda: np.zeros(3))
    """(3,) body rates [rad/s] FRD."""


class PoseHistory:
    """PX4's odometry of the last ``duration`` seconds of PX4 time, queried at any instant."""

    def __init__(self, duration: float = 1.5) -> None:
        require_positive("pose history duration", duration)
        self.duration = float(duration)
        self._times: list[float] = []
        self._poses: list[tuple[FloatArray, FloatArray, FloatArray, FloatArray]] = []
        self.restarts = 0
        """Times PX4's clock went back (PX4 restarted) and the history began anew."""

    def __len__(self) -> int:
        return len(self._times)

    @property
    def span(self) -> tuple[float, float] | None:
        """(oldest, newest) PX4 time [s] kept, or None while empty."""
        return (self._times[0], self._times[-1]) if self._times else None

    def add(
        self,
        time: float,
        position: ArrayLike,
        quaternion: ArrayLike,
        velocity: ArrayLike,
        angular_velocity: ArrayLike,
    ) -> None:
        """One odometry sample at PX4 time ``time`` [s]: position (3,) NED [m], unit quaternion
        (4,) body → NED, velocity (3,) NED [m/s], body rates (3,) FRD [rad/s]. A sample not newer
        than the newest is ignored (a repeat); one more than :data:`CLOCK_JUMP` older restarts
        the history (PX4 rebooted)."""
        if not math.isfinite(time):
            return
        if self._times and time <= self._times[-1]:
            if time < self._times[-1] - CLOCK_JUMP:
                self._times.clear()
                self._poses.clear()
                self.restarts += 1
            else:
                return
        sample = tuple(np.array(a, dtype=np.float64) for a in (position, quaternion, velocity))
        rates = np.array(angular_velocity, dtype=np.float64)
        self._times.append(float(time))
        self._poses.append((sample[0], sample[1], sample[2], rates))
        cut = bisect.bisect_left(self._times, time - self.duration)
        if cut > 0:
            del self._times[:cut]
            del self._poses[:cut]

    def at(self, time: float, max_extrapolation: float, max_gap: float) -> PoseSample:
        """The pose at PX4 time ``time`` [s]; PlacementError if it is outside the history."""
        times = self._times
        if not times:
            raise PlacementError(NO_POSE, "no odometry with a PX4 timestamp received yet")
        if time < times[0]:
            raise PlacementError(
                BEFORE_POSE_HISTORY, f"{times[0] - time:.3f} s before the oldest pose kept"
            )
        if time >= times[-1]:
            ahead = time - times[-1]
            if ahead > max_extrapolation:
                raise PlacementError(
                    AFTER_POSE_HISTORY, f"{ahead:.3f} s after the newest pose received"
                )
            p, q, v, w = self._poses[-1]
            speed = float(np.linalg.norm(w))
            if speed * ahead > 1e-12:
                q = multiply(q, from_axis_angle(w, speed * ahead))  # body rates: right product
            return PoseSample(p + v * ahead, q, v, w)
        i = bisect.bisect_right(times, time)  # times[i-1] <= time < times[i]
        t0, t1 = times[i - 1], times[i]
        if t1 - t0 > max_gap:
            raise PlacementError(POSE_GAP, f"no odometry for {t1 - t0:.3f} s around the stamp")
        (p0, q0, v0, w0), (p1, q1, v1, w1) = self._poses[i - 1], self._poses[i]
        f = (time - t0) / (t1 - t0)
        return PoseSample(
            p0 + f * (p1 - p0), slerp(q0, q1, f), v0 + f * (v1 - v0), w0 + f * (w1 - w0)
        )


class ClockOffset:
    """The companion's clock against PX4's: ``wall = px4_time + offset``.

    ``offset`` is the smallest ``received − px4_time`` of the samples of the last ``window``
    seconds of PX4 time (a sliding minimum, amortised O(1) per sample).
    """

    def __init__(self, window: float = 1.0) -> None:
        require_positive("clock window", window)
        self.window = float(window)
        self._candidates: deque[tuple[float, float]] = deque()  # (px4_time, offset), rising
        self._last_px4: float | None = None

    def add(self, received: float, px4_time: float) -> None:
        """One message stamped ``px4_time`` [s, PX4] received at ``received`` [s, wall]."""
        if not (math.isfinite(received) and math.isfinite(px4_time)):
            return
        if self._last_px4 is not None and px4_time < self._last_px4 - CLOCK_JUMP:
            self._candidates.clear()  # PX4 restarted: its clock began anew
        self._last_px4 = px4_time
        offset = received - px4_time
        candidates = self._candidates
        while candidates and candidates[-1][1] >= offset:
            candidates.pop()
        candidates.append((px4_time, offset))
        while candidates[0][0] < px4_time - self.window:
            candidates.popleft()

    @property
    def offset(self) -> float | None:
        """wall − PX4 time [s], or None before the first sample."""
        return self._candidates[0][1] if self._candidates else None

    def to_px4(self, wall: float) -> float:
        """PX4 time [s] of the wall-clock time ``wall`` [s]; PlacementError before any sample."""
        offset = self.offset
        if offset is None:
            raise PlacementError(NO_POSE, "PX4's clock is not known yet (no odometry)")
        return wall - offset


def place(detection: RingDetection, pose: PoseSample, mount: CameraMountParams) -> RingDetection:
    """The camera-frame ``detection`` in world NED, seen from the vehicle at ``pose``."""
    R_wb = to_rotation_matrix(pose.quaternion)
    R = R_wb @ mount.rotation  # camera FRD → NED
    in_body = np.asarray(mount.position, dtype=np.float64) + mount.rotation @ detection.position
    lever = R_wb @ in_body
    covariance = None
    if detection.covariance is not None:
        covariance = R @ detection.covariance @ R.T
        sa, sp, st = mount.attitude_std, mount.position_std, mount.stamp_std
        covariance += sa * sa * (float(lever @ lever) * np.eye(3) - np.outer(lever, lever))
        covariance += sp * sp * np.eye(3)
        sweep = pose.velocity + R_wb @ np.cross(pose.angular_velocity, in_body)
        covariance += st * st * np.outer(sweep, sweep)
        covariance = 0.5 * (covariance + covariance.T)
    normal_std = detection.normal_std
    if normal_std is not None:
        normal_std = math.hypot(normal_std, mount.attitude_std)
    return RingDetection(
        stamp=detection.stamp,
        position=pose.position + lever,
        normal=R @ detection.normal,
        covariance=covariance,
        normal_std=normal_std,
        seq=detection.seq,
        frame=FRAME_NED,
    )


class CameraPlacement:
    """World NED detections from any: camera-frame ones placed with the pose at their stamp,
    world-frame ones passed through. Raises :class:`PlacementError` (with its reason)."""

    def __init__(
        self,
        mount: CameraMountParams,
        history: PoseHistory,
        clock: ClockOffset,
    ) -> None:
        self.mount = mount
        self.history = history
        self.clock = clock

    def __call__(self, detection: RingDetection) -> RingDetection:
        if detection.frame != FRAME_CAMERA:
            return detection
        px4_time = self.clock.to_px4(detection.stamp)
        pose = self.history.at(px4_time, self.mount.max_extrapolation, self.mount.max_gap)
        return place(detection, pose, self.mount)
