"""Compiled kernels of the planner's hot path: sampling, generation and every check fused.

The numpy modules (:mod:`~companion.planning.goal_sampler`, :mod:`~companion.planning.primitive`,
:mod:`~companion.planning.feasibility`, :mod:`~companion.planning.collision`,
:mod:`~companion.planning.bernstein`) define the algorithms and stay their reference; the
kernels here compute the same numbers in compiled code (numba, ``nogil``: a planning thread
does not hold the GIL), without temporaries of the batch's size:

* :func:`sample_into` — a step's whole candidate grid from its factors: end states, Mueller's
  closed form, cost, selection cost and the stop check, into arrays kept between steps;
* :func:`generate_into` — the closed form for given end states (the committed goal);
* :func:`check_into` — for the candidates ``order[lo:hi]``, in that order: thrust and the
  roll-free body rate (degree 16; or the degree-8 bound, ``rate_check``), walls and
  half-spaces (degree 5), obstacles (degree 10 and 5, branch and bound on the clearance),
  each by the same recursive halving, the same tolerances and the same per-candidate section
  budget as the reference, so that verdicts
  (reason codes included), witness times and clearances agree. The first levels run for
  blocks of candidates at once (vectorised over candidates; the input levels always, the wall
  levels in exhaustive mode without general half-spaces); the reference decides sections
  level by level for the whole batch, a kernel does the same levels for one candidate at a
  time, which gives the same sections in the same order.

Modes of :func:`check_into`: *cascade* (what the planner runs) stops checking a candidate at
its first failed check, in the order inputs → walls → obstacles (inputs reject the most), and
returns at the first proven-feasible candidate; *exhaustive* runs every check on every
candidate and combines the verdicts by maximum (what :func:`companion.planning.collision.
check_candidates` returns), for benchmarks and tests.

The kernels are compiled on first use and cached on disk (``cache=True``); :func:`warm_up`
compiles and runs them on a small batch, :meth:`companion.planning.planner.Planner.warm_up`
plans on a synthetic ring; the service does both before it arms the vehicle.

Why one module of ~1,700 lines rather than a package (generation, inputs, walls, obstacles,
block, driver): numba's on-disk cache notices changes only to the file that defines a kernel,
not to the files of the kernels it inlines or calls, so a helper edited in another file would
leave its callers' cached machine code stale. With every kernel here, any edit recompiles all
of them. The sections below follow the data flow of a check.

Units and frames: SI, world NED, as in the reference modules.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from math import comb
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import NDArray

from companion.model.environment import (
    CylinderObstacle,
    Environment,
    HalfSpace,
    SphereObstacle,
)
from companion.planning.bernstein import (
    SECTION_BUDGET,
    bernstein_at_nodes,
    binomials,
    halving_matrices,
    interpolation_nodes,
    monomial_at_nodes,
    monomial_to_bernstein,
    values_to_bernstein,
)
from companion.planning.collision import ABS_TOL, axis_bounds, obstacle_set, wall_planes
from companion.planning.feasibility import (
    END_RATE_SLACK,
    RATE_CHECKS,
    REL_TOL,
    FeasibilityLimits,
    Outcome,
    validate_primitive,
)
from companion.planning.primitive import _GAINS, Primitive

FloatArray = NDArray[np.float64]

_njit: Any = njit  # numba's stubs do not list the ``_nrt`` flag


def _kernel(inline: bool = False, contract: bool = True, cache: bool = True) -> Any:
    """The compile options of every kernel here.

    ``cache``: compiled once per machine, loaded from disk afterwards; ``nogil``: a planning
    thread runs beside the asyncio loop; ``_nrt=False``: no numba runtime, hence no reference
    counting of arrays (atomic operations that took half the time of the checks) — the
    kernels allocate nothing, every buffer comes from the caller; ``error_model="numpy"``: a
    division is a division (no zero test and exception path, which keeps a loop from being
    vectorised; every divisor here is a positive duration, mass or constant);
    ``fastmath={"contract"}``:
    multiply-adds may fuse in the checks (the only relaxation; bounds and clearances stay
    within 1e-14 relative of the reference, far inside the checks' 1e-9 rounding slack). The
    generation keeps strict IEEE order (``contract=False``): its coefficients and costs equal
    the reference's bit for bit, cancellations included. (``cache=False`` only for inline
    kernels built from source, which are compiled into their callers.)
    """
    return _njit(
        cache=cache,
        nogil=True,
        _nrt=False,
        fastmath={"contract"} if contract else False,
        error_model="numpy",
        inline="always" if inline else "never",
    )


# ---- constants of the algorithms (the same matrices the reference uses) ----
_GAIN = np.ascontiguousarray(_GAINS)
_N8 = np.ascontiguousarray(interpolation_nodes(8))
# Matrices acting from the left are stored transposed ([input, output]): the kernels
# accumulate all outputs at once (independent sums, in the reference's order of inputs).
_F_AT_NODES = np.ascontiguousarray(monomial_at_nodes(4, 8).T)  # (5, 9): F at the nodes
_DF_AT_NODES = np.ascontiguousarray(monomial_at_nodes(4, 8, derivative=1).T)  # dF/ds
_W8 = np.ascontiguousarray(values_to_bernstein(8).T)
_E8 = np.ascontiguousarray(bernstein_at_nodes(8).T)
_L8 = np.ascontiguousarray(halving_matrices(8)[0])
_R8 = np.ascontiguousarray(halving_matrices(8)[1])
_N5 = np.ascontiguousarray(interpolation_nodes(5))
_P_AT_NODES5 = np.ascontiguousarray(monomial_at_nodes(5, 5).T)  # (6, 6)
_E5 = np.ascontiguousarray(bernstein_at_nodes(5).T)
_L5 = np.ascontiguousarray(halving_matrices(5)[0])
_R5 = np.ascontiguousarray(halving_matrices(5)[1])
_M5 = np.ascontiguousarray(monomial_to_bernstein(5))
_N10 = np.ascontiguousarray(interpolation_nodes(10))
_P_AT_NODES10 = np.ascontiguousarray(monomial_at_nodes(5, 10).T)  # (6, 11)
_W10 = np.ascontiguousarray(values_to_bernstein(10).T)
_L10 = np.ascontiguousarray(halving_matrices(10)[0])
_R10 = np.ascontiguousarray(halving_matrices(10)[1])
# the exact rate (degree 16), [output, input] as written in the reference's sums
_M4 = np.ascontiguousarray(monomial_to_bernstein(4).T)  # (5, 5): F's Bernstein coefficients
_E16_8 = np.ascontiguousarray(bernstein_at_nodes(16, 8))  # (9, 17): values at the 9 nodes
_BINOM = np.zeros((17, 17))  # _BINOM[n, k] = C(n, k)
for _n in range(17):
    _BINOM[_n, : _n + 1] = binomials(_n)

_CAP = SECTION_BUDGET
_REL = REL_TOL
_ABS = ABS_TOL
_CLEARANCE_REFINEMENT = 16.0  # as in the reference's obstacle branch and bound

_OK = 0
_VIOLATED = 1
_UNDECIDED = 2

_IND_THRUST = int(Outcome.INDETERMINABLE_THRUST)
_IND_RATES = int(Outcome.INDETERMINABLE_RATES)
_IND_WALLS = int(Outcome.INDETERMINABLE_WALLS)
_IND_OBST = int(Outcome.INDETERMINABLE_OBSTACLES)
_BAD_RATES = int(Outcome.INFEASIBLE_RATES)
_BAD_LOW = int(Outcome.INFEASIBLE_THRUST_LOW)
_BAD_HIGH = int(Outcome.INFEASIBLE_THRUST_HIGH)
_BAD_WALLS = int(Outcome.INFEASIBLE_WALLS)
_BAD_OBST = int(Outcome.INFEASIBLE_OBSTACLES)

LIMIT_FIELDS = (
    "mass",
    "damping",
    "f_min",
    "f_max",
    "omega_max",
    "min_section_time",
    "vehicle_radius",
    "obstacle_margin",
    "clearance_tolerance",
    "clearance_relative_tolerance",
    "rate_check",
    "force_offset_x",
    "force_offset_y",
    "force_offset_z",
)
"""Order of the scalars in the ``limits`` vector the kernels take (:func:`limit_vector`)."""

_MASS, _DAMP, _FMIN, _FMAX, _WMAX, _MINSEC, _VRAD, _OMARGIN, _CTOL, _CRTOL, _RATES, _FBX = range(12)
_RATE_MODE = {"bound": 0.0, "bound_then_exact": 1.0, "exact": 2.0}
"""``rate_check`` in the limit vector: the bound, the bound then the exact rate, the exact rate."""
assert set(_RATE_MODE) == set(RATE_CHECKS)


# ---------------------------------------------------------------------------------------------
# Generation
# ---------------------------------------------------------------------------------------------


@_kernel(inline=True, contract=False)
def _axis(p0, v0, a0, pf, vf, af, t, inv, inv3):
    """One axis of the closed form: (α, β, γ, J·T⁶ term); NaN end components are free."""
    fp = not math.isnan(pf)
    fv = not math.isnan(vf)
    fa = not math.isnan(af)
    case = 4 * fp + 2 * fv + fa
    x0 = pf - p0 - v0 * t - 0.5 * a0 * t * t if fp else 0.0
    x1 = (vf - v0 - a0 * t) * t if fv else 0.0
    x2 = (af - a0) * (t * t) if fa else 0.0
    A = _GAIN[case, 0, 0] * x0 + _GAIN[case, 0, 1] * x1 + _GAIN[case, 0, 2] * x2
    B = _GAIN[case, 1, 0] * x0 + _GAIN[case, 1, 1] * x1 + _GAIN[case, 1, 2] * x2
    G = _GAIN[case, 2, 0] * x0 + _GAIN[case, 2, 1] * x1 + _GAIN[case, 2, 2] * x2
    term = G * G + B * G + (B * B + A * G) / 3.0 + A * B / 4.0 + A * A / 20.0
    return A * (inv3 * inv * inv), B * (inv3 * inv), G * inv3, term


@_kernel(inline=True, contract=False)
def _axis_fixed(p0, v0, a0, pf, vf, af, t, inv, inv3):
    """:func:`_axis` with every end component fixed (no branch): the same numbers."""
    x0 = pf - p0 - v0 * t - 0.5 * a0 * t * t
    x1 = (vf - v0 - a0 * t) * t
    x2 = (af - a0) * (t * t)
    A = _GAIN[7, 0, 0] * x0 + _GAIN[7, 0, 1] * x1 + _GAIN[7, 0, 2] * x2
    B = _GAIN[7, 1, 0] * x0 + _GAIN[7, 1, 1] * x1 + _GAIN[7, 1, 2] * x2
    G = _GAIN[7, 2, 0] * x0 + _GAIN[7, 2, 1] * x1 + _GAIN[7, 2, 2] * x2
    term = G * G + B * G + (B * B + A * G) / 3.0 + A * B / 4.0 + A * A / 20.0
    return A * (inv3 * inv * inv), B * (inv3 * inv), G * inv3, term


@_kernel(contract=False)
def generate_into(p0, v0, a0, pf, vf, af, duration, alpha, beta, gamma, cost):
    """Jerk coefficients (N, 3) and cost (N,) of every candidate, written into the outputs.

    Start states are (1, 3) (shared) or (N, 3); end states (N, 3) with NaN marking a free
    component; ``duration`` (N,) > 0 [s]. Same closed form as
    :func:`companion.planning.primitive.generate`, which validates (this does not).
    """
    n = duration.shape[0]
    shared = p0.shape[0] == 1
    for i in range(n):
        cost[i] = _generate_row(
            i, 0 if shared else i, p0, v0, a0, pf, vf, af, duration[i], alpha, beta, gamma
        )


@_kernel(inline=True, contract=False)
def _generate_row(i, s, p0, v0, a0, pf, vf, af, t, alpha, beta, gamma):
    """Candidate ``i`` of :func:`generate_into` (start row ``s``, duration ``t``): writes its
    coefficients, returns its cost."""
    inv = 1.0 / t
    inv3 = inv * inv * inv
    total = 0.0
    for k in range(3):
        a, b, g, term = _axis(
            p0[s, k], v0[s, k], a0[s, k], pf[i, k], vf[i, k], af[i, k], t, inv, inv3
        )
        alpha[i, k] = a
        beta[i, k] = b
        gamma[i, k] = g
        total += term
    return total * (inv3 * inv3)


@_kernel(inline=True, contract=False)
def _stop_travel(u0, t_r, m, d, k, f):
    """D(u0)/u0 [s] of :func:`companion.planning.braking.stopping_travel` (same formula)."""
    if u0 <= 1e-9:
        return t_r + m / (k + d)
    v_c = f / k if k > 0.0 else math.inf
    u1 = min(u0, v_c)
    capped = (m / d) * ((u0 - u1) - (f / d) * math.log((f + d * u0) / (f + d * u1)))
    return (u0 * t_r + capped + m * u1 / (k + d)) / u0


@_kernel(contract=False)
def sample_into(
    horizons, tips, directions, speeds, thrusts, ring_v, angles, consts, p0, v0, a0,
    normals, offsets, duration, alpha, beta, gamma, cost, selection, safe,
):  # fmt: skip
    """The whole candidate grid of one step, straight from its factors (no goal set built).

    Factors as :class:`companion.planning.goal_sampler.GoalGrid` (candidate
    ((((k·D + d)·R + r)·S + s)·F + f)); ``consts`` = (tip length, m̃, d, f_b x, y, z,
    duration weight, angle weight, then the stop model's t_r, m_w, d_w, k, F_max of
    :class:`companion.planning.braking.StopModel`); start (1, 3). Writes per candidate its
    horizon, jerk coefficients, cost, selection cost and whether its stop point (braking to
    rest from the end state) is inside the planes ``normals · p ≤ offsets`` — the numbers
    :meth:`GoalGrid.expand`, :func:`generate_into` and the planner's stop check give.
    """
    K = horizons.shape[0]
    D = tips.shape[1]
    R = directions.shape[1]
    S = speeds.shape[0]
    F = thrusts.shape[0]
    L = consts[0]
    mass = consts[1]
    damp = consts[2]
    w_t = consts[6]
    w_a = consts[7]
    t_r = consts[8]
    m_w = consts[9]
    d_w = consts[10]
    k_b = consts[11]
    f_b = consts[12]
    free_acc = math.isnan(thrusts[0])  # all end thrusts are given, or none (free end acceleration)
    if not free_acc:
        _sample_fixed_into(
            horizons, tips, directions, speeds, thrusts, ring_v, angles, consts, p0, v0, a0,
            normals, offsets, duration, alpha, beta, gamma, cost, selection, safe,
        )  # fmt: skip
        return
    i = 0
    for k in range(K):
        t = horizons[k]
        inv = 1.0 / t
        inv3 = inv * inv * inv
        for d in range(D):
            for r in range(R):
                theta = angles[r]
                for sp in range(S):
                    speed = speeds[sp]
                    w0 = ring_v[k, 0] + speed * directions[k, r, 0]
                    w1 = ring_v[k, 1] + speed * directions[k, r, 1]
                    w2 = ring_v[k, 2] + speed * directions[k, r, 2]
                    u0 = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
                    travel = _stop_travel(u0, t_r, m_w, d_w, k_b, f_b)
                    for f in range(F):
                        total = 0.0
                        st0 = 0.0
                        st1 = 0.0
                        st2 = 0.0
                        for a in range(3):
                            u = directions[k, r, a]
                            pos = tips[k, d, a] - L * u
                            vel = ring_v[k, a] + speed * u
                            acc = (thrusts[f] * u - damp * vel - consts[3 + a]) / mass
                            ca, cb, cg, term = _axis(
                                p0[0, a], v0[0, a], a0[0, a], pos, vel, acc, t, inv, inv3
                            )
                            alpha[i, a] = ca
                            beta[i, a] = cb
                            gamma[i, a] = cg
                            total += term
                            stop = pos + vel * travel
                            if a == 0:
                                st0 = stop
                            elif a == 1:
                                st1 = stop
                            else:
                                st2 = stop
                        ok = _inside(st0, st1, st2, normals, offsets)
                        c = total * (inv3 * inv3)
                        cost[i] = c
                        duration[i] = t
                        selection[i] = c + w_t * t + w_a * (theta * theta)
                        safe[i] = ok
                        i += 1


@_kernel(inline=True, contract=False)
def _sample_fixed_into(
    horizons, tips, directions, speeds, thrusts, ring_v, angles, consts, p0, v0, a0,
    normals, offsets, duration, alpha, beta, gamma, cost, selection, safe,
):  # fmt: skip
    """:func:`sample_into` with every end thrust given (every end component fixed): each
    operation at the loop level of the factors it depends on — the start's terms per horizon,
    the end position's per tip point and direction, the velocity's, the stop point and its
    plane test per speed — and only the end acceleration's per thrust; the same operations on
    the same operands, so the same numbers as :func:`_axis_fixed` per candidate."""
    K, D, R, S, F = (
        horizons.shape[0],
        tips.shape[1],
        directions.shape[1],
        speeds.shape[0],
        thrusts.shape[0],
    )
    L, mass, damp, w_t, w_a = consts[0], consts[1], consts[2], consts[6], consts[7]
    i = 0
    for k in range(K):
        t = horizons[k]
        inv = 1.0 / t
        inv3 = inv * inv * inv
        s_a = inv3 * inv * inv
        s_b = inv3 * inv
        tt = t * t
        scale = inv3 * inv3
        # the start's terms of x0 = pf − p0 − v0 t − ½ a0 t², x1 = (vf − v0 − a0 t) t
        v0t0 = v0[0, 0] * t
        v0t1 = v0[0, 1] * t
        v0t2 = v0[0, 2] * t
        h0 = 0.5 * a0[0, 0] * t * t
        h1 = 0.5 * a0[0, 1] * t * t
        h2 = 0.5 * a0[0, 2] * t * t
        a0t0 = a0[0, 0] * t
        a0t1 = a0[0, 1] * t
        a0t2 = a0[0, 2] * t
        for d in range(D):
            for r in range(R):
                theta = angles[r]
                angle_cost = w_a * (theta * theta)
                u_0 = directions[k, r, 0]
                u_1 = directions[k, r, 1]
                u_2 = directions[k, r, 2]
                pos0 = tips[k, d, 0] - L * u_0
                pos1 = tips[k, d, 1] - L * u_1
                pos2 = tips[k, d, 2] - L * u_2
                x00 = pos0 - p0[0, 0] - v0t0 - h0
                x01 = pos1 - p0[0, 1] - v0t1 - h1
                x02 = pos2 - p0[0, 2] - v0t2 - h2
                for sp in range(S):
                    speed = speeds[sp]
                    vel0 = ring_v[k, 0] + speed * u_0
                    vel1 = ring_v[k, 1] + speed * u_1
                    vel2 = ring_v[k, 2] + speed * u_2
                    u0 = math.sqrt(vel0 * vel0 + vel1 * vel1 + vel2 * vel2)
                    travel = _stop_travel(u0, consts[8], consts[9], consts[10], consts[11],
                                          consts[12])  # fmt: skip
                    ok = _stop_ok(pos0, pos1, pos2, vel0, vel1, vel2, travel, normals, offsets)
                    x10 = (vel0 - v0[0, 0] - a0t0) * t
                    x11 = (vel1 - v0[0, 1] - a0t1) * t
                    x12 = (vel2 - v0[0, 2] - a0t2) * t
                    # the gains' first two products, summed as _axis_fixed sums them
                    pa0 = _GAIN[7, 0, 0] * x00 + _GAIN[7, 0, 1] * x10
                    pb0 = _GAIN[7, 1, 0] * x00 + _GAIN[7, 1, 1] * x10
                    pg0 = _GAIN[7, 2, 0] * x00 + _GAIN[7, 2, 1] * x10
                    pa1 = _GAIN[7, 0, 0] * x01 + _GAIN[7, 0, 1] * x11
                    pb1 = _GAIN[7, 1, 0] * x01 + _GAIN[7, 1, 1] * x11
                    pg1 = _GAIN[7, 2, 0] * x01 + _GAIN[7, 2, 1] * x11
                    pa2 = _GAIN[7, 0, 0] * x02 + _GAIN[7, 0, 1] * x12
                    pb2 = _GAIN[7, 1, 0] * x02 + _GAIN[7, 1, 1] * x12
                    pg2 = _GAIN[7, 2, 0] * x02 + _GAIN[7, 2, 1] * x12
                    dv0 = damp * vel0
                    dv1 = damp * vel1
                    dv2 = damp * vel2
                    for f in range(F):
                        thrust = thrusts[f]
                        acc0 = (thrust * u_0 - dv0 - consts[3]) / mass
                        acc1 = (thrust * u_1 - dv1 - consts[4]) / mass
                        acc2 = (thrust * u_2 - dv2 - consts[5]) / mass
                        x20 = (acc0 - a0[0, 0]) * tt
                        x21 = (acc1 - a0[0, 1]) * tt
                        x22 = (acc2 - a0[0, 2]) * tt
                        A0 = pa0 + _GAIN[7, 0, 2] * x20
                        B0 = pb0 + _GAIN[7, 1, 2] * x20
                        G0 = pg0 + _GAIN[7, 2, 2] * x20
                        A1 = pa1 + _GAIN[7, 0, 2] * x21
                        B1 = pb1 + _GAIN[7, 1, 2] * x21
                        G1 = pg1 + _GAIN[7, 2, 2] * x21
                        A2 = pa2 + _GAIN[7, 0, 2] * x22
                        B2 = pb2 + _GAIN[7, 1, 2] * x22
                        G2 = pg2 + _GAIN[7, 2, 2] * x22
                        alpha[i, 0] = A0 * s_a
                        alpha[i, 1] = A1 * s_a
                        alpha[i, 2] = A2 * s_a
                        beta[i, 0] = B0 * s_b
                        beta[i, 1] = B1 * s_b
                        beta[i, 2] = B2 * s_b
                        gamma[i, 0] = G0 * inv3
                        gamma[i, 1] = G1 * inv3
                        gamma[i, 2] = G2 * inv3
                        total = 0.0
                        total += _term(A0, B0, G0)
                        total += _term(A1, B1, G1)
                        total += _term(A2, B2, G2)
                        c = total * scale
                        cost[i] = c
                        duration[i] = t
                        selection[i] = c + w_t * t + angle_cost
                        safe[i] = ok
                        i += 1


@_kernel(inline=True, contract=False)
def _term(A, B, G):
    """One axis's J·T⁶ term of the closed form (as :func:`_axis` sums it)."""
    return G * G + B * G + (B * B + A * G) / 3.0 + A * B / 4.0 + A * A / 20.0


