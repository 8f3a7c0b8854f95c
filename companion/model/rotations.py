"""Unit quaternions and rotation matrices (w, x, y, z; body FRD → world NED), batched.

Shared by the companion (controller, MAVSDK edge) and the simulator. A quaternion ``q`` maps
body vectors to world vectors: ``v_world = R(q) v_body``. Every function accepts a single
quaternion (4,) or a batch (N, 4) (any leading shape) and returns matching shapes. Euler angles
appear only in :func:`quat_from_euler`, for the edges (MAVSDK's Euler setpoints, tests,
scenario files), never inside the planner, controller or simulator.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


def normalize(q: ArrayLike) -> FloatArray:
    """``q / |q|`` (the sign of q is kept); raises ValueError for zero or non-finite q. (..., 4)."""
    a = np.asarray(q, dtype=np.float64)
    norm = np.linalg.norm(a, axis=-1, keepdims=True)
    if np.any(norm < 1e-12) or not np.all(np.isfinite(a)):
        raise ValueError(f"quaternion must be finite and non-zero, got {a!r}")
    return a / norm


def multiply(p: ArrayLike, q: ArrayLike) -> FloatArray:
    """Hamilton product ``p ⊗ q`` (apply q first, then p). (..., 4)."""
    a = np.asarray(p, dtype=np.float64)
    b = np.asarray(q, dtype=np.float64)
    pw, px, py, pz = np.moveaxis(a, -1, 0)
    qw, qx, qy, qz = np.moveaxis(b, -1, 0)
    return np.stack(
        (
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ),
        axis=-1,
    )


def conjugate(q: ArrayLike) -> FloatArray:
    """Inverse of a unit quaternion. (..., 4)."""
    a = np.array(q, dtype=np.float64)
    a[..., 1:] *= -1.0
    return a


def to_rotation_matrix(q: ArrayLike) -> FloatArray:
    """Rotation matrix R (body → world) of a unit quaternion. (..., 3, 3)."""
    a = np.asarray(q, dtype=np.float64)
    w, x, y, z = np.moveaxis(a, -1, 0)
    r = np.empty((*a.shape[:-1], 3, 3))
    r[..., 0, 0] = 1.0 - 2.0 * (y * y + z * z)
    r[..., 0, 1] = 2.0 * (x * y - w * z)
    r[..., 0, 2] = 2.0 * (x * z + w * y)
    r[..., 1, 0] = 2.0 * (x * y + w * z)
    r[..., 1, 1] = 1.0 - 2.0 * (x * x + z * z)
    r[..., 1, 2] = 2.0 * (y * z - w * x)
    r[..., 2, 0] = 2.0 * (x * z - w * y)
    r[..., 2, 1] = 2.0 * (y * z + w * x)
    r[..., 2, 2] = 1.0 - 2.0 * (x * x + y * y)
    return r


def from_rotation_matrix(r: ArrayLike) -> FloatArray:
    """Unit quaternion (w ≥ 0) of a rotation matrix (Shepperd's method, stable). (..., 4)."""
    m = np.asarray(r, dtype=np.float64)
    batch = m.shape[:-2]
    m = m.reshape(-1, 3, 3)
    tr = np.trace(m, axis1=1, axis2=2)
    diag = np.stack((tr, m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]), axis=1)  # (N, 4)
    k = np.argmax(diag, axis=1)
    q = np.empty((m.shape[0], 4))
    for case in range(4):  # four formula branches, each vectorised over its rows
        sel = k == case
        if not np.any(sel):
            continue
        s = m[sel]
        if case == 0:
            t = np.sqrt(1.0 + tr[sel]) * 2.0
            q[sel] = np.stack(
                (
                    0.25 * t,
                    (s[:, 2, 1] - s[:, 1, 2]) / t,
                    (s[:, 0, 2] - s[:, 2, 0]) / t,
                    (s[:, 1, 0] - s[:, 0, 1]) / t,
                ),
                axis=1,
            )
        elif case == 1:
            t = np.sqrt(1.0 + s[:, 0, 0] - s[:, 1, 1] - s[:, 2, 2]) * 2.0
            q[sel] = np.stack(
                (
                    (s[:, 2, 1] - s[:, 1, 2]) / t,
                    0.25 * t,
                    (s[:, 0, 1] + s[:, 1, 0]) / t,
                    (s[:, 0, 2] + s[:, 2, 0]) / t,
                ),
                axis=1,
            )
        elif case == 2:
            t = np.sqrt(1.0 + s[:, 1, 1] - s[:, 0, 0] - s[:, 2, 2]) * 2.0
            q[sel] = np.stack(
                (
                    (s[:, 0, 2] - s[:, 2, 0]) / t,
                    (s[:, 0, 1] + s[:, 1, 0]) / t,
                    0.25 * t,
                    (s[:, 1, 2] + s[:, 2, 1]) / t,
                ),
                axis=1,
            )
        else:
            t = np.sqrt(1.0 + s[:, 2, 2] - s[:, 0, 0] - s[:, 1, 1]) * 2.0
            q[sel] = np.stack(
                (
                    (s[:, 1, 0] - s[:, 0, 1]) / t,
                    (s[:, 0, 2] + s[:, 2, 0]) / t,
                    (s[:, 1, 2] + s[:, 2, 1]) / t,
                    0.25 * t,
                ),
                axis=1,
            )
    q = np.where(q[:, :1] < 0.0, -q, q)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return q.reshape(*batch, 4)


