"""The nose against the estimated ring: where it is, and whether its crossing is a catch.

**Catch test** (the simulator's, seen through the estimate; docs/design.md §13): the nose tip
crosses the ring plane in the direction of the normal, inside the opening, with the tip's
velocity relative to the ring within ``max_approach_angle`` of the normal. The companion sees
the ring only through its estimate, so each of the three keeps a margin of ``catch_sigma`` (k)
standard deviations of that estimate, so that it claims a catch only where the true ring
very probably saw one:

* the crossing: the tip passes k σ_n beyond the estimated plane (σ_n the centre's standard
  deviation along the normal, :func:`crossing_depth`) — not at the plane itself;
* the opening: ρ + k σ_ρ < inner radius (σ_ρ the centre's uncertainty in the ring plane);
* the angle: α + k σ_α ≤ ``max_approach_angle``, with σ_α² the normal's angular variance plus
  the ring velocity's variance across the relative velocity over its squared size.

(The hull's own clearance of the rim is the sampler's business: it aims the tip at a disc of
radius inner − hull_radius − catch_margin.)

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


def crossing_depth(normal: FloatArray, covariance: FloatArray, catch_sigma: float) -> float:
    """How far past the estimated ring plane [m] the nose tip must be to have crossed the true
    one with the catch's confidence: ``catch_sigma`` standard deviations of the estimated
    centre (``covariance`` (3, 3) [m²]) along the unit ``normal`` (3,)."""
    n = np.asarray(normal, dtype=np.float64)
    return catch_sigma * math.sqrt(max(float(n @ np.asarray(covariance) @ n), 0.0))


@dataclass(frozen=True)
class RingUncertainty:
    """The estimate's uncertainty at the crossing, world NED."""

    centre: FloatArray
    """Covariance (3, 3) [m²] of the ring's centre."""
    normal: FloatArray
    """Covariance (3, 3) [rad²] of the normal's direction error (tangent to the normal)."""
    velocity: FloatArray
    """Covariance (3, 3) [m²/s²] of the ring's velocity."""


def crossing_verdict(
    offset: NoseOffset,
    velocity: FloatArray,
    ring_velocity: FloatArray,
    normal: FloatArray,
    uncertainty: RingUncertainty,
    inner_radius: float,
    catch_sigma: float,
    max_approach_angle: float,
) -> tuple[bool, str]:
    """Whether a crossing of the ring plane at ``offset`` (the tip at least
    :func:`crossing_depth` beyond it) is a catch, and why not.

    ``velocity`` (3,) [m/s] of the nose tip (the hull's rotation included), ``ring_velocity``
    (3,) [m/s] and the unit ``normal`` (3,), world; ``inner_radius`` [m] of the opening.
    """
    cov = np.asarray(uncertainty.centre)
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
    direction = rel / speed
    p_v = np.asarray(uncertainty.velocity)
    across = max(float(np.trace(p_v) - direction @ p_v @ direction), 0.0)
    sigma_angle = math.sqrt(max(float(np.trace(uncertainty.normal)), 0.0) + across / speed**2)
    if angle + catch_sigma * sigma_angle > max_approach_angle:
        return False, (
            f"approach angle {math.degrees(angle):.0f}° ± {math.degrees(sigma_angle):.0f}°"
            f" (at most {math.degrees(max_approach_angle):.0f}°)"
        )
    return True, ""