@_kernel(contract=False)
def pairs_into(
    goal, horizons, tips, directions, speeds, thrusts, ring_v, angles, consts, p0, v0, a0,
    t1, first_cost, first_jerk, normals, offsets, duration, alpha, beta, gamma, cost,
    selection, safe, jump,
):  # fmt: skip
    """The second segments of two-segment candidates (docs/design.md §6.1), straight from the
    grid's factors: pair i joins the via state (``p0``, ``v0``, ``a0`` (M, 3), reached at
    ``t1`` (M,) [s] by a first segment of cost ``first_cost`` (M,) ending with jerk
    ``first_jerk`` (M, 3)) to grid goal ``goal[i]`` (as :func:`sample_into` numbers them).

    Writes per pair the second segment's duration T − T₁, jerk coefficients and cost, the
    selection cost of the pair ((J₁T₁ + J₂T₂)/(T₁ + T₂) + w_T T + w_θ θ²), the stop check of
    its end state and the rate jump at the via, m̃‖F × (j₂(0) − j₁(T₁))‖/‖F‖² (+inf where F =
    0) — the numbers of :meth:`GoalGrid.goals`, :func:`generate_into`,
    :func:`companion.planning.two_segment.combined_cost`, ``rate_jump`` and the planner's
    stop check, in their order of operations. ``consts`` as :func:`sample_into`'s.
    """
    D = tips.shape[1]
    R = directions.shape[1]
    S = speeds.shape[0]
    F = thrusts.shape[0]
    L = consts[0]
    mass = consts[1]
    damp = consts[2]
    w_t = consts[6]
    w_a = consts[7]
    t_r = consts[8]
    m_w = consts[9]
    d_w = consts[10]
    k_b = consts[11]
    f_b = consts[12]
    free_acc = math.isnan(thrusts[0])
    for i in range(goal.shape[0]):
        g = goal[i]
        f = g % F
        rest = g // F
        sp = rest % S
        rest = rest // S
        r = rest % R
        rest = rest // R
        d = rest % D
        k = rest // D
        horizon = horizons[k]
        first = t1[i]
        t = horizon - first
        inv = 1.0 / t
        inv3 = inv * inv * inv
        speed = speeds[sp]
        theta = angles[r]
        w0 = ring_v[k, 0] + speed * directions[k, r, 0]
        w1 = ring_v[k, 1] + speed * directions[k, r, 1]
        w2 = ring_v[k, 2] + speed * directions[k, r, 2]
        u0 = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
        travel = _stop_travel(u0, t_r, m_w, d_w, k_b, f_b)
        total = 0.0
        st0 = 0.0
        st1 = 0.0
        st2 = 0.0
        for a in range(3):
            u = directions[k, r, a]
            pos = tips[k, d, a] - L * u
            vel = ring_v[k, a] + speed * u
            acc = (thrusts[f] * u - damp * vel - consts[3 + a]) / mass
            if free_acc:
                ca, cb, cg, term = _axis(p0[i, a], v0[i, a], a0[i, a], pos, vel, acc, t, inv, inv3)
            else:
                ca, cb, cg, term = _axis_fixed(
                    p0[i, a], v0[i, a], a0[i, a], pos, vel, acc, t, inv, inv3
                )
            alpha[i, a] = ca
            beta[i, a] = cb
            gamma[i, a] = cg
            total += term
            stop = pos + vel * travel
            if a == 0:
                st0 = stop
            elif a == 1:
                st1 = stop
            else:
                st2 = stop
        ok = _inside(st0, st1, st2, normals, offsets)
        c = total * (inv3 * inv3)
        duration[i] = t
        cost[i] = c
        mean = (first_cost[i] * first + c * t) / (first + t)
        selection[i] = mean + w_t * horizon + w_a * (theta * theta)
        safe[i] = ok
        jump[i] = _jump(i, mass, damp, consts, a0, v0, gamma, first_jerk)


@_kernel(contract=False)
def end_acc_jerk_into(p0, v0, a0, alpha, beta, gamma, duration, acceleration, jerk):
    """Acceleration and jerk (N, 3) at t = T of each candidate (start states (1, 3) or
    (N, 3)): :meth:`companion.planning.primitive.Primitive.acceleration` and ``jerk`` at
    ``duration``, their coefficients and Horner steps in their order of operations."""
    shared = p0.shape[0] == 1
    for i in range(duration.shape[0]):
        s = 0 if shared else i
        t = duration[i]
        for a in range(3):
            # the scaled monomials' coefficients, differentiated as Primitive.coefficients does
            c2 = a0[s, a] / 2.0 * 2.0
            c3 = gamma[i, a] / 6.0 * 3.0
            c4 = beta[i, a] / 24.0 * 4.0
            c5 = alpha[i, a] / 120.0 * 5.0
            d0 = c2 * 1.0
            d1 = c3 * 2.0
            d2 = c4 * 3.0
            d3 = c5 * 4.0
            acceleration[i, a] = (((0.0 * t + d3) * t + d2) * t + d1) * t + d0
            jerk[i, a] = ((0.0 * t + d3 * 3.0) * t + d2 * 2.0) * t + d1 * 1.0


@_kernel(inline=True, contract=False)
def _stop_ok(px, py, pz, vx, vy, vz, travel, normals, offsets):
    """Whether the stop point p + v · travel is inside every plane (the planner's stop
    check: :meth:`companion.planning.planner.Planner.inside_walls` of the stop point)."""
    return _inside(px + vx * travel, py + vy * travel, pz + vz * travel, normals, offsets)


@_kernel(inline=True, contract=False)
def _inside(x, y, z, normals, offsets):
    """Whether the point (x, y, z) satisfies every plane ``normals · p ≤ offsets`` (the
    products summed as :meth:`companion.planning.planner.Planner.inside_walls` sums them)."""
    ok = True
    for h in range(normals.shape[0]):
        if not (normals[h, 0] * x + normals[h, 1] * y + normals[h, 2] * z <= offsets[h]):
            ok = False
    return ok


@_kernel(contract=False)
def stop_safe_into(position, velocity, consts, normals, offsets, safe):
    """:meth:`companion.planning.planner.Planner.stop_safe` of end states (N, 3) each into
    ``safe`` (N,): braking to rest from each, inside the planes; ``consts`` as
    :func:`sample_into`'s (the stop model at 8–12)."""
    for i in range(position.shape[0]):
        vx = velocity[i, 0]
        vy = velocity[i, 1]
        vz = velocity[i, 2]
        u0 = math.sqrt(vx * vx + vy * vy + vz * vz)
        travel = _stop_travel(u0, consts[8], consts[9], consts[10], consts[11], consts[12])
        safe[i] = _stop_ok(
            position[i, 0], position[i, 1], position[i, 2], vx, vy, vz, travel, normals, offsets
        )


