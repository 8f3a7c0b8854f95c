"""Position checks of batched primitives: tank walls, half-spaces and obstacles (thesis 3.5).

The vehicle is modelled as a sphere of radius ``vehicle_radius`` about its CoG (it contains the
whole hull in any attitude), so every check is on the CoG path p(t), a quintic per axis, in
world NED [m]:

* walls: the tank box (:meth:`companion.model.environment.Tank.half_spaces`) and any extra
  half-spaces ``n·p ≤ offset``, each moved inwards by ``vehicle_radius + wall_margin``; the
  polynomials ``n·p(t) − offset`` must stay ≤ 0 on [0, T];
* obstacles: spheres and vertical cylinders of finite height, static or moving at constant
  velocity (geometry given at the plan start t = 0). The clearance of the CoG to a sphere is
  ``‖p − c(t)‖ − R − vehicle_radius``; to a cylinder it is
  ``max(ρ − R, z_top − z, z − z_bottom) − vehicle_radius`` with ρ the horizontal distance to
  the axis. That cylinder distance is exact beside, above and below the cylinder and smaller
  than the Euclidean one near its rims (by at most a factor √2), so requiring it ≥
  ``obstacle_margin`` is conservative. The minimum clearance over [0, T] is reported per
  candidate.

Bounds come from Bernstein coefficients with vectorised recursive halving
(:mod:`companion.planning.bernstein`): FEASIBLE is sound, INFEASIBLE has a witness time at which the
CoG is beyond a wall or too close to an obstacle, INDETERMINABLE remains only when a section
would get shorter than the minimum section time.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.model.environment import CylinderObstacle, Environment, SphereObstacle
from companion.planning.bernstein import (
    SECTION_UNDECIDED,
    SECTION_VIOLATED,
    ClassifyFn,
    CodeArray,
    FloatArray,
    IntArray,
    bernstein_at_nodes,
    bisect_sections,
    halving_matrices,
    interpolation_nodes,
    monomial_at_nodes,
    monomial_to_bernstein,
    over_budget,
    scaled_coefficients,
    values_to_bernstein,
)
from companion.planning.feasibility import (
    CheckResult,
    FeasibilityLimits,
    Outcome,
    check_inputs,
    combine,
    count_by_reason,
    validate_primitive,
)
from companion.planning.primitive import Primitive

ABS_TOL = 1e-9
"""Slack [m] against rounding for proofs and witnesses of position bounds."""
_CHUNK = 2048  # candidates per block in the dense stages
_CLEARANCE_REFINEMENT = 16  # clearance sections may get this much shorter than the decision's


# ---------------------------------------------------------------------------------------------
# Walls and half-spaces
# ---------------------------------------------------------------------------------------------


def wall_planes(environment: Environment, distance: float) -> tuple[FloatArray, FloatArray]:
    """Tank walls and extra half-spaces as ``normals (H, 3) · p ≤ offsets (H,)`` [m, NED].

    Every plane is moved inwards by ``distance`` [m] (the CoG's required distance, usually
    ``FeasibilityLimits.wall_distance``). Order: the six tank walls
    (:meth:`~companion.model.environment.Tank.half_spaces`), then ``environment.half_spaces``.
    """
    if not np.isfinite(distance) or distance < 0:
        raise ValueError(f"wall distance must be finite and >= 0 [m], got {distance!r}")
    planes = (*environment.tank.half_spaces(0.0), *environment.half_spaces)
    normals = np.array([hs.normal for hs in planes], dtype=np.float64).reshape(-1, 3)
    offsets = np.array([hs.offset - distance for hs in planes], dtype=np.float64)
    return normals, offsets


def position_bernstein(primitive: Primitive) -> tuple[FloatArray, FloatArray]:
    """p(t) on [0, T] per axis [m]: (Bernstein coefficients, values at the nodes), (3, 6, N).

    The coefficients come straight from the monomial ones (b = a M, triangular), so that a
    section proven inside the walls needs no node values (the compiled kernel evaluates them
    only when the hull does not prove the bound).
    """
    C = scaled_coefficients(primitive.coefficients(0), primitive.duration)  # (6, 3, N)
    by_axis = C.transpose(1, 0, 2)  # (3, 6, N)
    values = monomial_at_nodes(5, 5) @ by_axis
    return monomial_to_bernstein(5).T @ by_axis, values


def axis_bounds(
    normals: FloatArray, offsets: FloatArray
) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
    """Axis-aligned planes (normal ±e_k) as per-axis bounds: (lower (3,), upper (3,), mask)."""
    aligned = (np.count_nonzero(normals, axis=1) == 1) & (np.abs(normals).max(axis=1) == 1.0)
    lower = np.full(3, -np.inf)
    upper = np.full(3, np.inf)
    for nrm, off in zip(normals[aligned], offsets[aligned]):
        k = int(np.abs(nrm).argmax())
        if nrm[k] > 0:  # p_k ≤ off
            upper[k] = min(upper[k], off)
        else:  # −p_k ≤ off
            lower[k] = max(lower[k], -off)
    return lower, upper, aligned


def _wall_classifier(normals: FloatArray, offsets: FloatArray) -> ClassifyFn:
    lower, upper, aligned = axis_bounds(normals, offsets)
    lo_ok = (lower + ABS_TOL)[:, None]  # (3, 1)
    hi_ok = (upper - ABS_TOL)[:, None]
    lo_bad = (lower - ABS_TOL)[:, None]
    hi_bad = (upper + ABS_TOL)[:, None]
    g_norm = normals[~aligned]  # (Hg, 3) general planes
    g_off = offsets[~aligned][:, None, None]
    at_nodes = bernstein_at_nodes(5)  # (6, 6)
    column = interpolation_nodes(5)[:, None]

    def general(X: FloatArray) -> FloatArray:
        """n·X − offset of the general planes, worst plane: (6, M)."""
        d, m = X.shape[1], X.shape[2]
        V = (g_norm @ X.reshape(3, -1)).reshape(g_norm.shape[0], d, m) - g_off
        return V.max(axis=0)

    def classify(
        B: FloatArray, node_values: FloatArray | None
    ) -> tuple[CodeArray, CodeArray, FloatArray]:
        # B: (3, 6, M) Bernstein coefficients of the position; node_values: p at the nodes
        m = B.shape[-1]
        ok = ((B.max(axis=1) <= hi_ok) & (B.min(axis=1) >= lo_ok)).all(axis=0)  # (M,)
        if g_norm.shape[0]:
            ok &= general(B).max(axis=0) <= -ABS_TOL
        verdict = (~ok).astype(np.int8) * np.int8(SECTION_UNDECIDED)
        reason = np.full(m, Outcome.INDETERMINABLE_WALLS, dtype=np.int8)
        wit = np.zeros(m)
        idx = np.flatnonzero(~ok)
        if idx.size:
            # exact positions at the 6 nodes (ends included) of the open sections: witnesses
            if node_values is not None:
                X = np.take(node_values, idx, axis=-1)  # (3, 6, K)
            else:
                X = at_nodes @ np.take(B, idx, axis=-1)
            bad = ((X.max(axis=1) > hi_bad) | (X.min(axis=1) < lo_bad)).any(axis=0)  # (K,)
            if g_norm.shape[0]:
                bad |= general(X).max(axis=0) > ABS_TOL
            if bad.any():
                rows = idx[bad]
                Xb = np.compress(bad, X, axis=-1)
                hit = ((Xb > hi_bad[:, :, None]) | (Xb < lo_bad[:, :, None])).any(axis=0)
                if g_norm.shape[0]:
                    hit |= general(Xb) > ABS_TOL
                verdict[rows] = SECTION_VIOLATED
                reason[rows] = Outcome.INFEASIBLE_WALLS
                wit[rows] = (hit * column).max(axis=0)  # a violating node
        return verdict, reason, wit

    return classify


def check_walls(
    primitive: Primitive,
    normals: FloatArray,
    offsets: FloatArray,
    min_section_time: float,
) -> CheckResult:
    """Whether every candidate's CoG path keeps ``normals · p(t) ≤ offsets`` on all of [0, T].

    ``normals`` (H, 3) and ``offsets`` (H,) as from :func:`wall_planes`. Codes FEASIBLE,
    INDETERMINABLE_WALLS (only if a plane is touched to within rounding) or INFEASIBLE_WALLS
    with the witness time.
    """
    validate_primitive(primitive)
    nrm = np.asarray(normals, dtype=np.float64)
    off = np.asarray(offsets, dtype=np.float64)
    if nrm.ndim != 2 or nrm.shape[1] != 3 or off.shape != (nrm.shape[0],):
        raise ValueError(
            f"normals must be (H, 3) and offsets (H,), got {nrm.shape} and {off.shape}"
        )
    if not (np.isfinite(nrm).all() and np.isfinite(off).all()):
        raise ValueError("normals and offsets must be finite")
    if not (np.isfinite(min_section_time) and min_section_time > 0):
        raise ValueError(f"min_section_time must be finite and > 0 [s], got {min_section_time!r}")
    n = len(primitive)
    if nrm.shape[0] == 0 or n == 0:
        return CheckResult(np.zeros(n, dtype=np.int8), np.full(n, np.nan))
    B, values = position_bernstein(primitive)  # (3, 6, N) each
    codes, witness = bisect_sections(
        B, primitive.duration, min_section_time, _wall_classifier(nrm, off), values
    )
    return CheckResult(outcome=codes, witness_time=witness)


# ---------------------------------------------------------------------------------------------
# Obstacles
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ObstacleResult(CheckResult):
    """Outcome of the obstacle check, with the minimum clearance per candidate."""

    min_clearance: FloatArray
    """(N,) lower bound [m] of the minimum over t and obstacles of the clearance c* (module
    docstring). For candidates not rejected, c* exceeds it by at most
    ``clearance_tolerance + clearance_relative_tolerance · (c* − obstacle_margin)`` (sections
    are refined for this down to 1/16 of the minimum section time): exact near the margin,
    coarser far from every obstacle. For rejected candidates it is only a lower bound. +inf
    without obstacles."""


@dataclass(frozen=True)
class ObstacleSet:
    """K obstacles as arrays; spheres have ``is_cylinder`` False and ignore the z fields."""

    center: FloatArray  # (K, 3) sphere centre, or (x, y, z_top) of a cylinder, at t = 0 [m]
    velocity: FloatArray  # (K, 3) [m/s]
    radius: FloatArray  # (K,) [m]
    height: FloatArray  # (K,) z_bottom − z_top of cylinders [m] (0 for spheres)
    is_cylinder: NDArray[np.bool_]  # (K,)


def obstacle_set(
    spheres: Sequence[SphereObstacle], cylinders: Sequence[CylinderObstacle]
) -> ObstacleSet:
    for i, s in enumerate(spheres):
        if not isinstance(s, SphereObstacle):
            raise ValueError(f"spheres[{i}] must be a SphereObstacle, got {type(s).__name__}")
    for i, c in enumerate(cylinders):
        if not isinstance(c, CylinderObstacle):
            raise ValueError(f"cylinders[{i}] must be a CylinderObstacle, got {type(c).__name__}")
    center = [s.center for s in spheres] + [
        (c.center[0], c.center[1], c.z_range[0]) for c in cylinders
    ]
    velocity = [s.velocity for s in spheres] + [c.velocity for c in cylinders]
    radius = [s.radius for s in spheres] + [c.radius for c in cylinders]
    height = [0.0] * len(spheres) + [c.z_range[1] - c.z_range[0] for c in cylinders]
    flags = [False] * len(spheres) + [True] * len(cylinders)
    return ObstacleSet(
        center=np.array(center, dtype=np.float64).reshape(-1, 3),
        velocity=np.array(velocity, dtype=np.float64).reshape(-1, 3),
        radius=np.array(radius, dtype=np.float64),
        height=np.array(height, dtype=np.float64),
        is_cylinder=np.array(flags, dtype=bool),
    )


_RAD_DEG = 10  # degree of squared distances of a quintic path
_Z_DEG = 5


def obstacle_bernstein(
    primitive: Primitive, obstacles: ObstacleSet
) -> tuple[FloatArray, FloatArray]:
    """Bernstein coefficients on [0, T] for every (obstacle, candidate) pair.

    Returns ``(radial (K, 11, N), z (K, 6, N))``: the squared distance to the sphere centre
    (spheres) or to the cylinder axis in the horizontal plane (cylinders) [m²], and
    ``z(t) − z_top(t)`` [m] (used for cylinders only).
    """
    T = primitive.duration
    n = T.shape[0]
    k_obs = obstacles.radius.shape[0]
    coeffs = list(primitive.coefficients(0))
    C = scaled_coefficients(coeffs, T)  # (6, 3, N) path in s
    at_nodes = monomial_at_nodes(5, _RAD_DEG)  # (11, 6)
    to_bernstein = values_to_bernstein(_RAD_DEG)
    radial = np.empty((k_obs, _RAD_DEG + 1, n))
    nodes = interpolation_nodes(_RAD_DEG)  # (11,)
    for lo in range(0, n, _CHUNK):
        hi = min(lo + _CHUNK, n)
        k = hi - lo
        X = (at_nodes @ C[:, :, lo:hi].reshape(6, 3 * k)).reshape(_RAD_DEG + 1, 3, k)  # path
        t_nodes = nodes[:, None] * T[None, lo:hi]  # (11, k) [s]
        for j in range(k_obs):
            c = obstacles.center[j]
            u = obstacles.velocity[j]
            dx = X[:, 0] - (c[0] + u[0] * t_nodes)
            dy = X[:, 1] - (c[1] + u[1] * t_nodes)
            sq = dx * dx + dy * dy
            if not obstacles.is_cylinder[j]:
                dz = X[:, 2] - (c[2] + u[2] * t_nodes)
                sq += dz * dz
            radial[j, :, lo:hi] = to_bernstein @ sq
    # z − z_top(t): a quintic; subtract the line c_z + u_z t from its coefficients
    Cz = C[:, 2, :]  # (6, N)
    z_rel = np.broadcast_to(Cz, (k_obs, 6, n)).copy()
    z_rel[:, 0, :] -= obstacles.center[:, 2:3]
    z_rel[:, 1, :] -= obstacles.velocity[:, 2:3] * T[None, :]
    z_b = np.einsum("ij,kjn->kin", monomial_to_bernstein(_Z_DEG).T, z_rel)
    return radial, z_b


def check_obstacles(
    primitive: Primitive,
    spheres: Sequence[SphereObstacle],
    cylinders: Sequence[CylinderObstacle],
    limits: FeasibilityLimits,
    start_time: float = 0.0,
) -> ObstacleResult:
    """Clearance of every candidate's CoG path to every obstacle over [0, T].

    Feasible iff the minimum clearance (module docstring) is ≥ ``limits.obstacle_margin``;
    moving obstacles are taken where they are at each time, the candidates starting
    ``start_time`` [s] after the obstacles' reference time (a second segment starts at its
    via): centres are moved by ``velocity · start_time`` first (heights kept), the numbers the
    compiled kernel uses. Codes FEASIBLE,
    INDETERMINABLE_OBSTACLES, INFEASIBLE_OBSTACLES (with witness time); ``min_clearance`` is
    resolved to ``limits.clearance_tolerance`` by branch and bound.
    """
    validate_primitive(primitive)
    obstacles = obstacle_set(spheres, cylinders)
    if start_time != 0.0:
        obstacles = dataclasses.replace(
            obstacles, center=obstacles.center + obstacles.velocity * float(start_time)
        )
    n = len(primitive)
    codes = np.zeros(n, dtype=np.int8)
    witness = np.full(n, np.nan)
    if n == 0 or obstacles.radius.shape[0] == 0:
        return ObstacleResult(codes, witness, np.full(n, np.inf))
    radial, z_b = obstacle_bernstein(primitive, obstacles)
    return _obstacle_branch_and_bound(
        radial, z_b, obstacles, primitive.duration, limits, codes, witness
    )


def _section_clearance(
    radial: FloatArray, z_b: FloatArray, obstacles: ObstacleSet, vehicle_radius: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Per section: lower bound of the clearance and its exact values at s = 0 and s = 1.

    ``radial`` (K, 11, M), ``z_b`` (K, 6, M) → three (M,) arrays [m], minimum over obstacles.
    """
    R = obstacles.radius[:, None]  # (K, 1)
    H = obstacles.height[:, None]
    cyl = obstacles.is_cylinder[:, None]
    rad_lo = np.sqrt(np.maximum(radial.min(axis=1), 0.0)) - R  # (K, M)
    z_lo = np.maximum(-z_b.max(axis=1), z_b.min(axis=1) - H)  # (K, M)
    lower = np.where(cyl, np.maximum(rad_lo, z_lo), rad_lo) - vehicle_radius

    def at(i: int) -> FloatArray:
        rad = np.sqrt(np.maximum(radial[:, i, :], 0.0)) - R
        z = z_b[:, i, :]
        zz = np.maximum(-z, z - H)
        return (np.where(cyl, np.maximum(rad, zz), rad) - vehicle_radius).min(axis=0)

    return lower.min(axis=0), at(0), at(-1)


