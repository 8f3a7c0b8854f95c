"""Ring state estimation: fuse ring detections and predict the ring's pose at future times.

Pure module: no I/O, no clock. Every time is passed in explicitly, in seconds on the clock of
the detections' ``stamp`` (see :mod:`companion.estimation.detection_format`).
World frame NED, SI units, radians.

Two independent filters make up one track:

* **Position** — a filterpy :class:`~filterpy.kalman.KalmanFilter` over the ring centre with
  one of three motion models (``RingEstimatorParams.motion_model``):

  - ``constant_velocity``, state ``[p, v]`` (6), white-noise acceleration;
  - ``constant_acceleration``, state ``[p, v, a]`` (9), white-noise jerk;
  - ``circular`` (default), state ``[p, v, Ω]`` (9): the velocity turns at a constant angular
    velocity, ``ṗ = v, v̇ = Ω × v, Ω̇ = 0`` (random-walk noise on v and Ω). This is circular motion in
    a plane of any orientation. It is *non-linear* (``Ω × v`` is a product of two states, and
    the flow ``exp(t[Ω]×)`` is trigonometric in ``‖Ω‖``), so no transition matrix exists
    unless Ω were known in advance. The prediction therefore uses the unscented transform
    (filterpy's :class:`~filterpy.kalman.MerweScaledSigmaPoints` with α = 1, β = 0, κ = 0:
    the symmetric 2n-point cubature rule, whose covariance is always positive semi-definite)
    over the exact closed-form flow; an EKF would need the Jacobian of that flow including its
    ``‖Ω‖ → 0`` limits, for no benefit at n = 9. The measurement (the ring centre) is linear in
    the state, so the update stays the exact linear Kalman update of the same ``KalmanFilter``.
    ``tests/companion/test_ring_estimator.py`` measures why it matters: after 3 s of 15 Hz
    detections of a ring on a 0.5 m-radius circle at 0.3 m/s, the 1-s-ahead error is 0.07 m
    with this model against 0.18 m with the linear ones (after only 1 s: 0.15 m vs 0.19 m).

* **Normal** — the ring axis ``n`` is a point on the unit sphere that moves along a great
  circle at a constant angular rate ``u`` (a tangent vector, rad/s). Its uncertainty is a
  4-dimensional *error state* ``[δθ, δu]`` in an orthonormal tangent basis ``B`` (3, 2) at
  ``n`` (a second filterpy ``KalmanFilter`` whose mean is reset to zero after every update).
  The nominal ``(n, u, B)`` is moved exactly along the geodesic with parallel transport, the
  error state with the exact linearised (Jacobi-field) transition, and a detection enters as
  the logarithm map ``log_n(z)`` in the basis ``B``. ``n`` is never a free 3-vector, so it
  stays unit to round-off. A ring's normal and its negative are the same ring: a detection
  is flipped to the hemisphere of the estimate before fusing, and the *reported* normal takes
  the side of the latest accepted detection (the sender chooses the approach side).

Track management: a combined chi² gate on the position (3 dof) and normal (2 dof)
innovations rejects outliers; ``reinit_after_rejections`` consecutive rejections restart the
track at the newest detection (the ring was moved); no accepted detection for
``lost_timeout`` makes the track LOST and the next detection starts a fresh track. A track is
TENTATIVE until ``confirm_after_hits`` detections were accepted, then CONFIRMED.

Latency: a detection is fused at its own ``stamp``. Accepted and rejected detections of the
last ``max_latency`` seconds are kept with the filter state after each; one that arrives out
of sequence is inserted at its stamp and the later ones are re-applied (gating included), so
the result equals in-order processing. Detections older than ``max_latency`` (against the
receive time, when given, or the newest detection) are dropped and counted as STALE.
"""

from __future__ import annotations

import bisect
import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal, NamedTuple

import numpy as np
from filterpy.kalman import KalmanFilter, MerweScaledSigmaPoints
from numpy.typing import ArrayLike, NDArray
from scipy.stats import chi2

from companion.estimation.detection_format import FRAME_NED, RingDetection
from companion.model.rotations import cross, orthonormal_basis
from companion.params import (
    ConfigError,
    require_positive,
    require_range,
    section_from_mapping,
)

FloatArray = NDArray[np.float64]
MotionModel = Literal["constant_velocity", "constant_acceleration", "circular"]

_MIN_VARIANCE = 1e-10
"""Floor added to a detection's position covariance [m²] so that R is never singular."""
_SMALL_ANGLE = 1e-2
"""Below this |ω t| [rad] the circular flow uses Taylor series instead of the closed form."""