@_kernel(contract=False)
def explicit_pairs_into(
    p0, v0, a0, t1, first_cost, first_jerk, pf, vf, af, horizon, angle, consts, normals,
    offsets, duration, alpha, beta, gamma, cost, selection, safe, jump,
):  # fmt: skip
    """:func:`pairs_into` for end states given as such (``pf``, ``vf``, ``af`` (M, 3),
    ``horizon`` (M,) [s] from the plan's start, approach ``angle`` (M,) [rad]) instead of
    grid indices: the committed goals joined to the committed via. The numbers of
    :func:`generate_into`, ``combined_cost``, the selection cost, the stop check and
    ``rate_jump``."""
    mass = consts[1]
    damp = consts[2]
    w_t = consts[6]
    w_a = consts[7]
    for i in range(pf.shape[0]):
        first = t1[i]
        t = horizon[i] - first
        c = _generate_row(i, i, p0, v0, a0, pf, vf, af, t, alpha, beta, gamma)
        duration[i] = t
        cost[i] = c
        mean = (first_cost[i] * first + c * t) / (first + t)
        theta = angle[i]
        selection[i] = mean + w_t * horizon[i] + w_a * (theta * theta)
        vx = vf[i, 0]
        vy = vf[i, 1]
        vz = vf[i, 2]
        u0 = math.sqrt(vx * vx + vy * vy + vz * vz)
        travel = _stop_travel(u0, consts[8], consts[9], consts[10], consts[11], consts[12])
        safe[i] = _stop_ok(pf[i, 0], pf[i, 1], pf[i, 2], vx, vy, vz, travel, normals, offsets)
        jump[i] = _jump(i, mass, damp, consts, a0, v0, gamma, first_jerk)


@_kernel(inline=True, contract=False)
def _jump(i, mass, damp, consts, a0, v0, gamma, first_jerk):
    """The rate jump at the via of pair ``i`` (:func:`pairs_into`), F continuous there."""
    fx = mass * a0[i, 0] + damp * v0[i, 0] + consts[3]
    fy = mass * a0[i, 1] + damp * v0[i, 1] + consts[4]
    fz = mass * a0[i, 2] + damp * v0[i, 2] + consts[5]
    jx = gamma[i, 0] - first_jerk[i, 0]
    jy = gamma[i, 1] - first_jerk[i, 1]
    jz = gamma[i, 2] - first_jerk[i, 2]
    cx = fy * jz - fz * jy
    cy = fz * jx - fx * jz
    cz = fx * jy - fy * jx
    f2 = fx * fx + fy * fy + fz * fz
    cross = math.sqrt(cx * cx + cy * cy + cz * cz)
    return mass * cross / f2 if f2 > 0.0 else math.inf


@_kernel(contract=False)
def grid_factors_into(centres, normals, vehicle, flip, disc, cap, unit, tips, directions):
    """The per-horizon factors of :func:`companion.planning.goal_sampler.goal_grid` — the
    unit ring normals (K, 3) (turned towards the vehicle at ``vehicle`` (3,) if ``flip``), the
    tip points (K, D, 3) from the scaled disc pattern (D, 2) and the approach directions
    (K, R, 3) from the cap pattern (R, 3) in the basis of ``orthonormal_basis`` — into
    ``unit``, ``tips`` and ``directions``: numpy's numbers in numpy's order of operations
    (norms summed left to right, as numpy's reduction over three components does; tested)."""
    for k in range(centres.shape[0]):
        m0 = normals[k, 0]
        m1 = normals[k, 1]
        m2 = normals[k, 2]
        norm = math.sqrt(m0 * m0 + m1 * m1 + m2 * m2)
        n0 = m0 / norm
        n1 = m1 / norm
        n2 = m2 / norm
        if flip:
            t0 = centres[k, 0] - vehicle[0]
            t1 = centres[k, 1] - vehicle[1]
            t2 = centres[k, 2] - vehicle[2]
            if t0 * n0 + t1 * n1 + t2 * n2 < 0.0:
                n0 = -n0
                n1 = -n1
                n2 = -n2
        unit[k, 0] = n0
        unit[k, 1] = n1
        unit[k, 2] = n2
        # the world axis least aligned with n (the first of equals, as argmin), one-hot
        h0, h1, h2 = 1.0, 0.0, 0.0
        if abs(n1) < abs(n0) and abs(n1) <= abs(n2):
            h0, h1, h2 = 0.0, 1.0, 0.0
        elif abs(n2) < abs(n0) and abs(n2) < abs(n1):
            h0, h1, h2 = 0.0, 0.0, 1.0
        c0 = n1 * h2 - n2 * h1
        c1 = n2 * h0 - n0 * h2
        c2 = n0 * h1 - n1 * h0
        length = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
        e0 = c0 / length
        e1 = c1 / length
        e2 = c2 / length
        f0 = n1 * e2 - n2 * e1
        f1 = n2 * e0 - n0 * e2
        f2 = n0 * e1 - n1 * e0
        for d in range(disc.shape[0]):
            a = disc[d, 0]
            b = disc[d, 1]
            tips[k, d, 0] = centres[k, 0] + a * e0 + b * f0
            tips[k, d, 1] = centres[k, 1] + a * e1 + b * f1
            tips[k, d, 2] = centres[k, 2] + a * e2 + b * f2
        for r in range(cap.shape[0]):
            a = cap[r, 0]
            b = cap[r, 1]
            c = cap[r, 2]
            directions[k, r, 0] = a * e0 + b * f0 + c * n0
            directions[k, r, 1] = a * e1 + b * f1 + c * n1
            directions[k, r, 2] = a * e2 + b * f2 + c * n2


def grid_factors(
    centres: FloatArray, normals: FloatArray, vehicle_position: FloatArray, flip: bool,
    disc: FloatArray, cap: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray]:  # fmt: skip
    """:func:`companion.planning.goal_sampler.grid_factors` by :func:`grid_factors_into`."""
    k, d, r = centres.shape[0], disc.shape[0], cap.shape[0]
    unit, tips, dirs = np.empty((k, 3)), np.empty((k, d, 3)), np.empty((k, r, 3))
    grid_factors_into(
        np.ascontiguousarray(centres), np.ascontiguousarray(normals),
        np.ascontiguousarray(vehicle_position), bool(flip), np.ascontiguousarray(disc),
        np.ascontiguousarray(cap), unit, tips, dirs,
    )  # fmt: skip
    return unit, tips, dirs


# ---------------------------------------------------------------------------------------------
# Scratch layout
# ---------------------------------------------------------------------------------------------
# Every buffer is allocated once per kernel call and indexed, never sliced: a view per
# section or candidate would cost reference counting in the inner loops. Sections of one
# candidate live in ping-pong buffers ``[parity, section, ...]``.
#   vec  (11, 18)  rows: 4 PV, 5 GV (input node values),
#                  7 sq (squared distances), 8–10 the wall coefficients of the three axes
#   tt   (2, 2, CAP)  [parity, 0 = t0 / 1 = h, section]
#   ints (5, CAP)  rows: 0 verdict, 1 reason, 2 sections to split, 3–4 open axes (walls)
#   wits (CAP,)    witness s of each section, or its clearance bound (obstacles)
_PV, _GV, _SQ, _WC = 4, 5, 7, 8


# Small matrix-vector products: the inputs are read into scalars first and each output is
# one expression, so that stores cannot alias the inputs and the compiler vectorises over
# the outputs (sums in ascending input order, as the accumulating loops would have them).


@_kernel(inline=True)
def _load9(A, i0, i1, i2):
    return (
        A[i0, i1, i2, 0],
        A[i0, i1, i2, 1],
        A[i0, i1, i2, 2],
        A[i0, i1, i2, 3],
        A[i0, i1, i2, 4],
        A[i0, i1, i2, 5],
        A[i0, i1, i2, 6],
        A[i0, i1, i2, 7],
        A[i0, i1, i2, 8],
    )


@_kernel(inline=True)
def _row9(M, j, b):
    return (
        M[0, j] * b[0]
        + M[1, j] * b[1]
        + M[2, j] * b[2]
        + M[3, j] * b[3]
        + M[4, j] * b[4]
        + M[5, j] * b[5]
        + M[6, j] * b[6]
        + M[7, j] * b[7]
        + M[8, j] * b[8]
    )


@_kernel(inline=True)
def _load6(A, i0, i1, i2):
    return (
        A[i0, i1, i2, 0],
        A[i0, i1, i2, 1],
        A[i0, i1, i2, 2],
        A[i0, i1, i2, 3],
        A[i0, i1, i2, 4],
        A[i0, i1, i2, 5],
    )


@_kernel(inline=True)
def _row6(M, j, b):
    return (
        M[0, j] * b[0]
        + M[1, j] * b[1]
        + M[2, j] * b[2]
        + M[3, j] * b[3]
        + M[4, j] * b[4]
        + M[5, j] * b[5]
    )


@_kernel(inline=True)
def _load11(A, i0, i1, i2):
    return (
        A[i0, i1, i2, 0],
        A[i0, i1, i2, 1],
        A[i0, i1, i2, 2],
        A[i0, i1, i2, 3],
        A[i0, i1, i2, 4],
        A[i0, i1, i2, 5],
        A[i0, i1, i2, 6],
        A[i0, i1, i2, 7],
        A[i0, i1, i2, 8],
        A[i0, i1, i2, 9],
        A[i0, i1, i2, 10],
    )


@_kernel(inline=True)
def _row11(M, j, b):
    return (
        M[0, j] * b[0]
        + M[1, j] * b[1]
        + M[2, j] * b[2]
        + M[3, j] * b[3]
        + M[4, j] * b[4]
        + M[5, j] * b[5]
        + M[6, j] * b[6]
        + M[7, j] * b[7]
        + M[8, j] * b[8]
        + M[9, j] * b[9]
        + M[10, j] * b[10]
    )


@_kernel(inline=True)
def _last_above9(v, x):
    """The last degree-8 node whose value in v exceeds x, or −1."""
    w = -1.0
    w = _N8[0] if v[0] > x else w
    w = _N8[1] if v[1] > x else w
    w = _N8[2] if v[2] > x else w
    w = _N8[3] if v[3] > x else w
    w = _N8[4] if v[4] > x else w
    w = _N8[5] if v[5] > x else w
    w = _N8[6] if v[6] > x else w
    w = _N8[7] if v[7] > x else w
    w = _N8[8] if v[8] > x else w
    return w


@_kernel(inline=True)
def _last_below9(v, x):
    """The last degree-8 node whose value in v is below x, or −1."""
    w = -1.0
    w = _N8[0] if v[0] < x else w
    w = _N8[1] if v[1] < x else w
    w = _N8[2] if v[2] < x else w
    w = _N8[3] if v[3] < x else w
    w = _N8[4] if v[4] < x else w
    w = _N8[5] if v[5] < x else w
    w = _N8[6] if v[6] < x else w
    w = _N8[7] if v[7] < x else w
    w = _N8[8] if v[8] < x else w
    return w


@_kernel(inline=True)
def _last_outside6(v, lo, hi):
    """The last degree-5 node whose value in v is outside [lo, hi], or −1."""
    w = -1.0
    w = _N5[0] if (v[0] > hi) | (v[0] < lo) else w
    w = _N5[1] if (v[1] > hi) | (v[1] < lo) else w
    w = _N5[2] if (v[2] > hi) | (v[2] < lo) else w
    w = _N5[3] if (v[3] > hi) | (v[3] < lo) else w
    w = _N5[4] if (v[4] > hi) | (v[4] < lo) else w
    w = _N5[5] if (v[5] > hi) | (v[5] < lo) else w
    return w


@_kernel(inline=True)
def _inside6(b, lo, hi):
    """Whether the hull of the 6 coefficients b lies in [lo, hi] (branch-free)."""
    return (max(b[0], b[1], b[2], b[3], b[4], b[5]) <= hi) & (
        min(b[0], b[1], b[2], b[3], b[4], b[5]) >= lo
    )


@_kernel(inline=True)
def _product6(M, b):
    """The 6 outputs of the 6 × 6 matrix M (stored [input, output]) applied to b."""
    return (
        _row6(M, 0, b),
        _row6(M, 1, b),
        _row6(M, 2, b),
        _row6(M, 3, b),
        _row6(M, 4, b),
        _row6(M, 5, b),
    )


@_kernel(inline=True)
def _product9(M, b):
    """The 9 outputs of the 9 × 9 matrix M (stored [input, output]) applied to b."""
    return (
        _row9(M, 0, b),
        _row9(M, 1, b),
        _row9(M, 2, b),
        _row9(M, 3, b),
        _row9(M, 4, b),
        _row9(M, 5, b),
        _row9(M, 6, b),
        _row9(M, 7, b),
        _row9(M, 8, b),
    )


@_kernel(inline=True)
def _path_monomials(p, v, a, g, b, al, T):
    """One axis of a CoG path in s = t/T from its start state (p, v, a) and Mueller's
    (γ, β, α): its 6 monomial coefficients [m]."""
    T2 = T * T
    T3 = T2 * T
    T4 = T3 * T
    return (p, v * T, a / 2.0 * T2, g / 6.0 * T3, b / 24.0 * T4, al / 120.0 * (T4 * T))


@_kernel(inline=True)
def _path_coefficients(p0, v0, a0, alpha, beta, gamma, i, s, k, T):
    """Axis k of candidate i's CoG path in s = t/T: its 6 monomial coefficients [m]
    (the reference's ``scaled_coefficients(primitive.coefficients(0))``)."""
    return _path_monomials(p0[s, k], v0[s, k], a0[s, k], gamma[i, k], beta[i, k], alpha[i, k], T)


@_kernel(inline=True)
def _halve_span(tt, par, q, nxt, r, split):
    """Section q's span (t0, h) halved into the next level's sections r (left) and split + r
    (right): the layout of every halving here, lefts first, as the reference orders them."""
    half = 0.5 * tt[par, 1, q]
    tt[nxt, 0, r] = tt[par, 0, q]
    tt[nxt, 0, split + r] = tt[par, 0, q] + half
    tt[nxt, 1, r] = half
    tt[nxt, 1, split + r] = half


# ---------------------------------------------------------------------------------------------
# Thrust and body rates
# ---------------------------------------------------------------------------------------------


@_kernel(inline=True)
def _input_hull(p_max, p_min, g_min, g_max, lim, exact):
    """From the hull of a section's coefficients: (proven, thrust proven).

    ``p_max``/``p_min``: extremes of ‖F‖²'s coefficients, ``g_min``/``g_max`` of
    ω²‖F‖² − ‖Ḟ‖²'s (with ``exact``: of ω²‖F‖⁴ − ‖F × Ḟ‖²'s); the slack against rounding
    scales with their magnitudes.
    """
    fmax2 = lim[_FMAX] * lim[_FMAX]
    fmin2 = lim[_FMIN] * lim[_FMIN]
    w2 = lim[_WMAX] * lim[_WMAX]
    p_abs = max(p_max, -p_min)
    p_tol = _REL * max(fmax2, p_abs)
    g_tol = _REL * (2.0 * w2 * (p_abs * p_abs if exact else p_abs) + max(g_max, -g_min))
    # branch-free (``&``, ``|``), so that the block's loops over candidates vectorise
    thrust_ok = (p_max <= fmax2 - p_tol) & ((lim[_FMIN] <= 0.0) | (p_min >= fmin2 + p_tol))
    return thrust_ok & (g_min >= g_tol), thrust_ok


