"""Input feasibility of batched primitives: thrust and body-rate limits (thesis 3.4).

Planning model (docs/design.md §3): the vehicle needs the world-frame force
``F(t) = m̃ a(t) + d v(t)`` [N] (m̃ = planning mass, d = planning damping), produced by thrust
along its body x axis, so ``x_B = F/‖F‖`` and the thrust magnitude is ‖F‖. Each component of F
is a quartic in t, its derivative ``Ḟ_k = m̃ j_k + d a_k`` [N/s] a cubic.

Checks, per candidate, on all of [0, T]:

* thrust: ``f_min ≤ ‖F(t)‖ ≤ f_max``, i.e. the degree-8 polynomials ``f_max² − ‖F‖²`` and
  ``‖F‖² − f_min²`` stay ≥ 0;
* body rate, ``rate_check = "bound"`` (the default): the bound
  ``‖F × Ḟ‖/‖F‖² ≤ ‖Ḟ‖/‖F‖ ≤ ω_max``, checked as ``ω_max² ‖F‖² − ‖Ḟ‖² ≥ 0`` (degree 8). It
  counts a change of thrust magnitude as rotation, so it also limits the relative thrust rate;
* or ``rate_check = "exact"``: the thrust axis x_B = F/‖F‖ turns, roll free, at
  ``‖ẋ_B‖ = ‖F × Ḟ‖/‖F‖²``; it stays ≤ ω_max where ``ω_max²‖F‖⁴ − ‖F × Ḟ‖² ≥ 0`` (degree 16
  in t; ``‖F × Ḟ‖²`` is degree 12), which is what is proven, with ‖F‖ ≥ f_min > 0 proven
  beside it. It admits 7–8 % more realistic candidates (``hippo bench planner``), but the
  campaign catches fewer rings with it (docs/design.md §5.3).

The polynomials are bounded by their Bernstein coefficients on sections; undecided sections are
halved (only those, only for the candidates that need it) down to ``min_section_time``
(:func:`companion.planning.bernstein.bisect_sections`). The exact rate's polynomials are built
and halved with written-out sums (products of Bernstein coefficients, de Casteljau's averages:
no matrix product), which the compiled kernels repeat operation for operation. FEASIBLE is
therefore sound, every INFEASIBLE comes with a witness time where the limit is violated, and
INDETERMINABLE is left when a section would get shorter than the minimum section time (or a
pathological batch exceeds the section budget, :data:`companion.planning.bernstein.SECTION_BUDGET`).

Callers should seed a0 with the thrust actually applied (docs/design.md §7): a start at rest with
a0 = 0 has F(0) = 0 and is rejected as INFEASIBLE_THRUST_LOW (the attitude is undefined there).

Also here: :class:`Outcome` (the per-candidate reason codes shared with
:mod:`companion.planning.collision`), the limit parameters and the nose-tip helper.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.model.rotations import cross
from companion.model.vehicle import VehicleParams
from companion.params import (
    ConfigError,
    require_finite,
    require_nonnegative,
    require_positive,
    section_from_mapping,
)
from companion.planning.bernstein import (
    SECTION_OK,
    SECTION_UNDECIDED,
    SECTION_VIOLATED,
    ClassifyFn,
    CodeArray,
    FloatArray,
    apply_rows,
    bernstein_at_nodes,
    bernstein_product,
    bisect_sections,
    casteljau_halves,
    elevate,
    interpolation_nodes,
    monomial_at_nodes,
    monomial_to_bernstein,
    scaled_coefficients,
    values_to_bernstein,
)
from companion.planning.primitive import Primitive

REL_TOL = 1e-9
"""Relative slack against floating-point rounding: a bound counts as proven only with this
much room, a violation only when it exceeds the limit by this much."""


class Outcome(IntEnum):
    """Per-candidate verdict with its reason; larger codes take precedence when combined.

    ``FEASIBLE`` < every ``INDETERMINABLE_*`` < every ``INFEASIBLE_*``, so the verdict of
    several checks is their elementwise maximum (:func:`combine`).
    """

    FEASIBLE = 0
    INDETERMINABLE_THRUST = 1
    INDETERMINABLE_RATES = 2
    INDETERMINABLE_WALLS = 3
    INDETERMINABLE_OBSTACLES = 4
    INFEASIBLE_RATES = 5
    INFEASIBLE_THRUST_LOW = 6
    INFEASIBLE_THRUST_HIGH = 7
    INFEASIBLE_WALLS = 8
    INFEASIBLE_OBSTACLES = 9
    INFEASIBLE_STOP = 10
    """The pass through the ring and the coast to rest after it would reach a wall."""
    INFEASIBLE_RATE_JUMP = 11
    """A two-segment candidate's planned body rate jumps at its via by more than the
    attitude compensation follows (:mod:`companion.planning.two_segment`)."""
    INFEASIBLE_END_RATE = 12
    """The planned body rate at an end of the candidate (its start t = 0 or its end t = T)
    exceeds ω_max: a pre-verdict (:func:`end_rate_ok`) before the checks, which could never
    prove such a candidate."""


_FIRST_INFEASIBLE = int(Outcome.INFEASIBLE_RATES)

PRE_VERDICTS = (
    Outcome.INFEASIBLE_STOP,
    Outcome.INFEASIBLE_RATE_JUMP,
    Outcome.INFEASIBLE_END_RATE,
)
"""The verdicts the planner gives before checking a candidate (from its end state or via
alone): they count in ``Plan.evaluated`` but cost no check."""

RATE_CHECKS = ("bound", "exact", "bound_then_exact")
"""Values of ``rate_check``: ``"bound"`` — the bound ‖Ḟ‖/‖F‖, which counts a change of thrust
magnitude as rotation and so also limits the relative thrust rate (the default: the campaign
catches more with it, docs/design.md §5.3); ``"exact"`` — the exact roll-free rate
‖F × Ḟ‖/‖F‖²; ``"bound_then_exact"`` — the bound first, the exact rate where the bound is not
proven (the same verdicts as ``"exact"`` on realistic candidates but slower, kept for
``hippo bench planner``'s comparison)."""


def combine(*codes: CodeArray) -> CodeArray:
    """Combined verdict of several checks on the same batch: elementwise maximum, (N,) int8."""
    if not codes:
        raise ValueError("combine needs at least one code array")
    out = np.array(codes[0], dtype=np.int8)
    for c in codes[1:]:
        np.maximum(out, c, out=out)
    return out


def is_feasible(codes: ArrayLike) -> NDArray[np.bool_]:
    """Mask of candidates proven feasible: (N,) bool."""
    return np.asarray(codes) == Outcome.FEASIBLE


def is_infeasible(codes: ArrayLike) -> NDArray[np.bool_]:
    """Mask of candidates with a confirmed violation: (N,) bool."""
    return np.asarray(codes) >= _FIRST_INFEASIBLE


def is_indeterminable(codes: ArrayLike) -> NDArray[np.bool_]:
    """Mask of candidates neither proven nor refuted: (N,) bool."""
    c = np.asarray(codes)
    return (c > Outcome.FEASIBLE) & (c < _FIRST_INFEASIBLE)


_OUTCOME_NAMES = tuple((o.name, int(o.value)) for o in Outcome)


def count_by_reason(codes: ArrayLike) -> dict[str, int]:
    """Number of candidates per :class:`Outcome` name (every name present, zeros included)."""
    counts = np.bincount(np.asarray(codes).ravel(), minlength=len(_OUTCOME_NAMES)).tolist()
    return {name: counts[value] for name, value in _OUTCOME_NAMES}


@dataclass(frozen=True)
class CheckResult:
    """Outcome of one check on a batch of N candidates."""

    outcome: CodeArray
    """(N,) int8 :class:`Outcome` codes."""
    witness_time: FloatArray
    """(N,) time [s] after the start where a violation was found; NaN if none was."""

    def __len__(self) -> int:
        return int(self.outcome.shape[0])

    def counts(self) -> dict[str, int]:
        """Number of candidates per outcome name."""
        return count_by_reason(self.outcome)


# ---------------------------------------------------------------------------------------------
# Parameters
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FeasibilityConfig:
    """The ``[feasibility]`` config table; ``None`` means "derive from the vehicle".

    Resolve against the vehicle with :meth:`resolve` to get the :class:`FeasibilityLimits`
    the checks use, so limits and planning model always come from the same vehicle.
    """

    f_min: float | None = None
    """Smallest allowed thrust ‖F‖ [N]. Default: 1 % of the vehicle's max total thrust
    (≈ 0.52 N for hippo3): keeps the thrust direction, hence the attitude, well defined and
    the rate bound ‖Ḟ‖/‖F‖ finite."""
    f_max: float | None = None
    """Largest allowed thrust ‖F‖ [N]. Default: 80 % of the max total thrust (≈ 41 N for
    hippo3), leaving thrust differential for the attitude torques."""
    omega_max: float = 3.0
    """Largest allowed body rate of the thrust axis [rad/s], ≈ 170 °/s: the roll-free rate
    ‖F × Ḟ‖/‖F‖², or the bound ‖Ḟ‖/‖F‖ with ``rate_check = "bound"``. PX4's attitude law can
    be made to fly at most P/D: 4 rad/s with the shipped UUV_PITCH_P/YAW_P = 8 (2 rad/s at PX4's
    defaults; docs/design.md §7.1); the service refuses a limit beyond 85 % of it."""
    rate_check: str = "bound"
    """How ``omega_max`` is checked (:data:`RATE_CHECKS`): ``"bound"`` proves ‖Ḟ‖ ≤ ω‖F‖
    (stricter than the rotation: it counts a change of thrust magnitude as rotation, which
    keeps thrust ramps followable), ``"exact"`` the roll-free rate itself (7–8 % more realistic
    candidates, but fewer catches in the campaign without a thrust-rate limit beside it)."""
    min_section_time: float = 0.02
    """Shortest section the recursive tests split down to [s] (one 50 Hz control step)."""
    vehicle_radius: float | None = None
    """Radius of a sphere about the CoG that contains the hull [m]. Default: the vehicle's
    bounding radius (≈ 0.209 m for hippo3): the attitude follows F, so the nose may point
    at any wall or obstacle."""
    wall_margin: float = 0.05
    """Clearance [m] kept between that sphere and the tank walls / extra half-spaces."""
    obstacle_margin: float = 0.05
    """Clearance [m] kept between that sphere and every obstacle."""
    tip_length: float | None = None
    """CoG to nose tip along +x_B [m]. Default: the vehicle's tip_length."""
    clearance_tolerance: float = 0.01
    """Accuracy [m] to which the minimum obstacle clearance is resolved near the margin."""
    clearance_relative_tolerance: float = 0.1
    """Extra accuracy slack per metre of clearance beyond the margin [-] (far from every
    obstacle the clearance matters less; resolving it coarsely saves time)."""

    def __post_init__(self) -> None:
        for name in ("f_min", "vehicle_radius", "tip_length"):
            value = getattr(self, name)
            if value is not None:
                require_nonnegative(f"feasibility.{name}", value)
        if self.f_max is not None:
            require_positive("feasibility.f_max", self.f_max)
        require_positive("feasibility.omega_max", self.omega_max)
        _require_rate_check(self.rate_check)
        require_positive("feasibility.min_section_time", self.min_section_time)
        require_nonnegative("feasibility.wall_margin", self.wall_margin)
        require_nonnegative("feasibility.obstacle_margin", self.obstacle_margin)
        require_positive("feasibility.clearance_tolerance", self.clearance_tolerance)
        require_nonnegative(
            "feasibility.clearance_relative_tolerance", self.clearance_relative_tolerance
        )

    @classmethod
    def from_mapping(
        cls, mapping: Mapping[str, Any], where: str = "feasibility"
    ) -> FeasibilityConfig:
        """Build from a TOML table; unknown keys, wrong types and bad values raise ConfigError."""
        return section_from_mapping(cls, mapping, where)

    def resolve(self, vehicle: VehicleParams) -> FeasibilityLimits:
        """The concrete limits for ``vehicle`` (defaults filled in, then validated)."""
        thrust = vehicle.max_total_thrust
        return FeasibilityLimits(
            mass=vehicle.planning_mass,
            damping=vehicle.planning_damping,
            f_min=0.01 * thrust if self.f_min is None else self.f_min,
            f_max=0.8 * thrust if self.f_max is None else self.f_max,
            omega_max=self.omega_max,
            min_section_time=self.min_section_time,
            vehicle_radius=(
                vehicle.bounding_radius if self.vehicle_radius is None else self.vehicle_radius
            ),
            wall_margin=self.wall_margin,
            obstacle_margin=self.obstacle_margin,
            tip_length=vehicle.tip_length if self.tip_length is None else self.tip_length,
            clearance_tolerance=self.clearance_tolerance,
            clearance_relative_tolerance=self.clearance_relative_tolerance,
            force_offset=vehicle.planning_force_offset,
            rate_check=self.rate_check,
        )


@dataclass(frozen=True)
class FeasibilityLimits:
    """Concrete limits and planning model used by the checks (SI units).

    Usually made by :meth:`FeasibilityConfig.resolve` or :meth:`from_vehicle`; the field
    meanings and defaults are documented on :class:`FeasibilityConfig`.
    """

    mass: float
    """Planning mass m̃ = m + X_u̇ [kg]."""
    damping: float
    """Planning damping d = X_u [N s/m]."""
    f_min: float
    """[N]"""
    f_max: float
    """[N]"""
    omega_max: float
    """[rad/s]"""
    min_section_time: float
    """[s]"""
    vehicle_radius: float
    """[m]"""
    wall_margin: float
    """[m]"""
    obstacle_margin: float
    """[m]"""
    tip_length: float
    """[m]"""
    clearance_tolerance: float
    """[m]"""
    clearance_relative_tolerance: float = 0.1
    """[-]"""
    force_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Constant world force f_b [N, NED] of the planning model F = m̃ a + d v + f_b (net
    buoyancy, :attr:`VehicleParams.planning_force_offset`)."""
    rate_check: str = "bound"
    """:data:`RATE_CHECKS`"""

    def __post_init__(self) -> None:
        _require_rate_check(self.rate_check)
        require_positive("feasibility.mass", self.mass)
        require_finite("feasibility.force_offset", self.force_offset)
        require_nonnegative("feasibility.damping", self.damping)
        require_nonnegative("feasibility.f_min", self.f_min)
        require_positive("feasibility.f_max", self.f_max)
        if self.f_max <= self.f_min:
            raise ConfigError(
                f"feasibility.f_max ({self.f_max!r} N) must exceed "
                f"feasibility.f_min ({self.f_min!r} N)"
            )
        require_positive("feasibility.omega_max", self.omega_max)
        require_positive("feasibility.min_section_time", self.min_section_time)
        require_nonnegative("feasibility.vehicle_radius", self.vehicle_radius)
        require_nonnegative("feasibility.wall_margin", self.wall_margin)
        require_nonnegative("feasibility.obstacle_margin", self.obstacle_margin)
        require_nonnegative("feasibility.tip_length", self.tip_length)
        require_positive("feasibility.clearance_tolerance", self.clearance_tolerance)
        require_nonnegative(
            "feasibility.clearance_relative_tolerance", self.clearance_relative_tolerance
        )

    @classmethod
    def from_vehicle(
        cls, vehicle: VehicleParams, config: FeasibilityConfig | None = None
    ) -> FeasibilityLimits:
        """Limits for ``vehicle`` with ``config`` overrides (defaults if None)."""
        return (config or FeasibilityConfig()).resolve(vehicle)

    @property
    def wall_distance(self) -> float:
        """Distance [m] the CoG keeps from walls: vehicle_radius + wall_margin."""
        return self.vehicle_radius + self.wall_margin


def _require_rate_check(value: str) -> None:
    if value not in RATE_CHECKS:
        raise ConfigError(
            f"feasibility.rate_check must be one of {', '.join(RATE_CHECKS)}, got {value!r}"
        )


# ---------------------------------------------------------------------------------------------
# Validation shared with companion.planning.collision
# ---------------------------------------------------------------------------------------------


def validate_primitive(primitive: Primitive) -> None:
    """Raise ValueError unless every coefficient is finite and every duration finite and > 0."""
    if not isinstance(primitive, Primitive):
        raise ValueError(f"expected a Primitive, got {type(primitive).__name__}")
    T = primitive.duration
    names = ("p0", "v0", "a0", "alpha", "beta", "gamma")
    arrays = [getattr(primitive, name) for name in names]
    if T.size == 0:
        return
    # fast path: one sum per array; NaN/inf propagate (an overflow only costs the slow path)
    if T.min() > 0.0 and np.isfinite(sum(float(a.sum()) for a in arrays) + float(T.sum())):
        return
    bad_t = ~(np.isfinite(T) & (T > 0.0))
    if bad_t.any():
        i = int(np.flatnonzero(bad_t)[0])
        raise ValueError(
            f"primitive.duration must be finite and > 0 [s]; candidate {i} has {T[i]!r}"
        )
    for name, arr in zip(names, arrays):
        ok = np.isfinite(arr).all(axis=1)
        if not ok.all():
            i = int(np.flatnonzero(~ok)[0])
            raise ValueError(f"primitive.{name} has non-finite values at candidate {i}")


# ---------------------------------------------------------------------------------------------
# Force polynomials
# ---------------------------------------------------------------------------------------------


def force_coefficients(
    primitive: Primitive, mass: float, damping: float, offset: ArrayLike = (0.0, 0.0, 0.0)
) -> list[FloatArray]:
    """Coefficients of F(t) = m̃ a + d v + f_b in ascending powers of t [N/sⁱ]: 5 arrays (N, 3).

    From the jerk coefficients: F = m̃ a0 + d v0 + f_b + (m̃ γ + d a0) t + (m̃ β + d γ) t²/2
    + (m̃ α + d β) t³/6 + d α t⁴/24.
    """
    p = primitive
    return [
        mass * p.a0 + damping * p.v0 + np.asarray(offset, dtype=np.float64),
        mass * p.gamma + damping * p.a0,
        (0.5 * mass) * p.beta + (0.5 * damping) * p.gamma,
        (mass / 6.0) * p.alpha + (damping / 6.0) * p.beta,
        (damping / 24.0) * p.alpha,
    ]


def force(
    primitive: Primitive,
    t: ArrayLike,
    mass: float,
    damping: float,
    offset: ArrayLike = (0.0, 0.0, 0.0),
) -> FloatArray:
    """Required world force F = m̃ a + d v + f_b [N] at times t: (N, 3) or (N, K, 3)."""
    return mass * primitive.acceleration(t) + damping * primitive.velocity(t) + np.asarray(offset)


def force_rate(primitive: Primitive, t: ArrayLike, mass: float, damping: float) -> FloatArray:
    """Its derivative Ḟ = m̃ j + d a [N/s] at times t: (N, 3) or (N, K, 3)."""
    return mass * primitive.jerk(t) + damping * primitive.acceleration(t)


def force_acceleration(
    primitive: Primitive, t: ArrayLike, mass: float, damping: float
) -> FloatArray:
    """Its second derivative F̈ = m̃ s + d j [N/s²] at times t (s the snap): (N, 3) or
    (N, K, 3)."""
    return mass * primitive.snap(t) + damping * primitive.jerk(t)


def tip_position(
    primitive: Primitive,
    t: ArrayLike,
    mass: float,
    damping: float,
    tip_length: float,
    offset: ArrayLike = (0.0, 0.0, 0.0),
) -> FloatArray:
    """Nose tip p + L_tip x_B with x_B = F/‖F‖ [m, world NED] at times t: (N, 3) or (N, K, 3).

    Raises ValueError where ‖F‖ = 0 (the body axis, hence the tip, is undefined there).
    """
    F = force(primitive, t, mass, damping, offset)
    norm = np.linalg.norm(F, axis=-1, keepdims=True)
    if np.any(norm == 0.0):
        idx = np.argwhere(norm[..., 0] == 0.0)[0]
        raise ValueError(
            f"required force is zero at candidate {int(idx[0])}: body axis and tip undefined"
        )
    return primitive.position(t) + tip_length * F / norm


# ---------------------------------------------------------------------------------------------
# Input check
# ---------------------------------------------------------------------------------------------

_CHUNK = 1024  # candidates per block in the dense stages (keeps temporaries in cache)
_DEG = 8  # degree of ‖F‖² and of ω²‖F‖² − ‖Ḟ‖²


def input_bernstein(
    primitive: Primitive, limits: FeasibilityLimits
) -> tuple[FloatArray, FloatArray]:
    """‖F‖² [N²] and ω_max²‖F‖² − ‖Ḟ‖² [N²/s²] on [0, T]: (Bernstein coefficients, node values).

    Both are degree-8 polynomials; F and dF/ds are evaluated at the 9 nodes (one matrix
    product), squared and converted exactly. Both arrays are (2, 9, N). Works in cache-sized
    chunks of the batch.
    """
    T = primitive.duration
    n = T.shape[0]
    C = scaled_coefficients(
        force_coefficients(primitive, limits.mass, limits.damping, limits.force_offset), T
    )
    at_nodes = np.concatenate(
        [monomial_at_nodes(4, _DEG), monomial_at_nodes(4, _DEG, derivative=1)]
    )  # (18, 5): F and dF/ds at the nodes
    to_bernstein = values_to_bernstein(_DEG)
    w2 = limits.omega_max**2
    coeffs = np.empty((2, _DEG + 1, n))
    values = np.empty((2, _DEG + 1, n))
    by_axis = C.transpose(1, 0, 2)  # (3, 5, N) view
    for lo in range(0, n, _CHUNK):
        hi = min(lo + _CHUNK, n)
        k = hi - lo
        X = at_nodes @ by_axis[:, :, lo:hi]  # (3, 18, k): F, dF/ds per axis at the nodes
        S = np.einsum("aik,aik->ik", X, X)  # (18, k): ‖F‖², ‖dF/ds‖² at the nodes
        P = S[: _DEG + 1]
        G = S[_DEG + 1 :]
        G /= -(T[lo:hi] ** 2)
        G += w2 * P  # ω²‖F‖² − ‖Ḟ‖²
        V = S.reshape(2, _DEG + 1, k)
        values[:, :, lo:hi] = V
        coeffs[:, :, lo:hi] = to_bernstein @ V
    return coeffs, values


# reason arithmetic below relies on these being adjacent
assert Outcome.INDETERMINABLE_RATES == Outcome.INDETERMINABLE_THRUST + 1
assert SECTION_OK == 0 and SECTION_UNDECIDED == 2


def _input_classifier(limits: FeasibilityLimits, exact: bool = False) -> ClassifyFn:
    """The classifier of input sections ``B`` (2, n+1, M): ‖F‖² [N²] and a rate polynomial.

    The rate polynomial is ω²‖F‖² − ‖Ḟ‖² [N²/s²] (degree 8), or with ``exact``
    ω²‖F‖⁴ − ‖F × Ḟ‖² [N⁴/s²] (both polynomials in degree 16). Either way the witnesses are
    the 9 Chebyshev–Lobatto nodes of degree 8 (with ``exact``, values from coefficients are
    written out, :func:`~companion.planning.bernstein.apply_rows`).
    """
    fmax2 = limits.f_max * limits.f_max
    fmin2 = limits.f_min * limits.f_min
    w2 = limits.omega_max * limits.omega_max
    has_lower = limits.f_min > 0.0  # f_min = 0: no lower limit (rounding must not invent one)
    at_nodes = bernstein_at_nodes(_EXACT_DEG if exact else _DEG, _DEG)  # (9, n+1)
    nodes = interpolation_nodes(_DEG)  # (9,)

    def scale(p_abs: FloatArray) -> FloatArray:
        """The magnitude of the rate polynomial's ω² term per ω² [N²] or [N⁴]."""
        return p_abs * p_abs if exact else p_abs

    def classify(
        B: FloatArray, node_values: FloatArray | None
    ) -> tuple[CodeArray, CodeArray, FloatArray]:
        P = B[0]  # (n+1, M) Bernstein coefficients of ‖F‖²
        G = B[1]  # (n+1, M) of the rate polynomial
        p_max = P.max(axis=0)
        p_min = P.min(axis=0)
        g_min = G.min(axis=0)
        # rounding slack from the magnitudes involved (‖Ḟ‖² ≤ |G| + ω²‖F‖², and
        # ‖F × Ḟ‖² ≤ |G| + ω²‖F‖⁴)
        p_abs = np.maximum(p_max, -p_min)  # (M,)
        p_tol = REL_TOL * np.maximum(fmax2, p_abs)
        g_tol = REL_TOL * (2.0 * w2 * scale(p_abs) + np.maximum(G.max(axis=0), -g_min))
        thrust_ok = p_max <= fmax2 - p_tol
        if has_lower:
            thrust_ok &= p_min >= fmin2 + p_tol
        open_ = ~(thrust_ok & (g_min >= g_tol))
        verdict = open_.astype(np.int8) * np.int8(SECTION_UNDECIDED)
        reason = thrust_ok.astype(np.int8) + np.int8(Outcome.INDETERMINABLE_THRUST)
        wit = np.zeros(P.shape[1])
        idx = np.flatnonzero(open_)
        if idx.size == 0:
            return verdict, reason, wit
        # values at the nodes (ends included) of the open sections: witnesses
        if node_values is not None:
            values = np.take(node_values, idx, axis=-1)
        elif exact:
            values = apply_rows(at_nodes, np.take(B, idx, axis=-1))
        else:
            values = at_nodes @ np.take(B, idx, axis=-1)  # (2, 9, K)
        Pv, Gv = values[0], values[1]
        # the slack of a violation from the node values' own magnitudes (the compiled kernels
        # test the nodes before the hull; a proof and a violation exclude each other either
        # way, the coefficients' hull containing the values)
        pv_abs = np.abs(Pv).max(axis=0)  # (K,)
        pv_tol = REL_TOL * np.maximum(fmax2, pv_abs)
        gv_tol = REL_TOL * (2.0 * w2 * scale(pv_abs) + np.abs(Gv).max(axis=0))
        hi_bad = fmax2 + pv_tol  # (K,)
        lo_bad = fmin2 - pv_tol if has_lower else np.full(idx.size, -np.inf)
        _mark_violations(idx, Pv, Gv, -gv_tol, lo_bad, hi_bad, nodes, verdict, reason, wit)
        return verdict, reason, wit

    return classify


def _mark_violations(
    idx: NDArray[np.intp],
    Pv: FloatArray,
    Rv: FloatArray,
    r_bad: FloatArray,
    lo_bad: FloatArray,
    hi_bad: FloatArray,
    nodes: FloatArray,
    verdict: CodeArray,
    reason: CodeArray,
    wit: FloatArray,
) -> None:
    """Mark the sections ``idx`` whose node values violate a limit, in place.

    ``Pv`` (nodes, K): ‖F‖² at the nodes, violating above ``hi_bad`` (K,) or below
    ``lo_bad``; ``Rv``: the rate polynomial, violating below ``r_bad``. The highest-precedence
    violation applies (thrust high > thrust low > rates), its witness is the last violating node.
    """
    column = nodes[:, None]
    # lowest precedence first so that the highest applies (any violating node will do)
    for bad, code, node_bad in (
        (
            Rv.min(axis=0) < r_bad,
            Outcome.INFEASIBLE_RATES,
            lambda r: np.compress(r, Rv, axis=1) < r_bad[r],
        ),
        (
            Pv.min(axis=0) < lo_bad,
            Outcome.INFEASIBLE_THRUST_LOW,
            lambda r: np.compress(r, Pv, axis=1) < lo_bad[r],
        ),
        (
            Pv.max(axis=0) > hi_bad,
            Outcome.INFEASIBLE_THRUST_HIGH,
            lambda r: np.compress(r, Pv, axis=1) > hi_bad[r],
        ),
    ):
        if bad.any():
            rows = idx[bad]
            verdict[rows] = SECTION_VIOLATED
            reason[rows] = code
            wit[rows] = (node_bad(bad) * column).max(axis=0)


# ---------------------------------------------------------------------------------------------
# The exact roll-free rate
# ---------------------------------------------------------------------------------------------
# H = ω²‖F‖⁴ − ‖F × Ḟ‖² = ‖F‖² (ω²‖F‖² − ‖Ḟ‖²) + (F·Ḟ)²: where the bound holds, so does H ≥ 0.
# Degrees in s: F 4, dF/ds 3, F × dF/ds 7 (6: its leading terms cancel), ‖F × Ḟ‖² 14 (12),
# ‖F‖⁴ 16. Built in Bernstein form from F's coefficients by products (positive weights, no
# conversion matrix: rounding stays relative to the magnitudes), written out so that the
# compiled kernels compute the same numbers bit for bit (no BLAS, no fused multiply-add).

_EXACT_DEG = 16  # degree of ω²‖F‖⁴ − ‖F × Ḟ‖², and of ‖F‖² elevated to share its sections


def exact_rate_bernstein(
    primitive: Primitive, limits: FeasibilityLimits
) -> tuple[FloatArray, FloatArray]:
    """‖F‖² [N²] and ω_max²‖F‖⁴ − ‖F × Ḟ‖² [N⁴/s²] on [0, T]: (Bernstein coefficients
    (2, 17, N), both of degree 16; values at the 9 degree-8 nodes (2, 9, N)).

    Roll-free, the thrust axis x_B = F/‖F‖ turns at ‖ẋ_B‖ = ‖F × Ḟ‖/‖F‖², so where ‖F‖ > 0 the
    second polynomial is ≥ 0 exactly where that rate is ≤ ω_max. The node values are exact
    evaluations from F (witnesses, tested first: most candidates that reach this check have a
    violating node); the deeper levels take theirs from the coefficients.
    """
    T = primitive.duration
    C = scaled_coefficients(
        force_coefficients(primitive, limits.mass, limits.damping, limits.force_offset), T
    ).transpose(1, 0, 2)  # (3, 5, N): F in ascending powers of s = t/T
    w2 = limits.omega_max * limits.omega_max
    inv_t2 = 1.0 / (T * T)  # 1/T² [1/s²]: Ḟ = (dF/ds)/T
    # at the nodes: F, dF/ds, ‖F‖², F × dF/ds
    Fx, Fy, Fz = apply_rows(monomial_at_nodes(4, _DEG), C)  # (9, N) each
    Gx, Gy, Gz = apply_rows(monomial_at_nodes(4, _DEG, derivative=1), C)
    Pv = (Fx * Fx + Fy * Fy) + Fz * Fz
    cx = Fy * Gz - Fz * Gy
    cy = Fz * Gx - Fx * Gz
    cz = Fx * Gy - Fy * Gx
    values = np.empty((2, _DEG + 1, T.shape[0]))
    values[0] = Pv
    values[1] = w2 * (Pv * Pv) - ((cx * cx + cy * cy) + cz * cz) * inv_t2
    # in Bernstein form
    f = apply_rows(monomial_to_bernstein(4).T, C)  # (3, 5, N)
    g = 4.0 * (f[:, 1:] - f[:, :-1])  # (3, 4, N): dF/ds (the hodograph)
    fx, fy, fz = f
    gx, gy, gz = g
    cross = (
        bernstein_product(fy, gz) - bernstein_product(fz, gy),
        bernstein_product(fz, gx) - bernstein_product(fx, gz),
        bernstein_product(fx, gy) - bernstein_product(fy, gx),
    )  # F × dF/ds, (8, N) each
    P = (bernstein_product(fx, fx) + bernstein_product(fy, fy)) + bernstein_product(fz, fz)
    S = (
        bernstein_product(cross[0], cross[0]) + bernstein_product(cross[1], cross[1])
    ) + bernstein_product(cross[2], cross[2])  # (15, N): ‖F × dF/ds‖²
    coeffs = np.empty((2, _EXACT_DEG + 1, T.shape[0]))
    coeffs[0] = elevate(P, _EXACT_DEG - 8)
    coeffs[1] = w2 * bernstein_product(P, P) - elevate(S, _EXACT_DEG - 14) * inv_t2
    return coeffs, values


def check_exact_inputs(primitive: Primitive, limits: FeasibilityLimits) -> CheckResult:
    """Thrust and the exact roll-free body rate ‖F × Ḟ‖/‖F‖² ≤ ω_max on [0, T] (``rate_check =
    "exact"``; the second stage of ``"bound_then_exact"``).

    Codes and witnesses as :func:`check_inputs`; an INFEASIBLE_RATES witness is a time where
    the roll-free rate itself exceeds ω_max.
    """
    validate_primitive(primitive)
    B, values = exact_rate_bernstein(primitive, limits)
    codes, witness = bisect_sections(
        B,
        primitive.duration,
        limits.min_section_time,
        _input_classifier(limits, exact=True),
        values,
        casteljau_halves,
    )
    return CheckResult(outcome=codes, witness_time=witness)


_RATES_OPEN = (int(Outcome.INDETERMINABLE_RATES), int(Outcome.INFEASIBLE_RATES))
"""Verdicts of the bound that the exact rate can still overturn."""


END_RATE_SLACK = 1e-9
"""Relative margin of :func:`end_rate_ok`: far above the rounding of the end values
(~1e-15), so a candidate it rejects has its first or last node beyond the limit for every
check."""


def end_rate_ok(primitive: Primitive, limits: FeasibilityLimits) -> NDArray[np.bool_]:
    """Whether each candidate's planned body rate at both its ends, t = 0 and t = T, is
    within ``limits.omega_max`` (N,) — by the measure the body-rate check proves over the
    whole primitive: the bound ‖Ḟ‖ ≤ ω‖F‖ with ``rate_check = "bound"``, else the roll-free
    rate ‖F × Ḟ‖ ≤ ω‖F‖² (which ``"bound_then_exact"`` falls back to), F = m̃a + dv + f_b [N]
    and Ḟ = m̃j + da [N/s] (world NED) — at t = 0 from the start state and γ = j(0).

    False only where ω²‖F‖² − ‖Ḟ‖² (exact: ω²‖F‖⁴ − ‖F × Ḟ‖²) is below zero at an end by more
    than :data:`END_RATE_SLACK` of its terms' magnitudes: the check's polynomial has that
    value at its first or last node, so its hull can never prove such a candidate. The
    planner rejects them before the checks (:attr:`Outcome.INFEASIBLE_END_RATE`), which makes
    a step whose every candidate starts or ends turning too fast cheap; a NaN end state
    passes on to the checks. The compiled :func:`companion.planning.fused.end_rates_into`
    computes the same numbers in the same order of operations.
    """
    T = np.asarray(primitive.duration, dtype=np.float64)[:, None]
    T2 = T * T
    h2 = T2 * 0.5
    t3 = T2 * T / 6.0
    t4 = T2 * T2 / 24.0
    al, be, ga = primitive.alpha, primitive.beta, primitive.gamma
    a0, v0 = primitive.a0, primitive.v0
    jerk = al * h2 + be * T + ga
    acc = a0 + ga * T + be * h2 + al * t3
    vel = v0 + a0 * T + ga * h2 + be * t3 + al * t4
    fb = np.asarray(limits.force_offset, dtype=np.float64)
    m, d = limits.mass, limits.damping
    at_end = _rate_within(m * acc + d * vel + fb, m * jerk + d * acc, limits)
    return at_end & _rate_within(m * a0 + d * v0 + fb, m * ga + d * a0, limits)


def _rate_within(f: FloatArray, fd: FloatArray, limits: FeasibilityLimits) -> NDArray[np.bool_]:
    """:func:`end_rate_ok`'s test of one end: F, Ḟ (N, 3)."""
    w2 = limits.omega_max * limits.omega_max
    p = f[:, 0] * f[:, 0] + f[:, 1] * f[:, 1] + f[:, 2] * f[:, 2]
    if limits.rate_check == "bound":
        q = fd[:, 0] * fd[:, 0] + fd[:, 1] * fd[:, 1] + fd[:, 2] * fd[:, 2]
        g = w2 * p - q
        scale = 2.0 * w2 * p + q
    else:
        c = cross(f, fd)
        cc = c[:, 0] * c[:, 0] + c[:, 1] * c[:, 1] + c[:, 2] * c[:, 2]
        g = w2 * p * p - cc
        scale = 2.0 * w2 * p * p + cc
    return np.asarray(~(g < -END_RATE_SLACK * scale))


def check_inputs(primitive: Primitive, limits: FeasibilityLimits) -> CheckResult:
    """Thrust and body-rate feasibility of every candidate on [0, T] (see module docstring).

    Returns a :class:`CheckResult` with codes FEASIBLE, INDETERMINABLE_THRUST / _RATES,
    INFEASIBLE_THRUST_HIGH / _LOW / _RATES and the witness time of each violation.
    """
    validate_primitive(primitive)
    if limits.rate_check == "exact":
        return check_exact_inputs(primitive, limits)
    B, values = input_bernstein(primitive, limits)
    codes, witness = bisect_sections(
        B, primitive.duration, limits.min_section_time, _input_classifier(limits), values
    )
    if limits.rate_check == "bound_then_exact":
        redo = np.flatnonzero((codes == _RATES_OPEN[0]) | (codes == _RATES_OPEN[1]))
        if redo.size:
            exact = check_exact_inputs(primitive.take(redo), limits)
            codes[redo] = exact.outcome
            witness[redo] = exact.witness_time
    return CheckResult(outcome=codes, witness_time=witness)
