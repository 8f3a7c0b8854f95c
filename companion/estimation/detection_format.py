"""The ring-detection datagram: one JSON object per UDP datagram, versioned.

Shared by the camera pipeline (on the vehicle ``hippo detect``; in simulation ``sitl``'s
simulated camera) and the companion's detection listener, so both sides speak exactly one
format.

Version 1, UTF-8 JSON object, the ring in world NED::

    {
      "v": 1,                                  # schema version (int)
      "stamp": 1765522543.120,                 # capture time, seconds on the shared clock
      "seq": 42,                               # sender's sequence number (int >= 0)
      "frame": "ned",                          # optional; only "ned" (world NED) in version 1
      "position": [1.0, 2.0, 0.7],             # ring centre [m], world NED
      "normal": [0.0, 1.0, 0.0],               # unit ring axis, world NED (approach direction)
      "covariance": [[4e-4, 0, 0], [0, 4e-4, 0], [0, 0, 4e-4]],   # of position [m²]
      "normal_std": 0.05                       # optional: std. dev. of the normal's direction [rad]
    }

Version 2 has the same fields, with ``frame`` required and one of

* ``"ned"``: as version 1;
* ``"camera"``: the ring relative to the camera that saw it, in the camera's FRD frame — x
  along the optical axis (forward), y to the right of the image, z down the image — so that
  a camera looking along the vehicle's nose has the body's axes. ``position`` is the ring
  centre [m] (x > 0: in front of the camera), ``normal`` the unit ring axis pointing away
  from the camera, ``covariance`` in the same frame. The companion places it in the world
  with the camera mount (``[camera]``) and PX4's pose at ``stamp``
  (:mod:`companion.estimation.camera_frame`). OpenCV's optical frame (x right, y down, z
  forward) is *not* this frame: ``hippo detect`` converts at its edge.

``stamp`` is the capture time of the image (not the send time), in seconds of the clock the
sender and receiver share: the wall clock (``time.time()``) on the vehicle and in SITL runs at
real speed. ``covariance`` is optional (the receiver's configured noise is used instead);
``normal`` must be unit length to within :data:`NORMAL_TOLERANCE` and is renormalised.
The ring's normal and its negative describe the same ring; the sender chooses the side to
approach from. A world-frame detection is encoded as version 1 (what older receivers read),
a camera-frame one as version 2.
"""

from __future__ import annotations

import enum
import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

SCHEMA_VERSION = 2
"""The newest version: 2 (frames ``ned`` and ``camera``); version 1 (``ned`` only) is read too."""
VERSIONS = (1, 2)
FRAME_NED = "ned"
"""World NED (PX4's local frame)."""
FRAME_CAMERA = "camera"
"""The camera's FRD frame (x along the optical axis, y right, z down in the image)."""
FRAMES = (FRAME_NED, FRAME_CAMERA)
MAX_DATAGRAM_BYTES = 2048
"""Datagrams larger than this are rejected unread."""
NORMAL_TOLERANCE = 1e-3
"""Allowed deviation of ‖normal‖ from 1."""
MAX_ABS_POSITION = 1000.0
"""Positions with a component beyond this [m] are implausible and rejected."""
MAX_VARIANCE = 100.0
"""Covariance diagonal entries beyond this [m²] are implausible and rejected."""


class RejectReason(enum.Enum):
    """Why a datagram was not accepted as a detection (the listener counts each)."""

    TOO_LARGE = "too_large"
    NOT_UTF8 = "not_utf8"
    NOT_JSON = "not_json"
    NOT_OBJECT = "not_object"
    WRONG_VERSION = "wrong_version"
    MISSING_FIELD = "missing_field"
    UNKNOWN_FIELD = "unknown_field"
    BAD_TYPE = "bad_type"
    NOT_FINITE = "not_finite"
    OUT_OF_RANGE = "out_of_range"
    NOT_UNIT_NORMAL = "not_unit_normal"
    BAD_COVARIANCE = "bad_covariance"
    BAD_FRAME = "bad_frame"