def _obstacle_branch_and_bound(
    radial: FloatArray,
    z_b: FloatArray,
    obstacles: ObstacleSet,
    duration: FloatArray,
    limits: FeasibilityLimits,
    codes: CodeArray,
    witness: FloatArray,
) -> ObstacleResult:
    n = duration.shape[0]
    margin = limits.obstacle_margin
    tol = limits.clearance_tolerance
    rel_tol = limits.clearance_relative_tolerance
    floor = limits.min_section_time / _CLEARANCE_REFINEMENT
    upper = np.full(n, np.inf)  # smallest clearance attained at an evaluated time
    dropped = np.full(n, np.inf)  # smallest lower bound of sections no longer refined
    rl, rr = halving_matrices(_RAD_DEG)
    zl, zr = halving_matrices(_Z_DEG)
    cand: IntArray = np.arange(n)
    t0 = np.zeros(n)
    h = np.asarray(duration, dtype=np.float64)
    while cand.size:
        lower, e0, e1 = _section_clearance(radial, z_b, obstacles, limits.vehicle_radius)
        e = np.minimum(e0, e1)
        np.minimum.at(upper, cand, e)
        # witness of a collision: an evaluated end point below the margin
        hit = e < margin - ABS_TOL
        if hit.any():
            first = hit & np.isnan(witness[cand])
            witness[cand[first]] = t0[first] + np.where(e0[first] <= e1[first], 0.0, h[first])
        u = upper[cand]
        alive = u >= margin - ABS_TOL
        # split to decide (down to the minimum section time) or to resolve the clearance to
        # the tolerance (down to a finer floor); rejected candidates are done
        undecided = alive & (lower < margin + ABS_TOL) & (0.5 * h >= limits.min_section_time)
        loose = alive & (lower < u - tol - rel_tol * (u - margin)) & (0.5 * h >= floor)
        keep = undecided | loose
        stop = ~keep
        if stop.any():
            np.minimum.at(dropped, cand[stop], lower[stop])
        split = np.flatnonzero(keep)
        over = over_budget(cand, split, n)
        if over.any():  # pathological candidates: keep the bounds found so far
            np.minimum.at(dropped, cand[split[over]], lower[split[over]])
            split = split[~over]
        if split.size == 0:
            break
        cand = np.concatenate([cand[split], cand[split]])
        half = 0.5 * h[split]
        t0 = np.concatenate([t0[split], t0[split] + half])
        h = np.concatenate([half, half])
        rs = np.take(radial, split, axis=-1)
        zs = np.take(z_b, split, axis=-1)
        radial = np.concatenate([rl.T @ rs, rr.T @ rs], axis=-1)
        z_b = np.concatenate([zl.T @ zs, zr.T @ zs], axis=-1)
    clearance = np.minimum(upper, dropped)
    infeasible = upper < margin - ABS_TOL
    codes[:] = np.where(
        infeasible,
        Outcome.INFEASIBLE_OBSTACLES,
        np.where(clearance >= margin + ABS_TOL, Outcome.FEASIBLE, Outcome.INDETERMINABLE_OBSTACLES),
    )
    witness[~infeasible] = np.nan
    return ObstacleResult(outcome=codes, witness_time=witness, min_clearance=clearance)