# --------------------------------------------------------------------------------------------
# parameters


@dataclass(frozen=True)
class RingEstimatorParams:
    """Tuning of the ring estimator (TOML table ``[ring_estimator]``).

    Noise densities are the standard deviations of continuous white noise per √s, i.e. the
    square roots of the power spectral densities.
    """

    motion_model: MotionModel = "circular"
    """Position model: ``constant_velocity``, ``constant_acceleration`` or ``circular``. The
    circular model contains the straight line (Ω = 0) and is the default: predicted over the
    planner's horizons (up to 4 s), a ring on a circle leaves a straight-line prediction by
    tens of centimetres, and the randomized campaign's "no feasible plan" and missed passes
    were mostly such rings (seed 1: 170 of 200 caught with constant_velocity, 191 with
    circular)."""
    acceleration_noise: float = 0.1
    """White-noise acceleration density of the ring centre [m/s² /√Hz = m s^-1.5]
    (constant_velocity and circular models)."""
    jerk_noise: float = 0.2
    """White-noise jerk density [m s^-2.5] (constant_acceleration model)."""
    turn_rate_noise: float = 0.02
    """Random-walk density of the turn rate Ω [rad s^-1.5] (circular model)."""
    position_std: float = 0.02
    """Detection position noise [m] per axis, used when a detection has no covariance."""
    normal_std: float = 0.05
    """Detection normal direction noise [rad], used when a detection has no ``normal_std``."""
    normal_acceleration_noise: float = 0.1
    """White-noise angular acceleration density of the normal [rad s^-1.5]."""
    initial_velocity_std: float = 0.5
    """Prior standard deviation of the ring velocity at track start [m/s]."""
    initial_acceleration_std: float = 0.5
    """Prior standard deviation of the ring acceleration at track start [m/s²]."""
    initial_turn_rate_std: float = 0.5
    """Prior standard deviation of each component of Ω at track start [rad/s]."""
    initial_normal_rate_std: float = 1.0
    """Prior standard deviation of the normal's angular rate at track start [rad/s]."""
    gate_probability: float = 0.999
    """Chi² gate: a detection whose joint innovation (position 3 + normal 2 dof) lies outside
    this probability mass is an outlier."""
    reinit_after_rejections: int = 5
    """This many consecutive gate rejections restart the track at the newest detection."""
    confirm_after_hits: int = 3
    """Accepted detections (the first included) after which a track is CONFIRMED."""
    lost_timeout: float = 1.0
    """No accepted detection for this long [s] makes the track LOST."""
    max_latency: float = 0.5
    """Detections older than this [s] are stale; also the out-of-sequence history window."""

    def __post_init__(self) -> None:
        if self.motion_model not in ("constant_velocity", "constant_acceleration", "circular"):
            raise ConfigError(
                "ring_estimator.motion_model must be one of constant_velocity, "
                f"constant_acceleration, circular, got {self.motion_model!r}"
            )
        for name in (
            "acceleration_noise",
            "jerk_noise",
            "turn_rate_noise",
            "position_std",
            "normal_std",
            "normal_acceleration_noise",
            "initial_velocity_std",
            "initial_acceleration_std",
            "initial_turn_rate_std",
            "initial_normal_rate_std",
            "lost_timeout",
            "max_latency",
        ):
            require_positive(f"ring_estimator.{name}", getattr(self, name))
        require_range("ring_estimator.normal_std", self.normal_std, 0.0, math.pi)
        require_range("ring_estimator.gate_probability", self.gate_probability, 0.5, 1.0 - 1e-12)
        for name in ("reinit_after_rejections", "confirm_after_hits"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"ring_estimator.{name} must be an integer >= 1, got {value!r}")

    @property
    def state_dim(self) -> int:
        """Dimension of the position filter's state."""
        return 6 if self.motion_model == "constant_velocity" else 9

    @property
    def gate_threshold(self) -> float:
        """Squared Mahalanobis distance of the chi² gate (5 degrees of freedom)."""
        return float(chi2.ppf(self.gate_probability, 5))

    @classmethod
    def from_mapping(
        cls, mapping: Mapping[str, Any], where: str = "ring_estimator"
    ) -> RingEstimatorParams:
        """Build from a TOML table; unknown keys, wrong types and bad values raise ConfigError."""
        return section_from_mapping(cls, mapping, where)


# --------------------------------------------------------------------------------------------
# public result types