class DetectionFormatError(ValueError):
    """A datagram that is not a valid detection (version 1 or 2); ``reason`` says why."""

    def __init__(self, reason: RejectReason, message: str) -> None:
        super().__init__(f"{reason.value}: {message}")
        self.reason = reason


@dataclass(frozen=True)
class RingDetection:
    """One ring pose measurement in ``frame`` (arrays are read-only float64).

    The ring estimator takes world NED detections only; a camera-frame one is placed in the
    world first (:class:`companion.estimation.camera_frame.CameraPlacement`).
    """

    stamp: float
    """Capture time [s] on the shared clock."""
    position: NDArray[np.float64]
    """Ring centre (3,) [m], in ``frame``."""
    normal: NDArray[np.float64]
    """Unit ring axis (3,), in ``frame``."""
    covariance: NDArray[np.float64] | None = None
    """Position covariance (3, 3) [m²] in ``frame``, or None to use the receiver's default."""
    normal_std: float | None = None
    """Standard deviation of the normal direction [rad], or None for the receiver's default."""
    seq: int = 0
    """Sender's sequence number."""
    frame: str = FRAME_NED
    """``"ned"`` (world NED) or ``"camera"`` (the camera's FRD frame, see the module)."""

    def __post_init__(self) -> None:
        if self.frame not in FRAMES:
            raise ValueError(f"frame must be one of {FRAMES}, got {self.frame!r}")
        pos = np.array(self.position, dtype=np.float64).reshape(3)
        nrm = np.array(self.normal, dtype=np.float64).reshape(3)
        nrm = nrm / np.linalg.norm(nrm)
        pos.setflags(write=False)
        nrm.setflags(write=False)
        object.__setattr__(self, "position", pos)
        object.__setattr__(self, "normal", nrm)
        if self.covariance is not None:
            cov = np.array(self.covariance, dtype=np.float64).reshape(3, 3)
            cov.setflags(write=False)
            object.__setattr__(self, "covariance", cov)


_REQUIRED = ("v", "stamp", "position", "normal")
_OPTIONAL = ("seq", "frame", "covariance", "normal_std")


def encode(detection: RingDetection) -> bytes:
    """Serialise ``detection``: version 1 in world NED, version 2 in the camera frame."""
    obj: dict[str, Any] = {
        "v": 1 if detection.frame == FRAME_NED else 2,
        "stamp": float(detection.stamp),
        "seq": int(detection.seq),
        "frame": detection.frame,
        "position": [float(x) for x in detection.position],
        "normal": [float(x) for x in detection.normal],
    }
    if detection.covariance is not None:
        obj["covariance"] = [[float(x) for x in row] for row in detection.covariance]
    if detection.normal_std is not None:
        obj["normal_std"] = float(detection.normal_std)
    return json.dumps(obj, separators=(",", ":")).encode("utf-8")