@_kernel(inline=True)
def _node_slack(pv_abs, gv_abs, lim, exact):
    """Slack (‖F‖² [N²], ω²‖F‖² − ‖Ḟ‖² [N²/s²] or with ``exact`` ω²‖F‖⁴ − ‖F × Ḟ‖²
    [N⁴/s²]) of a violation from the node values' largest magnitudes: a violation must exceed
    its limit by this much."""
    fmax2 = lim[_FMAX] * lim[_FMAX]
    w2 = lim[_WMAX] * lim[_WMAX]
    scale = pv_abs * pv_abs if exact else pv_abs
    return _REL * max(fmax2, pv_abs), _REL * (2.0 * w2 * scale + gv_abs)


@_kernel(inline=True)
def _hull_verdict(pb, gb, lim):
    """(proven, thrust proven) from the hull of a section's coefficients: 9 of ‖F‖² (pb),
    9 of ω²‖F‖² − ‖Ḟ‖² (gb) (:func:`_input_hull`)."""
    return _input_hull(
        max(pb[0], pb[1], pb[2], pb[3], pb[4], pb[5], pb[6], pb[7], pb[8]),
        min(pb[0], pb[1], pb[2], pb[3], pb[4], pb[5], pb[6], pb[7], pb[8]),
        min(gb[0], gb[1], gb[2], gb[3], gb[4], gb[5], gb[6], gb[7], gb[8]),
        max(gb[0], gb[1], gb[2], gb[3], gb[4], gb[5], gb[6], gb[7], gb[8]),
        lim,
        False,
    )


@_kernel(inline=True)
def _node_violation(pv, gv, lim, exact):
    """The violation among a section's node values, 9 of ‖F‖² (pv) and 9 of
    ω²‖F‖² − ‖Ḟ‖² (gv; with ``exact`` ω²‖F‖⁴ − ‖F × Ḟ‖²): (reason, node s), reason 0 if none.

    The highest-precedence reason (thrust high > thrust low > rates) at its last violating
    node; the slack comes from the values' own magnitudes (:func:`_node_slack`).
    Branch-free but for the precedence, for the block as for the halving.
    """
    fmax2 = lim[_FMAX] * lim[_FMAX]
    low = lim[_FMIN] * lim[_FMIN] if lim[_FMIN] > 0.0 else -np.inf
    pv_abs = max(abs(pv[0]), abs(pv[1]), abs(pv[2]), abs(pv[3]), abs(pv[4]), abs(pv[5]),
                 abs(pv[6]), abs(pv[7]), abs(pv[8]))  # fmt: skip
    gv_abs = max(abs(gv[0]), abs(gv[1]), abs(gv[2]), abs(gv[3]), abs(gv[4]), abs(gv[5]),
                 abs(gv[6]), abs(gv[7]), abs(gv[8]))  # fmt: skip
    p_tol, g_tol = _node_slack(pv_abs, gv_abs, lim, exact)
    w_high = _last_above9(pv, fmax2 + p_tol)
    w_low = _last_below9(pv, low - p_tol)
    w_rates = _last_below9(gv, -g_tol)
    reason = 0
    wit = 0.0
    if w_rates >= 0.0:
        reason, wit = _BAD_RATES, w_rates
    if w_low >= 0.0:
        reason, wit = _BAD_LOW, w_low
    if w_high >= 0.0:
        reason, wit = _BAD_HIGH, w_high
    return reason, wit


@_kernel(inline=True)
def _input_section(B, par, q, vec, have_values, lim):
    """Classify section q of the input polynomials: (verdict, reason, witness s).

    ``B[par, q, 0]``/``B[par, q, 1]``: Bernstein coefficients (9,) of ‖F‖² and
    ω²‖F‖² − ‖Ḟ‖²; their values at the nodes are ``vec[_PV]``/``vec[_GV]`` if
    ``have_values``, else computed here.
    """
    pb = _load9(B, par, q, 0)
    gb = _load9(B, par, q, 1)
    proven, thrust_ok = _hull_verdict(pb, gb, lim)
    if proven:
        return _OK, _IND_RATES, 0.0
    if have_values:
        pv = (vec[_PV, 0], vec[_PV, 1], vec[_PV, 2], vec[_PV, 3], vec[_PV, 4],
              vec[_PV, 5], vec[_PV, 6], vec[_PV, 7], vec[_PV, 8])  # fmt: skip
        gv = (vec[_GV, 0], vec[_GV, 1], vec[_GV, 2], vec[_GV, 3], vec[_GV, 4],
              vec[_GV, 5], vec[_GV, 6], vec[_GV, 7], vec[_GV, 8])  # fmt: skip
        bad, wit = _node_violation(pv, gv, lim, False)
    else:
        bad, wit = _node_violation(_product9(_E8, pb), _product9(_E8, gb), lim, False)
    if bad:
        return _VIOLATED, bad, wit
    return _UNDECIDED, _IND_RATES if thrust_ok else _IND_THRUST, 0.0


@_kernel(inline=True)
def _first_level(tt, T):
    """A halving's first level, the one section [0, T] of parity 0: (parity, live sections,
    code, witness)."""
    tt[0, 0, 0] = 0.0
    tt[0, 1, 0] = T
    return 0, 1, 0, np.nan


@_kernel(inline=True)
def _next_level(live, par, code, tt, ints, wits, min_sec):
    """The step between two levels of a halving, once the ``live`` sections of parity ``par``
    are classified (``ints[0]`` verdict, ``ints[1]`` reason, ``wits`` witness s):
    (code, witness time [s] or NaN, sections to split, listed in ``ints[2]``; 0 ends it).

    A violation ends it with the highest reason at its last section's witness; an undecided
    section shorter than twice the minimum, or a level beyond the section budget, records its
    reason (the reference's rules, :func:`companion.planning.bernstein.bisect_sections`).
    """
    witness = np.nan
    any_bad = False
    for q in range(live):
        if ints[0, q] == _VIOLATED:
            any_bad = True
            code = max(code, ints[1, q])
    if any_bad:
        for q in range(live):
            if ints[0, q] == _VIOLATED and ints[1, q] == code:
                witness = tt[par, 0, q] + wits[q] * tt[par, 1, q]
        return code, witness, 0
    split = 0
    for q in range(live):
        if ints[0, q] == _UNDECIDED:
            if 0.5 * tt[par, 1, q] < min_sec:
                code = max(code, ints[1, q])
            else:
                ints[2, split] = q
                split += 1
    if 2 * split > _CAP:
        for r in range(split):
            code = max(code, ints[1, ints[2, r]])
        return code, witness, 0
    return code, witness, split


@_kernel(inline=True)
def _bisect_inputs(T, lim, vec, B, tt, ints, wits):
    """Recursive halving of the input sections of one candidate of duration T [s].

    Level 1 comes from :func:`_inputs_block`: its coefficients in ``B[0, 0]``, its node
    values in ``vec[_PV]``/``vec[_GV]``. Returns (code, witness time [s]).
    """
    par, live, code, witness = _first_level(tt, T)
    have_values = True
    min_sec = lim[_MINSEC]
    while True:
        for q in range(live):
            v, r, w = _input_section(B, par, q, vec, have_values, lim)
            ints[0, q] = v
            ints[1, q] = r
            wits[q] = w
        have_values = False
        code, witness, split = _next_level(live, par, code, tt, ints, wits, min_sec)
        if split == 0:
            break
        nxt = 1 - par
        for r in range(split):
            q = ints[2, r]
            for poly in range(2):
                b = _load9(B, par, q, poly)
                for j in range(9):
                    B[nxt, r, poly, j] = _row9(_L8, j, b)
                    B[nxt, split + r, poly, j] = _row9(_R8, j, b)
            _halve_span(tt, par, q, nxt, r, split)
        live = 2 * split
        par = nxt
    return code, witness


# ---------------------------------------------------------------------------------------------
# Walls and half-spaces
# ---------------------------------------------------------------------------------------------


@_kernel(inline=True)
def _open_axes(B, par, q, mask, lower, upper):
    """The axes of ``mask`` (bits 0–2) whose coefficients on section q do not prove the bounds.

    An axis proven on a section is proven on its halves (their coefficients are convex
    combinations of its own), and none of its nodes can violate a bound: its halves need
    neither halving nor testing. (General planes couple the axes: with any, all stay open.)
    """
    out = 0
    for a in range(3):
        if mask & (1 << a):
            if not _inside6(_load6(B, par, q, a), lower[a] + _ABS, upper[a] - _ABS):
                out |= 1 << a
    return out


@_kernel(inline=True)
def _wall_proven(B, par, q, lower, upper, g_norm, g_off):
    """Whether the hull of section q's coefficients keeps the CoG inside every plane."""
    ok = True
    for a in range(3):
        if not _inside6(_load6(B, par, q, a), lower[a] + _ABS, upper[a] - _ABS):
            ok = False
    hg = g_norm.shape[0]
    for p in range(hg):
        worst = -np.inf
        for j in range(6):
            v = (
                g_norm[p, 0] * B[par, q, 0, j]
                + g_norm[p, 1] * B[par, q, 1, j]
                + g_norm[p, 2] * B[par, q, 2, j]
            )
            worst = max(worst, v - g_off[p])
        if not worst <= -_ABS:
            ok = False
    return ok


@_kernel(inline=True)
def _wall_nodes(B, par, q, X, have_values, mask, lower, upper, g_norm, g_off):
    """Violations among the node values X (3, 6) of section q: (VIOLATED, s) or UNDECIDED.

    Only the axes of ``mask`` are evaluated and tested (the others are proven on q).
    """
    hg = g_norm.shape[0]
    if not have_values:
        for a in range(3):
            if mask & (1 << a):
                b = _load6(B, par, q, a)
                for j in range(6):
                    X[a, j] = _row6(_E5, j, b)
    wit = -1.0
    for j in range(6):
        hit = False
        for a in range(3):
            if mask & (1 << a) and (X[a, j] > upper[a] + _ABS or X[a, j] < lower[a] - _ABS):
                hit = True
        for p in range(hg):
            v = g_norm[p, 0] * X[0, j] + g_norm[p, 1] * X[1, j] + g_norm[p, 2] * X[2, j]
            if v - g_off[p] > _ABS:
                hit = True
        if hit:
            wit = _N5[j]
    if wit >= 0.0:
        return _VIOLATED, wit
    return _UNDECIDED, 0.0


@_kernel(inline=True)
def _check_walls_one(
    i,
    s,
    p0,
    v0,
    a0,
    alpha,
    beta,
    gamma,
    duration,
    lim,
    lower,
    upper,
    g_norm,
    g_off,
    vec,
    X,
    B,
    tt,
    ints,
    wits,
):
    """Wall and half-space verdict of candidate i: (code, witness time [s])."""
    T = duration[i]
    for k in range(3):
        cc = _path_coefficients(p0, v0, a0, alpha, beta, gamma, i, s, k, T)
        for j in range(6):
            B[0, 0, k, j] = _row6(_M5, j, cc)
            vec[_WC + k, j] = cc[j]  # kept for the node values, needed only if unproven
    if _wall_proven(B, 0, 0, lower, upper, g_norm, g_off):
        return 0, np.nan
    for k in range(3):
        cc = (vec[_WC + k, 0], vec[_WC + k, 1], vec[_WC + k, 2], vec[_WC + k, 3],
              vec[_WC + k, 4], vec[_WC + k, 5])  # fmt: skip
        for j in range(6):
            X[k, j] = _row6(_P_AT_NODES5, j, cc)
    par = 0
    tt[0, 0, 0] = 0.0
    tt[0, 1, 0] = T
    hg = g_norm.shape[0]
    ints[3, 0] = 7  # open axes of each section: rows 3 + parity
    live = 1
    code = 0
    witness = np.nan
    have_values = True
    min_sec = lim[_MINSEC]
    while True:
        any_bad = False
        for q in range(live):
            mask = 7 if hg else _open_axes(B, par, q, ints[3 + par, q], lower, upper)
            if hg and _wall_proven(B, par, q, lower, upper, g_norm, g_off):
                mask = 0
            ints[3 + par, q] = mask
            if mask == 0:
                ints[0, q] = _OK
                continue
            v, w = _wall_nodes(B, par, q, X, have_values, mask, lower, upper, g_norm, g_off)
            ints[0, q] = v
            if v == _VIOLATED:
                any_bad = True
                witness = tt[par, 0, q] + w * tt[par, 1, q]
        have_values = False
        if any_bad:
            code = _BAD_WALLS
            break
        split = 0
        for q in range(live):
            if ints[0, q] == _UNDECIDED:
                if 0.5 * tt[par, 1, q] < min_sec:
                    code = _IND_WALLS
                else:
                    ints[2, split] = q
                    split += 1
        if split == 0:
            break
        if 2 * split > _CAP:
            code = _IND_WALLS
            break
        nxt = 1 - par
        for r in range(split):
            q = ints[2, r]
            mask = ints[3 + par, q]
            for a in range(3):
                if mask & (1 << a):
                    b = _load6(B, par, q, a)
                    for j in range(6):
                        B[nxt, r, a, j] = _row6(_L5, j, b)
                        B[nxt, split + r, a, j] = _row6(_R5, j, b)
            ints[3 + nxt, r] = mask
            ints[3 + nxt, split + r] = mask
            _halve_span(tt, par, q, nxt, r, split)
        live = 2 * split
        par = nxt
    return code, witness


# ---------------------------------------------------------------------------------------------
# Obstacles
# ---------------------------------------------------------------------------------------------


@_kernel(inline=True)
def _obstacle_section(RB, ZB, par, q, radius, height, is_cyl, vrad):
    """Clearance of section q [m]: (lower bound, value at s = 0, value at s = 1)."""
    lower = np.inf
    e0 = np.inf
    e1 = np.inf
    for o in range(radius.shape[0]):
        r_min = RB[par, q, o, 0]
        for j in range(1, 11):
            r_min = min(r_min, RB[par, q, o, j])
        z_min = ZB[par, q, o, 0]
        z_max = z_min
        for j in range(1, 6):
            z_min = min(z_min, ZB[par, q, o, j])
            z_max = max(z_max, ZB[par, q, o, j])
        rad_lo = math.sqrt(max(r_min, 0.0)) - radius[o]
        rad0 = math.sqrt(max(RB[par, q, o, 0], 0.0)) - radius[o]
        rad1 = math.sqrt(max(RB[par, q, o, 10], 0.0)) - radius[o]
        if is_cyl[o]:
            z0 = ZB[par, q, o, 0]
            z1 = ZB[par, q, o, 5]
            lo = max(rad_lo, max(-z_max, z_min - height[o]))
            c0 = max(rad0, max(-z0, z0 - height[o]))
            c1 = max(rad1, max(-z1, z1 - height[o]))
        else:
            lo = rad_lo
            c0 = rad0
            c1 = rad1
        lower = min(lower, lo - vrad)
        e0 = min(e0, c0 - vrad)
        e1 = min(e1, c1 - vrad)
    return lower, e0, e1


