"""Randomized ring-catching scenarios: the conditions a lab run meets, reproducible from a seed.

:func:`generate_cases` draws N :class:`CampaignCase` from one seed; case ``i`` depends only on
``(seed, i)`` (``numpy.random.default_rng([seed, i])``), so any single case can be re-run alone.
Each case is a :class:`~sitl.simulation.scenario.Scenario` plus the simulated vehicle (model
mismatch) and the simulated camera:

* **ring motion** — ``static``, ``bouncing`` (straight line, reflected at a box that keeps the
  ring clear of the tank walls) or ``circular`` (a circle about a random axis); speed uniform up
  to ``max_ring_speed`` (0.3 m/s);
* **ring pose** — centre anywhere in the far part of the tank where the whole motion keeps
  ``ring_margin`` from every wall, the one behind the ring too (no extra water behind it, as in
  a real tank); normal = the tank's long axis (+y) tilted by up to ``max_tilt`` (30°) in a
  random direction; the normal is the direction of a correct passage (docs/design.md §13);
* **vehicle start** — at rest, level, in the near part of the tank, heading within
  ``max_heading_offset`` (±30°) of the ring; the depth difference to the ring follows from
  both depths being drawn over the whole usable depth (up to the tank's);
* **obstacles** — 0 to 2, posts (vertical cylinders over the tank's height) or slowly drifting
  balls (spheres), placed between start and ring but offset from the straight line so that a
  free corridor of ``corridor_width`` always remains (the ring stays reachable);
* **camera** — 15 Hz, 80 ms latency, noise, 10 % dropouts, 2 % outliers;
* **vehicle mismatch** — simulated mass × U(0.8, 1.2), linear damping × U(0.7, 1.3) against the
  companion's nominal model; 1 % positive buoyancy as the nominal vehicle.

Units SI, world NED (x north, y east, z down), radians.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from companion.model.environment import CylinderObstacle, Environment, SphereObstacle, Tank
from companion.model.rotations import from_axis_angle, to_rotation_matrix
from companion.model.vehicle import VehicleParams
from sitl.sensors.camera import CameraParams
from sitl.simulation.scenario import InitialState, Scenario
from sitl.vehicle.world import CatchParams, RingMotion, RingParams

MotionKind = Literal["static", "bouncing", "circular"]
MOTION_KINDS: tuple[MotionKind, ...] = ("static", "bouncing", "circular")


@dataclass(frozen=True)
class CampaignParams:
    """What the randomized scenarios vary, and within which bounds (SI, radians)."""

    tank: Tank = field(default_factory=Tank)
    inner_radius: float = 0.2
    outer_radius: float = 0.25
    max_ring_speed: float = 0.3
    """Largest speed of the ring centre [m/s] (moving kinds draw U(0.05, max))."""
    max_tilt: float = math.radians(30.0)
    """Largest tilt of the ring normal from the tank's long axis [rad]."""
    ring_margin: float = 0.35
    """Distance kept between the ring centre and every wall, over the whole motion [m]."""
    behind_margin: float = 0.0
    """Extra water kept behind the ring (along +y) over the whole motion [m], beyond
    ``ring_margin``: none, as in a real tank (the companion stops with its nose in a ring
    near a wall)."""
    ring_y_min: float = 2.0
    """The ring centre stays at y ≥ this [m] (the far part of the tank)."""
    start_y: tuple[float, float] = (0.4, 1.0)
    """Range of the vehicle's start y [m] (the near part)."""
    start_margin: float = 0.4
    """Distance kept between the start CoG and the side walls, surface and floor [m]."""
    max_heading_offset: float = math.radians(30.0)
    """Largest heading error of the start attitude from the direction to the ring [rad]."""
    max_obstacles: int = 2
    corridor_width: float = 0.35
    """Free half-width kept around the start–ring line by every obstacle [m] (hull included)."""
    camera: CameraParams = field(
        default_factory=lambda: CameraParams(
            rate=15.0, latency=0.08, dropout_probability=0.10, outlier_probability=0.02
        )
    )
    mass_range: tuple[float, float] = (0.8, 1.2)
    damping_range: tuple[float, float] = (0.7, 1.3)


@dataclass(frozen=True)
class CampaignCase:
    """One randomized run: the scenario, the simulated vehicle and camera, and what was drawn."""

    index: int
    seed: int
    scenario: Scenario
    sim_vehicle: VehicleParams
    camera: CameraParams
    factors: dict[str, Any]
    """The drawn conditions, for the breakdowns: motion, line_blocked (the straight line from the
    start to 0.5 m in front of the ring at t = 0 passes an obstacle inflated by the planner's
    CoG clearance), ring_speed, tilt_deg, obstacles, mass_factor, damping_factor,
    depth_difference, heading_offset_deg."""


