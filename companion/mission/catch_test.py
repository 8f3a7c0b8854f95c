"""The nose against the estimated ring: where it is, and whether its crossing is a catch.

**Catch test** (the simulator's, seen through the estimate; docs/design.md §13): the nose tip
crosses the estimated ring plane in the direction of the normal (from n · (tip − c) < 0 to ≥ 0),
inside the opening with a margin of ``catch_sigma`` standard deviations of the estimate in the
ring plane (ρ + k σ < inner radius), and the tip's velocity relative to the ring is within
``max_approach_angle`` of the normal. (The hull's own clearance of the rim is the sampler's
business: it aims the tip at a disc of radius inner − hull_radius − catch_margin.)

Units SI, world NED, quaternions (w, x, y, z) body → world.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.model.rotations import to_rotation_matrix

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class NoseOffset:
    """The nose tip against the ring plane [m]."""

    side: float
    """Signed distance along the normal (< 0: in front of the ring)."""
    radial: float
    """Distance from the ring's axis."""


def nose_offset(
    position: FloatArray,
    quaternion: FloatArray,
    tip_length: float,
    centre: FloatArray,
    normal: FloatArray,
) -> NoseOffset:
    """Where the nose tip (``tip_length`` [m] ahead of the CoG ``position`` along body x) is
    against the ring at ``centre`` with unit ``normal`` (3,)."""
    x_body = to_rotation_matrix(quaternion)[:, 0]
    offset = np.asarray(position) + tip_length * x_body - np.asarray(centre)
    side = float(offset @ normal)
    return NoseOffset(side, float(np.linalg.norm(offset - side * np.asarray(normal))))


def crossing_verdict(
    offset: NoseOffset,
    velocity: FloatArray,
    ring_velocity: FloatArray,
    normal: FloatArray,
    covariance: FloatArray,
    inner_radius: float,
    catch_sigma: float,
    max_approach_angle: float,
) -> tuple[bool, str]:
    """Whether a crossing of the ring plane at ``offset`` is a catch, and why not.

    ``velocity`` (3,) [m/s] of the nose tip (the hull's rotation included), ``ring_velocity``
    (3,) [m/s], world; ``covariance`` (3, 3) [m²] of the ring's estimated centre;
    ``inner_radius`` [m] of the opening.
    """
    cov = np.asarray(covariance)
    sigma = math.sqrt(max(float(np.trace(cov) - normal @ cov @ normal), 0.0))
    reach = offset.radial + catch_sigma * sigma
    if reach >= inner_radius:
        return False, f"nose {reach:.3f} m from the centre (opening {inner_radius} m)"
    rel = np.asarray(velocity) - np.asarray(ring_velocity)
    speed = float(np.linalg.norm(rel))
    along = float(rel @ normal)
    if along <= 0.0 or speed == 0.0:
        return False, "not moving through the ring"
    angle = math.acos(min(1.0, along / speed))
    if angle > max_approach_angle:
        return False, f"approach angle {math.degrees(angle):.0f}°"
    return True, ""
