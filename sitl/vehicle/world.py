"""The simulated world: tank walls, obstacles, the moving ring and the catch test.

Frames and units: world NED [m] (z down, z = 0 at the surface), seconds, radians. The tank and
obstacles are :mod:`companion.model.environment`'s (the planner checks against the same geometry).

**Hull.** For contacts the vehicle is a capsule: the segment from the tail
(``tip_length − length`` along x_B) to the nose tip (``tip_length``), radius ``hull_radius``.

**Walls.** After every physics step the capsule is tested against the six walls (the surface
``z = lower_z`` counts as a wall). A penetrating vehicle is moved back along the wall normal to
touch the wall, and the velocity component into the wall is removed (a perfectly inelastic,
frictionless stop): it is stopped *at* the wall, never passes through. The first step of each
contact is reported as a :class:`WallCollision` with the speed into the wall at impact; a
contact ends when the hull is more than ``CONTACT_HYSTERESIS`` away again.

**Obstacles.** Spheres and vertical cylinders (static or constant-velocity, from
:class:`companion.model.environment.Environment`) are handled the same way, relative to the
obstacle's own velocity. A cylinder contact is computed with its side surface (the closest
point of the hull axis to the cylinder axis, if it lies within the cylinder's height extended
by the hull radius); its flat ends count as side contacts — adequate for tank-height posts.

**Ring.** A ring has a pose (centre, unit normal = the direction of a correct passage), an
inner and an outer radius, and a motion (:class:`RingMotion`: static, linear, bouncing,
circular, scripted). **Catch test**: during a physics step the nose tip crosses the ring plane
(relative motion, the ring pose evaluated at both ends of the step); at the interpolated
crossing point with radial distance ρ from the centre, the pass is

* ``OUTSIDE`` if ρ > outer radius, ``RIM`` if inner ≤ ρ ≤ outer (the rim is struck),
* ``BACKWARDS`` if crossing against the normal,
* ``WRONG_ANGLE`` if the tip's velocity relative to the ring deviates from the normal by more
  than ``catch.max_approach_angle``,
* ``CAUGHT`` otherwise. Every crossing is reported as a :class:`RingPass`.

**Ring rim.** Once the nose is through, the rest of the hull must follow through the opening:
whenever the hull axis (tail to tip) crosses the ring plane, the hull's section in that plane
(radius ``hull_radius / cos θ`` about the crossing point, θ the angle between hull axis and
normal) must lie inside the inner radius. Where it reaches the rim (ρ + r/cos θ > inner and
ρ − r/cos θ < outer) a :class:`RingContact` is reported once per contact. The ring is held by
its mount and does not push the vehicle back: this is a bookkeeping contact, not a physical one.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import Enum
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from companion.model.environment import Environment, Tank
from companion.model.vehicle import VehicleParams
from companion.params import (
    ConfigError,
    require_finite,
    require_nonnegative,
    require_range,
    section_from_mapping,
)
from companion.planning.goal_sampler import RingGeometry

FloatArray = NDArray[np.float64]
Vec3 = tuple[float, float, float]

CONTACT_HYSTERESIS = 1e-3
"""A contact ends when the hull is this far [m] from the wall/obstacle again."""


def _unit(name: str, v: Vec3) -> Vec3:
    require_finite(name, v)
    n = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    if n < 1e-9:
        raise ConfigError(f"{name} must be a non-zero vector, got {v}")
    return (v[0] / n, v[1] / n, v[2] / n)


def _perpendicular_basis(axis: Vec3) -> tuple[Vec3, Vec3]:
    """Unit e1, e2 with (e1, e2, axis) right-handed; e1 from world x (or y if axis ≈ x)."""
    ax, ay, az = axis
    ref = (0.0, 1.0, 0.0) if abs(ax) > 0.9 else (1.0, 0.0, 0.0)
    d = ref[0] * ax + ref[1] * ay + ref[2] * az
    e1 = (ref[0] - d * ax, ref[1] - d * ay, ref[2] - d * az)
    n = math.sqrt(e1[0] ** 2 + e1[1] ** 2 + e1[2] ** 2)
    e1 = (e1[0] / n, e1[1] / n, e1[2] / n)
    e2 = (ay * e1[2] - az * e1[1], az * e1[0] - ax * e1[2], ax * e1[1] - ay * e1[0])
    return e1, e2


@dataclass(frozen=True)
class RingMotion:
    """How the ring centre moves (NED [m], s, rad); the normal stays fixed.

    * ``static``: at ``center``.
    * ``linear``: ``center + velocity · t``.
    * ``bouncing``: ``center + velocity · t`` folded into the box ``[bounds_lower, bounds_upper]``:
      each component is reflected (its velocity sign flips) at the box faces, like a ball
      bouncing elastically off the tank walls.
    * ``circular``: on a circle of ``radius`` about ``center`` in the plane normal to ``axis``,
      ``center + radius (cos φ e1 + sin φ e2)``, ``φ = phase + angular_speed · t``; e1 is world
      x (or y when the axis is near x) made perpendicular to the axis, ``e2 = axis × e1``.
    * ``scripted``: piecewise linear through ``waypoints`` (t, x, y, z) with increasing t,
      held before the first and after the last, or repeated if ``loop``.
    """

    kind: Literal["static", "linear", "bouncing", "circular", "scripted"] = "static"
    center: Vec3 = (1.0, 2.5, 0.75)
    normal: Vec3 = (0.0, 1.0, 0.0)
    """Direction of a correct passage (normalised on creation)."""
    velocity: Vec3 = (0.0, 0.0, 0.0)
    radius: float = 0.0
    angular_speed: float = 0.0
    phase: float = 0.0
    axis: Vec3 = (0.0, 0.0, 1.0)
    waypoints: tuple[tuple[float, float, float, float], ...] = ()
    loop: bool = False
    bounds_lower: Vec3 = (0.0, 0.0, 0.0)
    """``bouncing``: lower corner of the box the centre stays in [m, NED]."""
    bounds_upper: Vec3 = (2.0, 4.0, 1.5)
    """``bouncing``: upper corner of the box the centre stays in [m, NED]."""
    _basis: tuple[Vec3, Vec3] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        require_finite("ring.motion.center", self.center)
        object.__setattr__(self, "normal", _unit("ring.motion.normal", self.normal))
        require_finite("ring.motion.velocity", self.velocity)
        require_nonnegative("ring.motion.radius", self.radius)
        require_finite("ring.motion.angular_speed", self.angular_speed)
        require_finite("ring.motion.phase", self.phase)
        axis = _unit("ring.motion.axis", self.axis)
        object.__setattr__(self, "axis", axis)
        object.__setattr__(self, "_basis", _perpendicular_basis(axis))
        if self.kind == "scripted":
            if not self.waypoints:
                raise ConfigError("ring.motion.waypoints: a scripted motion needs waypoints")
            times = [w[0] for w in self.waypoints]
            for i, w in enumerate(self.waypoints):
                require_finite(f"ring.motion.waypoints[{i}]", w)
            if any(b <= a for a, b in itertools.pairwise(times)):
                raise ConfigError(f"ring.motion.waypoints: times must increase, got {times}")
            if self.loop and len(self.waypoints) < 2:
                raise ConfigError("ring.motion.loop needs at least two waypoints")
        elif self.kind == "bouncing":
            require_finite("ring.motion.bounds_lower", self.bounds_lower)
            require_finite("ring.motion.bounds_upper", self.bounds_upper)
            for i in range(3):
                lo, hi, c = self.bounds_lower[i], self.bounds_upper[i], self.center[i]
                if not lo <= c <= hi:
                    raise ConfigError(
                        f"ring.motion.center[{i}] = {c} must lie in the bounce box [{lo}, {hi}]"
                    )
        elif self.kind not in ("static", "linear", "circular"):
            raise ConfigError(f"ring.motion.kind: unknown motion {self.kind!r}")

    def center_at(self, t: float) -> Vec3:
        """Ring centre [m, NED] at time ``t`` [s]."""
        cx, cy, cz = self.center
        if self.kind == "static":
            return self.center
        if self.kind == "linear":
            vx, vy, vz = self.velocity
            return (cx + vx * t, cy + vy * t, cz + vz * t)
        if self.kind == "bouncing":
            return self._bounce(t)[0]
        if self.kind == "circular":
            phi = self.phase + self.angular_speed * t
            c, s = self.radius * math.cos(phi), self.radius * math.sin(phi)
            e1, e2 = self._basis
            return (
                cx + c * e1[0] + s * e2[0],
                cy + c * e1[1] + s * e2[1],
                cz + c * e1[2] + s * e2[2],
            )
        return self._scripted(t)[0]

    def velocity_at(self, t: float) -> Vec3:
        """Ring centre velocity [m/s, NED] at time ``t`` [s]."""
        if self.kind == "static":
            return (0.0, 0.0, 0.0)
        if self.kind == "linear":
            return self.velocity
        if self.kind == "bouncing":
            return self._bounce(t)[1]
        if self.kind == "circular":
            phi = self.phase + self.angular_speed * t
            k = self.radius * self.angular_speed
            c, s = -k * math.sin(phi), k * math.cos(phi)
            e1, e2 = self._basis
            return (c * e1[0] + s * e2[0], c * e1[1] + s * e2[1], c * e1[2] + s * e2[2])
        return self._scripted(t)[1]

    def _bounce(self, t: float) -> tuple[Vec3, Vec3]:
        """Position and velocity of the bouncing motion: a triangle wave per component."""
        pos, vel = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
        for i in range(3):
            lo, hi = self.bounds_lower[i], self.bounds_upper[i]
            span = hi - lo
            if span <= 0.0:
                pos[i] = lo
                continue
            u = math.fmod(self.center[i] - lo + self.velocity[i] * t, 2.0 * span)
            u = u + 2.0 * span if u < 0.0 else u
            forward = u <= span
            pos[i] = lo + (u if forward else 2.0 * span - u)
            vel[i] = self.velocity[i] if forward else -self.velocity[i]
        return (pos[0], pos[1], pos[2]), (vel[0], vel[1], vel[2])

    def _scripted(self, t: float) -> tuple[Vec3, Vec3]:
        w = self.waypoints
        t0, t_end = w[0][0], w[-1][0]
        if self.loop and t > t_end:
            t = t0 + math.fmod(t - t0, t_end - t0)
        if t <= t0:
            return (w[0][1], w[0][2], w[0][3]), (0.0, 0.0, 0.0)
        if t >= t_end:
            return (w[-1][1], w[-1][2], w[-1][3]), (0.0, 0.0, 0.0)
        lo, hi = 0, len(w) - 1
        while hi - lo > 1:  # binary search for the segment
            mid = (lo + hi) // 2
            if w[mid][0] <= t:
                lo = mid
            else:
                hi = mid
        a, b = w[lo], w[hi]
        dt = b[0] - a[0]
        s = (t - a[0]) / dt
        pos = (a[1] + s * (b[1] - a[1]), a[2] + s * (b[2] - a[2]), a[3] + s * (b[3] - a[3]))
        vel = ((b[1] - a[1]) / dt, (b[2] - a[2]) / dt, (b[3] - a[3]) / dt)
        return pos, vel


@dataclass(frozen=True)
class RingParams(RingGeometry):
    """The ring: size [m] (the companion's :class:`RingGeometry`) and motion; ``[ring]``."""

    motion: RingMotion = field(default_factory=RingMotion)

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any], where: str = "ring") -> RingParams:
        """Build from a TOML table (``[ring]`` with a ``[ring.motion]`` sub-table)."""
        return section_from_mapping(cls, mapping, where)


