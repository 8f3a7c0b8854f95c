"""The ring-detection datagram: one JSON object per UDP datagram, versioned.

Shared by the camera pipeline (on the vehicle; in simulation ``sitl``'s simulated camera) and
the companion's detection listener, so both sides speak exactly one format.

Version 1, UTF-8 JSON object::

    {
      "v": 1,                                  # schema version (int)
      "stamp": 1765522543.120,                 # capture time, seconds on the shared clock
      "seq": 42,                               # sender's sequence number (int >= 0)
      "frame": "ned",                          # only "ned" (world NED) is defined
      "position": [1.0, 2.0, 0.7],             # ring centre [m], world NED
      "normal": [0.0, 1.0, 0.0],               # unit ring axis, world NED (approach direction)
      "covariance": [[4e-4, 0, 0], [0, 4e-4, 0], [0, 0, 4e-4]],   # of position [m²]
      "normal_std": 0.05                       # optional: std. dev. of the normal's direction [rad]
    }

``stamp`` is the capture time of the image (not the send time), in seconds of the clock the
sender and receiver share: the wall clock (``time.time()``) on the vehicle and in SITL runs at
real speed. ``covariance`` is optional (the receiver's configured noise is used instead);
``normal`` must be unit length to within :data:`NORMAL_TOLERANCE` and is renormalised.
The ring's normal and its negative describe the same ring; the sender chooses the side to
approach from.
"""

from __future__ import annotations

import enum
import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

SCHEMA_VERSION = 1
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
    """A datagram that is not a valid version-1 detection; ``reason`` says why."""

    def __init__(self, reason: RejectReason, message: str) -> None:
        super().__init__(f"{reason.value}: {message}")
        self.reason = reason


@dataclass(frozen=True)
class RingDetection:
    """One ring pose measurement in world NED (arrays are read-only float64)."""

    stamp: float
    """Capture time [s] on the shared clock."""
    position: NDArray[np.float64]
    """Ring centre (3,) [m], NED."""
    normal: NDArray[np.float64]
    """Unit ring axis (3,), NED."""
    covariance: NDArray[np.float64] | None = None
    """Position covariance (3, 3) [m²], or None to use the receiver's default."""
    normal_std: float | None = None
    """Standard deviation of the normal direction [rad], or None for the receiver's default."""
    seq: int = 0
    """Sender's sequence number."""

    def __post_init__(self) -> None:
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
    """Serialise ``detection`` to one version-1 datagram."""
    obj: dict[str, Any] = {
        "v": SCHEMA_VERSION,
        "stamp": float(detection.stamp),
        "seq": int(detection.seq),
        "frame": "ned",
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

    Checks: size, UTF-8, JSON object, schema version, required and unknown fields, types,
    finiteness (NaN/Infinity literals included), position magnitude, unit normal, symmetric
    positive semi-definite covariance. Timestamp plausibility against the receiver's clock is
    the receiver's job (it knows the clock).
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
    if isinstance(version, bool) or version != SCHEMA_VERSION:
        raise DetectionFormatError(RejectReason.WRONG_VERSION, f"v = {version!r}")
    for key in _REQUIRED:
        if key not in obj:
            raise DetectionFormatError(RejectReason.MISSING_FIELD, key)
    for key in obj:
        if key not in _REQUIRED and key not in _OPTIONAL:
            raise DetectionFormatError(RejectReason.UNKNOWN_FIELD, str(key)[:40])
    if obj.get("frame", "ned") != "ned":
        raise DetectionFormatError(RejectReason.BAD_FRAME, repr(obj.get("frame"))[:40])
    stamp = _number("stamp", obj["stamp"])
    if stamp < 0:
        raise DetectionFormatError(RejectReason.OUT_OF_RANGE, "stamp < 0")
    seq = obj.get("seq", 0)
    if isinstance(seq, bool) or not isinstance(seq, int) or seq < 0:
        raise DetectionFormatError(RejectReason.BAD_TYPE, "seq must be an integer >= 0")
    position = _vector("position", obj["position"], 3)
    if any(abs(x) > MAX_ABS_POSITION for x in position):
        raise DetectionFormatError(RejectReason.OUT_OF_RANGE, "position beyond 1000 m")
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
    )
