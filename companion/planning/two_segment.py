"""Two-segment candidates: start → via state → ring end state (docs/design.md §6.1).

A two-segment candidate joins two min-jerk primitives (:mod:`companion.planning.primitive`):

* the *first segment* runs from the plan's start state to a via state
  (:mod:`companion.planning.via_sampler`) in the via's time T₁, with the via's position and
  velocity fixed and its acceleration free (Mueller's natural boundary condition, jerk 0 at the
  via), one per via, shared by every end state joined to it;
* the *second segment* runs from the first one's end state (the via's position and velocity,
  the first segment's acceleration there) to a ring end state of the step's goal grid, in
  T₂ = T − T₁, where T is the goal's horizon (the ring is predicted for now + T, so the end
  state keeps its meaning).

Position, velocity and acceleration are continuous at the via; the jerk may jump, and with it
Ḟ = m̃ j + d a, so the planned body rate of the thrust axis, ω = F × Ḟ / ‖F‖², jumps by
m̃ ‖F × (j₂(0) − j₁(T₁))‖ / ‖F‖² (F is continuous). Each side's rate is proven by its
segment's check; :func:`rate_jump` gives the jump, which the planner bounds.

Cost: Mueller's J is the mean squared jerk, (1/T)∫ j², so the two segments combine as
(J₁ T₁ + J₂ T₂) / (T₁ + T₂) (:func:`combined_cost`), comparable with direct candidates'.
Everything is world NED, SI; batches first, axes last.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.model.rotations import cross
from companion.planning.primitive import Primitive, generate
from companion.planning.via_sampler import ViaSet

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]


@dataclass(frozen=True)
class FirstSegments:
    """The first segments of one step's vias, and the states they end in."""

    vias: ViaSet
    primitive: Primitive
    """V segments from the start to each via (end acceleration free)."""
    acceleration: FloatArray
    """(V, 3) the acceleration at each via [m/s²]: the second segment's start."""
    jerk: FloatArray
    """(V, 3) the jerk at each via, end of the first segment [m/s³] (0 up to rounding)."""

    def __len__(self) -> int:
        return len(self.vias)


def first_segments(
    position: FloatArray, velocity: FloatArray, acceleration: FloatArray, vias: ViaSet
) -> FirstSegments:
    """The segments from the start state (3,) each [m, m/s, m/s²] to every via."""
    free = np.full((len(vias), 3), np.nan)
    primitive = generate(
        position, velocity, acceleration, vias.position, vias.velocity, free, vias.time
    )
    T = primitive.duration
    return FirstSegments(vias, primitive, primitive.acceleration(T), primitive.jerk(T))


def pair_goals(
    via_times: FloatArray,
    horizons: FloatArray,
    per_horizon: int,
    per_via: int,
    min_segment_time: float,
) -> tuple[IntArray, IntArray]:
    """Which goals each via is joined to: (via index (M,), goal index (M,)).

    The goals are a grid of ``per_horizon`` end states for each of ``horizons`` (K,) [s],
    horizon first (goal ``k · per_horizon + r`` has horizon ``horizons[k]``). A goal of horizon
    T is eligible for a via at T₁ when T − T₁ ≥ ``min_segment_time``; of the eligible ones, at
    most ``per_via`` evenly spread over their indices (so over every eligible horizon), each
    via starting at a different offset so that vias see different goals. Work per via is
    that of the goals it gets, not of the grid."""
    h = np.asarray(horizons, dtype=np.float64)
    vias: list[IntArray] = []
    goals: list[IntArray] = []
    for v, t1 in enumerate(np.asarray(via_times, dtype=np.float64)):
        blocks = np.flatnonzero(h - t1 >= min_segment_time)
        count = blocks.size * per_horizon
        if count == 0:
            continue
        stride = -(-count // per_via)  # ceil
        j = np.arange(v % stride, count, stride)
        chosen = blocks[j // per_horizon] * per_horizon + j % per_horizon
        goals.append(chosen)
        vias.append(np.full(chosen.size, v, dtype=np.intp))
    if not goals:
        return np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp)
    return np.concatenate(vias), np.concatenate(goals).astype(np.intp)


def rate_jump(
    mass: float,
    damping: float,
    force_offset: FloatArray,
    velocity: FloatArray,
    acceleration: FloatArray,
    jerk_before: FloatArray,
    jerk_after: FloatArray,
) -> FloatArray:
    """The jump of the planned body rate at the via [rad/s] (M,): m̃ ‖F × Δj‖ / ‖F‖² with
    F = m̃ a + d v + f_b there (inputs (M, 3); +inf where F = 0). Products written out (no
    BLAS), so that both planner backends agree on any CPU."""
    v = np.asarray(velocity, dtype=np.float64)
    a = np.asarray(acceleration, dtype=np.float64)
    f = mass * a + damping * v + np.asarray(force_offset, dtype=np.float64)
    dj = np.asarray(jerk_after, dtype=np.float64) - np.asarray(jerk_before, dtype=np.float64)
    c = cross(f, dj)
    f2 = f[:, 0] * f[:, 0] + f[:, 1] * f[:, 1] + f[:, 2] * f[:, 2]
    norm = np.sqrt(c[:, 0] * c[:, 0] + c[:, 1] * c[:, 1] + c[:, 2] * c[:, 2])
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(f2 > 0.0, mass * norm / f2, np.inf)
    return np.asarray(out, dtype=np.float64)


def combined_cost(
    first_cost: FloatArray, first_time: FloatArray, second_cost: FloatArray, second_time: FloatArray
) -> FloatArray:
    """Mean squared jerk of both segments together [m²/s⁶]: (J₁T₁ + J₂T₂)/(T₁ + T₂)."""
    return (first_cost * first_time + second_cost * second_time) / (first_time + second_time)


@dataclass(frozen=True)
class Detour:
    """The two-segment plan chosen in a step: the via and both segments (batches of one)."""

    position: FloatArray
    """(3,) the via's CoG position [m, NED]."""
    velocity: FloatArray
    """(3,) its velocity [m/s]."""
    time: float
    """Time from the plan's start to the via [s]."""
    obstacle: int
    """The obstacle it passes (spheres first, then cylinders)."""
    side: int
    """Which way round (:data:`companion.planning.via_sampler.SIDE_NAMES`)."""
    first: Primitive
    """Start → via (the one the controller flies)."""
    second: Primitive
    """Via → ring end state."""
    rate_jump: float
    """The planned body rate's jump at the via [rad/s]."""