@dataclass(frozen=True)
class CatchParams:
    """Catch test settings; the ``[catch]`` table of a scenario."""

    max_approach_angle: float = math.radians(45.0)
    """Largest angle [rad] between the tip's velocity relative to the ring and the ring normal."""

    def __post_init__(self) -> None:
        require_range("catch.max_approach_angle", self.max_approach_angle, 0.0, math.pi / 2)


@dataclass(frozen=True)
class RingPose:
    """The ring at one instant (NED [m], [m/s])."""

    time: float
    center: FloatArray  # (3,)
    normal: FloatArray  # (3,) unit, direction of a correct passage
    velocity: FloatArray  # (3,)
    inner_radius: float
    outer_radius: float


# ---- events ----
@dataclass(frozen=True)
class WallCollision:
    """The hull touched a tank wall (first step of the contact)."""

    time: float
    """[s] end of the physics step in which the contact began."""
    wall: str
    """``x_min``, ``x_max``, ``y_min``, ``y_max``, ``surface`` (z min) or ``floor`` (z max)."""
    point: tuple[float, float, float]
    """Hull point that touched, NED [m]."""
    normal_speed: float
    """Speed of the CoG into the wall at impact [m/s] (≥ 0)."""


@dataclass(frozen=True)
class ObstacleCollision:
    """The hull touched an obstacle (first step of the contact)."""

    time: float
    obstacle: str
    """Obstacle ``name`` (with its index: ``sphere[0]``)."""
    point: tuple[float, float, float]
    normal_speed: float
    """Speed of the CoG into the obstacle, relative to it, at impact [m/s] (≥ 0)."""