def _number(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise DetectionFormatError(RejectReason.BAD_TYPE, f"{name} must be a number")
    try:
        f = float(value)
    except OverflowError:  # a JSON integer literal beyond the float range
        raise DetectionFormatError(RejectReason.OUT_OF_RANGE, f"{name} is too large") from None
    if not math.isfinite(f):
        raise DetectionFormatError(RejectReason.NOT_FINITE, f"{name} is not finite")
    return f


def _vector(name: str, value: Any, length: int) -> list[float]:
    if not isinstance(value, list) or len(value) != length:
        raise DetectionFormatError(RejectReason.BAD_TYPE, f"{name} must be a list of {length}")
    return [_number(f"{name}[{i}]", v) for i, v in enumerate(value)]


def _reject_constant(token: str) -> float:
    raise DetectionFormatError(RejectReason.NOT_FINITE, f"{token} is not a finite number")


def decode(data: bytes) -> RingDetection:
    """Parse and validate one datagram; raises :class:`DetectionFormatError` with a reason.

    Checks: size, UTF-8, JSON object, schema version (1 or 2), required and unknown fields,
    the frame (version 1: ``ned`` only; version 2: ``ned`` or ``camera``, required), types,
    finiteness (NaN/Infinity literals included), position magnitude (in the camera frame: in
    front of the camera), unit normal, symmetric positive semi-definite covariance. Timestamp
    plausibility against the receiver's clock is the receiver's job (it knows the clock).
    """
    if len(data) > MAX_DATAGRAM_BYTES:
        raise DetectionFormatError(RejectReason.TOO_LARGE, f"{len(data)} bytes")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise DetectionFormatError(RejectReason.NOT_UTF8, str(exc)) from None
    try:
        obj = json.loads(text, parse_constant=_reject_constant)
    except DetectionFormatError:
        raise
    except (ValueError, RecursionError) as exc:
        raise DetectionFormatError(RejectReason.NOT_JSON, str(exc)[:80]) from None
    if not isinstance(obj, dict):
        raise DetectionFormatError(RejectReason.NOT_OBJECT, type(obj).__name__)
    version = obj.get("v")
    if isinstance(version, bool) or version not in VERSIONS:
        raise DetectionFormatError(RejectReason.WRONG_VERSION, f"v = {version!r}")
    for key in _REQUIRED:
        if key not in obj:
            raise DetectionFormatError(RejectReason.MISSING_FIELD, key)
    if version == 2 and "frame" not in obj:
        raise DetectionFormatError(RejectReason.MISSING_FIELD, "frame (required in version 2)")
    for key in obj:
        if key not in _REQUIRED and key not in _OPTIONAL:
            raise DetectionFormatError(RejectReason.UNKNOWN_FIELD, str(key)[:40])
    frame = obj.get("frame", FRAME_NED)
    if frame not in (FRAMES if version == 2 else (FRAME_NED,)):
        raise DetectionFormatError(
            RejectReason.BAD_FRAME, f"{repr(frame)[:40]} in version {int(version)}"
        )
    stamp = _number("stamp", obj["stamp"])
    if stamp < 0:
        raise DetectionFormatError(RejectReason.OUT_OF_RANGE, "stamp < 0")
    seq = obj.get("seq", 0)
    if isinstance(seq, bool) or not isinstance(seq, int) or seq < 0:
        raise DetectionFormatError(RejectReason.BAD_TYPE, "seq must be an integer >= 0")
    position = _vector("position", obj["position"], 3)
    if any(abs(x) > MAX_ABS_POSITION for x in position):
        raise DetectionFormatError(RejectReason.OUT_OF_RANGE, "position beyond 1000 m")
    if frame == FRAME_CAMERA and not position[0] > 0.0:
        raise DetectionFormatError(RejectReason.OUT_OF_RANGE, "ring not in front of the camera")
    normal = _vector("normal", obj["normal"], 3)
    norm = math.sqrt(sum(x * x for x in normal))
    if abs(norm - 1.0) > NORMAL_TOLERANCE:
        raise DetectionFormatError(RejectReason.NOT_UNIT_NORMAL, f"‖normal‖ = {norm:.6g}")
    covariance = None
    if "covariance" in obj:
        rows = obj["covariance"]
        if not isinstance(rows, list) or len(rows) != 3:
            raise DetectionFormatError(RejectReason.BAD_TYPE, "covariance must be 3×3")
        cov = np.array([_vector(f"covariance[{i}]", r, 3) for i, r in enumerate(rows)])
        if not np.allclose(cov, cov.T, rtol=1e-6, atol=1e-12):
            raise DetectionFormatError(RejectReason.BAD_COVARIANCE, "not symmetric")
        eig = np.linalg.eigvalsh(cov)
        if eig[0] < -1e-12 or np.max(np.diag(cov)) > MAX_VARIANCE:
            raise DetectionFormatError(RejectReason.BAD_COVARIANCE, "not PSD or implausible")
        covariance = cov
    normal_std = None
    if "normal_std" in obj:
        normal_std = _number("normal_std", obj["normal_std"])
        if not 0.0 < normal_std <= math.pi:
            raise DetectionFormatError(RejectReason.OUT_OF_RANGE, "normal_std not in (0, π]")
    return RingDetection(
        stamp=stamp,
        position=np.array(position),
        normal=np.array(normal),
        covariance=covariance,
        normal_std=normal_std,
        seq=seq,
        frame=frame,
    )