def generate_cases(
    n: int,
    seed: int = 0,
    params: CampaignParams | None = None,
    nominal: VehicleParams | None = None,
) -> list[CampaignCase]:
    """``n`` reproducible cases from ``seed``; case i depends only on (seed, i)."""
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    p = params or CampaignParams()
    return [generate_case(i, seed, p, nominal) for i in range(n)]


def generate_case(
    index: int,
    seed: int = 0,
    params: CampaignParams | None = None,
    nominal: VehicleParams | None = None,
) -> CampaignCase:
    """Case ``index`` of the campaign ``seed``."""
    p = params or CampaignParams()
    rng = np.random.default_rng([seed, index])
    lo = np.array(p.tank.lower, dtype=float)
    hi = np.array(p.tank.upper, dtype=float)

    # ---- ring motion: the box its centre stays in, then the kind and its parameters
    box_lo = lo + p.ring_margin
    box_hi = hi - p.ring_margin
    box_lo[1] = max(box_lo[1], p.ring_y_min)
    box_hi[1] = hi[1] - max(p.ring_margin, p.behind_margin)
    kind = MOTION_KINDS[int(rng.integers(len(MOTION_KINDS)))]
    speed = 0.0 if kind == "static" else float(rng.uniform(0.05, p.max_ring_speed))
    if kind == "circular":
        axis = _unit(rng.normal(size=3))
        radius = float(rng.uniform(0.1, 0.25))
        span = _circle_extent(axis, radius)
        centre = rng.uniform(box_lo + span, box_hi - span)
        motion_kw: dict[str, Any] = {
            "center": tuple(centre),
            "axis": tuple(axis),
            "radius": radius,
            "angular_speed": float(rng.choice([-1.0, 1.0])) * speed / radius,
            "phase": float(rng.uniform(0.0, 2.0 * math.pi)),
        }
    else:
        centre = rng.uniform(box_lo, box_hi)
        velocity = speed * _unit(rng.normal(size=3))
        motion_kw = {"center": tuple(centre)}
        if kind == "bouncing":
            motion_kw.update(
                velocity=tuple(velocity),
                bounds_lower=tuple(box_lo),
                bounds_upper=tuple(box_hi),
            )
    tilt = float(rng.uniform(0.0, p.max_tilt))
    tilt_axis = _unit(np.array([math.cos(a := rng.uniform(0, 2 * math.pi)), 0.0, math.sin(a)]))
    normal = from_axis_angle(tilt_axis, tilt)
    normal_vec = to_rotation_matrix(normal) @ np.array([0.0, 1.0, 0.0])
    motion = RingMotion(kind=kind, normal=tuple(normal_vec), **motion_kw)
    ring = RingParams(inner_radius=p.inner_radius, outer_radius=p.outer_radius, motion=motion)

    # ---- vehicle start: near part, level, heading within ±max_heading_offset of the ring
    start = np.array(
        [
            rng.uniform(lo[0] + p.start_margin, hi[0] - p.start_margin),
            rng.uniform(*p.start_y),
            rng.uniform(lo[2] + p.start_margin, hi[2] - p.start_margin),
        ]
    )
    ring0 = np.array(motion.center_at(0.0))
    to_ring = ring0 - start
    heading_offset = float(rng.uniform(-p.max_heading_offset, p.max_heading_offset))
    yaw = math.atan2(to_ring[1], to_ring[0]) + heading_offset
    q = from_axis_angle(np.array([0.0, 0.0, 1.0]), yaw)
    initial = InitialState(position=tuple(start), quaternion=tuple(q))

    # ---- obstacles between start and ring, leaving a free corridor
    count = int(rng.integers(p.max_obstacles + 1))  # obstacles that fit nowhere are dropped
    spheres: list[SphereObstacle] = []
    cylinders: list[CylinderObstacle] = []
    for k in range(count):
        point = start + float(rng.uniform(0.3, 0.7)) * to_ring
        post = bool(rng.random() < 0.5)
        radius = float(rng.uniform(0.05, 0.08) if post else rng.uniform(0.06, 0.12))
        offset = _side_offset(rng, to_ring, horizontal=post)
        for side in (offset, -offset):  # the other side when this one leaves the tank
            centre = point + (p.corridor_width + radius) * side
            room = (centre - lo, hi - centre)
            if post and min(room[0][0], room[0][1], room[1][0], room[1][1]) > radius:
                cylinders.append(
                    CylinderObstacle(
                        name=f"post{k}",
                        center=(float(centre[0]), float(centre[1])),
                        radius=radius,
                        z_range=(float(lo[2]), float(hi[2])),
                    )
                )
                break
            if not post and min(room[0].min(), room[1].min()) > radius:
                drift = 0.01 * _unit(np.cross(to_ring, side))  # along the corridor
                spheres.append(
                    SphereObstacle(
                        name=f"ball{k}",
                        center=(float(centre[0]), float(centre[1]), float(centre[2])),
                        radius=radius,
                        velocity=(float(drift[0]), float(drift[1]), float(drift[2])),
                    )
                )
                break
    count = len(spheres) + len(cylinders)
    environment = Environment(tank=p.tank, spheres=tuple(spheres), cylinders=tuple(cylinders))
    scenario = Scenario(
        name=f"campaign-{seed}-{index}",
        description=f"{kind} ring at {speed:.2f} m/s, tilt {math.degrees(tilt):.0f}°, "
        f"{count} obstacles",
        environment=environment,
        ring=ring,
        catch=CatchParams(),
        start=initial,
    )

    # ---- simulated vehicle (mismatch) and camera
    base = nominal or VehicleParams()
    mass_factor = float(rng.uniform(*p.mass_range))
    damping_factor = float(rng.uniform(*p.damping_range))
    sim_vehicle = dataclasses.replace(
        base,
        mass=base.mass * mass_factor,
        linear_damping=(
            base.linear_damping[0] * damping_factor,
            base.linear_damping[1] * damping_factor,
            base.linear_damping[2] * damping_factor,
        ),
    )
    camera = dataclasses.replace(p.camera, seed=int(rng.integers(2**31)))
    factors = {
        "motion": kind,
        "line_blocked": line_blocked(
            start, ring0 - APPROACH_OFFSET * normal_vec, environment, BLOCKING_CLEARANCE
        ),
        "ring_speed": speed,
        "tilt_deg": math.degrees(tilt),
        "obstacles": count,
        "mass_factor": mass_factor,
        "damping_factor": damping_factor,
        "depth_difference": float(ring0[2] - start[2]),
        "heading_offset_deg": math.degrees(heading_offset),
    }
    return CampaignCase(index, seed, scenario, sim_vehicle, camera, factors)