@dataclass(frozen=True)
class RingContact:
    """The hull touched the ring's rim while passing through the ring plane (first step)."""

    time: float
    point: tuple[float, float, float]
    """Where the hull axis crossed the ring plane, NED [m]."""
    radial_distance: float
    """Distance [m] of that point from the ring centre."""
    reach: float
    """Radius [m] of the hull's section in the ring plane (hull_radius / cos θ)."""


class PassOutcome(Enum):
    """Result of the nose tip crossing the ring plane."""

    CAUGHT = "caught"
    RIM = "rim"
    OUTSIDE = "outside"
    BACKWARDS = "backwards"
    WRONG_ANGLE = "wrong_angle"


@dataclass(frozen=True)
class RingPass:
    """The nose tip crossed the ring plane."""

    time: float
    """Interpolated crossing time [s]."""
    outcome: PassOutcome
    radial_distance: float
    """Distance [m] of the crossing point from the ring centre (in the ring plane)."""
    approach_angle: float
    """Angle [rad] between the tip's relative velocity and the ring normal (0 = head on)."""
    point: tuple[float, float, float]
    """Crossing point, NED [m]."""

    @property
    def caught(self) -> bool:
        """Whether this pass counts as a catch."""
        return self.outcome is PassOutcome.CAUGHT