@_kernel()
def _check_obstacles_one(
    i,
    s,
    p0,
    v0,
    a0,
    alpha,
    beta,
    gamma,
    duration,
    lim,
    center,
    velocity,
    radius,
    height,
    is_cyl,
    offset,
    vec,
    C,
    X,
    RB,
    ZB,
    tt,
    ints,
    wits,
):
    """Obstacle verdict of candidate i: (code, witness time [s], min clearance [m]).

    ``offset`` [s]: the candidate starts this long after the obstacles' reference time (a
    second segment starts at its via); their centres are moved by ``velocity · offset``
    first, as :func:`companion.planning.collision.check_obstacles` does."""
    T = duration[i]
    K = radius.shape[0]
    for k in range(3):
        cc = _path_coefficients(p0, v0, a0, alpha, beta, gamma, i, s, k, T)
        for c in range(6):
            C[c, k] = cc[c]
    for j in range(11):
        for k in range(3):
            X[j, k] = 0.0
    for c in range(6):
        for j in range(11):
            w = _P_AT_NODES10[c, j]
            for k in range(3):
                X[j, k] += w * C[c, k]
    for o in range(K):
        cx = center[o, 0] + velocity[o, 0] * offset
        cy = center[o, 1] + velocity[o, 1] * offset
        cz = center[o, 2] + velocity[o, 2] * offset
        for j in range(11):
            tn = _N10[j] * T
            dx = X[j, 0] - (cx + velocity[o, 0] * tn)
            dy = X[j, 1] - (cy + velocity[o, 1] * tn)
            sq = dx * dx + dy * dy
            if not is_cyl[o]:
                dz = X[j, 2] - (cz + velocity[o, 2] * tn)
                sq += dz * dz
            vec[_SQ, j] = sq
        x = (
            vec[_SQ, 0],
            vec[_SQ, 1],
            vec[_SQ, 2],
            vec[_SQ, 3],
            vec[_SQ, 4],
            vec[_SQ, 5],
            vec[_SQ, 6],
            vec[_SQ, 7],
            vec[_SQ, 8],
            vec[_SQ, 9],
            vec[_SQ, 10],
        )
        for j in range(11):
            RB[0, 0, o, j] = _row11(_W10, j, x)
        for j in range(6):
            ZB[0, 0, o, j] = 0.0
        for c in range(6):
            zc = C[c, 2]
            if c == 0:
                zc -= cz
            elif c == 1:
                zc -= velocity[o, 2] * T
            for j in range(6):
                ZB[0, 0, o, j] += _M5[c, j] * zc
    margin = lim[_OMARGIN]
    tol = lim[_CTOL]
    rel_tol = lim[_CRTOL]
    min_sec = lim[_MINSEC]
    floor = min_sec / _CLEARANCE_REFINEMENT
    vrad = lim[_VRAD]
    par = 0
    tt[0, 0, 0] = 0.0
    tt[0, 1, 0] = T
    live = 1
    upper = np.inf
    dropped = np.inf
    witness = np.nan
    while live > 0:
        had_witness = not math.isnan(witness)
        for q in range(live):
            lo, e0, e1 = _obstacle_section(RB, ZB, par, q, radius, height, is_cyl, vrad)
            wits[q] = lo
            e = min(e0, e1)
            upper = min(upper, e)
            if e < margin - _ABS and not had_witness:
                witness = tt[par, 0, q] + (0.0 if e0 <= e1 else tt[par, 1, q])
        alive = upper >= margin - _ABS
        split = 0
        for q in range(live):
            lo = wits[q]
            h = tt[par, 1, q]
            undecided = alive and lo < margin + _ABS and 0.5 * h >= min_sec
            loose = alive and lo < upper - tol - rel_tol * (upper - margin) and 0.5 * h >= floor
            if undecided or loose:
                ints[2, split] = q
                split += 1
            else:
                dropped = min(dropped, lo)
        if split == 0:
            break
        if 2 * split > _CAP:
            for r in range(split):
                dropped = min(dropped, wits[ints[2, r]])
            break
        nxt = 1 - par
        for r in range(split):
            q = ints[2, r]
            for o in range(K):
                b = _load11(RB, par, q, o)
                for j in range(11):
                    RB[nxt, r, o, j] = _row11(_L10, j, b)
                    RB[nxt, split + r, o, j] = _row11(_R10, j, b)
                z = _load6(ZB, par, q, o)
                for j in range(6):
                    ZB[nxt, r, o, j] = _row6(_L5, j, z)
                    ZB[nxt, split + r, o, j] = _row6(_R5, j, z)
            _halve_span(tt, par, q, nxt, r, split)
        live = 2 * split
        par = nxt
    clearance = min(upper, dropped)
    if upper < margin - _ABS:
        return _BAD_OBST, witness, clearance
    return (0 if clearance >= margin + _ABS else _IND_OBST), np.nan, clearance


# ---------------------------------------------------------------------------------------------
# The first levels across candidates
# ---------------------------------------------------------------------------------------------
# The first levels of the input and wall checks are the same arithmetic for every candidate,
# so they run for a block of up to ``BLOCK`` candidates at once, the candidate innermost: each
# loop below runs over the block's lanes with a body free of branches (selects, ``&``/``|``),
# which the compiler vectorises. The first level is the scalar halving's first level, the same
# formulas in the same order (and the numpy reference's, feasibility.input_bernstein), so its
# violations and witnesses are the halving's. Deeper levels are used here for proofs only: a
# candidate whose sections are all proven two or three levels down is feasible for the halving
# too (a node there cannot violate a limit its section's hull proves, far inside the
# tolerances), whatever the rounding of the halves. What the block leaves undecided goes on to
# the halving, one candidate at a time, from its first level.

BLOCK = 64
"""Candidates per block of the first levels."""

# Block buffers are flat, (rows × BLOCK), element ``row * BLOCK + lane``: every row offset is
# a constant of the code, so the compiler sees that the rows a loop reads and the rows it
# writes do not overlap, and vectorises without runtime overlap checks (row-strided 2-D
# buffers needed more of those checks than it allows, and stayed scalar).
_FC_T = 15  # FC (16 rows): F's coefficients in s (3 axes × 5), then the duration T [s]
_RAW_P, _RAW_V, _RAW_A, _RAW_G, _RAW_B, _RAW_AL, _RAW_T = 0, 3, 6, 9, 12, 15, 18  # RAW (19 rows)
_NV_G = 9  # NV, NB (18 rows): ‖F‖² then ω²‖F‖² − ‖Ḟ‖², at the nodes / Bernstein coefficients


@_kernel(inline=True)
def _lane9(A, r, l):
    """Rows r … r + 8 of lane l of a flat block buffer."""
    K = BLOCK
    return (
        A[r * K + l],
        A[(r + 1) * K + l],
        A[(r + 2) * K + l],
        A[(r + 3) * K + l],
        A[(r + 4) * K + l],
        A[(r + 5) * K + l],
        A[(r + 6) * K + l],
        A[(r + 7) * K + l],
        A[(r + 8) * K + l],
    )


@_kernel(inline=True)
def _lane6(A, r, l):
    """Rows r … r + 5 of lane l of a flat block buffer."""
    K = BLOCK
    return (
        A[r * K + l],
        A[(r + 1) * K + l],
        A[(r + 2) * K + l],
        A[(r + 3) * K + l],
        A[(r + 4) * K + l],
        A[(r + 5) * K + l],
    )


@_kernel(inline=True)
def _split6(b):
    """De Casteljau's halving of degree-5 Bernstein coefficients b at s = 1/2: (left, right).

    The same halves as the halving matrices up to rounding (averages instead of weighted
    sums); used for proofs only, whose ABS_TOL margin covers that rounding.
    """
    d10 = 0.5 * (b[0] + b[1])
    d11 = 0.5 * (b[1] + b[2])
    d12 = 0.5 * (b[2] + b[3])
    d13 = 0.5 * (b[3] + b[4])
    d14 = 0.5 * (b[4] + b[5])
    d20 = 0.5 * (d10 + d11)
    d21 = 0.5 * (d11 + d12)
    d22 = 0.5 * (d12 + d13)
    d23 = 0.5 * (d13 + d14)
    d30 = 0.5 * (d20 + d21)
    d31 = 0.5 * (d21 + d22)
    d32 = 0.5 * (d22 + d23)
    d40 = 0.5 * (d30 + d31)
    d41 = 0.5 * (d31 + d32)
    d50 = 0.5 * (d40 + d41)
    return (b[0], d10, d20, d30, d40, d50), (d50, d41, d32, d23, d14, b[5])


@_kernel(inline=True)
def _wall_levels(cc, lower, upper):
    """The first three levels of one axis of a path, from its monomial coefficients cc in s:
    (unproven by the whole path, unproven by one of its halves, proven by the halves or their
    halves, the last node s outside the bounds or −1). Branch-free, for the block."""
    hi = upper - _ABS
    lo = lower + _ABS
    b0 = _product6(_M5, cc)
    whole = _inside6(b0, lo, hi)
    w = _last_outside6(_product6(_P_AT_NODES5, cc), lower - _ABS, upper + _ABS)
    left, right = _split6(b0)
    ll, lr = _split6(left)
    rl, rr = _split6(right)
    pl = _inside6(left, lo, hi)
    pr = _inside6(right, lo, hi)
    pl2 = pl | (_inside6(ll, lo, hi) & _inside6(lr, lo, hi))
    pr2 = pr | (_inside6(rl, lo, hi) & _inside6(rr, lo, hi))
    return (
        not whole,
        (not whole) & ((not pl) | (not pr)),
        whole | (pl2 & pr2),
        -1.0 if whole else w,
    )


@_kernel(inline=True)
def _split9(b):
    """De Casteljau's halving of degree-8 Bernstein coefficients b at s = 1/2: (left, right).

    The halves of the halving matrices up to rounding (averages instead of weighted sums);
    used for proofs only, whose tolerances (REL_TOL, ABS_TOL) are far above that rounding.
    """
    d10 = 0.5 * (b[0] + b[1])
    d11 = 0.5 * (b[1] + b[2])
    d12 = 0.5 * (b[2] + b[3])
    d13 = 0.5 * (b[3] + b[4])
    d14 = 0.5 * (b[4] + b[5])
    d15 = 0.5 * (b[5] + b[6])
    d16 = 0.5 * (b[6] + b[7])
    d17 = 0.5 * (b[7] + b[8])
    d20 = 0.5 * (d10 + d11)
    d21 = 0.5 * (d11 + d12)
    d22 = 0.5 * (d12 + d13)
    d23 = 0.5 * (d13 + d14)
    d24 = 0.5 * (d14 + d15)
    d25 = 0.5 * (d15 + d16)
    d26 = 0.5 * (d16 + d17)
    d30 = 0.5 * (d20 + d21)
    d31 = 0.5 * (d21 + d22)
    d32 = 0.5 * (d22 + d23)
    d33 = 0.5 * (d23 + d24)
    d34 = 0.5 * (d24 + d25)
    d35 = 0.5 * (d25 + d26)
    d40 = 0.5 * (d30 + d31)
    d41 = 0.5 * (d31 + d32)
    d42 = 0.5 * (d32 + d33)
    d43 = 0.5 * (d33 + d34)
    d44 = 0.5 * (d34 + d35)
    d50 = 0.5 * (d40 + d41)
    d51 = 0.5 * (d41 + d42)
    d52 = 0.5 * (d42 + d43)
    d53 = 0.5 * (d43 + d44)
    d60 = 0.5 * (d50 + d51)
    d61 = 0.5 * (d51 + d52)
    d62 = 0.5 * (d52 + d53)
    d70 = 0.5 * (d60 + d61)
    d71 = 0.5 * (d61 + d62)
    d80 = 0.5 * (d70 + d71)
    return (
        (b[0], d10, d20, d30, d40, d50, d60, d70, d80),
        (d80, d71, d62, d53, d44, d35, d26, d17, b[8]),
    )


@_kernel(inline=True)
def _force_monomials(XR, u, lim, k):
    """Axis k of F of lane u (start state, coefficients and duration in the rows _RAW_* of XR)
    in s = t/T: its 5 monomial coefficients [N] (the reference's
    ``scaled_coefficients(force_coefficients(…))``, in its order)."""
    K = BLOCK
    mass = lim[_MASS]
    d = lim[_DAMP]
    T = XR[_RAW_T * K + u]
    T2 = T * T
    T3 = T2 * T
    T4 = T3 * T
    v = XR[(_RAW_V + k) * K + u]
    a = XR[(_RAW_A + k) * K + u]
    g = XR[(_RAW_G + k) * K + u]
    b = XR[(_RAW_B + k) * K + u]
    al = XR[(_RAW_AL + k) * K + u]
    return (
        mass * a + d * v + lim[_FBX + k],
        (mass * g + d * a) * T,
        ((0.5 * mass) * b + (0.5 * d) * g) * T2,
        ((mass / 6.0) * al + (d / 6.0) * b) * T3,
        ((d / 24.0) * al) * T4,
    )


@_kernel()
def _gather_block(order, base, m, p0, v0, a0, alpha, beta, gamma, duration, lim, RAW, FC):
    """Candidates ``order[base:base + m]`` into consecutive lanes: their start states,
    Mueller's coefficients and durations in RAW (rows _RAW_*), F's coefficients in s in FC."""
    K = BLOCK
    shared = p0.shape[0] == 1
    for l in range(m):
        i = order[base + l]
        s = 0 if shared else i
        for k in range(3):
            RAW[(_RAW_P + k) * K + l] = p0[s, k]
            RAW[(_RAW_V + k) * K + l] = v0[s, k]
            RAW[(_RAW_A + k) * K + l] = a0[s, k]
            RAW[(_RAW_G + k) * K + l] = gamma[i, k]
            RAW[(_RAW_B + k) * K + l] = beta[i, k]
            RAW[(_RAW_AL + k) * K + l] = alpha[i, k]
        RAW[_RAW_T * K + l] = duration[i]
    for k in range(3):
        r = 5 * k * K
        for l in range(m):
            c = _force_monomials(RAW, l, lim, k)
            FC[r + l] = c[0]
            FC[r + K + l] = c[1]
            FC[r + 2 * K + l] = c[2]
            FC[r + 3 * K + l] = c[3]
            FC[r + 4 * K + l] = c[4]
    for l in range(m):
        FC[_FC_T * K + l] = RAW[_RAW_T * K + l]