# ---------------------------------------------------------------------------------------------
# All checks
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CandidateCheck:
    """Every check on one batch: combined outcome and the individual results."""

    outcome: CodeArray
    """(N,) int8 combined :class:`~companion.planning.feasibility.Outcome` (highest code wins)."""
    inputs: CheckResult
    walls: CheckResult
    obstacles: ObstacleResult

    def counts(self) -> dict[str, int]:
        """Number of candidates per combined outcome name."""
        return count_by_reason(self.outcome)


def check_candidates(
    primitive: Primitive,
    environment: Environment,
    limits: FeasibilityLimits,
    start_time: float = 0.0,
) -> CandidateCheck:
    """Thrust, body rates, walls/half-spaces and obstacles for every candidate of the batch.

    Obstacles move from where ``environment`` has them at the plan start (t = 0); the
    candidates start ``start_time`` [s] after it.
    """
    inputs = check_inputs(primitive, limits)
    normals, offsets = wall_planes(environment, limits.wall_distance)
    walls = check_walls(primitive, normals, offsets, limits.min_section_time)
    obstacles = check_obstacles(
        primitive, environment.spheres, environment.cylinders, limits, start_time
    )
    return CandidateCheck(
        outcome=combine(inputs.outcome, walls.outcome, obstacles.outcome),
        inputs=inputs,
        walls=walls,
        obstacles=obstacles,
    )