def from_axis_angle(axis: ArrayLike, angle: ArrayLike) -> FloatArray:
    """Quaternion of a rotation by ``angle`` [rad] about ``axis`` (normalised here). (..., 4)."""
    ax = np.asarray(axis, dtype=np.float64)
    norm = np.linalg.norm(ax, axis=-1, keepdims=True)
    if np.any(norm < 1e-12):
        raise ValueError("rotation axis must be non-zero")
    half = 0.5 * np.asarray(angle, dtype=np.float64)[..., None]
    return np.concatenate((np.cos(half), np.sin(half) * ax / norm), axis=-1)


def rotation_angle(q: ArrayLike) -> FloatArray:
    """Angle [rad] in [0, π] of the rotation a unit quaternion describes. (...,)."""
    a = np.asarray(q, dtype=np.float64)
    vec = np.linalg.norm(a[..., 1:], axis=-1)
    return 2.0 * np.arctan2(vec, np.abs(a[..., 0]))


def angle_between(p: ArrayLike, q: ArrayLike) -> FloatArray:
    """Angle [rad] in [0, π] of the rotation from attitude ``p`` to attitude ``q``. (...,)."""
    return rotation_angle(multiply(conjugate(p), q))


def slerp(p: ArrayLike, q: ArrayLike, fraction: float) -> FloatArray:
    """The attitude ``fraction`` (0: p, 1: q) of the way from ``p`` to ``q`` along the shorter
    great arc, at constant angular rate (spherical linear interpolation). (4,)."""
    a = np.asarray(p, dtype=np.float64)
    b = np.asarray(q, dtype=np.float64)
    dot = float(a @ b)
    if dot < 0.0:  # q and -q are one attitude: take the shorter way
        b, dot = -b, -dot
    if dot > 1.0 - 1e-12:  # (nearly) the same attitude: the chord is the arc
        out = a + fraction * (b - a)
        return out / np.linalg.norm(out)
    theta = np.arccos(dot)
    sin_theta = np.sin(theta)
    out = (np.sin((1.0 - fraction) * theta) * a + np.sin(fraction * theta) * b) / sin_theta
    return out / np.linalg.norm(out)


def rotate(q: ArrayLike, v: ArrayLike) -> FloatArray:
    """``R(q) v``: a body vector expressed in the world frame. (..., 3)."""
    r = to_rotation_matrix(q)
    return np.einsum("...ij,...j->...i", r, np.asarray(v, dtype=np.float64))


def quat_from_euler(roll: float, pitch: float, yaw: float) -> FloatArray:
    """Quaternion of ZYX Euler angles [rad] (yaw, then pitch, then roll). Edge use only. (4,)."""
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    return np.array(
        (
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        )
    )


def cross(a: ArrayLike, b: ArrayLike) -> FloatArray:
    """a × b over the last axis (3), broadcasting the others — np.cross's numbers (the same
    products and differences), without its axis handling, which costs ~60 µs a call on small
    arrays (the planner calls it a few times a step)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.shape == b.shape == (3,):  # one pair: the same products on Python floats, faster
        x0, x1, x2 = a.tolist()
        y0, y1, y2 = b.tolist()
        return np.array([x1 * y2 - x2 * y1, x2 * y0 - x0 * y2, x0 * y1 - x1 * y0])
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


_AXES = np.eye(3)
_AXES.setflags(write=False)


def orthonormal_basis(normal: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Unit e1, e2 (..., 3) with (e1, e2, n) right-handed, spanning the plane normal to ``n``.

    ``normal`` (..., 3) must be unit length. e1 = n × a / ‖n × a‖ with ``a`` the world axis
    least aligned with n (no singular direction), e2 = n × e1.
    """
    n = np.asarray(normal, dtype=np.float64)
    helper = _AXES[np.argmin(np.abs(n), axis=-1)]  # the one-hot rows of that axis
    e1 = cross(n, helper)
    e1 /= np.linalg.norm(e1, axis=-1, keepdims=True)
    return e1, cross(n, e1)