@_kernel()
def _inputs_block(m, lim, FC, NV, NB, LI, LQ, LU, CB):
    """The first levels of the input check of a block (after :func:`_gather_block`).

    ``LI[l]``: OK, VIOLATED or UNDECIDED; ``LI[BLOCK + l]``: the violation's reason, its node
    s in ``LQ[l]``; node values NV and Bernstein coefficients NB stay for the halving. The
    first level is the halving's (node violations, then the hull); a candidate it leaves
    undecided is OK when its halves, or the halves of its unproven halves, are proven
    (sections no shorter than the minimum section time, as the halving would cut them).
    """
    K = BLOCK
    w2 = lim[_WMAX] * lim[_WMAX]
    min_sec = lim[_MINSEC]
    # ‖F‖² and ω²‖F‖² − ‖Ḟ‖² at the nodes (Ḟ = dF/ds / T)
    for j in range(9):
        a0 = _F_AT_NODES[0, j]
        a1 = _F_AT_NODES[1, j]
        a2 = _F_AT_NODES[2, j]
        a3 = _F_AT_NODES[3, j]
        a4 = _F_AT_NODES[4, j]
        b0 = _DF_AT_NODES[0, j]
        b1 = _DF_AT_NODES[1, j]
        b2 = _DF_AT_NODES[2, j]
        b3 = _DF_AT_NODES[3, j]
        b4 = _DF_AT_NODES[4, j]
        for l in range(m):
            c = FC
            f0 = (
                a0 * c[l]
                + a1 * c[K + l]
                + a2 * c[2 * K + l]
                + a3 * c[3 * K + l]
                + a4 * c[4 * K + l]
            )
            f1 = (
                a0 * c[5 * K + l] + a1 * c[6 * K + l] + a2 * c[7 * K + l] + a3 * c[8 * K + l]
                + a4 * c[9 * K + l]
            )  # fmt: skip
            f2 = (
                a0 * c[10 * K + l] + a1 * c[11 * K + l] + a2 * c[12 * K + l]
                + a3 * c[13 * K + l] + a4 * c[14 * K + l]
            )  # fmt: skip
            g0 = (
                b0 * c[l]
                + b1 * c[K + l]
                + b2 * c[2 * K + l]
                + b3 * c[3 * K + l]
                + b4 * c[4 * K + l]
            )
            g1 = (
                b0 * c[5 * K + l] + b1 * c[6 * K + l] + b2 * c[7 * K + l] + b3 * c[8 * K + l]
                + b4 * c[9 * K + l]
            )  # fmt: skip
            g2 = (
                b0 * c[10 * K + l] + b1 * c[11 * K + l] + b2 * c[12 * K + l]
                + b3 * c[13 * K + l] + b4 * c[14 * K + l]
            )  # fmt: skip
            p = f0 * f0 + f1 * f1 + f2 * f2
            t = c[_FC_T * K + l]
            NV[j * K + l] = p
            NV[(_NV_G + j) * K + l] = (g0 * g0 + g1 * g1 + g2 * g2) / -(t * t) + w2 * p
    # their Bernstein coefficients, as _input_section on the first level
    for l in range(m):
        pv = _lane9(NV, 0, l)
        gv = _lane9(NV, _NV_G, l)
        for j in range(9):
            NB[j * K + l] = _row9(_W8, j, pv)
            NB[(_NV_G + j) * K + l] = _row9(_W8, j, gv)
    # violations at the nodes, else the hull (as _input_section on the first level)
    for l in range(m):
        bad, wit = _node_violation(_lane9(NV, 0, l), _lane9(NV, _NV_G, l), lim, False)
        proven, _ = _hull_verdict(_lane9(NB, 0, l), _lane9(NB, _NV_G, l), lim)
        state = _OK if proven else _UNDECIDED
        state = _VIOLATED if bad else state
        LI[l] = state
        LI[K + l] = bad
        LQ[l] = wit
    # the halves and quarters of the undecided candidates, gathered into consecutive lanes of
    # CB first (rows as in NB, then T), so that this loop vectorises as well
    nu = 0
    for l in range(m):
        if LI[l] == _UNDECIDED and 0.5 * FC[_FC_T * K + l] >= min_sec:
            LU[nu] = l
            nu += 1
    for u in range(nu):
        l = LU[u]
        for j in range(18):
            CB[j * K + u] = NB[j * K + l]
        CB[18 * K + u] = FC[_FC_T * K + l]
    for u in range(nu):
        pl, pr = _split9(_lane9(CB, 0, u))
        gl, gr = _split9(_lane9(CB, _NV_G, u))
        pll, plr = _split9(pl)
        prl, prr = _split9(pr)
        gll, glr = _split9(gl)
        grl, grr = _split9(gr)
        left = _hull_verdict(pl, gl, lim)[0]
        right = _hull_verdict(pr, gr, lim)[0]
        left2 = left | (_hull_verdict(pll, gll, lim)[0] & _hull_verdict(plr, glr, lim)[0])
        right2 = right | (_hull_verdict(prl, grl, lim)[0] & _hull_verdict(prr, grr, lim)[0])
        quarters = 0.25 * CB[18 * K + u] >= min_sec
        LU[K + u] = (left & right) | (quarters & left2 & right2)
    for u in range(nu):
        if LU[K + u]:
            LI[LU[u]] = _OK


@_kernel()
def _walls_block(m, RAW, lower, upper, min_sec, LP, LW, LQ):
    """The first three levels of the wall check of a block (after :func:`_gather_block`), for
    per-axis bounds only (no general planes): ``LW[l]`` OK, VIOLATED (its witness time [s] in
    ``LQ[l]``) or UNDECIDED, which leaves the candidate to :func:`_check_walls_one`.

    The levels are those of :func:`_check_walls_one`: the whole path (its coefficient hull,
    else a node outside a bound of an unproven axis is the violation), then its halves, then
    their halves (de Casteljau's halving of the parent's coefficients). A candidate is
    decided here when the first level decides it or when, on every unproven axis, both halves
    or all their unproven halves are proven — there a node cannot be outside a bound, so the
    halving would end OK as well; sections shorter than the minimum section time, and
    violations found deeper, are left to the halving.
    """
    K = BLOCK
    for k in range(3):
        for l in range(m):
            cc = _path_monomials(
                RAW[(_RAW_P + k) * K + l], RAW[(_RAW_V + k) * K + l],
                RAW[(_RAW_A + k) * K + l], RAW[(_RAW_G + k) * K + l],
                RAW[(_RAW_B + k) * K + l], RAW[(_RAW_AL + k) * K + l], RAW[_RAW_T * K + l],
            )  # fmt: skip
            for c in range(6):
                LP[(6 * k + c) * K + l] = cc[c]
    for l in range(m):
        LP[18 * K + l] = RAW[_RAW_T * K + l]
    for l in range(m):
        o0, o1, q2, w0 = _wall_levels(_lane6(LP, 0, l), lower[0], upper[0])
        u0, u1, r2, v0_ = _wall_levels(_lane6(LP, 6, l), lower[1], upper[1])
        x0, x1, y2, z0 = _wall_levels(_lane6(LP, 12, l), lower[2], upper[2])
        open0 = o0 | u0 | x0
        open1 = o1 | u1 | x1
        proven2 = q2 & r2 & y2
        last = max(w0, v0_, z0)
        T = LP[18 * K + l]
        state = _UNDECIDED
        deeper = (0.5 * T >= min_sec) & ((not open1) | ((0.25 * T >= min_sec) & proven2))
        state = _OK if deeper else state
        state = _OK if not open0 else state
        state = _VIOLATED if last >= 0.0 else state
        LW[l] = state
        LQ[l] = last * T


# ---------------------------------------------------------------------------------------------
# The exact roll-free rate
# ---------------------------------------------------------------------------------------------
# ‖F‖² and ω²‖F‖⁴ − ‖F × Ḟ‖² in degree-16 Bernstein form, built as the reference builds them
# (feasibility.exact_rate_bernstein: products of F's Bernstein coefficients, every sum in
# ascending order) and halved by de Casteljau's averages, all without contraction
# (``contract=False``): the same numbers as the reference bit for bit, hence the same verdicts
# and witnesses on any CPU (neither side has a matrix product). The first level runs for the
# block's lanes that need it, the lanes innermost, as the other first levels; the halving then
# per candidate. With ``rate_check = "exact"`` every candidate gets here (the bound's levels do
# not run); with ``"bound_then_exact"`` those the bound leaves rejected or undecided on their
# rate, whose verdict is then this one.

_XD = 16  # degree of both polynomials
_XN = _XD + 1  # coefficients of one
# rows of the exact first level's work buffer XW (flat, row × BLOCK, as the block buffers)
_XW_A = 0  # 15: F's monomial coefficients in s (5 per axis) of the block's exact lanes
_XW_B = 15  # 34: the Bernstein form, ‖F‖² (elevated to 16) then ω²‖F‖⁴ − ‖F × Ḟ‖²
_XW_ROWS = 49
_C8 = tuple(float(c) for c in binomials(8))  # the coefficients of 1 in degree 8, scaled
_C2 = tuple(float(c) for c in binomials(2))

# Straight-line arithmetic on tuples of coefficients, register-resident: numba does not unroll a
# loop over a tuple's index, and loops over coefficients with the lanes innermost were bound by
# their own overhead at the few lanes that reach the Bernstein form (and by ~200 divisions). So
# these inline kernels are built from source here, each sum written term by term in the
# reference's order (one rounding per operation, no contraction: bit for bit the reference's).


def _straight_line(name: str, params: str, body: Sequence[str], **names: Any) -> Any:
    """The inline kernel ``name(params)`` with the source lines ``body`` (``names``: the
    globals it reads)."""
    source = f"def {name}({params}):\n" + "".join(f"    {line}\n" for line in body)
    namespace: dict[str, Any] = dict(names)
    exec(compile(source, f"<companion.planning.fused.{name}>", "exec"), namespace)
    return _kernel(inline=True, contract=False, cache=False)(namespace[name])


def _returning(items: Sequence[str]) -> list[str]:
    """The body ``return (item, …,)``."""
    return ["return (" + ", ".join(items) + ",)"]


def _product(m: int, n: int) -> Any:
    """``(a, b) ->`` the m + n + 1 Bernstein coefficients of a product from scaled degree-m and
    degree-n coefficients (C(m, i) a_i, C(n, j) b_j): ``(0.0 + Σ_{i+j=k} a_i b_j) · (1/C(m+n, k))``
    with i ascending (:func:`companion.planning.bernstein.bernstein_product`)."""
    rows = []
    for k in range(m + n + 1):
        terms = " + ".join(f"a[{i}] * b[{k - i}]" for i in range(max(0, k - n), min(m, k) + 1))
        rows.append(f"(0.0 + {terms}) * {1.0 / comb(m + n, k)!r}")
    return _straight_line(f"product{m}_{n}", "a, b", _returning(rows))


def _scaled(n: int) -> Any:
    """``b ->`` b_j C(n, j) for the n + 1 coefficients of degree n."""
    return _straight_line(
        f"scaled{n}", "b", _returning([f"b[{j}] * {float(comb(n, j))!r}" for j in range(n + 1)])
    )


def _sum_scaled(n: int) -> Any:
    """``(a, b, c) ->`` ((a_j + b_j) + c_j) C(n, j): x² + y² + z² of degree n, scaled."""
    items = [f"(a[{j}] + b[{j}] + c[{j}]) * {float(comb(n, j))!r}" for j in range(n + 1)]
    return _straight_line(f"sum_scaled{n}", "a, b, c", _returning(items))


def _casteljau(n: int) -> Any:
    """``b ->`` (left, right): de Casteljau's halving of n + 1 coefficients at s = ½ by averages
    (:func:`companion.planning.bernstein.casteljau_halves`)."""
    body = []
    prev = [f"b[{j}]" for j in range(n + 1)]
    for r in range(1, n + 1):
        body += [f"d{r}_{j} = 0.5 * ({prev[j]} + {prev[j + 1]})" for j in range(n + 1 - r)]
        prev = [f"d{r}_{j}" for j in range(n + 1 - r)]
    left = ["b[0]"] + [f"d{r}_0" for r in range(1, n + 1)]
    right = [f"d{n - j}_{j}" for j in range(n)] + [f"b[{n}]"]
    body.append(f"return ({', '.join(left)}), ({', '.join(right)})")
    return _straight_line(f"casteljau{n}", "b", body)


_bprod4_3 = _product(4, 3)
_bprod4_4 = _product(4, 4)
_bprod7_7 = _product(7, 7)
_bprod8_8 = _product(8, 8)
_bprod14_2 = _product(14, 2)
_scaled3 = _scaled(3)
_scaled4 = _scaled(4)
_sum_scaled8 = _sum_scaled(8)
_sum_scaled14 = _sum_scaled(14)
_split17 = _casteljau(16)
"""De Casteljau's halving of 17 coefficients in registers."""
_bernstein4 = _straight_line(
    "bernstein4",
    "c",
    _returning([" + ".join(f"_M4[{j}, {i}] * c[{i}]" for i in range(5)) for j in range(5)]),
    _M4=_M4,
)
"""F's 5 Bernstein coefficients on an axis from its monomial ones c in s (ascending sums)."""
_hodograph4 = _straight_line(
    "hodograph4", "f", _returning([f"4.0 * (f[{j + 1}] - f[{j}])" for j in range(4)])
)
"""dF/ds's 4 Bernstein coefficients from F's 5 (an axis): 4 (f_{j+1} − f_j)."""
_cross_scaled = _straight_line(
    "cross_scaled",
    "a, b",
    _returning([f"(a[{j}] - b[{j}]) * {float(comb(7, j))!r}" for j in range(8)]),
)
"""(a_j − b_j) C(7, j): an axis of F × dF/ds (degree 7) from its two products, scaled."""
_rate17 = _straight_line(
    "rate17", "q, s, w2, inv_t2", _returning([f"w2 * q[{j}] - s[{j}] * inv_t2" for j in range(17)])
)
"""ω² q_j − s_j / T²: ω²‖F‖⁴ − ‖F × Ḟ‖² from ‖F‖⁴ and ‖F × dF/ds‖² (Ḟ = dF/ds / T)."""
_node17 = _straight_line(
    "node17",
    "b, j",
    ["return " + " + ".join(f"_E16_8[j, {i}] * b[{i}]" for i in range(17))],
    _E16_8=_E16_8,
)
"""The value at degree-8 node j of 17 degree-16 coefficients b (the ascending sum)."""
_values17 = _straight_line(
    "values17", "b", _returning([f"node17(b, {j})" for j in range(9)]), node17=_node17
)
"""The 9 node values of 17 degree-16 coefficients."""
_load17 = _straight_line("load17", "B, o", _returning([f"B[o + {j}]" for j in range(17)]))
"""B[o … o + 16] as a tuple."""
_store17 = _straight_line("store17", "B, o, b", [f"B[o + {j}] = b[{j}]" for j in range(17)])
"""B[o … o + 16] = b."""
_lane17 = _straight_line(
    "lane17", "A, r, l", _returning([f"A[(r + {j}) * {BLOCK} + l]" for j in range(17)])
)
"""Rows r … r + 16 of lane l of a flat block buffer."""
_store_lane17 = _straight_line(
    "store_lane17", "A, r, l, b", [f"A[(r + {j}) * {BLOCK} + l] = b[{j}]" for j in range(17)]
)
"""Rows r … r + 16 of lane l of a flat block buffer = b."""
_lane5 = _straight_line(
    "lane5", "A, r, l", _returning([f"A[(r + {j}) * {BLOCK} + l]" for j in range(5)])
)
"""Rows r … r + 4 of lane l of a flat block buffer."""
_max17 = _straight_line("max17", "b", [f"return max({', '.join(f'b[{j}]' for j in range(17))})"])
"""The largest of 17 values."""
_min17 = _straight_line("min17", "b", [f"return min({', '.join(f'b[{j}]' for j in range(17))})"])
"""The smallest of 17 values."""