class TrackState(enum.Enum):
    """What the planner may rely on."""

    NONE = "none"
    """No track: nothing detected yet (or reset)."""
    TENTATIVE = "tentative"
    """A track exists but has fewer than ``confirm_after_hits`` accepted detections."""
    CONFIRMED = "confirmed"
    """A confirmed track with a recent detection."""
    LOST = "lost"
    """No accepted detection for ``lost_timeout``; predictions are old extrapolations."""


class DetectionOutcome(enum.Enum):
    """What :meth:`RingEstimator.add` did with one detection (each is counted)."""

    INITIALISED = "initialised"
    """Started a track (first detection, or the first after the track was lost)."""
    ACCEPTED = "accepted"
    """Passed the gate and was fused."""
    OUTLIER = "outlier"
    """Rejected by the chi² gate."""
    REINITIALISED = "reinitialised"
    """Ended a run of rejections: the track was restarted at this detection."""
    STALE = "stale"
    """Older than ``max_latency``: dropped unfused."""
    DUPLICATE = "duplicate"
    """Same stamp, sequence number and position as a detection already fused: dropped."""


class NoTrackError(RuntimeError):
    """:meth:`RingEstimator.predict` was called while the track state is NONE."""


class RingPrediction(NamedTuple):
    """The ring at K query times (world NED); the first three fields are the planner's."""

    positions: FloatArray
    """Ring centres (K, 3) [m]."""
    normals: FloatArray
    """Unit ring normals (K, 3), on the side of the latest accepted detection."""
    covariances: FloatArray
    """Position covariances (K, 3, 3) [m²]."""
    velocities: FloatArray
    """Ring centre velocities (K, 3) [m/s]."""
    normal_covariances: FloatArray
    """Covariances (K, 3, 3) [rad²] of the normal's direction error, a rank-2 matrix in the
    plane tangent to the normal (its trace is the mean squared angular error)."""
    velocity_covariances: FloatArray
    """Covariances (K, 3, 3) [m²/s²] of the ring centre's velocity."""


# --------------------------------------------------------------------------------------------
# position motion models (vectorised over K time steps)


def _axis_blocks(model: MotionModel, dt: FloatArray, q: float) -> tuple[FloatArray, FloatArray]:
    """Per-axis transition (K, m, m) and process noise (K, m, m) of the linear models.

    ``q`` is the noise density; the noise uses ``|dt|`` so that retrodiction stays PSD.
    """
    k = dt.shape[0]
    a = np.abs(dt)
    m = 2 if model == "constant_velocity" else 3
    f = np.zeros((k, m, m))
    qm = np.empty((k, m, m))
    idx = np.arange(m)
    f[:, idx, idx] = 1.0
    if m == 2:
        f[:, 0, 1] = dt
        qm[:, 0, 0] = a**3 / 3
        qm[:, 0, 1] = qm[:, 1, 0] = a**2 / 2
        qm[:, 1, 1] = a
    else:
        f[:, 0, 1] = f[:, 1, 2] = dt
        f[:, 0, 2] = dt**2 / 2
        qm[:, 0, 0] = a**5 / 20
        qm[:, 0, 1] = qm[:, 1, 0] = a**4 / 8
        qm[:, 0, 2] = qm[:, 2, 0] = a**3 / 6
        qm[:, 1, 1] = a**3 / 3
        qm[:, 1, 2] = qm[:, 2, 1] = a**2 / 2
        qm[:, 2, 2] = a
    return f, q * q * qm


def _kron_i3(blocks: FloatArray) -> FloatArray:
    """(K, m, m) per-axis blocks -> (K, 3m, 3m) for a state ordered [x0(3), x1(3), ...]."""
    k, m, _ = blocks.shape
    full = np.einsum("kij,ab->kiajb", blocks, np.eye(3))
    return full.reshape(k, 3 * m, 3 * m)


def linear_transition(
    model: MotionModel, dt: ArrayLike, noise: float
) -> tuple[FloatArray, FloatArray]:
    """Transition matrices F (K, n, n) and process noise Q (K, n, n) for time steps ``dt``.

    For ``constant_velocity`` (n = 6, ``noise`` = acceleration density) and
    ``constant_acceleration`` (n = 9, ``noise`` = jerk density); state order [p, v(, a)].
    """
    if model == "circular":
        raise ValueError("linear_transition: the circular model has no transition matrix")
    dts = np.atleast_1d(np.asarray(dt, dtype=np.float64))  # (K,)
    f, q = _axis_blocks(model, dts, noise)
    return _kron_i3(f), _kron_i3(q)