def segment_distance(p0: FloatArray, p1: FloatArray, q0: FloatArray, q1: FloatArray) -> float:
    """Least distance [m] between the segments p0–p1 and q0–q1 (points (d,), any dimension d;
    either segment may be a point): the minimum of ‖p(s) − q(u)‖ over s, u ∈ [0, 1], found as
    the clamped minimiser of the convex quadratic in (s, u)."""
    d1 = np.asarray(p1, dtype=np.float64) - p0
    d2 = np.asarray(q1, dtype=np.float64) - q0
    r = np.asarray(p0, dtype=np.float64) - q0
    a, e, f = float(d1 @ d1), float(d2 @ d2), float(d2 @ r)
    if a <= 1e-18 and e <= 1e-18:
        return float(np.linalg.norm(r))
    if a <= 1e-18:
        s, u = 0.0, min(max(f / e, 0.0), 1.0)
    else:
        c = float(d1 @ r)
        if e <= 1e-18:
            s, u = min(max(-c / a, 0.0), 1.0), 0.0
        else:
            b = float(d1 @ d2)
            det = a * e - b * b
            s = min(max((b * f - c * e) / det, 0.0), 1.0) if det > 1e-18 else 0.0
            u = (b * s + f) / e
            if u < 0.0:
                s, u = min(max(-c / a, 0.0), 1.0), 0.0
            elif u > 1.0:
                s, u = min(max((b - c) / a, 0.0), 1.0), 1.0
    return float(np.linalg.norm(r + s * d1 - u * d2))