@_kernel(inline=True, contract=False)
def _dot5(M, j, c):
    """Σ_i M[i, j] c_i over 5 coefficients, in ascending i (a matrix stored [input, output])."""
    return M[0, j] * c[0] + M[1, j] * c[1] + M[2, j] * c[2] + M[3, j] * c[3] + M[4, j] * c[4]


@_kernel(inline=True, contract=False)
def _exact_at_node(cx, cy, cz, inv_t2, w2, j):
    """(‖F‖², ω²‖F‖⁴ − ‖F × Ḟ‖²) at degree-8 node j from F's coefficients in s per axis."""
    fx = _dot5(_F_AT_NODES, j, cx)
    fy = _dot5(_F_AT_NODES, j, cy)
    fz = _dot5(_F_AT_NODES, j, cz)
    gx = _dot5(_DF_AT_NODES, j, cx)
    gy = _dot5(_DF_AT_NODES, j, cy)
    gz = _dot5(_DF_AT_NODES, j, cz)
    p = (fx * fx + fy * fy) + fz * fz
    x = fy * gz - fz * gy
    y = fz * gx - fx * gz
    z = fx * gy - fy * gx
    return p, w2 * (p * p) - ((x * x + y * y) + z * z) * inv_t2


@_kernel(inline=True)
def _hull17(pb, hb, lim):
    """(proven, thrust proven) from the hull of a section's 17 coefficients of ‖F‖² (pb) and
    17 of ω²‖F‖⁴ − ‖F × Ḟ‖² (hb) (:func:`_input_hull`)."""
    return _input_hull(_max17(pb), _min17(pb), _min17(hb), _max17(hb), lim, True)


@_kernel(inline=True, contract=False)
def _exact_bernstein(cx, cy, cz, inv_t2, w2):
    """The 17 Bernstein coefficients of ‖F‖² (elevated to degree 16) and of
    ω²‖F‖⁴ − ‖F × Ḟ‖² on [0, T], from F's monomial coefficients in s per axis
    (:func:`companion.planning.feasibility.exact_rate_bernstein`, operation for operation)."""
    fx = _bernstein4(cx)
    fy = _bernstein4(cy)
    fz = _bernstein4(cz)
    ax = _scaled4(fx)
    ay = _scaled4(fy)
    az = _scaled4(fz)
    gx = _scaled3(_hodograph4(fx))
    gy = _scaled3(_hodograph4(fy))
    gz = _scaled3(_hodograph4(fz))
    c0 = _cross_scaled(_bprod4_3(ay, gz), _bprod4_3(az, gy))
    c1 = _cross_scaled(_bprod4_3(az, gx), _bprod4_3(ax, gz))
    c2 = _cross_scaled(_bprod4_3(ax, gy), _bprod4_3(ay, gx))
    p = _sum_scaled8(_bprod4_4(ax, ax), _bprod4_4(ay, ay), _bprod4_4(az, az))
    s = _sum_scaled14(_bprod7_7(c0, c0), _bprod7_7(c1, c1), _bprod7_7(c2, c2))
    return _bprod8_8(p, _C8), _rate17(_bprod8_8(p, p), _bprod14_2(s, _C2), w2, inv_t2)


@_kernel(contract=False)
def _exact_block(nx, lim, RAW, XI, XR, W, XS, XQ):
    """The exact check's first level for the lanes ``XI[BLOCK:BLOCK + nx]`` of a block (after
    :func:`_gather_block`), gathered into consecutive lanes u of XR.

    ``XS[u]``: OK, VIOLATED or UNDECIDED; ``XS[BLOCK + u]`` the violation's reason, ``XQ[u]``
    its node s. Node violations first (exact values from F, straight-line code over the
    lanes); the lanes without one get the Bernstein form, whose hull proves them or leaves
    them undecided (its coefficients in ``W[_XW_B …]``, lane u, for the halving). A proven
    section cannot have a violating node, so the order of the two tests is the reference's in
    effect.
    """
    K = BLOCK
    for u in range(nx):
        l = XI[K + u]
        for r in range(19):
            XR[r * K + u] = RAW[r * K + l]
    w2 = lim[_WMAX] * lim[_WMAX]
    for u in range(nx):
        cx = _force_monomials(XR, u, lim, 0)
        cy = _force_monomials(XR, u, lim, 1)
        cz = _force_monomials(XR, u, lim, 2)
        for a, c in ((0, cx), (5, cy), (10, cz)):
            W[(_XW_A + a) * K + u] = c[0]
            W[(_XW_A + a + 1) * K + u] = c[1]
            W[(_XW_A + a + 2) * K + u] = c[2]
            W[(_XW_A + a + 3) * K + u] = c[3]
            W[(_XW_A + a + 4) * K + u] = c[4]
        T = XR[_RAW_T * K + u]
        inv_t2 = 1.0 / (T * T)
        p0, h0 = _exact_at_node(cx, cy, cz, inv_t2, w2, 0)
        p1, h1 = _exact_at_node(cx, cy, cz, inv_t2, w2, 1)
        p2, h2 = _exact_at_node(cx, cy, cz, inv_t2, w2, 2)
        p3, h3 = _exact_at_node(cx, cy, cz, inv_t2, w2, 3)
        p4, h4 = _exact_at_node(cx, cy, cz, inv_t2, w2, 4)
        p5, h5 = _exact_at_node(cx, cy, cz, inv_t2, w2, 5)
        p6, h6 = _exact_at_node(cx, cy, cz, inv_t2, w2, 6)
        p7, h7 = _exact_at_node(cx, cy, cz, inv_t2, w2, 7)
        p8, h8 = _exact_at_node(cx, cy, cz, inv_t2, w2, 8)
        bad, wit = _node_violation(
            (p0, p1, p2, p3, p4, p5, p6, p7, p8), (h0, h1, h2, h3, h4, h5, h6, h7, h8), lim, True
        )
        XS[u] = _VIOLATED if bad else _UNDECIDED
        XS[K + u] = bad
        XQ[u] = wit
    for u in range(nx):
        if XS[K + u] == 0:
            T = XR[_RAW_T * K + u]
            pb, hb = _exact_bernstein(
                _lane5(W, _XW_A, u),
                _lane5(W, _XW_A + 5, u),
                _lane5(W, _XW_A + 10, u),
                1.0 / (T * T),
                w2,
            )
            _store_lane17(W, _XW_B, u, pb)
            _store_lane17(W, _XW_B + _XN, u, hb)
            proven, _ = _hull17(pb, hb, lim)
            XS[u] = _OK if proven else _UNDECIDED


@_kernel(inline=True, contract=False)
def _exact_section(BX, o, lim):
    """Classify the exact check's section at ``BX[o …]`` (34 coefficients): (verdict, reason,
    witness s), as :func:`_input_section` for the bound."""
    pb = _load17(BX, o)
    hb = _load17(BX, o + _XN)
    proven, thrust_ok = _hull17(pb, hb, lim)
    if proven:
        return _OK, _IND_RATES, 0.0
    bad, w = _node_violation(_values17(pb), _values17(hb), lim, True)
    if bad:
        return _VIOLATED, bad, w
    return _UNDECIDED, _IND_RATES if thrust_ok else _IND_THRUST, 0.0


@_kernel(inline=True, contract=False)
def _halve_exact(BX, tt, ints, par, split):
    """Halve the exact check's sections ``ints[2, :split]`` of parity ``par`` into the other
    parity (lefts first, as every halving here); returns that parity."""
    S = 2 * _XN
    nxt = 1 - par
    for r in range(split):
        q = ints[2, r]
        o = (par * _CAP + q) * S
        left = (nxt * _CAP + r) * S
        right = (nxt * _CAP + split + r) * S
        pl, pr = _split17(_load17(BX, o))
        hl, hr = _split17(_load17(BX, o + _XN))
        _store17(BX, left, pl)
        _store17(BX, left + _XN, hl)
        _store17(BX, right, pr)
        _store17(BX, right + _XN, hr)
        _halve_span(tt, par, q, nxt, r, split)
    return nxt


@_kernel(contract=False)
def _bisect_exact(T, lim, BX, tt, ints, wits):
    """Recursive halving of the exact check's sections of one candidate of duration T [s]:
    (code, witness time [s]).

    Section q of parity ``par`` lives at ``BX[(par·CAP + q)·34 …]`` (17 coefficients of ‖F‖²,
    then 17 of ω²‖F‖⁴ − ‖F × Ḟ‖²), level 1 at BX[0 … 33]; halves by de Casteljau's averages,
    node values from the coefficients, as the reference's.
    """
    par, live, code, witness = _first_level(tt, T)
    min_sec = lim[_MINSEC]
    while True:
        for q in range(live):
            ints[0, q], ints[1, q], wits[q] = _exact_section(BX, (par * _CAP + q) * 2 * _XN, lim)
        code, witness, split = _next_level(live, par, code, tt, ints, wits, min_sec)
        if split == 0:
            break
        par = _halve_exact(BX, tt, ints, par, split)
        live = 2 * split
    return code, witness


@_kernel()
def _bound_verdict(l, i, duration, lim, LI, LQ, NV, NB, vec, B8, tt, ints, wits):
    """The bound's input verdict of lane l (candidate i) after :func:`_inputs_block`:
    (code, witness time [s]), by the halving where the block left it undecided."""
    KB = BLOCK
    state = LI[l]
    if state == _VIOLATED:
        return LI[KB + l], LQ[l] * duration[i]
    if state == _OK:
        return 0, np.nan
    for j in range(9):
        B8[0, 0, 0, j] = NB[j * KB + l]
        B8[0, 0, 1, j] = NB[(_NV_G + j) * KB + l]
        vec[_PV, j] = NV[j * KB + l]
        vec[_GV, j] = NV[(_NV_G + j) * KB + l]
    return _bisect_inputs(duration[i], lim, vec, B8, tt, ints, wits)


# ---------------------------------------------------------------------------------------------
# Driver
# ---------------------------------------------------------------------------------------------


@_kernel()
def check_into(
    order,
    lo,
    hi,
    p0,
    v0,
    a0,
    alpha,
    beta,
    gamma,
    duration,
    lim,
    lower,
    upper,
    g_norm,
    g_off,
    center,
    velocity,
    radius,
    height,
    is_cyl,
    start_time,
    exhaustive,
    codes,
    witness,
    clearance,
    scratch,
):
    """Check the candidates ``order[lo:hi]`` in that order; returns the position of the first
    proven-feasible one in cascade mode (−1 if none, or always in exhaustive mode).

    Start states (1, 3) or (N, 3); coefficients (N, 3); ``duration`` (N,) [s]; ``lim`` from
    :func:`limit_vector`; walls as per-axis bounds ``lower``/``upper`` (3,) plus general planes
    ``g_norm`` (Hg, 3) · p ≤ ``g_off`` (Hg,); obstacles as in :func:`obstacle_arrays`
    (K = 0: none), at their reference time; ``start_time`` (1,) or (N,) [s]: when each
    candidate starts after it (0 for a plan's first segment; a second segment starts at its
    via). Writes ``codes`` (int8), ``witness`` [s] and ``clearance`` [m] (+inf
    without obstacles) of the candidates it checks.
    """
    shared = p0.shape[0] == 1
    shared_time = start_time.shape[0] == 1
    K = radius.shape[0]
    vec, tt, ints, wits, B8, B5, X36, C63, X113, RB, ZB = scratch[:11]
    RAW, FC, NV, NB, LI, LQ, LP, LW, LWQ, LU, CB = scratch[11:22]
    XR, XW, XS, XQ, XI, BX, XC, XT = scratch[22:]
    axis_only = g_norm.shape[0] == 0
    min_sec = lim[_MINSEC]
    mode = lim[_RATES]  # 0 the bound, 1 the bound then the exact rate, 2 the exact rate
    KB = BLOCK
    for base in range(lo, hi, BLOCK):
        m = min(BLOCK, hi - base)
        _gather_block(order, base, m, p0, v0, a0, alpha, beta, gamma, duration, lim, RAW, FC)
        if mode != 2.0:
            _inputs_block(m, lim, FC, NV, NB, LI, LQ, LU, CB)
        if mode != 0.0:
            # the lanes the exact rate decides: all, or those the bound leaves rejected or
            # undecided on the rate (its halving first, for the block's undecided lanes)
            nx = 0
            for l in range(m):
                if mode == 1.0:
                    c1, w1 = _bound_verdict(
                        l, order[base + l], duration, lim, LI, LQ, NV, NB, vec, B8, tt, ints, wits
                    )
                else:
                    c1 = _IND_RATES
                    w1 = np.nan
                XC[l] = c1
                XT[l] = w1
                XI[l] = -1
                if c1 == _IND_RATES or c1 == _BAD_RATES:
                    XI[l] = nx
                    XI[KB + nx] = l
                    nx += 1
            if nx > 0:
                _exact_block(nx, lim, RAW, XI, XR, XW, XS, XQ)
        if exhaustive and axis_only:
            _walls_block(m, RAW, lower, upper, min_sec, LP, LW, LWQ)
        for l in range(m):
            pos = base + l
            i = order[pos]
            s = 0 if shared else i
            if mode == 0.0:
                code, wit = _bound_verdict(
                    l, i, duration, lim, LI, LQ, NV, NB, vec, B8, tt, ints, wits
                )
            else:
                code = XC[l]
                wit = XT[l]
            if mode != 0.0 and XI[l] >= 0:
                u = XI[l]
                state = XS[u]
                if state == _VIOLATED:
                    code = XS[KB + u]
                    wit = XQ[u] * duration[i]
                elif state == _OK:
                    code = 0
                    wit = np.nan
                else:
                    for j in range(2 * _XN):
                        BX[j] = XW[(_XW_B + j) * KB + u]
                    code, wit = _bisect_exact(duration[i], lim, BX, tt, ints, wits)
            if exhaustive or code == 0:
                if exhaustive and axis_only and LW[l] == _OK:
                    c2 = 0
                    w2 = np.nan
                elif exhaustive and axis_only and LW[l] == _VIOLATED:
                    c2 = _BAD_WALLS
                    w2 = LWQ[l]
                else:
                    c2, w2 = _check_walls_one(
                        i, s, p0, v0, a0, alpha, beta, gamma, duration, lim, lower, upper,
                        g_norm, g_off, vec, X36, B5, tt, ints, wits,
                    )  # fmt: skip
                if c2 > code:
                    code = c2
                    wit = w2
            clr = np.inf
            if K > 0 and (exhaustive or code == 0):
                c3, w3, clr = _check_obstacles_one(
                    i,
                    s,
                    p0,
                    v0,
                    a0,
                    alpha,
                    beta,
                    gamma,
                    duration,
                    lim,
                    center,
                    velocity,
                    radius,
                    height,
                    is_cyl,
                    start_time[0 if shared_time else i],
                    vec,
                    C63,
                    X113,
                    RB,
                    ZB,
                    tt,
                    ints,
                    wits,
                )
                if c3 > code:
                    code = c3
                    wit = w3
            codes[i] = code
            witness[i] = wit
            clearance[i] = clr
            if code == 0 and not exhaustive:
                return pos
    return -1