APPROACH_OFFSET = 0.5
"""The straight line to the ring ends this far [m] in front of it (against its normal)."""
BLOCKING_CLEARANCE = VehicleParams().bounding_radius + 0.05
"""The planner's CoG clearance of an obstacle (bounding radius + obstacle margin) [m]."""


def line_blocked(
    start: np.ndarray, end: np.ndarray, environment: Environment, clearance: float
) -> bool:
    """Whether the segment ``start`` → ``end`` (3,) passes an obstacle (at t = 0) inflated by
    ``clearance`` [m]: the breakdown's "straight line blocked" (cylinders over their height)."""
    a, b = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
    s = np.linspace(0.0, 1.0, 201)[:, None]
    points = a + s * (b - a)  # (201, 3): 1 cm apart or less over the tank
    for sphere in environment.spheres:
        gap = np.linalg.norm(points - np.asarray(sphere.center), axis=1) - sphere.radius
        if gap.min() < clearance:
            return True
    for post in environment.cylinders:
        rho = np.linalg.norm(points[:, :2] - np.asarray(post.center), axis=1) - post.radius
        z_lo, z_hi = post.z_range
        below = np.maximum(np.maximum(z_lo - points[:, 2], points[:, 2] - z_hi), 0.0)
        if np.min(np.maximum(rho, 0.0) ** 2 + below**2) < clearance**2:
            return True
    return False


def _unit(v: Any) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


def _circle_extent(axis: np.ndarray, radius: float) -> np.ndarray:
    """Half-extent (3,) per world axis of a circle of ``radius`` normal to unit ``axis``."""
    return radius * np.sqrt(np.clip(1.0 - axis**2, 0.0, None))


def _side_offset(rng: np.random.Generator, direction: np.ndarray, horizontal: bool) -> np.ndarray:
    """A unit vector perpendicular to ``direction`` (horizontal for posts), random side."""
    d = _unit(direction)
    if horizontal:
        side = _unit(np.array([-d[1], d[0], 0.0]))
        return side if rng.random() < 0.5 else -side
    e1 = _unit(np.cross(d, [0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.cross(d, [1.0, 0.0, 0.0]))
    e2 = np.cross(d, e1)
    angle = rng.uniform(0.0, 2.0 * math.pi)
    return math.cos(angle) * e1 + math.sin(angle) * e2