Event = WallCollision | ObstacleCollision | RingPass | RingContact

_WALL_NAMES = (("x_min", "x_max"), ("y_min", "y_max"), ("surface", "floor"))


def classify_pass(
    tip0: Vec3,
    tip1: Vec3,
    center0: Vec3,
    center1: Vec3,
    normal: Vec3,
    inner_radius: float,
    outer_radius: float,
    max_angle: float,
    t0: float,
    t1: float,
) -> RingPass | None:
    """The ring pass of a tip moving ``tip0 → tip1`` while the ring moves ``center0 → center1``
    (NED [m], during [t0, t1] s), or None if the tip does not cross the ring plane."""
    nx, ny, nz = normal
    s0 = nx * (tip0[0] - center0[0]) + ny * (tip0[1] - center0[1]) + nz * (tip0[2] - center0[2])
    s1 = nx * (tip1[0] - center1[0]) + ny * (tip1[1] - center1[1]) + nz * (tip1[2] - center1[2])
    forward = s0 < 0.0 <= s1
    backward = s0 >= 0.0 > s1
    if not (forward or backward):
        return None
    lam = s0 / (s0 - s1)
    p = tuple(a + lam * (b - a) for a, b in zip(tip0, tip1))
    c = tuple(a + lam * (b - a) for a, b in zip(center0, center1))
    d = (p[0] - c[0], p[1] - c[1], p[2] - c[2])
    dn = nx * d[0] + ny * d[1] + nz * d[2]
    rho = math.sqrt(max(d[0] ** 2 + d[1] ** 2 + d[2] ** 2 - dn * dn, 0.0))
    rel = tuple((b1 - a1) - (b2 - a2) for a1, b1, a2, b2 in zip(tip0, tip1, center0, center1))
    rel_norm = math.sqrt(rel[0] ** 2 + rel[1] ** 2 + rel[2] ** 2)
    cos_a = (nx * rel[0] + ny * rel[1] + nz * rel[2]) / rel_norm if rel_norm > 0 else 1.0
    angle = math.acos(max(-1.0, min(1.0, cos_a)))
    if rho > outer_radius:
        outcome = PassOutcome.OUTSIDE
    elif rho >= inner_radius:
        outcome = PassOutcome.RIM
    elif backward:
        outcome = PassOutcome.BACKWARDS
    elif angle > max_angle:
        outcome = PassOutcome.WRONG_ANGLE
    else:
        outcome = PassOutcome.CAUGHT
    return RingPass(t0 + lam * (t1 - t0), outcome, rho, angle, (p[0], p[1], p[2]))