def circular_flow(states: FloatArray, dt: FloatArray) -> FloatArray:
    """Exact flow of ``ṗ = v, v̇ = Ω × v, Ω̇ = 0``: states (M, 9) [p, v, Ω] over dt (K,) -> (K, M, 9).

    Rodrigues: with ω = ‖Ω‖, A = Ω × v, C = Ω × A,
    ``v(t) = v + sin(ωt)/ω A + (1 − cos ωt)/ω² C`` and
    ``p(t) = p + v t + (1 − cos ωt)/ω² A + (ωt − sin ωt)/ω³ C`` (series for small ωt).
    """
    p = states[:, 0:3]  # (M, 3)
    v = states[:, 3:6]  # (M, 3)
    w = states[:, 6:9]  # (M, 3)
    a = np.cross(w, v)  # (M, 3)
    c = np.cross(w, a)  # (M, 3)
    omega = np.linalg.norm(w, axis=1)  # (M,)
    t = dt[:, None]  # (K, 1)
    x = omega[None, :] * t  # (K, M)  ω t
    c1 = t * np.sinc(x / np.pi)  # sin(ωt)/ω
    c2 = 0.5 * t * t * np.sinc(x / (2.0 * np.pi)) ** 2  # (1 − cos ωt)/ω²
    small = np.abs(x) < _SMALL_ANGLE
    xs = np.where(small, 1.0, x)
    with np.errstate(divide="ignore", invalid="ignore"):
        g = np.where(small, 1.0 / 6.0 - x * x / 120.0 + x**4 / 5040.0, (xs - np.sin(xs)) / xs**3)
    c3 = t**3 * g  # (ωt − sin ωt)/ω³
    p_new = p[None] + t[..., None] * v[None] + c2[..., None] * a[None] + c3[..., None] * c[None]
    v_new = v[None] + c1[..., None] * a[None] + c2[..., None] * c[None]
    w_new = np.broadcast_to(w[None], p_new.shape)
    return np.concatenate([p_new, v_new, w_new], axis=-1)  # (K, M, 9)


def _circular_noise(dt: FloatArray, accel_noise: float, turn_noise: float) -> FloatArray:
    """Process noise (K, 9, 9) of the circular model: white acceleration on (p, v), Ω walk."""
    _, q_pv = _axis_blocks("constant_velocity", dt, accel_noise)  # (K, 2, 2)
    k = dt.shape[0]
    q = np.zeros((k, 9, 9))
    q[:, 0:6, 0:6] = _kron_i3(q_pv)
    q[:, 6:9, 6:9] = (turn_noise**2 * np.abs(dt))[:, None, None] * np.eye(3)
    return q


_CUBATURE = MerweScaledSigmaPoints(9, alpha=1.0, beta=0.0, kappa=0.0)


def circular_propagate(
    x: FloatArray, cov: FloatArray, dt: FloatArray, accel_noise: float, turn_noise: float
) -> tuple[FloatArray, FloatArray]:
    """Unscented prediction of the circular model.

    x (9,), cov (9, 9), dt (K,) -> means (K, 9), covariances (K, 9, 9).
    """
    sigmas = _CUBATURE.sigma_points(x, 0.5 * (cov + cov.T))  # (19, 9)
    wm = np.asarray(_CUBATURE.Wm)  # (19,)
    wc = np.asarray(_CUBATURE.Wc)  # (19,)
    y = circular_flow(sigmas, dt)  # (K, 19, 9)
    mean = np.einsum("s,ksi->ki", wm, y)  # (K, 9)
    dev = y - mean[:, None, :]  # (K, 19, 9)
    out = np.einsum("s,ksi,ksj->kij", wc, dev, dev) + _circular_noise(dt, accel_noise, turn_noise)
    return mean, out


# --------------------------------------------------------------------------------------------
# the normal on the sphere


def tangent_basis(n: FloatArray) -> FloatArray:
    """An orthonormal basis (3, 2) of the plane tangent to the unit vector ``n`` (3,)."""
    return np.stack(orthonormal_basis(n), axis=1)


def _transport(
    w: FloatArray, n: FloatArray, axis: FloatArray, cos: FloatArray, sin: FloatArray
) -> FloatArray:
    """Parallel-transport tangent vectors along the geodesic from ``n`` towards ``axis``.

    ``w`` (..., 3) tangent at n; ``cos``/``sin`` (K,) of the angle travelled -> (K, ..., 3).
    """
    along = w @ axis  # (...,)
    shift = (cos - 1.0)[:, None] * axis[None] - sin[:, None] * n[None]  # (K, 3)
    extra = (None,) * (w.ndim - 1)
    return w[None] + along[None, ..., None] * shift[(slice(None), *extra, slice(None))]