def swept_clearance(
    start: FloatArray,
    end: FloatArray,
    window: float,
    spheres: Sequence[SphereObstacle],
    cylinders: Sequence[CylinderObstacle],
    vehicle_radius: float,
) -> float:
    """Least clearance [m] between a CoG moving along the straight segment ``start``–``end``
    (3,) [m, NED] at *any* timing within ``window`` [s] and the obstacles over that window
    (positions at its start): for a sphere the distance from the segment to the segment its
    centre sweeps, minus both radii; for a vertical cylinder the same in the horizontal
    plane (its height ignored: conservative). Negative: the path may touch. Used where the
    motion is not a planned primitive (carrying the hull through the ring, then braking), so
    its timing is not known; the swept volume makes the verdict hold for any timing."""
    start = np.asarray(start, dtype=np.float64)
    end = np.asarray(end, dtype=np.float64)
    least = np.inf
    for s in spheres:
        c0 = np.asarray(s.center, dtype=np.float64)
        c1 = c0 + window * np.asarray(s.velocity, dtype=np.float64)
        least = min(least, segment_distance(start, end, c0, c1) - s.radius - vehicle_radius)
    for c in cylinders:
        a0 = np.asarray(c.center, dtype=np.float64)
        a1 = a0 + window * np.asarray(c.velocity[:2], dtype=np.float64)
        gap = segment_distance(start[:2], end[:2], a0, a1)
        least = min(least, gap - c.radius - vehicle_radius)
    return float(least)