class World:
    """Tank, obstacles and ring around one vehicle; resolves contacts after each physics step."""

    def __init__(
        self,
        environment: Environment | None = None,
        ring: RingParams | None = None,
        catch: CatchParams | None = None,
        *,
        vehicle: VehicleParams | None = None,
    ) -> None:
        self.environment = environment if environment is not None else Environment()
        self.ring_params = ring
        self.catch = catch if catch is not None else CatchParams()
        v = vehicle if vehicle is not None else VehicleParams()
        self.tip_length = v.tip_length
        self.tail_length = v.length - v.tip_length
        self.hull_radius = v.hull_radius
        self._reach = max(self.tip_length, self.tail_length) + self.hull_radius
        self._ring_cache: tuple[float, Vec3] | None = None
        self._wall_contacts: set[str] = set()
        self._obstacle_contacts: set[str] = set()
        self._rim_contact = False
        self._spheres = [
            (f"{s.name}[{i}]", s.center, s.velocity, s.radius)
            for i, s in enumerate(self.environment.spheres)
        ]
        self._cylinders = [
            (f"{c.name}[{i}]", c.center, c.z_range, c.velocity, c.radius)
            for i, c in enumerate(self.environment.cylinders)
        ]

    # ---- queries ----
    @property
    def tank(self) -> Tank:
        """The tank box (NED [m])."""
        return self.environment.tank

    def obstacles(self, t: float) -> Environment:
        """The environment with moving obstacles advanced to time ``t`` [s]."""
        return self.environment.at(t)

    def ring(self, t: float) -> RingPose | None:
        """The ring pose at time ``t`` [s], or None if the world has no ring."""
        rp = self.ring_params
        if rp is None:
            return None
        m = rp.motion
        return RingPose(
            time=t,
            center=np.array(m.center_at(t)),
            normal=np.array(m.normal),
            velocity=np.array(m.velocity_at(t)),
            inner_radius=rp.inner_radius,
            outer_radius=rp.outer_radius,
        )

    def reset(self) -> None:
        """Forget ongoing contacts (a new run starts)."""
        self._wall_contacts.clear()
        self._obstacle_contacts.clear()
        self._rim_contact = False
        self._ring_cache = None

    # ---- per physics step ----
    def tip(self, x: list[float]) -> Vec3:
        """Nose tip [m, NED] of the rigid-body vector ``x`` (see :mod:`sitl.vehicle.dynamics`)."""
        qw, qx, qy, qz = x[3], x[4], x[5], x[6]
        L = self.tip_length
        return (
            x[0] + L * (1.0 - 2.0 * (qy * qy + qz * qz)),
            x[1] + L * 2.0 * (qx * qy + qw * qz),
            x[2] + L * 2.0 * (qx * qz - qw * qy),
        )

    def ring_pass(self, tip0: Vec3, tip1: Vec3, t0: float, t1: float) -> RingPass | None:
        """The catch test for one physics step (see :func:`classify_pass`)."""
        rp = self.ring_params
        if rp is None:
            return None
        m = rp.motion
        cache = self._ring_cache
        c0 = cache[1] if cache is not None and cache[0] == t0 else m.center_at(t0)
        c1 = m.center_at(t1)
        self._ring_cache = (t1, c1)
        return classify_pass(
            tip0,
            tip1,
            c0,
            c1,
            m.normal,
            rp.inner_radius,
            rp.outer_radius,
            self.catch.max_approach_angle,
            t0,
            t1,
        )

    def rim_contact(self, x: list[float], t: float) -> RingContact | None:
        """The hull-versus-rim test at time ``t`` [s] for the rigid-body vector ``x``.

        Returns a :class:`RingContact` on the first step of a contact, else None.
        """
        rp = self.ring_params
        if rp is None:
            return None
        m = rp.motion
        c = m.center_at(t)
        rel = (x[0] - c[0], x[1] - c[1], x[2] - c[2])
        far = self._reach + rp.outer_radius
        if rel[0] * rel[0] + rel[1] * rel[1] + rel[2] * rel[2] > far * far:  # cheap reject
            self._rim_contact = False
            return None
        qw, qx, qy, qz = x[3], x[4], x[5], x[6]
        ex = (
            1.0 - 2.0 * (qy * qy + qz * qz),
            2.0 * (qx * qy + qw * qz),
            2.0 * (qx * qz - qw * qy),
        )
        nx, ny, nz = m.normal
        s_cog = nx * rel[0] + ny * rel[1] + nz * rel[2]
        s_axis = nx * ex[0] + ny * ex[1] + nz * ex[2]
        s_tip = s_cog + self.tip_length * s_axis
        s_tail = s_cog - self.tail_length * s_axis
        touching = False
        point = (x[0], x[1], x[2])
        rho = reach = 0.0
        if s_tip * s_tail < 0.0 and abs(s_axis) > 1e-9:
            k = -s_cog / s_axis  # hull axis parameter where it meets the plane
            p = (rel[0] + k * ex[0], rel[1] + k * ex[1], rel[2] + k * ex[2])
            rho = math.sqrt(max(p[0] ** 2 + p[1] ** 2 + p[2] ** 2, 0.0))
            reach = self.hull_radius / abs(s_axis)
            touching = rho + reach > rp.inner_radius and rho - reach < rp.outer_radius
            point = (c[0] + p[0], c[1] + p[1], c[2] + p[2])
        if not touching:
            self._rim_contact = False
            return None
        if self._rim_contact:
            return None
        self._rim_contact = True
        return RingContact(t, point, rho, reach)

    def resolve_contacts(self, x: list[float], t: float) -> list[Event]:
        """Push the hull of ``x`` out of walls and obstacles at time ``t`` (in place).

        Removes the velocity into each touched surface; returns the contacts that began now.
        """
        events: list[Event] = []
        lo, hi = self.environment.tank.lower, self.environment.tank.upper
        reach = self._reach + CONTACT_HYSTERESIS
        if (  # far from every wall: nothing to do (the common case, kept cheap)
            lo[0] + reach < x[0] < hi[0] - reach
            and lo[1] + reach < x[1] < hi[1] - reach
            and lo[2] + reach < x[2] < hi[2] - reach
            and not self._spheres
            and not self._cylinders
        ):
            if self._wall_contacts:
                self._wall_contacts.clear()
            return events
        qw, qx, qy, qz = x[3], x[4], x[5], x[6]
        ex = (  # body x axis in world
            1.0 - 2.0 * (qy * qy + qz * qz),
            2.0 * (qx * qy + qw * qz),
            2.0 * (qx * qz - qw * qy),
        )
        r = self.hull_radius
        for axis in range(3):
            c = x[axis]
            a = c + self.tip_length * ex[axis]
            b = c - self.tail_length * ex[axis]
            low_pt, high_pt = (a, b) if a < b else (b, a)
            for side in (0, 1):
                name = _WALL_NAMES[axis][side]
                if side == 0:
                    depth = (lo[axis] + r) - low_pt
                    inward = 1.0
                else:
                    depth = high_pt - (hi[axis] - r)
                    inward = -1.0
                if depth > 0.0:
                    x[axis] += inward * depth
                    speed = self._remove_normal_velocity(x, axis, inward)
                    if name not in self._wall_contacts:
                        self._wall_contacts.add(name)
                        point = self._hull_point(x, ex, axis, side)
                        events.append(WallCollision(t, name, point, speed))
                elif depth < -CONTACT_HYSTERESIS:
                    self._wall_contacts.discard(name)
        if self._spheres or self._cylinders:
            events.extend(self._obstacle_contacts_step(x, ex, t))
        return events

    def _hull_point(self, x: list[float], ex: Vec3, axis: int, side: int) -> Vec3:
        ends = [
            tuple(x[i] + s * ex[i] for i in range(3)) for s in (self.tip_length, -self.tail_length)
        ]
        pick = min(ends, key=lambda e: e[axis]) if side == 0 else max(ends, key=lambda e: e[axis])
        p = list(pick)
        p[axis] += (-1.0 if side == 0 else 1.0) * self.hull_radius
        return (p[0], p[1], p[2])

    @staticmethod
    def _world_velocity(x: list[float]) -> tuple[Vec3, tuple[Vec3, Vec3, Vec3]]:
        qw, qx, qy, qz = x[3], x[4], x[5], x[6]
        rows = (
            (1.0 - 2.0 * (qy * qy + qz * qz), 2.0 * (qx * qy - qw * qz), 2.0 * (qx * qz + qw * qy)),
            (2.0 * (qx * qy + qw * qz), 1.0 - 2.0 * (qx * qx + qz * qz), 2.0 * (qy * qz - qw * qx)),
            (2.0 * (qx * qz - qw * qy), 2.0 * (qy * qz + qw * qx), 1.0 - 2.0 * (qx * qx + qy * qy)),
        )
        u, v, w = x[7], x[8], x[9]
        vw = tuple(row[0] * u + row[1] * v + row[2] * w for row in rows)
        return (vw[0], vw[1], vw[2]), rows

    @staticmethod
    def _set_world_velocity(x: list[float], vw: Vec3, rows: tuple[Vec3, Vec3, Vec3]) -> None:
        for j in range(3):  # v_body = R^T v_world
            x[7 + j] = rows[0][j] * vw[0] + rows[1][j] * vw[1] + rows[2][j] * vw[2]

    def _remove_normal_velocity(self, x: list[float], axis: int, inward: float) -> float:
        vw, rows = self._world_velocity(x)
        into = -inward * vw[axis]  # speed towards the wall
        if into <= 0.0:
            return 0.0
        v = list(vw)
        v[axis] = 0.0
        self._set_world_velocity(x, (v[0], v[1], v[2]), rows)
        return into

    def _push_out(
        self, x: list[float], normal: Vec3, depth: float, obstacle_velocity: Vec3
    ) -> float:
        """Move ``x`` by ``depth`` along unit ``normal`` (out of the obstacle) and remove the
        relative velocity into the obstacle; returns that speed."""
        for i in range(3):
            x[i] += normal[i] * depth
        vw, rows = self._world_velocity(x)
        rel = [vw[i] - obstacle_velocity[i] for i in range(3)]
        into = -(rel[0] * normal[0] + rel[1] * normal[1] + rel[2] * normal[2])
        if into <= 0.0:
            return 0.0
        v = (vw[0] + into * normal[0], vw[1] + into * normal[1], vw[2] + into * normal[2])
        self._set_world_velocity(x, v, rows)
        return into

    def _obstacle_contacts_step(self, x: list[float], ex: Vec3, t: float) -> list[Event]:
        events: list[Event] = []
        r_h = self.hull_radius
        tail = -self.tail_length
        span = self.tip_length - tail
        for name, c0, vel, radius in self._spheres:
            c = (c0[0] + vel[0] * t, c0[1] + vel[1] * t, c0[2] + vel[2] * t)
            rel = (c[0] - x[0], c[1] - x[1], c[2] - x[2])
            far = self._reach + radius + CONTACT_HYSTERESIS
            if rel[0] * rel[0] + rel[1] * rel[1] + rel[2] * rel[2] > far * far:  # cheap reject
                self._obstacle_contacts.discard(name)
                continue
            # closest point of the hull axis segment to the centre
            s = rel[0] * ex[0] + rel[1] * ex[1] + rel[2] * ex[2]
            s = min(max(s, tail), tail + span)
            p = (x[0] + s * ex[0], x[1] + s * ex[1], x[2] + s * ex[2])
            d = (p[0] - c[0], p[1] - c[1], p[2] - c[2])
            dist = math.sqrt(d[0] ** 2 + d[1] ** 2 + d[2] ** 2)
            depth = radius + r_h - dist
            if depth > 0.0:
                n = (d[0] / dist, d[1] / dist, d[2] / dist) if dist > 1e-12 else (0.0, 0.0, -1.0)
                speed = self._push_out(x, n, depth, vel)
                if name not in self._obstacle_contacts:
                    self._obstacle_contacts.add(name)
                    point = (c[0] + n[0] * radius, c[1] + n[1] * radius, c[2] + n[2] * radius)
                    events.append(ObstacleCollision(t, name, point, speed))
            elif depth < -CONTACT_HYSTERESIS:
                self._obstacle_contacts.discard(name)
        for name, cxy, zr, vel, radius in self._cylinders:
            cx, cy = cxy[0] + vel[0] * t, cxy[1] + vel[1] * t
            z_top, z_bot = zr[0] + vel[2] * t, zr[1] + vel[2] * t
            far = self._reach + radius + CONTACT_HYSTERESIS
            if (x[0] - cx) ** 2 + (x[1] - cy) ** 2 > far * far:  # cheap reject
                self._obstacle_contacts.discard(name)
                continue
            # closest point of the hull axis to the vertical axis, in the horizontal plane
            hx, hy = ex[0], ex[1]
            h2 = hx * hx + hy * hy
            if h2 > 1e-12:
                s = ((cx - x[0]) * hx + (cy - x[1]) * hy) / h2
                s = min(max(s, tail), tail + span)
            else:
                s = 0.0
            p = (x[0] + s * ex[0], x[1] + s * ex[1], x[2] + s * ex[2])
            if not (z_top - r_h <= p[2] <= z_bot + r_h):
                if name in self._obstacle_contacts:
                    self._obstacle_contacts.discard(name)
                continue
            dx, dy = p[0] - cx, p[1] - cy
            dist = math.hypot(dx, dy)
            depth = radius + r_h - dist
            if depth > 0.0:
                n = (dx / dist, dy / dist, 0.0) if dist > 1e-12 else (1.0, 0.0, 0.0)
                speed = self._push_out(x, n, depth, vel)
                if name not in self._obstacle_contacts:
                    self._obstacle_contacts.add(name)
                    point = (cx + n[0] * radius, cy + n[1] * radius, p[2])
                    events.append(ObstacleCollision(t, name, point, speed))
            elif depth < -CONTACT_HYSTERESIS:
                self._obstacle_contacts.discard(name)
        return events