def normal_flow(
    n: FloatArray, u: FloatArray, basis: FloatArray, dt: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Move the normal along its great circle for dt (K,).

    ``n`` (3,) unit normal, ``u`` (3,) its angular rate (tangent, rad/s), ``basis`` (3, 2).
    Returns normals (K, 3), rates (K, 3), transported bases (K, 3, 2) and the error-state
    transitions (K, 4, 4) for the state [δθ (2), δu (2)] in the basis.
    """
    speed = float(np.linalg.norm(u))
    axis = u / speed if speed > 1e-12 else basis[:, 0]
    if speed <= 1e-12:
        speed = 0.0
    phi = speed * dt  # (K,)
    cos, sin = np.cos(phi), np.sin(phi)
    normals = cos[:, None] * n[None] + sin[:, None] * axis[None]  # (K, 3)
    rates = _transport(u, n, axis, cos, sin)  # (K, 3)
    bases = np.swapaxes(_transport(basis.T, n, axis, cos, sin), 1, 2)  # (K, 3, 2)
    # transition in the (along-track, cross-track) frame: along-track is a shift along the
    # same geodesic, cross-track is the Jacobi field of the sphere (a harmonic oscillator).
    k = dt.shape[0]
    f = np.zeros((k, 4, 4))
    f[:, 0, 0] = 1.0
    f[:, 0, 2] = dt
    f[:, 2, 2] = 1.0
    f[:, 1, 1] = cos
    f[:, 1, 3] = dt * np.sinc(phi / np.pi)  # sin(ωt)/ω
    f[:, 3, 1] = -speed * sin
    f[:, 3, 3] = cos
    # frame coordinates (θa, θc, ua, uc) -> basis coordinates (θ1, θ2, u1, u2)
    rot = np.stack([basis.T @ axis, basis.T @ cross(n, axis)], axis=1)  # (2, 2)
    frame_to_basis = np.zeros((4, 4))
    frame_to_basis[0:2, 0:2] = rot
    frame_to_basis[2:4, 2:4] = rot
    f_basis = frame_to_basis @ f @ frame_to_basis.T  # (K, 4, 4)
    return normals, rates, bases, f_basis


def _normal_noise(dt: FloatArray, noise: float) -> FloatArray:
    """Process noise (K, 4, 4) of the normal's error state (isotropic in the tangent plane)."""
    _, q = _axis_blocks("constant_velocity", dt, noise)  # (K, 2, 2)
    return np.einsum("kij,ab->kiajb", q, np.eye(2)).reshape(-1, 4, 4)


def sphere_log(n: FloatArray, z: FloatArray) -> FloatArray:
    """Tangent vector (3,) at unit ``n`` pointing to unit ``z``, of length the angle [rad]."""
    cos = float(np.dot(n, z))
    w = z - cos * n
    s = float(np.linalg.norm(w))
    if s < 1e-15:
        return np.zeros(3)
    return (math.atan2(s, cos) / s) * w


# --------------------------------------------------------------------------------------------
# the estimator


@dataclass(frozen=True)
class _Snapshot:
    """Everything that defines the track at one instant (immutable copies)."""

    initialised: bool = False
    time: float = 0.0
    x: FloatArray | None = None
    cov: FloatArray | None = None
    normal: FloatArray | None = None
    rate: FloatArray | None = None
    basis: FloatArray | None = None
    normal_cov: FloatArray | None = None
    sign: float = 1.0
    hits: int = 0
    rejections: int = 0
    last_accept: float = -math.inf
    track_id: int = 0


@dataclass
class _Entry:
    detection: RingDetection
    outcome: DetectionOutcome
    after: _Snapshot


class RingEstimator:
    """Track one ring from detections; predict its pose at any future times.

    Not thread-safe; call from one task. ``add`` takes detections in any order.
    """

    def __init__(self, params: RingEstimatorParams | None = None) -> None:
        self.params = params if params is not None else RingEstimatorParams()
        n = self.params.state_dim
        self._kf = KalmanFilter(dim_x=n, dim_z=3)
        self._kf.H = np.hstack([np.eye(3), np.zeros((3, n - 3))])
        self._kfn = KalmanFilter(dim_x=4, dim_z=2)
        self._kfn.H = np.hstack([np.eye(2), np.zeros((2, 2))])
        self._gate = self.params.gate_threshold
        self._counts: dict[DetectionOutcome, int] = dict.fromkeys(DetectionOutcome, 0)
        self._replayed = 0
        self._out_of_order = 0
        self.reset()

    # ---- public API ----
    def reset(self) -> None:
        """Forget the track and the history (counters are kept)."""
        self._base = _Snapshot()
        self._entries: list[_Entry] = []
        self._stamps: list[float] = []
        self._restore(self._base)

    @property
    def time(self) -> float | None:
        """Stamp [s] the state refers to (the newest detection processed), None if no track."""
        return self._cur.time if self._cur.initialised else None

    @property
    def track_id(self) -> int:
        """Increments whenever a new track starts (0: never had one)."""
        return self._cur.track_id

    @property
    def counts(self) -> dict[str, int]:
        """Detections by outcome, plus ``out_of_order`` arrivals and ``replayed`` re-fusions."""
        out = {k.value: v for k, v in self._counts.items()}
        out["out_of_order"] = self._out_of_order
        out["replayed"] = self._replayed
        return out

    @property
    def last_accept_time(self) -> float:
        """Stamp [s] of the last accepted detection (-inf before any)."""
        return self._cur.last_accept

    def state(self, now: float) -> TrackState:
        """The track state at time ``now`` [s]."""
        cur = self._cur
        if not cur.initialised:
            return TrackState.NONE
        if now - cur.last_accept > self.params.lost_timeout:
            return TrackState.LOST
        if cur.hits >= self.params.confirm_after_hits:
            return TrackState.CONFIRMED
        return TrackState.TENTATIVE

    def add(self, detection: RingDetection, now: float | None = None) -> DetectionOutcome:
        """Fuse one detection at its stamp; ``now`` [s] is its receive time (for staleness)."""
        if not isinstance(detection, RingDetection):
            raise TypeError(f"detection must be a RingDetection, got {type(detection).__name__}")
        if detection.frame != FRAME_NED:
            raise ValueError(
                f"the estimator fuses world NED detections only, got frame {detection.frame!r} "
                "(place camera-frame detections in the world first: CameraPlacement)"
            )
        if now is not None and not math.isfinite(now):
            raise ValueError(f"now must be finite, got {now!r}")
        stamp = detection.stamp
        newest = self._stamps[-1] if self._stamps else None
        if (now is not None and now - stamp > self.params.max_latency) or (
            newest is not None and stamp < newest - self.params.max_latency
        ):
            return self._count(DetectionOutcome.STALE)
        lo = bisect.bisect_left(self._stamps, stamp)
        hi = bisect.bisect_right(self._stamps, stamp)
        for e in self._entries[lo:hi]:
            d = e.detection
            if d.seq == detection.seq and np.array_equal(d.position, detection.position):
                return self._count(DetectionOutcome.DUPLICATE)
        if hi == len(self._entries):
            outcome = self._apply(detection)
            self._entries.append(_Entry(detection, outcome, self._cur))
            self._stamps.append(stamp)
            self._count(outcome)
        else:
            self._out_of_order += 1
            self._restore(self._entries[hi - 1].after if hi > 0 else self._base)
            outcome = self._apply(detection)
            self._count(outcome)
            later = self._entries[hi:]
            self._entries[hi:] = [_Entry(detection, outcome, self._cur)]
            self._stamps.insert(hi, stamp)
            for e in later:
                self._counts[e.outcome] -= 1
                e.outcome = self._apply(e.detection)
                e.after = self._cur
                self._count(e.outcome)
                self._replayed += 1
                self._entries.append(e)
        self._prune()
        return outcome

    def predict(self, times: ArrayLike) -> RingPrediction:
        """The ring at absolute times (K,) [s] from the current state; does not change the filter.

        Times before :attr:`time` are retrodicted (model run backwards, noise added as for the
        same forward step: conservative). Raises :class:`NoTrackError` without a track.
        """
        cur = self._cur
        if not cur.initialised:
            raise NoTrackError("no ring track yet (state NONE)")
        t = np.atleast_1d(np.asarray(times, dtype=np.float64))
        if t.ndim != 1 or t.size == 0:
            raise ValueError(f"times must be a non-empty 1-D array, got shape {t.shape}")
        if not np.all(np.isfinite(t)):
            raise ValueError("times must be finite")
        dt = t - cur.time  # (K,)
        assert cur.x is not None and cur.cov is not None
        xs, covs = self._propagate(cur.x, cur.cov, dt)  # (K, n), (K, n, n)
        assert cur.normal is not None and cur.rate is not None and cur.basis is not None
        assert cur.normal_cov is not None
        normals, _, bases, f = normal_flow(cur.normal, cur.rate, cur.basis, dt)
        ncov = f @ cur.normal_cov @ np.swapaxes(f, 1, 2) + _normal_noise(
            dt, self.params.normal_acceleration_noise
        )  # (K, 4, 4)
        ncov_world = bases @ ncov[:, 0:2, 0:2] @ np.swapaxes(bases, 1, 2)  # (K, 3, 3)
        return RingPrediction(
            positions=np.ascontiguousarray(xs[:, 0:3]),
            normals=cur.sign * normals,
            covariances=np.ascontiguousarray(covs[:, 0:3, 0:3]),
            velocities=np.ascontiguousarray(xs[:, 3:6]),
            normal_covariances=ncov_world,
            velocity_covariances=np.ascontiguousarray(covs[:, 3:6, 3:6]),
        )

    # ---- internals ----
    def _count(self, outcome: DetectionOutcome) -> DetectionOutcome:
        self._counts[outcome] += 1
        return outcome

    def _prune(self) -> None:
        if not self._stamps:
            return
        cutoff = self._stamps[-1] - self.params.max_latency
        k = bisect.bisect_left(self._stamps, cutoff)
        if k > 0:
            self._base = self._entries[k - 1].after
            del self._entries[:k]
            del self._stamps[:k]

    def _restore(self, snap: _Snapshot) -> None:
        self._cur = snap
        if snap.initialised:
            assert snap.x is not None and snap.normal_cov is not None
            self._kf.x = snap.x.reshape(-1, 1).copy()
            self._kf.P = np.array(snap.cov)
            self._kfn.x = np.zeros((4, 1))
            self._kfn.P = np.array(snap.normal_cov)

    def _propagate(
        self, x: FloatArray, cov: FloatArray, dt: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        p = self.params
        if p.motion_model == "circular":
            return circular_propagate(x, cov, dt, p.acceleration_noise, p.turn_rate_noise)
        noise = p.acceleration_noise if p.motion_model == "constant_velocity" else p.jerk_noise
        f, q = linear_transition(p.motion_model, dt, noise)
        return f @ x, f @ cov @ np.swapaxes(f, 1, 2) + q

    def _position_noise(self, d: RingDetection) -> FloatArray:
        if d.covariance is not None:
            return np.array(d.covariance) + _MIN_VARIANCE * np.eye(3)
        return self.params.position_std**2 * np.eye(3)

    def _normal_noise_std(self, d: RingDetection) -> float:
        return d.normal_std if d.normal_std is not None else self.params.normal_std

    def _start(self, d: RingDetection, track_id: int) -> None:
        """Initialise a track at detection ``d``."""
        p = self.params
        n = p.state_dim
        x = np.zeros(n)
        x[0:3] = d.position
        cov = np.zeros((n, n))
        cov[0:3, 0:3] = self._position_noise(d)
        cov[3:6, 3:6] = p.initial_velocity_std**2 * np.eye(3)
        if p.motion_model == "constant_acceleration":
            cov[6:9, 6:9] = p.initial_acceleration_std**2 * np.eye(3)
        elif p.motion_model == "circular":
            cov[6:9, 6:9] = p.initial_turn_rate_std**2 * np.eye(3)
        sn = self._normal_noise_std(d)
        ncov = np.diag([sn**2, sn**2, p.initial_normal_rate_std**2, p.initial_normal_rate_std**2])
        normal = np.array(d.normal)
        self._set(
            _Snapshot(
                initialised=True,
                time=d.stamp,
                x=x,
                cov=cov,
                normal=normal,
                rate=np.zeros(3),
                basis=tangent_basis(normal),
                normal_cov=ncov,
                sign=1.0,
                hits=1,
                rejections=0,
                last_accept=d.stamp,
                track_id=track_id,
            )
        )

    def _set(self, snap: _Snapshot) -> None:
        for arr in (snap.x, snap.cov, snap.normal, snap.rate, snap.basis, snap.normal_cov):
            if arr is not None:
                arr.setflags(write=False)
        self._restore(snap)

    def _apply(self, d: RingDetection) -> DetectionOutcome:
        """Fuse ``d`` into the current state (``d`` is not older than the state)."""
        cur = self._cur
        if not cur.initialised or d.stamp - cur.last_accept > self.params.lost_timeout:
            self._start(d, cur.track_id + 1)
            return DetectionOutcome.INITIALISED
        assert cur.x is not None and cur.cov is not None and cur.normal_cov is not None
        assert cur.normal is not None and cur.rate is not None and cur.basis is not None
        dt = np.array([d.stamp - cur.time])
        # --- predict both filters to the detection's stamp
        p = self.params
        if p.motion_model == "circular":
            xs, covs = self._propagate(cur.x, cur.cov, dt)
            self._kf.x = xs[0].reshape(-1, 1)
            self._kf.P = covs[0]
        else:
            noise = p.acceleration_noise if p.motion_model == "constant_velocity" else p.jerk_noise
            f, q = linear_transition(p.motion_model, dt, noise)
            self._kf.predict(F=f[0], Q=q[0])
        normals, rates, bases, fn = normal_flow(cur.normal, cur.rate, cur.basis, dt)
        self._kfn.x = np.zeros((4, 1))
        self._kfn.predict(F=fn[0], Q=_normal_noise(dt, p.normal_acceleration_noise)[0])
        normal, rate, basis = normals[0], rates[0], bases[0]
        # --- joint chi² gate on the position and normal innovations
        r_pos = self._position_noise(d)
        z_pos = np.asarray(d.position)
        y_pos = z_pos - self._kf.x[0:3, 0]
        s_pos = self._kf.P[0:3, 0:3] + r_pos
        side = 1.0 if float(np.dot(d.normal, normal)) >= 0.0 else -1.0
        z_dir = side * np.asarray(d.normal)
        y_nrm = basis.T @ sphere_log(normal, z_dir)  # (2,)
        r_nrm = self._normal_noise_std(d) ** 2 * np.eye(2)
        s_nrm = self._kfn.P[0:2, 0:2] + r_nrm
        d2 = float(y_pos @ np.linalg.solve(s_pos, y_pos) + y_nrm @ np.linalg.solve(s_nrm, y_nrm))
        if not d2 <= self._gate:
            rejections = cur.rejections + 1
            if rejections >= p.reinit_after_rejections:
                self._start(d, cur.track_id + 1)
                return DetectionOutcome.REINITIALISED
            self._set(
                _Snapshot(
                    initialised=True,
                    time=d.stamp,
                    x=self._kf.x[:, 0].copy(),
                    cov=np.array(self._kf.P),
                    normal=normal,
                    rate=rate,
                    basis=basis,
                    normal_cov=np.array(self._kfn.P),
                    sign=cur.sign,
                    hits=cur.hits,
                    rejections=rejections,
                    last_accept=cur.last_accept,
                    track_id=cur.track_id,
                )
            )
            return DetectionOutcome.OUTLIER
        # --- accepted: linear Kalman updates
        self._kf.update(z_pos, R=r_pos)
        self._kfn.update(y_nrm, R=r_nrm)
        delta = self._kfn.x[:, 0]
        normal, rate, basis = _apply_normal_correction(normal, rate, basis, delta[0:2], delta[2:4])
        cov = np.array(self._kf.P)
        ncov = np.array(self._kfn.P)
        self._set(
            _Snapshot(
                initialised=True,
                time=d.stamp,
                x=self._kf.x[:, 0].copy(),
                cov=0.5 * (cov + cov.T),
                normal=normal,
                rate=rate,
                basis=basis,
                normal_cov=0.5 * (ncov + ncov.T),
                sign=side,
                hits=cur.hits + 1,
                rejections=0,
                last_accept=d.stamp,
                track_id=cur.track_id,
            )
        )
        return DetectionOutcome.ACCEPTED


def _apply_normal_correction(
    normal: FloatArray,
    rate: FloatArray,
    basis: FloatArray,
    d_theta: FloatArray,
    d_rate: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Move the nominal normal by the error-state correction and re-tangentialise."""
    e = basis @ d_theta  # (3,) tangent step
    angle = float(np.linalg.norm(e))
    rate = rate + basis @ d_rate
    if angle > 1e-15:
        axis = e / angle
        cos, sin = np.array([math.cos(angle)]), np.array([math.sin(angle)])
        new = math.cos(angle) * normal + math.sin(angle) * axis
        rate = _transport(rate, normal, axis, cos, sin)[0]
        basis = np.swapaxes(_transport(basis.T, normal, axis, cos, sin), 1, 2)[0]
        normal = new
    normal = normal / np.linalg.norm(normal)
    rate = rate - float(np.dot(rate, normal)) * normal
    b1 = basis[:, 0] - float(np.dot(basis[:, 0], normal)) * normal
    b1 /= np.linalg.norm(b1)
    basis = np.stack([b1, cross(normal, b1)], axis=1)
    return normal, rate, basis