# ---------------------------------------------------------------------------------------------
# Python-side helpers
# ---------------------------------------------------------------------------------------------


def make_scratch(obstacles: int) -> tuple[np.ndarray, ...]:
    """Scratch buffers of :func:`check_into` for ``obstacles`` obstacles (reuse between calls).

    The order is the one :func:`check_into` unpacks; the layouts are described at
    "Scratch layout" and "The first level across candidates" above.
    """
    k = max(obstacles, 1)
    return (
        np.zeros((11, 18)),  # vec
        np.zeros((2, 2, _CAP)),  # tt: t0 / h of the sections
        np.zeros((5, _CAP), dtype=np.int64),  # ints
        np.zeros(_CAP),  # wits
        np.zeros((2, _CAP, 2, 9)),  # B8: input sections
        np.zeros((2, _CAP, 3, 6)),  # B5: wall sections
        np.zeros((3, 6)),  # X36: wall node values
        np.zeros((6, 3)),  # C63: path coefficients (obstacles)
        np.zeros((11, 3)),  # X113: path at the degree-10 nodes
        np.zeros((2, _CAP, k, 11)),  # RB: squared distances, per obstacle
        np.zeros((2, _CAP, k, 6)),  # ZB: z − z_top, per obstacle
        np.zeros(19 * BLOCK),  # RAW: start states, coefficients, durations of the block (flat)
        np.zeros(16 * BLOCK),  # FC: force coefficients and durations of the block (flat)
        np.zeros(18 * BLOCK),  # NV: ‖F‖², ω²‖F‖² − ‖Ḟ‖² at the nodes
        np.zeros(18 * BLOCK),  # NB: their Bernstein coefficients
        np.zeros(2 * BLOCK, dtype=np.int64),  # LI: first-level input verdict, reason
        np.zeros(BLOCK),  # LQ: the input violation's node s
        np.zeros(19 * BLOCK),  # LP: path coefficients and durations of the block
        np.zeros(BLOCK, dtype=np.int64),  # LW: the block's wall verdict (exhaustive mode)
        np.zeros(BLOCK),  # LWQ: its violation's witness time [s]
        np.zeros(2 * BLOCK, dtype=np.int64),  # LU: lanes gathered for the deeper levels, verdicts
        np.zeros(19 * BLOCK),  # CB: their coefficients and durations, in consecutive lanes
        np.zeros(19 * BLOCK),  # XR: as RAW, the lanes of the exact rate in consecutive lanes
        np.zeros(_XW_ROWS * BLOCK),  # XW: their polynomials (rows _XW_*)
        np.zeros(2 * BLOCK, dtype=np.int64),  # XS: their first level's verdict, reason
        np.zeros(BLOCK),  # XQ: its violation's node s
        np.zeros(2 * BLOCK, dtype=np.int64),  # XI: lane -> exact lane (or -1), exact -> lane
        np.zeros(2 * _CAP * 2 * _XN),  # BX: the exact sections of one candidate
        np.zeros(BLOCK, dtype=np.int64),  # XC: the bound's verdict per lane ("exact" mode)
        np.zeros(BLOCK),  # XT: its witness time [s]
    )


@_kernel(inline=True, contract=False)
def _end_force(al, be, ga, a0, v0, T, h2, t3, t4, mass, damp, fb):
    """One axis of F and Ḟ at t = T from the jerk coefficients (h2 = T²/2, t3 = T³/6,
    t4 = T⁴/24): :func:`end_rates_into`'s numbers."""
    jerk = al * h2 + be * T + ga
    acc = a0 + ga * T + be * h2 + al * t3
    vel = v0 + a0 * T + ga * h2 + be * t3 + al * t4
    return mass * acc + damp * vel + fb, mass * jerk + damp * acc


@_kernel(contract=False)
def end_rates_into(p0, v0, a0, alpha, beta, gamma, duration, lim, lo, hi, ok):  # fmt: skip
    """:func:`companion.planning.feasibility.end_rate_ok` of candidates ``lo:hi`` into ``ok``
    (bool (N,)): the body rate at both ends within ``lim``'s ω (its rate mode's measure),
    the reference's numbers in its order of operations. Start states (1, 3) or (N, 3).

    A kernel of its own: computed inside :func:`sample_into`'s loop it cost that loop twice
    as much as here (51,840 candidates: 2.2 against 0.9 ms)."""
    shared = p0.shape[0] == 1
    mass = lim[_MASS]
    damp = lim[_DAMP]
    w2 = lim[_WMAX] * lim[_WMAX]
    bound = lim[_RATES] == 0.0
    for i in range(lo, hi):
        s = 0 if shared else i
        T = duration[i]
        T2 = T * T
        h2 = T2 * 0.5
        t3 = T2 * T / 6.0
        t4 = T2 * T2 / 24.0
        f0, d0 = _end_force(alpha[i, 0], beta[i, 0], gamma[i, 0], a0[s, 0], v0[s, 0], T, h2,
                            t3, t4, mass, damp, lim[_FBX])  # fmt: skip
        f1, d1 = _end_force(alpha[i, 1], beta[i, 1], gamma[i, 1], a0[s, 1], v0[s, 1], T, h2,
                            t3, t4, mass, damp, lim[_FBX + 1])  # fmt: skip
        f2, d2 = _end_force(alpha[i, 2], beta[i, 2], gamma[i, 2], a0[s, 2], v0[s, 2], T, h2,
                            t3, t4, mass, damp, lim[_FBX + 2])  # fmt: skip
        at_end = _rate_within(f0, f1, f2, d0, d1, d2, w2, bound)
        # t = 0: the start state and γ = j(0)
        s0 = mass * a0[s, 0] + damp * v0[s, 0] + lim[_FBX]
        s1 = mass * a0[s, 1] + damp * v0[s, 1] + lim[_FBX + 1]
        s2 = mass * a0[s, 2] + damp * v0[s, 2] + lim[_FBX + 2]
        e0 = mass * gamma[i, 0] + damp * a0[s, 0]
        e1 = mass * gamma[i, 1] + damp * a0[s, 1]
        e2 = mass * gamma[i, 2] + damp * a0[s, 2]
        ok[i] = at_end and _rate_within(s0, s1, s2, e0, e1, e2, w2, bound)


@_kernel(inline=True, contract=False)
def _rate_within(f0, f1, f2, d0, d1, d2, w2, bound):
    """:func:`end_rates_into`'s test of one end (F, Ḟ by components)."""
    p = f0 * f0 + f1 * f1 + f2 * f2
    if bound:
        q = d0 * d0 + d1 * d1 + d2 * d2
        g = w2 * p - q
        scale = 2.0 * w2 * p + q
    else:
        c0 = f1 * d2 - f2 * d1
        c1 = f2 * d0 - f0 * d2
        c2 = f0 * d1 - f1 * d0
        cc = c0 * c0 + c1 * c1 + c2 * c2
        g = w2 * p * p - cc
        scale = 2.0 * w2 * p * p + cc
    return not (g < -END_RATE_SLACK * scale)


@_kernel()
def pair_goals_into(fresh, via_time, horizons, per_horizon, per_via, min_time, blocks, via, goal):
    """:func:`companion.planning.two_segment.pair_goals` of the vias ``fresh`` (int64 (V',),
    indices into ``via_time`` (V,) [s]; the offsets counted along ``fresh``) into ``via`` and
    ``goal`` (int64, room for V'·``per_via``): the vias' indices (into ``via_time``, not
    ``fresh``) and the goal indices, in the reference's order; returns how many.
    ``blocks``: int64 scratch (K,)."""
    K = horizons.shape[0]
    m = 0
    for idx in range(fresh.shape[0]):
        v = fresh[idx]
        t1 = via_time[v]
        nb = 0
        for k in range(K):
            if horizons[k] - t1 >= min_time:
                blocks[nb] = k
                nb += 1
        count = nb * per_horizon
        if count == 0:
            continue
        stride = (count + per_via - 1) // per_via
        for j in range(idx % stride, count, stride):
            via[m] = v
            goal[m] = blocks[j // per_horizon] * per_horizon + j % per_horizon
            m += 1
    return m


def limit_vector(limits: FeasibilityLimits) -> FloatArray:
    """The scalars of ``limits`` in :data:`LIMIT_FIELDS` order, as the kernels take them
    (``rate_check`` as 0 bound, 1 bound then exact, 2 exact)."""
    fb = limits.force_offset
    values = [
        _RATE_MODE[limits.rate_check] if name == "rate_check" else getattr(limits, name)
        for name in LIMIT_FIELDS[:-3]
    ]
    return np.array(values + list(fb), dtype=np.float64)


def plane_arrays(
    normals: FloatArray, offsets: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Planes ``normals · p ≤ offsets`` as (lower (3,), upper (3,), general normals, offsets)."""
    lower, upper, aligned = axis_bounds(normals, offsets)
    return (
        np.ascontiguousarray(lower),
        np.ascontiguousarray(upper),
        np.ascontiguousarray(normals[~aligned], dtype=np.float64).reshape(-1, 3),
        np.ascontiguousarray(offsets[~aligned], dtype=np.float64),
    )


def obstacle_arrays(
    spheres: Sequence[SphereObstacle], cylinders: Sequence[CylinderObstacle]
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, NDArray[np.bool_]]:
    """Obstacles as (centre (K, 3), velocity (K, 3), radius (K,), height (K,), is_cylinder)."""
    o = obstacle_set(spheres, cylinders)
    return (
        np.ascontiguousarray(o.center),
        np.ascontiguousarray(o.velocity),
        np.ascontiguousarray(o.radius),
        np.ascontiguousarray(o.height),
        np.ascontiguousarray(o.is_cylinder),
    )


def _flat(a: FloatArray) -> FloatArray:
    """``a`` as a contiguous, writable float64 array (a copy only if it is not one already).

    Writable because numba types read-only arrays apart: a read-only argument (the reference
    primitive's arrays are read-only) would compile a second specialisation of every kernel
    (~20 s) that the warm-up never made.
    """
    return np.require(a, dtype=np.float64, requirements=("C", "W"))


def _rows(a: FloatArray) -> FloatArray:
    return _flat(np.asarray(a).reshape(-1, 3))


def check_primitive(
    primitive: Primitive,
    environment: Environment,
    limits: FeasibilityLimits,
    obstacles: bool = True,
    start_time: float = 0.0,
) -> tuple[NDArray[np.int8], FloatArray, FloatArray]:
    """Every check on every candidate of ``primitive`` (exhaustive mode), the candidates
    starting ``start_time`` [s] after the obstacles' reference time.

    The compiled counterpart of :func:`companion.planning.collision.check_candidates`:
    returns (combined codes (N,) int8, witness time of the highest code [s], minimum obstacle
    clearance [m]). Validates the primitive like the reference does.
    """
    validate_primitive(primitive)
    n = len(primitive)
    normals, offsets = wall_planes(environment, limits.wall_distance)
    lower, upper, g_norm, g_off = plane_arrays(normals, offsets)
    obs = obstacle_arrays(
        environment.spheres if obstacles else (), environment.cylinders if obstacles else ()
    )
    codes = np.zeros(n, dtype=np.int8)
    witness = np.full(n, np.nan)
    clearance = np.full(n, np.inf)
    check_into(
        np.arange(n, dtype=np.int64),
        0,
        n,
        _rows(primitive.p0),
        _rows(primitive.v0),
        _rows(primitive.a0),
        _rows(primitive.alpha),
        _rows(primitive.beta),
        _rows(primitive.gamma),
        _flat(primitive.duration),
        limit_vector(limits),
        lower,
        upper,
        g_norm,
        g_off,
        *obs,
        np.full(1, float(start_time)),
        True,
        codes,
        witness,
        clearance,
        make_scratch(len(obs[2])),
    )
    return codes, witness, clearance


def generate_arrays(
    p0: FloatArray,
    v0: FloatArray,
    a0: FloatArray,
    pf: FloatArray,
    vf: FloatArray,
    af: FloatArray,
    duration: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """(alpha, beta, gamma (N, 3), cost (N,)) by :func:`generate_into` in new arrays."""
    n = duration.shape[0]
    alpha = np.empty((n, 3))
    beta = np.empty((n, 3))
    gamma = np.empty((n, 3))
    cost = np.empty(n)
    generate_into(
        _rows(p0),
        _rows(v0),
        _rows(a0),
        _rows(pf),
        _rows(vf),
        _rows(af),
        _flat(duration),
        alpha,
        beta,
        gamma,
        cost,
    )
    return alpha, beta, gamma, cost


def warm_up() -> float:
    """Compile (or load from the cache) and run every kernel once; returns the time it took [s].

    The service calls this before arming, so that no control step pays for compilation.
    """
    from companion.model.vehicle import HIPPO3

    t0 = time.perf_counter()
    limits = FeasibilityLimits.from_vehicle(HIPPO3)
    env = Environment(
        spheres=(SphereObstacle(center=(1.0, 2.0, 0.75), radius=0.1),),
        cylinders=(CylinderObstacle(center=(1.0, 1.0), radius=0.05, z_range=(0.5, 1.5)),),
        half_spaces=(HalfSpace(normal=(0.6, 0.8, 0.0), offset=10.0),),
    )
    z = np.zeros((1, 3))
    pf = np.array([[1.0, 2.0, 0.75], [0.5, 1.0, 0.5]])
    vf = np.array([[0.0, 0.5, 0.0], [np.nan, 0.0, np.nan]])
    T = np.array([2.0, 1.5])
    start = np.array([[1.0, 0.5, 0.75]])
    a0 = np.array([[0.0, 1.0, 0.0]])
    alpha, beta, gamma, cost = generate_arrays(start, z, a0, pf, vf, np.zeros((2, 3)), T)
    prim = Primitive(
        p0=np.repeat(start, 2, axis=0),
        v0=np.zeros((2, 3)),
        a0=np.repeat(a0, 2, axis=0),
        alpha=alpha,
        beta=beta,
        gamma=gamma,
        duration=T,
        cost=cost,
    )
    check_primitive(prim, env, limits)
    ok = np.empty(2, dtype=bool)
    lim = limit_vector(limits)
    for p0 in (start, prim.p0):  # a shared start, and one per candidate
        end_rates_into(p0, p0 * 0.0, a0 + 0.0 * p0, alpha, beta, gamma, T, lim, 0, 2, ok)
    return time.perf_counter() - t0
